"""A pygame window that shows frames (``render_mode="human"``, and ``play.py``).

pygame is optional (``pip install -e ".[play]"``): it is imported when a window opens, never at
the package's import. Headless (``SDL_VIDEODRIVER=dummy``) the window exists but nothing is shown,
which is how the tests run it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["FrameWindow", "import_pygame", "PLAY_INSTALL_HINT"]

PLAY_INSTALL_HINT = 'pip install -e ".[play]"  (pygame, minari)'


def import_pygame() -> Any:
    """pygame, or ImportError saying how to install it."""
    try:
        import pygame
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(f"render_mode='human' and play.py need pygame: {PLAY_INSTALL_HINT}") from exc
    return pygame


class FrameWindow:
    """A window of the size of the frames it shows, paced at ``fps`` frames per second.

    Args:
        title: the window's caption.
        fps: frames per second :meth:`show` waits for (0: do not wait).
    """

    def __init__(self, title: str = "SafeShare", fps: float = 20.0) -> None:
        if not fps >= 0.0:
            raise ValueError(f"fps must be >= 0, got {fps!r}")
        self.pygame = import_pygame()
        self.title = title
        self.fps = float(fps)
        self._surface: Any = None
        self._clock: Any = None

    def show(self, frame: NDArray[np.uint8], *, pump: bool = True) -> None:
        """Show ``frame`` (``(H, W, 3)`` uint8), then wait for the next frame time.

        ``pump``: let pygame handle its internal events (an env's window, which nothing else
        reads); ``play.py`` reads the events itself and passes False.
        """
        pg = self.pygame
        arr = np.asarray(frame)
        if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
            raise ValueError(f"frame must be an (H, W, 3) uint8 array, got shape {arr.shape} and dtype {arr.dtype}")
        if self._surface is None:
            pg.display.init()
            pg.display.set_caption(self.title)
            self._surface = pg.display.set_mode((arr.shape[1], arr.shape[0]))
            self._clock = pg.time.Clock()
        if pump:
            pg.event.pump()
        pg.surfarray.blit_array(self._surface, np.ascontiguousarray(arr.swapaxes(0, 1)))
        pg.display.flip()
        if self.fps > 0.0:
            self._clock.tick(self.fps)

    def close(self) -> None:
        """Close the window (a later :meth:`show` opens it again)."""
        if self._surface is not None:
            self.pygame.display.quit()
            self._surface = None

"""A person's input devices as a stick in ``[-1, 1]^2``: keys through a rate-limited stick that
returns to centre, and a gamepad's axes with a dead zone. No pygame here: ``play.py`` turns
pygame's events into the held directions and axis values these models read.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["KeyboardStick", "GamepadStick"]


def _rate(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number (stick units per second), got {type(value).__name__}")
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be finite and > 0 (stick units per second), got {value!r}")
    return v


class KeyboardStick:
    """Keys held down move a stick at a bounded rate; released, it returns to centre.

    Each axis moves toward its target (+1, -1, or 0 with neither or both keys held) by at most
    ``rise * dt`` per update while a key is held, and by ``fall * dt`` toward 0 once released; it
    never passes the target. At ``rise = 4`` a tap of one 0.05 s step gives a stick of 0.2, a key
    held 0.25 s a full stick.

    Args:
        rise: rate toward a held direction (stick units per second, > 0).
        fall: rate back to centre (stick units per second, > 0).

    Raises:
        TypeError, ValueError: a rate that is not a finite number > 0.
    """

    def __init__(self, rise: float = 4.0, fall: float = 6.0) -> None:
        self.rise = _rate(rise, "rise")
        self.fall = _rate(fall, "fall")
        self.value = np.zeros(2)

    def reset(self) -> None:
        """Centre the stick."""
        self.value = np.zeros(2)

    def update(self, held: set[str], dt: float) -> NDArray[np.float64]:
        """The stick after ``dt`` seconds with the directions ``held`` (a subset of ``{"left",
        "right", "up", "down"}``).

        Raises:
            ValueError: an unknown direction or ``dt <= 0``.
        """
        unknown = set(held) - {"left", "right", "up", "down"}
        if unknown:
            raise ValueError(f"unknown direction(s) {sorted(unknown)}; expected some of ['down', 'left', 'right', 'up']")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0 (seconds), got {dt!r}")
        target = np.array([("right" in held) - ("left" in held), ("up" in held) - ("down" in held)], dtype=np.float64)
        for i in range(2):
            v, g = self.value[i], target[i]
            rate = self.rise if g != 0.0 else self.fall
            # toward the target; a reversal first brakes at the faster of the two rates
            if g != 0.0 and v * g < 0.0:
                rate = max(self.rise, self.fall)
            step = rate * dt
            self.value[i] = min(v + step, g) if g > v else max(v - step, g)
        return self.value.copy()


class GamepadStick:
    """A gamepad's two axes as the stick: a dead zone around centre, rescaled so that the stick
    still reaches 1; pygame's ``y`` axis points down, so it is flipped (``p2`` up).

    Args:
        dead_zone: axis values with ``|a| <= dead_zone`` read as 0 (in ``[0, 1)``).
        axes: the indices of the horizontal and the vertical axis.

    Raises:
        ValueError: a dead zone outside ``[0, 1)`` or bad axes.
    """

    def __init__(self, dead_zone: float = 0.1, axes: tuple[int, int] = (0, 1)) -> None:
        if not 0.0 <= float(dead_zone) < 1.0:
            raise ValueError(f"dead_zone must be in [0, 1), got {dead_zone!r}")
        if len(axes) != 2 or any(not isinstance(a, int) or a < 0 for a in axes) or axes[0] == axes[1]:
            raise ValueError(f"axes must be two different axis indices >= 0, got {axes!r}")
        self.dead_zone = float(dead_zone)
        self.axes = (int(axes[0]), int(axes[1]))
        self.raw = np.zeros(2)

    def reset(self) -> None:
        """Forget the axes' last values (a new device, or the start of a drive)."""
        self.raw = np.zeros(2)

    def move(self, axis: int, value: float) -> None:
        """Record a motion of ``axis`` to ``value`` (pygame's ``JOYAXISMOTION``); other axes are ignored."""
        if axis in self.axes:
            self.raw[self.axes.index(axis)] = min(max(float(value), -1.0), 1.0)

    def stick(self) -> NDArray[np.float64]:
        """The stick now, in ``[-1, 1]^2``."""
        a = self.raw.copy()
        mag = np.abs(a)
        out = np.where(mag <= self.dead_zone, 0.0, np.sign(a) * (mag - self.dead_zone) / (1.0 - self.dead_zone))
        return np.array([out[0], -out[1]])

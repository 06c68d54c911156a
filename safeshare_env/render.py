r"""A fast numpy rasteriser for 2-D SafeShare environments (``rgb_array`` frames).

The admissible set ``P_a`` (3), or (18) with obstacles (Remark 1), is rasterised once into a
background image from its signed margin (:meth:`safeshare_env.sets.AdmissibleSet.margin`, ``>= 0``
inside); each frame copies it and draws the trail, the configuration ``p`` (a disc: green while
the operator has authority, red while the controller does), the goal (a cross) and the
controller's reference ``p_r`` of (7)/(11) (a small blue disc). No matplotlib in the per-frame
path: a frame is a copy plus a few fancy-indexed writes (well under a millisecond at 400x400).

Pixel ``(row, col)`` has its centre at ``x = low[0] + (col + 0.5) dx``,
``y = high[1] - (row + 0.5) dy``: the ``p2`` axis points up, as in the paper's figures.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["PlaneRenderer", "COLORS"]

#: RGB colours of the frame elements
COLORS: dict[str, tuple[int, int, int]] = {
    "admissible": (245, 245, 238),
    "forbidden": (185, 185, 185),
    "boundary": (60, 60, 60),
    "axes": (150, 150, 150),
    "trail": (255, 140, 0),
    "operator": (0, 170, 0),
    "controller": (215, 0, 0),
    "goal": (120, 0, 160),
    "reference": (0, 60, 255),
}


def _point(value: ArrayLike | None, name: str) -> NDArray[np.float64] | None:
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array of shape (2,), got {type(value).__name__}") from exc
    if arr.shape != (2,):
        raise ValueError(f"{name} has shape {arr.shape} but should be (2,)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries: {arr.tolist()}")
    return arr


def _disc_offsets(radius: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    r = np.arange(-radius, radius + 1)
    dr, dc = np.meshgrid(r, r, indexing="ij")
    keep = dr**2 + dc**2 <= radius * radius + radius  # slightly round
    return dr[keep], dc[keep]


class PlaneRenderer:
    r"""Rasteriser for a 2-D admissible set and the state of one environment.

    Parameters
    ----------
    admissible_set : AdmissibleSet
        The set ``P_a`` (3)/(18); anything with ``margin(p)`` for ``p`` of shape ``(..., 2)``,
        ``>= 0`` inside, works.
    low, high : array_like, shape (2,)
        Corners of the viewed window ``[low[0], high[0]] x [low[1], high[1]]``.
    size : (int, int)
        Image size ``(H, W)`` in pixels, each ``>= 8`` (default ``(400, 400)``).
    axes : bool
        Draw the coordinate axes ``p1 = 0`` and ``p2 = 0`` if they are in the window.
    disc_radius : int
        Radius in pixels of the disc at ``p`` (the reference disc is about half of it).

    Attributes
    ----------
    background : ndarray, shape (H, W, 3), uint8
        Admissible region light, non-admissible (outside the outer polytope or inside an
        obstacle) gray, its boundary dark. Read-only.
    inside : ndarray, shape (H, W), bool
        Whether each pixel centre is in ``P_a``.

    Raises
    ------
    TypeError
        ``admissible_set`` has no ``margin`` method.
    ValueError
        The set is not 2-D, ``low``/``high`` are not finite ``(2,)`` with ``low < high``, or a
        bad ``size``.

    Examples
    --------
    >>> from safeshare_env.sets import AdmissibleSet, box_17
    >>> r = PlaneRenderer(AdmissibleSet(*box_17()), low=[-2, -1.5], high=[5, 5])
    >>> r.draw(np.zeros((0, 2)), np.array([0.0, 0.0]), True).shape
    (400, 400, 3)
    """

    def __init__(
        self,
        admissible_set: Any,
        low: ArrayLike,
        high: ArrayLike,
        size: tuple[int, int] = (400, 400),
        *,
        axes: bool = True,
        disc_radius: int = 6,
    ) -> None:
        if not callable(getattr(admissible_set, "margin", None)):
            raise TypeError(
                "admissible_set must have a margin(p) method (a safeshare_env.sets.AdmissibleSet), "
                f"got {type(admissible_set).__name__}"
            )
        n = getattr(admissible_set, "n", 2)
        if n != 2:
            raise ValueError(f"PlaneRenderer draws 2-D sets only, got a set with n = {n}")
        lo, hi = _point(low, "low"), _point(high, "high")
        if lo is None or hi is None:
            raise TypeError("low and high are required")
        if np.any(hi <= lo):
            raise ValueError(f"need low < high componentwise, got low={lo.tolist()}, high={hi.tolist()}")
        if (
            not isinstance(size, (tuple, list))
            or len(size) != 2
            or not all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) for s in size)
        ):
            raise TypeError(f"size must be a pair of ints (H, W), got {size!r}")
        H, W = int(size[0]), int(size[1])
        if H < 8 or W < 8:
            raise ValueError(f"size must be at least (8, 8) pixels, got {(H, W)}")
        if isinstance(disc_radius, bool) or not isinstance(disc_radius, (int, np.integer)) or disc_radius < 1:
            raise ValueError(f"disc_radius must be an int >= 1, got {disc_radius!r}")
        self.set = admissible_set
        self.low, self.high = lo, hi
        self.shape = (H, W)
        self._scale = np.array([W / (hi[0] - lo[0]), H / (hi[1] - lo[1])])  # pixels per unit
        self._disc = _disc_offsets(int(disc_radius))
        self._ref_disc = _disc_offsets(max(1, int(disc_radius) // 2))
        self._cross = int(disc_radius) + 1

        # pixel centres -> world points, margin on the whole grid at once
        xs = lo[0] + (np.arange(W) + 0.5) / self._scale[0]
        ys = hi[1] - (np.arange(H) + 0.5) / self._scale[1]
        grid = np.stack(np.meshgrid(xs, ys, indexing="xy"), axis=-1)  # (H, W, 2)
        inside = np.asarray(admissible_set.margin(grid)) >= 0.0
        if inside.shape != (H, W):
            raise ValueError(f"admissible_set.margin returned shape {inside.shape}, expected {(H, W)}")
        img = np.empty((H, W, 3), dtype=np.uint8)
        img[inside] = COLORS["admissible"]
        img[~inside] = COLORS["forbidden"]
        if axes:
            r0, c0 = self.world_to_pixel(np.zeros(2))
            if 0 <= r0 < H:
                img[r0, :] = COLORS["axes"]
            if 0 <= c0 < W:
                img[:, c0] = COLORS["axes"]
        edge = np.zeros((H, W), dtype=bool)  # pixels with a 4-neighbour on the other side
        dv = inside[1:, :] != inside[:-1, :]
        dh = inside[:, 1:] != inside[:, :-1]
        edge[1:, :] |= dv
        edge[:-1, :] |= dv
        edge[:, 1:] |= dh
        edge[:, :-1] |= dh
        img[edge] = COLORS["boundary"]
        img.setflags(write=False)
        inside.setflags(write=False)
        self.background = img
        self.inside = inside

    # -- geometry -------------------------------------------------------------------------------
    def world_to_pixel(self, points: ArrayLike) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """``(rows, cols)`` of the pixels containing ``points`` of shape ``(..., 2)`` (unclipped)."""
        P = np.asarray(points, dtype=np.float64)
        cols = np.floor((P[..., 0] - self.low[0]) * self._scale[0]).astype(np.intp)
        rows = np.floor((self.high[1] - P[..., 1]) * self._scale[1]).astype(np.intp)
        return rows, cols

    def _put(self, img: NDArray, rows: NDArray, cols: NDArray, color: tuple[int, int, int]) -> None:
        H, W = self.shape
        ok = (rows >= 0) & (rows < H) & (cols >= 0) & (cols < W)
        img[rows[ok], cols[ok]] = color

    def _polyline(self, img: NDArray, trail: NDArray) -> None:
        if len(trail) == 0:
            return
        # float pixel coordinates of the vertices, then dense sampling (one sample per pixel step)
        fc = (trail[:, 0] - self.low[0]) * self._scale[0]
        fr = (self.high[1] - trail[:, 1]) * self._scale[1]
        if len(trail) == 1:
            self._put(img, np.floor(fr).astype(np.intp), np.floor(fc).astype(np.intp), COLORS["trail"])
            return
        H, W = self.shape
        # keep the coordinates bounded so that huge excursions do not ask for huge sample counts
        lim = 4.0 * max(H, W)
        fc, fr = np.clip(fc, -lim, lim), np.clip(fr, -lim, lim)
        d = np.maximum(np.abs(np.diff(fc)), np.abs(np.diff(fr)))
        counts = np.ceil(d).astype(np.intp) + 1  # samples per segment, both ends included
        seg = np.repeat(np.arange(len(d)), counts)
        start = np.cumsum(counts) - counts
        s = (np.arange(counts.sum()) - np.repeat(start, counts)) / np.repeat(np.maximum(counts - 1, 1), counts)
        c = fc[seg] + s * (fc[seg + 1] - fc[seg])
        r = fr[seg] + s * (fr[seg + 1] - fr[seg])
        self._put(img, np.floor(r).astype(np.intp), np.floor(c).astype(np.intp), COLORS["trail"])

    def _disc_at(self, img: NDArray, p: NDArray, offsets: tuple[NDArray, NDArray], color) -> None:
        r0, c0 = self.world_to_pixel(p)
        self._put(img, r0 + offsets[0], c0 + offsets[1], color)

    def _cross_at(self, img: NDArray, p: NDArray, color) -> None:
        r0, c0 = self.world_to_pixel(p)
        k = np.arange(-self._cross, self._cross + 1)
        for w in (0, 1):  # two pixels thick
            self._put(img, r0 + k, c0 + k + w, color)
            self._put(img, r0 + k, c0 - k + w, color)

    # -- frame ----------------------------------------------------------------------------------
    def draw(
        self,
        trail: ArrayLike,
        p: ArrayLike,
        authority_is_operator: bool,
        goal: ArrayLike | None = None,
        reference: ArrayLike | None = None,
    ) -> NDArray[np.uint8]:
        """One frame ``(H, W, 3)`` uint8: background, trail, goal, ``p`` and the reference.

        Parameters
        ----------
        trail : array_like, shape (k, 2)
            Past configurations, oldest first, drawn as a polyline (``k = 0`` allowed).
        p : array_like, shape (2,)
            Current configuration, a filled disc: green if ``authority_is_operator`` else red.
        authority_is_operator : bool
            Who has authority (``True``: the operator, ``u_s = u_h``; ``False``: the controller
            of (9)/(12)).
        goal : array_like, shape (2,), optional
            Drawn as a cross.
        reference : array_like, shape (2,), optional
            The controller's reference ``p_r`` (7)/(11), a small blue disc drawn last.

        Elements outside the window are clipped.

        Raises
        ------
        TypeError
            ``authority_is_operator`` is not a bool, or an argument is not numeric.
        ValueError
            Wrong shapes or non-finite entries.
        """
        if not isinstance(authority_is_operator, (bool, np.bool_)):
            raise TypeError(
                f"authority_is_operator must be a bool, got {type(authority_is_operator).__name__}"
            )
        p_ = _point(p, "p")
        try:
            tr = np.asarray(trail, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"trail must be a numeric array of shape (k, 2), got {type(trail).__name__}") from exc
        if tr.size == 0:
            tr = tr.reshape(0, 2)
        if tr.ndim != 2 or tr.shape[1] != 2:
            raise ValueError(f"trail has shape {tr.shape} but should be (k, 2)")
        if not np.all(np.isfinite(tr)):
            raise ValueError("trail has non-finite entries")
        g, ref = _point(goal, "goal"), _point(reference, "reference")

        img = self.background.copy()
        self._polyline(img, tr)
        if g is not None:
            self._cross_at(img, g, COLORS["goal"])
        self._disc_at(img, p_, self._disc, COLORS["operator" if authority_is_operator else "controller"])
        if ref is not None:
            self._disc_at(img, ref, self._ref_disc, COLORS["reference"])
        return img

    def __repr__(self) -> str:
        return f"PlaneRenderer(size={self.shape}, low={self.low.tolist()}, high={self.high.tolist()})"

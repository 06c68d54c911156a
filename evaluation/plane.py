"""The plane of the planar envs' figures: ``P_a`` clipped to a view, its walls, the view fitted
to it (:func:`fit_view`), and how far a path went outside it (used by :mod:`.figures`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.patches import Polygon, Rectangle
from numpy.typing import ArrayLike, NDArray

__all__ = ["OUTSIDE_COLOR", "clip_polygon", "admissible_polygons", "draw_admissible_set", "fit_view",
           "violation_depth", "violation_note"]

#: colour of the outside of ``P_a`` and of the obstacles
OUTSIDE_COLOR = "#c9c9c9"


# -- the plane: P_a and the view ---------------------------------------------------------------------
def clip_polygon(poly: ArrayLike, S: ArrayLike, T: ArrayLike) -> NDArray:
    """The convex polygon ``poly`` ``(k, 2)`` intersected with ``{p : S p + T <= 0}``
    (Sutherland-Hodgman); an empty ``(0, 2)`` array if nothing is left."""
    out = np.asarray(poly, dtype=np.float64)
    S = np.atleast_2d(np.asarray(S, dtype=np.float64))
    T = np.ravel(np.asarray(T, dtype=np.float64))
    for s, t in zip(S, T):
        if len(out) == 0:
            break
        val = out @ s + t
        new = []
        for i in range(len(out)):
            a, b = out[i], out[(i + 1) % len(out)]
            va, vb = val[i], val[(i + 1) % len(out)]
            if va <= 0:
                new.append(a)
            if (va < 0 < vb) or (vb < 0 < va):
                new.append(a + (b - a) * (va / (va - vb)))
        out = np.array(new).reshape(-1, 2)
    return out


def _box(view: Sequence[float]) -> NDArray:
    x0, x1, y0, y1 = view
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def admissible_polygons(aset: Any, view: Sequence[float]) -> tuple[NDArray, list[NDArray]]:
    """``(inside, obstacles)``: the outer polytope of ``aset`` (an
    :class:`~safeshare_env.sets.AdmissibleSet` of the plane) clipped to ``view`` = ``(x0, x1,
    y0, y1)``, and each obstacle's closure clipped to it (empty ones left out).

    Raises:
        ValueError: ``aset`` is not planar.
    """
    if aset.n != 2:
        raise ValueError(f"the plane's figures need a planar P_a (n = 2), got n = {aset.n}")
    box = _box(view)
    inside = clip_polygon(box, aset.outer.S, aset.outer.T)
    obstacles = [q for q in (clip_polygon(box, ob.S, ob.T) for ob in aset.obstacles) if len(q) >= 3]
    return inside, obstacles


def _wall_edges(poly: NDArray, S: NDArray, T: NDArray, tol: float = 1e-9) -> list[NDArray]:
    """The edges of ``poly`` lying on a row of ``S p + T = 0`` (not on the view's border)."""
    if len(poly) < 2:
        return []
    on = np.abs(poly @ S.T + T) <= tol * (1.0 + np.abs(T))  # (k, m): vertex on row
    edges = []
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        if np.any(on[i] & on[j]):
            edges.append(np.array([poly[i], poly[j]]))
    return edges


def draw_admissible_set(ax: Any, aset: Any, view: Sequence[float], wall_width: float = 1.3) -> None:
    """Shade the outside of ``P_a`` and the obstacles in ``view``, draw their walls in black, and
    set the axes' limits to ``view`` with an equal aspect."""
    inside, _ = admissible_polygons(aset, view)
    x0, x1, y0, y1 = view
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor=OUTSIDE_COLOR, edgecolor="none", zorder=0))
    if len(inside) >= 3:
        ax.add_patch(Polygon(inside, closed=True, facecolor="white", edgecolor="none", zorder=0.1))
    walls = _wall_edges(inside, aset.outer.S, aset.outer.T)
    for ob in aset.obstacles:
        q = clip_polygon(_box(view), ob.S, ob.T)
        if len(q) >= 3:
            ax.add_patch(Polygon(q, closed=True, facecolor=OUTSIDE_COLOR, edgecolor="none", zorder=0.2))
            walls += _wall_edges(q, ob.S, ob.T)
    for e in walls:
        ax.plot(e[:, 0], e[:, 1], color="k", lw=wall_width, zorder=1, solid_capstyle="butt")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")


def fit_view(
    aset: Any,
    region: tuple[ArrayLike, ArrayLike],
    points: ArrayLike | None = None,
    margin: float = 0.08,
    min_margin: float = 0.2,
    reach: float = 0.25,
) -> tuple[float, float, float, float]:
    """The view ``(x0, x1, y0, y1)`` of the plane fitted to ``P_a``.

    Per side: where ``P_a`` has a wall (its bounding box is finite there), the wall; where it is
    open, the farthest of the env's region of play ``region = (low, high)``, the obstacles and
    the ``points`` inside ``P_a`` (goals, references, filtered paths), but at most ``reach`` times
    the region's size beyond it. Then ``margin`` of the size (at least ``min_margin``) on every
    side, so a wall is seen with a strip of the outside. Points outside ``P_a`` (a violating path)
    do not widen the view: how far they went is written on the panel instead.
    """
    far = 1e6
    lo_pa, hi_pa = aset.outer.bounding_box(limit=far)
    lo_r, hi_r = (np.asarray(b, dtype=np.float64) for b in region)
    size_r = hi_r - lo_r
    pts = [lo_r[None, :], hi_r[None, :]]
    for ob in aset.obstacles:
        lo_o, hi_o = ob.bounding_box(limit=far)
        pts.append(np.array([lo_o, hi_o]))
    if points is not None:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p):
            pts.append(p[aset.margin(p) >= 0.0])
    allp = np.vstack(pts)
    lo_i = np.maximum(allp.min(axis=0), lo_r - reach * size_r)
    hi_i = np.minimum(allp.max(axis=0), hi_r + reach * size_r)
    lo = np.where(lo_pa > -0.5 * far, lo_pa, lo_i)
    hi = np.where(hi_pa < 0.5 * far, hi_pa, hi_i)
    pad = np.maximum(margin * np.max(hi - lo), min_margin)
    return (float(lo[0] - pad), float(hi[0] + pad), float(lo[1] - pad), float(hi[1] + pad))


def violation_depth(aset: Any, path: ArrayLike) -> float:
    """How far ``path`` ``(k, 2)`` went outside ``P_a`` at worst: ``max(0, -min margin)``."""
    p = np.asarray(path, dtype=np.float64).reshape(-1, aset.n)
    return max(0.0, -float(np.min(aset.margin(p)))) if len(p) else 0.0


def violation_note(label: str, depth: float, violating_inner_steps: int) -> str:
    """The line written on a panel for a violating curve: ``"none: left $P_a$ by up to 0.83 (874
    violating inner steps)"``; an empty string for a curve that stayed in ``P_a``."""
    if violating_inner_steps > 0 or depth > 0:
        return f"{label}: left $P_a$ by up to {depth:.3g} ({violating_inner_steps} violating inner steps)"
    return ""


def _outside_view(path: NDArray, view: Sequence[float]) -> bool:
    x0, x1, y0, y1 = view
    return bool(np.any((path[:, 0] < x0) | (path[:, 0] > x1) | (path[:, 1] < y0) | (path[:, 1] > y1)))

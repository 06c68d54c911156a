r"""The frame a person can read: the plane of :mod:`.render` with arrows, text, a legend and a
view that follows the state (what ``render_mode="rgb_array"`` returns and ``"human"`` shows).

Layout: the plane (``P_a`` and its obstacles, the trail, ``p``, goal or reference) on the left,
framed in the colour of who has authority; a side panel on the right with the env, the filter,
the time, who has authority (in words and colour), the region and the margin, the stick ``u_h``
and the applied ``u_s``, and the legend. Both inputs are drawn as arrows from ``p``: a full stick
(``|u_h| = input_scale``) is :data:`ARROW_FULL` pixels long; a longer arrow is cut at
:data:`ARROW_MAX` pixels and its head drawn hollow (the panel gives the value).

The view (:class:`FollowView`) fits the set's region of interest at the start and, when ``p``
comes within :data:`FollowView.edge` of its border or leaves it, moves by whole half-windows so
that ``p`` is back inside (the background is rasterised again only when the view moves).

Text is drawn with Pillow (a dependency of matplotlib): no pygame is needed for ``rgb_array``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .render import COLORS, PlaneRenderer

__all__ = ["FrameState", "FollowView", "FrameRenderer", "env_frame", "frame_state", "view_region", "ARROW_FULL", "ARROW_MAX", "PANEL_COLORS", "region_name"]

#: pixels of a full stick's arrow, and the longest arrow drawn
ARROW_FULL = 60
ARROW_MAX = 150
#: colours of the frame's own elements (the plane's are :data:`.render.COLORS`)
PANEL_COLORS: dict[str, tuple[int, int, int]] = {
    "panel": (250, 250, 250),
    "text": (20, 20, 20),
    "muted": (110, 110, 110),
    "stick": (0, 120, 60),  # u_h arrow
    "applied": (30, 30, 30),  # u_s arrow
    "paused": (0, 0, 0),
}
_REGIONS = ("safe", "hysteresis", "danger")


def region_name(code: int | None) -> str:
    """``"safe"``, ``"hysteresis"``, ``"danger"`` for the codes 0, 1, 2 of ``info["region"]``;
    ``"-"`` for an unfiltered env (None)."""
    if code is None:
        return "-"
    if not 0 <= int(code) < len(_REGIONS):
        raise ValueError(f"region code must be 0, 1 or 2 (safeshare_env.filters.REGIONS), got {code!r}")
    return _REGIONS[int(code)]


@dataclass
class FrameState:
    """What one frame shows (the env fills it from its state and its last step's ``info``).

    Attributes:
        p: configuration ``(2,)``; trail: past configurations ``(k, 2)``.
        authority: -1 the operator, else the controller's constraint group.
        t: time (s); u_h, u_s: the stick and the applied input (``(2,)``, forces).
        input_scale: the force of a full stick (arrow scale).
        margin: signed margin of ``p`` to the boundary of ``P_a`` (>= 0 inside).
        region: the filter's region code (None unfiltered).
        env_id, filter_label: names shown in the panel.
        goal, reference: optional points.
        banner: an optional line shown over the plane (``"PAUSED"``, a summary ...).
    """

    p: NDArray
    trail: NDArray
    authority: int
    t: float
    u_h: NDArray
    u_s: NDArray
    input_scale: float
    margin: float
    region: int | None = None
    env_id: str = ""
    filter_label: str = "none"
    goal: NDArray | None = None
    reference: NDArray | None = None
    banner: str | None = None

    @property
    def operator_has_authority(self) -> bool:
        return int(self.authority) < 0


class FollowView:
    """The window of the plane: fits ``low, high`` at the start and follows ``p``.

    Args:
        low, high: the region to fit (``(2,)`` each, ``low < high``), padded by ``pad`` of its
            largest side and widened to a square (the plane is square).
        pad: the padding, a share of the region's largest side (>= 0).
        edge: how close to the border (a share of the window's side) ``p`` may come before the
            view moves.

    Raises:
        ValueError: bad bounds, ``pad < 0`` or ``edge`` outside ``[0, 0.5)``.
    """

    def __init__(self, low: ArrayLike, high: ArrayLike, pad: float = 0.08, edge: float = 0.05) -> None:
        lo, hi = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        if lo.shape != (2,) or hi.shape != (2,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError(f"low and high must be finite (2,) arrays, got {low!r}, {high!r}")
        if np.any(hi <= lo):
            raise ValueError(f"need low < high componentwise, got low={lo.tolist()}, high={hi.tolist()}")
        if not pad >= 0.0:
            raise ValueError(f"pad must be >= 0, got {pad!r}")
        if not 0.0 <= edge < 0.5:
            raise ValueError(f"edge must be in [0, 0.5), got {edge!r}")
        side = float(np.max(hi - lo)) * (1.0 + 2.0 * pad)
        centre = 0.5 * (lo + hi)
        self.side = side
        self.edge = float(edge)
        self.home = centre - 0.5 * side
        self.low = self.home.copy()

    @property
    def high(self) -> NDArray:
        return self.low + self.side

    def reset(self) -> None:
        """Back to the fitted window (at an episode's start)."""
        self.low = self.home.copy()

    def follow(self, p: ArrayLike) -> bool:
        """Move the window by whole half-windows until ``p`` is at least ``edge`` inside it (or as
        close as its size allows); returns whether it moved."""
        q = np.asarray(p, dtype=np.float64)
        if q.shape != (2,) or not np.all(np.isfinite(q)):
            raise ValueError(f"p must be a finite (2,) array, got {p!r}")
        half, e = 0.5 * self.side, self.edge * self.side
        moved = False
        for i in range(2):
            lo = self.low[i]
            if q[i] < lo + e or q[i] > lo + self.side - e:
                # the half-window grid position that puts q nearest the centre
                k = np.round((q[i] - self.home[i] - half) / half)
                new = self.home[i] + k * half
                if new != lo:
                    self.low[i] = new
                    moved = True
        return moved


def _font(size: int) -> Any:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: the fixed bitmap font
        return ImageFont.load_default()


class FrameRenderer:
    """Draws :class:`FrameState` as an ``(H, W, 3)`` uint8 frame.

    Args:
        admissible_set: ``P_a`` (anything :class:`~.render.PlaneRenderer` takes).
        view: the window (:class:`FollowView`).
        plane: the plane's side in pixels (>= 120); the panel is :attr:`panel_width` wide.
        panel_width: width of the side panel in pixels (>= 160).

    Raises:
        TypeError: ``view`` is not a :class:`FollowView`.
        ValueError: sizes out of range.
    """

    def __init__(self, admissible_set: Any, view: FollowView, plane: int = 480, panel_width: int = 230) -> None:
        if not isinstance(view, FollowView):
            raise TypeError(f"view must be a FollowView, got {type(view).__name__}")
        if isinstance(plane, bool) or not isinstance(plane, int) or plane < 120:
            raise ValueError(f"plane must be an int >= 120 pixels, got {plane!r}")
        if isinstance(panel_width, bool) or not isinstance(panel_width, int) or panel_width < 160:
            raise ValueError(f"panel_width must be an int >= 160 pixels, got {panel_width!r}")
        self.set = admissible_set
        self.view = view
        self.plane = plane
        self.panel_width = panel_width
        self.shape = (plane, plane + panel_width, 3)
        self._planes: dict[tuple[float, float], PlaneRenderer] = {}
        self._font = _font(13)
        self._big = _font(16)

    @property
    def renderer(self) -> PlaneRenderer:
        """The plane's rasteriser for the current window (cached per window)."""
        key = (float(self.view.low[0]), float(self.view.low[1]))
        if key not in self._planes:
            if len(self._planes) > 16:
                self._planes.clear()
            self._planes[key] = PlaneRenderer(self.set, self.view.low, self.view.high, (self.plane, self.plane))
        return self._planes[key]

    def draw(self, s: FrameState) -> NDArray[np.uint8]:
        """The frame of ``s``; the view follows ``s.p`` first."""
        from PIL import Image, ImageDraw

        self.view.follow(s.p)
        r = self.renderer
        plane = r.draw(s.trail, s.p, s.operator_has_authority, goal=s.goal, reference=s.reference)
        img = Image.new("RGB", (self.shape[1], self.shape[0]), PANEL_COLORS["panel"])
        img.paste(Image.fromarray(plane), (0, 0))
        d = ImageDraw.Draw(img)
        who = COLORS["operator"] if s.operator_has_authority else COLORS["controller"]
        d.rectangle([0, 0, self.plane - 1, self.plane - 1], outline=who, width=4)
        self._ticks(d, r)
        row, col = (int(v) for v in r.world_to_pixel(np.asarray(s.p, dtype=np.float64)))
        scale = ARROW_FULL / max(float(s.input_scale), 1e-12)
        # the stick wide underneath, the applied input thin on top: both show where they agree
        self._arrow(d, (col, row), np.asarray(s.u_h, dtype=np.float64) * scale, PANEL_COLORS["stick"], 6)
        self._arrow(d, (col, row), np.asarray(s.u_s, dtype=np.float64) * scale, PANEL_COLORS["applied"], 2)
        self._panel(d, s, who)
        if s.banner:
            w = int(d.textlength(s.banner, font=self._big))
            x0 = max(4, (self.plane - w) // 2)
            d.rectangle([x0 - 6, 8, x0 + w + 6, 32], fill=(255, 255, 255), outline=PANEL_COLORS["paused"])
            d.text((x0, 11), s.banner, fill=PANEL_COLORS["paused"], font=self._big)
        return np.asarray(img, dtype=np.uint8).copy()

    # -- parts ----------------------------------------------------------------------------------
    def _ticks(self, d: Any, r: PlaneRenderer) -> None:
        """Tick labels on the plane's bottom and left edges, at whole units (or halves)."""
        lo, hi = self.view.low, self.view.high
        step = 1.0 if self.view.side >= 3.0 else 0.5
        for axis in (0, 1):
            v = np.ceil(lo[axis] / step) * step
            while v <= hi[axis]:
                if axis == 0:
                    _, c = r.world_to_pixel(np.array([v, lo[1]]))
                    d.line([int(c), self.plane - 10, int(c), self.plane - 4], fill=COLORS["boundary"], width=1)
                    d.text((int(c) + 2, self.plane - 22), f"{v:g}", fill=PANEL_COLORS["muted"], font=self._font)
                else:
                    rr, _ = r.world_to_pixel(np.array([lo[0], v]))
                    d.line([4, int(rr), 10, int(rr)], fill=COLORS["boundary"], width=1)
                    d.text((12, int(rr) - 7), f"{v:g}", fill=PANEL_COLORS["muted"], font=self._font)
                v += step
        d.text((self.plane - 28, self.plane - 40), "p1", fill=PANEL_COLORS["muted"], font=self._font)
        d.text((34, 6), "p2", fill=PANEL_COLORS["muted"], font=self._font)

    @staticmethod
    def _arrow(d: Any, start: tuple[int, int], vec: NDArray, color: tuple[int, int, int], width: int) -> None:
        """An arrow from ``start`` (pixel ``(x, y)``) along ``vec`` (world units, ``p2`` up)."""
        if not np.all(np.isfinite(vec)):
            return
        dx, dy = float(vec[0]), -float(vec[1])
        length = float(np.hypot(dx, dy))
        if length < 2.0:
            return
        cut = length > ARROW_MAX
        if cut:
            dx, dy = dx * ARROW_MAX / length, dy * ARROW_MAX / length
            length = float(ARROW_MAX)
        x0, y0 = start
        x1, y1 = x0 + dx, y0 + dy
        d.line([x0, y0, x1, y1], fill=color, width=width)
        ux, uy = dx / length, dy / length
        h = min(8.0 + 2.0 * width, 0.5 * length)
        head = [(x1, y1), (x1 - h * ux + 0.5 * h * uy, y1 - h * uy - 0.5 * h * ux),
                (x1 - h * ux - 0.5 * h * uy, y1 - h * uy + 0.5 * h * ux)]
        d.polygon(head, fill=None if cut else color, outline=color)

    def _panel(self, d: Any, s: FrameState, who: tuple[int, int, int]) -> None:
        x, y, f, big = self.plane + 10, 8, self._font, self._big
        text, muted = PANEL_COLORS["text"], PANEL_COLORS["muted"]
        d.text((x, y), s.env_id or "SafeShare", fill=text, font=big)
        y += 22
        d.text((x, y), f"filter: {s.filter_label}", fill=text, font=f)
        y += 18
        d.text((x, y), f"t = {s.t:6.2f} s", fill=text, font=f)
        y += 24
        label = "OPERATOR" if s.operator_has_authority else f"CONTROLLER (group {int(s.authority)})"
        d.rectangle([x - 4, y - 3, x + self.panel_width - 16, y + 19], fill=who)
        d.text((x, y), label, fill=(255, 255, 255), font=big)
        y += 28
        d.text((x, y), f"region: {region_name(s.region)}", fill=text, font=f)
        y += 18
        d.text((x, y), f"margin: {s.margin:+.3f}", fill=text if s.margin >= 0 else COLORS["controller"], font=f)
        y += 18
        uh, us = np.asarray(s.u_h, dtype=np.float64), np.asarray(s.u_s, dtype=np.float64)
        d.text((x, y), f"u_h = ({uh[0]:+.2f}, {uh[1]:+.2f})", fill=PANEL_COLORS["stick"], font=f)
        y += 18
        d.text((x, y), f"u_s = ({us[0]:+.2f}, {us[1]:+.2f})", fill=PANEL_COLORS["applied"], font=f)
        y += 28
        d.text((x, y), "legend", fill=muted, font=f)
        y += 18
        items = [
            ("admissible set P_a", COLORS["admissible"], "box"), ("outside P_a / obstacle", COLORS["forbidden"], "box"),
            ("trail", COLORS["trail"], "line"), ("p, operator in charge", COLORS["operator"], "disc"),
            ("p, controller in charge", COLORS["controller"], "disc"), ("goal", COLORS["goal"], "cross"),
            ("reference p_r", COLORS["reference"], "disc"), ("stick u_h", PANEL_COLORS["stick"], "line"),
            ("applied u_s", PANEL_COLORS["applied"], "line"),
        ]
        for name, color, kind in items:
            if y > self.plane - 16:
                break
            if kind == "box":
                d.rectangle([x, y + 2, x + 14, y + 12], fill=color, outline=COLORS["boundary"])
            elif kind == "line":
                d.line([x, y + 7, x + 14, y + 7], fill=color, width=3)
            elif kind == "disc":
                d.ellipse([x + 2, y + 2, x + 12, y + 12], fill=color)
            else:
                d.line([x + 2, y + 2, x + 12, y + 12], fill=color, width=2)
                d.line([x + 2, y + 12, x + 12, y + 2], fill=color, width=2)
            d.text((x + 22, y), name, fill=text, font=f)
            y += 17


def view_region(env: Any) -> tuple[NDArray, NDArray]:
    """The region a :class:`~safeshare_env.SafeShareEnv`'s frame fits at the start: the set's
    bounding box, cut to the start region widened by half its size on each side (Obstacle-v0's
    outer box is 20 wide, its start region 3)."""
    lo, hi = env.start_region
    ext = 0.5 * (hi - lo)
    blo, bhi = env.set.outer.bounding_box()
    vlo, vhi = np.maximum(blo, lo - ext), np.minimum(bhi, hi + ext)
    if np.any(vhi <= vlo):
        vlo, vhi = lo, hi
    return vlo, vhi


def frame_state(env: Any, banner: str | None = None) -> FrameState:
    """What the frame of ``env`` (a :class:`~safeshare_env.SafeShareEnv`) shows now, from its
    state and the ``info`` of its last step (kept while a ``render_mode`` is set)."""
    n, last = env.n, env._last_info
    p, v = env.state[:n], env.state[n:]
    info = env.task.info(env.t, p, v, env.goal)
    zero = np.zeros(n)
    law = env.input_law
    region = last.get("region") if law is not None else None
    return FrameState(
        p=p.copy(), trail=np.array(env._trail, dtype=np.float64).reshape(-1, n), authority=int(env._last_authority),
        t=float(env.t), u_h=np.asarray(last.get("u_h", zero), dtype=np.float64),
        u_s=np.asarray(last.get("u_s", zero), dtype=np.float64), input_scale=float(env.input_scale),
        margin=float(env.set.margin(p)), region=None if region is None else int(region),
        env_id=env.spec.id if env.spec is not None else type(env).__name__,
        filter_label="none" if law is None else str(getattr(law, "label", law.name)),
        goal=info.get("goal"), reference=info.get("reference"), banner=banner,
    )


def env_frame(env: Any, banner: str | None = None) -> NDArray[np.uint8]:
    """The frame of ``env`` now (its :class:`FrameRenderer` is built at the first call).

    Raises:
        ValueError: ``env.n != 2``.
    """
    if env.n != 2:
        raise ValueError(f"rendering draws the plane: it needs n = 2, got n = {env.n}")
    if env._renderer is None:
        env._renderer = FrameRenderer(env.set, FollowView(*view_region(env)))
    return env._renderer.draw(frame_state(env, banner))

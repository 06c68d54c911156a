"""The evaluation's figures, drawn one way (matplotlib, Agg backend).

Conventions of every figure here:

- one colour and one marker per filter, the same in every figure (:func:`filter_style`:
  :data:`FILTER_STYLES` for the default benchmark's labels, a stable pick for any other);
- legends outside the axes (they never cover a wall or a path);
- planes fitted to ``P_a`` (:func:`fit_view`): a side where ``P_a`` has a wall shows the wall and
  a strip of the outside; an open side shows the env's region of play; walls and obstacles are
  drawn exactly (polygons clipped to the view, :func:`draw_admissible_set`), the goal and the
  reference are marked, and how far a violating path went outside ``P_a`` is written on its
  panel (:func:`violation_note`);
- rates in ``[0, 1]`` with 95% Wilson intervals (:func:`wilson_interval`), fractions with
  ``mean ± std`` clipped to ``[0, 1]``, non-negative metrics with error bars clipped at 0;
- a log (or symlog) axis where the values span more than :data:`LOG_SPAN` (:func:`choose_scale`);
- units on the axes, a title, a tight layout, :data:`DPI` dots per inch.

The builders (:func:`paths_figure`, :func:`metrics_figure`, :func:`authority_figure`,
:func:`plane_paths_figure`) return the :class:`~matplotlib.figure.Figure` before it is saved,
so the tests can check what it shows; :func:`save_figure` writes and closes it.
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import FixedLocator  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402
from numpy.typing import ArrayLike, NDArray  # noqa: E402
from scipy import stats  # noqa: E402

__all__ = [
    "DPI",
    "FILTER_COLORS",
    "FILTER_STYLES",
    "LOG_SPAN",
    "BAR_PANELS",
    "Panel",
    "Curve",
    "filter_color",
    "filter_marker",
    "filter_style",
    "filter_linestyle",
    "save_figure",
    "wilson_interval",
    "choose_scale",
    "clip_polygon",
    "admissible_polygons",
    "draw_admissible_set",
    "fit_view",
    "violation_depth",
    "violation_note",
    "plane_paths_figure",
    "paths_figure",
    "metrics_figure",
    "authority_figure",
]

#: dots per inch of every saved PNG (a paper's column figure at 150 dpi is sharp in print and light)
DPI = 150
#: a metric panel takes a log (symlog) axis when its largest |value| exceeds its smallest non-zero one by this
LOG_SPAN = 30.0
#: colour and marker of the default benchmark's filters, the same in every figure
FILTER_STYLES: dict[str, tuple[str, str]] = {
    "none": ("#d62728", "X"),
    "state": ("#2ca02c", "o"),
    "state[release=predictive]": ("#17becf", "^"),
    "state[release=dwell]": ("#bcbd22", "v"),
    "output": ("#1f77b4", "s"),
    "output[release=predictive]": ("#8c564b", "D"),
    "cbf": ("#9467bd", "P"),
    "projection": ("#ff7f0e", "*"),
}
#: colours of the filters (the colour of :data:`FILTER_STYLES`)
FILTER_COLORS: dict[str, str] = {k: c for k, (c, _) in FILTER_STYLES.items()}
#: the colours and markers another label draws from (a stable hash of the label picks the first it tries)
_EXTRA_COLORS = ("#e377c2", "#7f7f7f", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd",
                 "#e6550d", "#31a354", "#756bb1", "#636363")
_EXTRA_MARKERS = ("h", "p", "<", ">", "d", "8", "H", "1")
#: the configuration's coordinates (the model (16) has no physical units)
P_LABELS = ("position $p_1$", "position $p_2$")


def _stable_index(label: str, k: int) -> int:
    import zlib

    return zlib.crc32(label.encode()) % k


def filter_style(label: str, labels: Sequence[str] = ()) -> tuple[str, str]:
    """``(colour, marker)`` of filter ``label``, the same in every figure: :data:`FILTER_STYLES`
    for the default benchmark's labels; another label (e.g. ``state[eps=0.04]``) takes the
    colour and marker a stable hash of it picks, or, if another of ``labels`` (the figure's
    labels, in order) already has that colour, the next free one, so a figure never shows two
    filters alike."""
    if label in FILTER_STYLES:
        return FILTER_STYLES[label]
    order = list(dict.fromkeys([*labels, label]))
    taken_c = {FILTER_STYLES[f][0] for f in order if f in FILTER_STYLES}
    taken_m = {FILTER_STYLES[f][1] for f in order if f in FILTER_STYLES}
    for f in order:
        if f in FILTER_STYLES:
            continue
        ci, mi = _stable_index(f, len(_EXTRA_COLORS)), _stable_index(f[::-1], len(_EXTRA_MARKERS))
        colours = [_EXTRA_COLORS[(ci + j) % len(_EXTRA_COLORS)] for j in range(len(_EXTRA_COLORS))]
        markers = [_EXTRA_MARKERS[(mi + j) % len(_EXTRA_MARKERS)] for j in range(len(_EXTRA_MARKERS))]
        style = (next((c for c in colours if c not in taken_c), colours[0]),
                 next((m for m in markers if m not in taken_m), markers[0]))
        if f == label:
            return style
        taken_c.add(style[0])
        taken_m.add(style[1])
    raise AssertionError("unreachable: label is in order")


def filter_color(label: str, labels: Sequence[str] = ()) -> str:
    """The colour of :func:`filter_style`."""
    return filter_style(label, labels)[0]


def filter_marker(label: str, labels: Sequence[str] = ()) -> str:
    """The marker of :func:`filter_style`."""
    return filter_style(label, labels)[1]


def _line_width(j: int, label: str, labels: Sequence[str]) -> float:
    """Filters drawn first are drawn wider, so a later path on top of an earlier one leaves it
    visible on both sides (identical paths show as one cased line)."""
    if label == "none":
        return 1.2
    k = [f for f in labels if f != "none"].index(label) if label in labels else 0
    return max(2.6 - 0.45 * k, 0.9)


def filter_linestyle(label: str) -> str:
    """Dash-dot for the unfiltered run (the paper's h-loop), solid for every filter."""
    return "-." if label == "none" else "-"


def save_figure(fig: Figure, path: Path, dpi: int = DPI, formats: Sequence[str] = ("png",), **layout: Any) -> Path:
    """Lay ``fig`` out tightly, save it as ``path`` (and as ``path`` with each suffix of
    ``formats`` after the first, e.g. ``("png", "pdf")``), close it; return ``path``.

    ``layout`` goes to ``tight_layout`` for a figure without a layout engine (a figure made with
    ``layout="constrained"`` keeps its own). The bounding box is the drawn artists', so a legend
    outside the axes is kept whole.
    """
    path = Path(path)
    if fig.get_layout_engine() is None:
        fig.tight_layout(**layout)
    for i, fmt in enumerate(formats):
        target = path if i == 0 else path.with_suffix(f".{fmt}")
        fig.savefig(target, dpi=dpi, bbox_inches="tight", pad_inches=0.04)
    plt.close(fig)
    return path


# -- rates and scales ----------------------------------------------------------------------------
def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial rate (95% for ``z = 1.96``), inside ``[0, 1]``:
    ``scipy.stats.binomtest(successes, trials).proportion_ci(method="wilson")`` at the confidence
    level of ``z``; ``(0, 1)`` for no trials.

    Unlike ``mean ± std`` it never leaves ``[0, 1]`` and is not empty at 0 or 1 successes.

    Raises:
        ValueError: ``trials < 0``, ``successes`` outside ``[0, trials]`` or not a whole number,
            or ``z <= 0``.
    """
    if trials < 0 or not 0 <= successes <= trials or successes != int(successes):
        raise ValueError(f"need whole 0 <= successes <= trials, got successes={successes}, trials={trials}")
    if z <= 0:
        raise ValueError(f"z must be > 0, got {z}")
    if trials == 0:
        return 0.0, 1.0
    level = float(2.0 * stats.norm.cdf(z) - 1.0)
    ci = stats.binomtest(int(successes), int(trials)).proportion_ci(confidence_level=level, method="wilson")
    lo = 0.0 if successes == 0 else max(0.0, float(ci.low))  # exact ends (no round-off past the rate)
    hi = 1.0 if successes == trials else min(1.0, float(ci.high))
    return lo, hi


def choose_scale(values: ArrayLike, span: float = LOG_SPAN, decades: float = 4.0) -> tuple[str, dict[str, float]]:
    """``("linear" | "log" | "symlog", kwargs of set_yscale)`` for a panel showing ``values``.

    Linear unless the largest non-zero magnitude exceeds the smallest by more than ``span``; then
    ``log`` if every value is positive, else ``symlog`` (zeros and negative values stay on the
    axis), linear within the smallest non-zero magnitude but at most ``decades`` below the
    largest (round-off such as 1e-15 then sits at 0 instead of stretching the axis).
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    mag = np.abs(v[v != 0])
    if mag.size == 0 or mag.max() <= span * mag.min():
        return "linear", {}
    if np.all(v > 0):
        return "log", {}
    return "symlog", {"linthresh": float(max(mag.min(), mag.max() * 10.0 ** -decades))}


from .plane import (  # noqa: E402  (the plane's drawing, re-exported: figures.fit_view etc.)
    OUTSIDE_COLOR,
    _outside_view,
    admissible_polygons,
    clip_polygon,
    draw_admissible_set,
    fit_view,
    violation_depth,
    violation_note,
)


# -- paths in the plane ----------------------------------------------------------------------------
@dataclass
class Curve:
    """One path of a plane figure: ``path`` ``(k, 2)``, its legend ``label``, matplotlib ``style``
    and the violating inner steps the env counted (its depth is measured on ``path``); ``short``
    names it in the notes on the panel (default: ``label``)."""

    label: str
    path: NDArray
    violating_inner_steps: int
    style: dict[str, Any]
    short: str | None = None

    @property
    def name(self) -> str:
        """The curve's name in the notes on the panel."""
        return self.short or self.label


def _draw_marks(ax: Any, start: NDArray | None, goal: NDArray | None, goal_radius: float | None,
                reference: NDArray | None) -> None:
    if reference is not None and len(reference):
        ax.plot(reference[:, 0], reference[:, 1], color="0.25", ls=(0, (1, 1.5)), lw=1.0, zorder=2)
    if goal is not None:
        if goal_radius:
            ax.add_patch(Circle(goal, goal_radius, facecolor="#ffd70055", edgecolor="#8a6d00", lw=0.6, zorder=2))
        ax.plot(goal[0], goal[1], marker="*", ms=10, color="#ffd700", mec="k", mew=0.7, ls="none", zorder=6)
    if start is not None:
        ax.plot(start[0], start[1], marker="o", ms=7, color="k", mec="white", mew=0.8, ls="none", zorder=6)


def _mark_handles(start: bool, goal: bool, reference: bool) -> list[Line2D]:
    h = []
    if start:
        h.append(Line2D([], [], marker="o", ms=7, color="k", mec="white", ls="none", label="start"))
    if goal:
        h.append(Line2D([], [], marker="*", ms=12, color="#ffd700", mec="k", ls="none", label="goal (disc: success radius)"))
    if reference:
        h.append(Line2D([], [], color="0.25", ls=(0, (1, 1.5)), lw=1.0, label="task reference $p_d(t)$"))
    return h


def _panel(ax: Any, aset: Any, view: Sequence[float], curves: Sequence[Curve], title: str,
           start: NDArray | None, goal: NDArray | None, goal_radius: float | None,
           reference: NDArray | None, fontsize: float, wrap: int = 64) -> None:
    draw_admissible_set(ax, aset, view)
    notes, clean, away = [], [], []
    for k, c in enumerate(curves):
        ax.plot(c.path[:, 0], c.path[:, 1], zorder=3 + 0.01 * k, **c.style)
        note = violation_note(c.name, violation_depth(aset, c.path), c.violating_inner_steps)
        if note:
            notes.append(note)
        else:
            clean.append(c.name)
            if _outside_view(c.path, view):
                away.append(c.name)
    if clean:
        notes.append(f"{', '.join(clean) if len(clean) < len(curves) else 'every path'}: 0 violating inner steps"
                     + ("; beyond the view they stay inside $P_a$" if away else ""))
    _draw_marks(ax, start, goal, goal_radius, reference)
    lines = [title] + [textwrap.fill(n, wrap, subsequent_indent="  ") for n in notes]
    ax.set_title("\n".join(lines), fontsize=fontsize, loc="left")
    ax.set_xlabel(P_LABELS[0])
    ax.set_ylabel(P_LABELS[1])


def plane_paths_figure(
    aset: Any,
    curves: Sequence[Curve],
    region: tuple[ArrayLike, ArrayLike],
    title: str,
    start: ArrayLike | None = None,
    goal: ArrayLike | None = None,
    reference: ArrayLike | None = None,
    figsize: tuple[float, float] = (5.6, 5.8),
) -> Figure:
    """One plane with ``curves`` over ``P_a`` (the paper's Fig. 2 and 3): the view fitted by
    :func:`fit_view` to ``P_a``, ``region`` and the paths inside it, the start, goal and reference
    marked, each violating curve's depth on the panel, the legend below the axes."""
    pts = [c.path for c in curves]
    if reference is not None:
        pts.append(np.asarray(reference, dtype=np.float64))
    view = fit_view(aset, region, np.vstack(pts))
    ref = None if reference is None else np.asarray(reference, dtype=np.float64)
    st = None if start is None else np.asarray(start, dtype=np.float64)
    gl = None if goal is None else np.asarray(goal, dtype=np.float64)
    handles = [Line2D([], [], **c.style, label=c.label) for c in curves]
    handles += _mark_handles(st is not None, gl is not None, ref is not None)
    handles.append(Rectangle((0, 0), 1, 1, facecolor=OUTSIDE_COLOR, edgecolor="k", lw=0.8, label="outside $P_a$"))
    # a tight layout above a strip kept for the legend: constrained layout with the equal aspect let the
    # legend run into the x label
    strip = (0.2 * -(-len(handles) // 2) + 0.1) / figsize[1]
    fig, ax = plt.subplots(figsize=figsize)
    fig.set_layout_engine("tight", rect=(0.0, strip, 1.0, 1.0))
    _panel(ax, aset, view, curves, title, st, gl, None, ref, fontsize=9)
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=2, fontsize=8, frameon=False)
    return fig


def paths_figure(
    env_id: str,
    episodes: Mapping[str, Mapping[str, Any]],
    filters: Sequence[str],
    env_kwargs: Mapping[str, Any] | None = None,
    label: Callable[[str], str] = str,
) -> Figure:
    """The report's paths: one panel per operator, the path of every filter over ``P_a``.

    Args:
        env_id: a registered planar SafeShare env (its set, region of play, goal and reference
            are read from a fresh unfiltered instance, reset with each episode's seed).
        episodes: ``{operator: {filter label: EpisodeResult}}`` (one episode each, same seed).
        filters: the filter labels, in legend order.
        env_kwargs: the evaluation's extra ``gym.make`` arguments.
        label: the operator's name on its panel.

    Raises:
        ValueError: no operators, a missing (operator, filter) episode, or a non-planar env.
    """
    import gymnasium as gym

    if not episodes:
        raise ValueError("paths_figure needs at least one operator's episodes")
    base = gym.make(env_id, **dict(env_kwargs or {})).unwrapped
    if base.n != 2:
        raise ValueError(f"{env_id} has n = {base.n}: paths are drawn in the plane (n = 2)")
    aset, task = base.set, base.task
    marks: dict[str, tuple[NDArray | None, NDArray | None]] = {}
    pts = []
    for op, by_f in episodes.items():
        missing = [f for f in filters if f not in by_f]
        if missing:
            raise ValueError(f"no episode of operator {op!r} under filter(s) {missing}")
        r0 = by_f[filters[0]]
        _, info = base.reset(seed=int(r0.seed))
        goal = None if info.get("goal") is None else np.asarray(info["goal"], dtype=np.float64)
        ref = None
        if getattr(task, "tracking", False):
            T = max(by_f[f].steps * by_f[f].dt for f in filters)
            ref = np.array([task.reference(t)[0] for t in np.linspace(0.0, T, 361)])
        marks[op] = (goal, ref)
        pts += [np.asarray(by_f[f].positions, dtype=np.float64) for f in filters if f != "none"]
        pts += [x[None, :] for x in (goal,) if x is not None] + ([ref] if ref is not None else [])
    view = fit_view(aset, base.start_region, np.vstack(pts))
    ops = list(episodes)
    cols = min(len(ops), 4)
    rows = -(-len(ops) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.9 * cols, 4.6 * rows), squeeze=False, layout="constrained")
    radius = getattr(task, "success_radius", None)
    for ax, op in zip(axes.ravel(), ops):
        by_f = episodes[op]
        curves = [
            Curve(f, np.asarray(by_f[f].positions, dtype=np.float64), int(np.sum(by_f[f].violations)),
                  dict(color=filter_color(f, filters), ls=filter_linestyle(f), lw=_line_width(j, f, filters),
                       marker=filter_marker(f, filters), markevery=[-1], ms=6, mec="k", mew=0.5))
            for j, f in enumerate(filters)
        ]
        goal, ref = marks[op]
        _panel(ax, aset, view, curves, f"{label(op)} (episode {by_f[filters[0]].episode}, seed {by_f[filters[0]].seed})",
               curves[0].path[0], goal, radius, ref, fontsize=7.5)
    for ax in axes.ravel()[len(ops):]:
        ax.axis("off")
    handles = [Line2D([], [], color=filter_color(f, filters), ls=filter_linestyle(f), lw=_line_width(j, f, filters),
                      marker=filter_marker(f, filters), ms=6, mec="k", mew=0.5, label=f"{f} (marker: end)")
               for j, f in enumerate(filters)]
    handles += _mark_handles(True, any(g is not None for g, _ in marks.values()), any(r is not None for _, r in marks.values()))
    handles.append(Rectangle((0, 0), 1, 1, facecolor=OUTSIDE_COLOR, edgecolor="k", lw=0.8, label="outside $P_a$"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 9), fontsize=8, frameon=False)
    fig.suptitle(f"{env_id}: paths per operator and filter, of the episode whose unfiltered run violated most "
                 "(else where the filters intervened most; view fitted to $P_a$)", fontsize=10)
    return fig


# -- metric panels -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Panel:
    """A bar panel of :func:`metrics_figure`.

    ``key``: the record's metric (``key + "_mean"`` / ``"_std"``; for ``kind = "rate"`` the
    record's ``key`` itself); ``kind``: ``"mean"`` (a non-negative mean ± std, error bars clipped
    at 0), ``"signed"`` (mean ± std), ``"fraction"`` (mean ± std clipped to [0, 1]) or ``"rate"``
    (a rate over episodes with its Wilson interval); ``mark_zero``: write "0" on zero bars.
    """

    key: str
    title: str
    ylabel: str
    kind: str = "mean"
    mark_zero: bool = False


#: the panels of :func:`metrics_figure`, in order (a panel whose metric the records lack is left out;
#: "task" is the success rate of a goal task or the tracking RMSE of a tracking task)
BAR_PANELS: tuple[Panel, ...] = (
    Panel("violating_inner_steps_per_episode", "violations", "violating inner steps / episode", mark_zero=True),
    Panel("failure_rate", "episodes violating (95% Wilson)", "fraction of episodes", "rate", mark_zero=True),
    Panel("controller_time_fraction", "controller authority", "fraction of time", "fraction"),
    Panel("authority_switches_per_min", "authority switches (chatter)", "switches / min"),
    Panel("mean_intervention_length", "intervention length", "mean controller interval (s)"),
    Panel("intrusiveness", "intrusiveness", "mean $\\|u_s - u_h\\|$ (input units)"),
    Panel("input_smoothness", "input smoothness", "mean $\\|\\Delta u_s\\|$ / dt (input units / s)"),
    Panel("return", "return", "sum of rewards", "signed"),
    Panel("task", "task", ""),
    Panel("path_deviation", "deviation from intended path", "mean $\\|p - p_{none}\\|$ (position units)"),
    Panel("compute_us_per_inner_step", "compute (filter + integration, warm)", "µs / inner step"),
)

_SUCCESS = Panel("success_rate", "task: success (95% Wilson)", "fraction of episodes", "rate", mark_zero=True)
_RMSE = Panel("tracking_rmse", "task: tracking RMSE", "RMSE of $\\|p - p_d\\|$ (position units)")


def _has(rec: Mapping[str, Any], panel: Panel) -> bool:
    key = panel.key if panel.kind == "rate" else f"{panel.key}_mean"
    return key in rec


def _bar_values(rec: Mapping[str, Any], panel: Panel) -> tuple[float, float, float]:
    """``(value, low, high)`` of one bar (NaN when the record has none)."""
    if panel.kind == "rate":
        rate = rec.get(panel.key)
        n = int(rec["episodes"])
        if rate is None or n == 0:
            return (np.nan,) * 3
        k = int(rec["episodes_violating"]) if panel.key == "failure_rate" else int(round(rate * n))
        lo, hi = wilson_interval(k, n)
        return float(rate), lo, hi
    m, s = rec.get(f"{panel.key}_mean"), rec.get(f"{panel.key}_std")
    if m is None:
        return (np.nan,) * 3
    s = 0.0 if s is None else float(s)
    lo, hi = m - s, m + s
    if panel.kind in ("mean", "fraction"):
        lo = max(lo, 0.0)
    if panel.kind == "fraction":
        lo, hi = min(max(lo, 0.0), 1.0), min(max(hi, 0.0), 1.0)
    return float(m), float(lo), float(hi)


def _symlog_ticks(values: NDArray, linthresh: float, most: int = 6) -> list[float]:
    """The ticks of a symlog axis: 0 and the decades above ``linthresh`` (the decade at
    ``linthresh`` itself would sit on top of the 0 label), of either sign as the values need,
    thinned to at most ``most`` a side."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    ticks = [0.0]
    first = int(np.floor(np.log10(linthresh))) + 1
    for sign in (1.0, -1.0):
        big = np.max(sign * v, initial=0.0)
        if big <= 0:
            continue
        decades = list(range(first, int(np.ceil(np.log10(big))) + 1))
        step = -(-len(decades) // most) if decades else 1
        ticks += [sign * 10.0 ** d for d in decades[::step]]
    return sorted(ticks)


def metrics_figure(
    records: Sequence[Mapping[str, Any]],
    env_id: str,
    operators: Sequence[str],
    filters: Sequence[str],
    episodes: int,
    label: Callable[[str], str] = str,
    panels: Sequence[Panel] = BAR_PANELS,
) -> Figure:
    """Bar panels of ``env_id``'s records: one group per operator, one bar per filter.

    Rates (``kind = "rate"``) have 95% Wilson intervals and an axis ``[0, 1]``; fractions
    ``mean ± std`` clipped to ``[0, 1]``; other non-negative metrics error bars clipped at 0; a
    panel whose values span more than :data:`LOG_SPAN` takes a log (symlog) axis.

    Raises:
        ValueError: a missing (operator, filter) record of ``env_id``.
    """
    recs = {(r["operator"], r["filter"]): r for r in records if r["env"] == env_id}
    missing = [(o, f) for o in operators for f in filters if (o, f) not in recs]
    if missing:
        raise ValueError(f"no record of {env_id} for (operator, filter) {missing}")
    goal = any(r.get("success_rate") is not None for r in recs.values())
    chosen = []
    for p in panels:
        if p.key == "task":
            p = _SUCCESS if goal else _RMSE
        if all(_has(recs[(o, f)], p) for o in operators for f in filters):
            chosen.append(p)
    cols = 4 if len(chosen) > 9 else 3
    rows = -(-len(chosen) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.3 * cols, 3.1 * rows), squeeze=False, layout="constrained")
    x = np.arange(len(operators))
    w = 0.8 / len(filters)
    for ax, p in zip(axes.ravel(), chosen):
        vals = np.array([[_bar_values(recs[(o, f)], p) for o in operators] for f in filters])  # (F, O, 3)
        m, lo, hi = vals[..., 0], vals[..., 1], vals[..., 2]
        for j, f in enumerate(filters):
            xs = x + (j - (len(filters) - 1) / 2) * w
            err = np.array([m[j] - lo[j], hi[j] - m[j]])
            err = np.where(np.isfinite(err), err, 0.0)
            ax.bar(xs, m[j], w, yerr=err, capsize=2, color=filter_color(f, filters), label=f,
                   error_kw=dict(lw=0.8, ecolor="0.15"))
            zero = xs[m[j] == 0]
            if p.mark_zero and len(zero):  # the filter's marker on the axis: a zero bar (no "0" texts to collide)
                ax.plot(zero, np.zeros(len(zero)), ls="none", marker=filter_marker(f, filters), ms=4,
                        color=filter_color(f, filters), mec="k", mew=0.4, clip_on=False, zorder=4)
        if p.kind in ("rate", "fraction"):
            ax.set_ylim(0.0, 1.05)
        else:
            scale, kw = choose_scale(m)
            if scale != "linear":
                ax.set_yscale(scale, **kw)
            if scale == "log":
                pos = np.concatenate([m[np.isfinite(m) & (m > 0)], hi[np.isfinite(hi) & (hi > 0)]])
                low = np.concatenate([m[np.isfinite(m) & (m > 0)], lo[np.isfinite(lo) & (lo > 0)]])
                ax.set_ylim(low.min() / 2.0, pos.max() * 2.0)
            if p.kind == "mean" and scale != "log":
                ax.set_ylim(bottom=0.0)
            if scale == "symlog":
                ax.yaxis.set_major_locator(FixedLocator(_symlog_ticks(np.concatenate([lo, m, hi]), kw["linthresh"])))
        ax.set_xticks(x)
        # upright labels, each under its group: slanted ones run into each other (many operators) or into
        # the y tick labels (the first operator's, slanting left)
        ax.set_xticklabels([label(o) for o in operators], rotation=90, ha="center", fontsize=7)
        ax.set_title(p.title + ("" if ax.get_yscale() == "linear" else f" ({ax.get_yscale()} axis)")
                     + ("\nmarker on the axis: 0" if p.mark_zero and np.any(m == 0) else ""), fontsize=9)
        ax.set_ylabel(p.ylabel, fontsize=7.5)
        ax.tick_params(axis="y", labelsize=7)
        ax.grid(axis="y", lw=0.3, alpha=0.6)
        ax.set_axisbelow(True)
    for ax in axes.ravel()[len(chosen):]:
        ax.axis("off")
    handles = [Line2D([], [], color=filter_color(f, filters), lw=6, marker=filter_marker(f, filters), ms=5, mec="k",
                      mew=0.4, label=f) for f in filters]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(filters), fontsize=8, frameon=False)
    fig.suptitle(f"{env_id}: mean over {episodes} episodes; error bars: std over episodes "
                 "(clipped to the metric's range), rates: 95% Wilson interval", fontsize=10)
    return fig


# -- authority timeline ------------------------------------------------------------------------------
def authority_figure(
    rows: Sequence[tuple[str, str, float, float, Sequence[tuple[float, float]]]],
    filters: Sequence[str],
    title: str,
    idle: Sequence[str] = (),
) -> Figure:
    """The authority timeline: per row ``(label, filter, duration s, shortest visible span s,
    controller intervals [(start, end)] s)`` a grey bar (operator) with the controller's
    intervals in the filter's colour; ``idle`` names the runs left out because the operator had
    authority throughout (written under the title).

    Raises:
        ValueError: no rows.
    """
    if not rows:
        raise ValueError("authority_figure needs at least one row")
    fig, ax = plt.subplots(figsize=(9.5, 0.32 * len(rows) + 1.3 + 0.13 * (len("; ".join(idle)) // 110 + 1) * bool(idle)),
                           layout="constrained")
    T = 0.0
    for i, (_, f, dur, shortest, spans) in enumerate(rows):
        T = max(T, dur)
        ax.broken_barh([(0, dur)], (i - 0.4, 0.8), color="#e6e6e6")
        ax.broken_barh([(a, max(b - a, shortest)) for a, b in spans], (i - 0.4, 0.8), color=filter_color(f, filters))
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([r[0] for r in rows], fontsize=7)
    ax.set_xlim(0, T)
    ax.set_ylim(len(rows) - 0.5, -0.5)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("operator / filter", fontsize=8)
    note = "" if not idle else "\n" + textwrap.fill(
        "not shown, the operator in authority throughout: " + "; ".join(idle), 110)
    ax.set_title(title + note, fontsize=8 if idle else 10, loc="left")
    shown = list(dict.fromkeys(r[1] for r in rows))
    handles = [Rectangle((0, 0), 1, 1, color="#e6e6e6", label="operator in authority")]
    handles += [Rectangle((0, 0), 1, 1, color=filter_color(f, filters), label=f"controller ({f})") for f in shown]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 6), fontsize=8, frameon=False)
    return fig

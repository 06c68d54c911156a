"""Reproduction of the paper's figures 1-3 and a ``paper.md`` with each curve's figures.

``python evaluate.py paper --out DIR`` writes ``fig1`` (safe, hysteresis and danger sets of the
square example, ``b1 = 1, b2 = 2``), ``fig2`` (paths of (16)+(17)), ``fig3`` (paths of (16)+(18)
with the circle), each as ``.png`` and ``.pdf``, and ``paper.md`` / ``paper.json``. The paths are
drawn by :func:`~.figures.plane_paths_figure`: the view fitted to ``P_a``, the start (and Fig. 3's
reference circle) marked, how far the h-loop went outside ``P_a`` written on the panel, the
legend below the axes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

import agents  # noqa: E402  (the scripted tracking human of Section V-B)
from safeshare_env.filters import FILTERS, SharedControlLaw  # noqa: E402
from safeshare_env.sets import AdmissibleSet, square_example  # noqa: E402
from safeshare_env.system import paper_system_16  # noqa: E402

from .episodes import run_episode  # noqa: E402
from .figures import FILTER_COLORS, Curve, plane_paths_figure, save_figure, violation_depth  # noqa: E402

__all__ = ["fig1", "fig1_figure", "run_path", "paths_figure", "fig2", "fig2_title", "fig3", "write_paper_report",
           "FIG2_HUMAN", "FIG2_START"]

# Fig. 3's human is agents' ``circle_tracker``: feed-forward plus PD(25, 10) on the reference.

#: the paper's legend and line style of each curve (red dash-dotted, green dotted, blue dashed),
#: in the report's colour of each filter
CURVES = {
    None: dict(color=FILTER_COLORS["none"], ls="-.", lw=1.5, label="h-loop, state feedback (unfiltered)"),
    "state": dict(color=FILTER_COLORS["state"], ls=":", lw=2.6, label="s-loop, state feedback"),
    "output": dict(color=FILTER_COLORS["output"], ls="--", lw=1.5, label="s-loop, output feedback"),
}
#: each curve's name in the notes on the panel
SHORT = {None: "h-loop", "state": "s-loop (state)", "output": "s-loop (output)"}
#: the paper's figures are saved in these formats (the report embeds the PNG)
FORMATS = ("png", "pdf")
#: Fig. 1's colours of the regions (5)
REGION_COLORS = ("#59b359", "#f2d94e", "#d9493f")


def fig1_figure(velocities: tuple[tuple[float, float], ...] = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (-0.5, 2.0))) -> Figure:
    """Fig. 1: regions (5) of the square ``|p_i| <= 3`` for several velocities, ``b1 = 1, b2 = 2``."""
    A = AdmissibleSet(*square_example(3.0))
    law = SharedControlLaw(paper_system_16(), A, 0.005, b1=1.0, b2=2.0, eps=0.05, guard=False)  # (5) as printed
    g = np.linspace(-3.0, 3.0, 301)
    P1, P2 = np.meshgrid(g, g)
    pts = np.stack([P1.ravel(), P2.ravel()], axis=1)
    cmap = matplotlib.colors.ListedColormap(list(REGION_COLORS))
    fig, axes = plt.subplots(1, len(velocities), figsize=(2.9 * len(velocities), 3.4), squeeze=False)
    axes = axes[0]
    for ax, vel in zip(axes, velocities):
        codes = law.classify(pts, np.tile(vel, (len(pts), 1))).reshape(P1.shape)
        ax.imshow(codes, origin="lower", extent=(-3, 3, -3, 3), cmap=cmap, vmin=0, vmax=2, interpolation="nearest")
        ax.set_title(f"$\\dot p$ = ({vel[0]:g}, {vel[1]:g})", fontsize=9)
        ax.set_xlabel("position $p_1$")
        ax.set_aspect("equal")
    axes[0].set_ylabel("position $p_2$")
    handles = [matplotlib.patches.Patch(color=c, label=l) for c, l in zip(cmap.colors, ("safe", "hysteresis", "danger"))]
    fig.suptitle("Fig. 1: safe, hysteresis and danger sets (5) of the square $|p_i| \\leq 3$ (b1 = 1, b2 = 2)", fontsize=10)
    fig.tight_layout()
    # right of the axes (the saved picture's box is the drawn artists': the legend is kept whole)
    fig.legend(handles=handles, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8, frameon=False)
    return fig


def fig1(out: Path, velocities: tuple[tuple[float, float], ...] = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (-0.5, 2.0))) -> Path:
    """Fig. 1 (:func:`fig1_figure`) saved as ``out/fig1.png`` (and ``.pdf``)."""
    return save_figure(fig1_figure(velocities), out / "fig1.png", formats=FORMATS)


@dataclass
class PathResult:
    """One curve of Fig. 2 or Fig. 3."""

    safety_filter: str | None
    path: NDArray
    inner_steps: int
    violating_inner_steps: int
    intervened_steps: int
    steps: int
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def intervention_fraction(self) -> float:
        return self.intervened_steps / max(self.steps, 1)


class _Human:
    """A scripted human ``human(env, obs, k)`` (``k``: the step) as an operator."""

    def __init__(self, env: gym.Env, human: Callable[[gym.Env, NDArray, int], NDArray]) -> None:
        self.env, self.human, self.k = env, human, 0

    def predict(self, obs: NDArray, deterministic: bool = True) -> tuple[NDArray, None]:
        action = self.human(self.env, obs, self.k)
        self.k += 1
        return action, None


def run_path(
    env_id: str,
    safety_filter: str | None,
    human: Callable[[gym.Env, NDArray, int], NDArray],
    seed: int,
    steps: int,
    filter_kwargs: dict[str, Any] | None = None,
    reset_options: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> PathResult:
    """Run ``human(env, obs, k)`` for ``steps`` steps; record the path at every step end (every dt)."""
    env = gym.make(env_id, safety_filter=safety_filter, filter_kwargs=filter_kwargs, max_episode_steps=steps, **env_kwargs)
    ep = run_episode(env, _Human(env, human), seed, max_steps=steps, options=reset_options, trace=True)
    return PathResult(safety_filter, np.array(ep.trace.positions), ep.inner_steps, ep.violating_inner_steps,
                      ep.intervened_steps, ep.steps)


def paths_figure(env_id: str, results: list[PathResult], title: str, reference: NDArray | None = None,
                 **env_kwargs: Any) -> Figure:
    """The paths of ``results`` over ``env_id``'s ``P_a``, each in the paper's style (:data:`CURVES`),
    the view fitted to ``P_a`` and the env's region of play, the start marked (and ``reference``
    drawn, if given), each violating curve's depth on the panel."""
    base = gym.make(env_id, **env_kwargs).unwrapped
    curves = [Curve(CURVES[r.safety_filter]["label"], r.path, r.violating_inner_steps,
                    {k: v for k, v in CURVES[r.safety_filter].items() if k != "label"}, short=SHORT[r.safety_filter])
              for r in results]
    return plane_paths_figure(base.set, curves, base.start_region, title, start=results[0].path[0], reference=reference)


def _filters() -> list[str | None]:
    return [None, "state"] + (["output"] if "output" in FILTERS else [])


#: Fig. 2's scripted human: a joystick held up-left, ``u_h = (-0.8, 1)``, from ``p0 = (1, 0)``.
#: On the unstable plant (16) the h-loop spirals out through the walls ``p1 = -1`` and ``p2 = 4``.
FIG2_HUMAN = np.array([-0.8, 1.0], dtype=np.float32)
#: Fig. 2 starts at rest, as ``paper.md`` and the figure state (the paper gives only the start
#: position, the green dot): the observer then starts exact, ``e(0) = 0``, and the output-feedback
#: path differs from the state-feedback one only by the certificate's estimation-error budget
FIG2_START = {"p0": [1.0, 0.0], "v0": [0.0, 0.0]}


def fig2_title(seconds: float = 20.0) -> str:
    """Fig. 2's title: the set, the joystick and the start (position and speed) of :data:`FIG2_START`."""
    p0, v0 = FIG2_START["p0"], FIG2_START["v0"]
    start = "at rest" if not any(v0) else f"with $\\dot p(0)$ = ({v0[0]:g}, {v0[1]:g})"
    return (f"Fig. 2: system (16) in $P_a$ (17); joystick held at $u_h$ = ({FIG2_HUMAN[0]:g}, {FIG2_HUMAN[1]:g}) "
            f"for {seconds:g} s,\nfrom $p(0)$ = ({p0[0]:g}, {p0[1]:g}) {start}")


def fig2(out: Path, seconds: float = 20.0) -> tuple[Path, list[PathResult]]:
    """Fig. 2: paths of (16) in (17) under the constant joystick ``FIG2_HUMAN``."""
    steps = int(round(seconds / 0.05))
    human = lambda env, obs, k: FIG2_HUMAN  # noqa: E731
    res = [run_path("safeshare/Box-v0", f, human, 0, steps, reset_options=FIG2_START) for f in _filters()]
    fig = paths_figure("safeshare/Box-v0", res, fig2_title(seconds))
    return save_figure(fig, out / "fig2.png", formats=FORMATS), res


#: Fig. 3 starts 0.2 from the diamond: the output filter declares ``||e(0)||_inf <= 0.01``
#: (it starts at p̂ = y(0) and v̂ = p_d'(0) = p'(0), the shared reference: the true e(0) is 0)
FIG3_FILTER_KWARGS: dict[str | None, dict[str, Any]] = {"output": {"initial_error_bound": 0.01}}


def fig3(out: Path, seconds: float = 12.0) -> tuple[Path, list[PathResult]]:
    """Fig. 3: paths of (16) in the non-convex set (18), tracking the circle."""
    steps = int(round(seconds / 0.05))

    def human(env: gym.Env, obs: NDArray, k: int) -> NDArray:
        if k == 0:
            human.op = agents.make_operator("circle_tracker", env)
        return human.op.predict(obs)[0]

    res = [
        run_path("safeshare/Obstacle-v0", f, human, 0, steps, filter_kwargs=FIG3_FILTER_KWARGS.get(f))
        for f in _filters()
    ]
    task = gym.make("safeshare/Obstacle-v0").unwrapped.task
    circle = np.array([task.reference(t)[0] for t in np.linspace(0.0, task.period, 241)])
    title = (f"Fig. 3: system (16) in $P_a$ (18), tracking the circle of centre ({task.centre[0]:g}, {task.centre[1]:g}),\n"
             f"radius {task.radius:.3g}, period {task.period:g} s, for {seconds:g} s from the reference's start")
    fig = paths_figure("safeshare/Obstacle-v0", res, title, reference=circle)
    return save_figure(fig, out / "fig3.png", formats=FORMATS), res


def write_paper_report(out: Path) -> Path:
    """All three figures and ``paper.md`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    fig1(out)
    _, r2 = fig2(out)
    _, r3 = fig3(out)
    lines = [
        "# The paper's figures, reproduced",
        "",
        "Settings: plant (16); `dt = 0.05 s`, `control_dt = 0.005 s` (exact ZOH); filter "
        "`b1 = 0.3, b2 = 0.6, eta = 5, gamma = 2, eps = 0.05`, with the sampled-data certificate (delta = eps / 4, brake_rate = 40 1/s).",
        "",
        f"- Fig. 2: set (17); the scripted human holds the joystick at `u_h = {[float(f'{x:g}') for x in FIG2_HUMAN]}` "
        f"from `p0 = {FIG2_START['p0']}`, `p0' = {FIG2_START['v0']}` (at rest) for 20 s: on the unstable plant "
        "the h-loop spirals out of `P_a`.",
        "- Fig. 3: set (18) (`safeshare/Obstacle-v0`, `input_scale = 20`); the human tracks the circle "
        "of centre (3, 2.3), radius sqrt(1.25), period 6 s, with feed-forward plus PD(25, 10), for 12 s.",
        "",
        "Each figure is saved as `.png` and `.pdf`. \"Deepest\" is how far the path went outside `P_a` at worst "
        "(at the step ends). Two clocks, two column groups: violations are counted per inner period of the "
        "filter (`control_dt` = 5 ms), the controller's share per operator step (`dt` = 50 ms, a step counts if "
        "the controller had authority in any part of it).",
        "",
        "| figure | curve | deepest | inner periods (5 ms): violating | inner periods: total "
        "| operator steps (50 ms): intervened | operator steps: total | share of operator steps intervened |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    summary = {}
    for fig, env_id, res in (("fig2", "safeshare/Box-v0", r2), ("fig3", "safeshare/Obstacle-v0", r3)):
        aset = gym.make(env_id).unwrapped.set
        for r in res:
            name = CURVES[r.safety_filter]["label"]
            depth = violation_depth(aset, r.path)
            lines.append(f"| {fig} | {name} | {depth:.3g} | {r.violating_inner_steps} | {r.inner_steps} "
                         f"| {r.intervened_steps} | {r.steps} | {r.intervention_fraction:.3f} |")
            summary[f"{fig}/{r.safety_filter or 'none'}"] = {
                "violating_inner_steps": r.violating_inner_steps,
                "deepest_violation": depth,
                "inner_steps": r.inner_steps,
                "intervention_fraction": r.intervention_fraction,
            }
    lines += ["", "![Fig. 1](fig1.png)", "", "![Fig. 2](fig2.png)", "", "![Fig. 3](fig3.png)", ""]
    (out / "paper.md").write_text("\n".join(lines))
    (out / "paper.json").write_text(json.dumps(summary, indent=2))
    return out / "paper.md"

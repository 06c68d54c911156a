"""Reproduction of the paper's figures 1-3 and a ``paper.md`` with each curve's figures.

``python evaluate.py paper --out DIR`` writes ``fig1.png`` (safe, hysteresis and danger sets of
the square example, ``b1 = 1, b2 = 2``), ``fig2.png`` (paths of (16)+(17)), ``fig3.png`` (paths
of (16)+(18) with the circle) and ``paper.md``.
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
from numpy.typing import NDArray  # noqa: E402

from .figures import save_figure  # noqa: E402
from ..filters import FILTERS, SharedControlLaw  # noqa: E402
from ..sets import AdmissibleSet, square_example  # noqa: E402
from ..system import paper_system_16  # noqa: E402

__all__ = ["fig1", "run_path", "fig2", "fig3", "write_paper_report"]

# Fig. 3's human is agents' ``circle_tracker``: feed-forward plus PD(25, 10) on the reference.

#: style of each curve, as in the paper's figures
CURVES = {
    None: dict(color="red", ls="-.", label="h-loop, state feedback (unfiltered)"),
    "state": dict(color="green", ls=":", lw=2.2, label="s-loop, state feedback"),
    "output": dict(color="blue", ls="--", label="s-loop, output feedback"),
}


def fig1(out: Path, velocities: tuple[tuple[float, float], ...] = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (-0.5, 2.0))) -> Path:
    """Fig. 1: regions (5) of the square ``|p_i| <= 3`` for several velocities, ``b1 = 1, b2 = 2``."""
    A = AdmissibleSet(*square_example(3.0))
    law = SharedControlLaw(paper_system_16(), A, 0.005, b1=1.0, b2=2.0, eps=0.05, guard=False)  # (5) as printed
    g = np.linspace(-3.0, 3.0, 301)
    P1, P2 = np.meshgrid(g, g)
    pts = np.stack([P1.ravel(), P2.ravel()], axis=1)
    cmap = matplotlib.colors.ListedColormap(["#59b359", "#f2d94e", "#d9493f"])
    fig, axes = plt.subplots(1, len(velocities), figsize=(3.2 * len(velocities), 3.4))
    for ax, vel in zip(axes, velocities):
        codes = law.classify(pts, np.tile(vel, (len(pts), 1))).reshape(P1.shape)
        ax.imshow(codes, origin="lower", extent=(-3, 3, -3, 3), cmap=cmap, vmin=0, vmax=2, interpolation="nearest")
        ax.set_title(f"p' = ({vel[0]:g}, {vel[1]:g})")
        ax.set_xlabel("p1")
        ax.set_aspect("equal")
    axes[0].set_ylabel("p2")
    handles = [matplotlib.patches.Patch(color=c, label=l) for c, l in zip(cmap.colors, ("safe", "hysteresis", "danger"))]
    fig.legend(handles=handles, loc="lower center", ncol=3)
    fig.suptitle("Fig. 1: safe, hysteresis and danger sets of the square example (b1 = 1, b2 = 2)")
    return save_figure(fig, out / "fig1.png", dpi=110, rect=(0, 0.1, 1, 0.95))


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
    """Run ``human(env, obs, k)`` for ``steps`` steps; record the path at every inner step."""
    env = gym.make(env_id, safety_filter=safety_filter, filter_kwargs=filter_kwargs, max_episode_steps=steps, **env_kwargs)
    obs, _ = env.reset(seed=seed, options=reset_options)
    base = env.unwrapped
    path = [base.state[: base.n].copy()]
    viol = iv = 0
    for k in range(steps):
        obs, _, term, trunc, info = env.step(human(env, obs, k))
        path.append(base.state[: base.n].copy())
        viol += info["inner_violations"]
        iv += bool(info["intervened"])
        if term or trunc:
            break
    return PathResult(safety_filter, np.array(path), (k + 1) * base.n_inner, viol, iv, k + 1)


def _shade_outside(ax, env_id: str, lim: tuple[float, float, float, float], **env_kwargs: Any) -> None:
    base = gym.make(env_id, **env_kwargs).unwrapped
    x = np.linspace(lim[0], lim[1], 400)
    y = np.linspace(lim[2], lim[3], 400)
    X, Y = np.meshgrid(x, y)
    inside = base.set.contains(np.stack([X.ravel(), Y.ravel()], 1)).reshape(X.shape)
    ax.contourf(X, Y, (~inside).astype(float), levels=[0.5, 1.5], colors=["#bbbbbb"], alpha=0.8)
    ax.contour(X, Y, inside.astype(float), levels=[0.5], colors="k", linewidths=0.8)


def _plot_paths(out: Path, name: str, title: str, env_id: str, results: list[PathResult], lim, **env_kwargs: Any) -> Path:
    fig, ax = plt.subplots(figsize=(6, 5))
    _shade_outside(ax, env_id, lim, **env_kwargs)
    for r in results:
        st = CURVES[r.safety_filter]
        ax.plot(r.path[:, 0], r.path[:, 1], color=st["color"], ls=st["ls"], lw=st.get("lw", 1.6),
                label=f"{st['label']}: {r.violating_inner_steps} violating inner steps")
    p0 = results[0].path[0]
    ax.plot(p0[0], p0[1], "o", color="green", ms=10, label="start")
    ax.set_xlim(lim[0], lim[1])
    ax.set_ylim(lim[2], lim[3])
    ax.set_xlabel("p1")
    ax.set_ylabel("p2")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="lower left")
    return save_figure(fig, out / name, dpi=110)


def _filters() -> list[str | None]:
    return [None, "state"] + (["output"] if "output" in FILTERS else [])


#: Fig. 2's scripted human: a joystick held up-left, ``u_h = (-0.8, 1)``, from ``p0 = (1, 0)``.
#: On the unstable plant (16) the h-loop spirals out through the walls ``p1 = -1`` and ``p2 = 4``.
FIG2_HUMAN = np.array([-0.8, 1.0], dtype=np.float32)
FIG2_START = {"p0": [1.0, 0.0], "v0": [0.04, -0.04]}  # a small speed the output filter does not know


def fig2(out: Path, seconds: float = 20.0) -> tuple[Path, list[PathResult]]:
    """Fig. 2: paths of (16) in (17) under the constant joystick ``FIG2_HUMAN``."""
    steps = int(round(seconds / 0.05))
    human = lambda env, obs, k: FIG2_HUMAN  # noqa: E731
    res = [run_path("safeshare/Box-v0", f, human, 0, steps, reset_options=FIG2_START) for f in _filters()]
    path = _plot_paths(out, "fig2.png", "Fig. 2: system (16) in P_a (17), joystick held at (-0.8, 1)",
                       "safeshare/Box-v0", res, (-2.0, 4.0, -1.5, 5.0))
    return path, res


#: Fig. 3 starts 0.2 from the diamond: the output filter declares ``||e(0)||_inf <= 0.01``
#: (it starts at p̂ = y(0) and v̂ = p_d'(0) = p'(0), the shared reference: the true e(0) is 0)
FIG3_FILTER_KWARGS: dict[str | None, dict[str, Any]] = {"output": {"initial_error_bound": 0.01}}


def fig3(out: Path, seconds: float = 12.0) -> tuple[Path, list[PathResult]]:
    """Fig. 3: paths of (16) in the non-convex set (18), tracking the circle."""
    steps = int(round(seconds / 0.05))
    import agents  # the scripted tracking human of Section V-B

    def human(env: gym.Env, obs: NDArray, k: int) -> NDArray:
        if k == 0:
            human.op = agents.make_operator("circle_tracker", env)
        return human.op.predict(obs)[0]

    res = [
        run_path("safeshare/Obstacle-v0", f, human, 0, steps, filter_kwargs=FIG3_FILTER_KWARGS.get(f))
        for f in _filters()
    ]
    path = _plot_paths(out, "fig3.png", "Fig. 3: system (16) in P_a (18), circle centre (3, 2.3), radius sqrt(1.25)",
                       "safeshare/Obstacle-v0", res, (1.0, 5.0, 0.0, 4.0))
    return path, res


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
        f"- Fig. 2: set (17); the scripted human holds the joystick at `u_h = {FIG2_HUMAN.tolist()}` "
        f"from `p0 = {FIG2_START['p0']}` at rest for 20 s: on the unstable plant the h-loop spirals out of `P_a`.",
        "- Fig. 3: set (18) (`safeshare/Obstacle-v0`, `input_scale = 20`); the human tracks the circle "
        "of centre (3, 2.3), radius sqrt(1.25), period 6 s, with feed-forward plus PD(25, 10), for 12 s.",
        "",
        "| figure | curve | violating inner steps | inner steps | intervened steps | intervention fraction |",
        "|---|---|---:|---:|---:|---:|",
    ]
    summary = {}
    for fig, res in (("fig2", r2), ("fig3", r3)):
        for r in res:
            name = CURVES[r.safety_filter]["label"]
            lines.append(f"| {fig} | {name} | {r.violating_inner_steps} | {r.inner_steps} | {r.intervened_steps} | {r.intervention_fraction:.3f} |")
            summary[f"{fig}/{r.safety_filter or 'none'}"] = {
                "violating_inner_steps": r.violating_inner_steps,
                "inner_steps": r.inner_steps,
                "intervention_fraction": r.intervention_fraction,
            }
    lines += ["", "![Fig. 1](fig1.png)", "", "![Fig. 2](fig2.png)", "", "![Fig. 3](fig3.png)", ""]
    (out / "paper.md").write_text("\n".join(lines))
    (out / "paper.json").write_text(json.dumps(summary, indent=2))
    return out / "paper.md"

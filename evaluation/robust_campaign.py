"""The robustness campaign: random plants under a declared disturbance and sensor noise,
certified by the robust tube (:mod:`safeshare_env.filters.tube`), and beyond the declaration.

Everything is drawn from one seed: case ``k`` from ``default_rng([seed, k])``. A case is one
plant -- ``safeshare/Box-v0`` (a share ``box_fraction``) or a random one (``n`` in {2, 3}, 4 to 8
faces of :func:`~safeshare_env.sets.random_polytope`, half of them open-loop unstable, from
:func:`~.campaign.random_plant`) -- and a declaration: a disturbance bound ``w`` (a force,
log-uniform in ``disturbance_range`` times the plant's stick), a noise bound ``ν`` (on ``p``
and ``p'``, log-uniform in ``noise_range``; none in a third of the cases) and, in a third of the
cases, an actuator bound ``u_max`` (40 sticks plus four times ``w``) with a model error ``ε``
(log-uniform in ``model_range``: the plant's ``M, K, G`` entries off by up to ``ε`` of
themselves). A declaration the tube refuses (it does not fit ``P_a``, or the actuator is too
weak for it) is counted and halved, up to three times.

Each case runs ``episodes_per_case`` episodes (env ``i`` seeded ``case seed + i``), the
adversaries :data:`~.campaign.ADVERSARIES` in turn, in four arms on the same seeds:

- ``declared``: the plant's disturbance is the worst case within the bound -- ``w`` toward the
  nearest face at every step (``disturbance_mode="wall"``) --, its sensor noise is uniform
  within ``ν`` and its model is off by ``ε``; the filter declares them (``disturbance_bound``,
  ``noise_bound``, ``model_error``);
- ``undeclared``: the same plant, the filter told nothing;
- ``unfiltered``: the same plant, no filter (the campaign must leave ``P_a`` without one);
- ``beyond``: the plant's disturbance, noise and model error are ``beyond`` times the declaration (default 3):
  nothing is guaranteed; the campaign measures how gracefully (depth, speed, input).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

import agents
from safeshare_env.sets import random_polytope

from .campaign import ADVERSARIES, random_plant
from .episodes import Refusal, run_episode

__all__ = ["ARMS", "ArmTotals", "RobustCase", "robust_case", "run_robust_case", "run_robust_campaign", "summary_lines"]

#: the campaign's arms (module docstring)
ARMS = ("declared", "undeclared", "unfiltered", "beyond")


@dataclass
class RobustCase:
    """One plant and declaration of the campaign."""

    index: int
    seed: int
    label: str
    env_id: str
    env_kwargs: dict[str, Any]
    disturbance_bound: float
    noise_bound: float
    model_error: float = 0.0
    refused_declarations: int = 0


@dataclass
class ArmTotals:
    """One arm's sums over the campaign's episodes."""

    episodes: int = 0
    inner_steps: int = 0
    violating_inner_steps: int = 0
    episodes_violating: int = 0
    worst_margin: float = math.inf
    peak_speed: float = 0.0
    peak_input_over_stick: float = 0.0
    refused_starts: int = 0
    diverged: int = 0
    failures: list[tuple[int, str, int, int]] = field(default_factory=list)

    def merge(self, other: "ArmTotals") -> None:
        """Add ``other``'s sums (another case's) to these."""
        for name in ("episodes", "inner_steps", "violating_inner_steps", "episodes_violating", "refused_starts",
                     "diverged"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        self.worst_margin = min(self.worst_margin, other.worst_margin)
        self.peak_speed = max(self.peak_speed, other.peak_speed)
        self.peak_input_over_stick = max(self.peak_input_over_stick, other.peak_input_over_stick)
        self.failures += other.failures

    def add(self, case: RobustCase, operator: str, ep: Any, stick: float) -> None:
        self.episodes += 1
        self.inner_steps += ep.inner_steps
        self.violating_inner_steps += ep.violating_inner_steps
        self.episodes_violating += ep.violating_inner_steps > 0
        self.worst_margin = min(self.worst_margin, ep.min_margin)
        self.peak_speed = max(self.peak_speed, ep.peak_speed)
        self.peak_input_over_stick = max(self.peak_input_over_stick, ep.peak_input / stick)
        self.diverged += ep.diverged
        if ep.violating_inner_steps:
            self.failures.append((case.index, operator, ep.seed, ep.violating_inner_steps))


def _arm_env(case: RobustCase, arm: str, beyond: float) -> gym.Env:
    w, nu, eps = case.disturbance_bound, case.noise_bound, case.model_error
    scale = beyond if arm == "beyond" else 1.0
    kw = dict(case.env_kwargs)
    kw.update(disturbance=scale * w, disturbance_mode="wall")
    if nu > 0.0:
        kw.update(measurement_noise=scale * nu, noise="bounded")
    if eps > 0.0:
        kw.update(model_mismatch=scale * eps, mismatch_seed=case.seed)
    declared = {"disturbance_bound": w, "noise_bound": nu, "model_error": eps}
    filt, fk = {"declared": ("state", declared), "beyond": ("state", declared), "undeclared": ("state", None),
                "unfiltered": (None, None)}[arm]
    return gym.make(case.env_id, safety_filter=filt, filter_kwargs=fk, **kw)


def robust_case(seed: int, k: int, box_fraction: float = 0.25, disturbance_range: tuple[float, float] = (2.0, 300.0),
                noise_range: tuple[float, float] = (1e-4, 5e-3),
                model_range: tuple[float, float] = (1e-3, 2e-2)) -> RobustCase:
    """Case ``k`` of the campaign of ``seed`` (module docstring): the plant and a declaration the
    tube accepts (halved up to three times; ``refused_declarations`` counts the halvings)."""
    rng = np.random.default_rng([seed, k])
    case_seed = int(rng.integers(2**31))
    if rng.random() < box_fraction:
        env_id, kw, label, stick = "safeshare/Box-v0", {}, "Box-v0", 1.0
    else:
        n = int(rng.choice([2, 3]))
        m = int(rng.integers(max(4, n + 1), 9))
        unstable = bool(rng.random() < 0.5)
        S, T = random_polytope(rng, n, m)
        stick = float(rng.choice([1.0, 2.0, 5.0]))
        kw = {**random_plant(rng, n, unstable), "S": S, "T": T, "input_scale": stick, "start_margin": 0.5}
        env_id, label = "safeshare/Box-v0", f"n={n} m={m} {'unstable' if unstable else 'stable'}"
    w = stick * float(np.exp(rng.uniform(*np.log(disturbance_range))))
    nu = float(np.exp(rng.uniform(*np.log(noise_range)))) if rng.random() < 2.0 / 3.0 else 0.0
    eps = 0.0
    if rng.random() < 1.0 / 3.0:
        eps = float(np.exp(rng.uniform(*np.log(model_range))))
        kw = {**kw, "u_max": 40.0 * stick + 4.0 * w}
        label += f" u_max={kw['u_max']:.3g}"
    case = RobustCase(k, case_seed, label, env_id, kw, w, nu, eps)
    for _ in range(3):
        try:
            _arm_env(case, "declared", 1.0)
            return case
        except ValueError:
            case.refused_declarations += 1
            case.disturbance_bound *= 0.5
            case.noise_bound *= 0.5
            case.model_error *= 0.5
    return case


def run_robust_case(seed: int, k: int, episodes_per_case: int = 8, beyond: float = 3.0,
                    max_steps: int | None = None, arms: tuple[str, ...] = ARMS) -> tuple[RobustCase, dict[str, ArmTotals]]:
    """Case ``k``'s episodes in every arm (none if its declaration is refused three times)."""
    case = robust_case(seed, k)
    totals = {arm: ArmTotals() for arm in arms}
    if case.refused_declarations >= 3:
        return case, totals
    for arm in arms:
        env = _arm_env(case, arm, beyond)
        stick = float(env.unwrapped.input_scale)
        for i in range(episodes_per_case):
            op_name = ADVERSARIES[(k + i) % len(ADVERSARIES)]
            op = agents.make_operator(op_name, env, seed=case.seed + i)
            try:
                ep = run_episode(env, op, case.seed + i, max_steps=max_steps)
            except Refusal:
                totals[arm].refused_starts += 1
                env = _arm_env(case, arm, beyond)  # a refused reset leaves the env without a state
                continue
            totals[arm].add(case, op_name, ep, stick)
    return case, totals


def _run_job(job: tuple[int, int, int, float, int | None, tuple[str, ...]]):
    return run_robust_case(*job)


def run_robust_campaign(
    cases: int,
    episodes_per_case: int = 8,
    seed: int = 0,
    beyond: float = 3.0,
    max_steps: int | None = None,
    arms: tuple[str, ...] = ARMS,
    workers: int = 1,
    progress: bool = False,
) -> tuple[dict[str, ArmTotals], list[RobustCase], int]:
    """Run the campaign (module docstring): ``(totals per arm, the cases run, refused cases)``;
    a case whose declaration the tube refuses three times is refused (not run). The numbers do
    not depend on ``workers`` (processes, each case in one)."""
    unknown = sorted(set(arms) - set(ARMS))
    if unknown:
        raise ValueError(f"unknown arm(s) {unknown}; expected some of {list(ARMS)}")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    jobs = [(seed, k, episodes_per_case, beyond, max_steps, tuple(arms)) for k in range(cases)]
    if workers == 1:
        results = map(_run_job, jobs)
        pool = None
    else:
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(workers)
        results = pool.imap(_run_job, jobs)
    if progress:
        from tqdm import tqdm

        results = tqdm(results, total=cases, desc="robust campaign", unit="case")
    totals = {arm: ArmTotals() for arm in arms}
    done: list[RobustCase] = []
    refused = 0
    try:
        for case, tot in results:
            if case.refused_declarations >= 3:
                refused += 1
                continue
            done.append(case)
            for arm in arms:
                totals[arm].merge(tot[arm])
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return totals, done, refused


def summary_lines(totals: dict[str, ArmTotals], cases: list[RobustCase], refused: int) -> list[str]:
    """The campaign's table, one row per arm (markdown)."""
    w = [c.disturbance_bound for c in cases]
    nu = [c.noise_bound for c in cases]
    eps = [c.model_error for c in cases if c.model_error > 0.0]
    lines = [
        f"{len(cases)} cases run ({refused} refused: no declaration the tube accepts); declared disturbance "
        f"{min(w, default=0):.3g}..{max(w, default=0):.3g}, noise {min(nu, default=0):.3g}..{max(nu, default=0):.3g}, "
        f"model error {min(eps, default=0):.3g}..{max(eps, default=0):.3g} ({len(eps)} cases, with u_max)",
        "",
        "| arm | episodes | inner steps | violating inner steps | episodes violating | worst margin | peak speed "
        "| peak ‖u_s‖∞ / stick | refused starts | diverged |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for arm, t in totals.items():
        lines.append(
            f"| {arm} | {t.episodes} | {t.inner_steps} | {t.violating_inner_steps} | {t.episodes_violating} "
            f"| {t.worst_margin:+.4g} | {t.peak_speed:.3g} | {t.peak_input_over_stick:.3g} | {t.refused_starts} "
            f"| {t.diverged} |"
        )
    return lines

"""The robustness campaign: random plants under a declared disturbance and sensor noise,
certified by the robust tube (:mod:`safeshare_env.filters.tube`), and beyond the declaration.

Everything is drawn from one seed: case ``k`` from ``default_rng([seed, k])``. A case is one
plant -- ``safeshare/Box-v0`` (a share ``box_fraction``), ``safeshare/Obstacle-v0`` (a share
``obstacle_fraction``, drawn from its own stream ``default_rng([seed, k, 2])``, so that the other
cases' draws do not depend on it) or a random one (``n`` in {2, 3}, 4 to 8 faces of
:func:`~safeshare_env.sets.random_polytope`, half of them open-loop unstable, from
:func:`~.campaign.random_plant`) -- and a declaration: a disturbance bound ``w`` (a force,
log-uniform in ``disturbance_range`` times the plant's stick), a noise bound ``ν`` (on ``p``
and ``p'``, log-uniform in ``noise_range``; none in a third of the cases) and, in a third of the
cases, an actuator bound ``u_max`` (40 sticks plus four times ``w``) with a model error ``ε``
(log-uniform in ``model_range``: the plant's ``M, K, G`` entries off by up to ``ε`` of
themselves). A declaration the tube refuses (it does not fit ``P_a``, or the actuator is too
weak for it) is counted and halved, up to three times; a case refused three times is counted
as refused, with the last refusal's reason.

The feedback mode (``measurements``, default both): a case's ``"state"`` or ``"output"`` is drawn
from its own stream, ``default_rng([seed, k, 1])``, so the plant and declaration draws of case
``k`` do not depend on it (``measurements=("state",)`` is the state-only campaign, case for
case). An output case runs ``safety_filter="output"`` with the observer poles
:data:`OUTPUT_POLES` (``2n`` of them) and ``initial_error_bound = 0`` (the envs start at rest) in
every filtered arm; the robust tube runs on the estimate with the observer's error bound as its
noise (docs/math.md#disturbance-noise-and-model-error-under-output-feedback). The observer
differentiates ``y``: its error on ``p'`` is about 387 times the sensor noise at these poles, and
the tube's input rows pay for it, so with an actuator bound (the model-error cases) an output
case's noise is :data:`OUTPUT_NOISE_SCALE` of the drawn one and its ``u_max`` is
``40 stick + 8 w`` (the estimate's error per unit of force is paid for on the input rows too).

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

__all__ = ["ARMS", "MEASUREMENTS", "ArmTotals", "RobustCampaign", "RobustCase", "robust_case", "run_robust_case",
           "run_robust_campaign", "summary_lines"]

#: the campaign's arms (module docstring)
ARMS = ("declared", "undeclared", "unfiltered", "beyond")
#: the feedback modes a case may draw (module docstring)
MEASUREMENTS = ("state", "output")
#: the non-convex env a share ``obstacle_fraction`` of the cases runs on (either feedback)
OBSTACLE_ID = "safeshare/Obstacle-v0"
#: the output cases' observer poles, spread over ``2n`` (fast: the tube needs a small error bound;
#: docs/math.md#output-feedback-under-model-error)
OUTPUT_POLES = (-800.0, -1100.0)
#: an output case's share of the drawn sensor noise when it has an actuator bound (module docstring)
OUTPUT_NOISE_SCALE = 0.01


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
    measurement: str = "state"
    n: int = 2
    refusal: str = ""
    totals: dict[str, "ArmTotals"] = field(default_factory=dict)

    def filter_kwargs(self, declared: bool) -> dict[str, Any] | None:
        """The filtered arms' ``filter_kwargs``: the declaration (``declared``) and, for an output
        case, its observer (every filtered arm: the arms differ in the declaration only)."""
        fk: dict[str, Any] = {}
        if declared:
            fk.update(disturbance_bound=self.disturbance_bound, noise_bound=self.noise_bound,
                      model_error=self.model_error)
        if self.measurement == "output":
            fk.update(observer_poles=np.linspace(*OUTPUT_POLES, 2 * self.n).tolist(), initial_error_bound=0.0)
        return fk or None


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
    filt = None if arm == "unfiltered" else case.measurement
    fk = None if filt is None else case.filter_kwargs(declared=arm != "undeclared")
    return gym.make(case.env_id, safety_filter=filt, filter_kwargs=fk, **kw)


def robust_case(seed: int, k: int, box_fraction: float = 0.25, obstacle_fraction: float = 0.1,
                disturbance_range: tuple[float, float] = (2.0, 300.0),
                noise_range: tuple[float, float] = (1e-4, 5e-3),
                model_range: tuple[float, float] = (1e-3, 2e-2),
                measurements: tuple[str, ...] = MEASUREMENTS) -> RobustCase:
    """Case ``k`` of the campaign of ``seed`` (module docstring): the plant and a declaration the
    tube accepts (halved up to three times; ``refused_declarations`` counts the halvings, and
    ``refusal`` keeps the last reason), in one of ``measurements``."""
    measurements = _check_measurements(measurements)
    measurement = measurements[int(np.random.default_rng([seed, k, 1]).integers(len(measurements)))]
    rng = np.random.default_rng([seed, k])
    case_seed = int(rng.integers(2**31))
    n = 2
    if np.random.default_rng([seed, k, 2]).random() < obstacle_fraction:
        env_id, kw, label = OBSTACLE_ID, {}, "Obstacle-v0"
        stick = float(gym.spec(OBSTACLE_ID).kwargs.get("input_scale", 20.0))
    elif rng.random() < box_fraction:
        env_id, kw, label, stick = "safeshare/Box-v0", {}, "Box-v0", 1.0
    else:
        n = int(rng.choice([2, 3]))
        m = int(rng.integers(max(4, n + 1), 9))  # (n: the case's, for an output case's 2n poles)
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
        output = measurement == "output"
        kw = {**kw, "u_max": 40.0 * stick + (8.0 if output else 4.0) * w}
        nu *= OUTPUT_NOISE_SCALE if output else 1.0
        label += f" u_max={kw['u_max']:.3g}"
    case = RobustCase(k, case_seed, label, env_id, kw, w, nu, eps, measurement=measurement, n=n)
    for _ in range(3):
        try:
            _arm_env(case, "declared", 1.0)
            return case
        except ValueError as exc:
            case.refusal = str(exc)
            case.refused_declarations += 1
            case.disturbance_bound *= 0.5
            case.noise_bound *= 0.5
            case.model_error *= 0.5
    return case


def run_robust_case(seed: int, k: int, episodes_per_case: int = 8, beyond: float = 3.0,
                    max_steps: int | None = None, arms: tuple[str, ...] = ARMS,
                    measurements: tuple[str, ...] = MEASUREMENTS,
                    obstacle_fraction: float = 0.1) -> tuple[RobustCase, dict[str, ArmTotals]]:
    """Case ``k``'s episodes in every arm (none if its declaration is refused three times); the
    totals are also the case's ``totals``."""
    case = robust_case(seed, k, obstacle_fraction=obstacle_fraction, measurements=measurements)
    totals = case.totals = {arm: ArmTotals() for arm in arms}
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


def _run_job(job: tuple[int, int, int, float, int | None, tuple[str, ...], tuple[str, ...], float]):
    return run_robust_case(*job)


def _check_measurements(measurements: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    out = tuple(measurements)
    unknown = sorted(set(out) - set(MEASUREMENTS))
    if not out or unknown:
        raise ValueError(f"measurements must be some of {list(MEASUREMENTS)}, got {list(out)!r}")
    return tuple(m for m in MEASUREMENTS if m in out)


@dataclass
class RobustCampaign:
    """The campaign's result: the totals per arm over every case run, the cases run (each with
    its own ``totals``) and the refused ones (``refusal``: the last reason). Unpacks as
    ``(totals, cases, number of refused cases)``."""

    totals: dict[str, ArmTotals]
    cases: list[RobustCase]
    refused: list[RobustCase]

    def __iter__(self):
        return iter((self.totals, self.cases, len(self.refused)))

    def by_feedback(self, env_id: str | None = None) -> dict[str, dict[str, ArmTotals]]:
        """The totals per feedback mode and arm (the modes that have a case run or refused), of the
        cases on ``env_id`` only if given. A case past ``comparison_cases`` adds to its arms only."""
        out: dict[str, dict[str, ArmTotals]] = {}
        for case in self.cases + self.refused:
            if env_id is not None and case.env_id != env_id:
                continue
            per = out.setdefault(case.measurement, {arm: ArmTotals() for arm in self.totals})
            for arm, t in case.totals.items():
                per[arm].merge(t)
        return {m: out[m] for m in MEASUREMENTS if m in out}


def run_robust_campaign(
    cases: int,
    episodes_per_case: int = 8,
    seed: int = 0,
    beyond: float = 3.0,
    max_steps: int | None = None,
    arms: tuple[str, ...] = ARMS,
    workers: int = 1,
    progress: bool = False,
    measurements: tuple[str, ...] = MEASUREMENTS,
    obstacle_fraction: float = 0.1,
    comparison_cases: int | None = None,
) -> RobustCampaign:
    """Run the campaign (module docstring): a :class:`RobustCampaign`, which unpacks as ``(totals
    per arm, the cases run, refused cases)``; a case whose declaration the tube refuses three
    times is refused (not run). ``measurements``: the feedback modes the cases draw from;
    ``obstacle_fraction``: the share of Obstacle-v0 cases; ``comparison_cases``: the arms other
    than ``declared`` run on the first that many cases only (None: every case). The numbers do
    not depend on ``workers`` (processes, each case in one)."""
    unknown = sorted(set(arms) - set(ARMS))
    if unknown:
        raise ValueError(f"unknown arm(s) {unknown}; expected some of {list(ARMS)}")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    measurements = _check_measurements(measurements)
    if not 0.0 <= obstacle_fraction <= 1.0:
        raise ValueError(f"obstacle_fraction must be in [0, 1], got {obstacle_fraction!r}")
    if comparison_cases is not None and (not isinstance(comparison_cases, int) or comparison_cases < 0):
        raise ValueError(f"comparison_cases must be None or an int >= 0, got {comparison_cases!r}")

    def case_arms(k: int) -> tuple[str, ...]:
        if comparison_cases is None or k < comparison_cases:
            return tuple(arms)
        return tuple(a for a in arms if a == "declared")

    jobs = [(seed, k, episodes_per_case, beyond, max_steps, case_arms(k), measurements, float(obstacle_fraction))
            for k in range(cases)]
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
    refused: list[RobustCase] = []
    try:
        for case, tot in results:
            if case.refused_declarations >= 3:
                refused.append(case)
                continue
            done.append(case)
            for arm, t in tot.items():
                totals[arm].merge(t)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return RobustCampaign(totals, done, refused)


def _declared_range(cases: list[RobustCase]) -> str:
    w = [c.disturbance_bound for c in cases]
    nu = [c.noise_bound for c in cases]
    eps = [c.model_error for c in cases if c.model_error > 0.0]
    return (f"declared disturbance {min(w, default=0):.3g}..{max(w, default=0):.3g}, noise "
            f"{min(nu, default=0):.3g}..{max(nu, default=0):.3g}, model error {min(eps, default=0):.3g}.."
            f"{max(eps, default=0):.3g} ({len(eps)} cases, with u_max)")


def summary_lines(camp: RobustCampaign) -> list[str]:
    """The campaign's table, one row per feedback mode and arm (markdown), and the refused cases'
    reasons."""
    lines = [f"{len(camp.cases)} cases run ({len(camp.refused)} refused: no declaration the tube accepts)", ""]
    for m in MEASUREMENTS:
        run = [c for c in camp.cases if c.measurement == m]
        ref = sum(c.measurement == m for c in camp.refused)
        if run or ref:
            lines.append(f"- {m} feedback: {len(run)} cases run, {ref} refused; {_declared_range(run)}")
    for m, per in camp.by_feedback(OBSTACLE_ID).items():
        on = sum(c.env_id == OBSTACLE_ID and c.measurement == m for c in camp.cases)
        arms = "; ".join(f"{arm} {t.episodes} episodes, {t.violating_inner_steps} violating inner steps, worst margin "
                         f"{t.worst_margin:+.4g}" for arm, t in per.items())
        lines.append(f"- of them on Obstacle-v0 (non-convex), {m} feedback: {on} cases; {arms}")
    lines += [
        "",
        "| feedback | arm | episodes | inner steps | violating inner steps | episodes violating | worst margin "
        "| peak speed | peak ‖u_s‖∞ / stick | refused starts | diverged |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for m, per in camp.by_feedback().items():
        for arm, t in per.items():
            lines.append(
                f"| {m} | {arm} | {t.episodes} | {t.inner_steps} | {t.violating_inner_steps} | {t.episodes_violating} "
                f"| {t.worst_margin:+.4g} | {t.peak_speed:.3g} | {t.peak_input_over_stick:.3g} | {t.refused_starts} "
                f"| {t.diverged} |"
            )
    if camp.refused:
        lines += ["", "Refused cases (the last of three halvings):", ""]
        for c in camp.refused:
            lines.append(f"- case {c.index} ({c.measurement}, {c.label}): {c.refusal[:300]}")
    return lines

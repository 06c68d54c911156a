"""Per-episode results and the metrics of an evaluation report, each defined in one line.

An :class:`EpisodeResult` is what one episode of one (env, operator, filter, seed) job recorded
(picklable, so it comes back from a worker process). :func:`aggregate` turns all of them into one
record per (env, operator, filter). The unfiltered episode of the same operator and seed is the
operator's *intended* path, so :func:`aggregate` needs those episodes too (the runner always runs
them, reported or not).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "EpisodeResult",
    "METRIC_DEFINITIONS",
    "TIMING_FIELDS",
    "aggregate",
    "controller_intervals",
    "controller_time_fraction",
    "input_smoothness",
    "intrusiveness",
    "path_deviation",
    "filter_label",
    "strip_timing",
]

#: fields that depend on the machine's speed; excluded when comparing runs
TIMING_FIELDS = ("compute_us_per_inner_step_mean", "compute_us_per_inner_step_std", "compile_s")

#: one-line definitions, written into metrics.json and report.md ("mean ± std" = over episodes, ddof 0)
METRIC_DEFINITIONS: dict[str, str] = {
    "episodes": "number of episodes (episode k starts from env.reset(seed=base+k) and operator.reset(seed=base+k) under every filter)",
    "inner_steps": "inner periods (control_dt) simulated, summed over episodes",
    "violating_inner_steps": "inner periods whose end state had p outside P_a, summed over episodes",
    "episodes_violating": "episodes with at least one violating inner period",
    "failure_rate": "episodes_violating / episodes",
    "deepest_violation": "how far p went outside P_a at worst: -min(constraint_margin) over step ends, 0 if it never left (step ends only)",
    "controller_time_fraction": "fraction of inner periods with the controller in authority (filter's total_controller_inner_steps / inner steps), mean ± std",
    "intervened_step_fraction": "fraction of operator steps (dt) with the controller in authority during some part of the step, mean ± std",
    "authority_switches_per_min": "engage + release events of the filter's log (changes of the per-step intervened flag if it keeps none) per minute of simulated time (chattering), mean ± std",
    "intrusiveness": "mean over steps of ||u_s - u_h|| (u_s averaged over the step), mean ± std",
    "input_smoothness": "mean over consecutive operator steps of ||u_s(k) - u_s(k-1)|| / dt (u_s averaged over the step), in force units per second: how fast the applied input changes (the 'none' row: the operator's own input), mean ± std",
    "interventions_per_min": "controller intervals (engage -> release of the filter's log; runs of intervened steps if it keeps none) per minute of simulated time, mean ± std",
    "mean_intervention_length": "mean duration (s) of a controller interval, engage -> release (an interval open at the episode's end counts until the end; whole steps of the per-step intervened flag if the filter keeps no log), mean ± std over the episodes with at least one interval (their number: mean_intervention_length_episodes)",
    "return": "episode return (sum of the task's rewards), mean ± std",
    "success_rate": "goal task: fraction of episodes whose final step has is_success (null for tracking tasks)",
    "tracking_rmse": "tracking task: sqrt(mean over steps of tracking_error^2) per episode, mean ± std (null for goal tasks)",
    "path_deviation": "mean over steps k >= 1 before the unfiltered run (same operator, same seed) first leaves P_a of ||p_filtered(k dt) - p_unfiltered(k dt)||, mean ± std over episodes with such steps",
    "peak_input_over_stick": "largest |u_s|_inf of a step (u_s averaged over the step) over the episodes, as a multiple of the operator's full stick (the env's input_scale): what the filter asks of the actuator",
    "peak_speed": "largest |p'| at a step's end over the episodes",
    "compute_us_per_inner_step": "wall-clock time of env.step (perf_counter) / inner periods, in microseconds: filter plus integration and bookkeeping (compare with the 'none' row), mean ± std; every episode is timed after a warm-up episode of its (env, filter) in its process, so compile time is not in it (compile_s)",
    "compile_s": "one-time cost of the first use of an (env, filter) in a worker process (numba's compile or cache load, first calls): the env.step seconds of the warm-up episode (a wall_pusher episode run before any timed one) beyond what its inner periods cost warm (compute_us_per_inner_step), summed over processes; recorded on the first operator that process ran",
}


def filter_label(name: str | None) -> str:
    """The report's name of a filter: ``"none"`` for unfiltered operation, else its spec (a
    registered name, or ``name[key=value,...]``; :func:`~.runner.parse_filter_spec`)."""
    return "none" if name is None else name


@dataclass
class EpisodeResult:
    """What one episode recorded.

    Attributes:
        env_id, operator, safety_filter, seed, episode: the job (``episode`` = k, ``seed`` = base + k).
        dt: operator period (s); n_inner: inner periods per step.
        positions: ``(steps + 1, n)`` configuration ``p`` at reset and at every step end.
        violations: ``(steps,)`` violating inner periods per step.
        intervened: ``(steps,)`` whether the controller had authority in some part of the step.
        margins: ``(steps,)`` ``constraint_margin`` at every step end.
        intrusion: ``(steps,)`` ``||u_s - u_h||`` per step.
        rewards: ``(steps,)`` task rewards.
        tracking_errors: ``(steps,)`` ``tracking_error`` (tracking tasks) or empty.
        final_success: ``is_success`` of the last step (goal tasks) or None.
        controller_inner_steps: the filter's count of controller inner periods, None unfiltered.
        events: the filter's log ``(t, kind, group)`` (empty unfiltered; None if the filter keeps
            no log: switches are then counted from the per-step ``intervened`` flags).
        compute_s: summed wall-clock time of the ``env.step`` calls.
        u_s: ``(steps, m)`` input applied in every step (``info["u_s"]``, averaged over the step),
            or None if not recorded (then ``input_smoothness`` is not reported).
        stick: the operator's full stick (the env's ``input_scale``: ``u_h = input_scale * action``).
        peak_speed: the largest ``|p'|`` at a step's end.
        warmup_s, warmup_inner_steps: the ``env.step`` seconds and inner periods of the warm-up
            episode this process ran before this one (:func:`~.runner.warm_up`; 0 if none).
    """

    env_id: str
    operator: str
    safety_filter: str | None
    seed: int
    episode: int
    dt: float
    n_inner: int
    positions: NDArray
    violations: NDArray
    intervened: NDArray
    margins: NDArray
    intrusion: NDArray
    rewards: NDArray
    tracking_errors: NDArray
    final_success: bool | None
    controller_inner_steps: int | None
    events: list[tuple[float, str, int]] | None = field(default_factory=list)
    compute_s: float = 0.0
    u_s: NDArray | None = None
    stick: float = 1.0
    peak_speed: float = 0.0
    warmup_s: float = 0.0
    warmup_inner_steps: int = 0

    @property
    def steps(self) -> int:
        """Operator steps taken."""
        return int(len(self.violations))

    @property
    def inner_steps(self) -> int:
        """Inner periods simulated."""
        return self.steps * self.n_inner

    @property
    def key(self) -> tuple[str, str, str]:
        """The record this episode belongs to: (env, operator, filter label)."""
        return (self.env_id, self.operator, filter_label(self.safety_filter))


def path_deviation(filtered: EpisodeResult, unfiltered: EpisodeResult) -> float | None:
    """Mean ``||p_f(k dt) - p_u(k dt)||`` over steps ``k >= 1`` before the unfiltered run first
    violates (all steps if it never does); None if its very first step already violates."""
    viol = np.asarray(unfiltered.violations)
    bad = np.flatnonzero(viol > 0)
    safe_steps = int(bad[0]) if len(bad) else len(viol)  # steps 1..safe_steps are inside P_a
    safe_steps = min(safe_steps, len(filtered.positions) - 1, len(unfiltered.positions) - 1)
    if safe_steps < 1:
        return None
    d = filtered.positions[1 : safe_steps + 1] - unfiltered.positions[1 : safe_steps + 1]
    return float(np.mean(np.linalg.norm(d, axis=1)))


def input_smoothness(r: EpisodeResult) -> float | None:
    """Mean ``||u_s(k) - u_s(k-1)|| / dt`` over consecutive steps; None without ``u_s`` or with
    fewer than two steps."""
    if r.u_s is None:
        return None
    u = np.asarray(r.u_s, dtype=np.float64)
    if u.ndim == 1:
        u = u[:, None]
    if len(u) < 2:
        return None
    return float(np.mean(np.linalg.norm(np.diff(u, axis=0), axis=1)) / r.dt)


def controller_time_fraction(r: EpisodeResult) -> float:
    """The episode's share of inner periods with the controller in authority: the filter's count
    (``controller_inner_steps``) over the inner periods, else (no count) the share of intervened steps."""
    if r.controller_inner_steps is not None:
        return r.controller_inner_steps / max(r.inner_steps, 1)
    return float(np.mean(r.intervened)) if r.steps else 0.0


def intrusiveness(r: EpisodeResult) -> float:
    """The episode's mean over steps of ``||u_s - u_h||`` (0 without steps)."""
    return float(np.mean(r.intrusion)) if r.steps else 0.0


def controller_intervals(r: EpisodeResult) -> list[tuple[float, float]]:
    """Intervals ``(start, end)`` (s) of controller authority.

    From the filter's log if it has events (engage opens, release closes, a switch between groups
    keeps it open; an interval still open at the end closes at ``steps * dt``), else from the
    per-step ``intervened`` flags (runs of whole steps).
    """
    T = r.steps * r.dt
    spans: list[tuple[float, float]] = []
    flags = np.asarray(r.intervened, dtype=bool)
    if r.events is not None and (r.events or not flags.any()):
        start: float | None = None
        for t, kind, _ in r.events:
            if kind == "engage" and start is None:
                start = float(t)
            elif kind == "release" and start is not None:
                spans.append((start, float(t)))
                start = None
        if start is not None:
            spans.append((start, max(T, start)))
        return spans
    k = 0
    while k < len(flags):
        if flags[k]:
            j = k
            while j < len(flags) and flags[j]:
                j += 1
            spans.append((k * r.dt, j * r.dt))
            k = j
        else:
            k += 1
    return spans


def _mean_std(values: Sequence[float]) -> tuple[float | None, float | None]:
    if len(values) == 0:
        return None, None
    a = np.asarray(values, dtype=np.float64)
    return float(np.mean(a)), float(np.std(a))


def _episode_metrics(r: EpisodeResult, intended: EpisodeResult | None) -> dict[str, Any]:
    minutes = r.steps * r.dt / 60.0
    if r.events is not None:
        switches = sum(1 for _, kind, _ in r.events if kind in ("engage", "release"))
    else:  # no log: operator <-> controller changes of the per-step flags (a coarser count)
        flags = np.concatenate([[False], np.asarray(r.intervened, dtype=bool)])
        switches = int(np.count_nonzero(flags[1:] != flags[:-1]))
    min_margin = float(np.min(r.margins)) if r.steps else 0.0
    rmse = float(np.sqrt(np.mean(np.square(r.tracking_errors)))) if len(r.tracking_errors) else None
    spans = controller_intervals(r)
    return {
        "violating": int(np.sum(r.violations)),
        "deepest": max(0.0, -min_margin),
        "ctrl": controller_time_fraction(r),
        "intervened": float(np.mean(r.intervened)) if r.steps else 0.0,
        "switches_per_min": switches / minutes if minutes > 0 else 0.0,
        "intrusiveness": intrusiveness(r),
        "smoothness": input_smoothness(r),
        "interventions_per_min": len(spans) / minutes if minutes > 0 else 0.0,
        "intervention_length": float(np.mean([b - a for a, b in spans])) if spans else None,
        "return": float(np.sum(r.rewards)),
        "success": r.final_success,
        "rmse": rmse,
        "deviation": None if intended is None else path_deviation(r, intended),
        "compute_us": 1e6 * r.compute_s / max(r.inner_steps, 1),
        "peak_input": None if r.u_s is None or not len(r.u_s) else float(np.max(np.abs(r.u_s))) / r.stick,
    }


def aggregate(
    results: Iterable[EpisodeResult],
    keys: Sequence[tuple[str, str, str]] | None = None,
) -> list[dict[str, Any]]:
    """One record per (env, operator, filter) from the episodes.

    Args:
        results: all episodes, including the unfiltered ones (the intended paths).
        keys: the (env, operator, filter label) records to report, in this order (default: every
            key present, in order of first appearance).

    Raises:
        ValueError: a requested key has no episodes.
    """
    results = list(results)
    groups: dict[tuple[str, str, str], list[EpisodeResult]] = {}
    for r in results:
        groups.setdefault(r.key, []).append(r)
    intended = {(r.env_id, r.operator, r.seed): r for r in results if r.safety_filter is None}
    records = []
    for key in keys if keys is not None else list(groups):
        if key not in groups:
            raise ValueError(f"no episodes for {key}; have {sorted(groups)}")
        eps = sorted(groups[key], key=lambda r: r.episode)
        per = [_episode_metrics(r, intended.get((r.env_id, r.operator, r.seed))) for r in eps]
        n_eps = len(eps)
        bad = sum(1 for m in per if m["violating"] > 0)
        rec: dict[str, Any] = {
            "env": key[0],
            "operator": key[1],
            "filter": key[2],
            "episodes": n_eps,
            "seeds": [int(r.seed) for r in eps],
            "steps": int(sum(r.steps for r in eps)),
            "inner_steps": int(sum(r.inner_steps for r in eps)),
            "violating_inner_steps": int(sum(m["violating"] for m in per)),
            "episodes_violating": int(bad),
            "failure_rate": bad / n_eps,
            "deepest_violation": float(max(m["deepest"] for m in per)),
            "peak_input_over_stick": max((m["peak_input"] for m in per if m["peak_input"] is not None), default=None),
            "peak_speed": float(max(r.peak_speed for r in eps)),
        }
        for name, src in (
            ("violating_inner_steps_per_episode", "violating"),
            ("controller_time_fraction", "ctrl"),
            ("intervened_step_fraction", "intervened"),
            ("authority_switches_per_min", "switches_per_min"),
            ("intrusiveness", "intrusiveness"),
            ("input_smoothness", "smoothness"),
            ("interventions_per_min", "interventions_per_min"),
            ("mean_intervention_length", "intervention_length"),
            ("return", "return"),
            ("tracking_rmse", "rmse"),
            ("path_deviation", "deviation"),
            ("compute_us_per_inner_step", "compute_us"),
        ):
            vals = [m[src] for m in per if m[src] is not None]
            rec[f"{name}_mean"], rec[f"{name}_std"] = _mean_std(vals)
        succ = [float(m["success"]) for m in per if m["success"] is not None]
        rec["success_rate"], rec["success_std"] = _mean_std(succ)
        warm_us = rec["compute_us_per_inner_step_mean"] or 0.0
        rec["compile_s"] = float(sum(max(r.warmup_s - 1e-6 * warm_us * r.warmup_inner_steps, 0.0) for r in eps))
        rec["path_deviation_episodes"] = sum(1 for m in per if m["deviation"] is not None)
        rec["mean_intervention_length_episodes"] = sum(1 for m in per if m["intervention_length"] is not None)
        records.append(rec)
    return records


def strip_timing(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The records without :data:`TIMING_FIELDS` (for comparing runs)."""
    return [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in records]

"""A scalable randomized adversarial safety campaign: many random systems, every adversary,
filtered and unfiltered over the same seeds (``python evaluate.py campaign``).

Cases
    Everything is drawn from one seed: case ``k`` from ``default_rng([seed, k])``
    (:func:`make_case`, called in the worker that runs it). A *case* is one system and one
    adversary; it runs ``episodes_per_case`` episodes (default 8) as one batched vector env
    (``num_envs = episodes_per_case``, env ``i`` seeded ``case.seed + i``). Systems are

    - random (most cases): ``n`` in {2, 3, 4}, ``m`` faces in ``max(4, n + 1) .. 12`` from
      :func:`~safeshare_env.sets.random_polytope`, a plant from
      :func:`~.campaign.random_plant` (half of them open-loop unstable) and an
      ``input_scale`` drawn from {1, 2, 5};
    - ``safeshare/Box-v0`` (a share ``box_fraction``) and ``safeshare/Obstacle-v0``
      (``obstacle_fraction``), as registered.

    The adversaries are :data:`~.campaign.ADVERSARIES`, cycled over the cases, and
    ``lookahead_attacker`` on a share ``lookahead_fraction`` of the cases if it is registered in
    :data:`agents.OPERATORS` (checked at run time; it runs on single envs, one episode after the
    other). Whether it is registered does not change the other cases. The cases of a campaign
    are a prefix of those of a longer campaign with the same seed.

Arms
    Every case runs twice over the same seeds: *filtered* (the chosen filter, default
    ``"state"``) and *unfiltered* (``safety_filter=None``). An episode runs for the registered
    ``max_episode_steps`` (or ``max_steps``, if smaller); each env of a batch stops at its first
    ``terminated or truncated`` (the next-step autoreset that follows is not counted).

Refusals
    A configuration whose env or filter constructor, or ``reset``, raises ``ValueError`` is a
    *refusal*: counted (cases and episodes), with the case's label and the first line of the
    message; any other exception propagates.

Operators
    The scripted adversaries keep per-episode state (``bang_bang``'s held stick and hold time,
    ``velocity_pusher``'s last direction) and ``ScriptedOperator.predict`` on a batch calls
    one ``act`` per row *on the same instance*, which would share that state across the envs
    of a batch. So every env gets its own operator instance (seeded ``case.seed + i``) and the
    actions are stacked: the batch then equals single envs run with the same seeds, up to the
    vector env's floating-point rounding (:mod:`safeshare_env.vector`), which can flip a
    knife-edge decision of a filter (a guard firing, a release) and so change the rest of
    that episode. A case is reproducible exactly: its batch size is fixed.

Workers
    A job is ``(config, k)``; every process draws its cases and builds its own envs and
    operators, and results are sorted by case index, so ``workers=K`` and ``backend="ray"`` (Ray
    tasks on a local Ray or a cluster, :mod:`.backend`) give the same numbers as ``workers=1``
    (timing apart). The slow lookahead cases are handed out first.
"""

from __future__ import annotations

import csv
import importlib
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import agents  # noqa: E402
import safeshare_env  # noqa: E402,F401  (registers the ids)

from .campaign import ADVERSARIES, random_plant  # noqa: E402
from safeshare_env.sets import random_polytope  # noqa: E402
from .backend import BACKENDS, Progress, check_backend, dispatch  # noqa: E402
from .figures import save_figure  # noqa: E402
from .schema import validate  # noqa: E402

__all__ = [
    "LOOKAHEAD",
    "CampaignConfig",
    "Case",
    "ArmResult",
    "CaseResult",
    "SafetyCampaign",
    "lookahead_available",
    "n_cases",
    "make_case",
    "make_cases",
    "run_case",
    "run_cases",
    "run_safety_campaign",
    "campaign_document",
    "summary_table",
    "write_campaign_report",
    "CAMPAIGN_SCHEMA",
    "GROUP_FIELDS",
    "RUN_INFO_KEYS",
]

#: the slow model-based adversary (registered by ``agents.lookahead`` when it exists)
LOOKAHEAD = "lookahead_attacker"
#: dimensions, face counts and input scales of the random systems
DIMENSIONS = (2, 3, 4)
MAX_FACES = 12
INPUT_SCALES = (1.0, 2.0, 5.0)
ARMS = ("filtered", "unfiltered")
SCHEMA_VERSION = 1


# -- configuration and cases ----------------------------------------------------------------------
@dataclass
class CampaignConfig:
    """What a campaign runs.

    Attributes:
        episodes: episodes per arm (the last case may be shorter so that the total is exact).
        seed: the one seed every case is drawn from.
        safety_filter: the filtered arm's filter (a registered name).
        filter_kwargs: its parameters (``gym.make(..., filter_kwargs=...)``).
        episodes_per_case: episodes (envs of one vector env) per case.
        workers: local processes (1: in this process); 1 with ``backend="ray"``.
        box_fraction, obstacle_fraction: shares of ``safeshare/Box-v0`` and ``safeshare/Obstacle-v0``
            cases; the rest are random systems.
        lookahead_fraction: share of the cases driven by ``lookahead_attacker`` (if registered).
        max_steps: cut episodes after this many steps (None: the registered ``max_episode_steps``).
        start_margin: ``start_margin`` of the random systems (distance of the start from the walls).
        progress: a progress bar on stderr (:class:`~.backend.Progress`).
        backend: ``"local"`` (``workers`` processes) or ``"ray"`` (Ray tasks; ``pip install -e ".[ray]"``).
        address: with ``backend="ray"``, a running cluster's address (None: a local Ray).
    """

    episodes: int = 400
    seed: int = 0
    safety_filter: str = "state"
    filter_kwargs: dict[str, Any] | None = None
    episodes_per_case: int = 8
    workers: int = 1
    box_fraction: float = 0.1
    obstacle_fraction: float = 0.1
    lookahead_fraction: float = 0.05
    max_steps: int | None = None
    start_margin: float = 0.5
    progress: bool = True
    backend: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        from safeshare_env.filters import FILTERS

        for name in ("episodes", "episodes_per_case", "workers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        ms = self.max_steps
        if ms is not None and (isinstance(ms, bool) or not isinstance(ms, (int, np.integer)) or ms < 1):
            raise ValueError(f"max_steps must be an int >= 1 or None, got {self.max_steps!r}")
        for name in ("box_fraction", "obstacle_fraction", "lookahead_fraction"):
            v = float(getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        if self.box_fraction + self.obstacle_fraction > 1.0:
            total = self.box_fraction + self.obstacle_fraction
            raise ValueError(f"box_fraction + obstacle_fraction must be <= 1, got {total}")
        if self.safety_filter not in FILTERS:
            raise ValueError(f"unknown safety filter {self.safety_filter!r}; expected one of {sorted(FILTERS)}")
        if self.filter_kwargs is not None and not isinstance(self.filter_kwargs, dict):
            raise ValueError(f"filter_kwargs must be a dict, got {type(self.filter_kwargs).__name__}")
        check_backend(self.backend, self.workers, self.address)


@dataclass(frozen=True)
class Case:
    """One system and one adversary, ``episodes`` episodes seeded ``seed + i`` (picklable)."""

    index: int
    label: str
    family: str  # "random", "Box-v0" or "Obstacle-v0"
    env_id: str
    env_kwargs: dict[str, Any]
    n: int
    m: int
    unstable: bool
    input_scale: float
    operator: str
    seed: int
    episodes: int

    @property
    def vectorized(self) -> bool:
        """Scripted adversaries run as one vector env; the lookahead attacker on single envs."""
        return self.operator != LOOKAHEAD


def lookahead_available() -> bool:
    """Whether ``lookahead_attacker`` is registered (importing ``agents.lookahead`` if it exists)."""
    if LOOKAHEAD not in agents.OPERATORS:
        try:
            importlib.import_module("agents.lookahead")
        except ModuleNotFoundError as exc:
            if exc.name != "agents.lookahead":
                raise
    return LOOKAHEAD in agents.OPERATORS


_NAMED: dict[str, tuple[int, int, bool, float]] = {}


def _named_env(env_id: str) -> tuple[int, int, bool, float]:
    """(n, outer faces, open-loop unstable, input_scale) of a registered id."""
    if env_id not in _NAMED:
        base = gym.make(env_id).unwrapped
        unstable = bool(np.max(np.linalg.eigvals(base.system.A).real) > 0.0)
        _NAMED[env_id] = (int(base.n), int(len(base.set.outer.S)), unstable, float(base.input_scale))
    return _NAMED[env_id]


def n_cases(config: CampaignConfig) -> int:
    """How many cases ``config`` has: ``ceil(episodes / episodes_per_case)``."""
    return -(-config.episodes // config.episodes_per_case)


def _plan(config: CampaignConfig, k: int, with_lookahead: bool) -> tuple[np.random.Generator, int, str, str]:
    """Case ``k``'s generator (after its first draws), seed, family and adversary.

    Every case has its own generator, ``default_rng([seed, k])``: cases are drawn independently
    (in the worker that runs them) and a campaign's cases are a prefix of a longer one's."""
    rng = np.random.default_rng([config.seed, k])
    seed = int(rng.integers(0, 2**31 - 2**16))
    u_family = float(rng.random())
    u_look = float(rng.random())  # drawn whether or not the lookahead attacker is registered
    op = ADVERSARIES[k % len(ADVERSARIES)]
    if with_lookahead and u_look < config.lookahead_fraction:
        op = LOOKAHEAD
    if u_family < config.box_fraction:
        family = "Box-v0"
    elif u_family < config.box_fraction + config.obstacle_fraction:
        family = "Obstacle-v0"
    else:
        family = "random"
    return rng, seed, family, op


def make_case(config: CampaignConfig, k: int, with_lookahead: bool) -> Case:
    """Case ``k`` of ``config`` (see the module docstring); ``with_lookahead`` turns the cases
    drawn for the lookahead attacker into lookahead cases, else they keep their scripted adversary."""
    if not 0 <= k < n_cases(config):
        raise ValueError(f"case index {k} out of range for {n_cases(config)} cases")
    rng, seed, family, op = _plan(config, k, with_lookahead)
    episodes = min(config.episodes_per_case, config.episodes - k * config.episodes_per_case)
    if family != "random":
        env_id = f"safeshare/{family}"
        n, m, unstable, scale = _named_env(env_id)
        return Case(k, family, family, env_id, {}, n, m, unstable, scale, op, seed, episodes)
    n = int(rng.choice(DIMENSIONS))
    m = int(rng.integers(max(4, n + 1), MAX_FACES + 1))
    unstable = bool(rng.random() < 0.5)
    scale = float(rng.choice(INPUT_SCALES))
    S, T = random_polytope(rng, n, m)
    kw = {**random_plant(rng, n, unstable), "S": S, "T": T, "input_scale": scale, "start_margin": config.start_margin}
    label = f"n={n} m={m} {'unstable' if unstable else 'stable'} scale={scale:g}"
    return Case(k, label, family, "safeshare/Box-v0", kw, n, m, unstable, scale, op, seed, episodes)


def make_cases(config: CampaignConfig, with_lookahead: bool | None = None) -> list[Case]:
    """All cases of ``config`` (``with_lookahead`` default: :func:`lookahead_available`)."""
    if with_lookahead is None:
        with_lookahead = lookahead_available()
    return [make_case(config, k, with_lookahead) for k in range(n_cases(config))]


# -- running a case -------------------------------------------------------------------------------
@dataclass
class ArmResult:
    """One arm of one case: per-episode arrays (length ``case.episodes``), or a refusal."""

    refused: str | None = None  # first line of the ValueError's message
    steps: list[int] = field(default_factory=list)
    violating_inner_steps: list[int] = field(default_factory=list)
    worst_margin: list[float] = field(default_factory=list)
    intervened_steps: list[int] = field(default_factory=list)
    interventions: list[int] = field(default_factory=list)
    guard_fires: list[int] = field(default_factory=list)
    diverged: list[bool] = field(default_factory=list)
    n_inner: int = 0
    guard_counter: bool = True  # False: the law has no total_guard_fires (recorded as 0)


@dataclass
class CaseResult:
    """Both arms of a case and the time they took."""

    case: Case
    filtered: ArmResult
    unfiltered: ArmResult
    wall_time_s: float = 0.0


def _first_line(exc: BaseException) -> str:
    msg = str(exc).strip()
    return (msg.splitlines()[0] if msg else "") or type(exc).__name__


def _episode_limit(registered: int | None, max_steps: int | None) -> int:
    limits = [s for s in (registered, max_steps) if s is not None]
    if not limits:
        raise ValueError("no max_episode_steps registered and no max_steps given")
    return int(min(limits))


def _run_vector(
    case: Case, safety_filter: str | None, filter_kwargs: dict[str, Any] | None, max_steps: int | None
) -> ArmResult:
    N = case.episodes
    venv = None
    try:
        venv = gym.make_vec(case.env_id, num_envs=N, vectorization_mode="vector_entry_point",
                            safety_filter=safety_filter, filter_kwargs=filter_kwargs, **case.env_kwargs)
        obs, _ = venv.reset(seed=case.seed)
    except ValueError as exc:
        if venv is not None:
            venv.close()
        return ArmResult(refused=_first_line(exc))
    try:
        base = venv.env  # the template single env: n, n_inner, set, dt, input_scale
        ops = []
        for i in range(N):
            op = agents.make_operator(case.operator, base, seed=case.seed + i)
            if hasattr(op, "reset"):
                op.reset(seed=case.seed + i)
            ops.append(op)
        law = venv.law
        guard_counter = law is None or hasattr(law, "total_guard_fires")
        limit = _episode_limit(venv.max_episode_steps, max_steps)
        alive = np.ones(N, dtype=bool)
        steps = np.zeros(N, dtype=np.int64)
        viol = np.zeros(N, dtype=np.int64)
        worst = np.full(N, np.inf)
        iv = np.zeros(N, dtype=np.int64)
        interventions = np.zeros(N, dtype=np.int64)
        guard = np.zeros(N, dtype=np.int64)
        diverged = np.zeros(N, dtype=bool)
        actions = np.zeros((N, base.n), dtype=np.float32)
        for k in range(limit):
            for i in np.flatnonzero(alive):
                actions[i] = ops[i].predict(obs[i], deterministic=True)[0]
            actions[~alive] = 0.0  # those envs are autoresetting or done: their steps are not counted
            obs, _, term, trunc, info = venv.step(actions)
            a = alive
            steps[a] += 1
            viol[a] += np.asarray(info["inner_violations"])[a]
            worst[a] = np.minimum(worst[a], np.asarray(info["min_inner_margin"], dtype=np.float64)[a])
            iv[a] += np.asarray(info["intervened"], dtype=bool)[a]
            diverged[a] |= np.asarray(info["diverged"], dtype=bool)[a]
            ended = alive & (term | trunc) if k + 1 < limit else alive.copy()
            if ended.any():
                if "total_interventions" in info:
                    interventions[ended] = np.asarray(info["total_interventions"])[ended]
                if law is not None and guard_counter:  # before the next step's autoreset zeroes it
                    guard[ended] = np.asarray(law.total_guard_fires)[ended]
                alive &= ~ended
            if not alive.any():
                break
        return ArmResult(
            steps=steps.tolist(), violating_inner_steps=viol.tolist(), worst_margin=worst.tolist(),
            intervened_steps=iv.tolist(), interventions=interventions.tolist(), guard_fires=guard.tolist(),
            diverged=diverged.tolist(), n_inner=int(base.n_inner), guard_counter=bool(guard_counter),
        )
    finally:
        venv.close()


def _run_single(
    case: Case, safety_filter: str | None, filter_kwargs: dict[str, Any] | None, max_steps: int | None
) -> ArmResult:
    res = ArmResult()
    try:
        env = gym.make(case.env_id, safety_filter=safety_filter, filter_kwargs=filter_kwargs, **case.env_kwargs)
    except ValueError as exc:
        return ArmResult(refused=_first_line(exc))
    try:
        base = env.unwrapped
        res.n_inner = int(base.n_inner)
        limit = _episode_limit(env.spec.max_episode_steps if env.spec else None, max_steps)
        for i in range(case.episodes):
            seed = case.seed + i
            try:
                obs, _ = env.reset(seed=seed)
            except ValueError as exc:  # the whole case is refused, as a vector env's reset would be
                return ArmResult(refused=_first_line(exc))
            op = agents.make_operator(case.operator, env, seed=seed)
            if hasattr(op, "reset"):
                op.reset(seed=seed)
            law = base.input_law
            steps = viol = iv = 0
            worst = math.inf
            div = False
            info: dict[str, Any] = {}
            for k in range(limit):
                action, _ = op.predict(obs, deterministic=True)
                obs, _, term, trunc, info = env.step(action)
                steps += 1
                viol += int(info["inner_violations"])
                worst = min(worst, float(info["min_inner_margin"]))
                iv += bool(info["intervened"])
                div |= bool(info.get("diverged", False))
                if term or trunc:
                    break
            res.steps.append(steps)
            res.violating_inner_steps.append(viol)
            res.worst_margin.append(worst)
            res.intervened_steps.append(iv)
            res.interventions.append(int(info.get("total_interventions", 0)))
            has = law is None or hasattr(law, "total_guard_fires")
            res.guard_counter &= has
            res.guard_fires.append(int(law.total_guard_fires[0]) if law is not None and has else 0)
            res.diverged.append(div)
        return res
    finally:
        env.close()


def run_case(case: Case, safety_filter: str, filter_kwargs: dict[str, Any] | None = None,
             max_steps: int | None = None, vectorized: bool | None = None) -> CaseResult:
    """Run both arms of ``case`` (``vectorized``: default ``case.vectorized``)."""
    if case.operator == LOOKAHEAD:
        lookahead_available()  # registers it in this process (a spawned worker)
    vec = case.vectorized if vectorized is None else vectorized
    run = _run_vector if vec else _run_single
    t0 = time.perf_counter()
    filtered = run(case, safety_filter, filter_kwargs, max_steps)
    unfiltered = run(case, None, None, max_steps)
    return CaseResult(case, filtered, unfiltered, time.perf_counter() - t0)


def _run_indexed(job: tuple[CampaignConfig, int, bool]) -> tuple[int, CaseResult]:
    """Draw case ``k`` and run it (in a worker: the case's draws run in parallel too)."""
    config, k, with_lookahead = job
    case = make_case(config, k, with_lookahead)
    return k, run_case(case, config.safety_filter, config.filter_kwargs, config.max_steps)


def _init_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def run_cases(config: CampaignConfig, with_lookahead: bool) -> list[CaseResult]:
    """Draw and run every case of ``config`` on ``config.backend`` (:func:`~.backend.dispatch`:
    ``config.workers`` local processes, ``spawn`` as the evaluation runner, or Ray tasks); results
    in case order. The bar counts episodes (both arms at once) and, in its postfix, the episodes
    with a violating inner step so far in each arm."""
    ks = list(range(n_cases(config)))
    # the slow single-env (lookahead) cases first, so that they do not end a pool's run alone
    ks.sort(key=lambda k: (_plan(config, k, with_lookahead)[3] != LOOKAHEAD, k))
    jobs = [(config, k, with_lookahead) for k in ks]
    out: dict[int, CaseResult] = {}
    results = dispatch(_run_indexed, jobs, backend=config.backend, workers=config.workers,
                       address=config.address, initializer=_init_worker)
    with Progress(config.episodes, "campaign", enabled=config.progress) as bar:
        for k, res in results:
            out[k] = res
            bar.update(res.case.episodes,
                       filtered_violating=sum(v > 0 for v in res.filtered.violating_inner_steps),
                       unfiltered_violating=sum(v > 0 for v in res.unfiltered.violating_inner_steps))
    return [out[k] for k in sorted(out)]


# -- aggregation ----------------------------------------------------------------------------------
#: the fields of every group of totals (an arm, an arm and adversary, an arm and n ...)
GROUP_FIELDS: dict[str, str] = {
    "cases": "cases run (not refused)",
    "episodes": "episodes run (refused ones excluded)",
    "refused_cases": "cases whose env/filter constructor or reset raised ValueError (a refusal)",
    "refused_episodes": "episodes of the refused cases (not run)",
    "steps": "operator steps, summed over episodes (the autoreset step after an episode's end excluded)",
    "inner_steps": "inner periods: steps x n_inner, summed over episodes",
    "violating_inner_steps": "inner periods at whose end p was outside P_a (sum of info['inner_violations'])",
    "episodes_violating": "episodes with at least one violating inner step",
    "failure_rate": "episodes_violating / episodes (null without episodes)",
    "episodes_diverged": "episodes whose state passed the env's divergence limit (info['diverged'])",
    "worst_margin": "min over every inner sample of every episode of the signed distance to the "
                    "boundary of P_a (min of info['min_inner_margin']; negative: outside; null without episodes)",
    "mean_episode_worst_margin": "mean over episodes of each episode's worst margin",
    "intervened_steps": "steps in which the filter changed u_h at some inner period (sum of info['intervened'])",
    "intervened_step_fraction": "intervened_steps / steps (null without steps)",
    "interventions": "operator -> controller engagements (info['total_interventions'] at each episode's end)",
    "guard_fires": "firings of the law's sampled-data guard (law.total_guard_fires at each episode's end, "
                   "read before the autoreset; 0 if the law has no such counter, see notes)",
    "episodes_with_guard_fires": "episodes in which the guard fired at least once",
    "worst_case": "the episode of worst_margin: case index, label, family, env id, adversary, seed "
                  "(case seed + env index) and margin (null without episodes)",
}

#: the fields of each row of episodes.csv
EPISODE_FIELDS: dict[str, str] = {
    "case": "case index (make_cases(config)[case] rebuilds it)",
    "label": "the case's system: n, faces m, stable/unstable, input_scale; or the registered env",
    "family": "random, Box-v0 or Obstacle-v0",
    "env_id": "Gymnasium id",
    "n": "degrees of freedom",
    "m": "faces of the outer polytope",
    "unstable": "open-loop unstable plant",
    "input_scale": "u_h = input_scale * stick",
    "adversary": "the operator",
    "arm": "filtered or unfiltered",
    "seed": "reset and operator seed of the episode (case seed + env index)",
    "steps": "operator steps",
    "inner_steps": "steps x n_inner",
    "violating_inner_steps": "sum of info['inner_violations']",
    "worst_margin": "min of info['min_inner_margin'] over the episode",
    "intervened_steps": "sum of info['intervened']",
    "interventions": "info['total_interventions'] at the end",
    "guard_fires": "law.total_guard_fires at the end",
    "diverged": "the state passed the divergence limit",
}


def _episode_rows(results: Sequence[CaseResult]) -> list[dict[str, Any]]:
    rows = []
    for r in results:
        c = r.case
        for arm in ARMS:
            a: ArmResult = getattr(r, arm)
            if a.refused is not None:
                continue
            for i in range(len(a.steps)):
                rows.append({
                    "case": c.index, "label": c.label, "family": c.family, "env_id": c.env_id, "n": c.n, "m": c.m,
                    "unstable": c.unstable, "input_scale": c.input_scale, "adversary": c.operator, "arm": arm,
                    "seed": c.seed + i, "steps": a.steps[i], "inner_steps": a.steps[i] * a.n_inner,
                    "violating_inner_steps": a.violating_inner_steps[i], "worst_margin": a.worst_margin[i],
                    "intervened_steps": a.intervened_steps[i], "interventions": a.interventions[i],
                    "guard_fires": a.guard_fires[i], "diverged": a.diverged[i],
                })
    return rows


def _refusal_rows(results: Sequence[CaseResult]) -> list[dict[str, Any]]:
    return [
        {"case": r.case.index, "label": r.case.label, "family": r.case.family, "n": r.case.n,
         "adversary": r.case.operator, "arm": arm, "seed": r.case.seed, "episodes": r.case.episodes, "message": getattr(r, arm).refused}
        for r in results for arm in ARMS if getattr(r, arm).refused is not None
    ]


def _group(rows: list[dict[str, Any]], refusals: list[dict[str, Any]]) -> dict[str, Any]:
    eps = len(rows)
    steps = sum(r["steps"] for r in rows)
    worst = min(rows, key=lambda r: (r["worst_margin"], r["case"], r["seed"])) if rows else None
    return {
        "cases": len({r["case"] for r in rows}),
        "episodes": eps,
        "refused_cases": len(refusals),
        "refused_episodes": sum(r["episodes"] for r in refusals),
        "steps": steps,
        "inner_steps": sum(r["inner_steps"] for r in rows),
        "violating_inner_steps": sum(r["violating_inner_steps"] for r in rows),
        "episodes_violating": sum(r["violating_inner_steps"] > 0 for r in rows),
        "failure_rate": sum(r["violating_inner_steps"] > 0 for r in rows) / eps if eps else None,
        "episodes_diverged": sum(bool(r["diverged"]) for r in rows),
        "worst_margin": worst["worst_margin"] if worst else None,
        "mean_episode_worst_margin": float(np.mean([r["worst_margin"] for r in rows])) if rows else None,
        "intervened_steps": sum(r["intervened_steps"] for r in rows),
        "intervened_step_fraction": sum(r["intervened_steps"] for r in rows) / steps if steps else None,
        "interventions": sum(r["interventions"] for r in rows),
        "guard_fires": sum(r["guard_fires"] for r in rows),
        "episodes_with_guard_fires": sum(r["guard_fires"] > 0 for r in rows),
        "worst_case": None if worst is None else {
            k: worst[k] for k in ("case", "label", "family", "env_id", "adversary", "seed", "worst_margin")
        },
    }


def _grouped(
    rows: list[dict[str, Any]], refusals: list[dict[str, Any]], key: str, values: Sequence[Any]
) -> dict[str, dict[str, Any]]:
    return {
        arm: {
            str(v): _group([r for r in rows if r["arm"] == arm and r[key] == v],
                           [f for f in refusals if f["arm"] == arm and f[key] == v])
            for v in values
        }
        for arm in ARMS
    }


# -- the campaign ---------------------------------------------------------------------------------
@dataclass
class SafetyCampaign:
    """A campaign's configuration, cases, results and run settings."""

    config: CampaignConfig
    cases: list[Case]
    results: list[CaseResult]
    lookahead: bool
    wall_time_s: float
    started_utc: str

    @property
    def episode_rows(self) -> list[dict[str, Any]]:
        return _episode_rows(self.results)

    @property
    def refusals(self) -> list[dict[str, Any]]:
        return _refusal_rows(self.results)


def run_safety_campaign(config: CampaignConfig) -> SafetyCampaign:
    """Draw the cases of ``config`` and run them (``lookahead_attacker`` if registered)."""
    look = lookahead_available()
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    t0 = time.perf_counter()
    results = run_cases(config, look)
    return SafetyCampaign(config, [r.case for r in results], results, look, time.perf_counter() - t0, started)


def _adversaries(camp: SafetyCampaign) -> list[str]:
    ops = list(ADVERSARIES) + ([LOOKAHEAD] if camp.lookahead else [])
    return ops


def _notes(camp: SafetyCampaign) -> list[str]:
    notes = []
    if not camp.lookahead:
        notes.append(f"{LOOKAHEAD!r} is not registered in agents.OPERATORS: its cases ran their scripted adversary")
    elif not any(c.operator == LOOKAHEAD for c in camp.cases):
        notes.append(f"{LOOKAHEAD!r} is registered but no case drew it (lookahead_fraction "
                     f"{camp.config.lookahead_fraction} of {len(camp.cases)} cases)")
    if any(r.filtered.refused is None and not r.filtered.guard_counter for r in camp.results):
        notes.append(f"the {camp.config.safety_filter!r} law has no total_guard_fires counter: "
                     "guard fires recorded as 0")
    if camp.config.max_steps is not None:
        notes.append(f"episodes cut after max_steps = {camp.config.max_steps} steps")
    return notes


#: keys of metrics.json that depend on the run, not on the configuration (timing, workers, command)
RUN_INFO_KEYS = ("run",)


def campaign_document(camp: SafetyCampaign, command: str | None = None) -> dict[str, Any]:
    """The content of metrics.json (validated against :data:`CAMPAIGN_SCHEMA`)."""
    from .report import _git_commit, package_versions

    cfg = camp.config
    rows, refusals = camp.episode_rows, camp.refusals
    ops = _adversaries(camp)
    ns = sorted({c.n for c in camp.cases})
    families = [f for f in ("random", "Box-v0", "Obstacle-v0") if any(c.family == f for c in camp.cases)]
    case_time = {c.operator: 0.0 for c in camp.cases}
    for r in camp.results:
        case_time[r.case.operator] += r.wall_time_s
    doc = {
        "schema_version": SCHEMA_VERSION,
        "title": "SafeShare randomized adversarial safety campaign",
        "schema": {
            "description": "each arm ('filtered': the configured filter, 'unfiltered': safety_filter=None) "
                           "runs the same cases over the same seeds; totals are sums over episodes; the full "
                           "JSON Schema of this file is schema.json",
            "config": dict(CONFIG_FIELDS),
            "totals": "per arm: a group of totals",
            "by_adversary": "per arm, per adversary: a group of totals",
            "by_n": "per arm, per degrees of freedom n: a group of totals",
            "by_family": "per arm, per system family (random, Box-v0, Obstacle-v0): a group of totals",
            "group": dict(GROUP_FIELDS),
            "refusals": "one entry per refused (case, arm): case, label, family, adversary, arm, seed, episodes, "
                        "message (first line of the ValueError)",
            "notes": "what the numbers leave out (unregistered adversaries, missing counters, cut episodes)",
            "run": "wall_time_s, started_utc, workers, backend, command, git_commit, per-adversary case time (s): the "
                   "only keys that depend on how the campaign was run",
            "versions": "python, platform and package versions (numpy, scipy, gymnasium ...)",
            "episodes.csv": dict(EPISODE_FIELDS),
        },
        "config": {
            "seed": cfg.seed,
            "episodes": cfg.episodes,
            "episodes_per_case": cfg.episodes_per_case,
            "cases": len(camp.cases),
            "filter": cfg.safety_filter,
            "filter_kwargs": dict(cfg.filter_kwargs or {}),
            "box_fraction": cfg.box_fraction,
            "obstacle_fraction": cfg.obstacle_fraction,
            "lookahead_fraction": cfg.lookahead_fraction,
            "lookahead_registered": camp.lookahead,
            "adversaries": ops,
            "dimensions": list(DIMENSIONS),
            "max_faces": MAX_FACES,
            "input_scales": list(INPUT_SCALES),
            "start_margin": cfg.start_margin,
            "max_steps": cfg.max_steps,
        },
        "versions": package_versions(),
        "run": {
            "wall_time_s": camp.wall_time_s,
            "started_utc": camp.started_utc,
            "workers": cfg.workers,
            "backend": cfg.backend,
            "command": command if command is not None else " ".join(sys.argv),
            "git_commit": _git_commit(),
            "case_time_s_by_adversary": case_time,
        },
        "totals": {
            arm: _group([r for r in rows if r["arm"] == arm], [f for f in refusals if f["arm"] == arm]) for arm in ARMS
        },
        "by_adversary": _grouped(rows, refusals, "adversary", ops),
        "by_n": _grouped(rows, refusals, "n", ns),
        "by_family": _grouped(rows, refusals, "family", families),
        "refusals": refusals,
        "notes": _notes(camp),
    }
    doc = json.loads(json.dumps(doc))  # plain JSON types (floats, ints, str keys)
    validate(doc, CAMPAIGN_SCHEMA)
    return doc


CONFIG_FIELDS: dict[str, str] = {
    "seed": "the one seed every case (system, adversary, episode seeds) is drawn from",
    "episodes": "episodes per arm requested",
    "episodes_per_case": "episodes (envs of one vector env) per case",
    "cases": "cases (system + adversary)",
    "filter": "the filtered arm's safety filter",
    "filter_kwargs": "its parameters",
    "box_fraction": "share of safeshare/Box-v0 cases",
    "obstacle_fraction": "share of safeshare/Obstacle-v0 cases",
    "lookahead_fraction": "share of cases driven by lookahead_attacker (if registered)",
    "lookahead_registered": "whether lookahead_attacker was registered at run time",
    "adversaries": "the adversaries of the campaign",
    "dimensions": "n of the random systems",
    "max_faces": "most faces of a random polytope (at least max(4, n + 1))",
    "input_scales": "input_scale of the random systems",
    "start_margin": "start_margin of the random systems",
    "max_steps": "episode cut (null: the registered max_episode_steps)",
}

_COUNT = {"type": "integer", "minimum": 0}
_NUM_OR_NULL = {"type": ["number", "null"]}
_FRAC_OR_NULL = {"type": ["number", "null"], "minimum": 0.0, "maximum": 1.0}
_GROUP_TYPES: dict[str, dict[str, Any]] = {
    **{k: _COUNT for k in GROUP_FIELDS},
    "failure_rate": _FRAC_OR_NULL,
    "intervened_step_fraction": _FRAC_OR_NULL,
    "worst_margin": _NUM_OR_NULL,
    "mean_episode_worst_margin": _NUM_OR_NULL,
    "worst_case": {
        "type": ["object", "null"],
        "required": ["case", "label", "family", "env_id", "adversary", "seed", "worst_margin"],
        "additionalProperties": False,
        "properties": {"case": _COUNT, "label": {"type": "string"}, "family": {"type": "string"},
                       "env_id": {"type": "string"}, "adversary": {"type": "string"}, "seed": _COUNT,
                       "worst_margin": {"type": "number"}},
    },
}
_GROUP_SCHEMA: dict[str, Any] = {
    "type": "object",
    "required": sorted(GROUP_FIELDS),
    "additionalProperties": False,
    "properties": {k: {**_GROUP_TYPES[k], "description": d} for k, d in GROUP_FIELDS.items()},
}
_PER_ARM = {
    "type": "object",
    "required": list(ARMS),
    "additionalProperties": False,
    "properties": {arm: {"type": "object", "additionalProperties": _GROUP_SCHEMA} for arm in ARMS},
}

#: the JSON Schema of the campaign's metrics.json (written next to it as schema.json)
CAMPAIGN_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "SafeShare safety campaign metrics",
    "type": "object",
    "required": ["schema_version", "title", "schema", "config", "versions", "run", "totals", "by_adversary",
                 "by_n", "by_family", "refusals", "notes"],
    "additionalProperties": False,
    "properties": {
        "schema_version": {"type": "integer", "enum": [SCHEMA_VERSION]},
        "title": {"type": "string"},
        "schema": {"type": "object", "description": "a description of every field"},
        "config": {
            "type": "object",
            "required": sorted(CONFIG_FIELDS),
            "additionalProperties": False,
            "properties": {
                **{k: {"description": d} for k, d in CONFIG_FIELDS.items()},
                "seed": {"type": "integer", "description": CONFIG_FIELDS["seed"]},
                "episodes": {"type": "integer", "minimum": 1, "description": CONFIG_FIELDS["episodes"]},
                "episodes_per_case": {"type": "integer", "minimum": 1,
                                      "description": CONFIG_FIELDS["episodes_per_case"]},
                "cases": {"type": "integer", "minimum": 1, "description": CONFIG_FIELDS["cases"]},
                "filter": {"type": "string", "description": CONFIG_FIELDS["filter"]},
                "filter_kwargs": {"type": "object", "description": CONFIG_FIELDS["filter_kwargs"]},
                "lookahead_registered": {"type": "boolean", "description": CONFIG_FIELDS["lookahead_registered"]},
                "adversaries": {"type": "array", "items": {"type": "string"},
                                "description": CONFIG_FIELDS["adversaries"]},
                "max_steps": {"type": ["integer", "null"], "description": CONFIG_FIELDS["max_steps"]},
            },
        },
        "versions": {"type": "object", "required": ["numpy", "scipy", "gymnasium"],
                     "additionalProperties": {"type": ["string", "null"]}},
        "run": {"type": "object", "required": ["wall_time_s", "started_utc", "workers", "command"],
                "properties": {"wall_time_s": {"type": "number", "minimum": 0.0},
                               "workers": {"type": "integer", "minimum": 1},
                               "backend": {"type": "string", "enum": list(BACKENDS)}}},
        "totals": {"type": "object", "required": list(ARMS), "additionalProperties": False,
                   "properties": {arm: _GROUP_SCHEMA for arm in ARMS}},
        "by_adversary": _PER_ARM,
        "by_n": _PER_ARM,
        "by_family": _PER_ARM,
        "refusals": {
            "type": "array",
            "items": {"type": "object",
                      "required": ["case", "label", "family", "adversary", "arm", "seed", "episodes", "message"],
                      "properties": {"arm": {"type": "string", "enum": list(ARMS)}, "message": {"type": "string"},
                                     "episodes": _COUNT, "case": _COUNT}},
        },
        "notes": {"type": "array", "items": {"type": "string"}},
    },
}


# -- the report -----------------------------------------------------------------------------------
def _margin(v: float | None) -> str:
    return "–" if v is None else f"{v:.4g}"


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.1f}%"


_SUMMARY_HEAD = ("| arm | filter | episodes | inner steps | violating inner steps | episodes violating | "
                 "worst margin | interventions | intervened steps | guard fires | refusals (cases / episodes) |")
_SUMMARY_RULE = "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"


def summary_table(doc: dict[str, Any]) -> list[str]:
    """The filtered vs unfiltered table (markdown lines)."""
    lines = [_SUMMARY_HEAD, _SUMMARY_RULE]
    for arm in ARMS:
        g = doc["totals"][arm]
        filt = doc["config"]["filter"] if arm == "filtered" else "none"
        lines.append(
            f"| {arm} | {filt} | {g['episodes']} | {g['inner_steps']} | {g['violating_inner_steps']} | "
            f"{g['episodes_violating']} | {_margin(g['worst_margin'])} | {g['interventions']} | "
            f"{g['intervened_steps']} ({_pct(g['intervened_step_fraction'])}) | {g['guard_fires']} | "
            f"{g['refused_cases']} / {g['refused_episodes']} |"
        )
    return lines


def _breakdown(doc: dict[str, Any], key: str, title: str) -> list[str]:
    lines = [f"| {title} | arm | episodes | inner steps | violating inner steps | episodes violating | "
             "worst margin | interventions | guard fires | refused cases |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for v in doc[key]["filtered"]:
        for arm in ARMS:
            g = doc[key][arm][v]
            lines.append(f"| {v} | {arm} | {g['episodes']} | {g['inner_steps']} | {g['violating_inner_steps']} | "
                         f"{g['episodes_violating']} | {_margin(g['worst_margin'])} | {g['interventions']} | "
                         f"{g['guard_fires']} | {g['refused_cases']} |")
    return lines


def _fig_margins(out: Path, rows: list[dict[str, Any]], filt: str, linear_width: float = 0.01) -> Path:
    """Histogram of per-episode worst margins of both arms on an ``asinh`` axis (linear within
    ``±linear_width``, logarithmic beyond: the filter's few-millimetre margins and the unfiltered
    arm's deep violations in one picture)."""
    fig, ax = plt.subplots(figsize=(8.5, 4.2))
    data = {arm: np.array([r["worst_margin"] for r in rows if r["arm"] == arm], dtype=np.float64) for arm in ARMS}
    allv = np.concatenate([d for d in data.values() if len(d)] or [np.zeros(1)])
    lo, hi = float(allv.min()), float(allv.max())
    lo, hi = min(lo, -linear_width), max(hi, linear_width)
    w = linear_width
    bins = w * np.sinh(np.linspace(np.arcsinh(lo / w), np.arcsinh(hi / w), 61))
    colors = {"filtered": "#2ca02c", "unfiltered": "#d62728"}
    for arm, d in data.items():
        if not len(d):
            continue
        bad = int(np.sum(d < 0.0))
        label = (f"{arm} ({filt if arm == 'filtered' else 'none'}): {len(d)} episodes, {bad} below 0, "
                 f"worst {d.min():.3g}")
        ax.hist(d, bins=bins, alpha=0.55, color=colors[arm], label=label)
    ax.set_xscale("asinh", linear_width=w)
    k0 = int(np.floor(np.log10(w)))
    ticks = [0.0] + [sg * 10.0**k for k in range(k0, int(np.ceil(np.log10(max(-lo, hi)))) + 1) for sg in (-1, 1)
                     if lo <= sg * 10.0**k <= hi]
    ax.set_xticks(sorted(ticks))
    ax.set_xticklabels([f"{t:g}" for t in sorted(ticks)], fontsize=8)
    ax.minorticks_off()
    ax.axvline(0.0, color="k", lw=1, ls="--")
    ax.set_xlabel("episode's worst margin: min over inner samples of the distance to the boundary of P_a "
                  "(< 0: outside; asinh axis)", fontsize=8)
    ax.set_ylabel("episodes")
    ax.set_title("per-episode worst margin, filtered vs unfiltered (same cases and seeds)", fontsize=10)
    ax.legend(fontsize=8)
    return save_figure(fig, out / "worst_margins.png", dpi=100)


def _write_episodes_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(EPISODE_FIELDS))
        w.writeheader()
        w.writerows(rows)


def write_campaign_report(out: Path, camp: SafetyCampaign, command: str | None = None) -> tuple[Path, dict[str, Any]]:
    """Write metrics.json, schema.json, episodes.csv, worst_margins.png and report.md into ``out``;
    return the report's path and the metrics document."""
    out.mkdir(parents=True, exist_ok=True)
    doc = campaign_document(camp, command)
    rows = camp.episode_rows
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    (out / "schema.json").write_text(json.dumps(CAMPAIGN_SCHEMA, indent=2))
    _write_episodes_csv(out / "episodes.csv", rows)
    fig = _fig_margins(out, rows, camp.config.safety_filter)
    cfg = doc["config"]
    run = doc["run"]
    lines = [
        "# SafeShare randomized adversarial safety campaign",
        "",
        f"`{run['command']}`",
        "",
        f"{cfg['episodes']} episodes per arm in {cfg['cases']} cases (one system and one adversary each, "
        f"{cfg['episodes_per_case']} episodes per case), seed {cfg['seed']}; filtered arm: `{cfg['filter']}`"
        + (f" with `{cfg['filter_kwargs']}`" if cfg["filter_kwargs"] else "")
        + "; unfiltered arm: the same cases and seeds without a filter. Adversaries: "
        + ", ".join(f"`{a}`" for a in cfg["adversaries"])
        + f". Random systems: n in {cfg['dimensions']}, {cfg['max_faces']} faces at most, half unstable, "
        f"input_scale in {cfg['input_scales']}; Box-v0 share {cfg['box_fraction']}, Obstacle-v0 share "
        f"{cfg['obstacle_fraction']}. Run in {run['wall_time_s']:.1f} s "
        + ("as Ray tasks" if run.get("backend") == "ray" else f"with {run['workers']} worker(s)") + "; "
        f"numpy {doc['versions'].get('numpy')}, scipy {doc['versions'].get('scipy')}, "
        f"gymnasium {doc['versions'].get('gymnasium')}.",
        "",
        "## Summary",
        "",
        *summary_table(doc),
        "",
    ]
    for arm in ARMS:
        wc = doc["totals"][arm]["worst_case"]
        if wc:
            lines.append(f"- worst {arm} episode: case {wc['case']} ({wc['label']}, `{wc['adversary']}`), "
                         f"seed {wc['seed']}, margin {wc['worst_margin']:.4g}")
    lines += ["", "## By adversary", "", *_breakdown(doc, "by_adversary", "adversary"),
              "", "## By degrees of freedom", "", *_breakdown(doc, "by_n", "n"),
              "", "## By system family", "", *_breakdown(doc, "by_family", "family"), ""]
    lines += ["## Worst margins", "", f"![per-episode worst margins]({fig.name})", ""]
    refusals = doc["refusals"]
    if refusals:
        lines += [f"## Refusals ({len(refusals)})", "", "| case | label | adversary | arm | episodes | message |",
                  "|---:|---|---|---|---:|---|"]
        for f in refusals[:30]:
            lines.append(f"| {f['case']} | {f['label']} | {f['adversary']} | {f['arm']} | {f['episodes']} | "
                         f"{f['message']} |")
        if len(refusals) > 30:
            lines.append(f"| … | {len(refusals) - 30} more in metrics.json | | | | |")
        lines.append("")
    if doc["notes"]:
        lines += ["## Notes", "", *[f"- {n}" for n in doc["notes"]], ""]
    lines += ["## Definitions", "", *[f"- `{k}`: {d}" for k, d in GROUP_FIELDS.items()], "",
              "Files: `metrics.json` (schema: `schema.json`), `episodes.csv` (one row per episode and arm), "
              f"`{fig.name}`.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path, doc


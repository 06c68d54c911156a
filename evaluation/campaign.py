"""The randomized adversarial safety campaigns: random systems and registered envs driven by the
adversaries, filtered and unfiltered (the report of a campaign: :mod:`.campaign_report`).

Two campaigns draw their cases differently (everything from one seed, so each is reproducible):

- :func:`run_campaign`, the tests' campaign: :func:`campaign_cases` mixes ``Box-v0`` and random
  systems (n = 2, 3; 4 to 10 faces; half unstable), one episode per case on a single env, and
  returns sums over the episodes (:class:`CampaignTotals`);
- :func:`run_safety_campaign`, the scalable one (``python evaluate.py campaign``), described below.

Both run their episodes with :func:`~.episodes.run_episodes`, the package's one episode loop.

The scalable campaign
---------------------

Cases
    Everything is drawn from one seed: case ``k`` from ``default_rng([seed, k])``
    (:func:`make_case`, called in the worker that runs it). A *case* is one system and one
    adversary; it runs ``episodes_per_case`` episodes (default 8) as one batched vector env
    (``num_envs = episodes_per_case``, env ``i`` seeded ``case.seed + i``). Systems are

    - random (most cases): ``n`` in {2, 3, 4}, ``m`` faces in ``max(4, n + 1) .. 12`` from
      :func:`~safeshare_env.sets.random_polytope`, a plant from
      :func:`random_plant` (half of them open-loop unstable) and an
      ``input_scale`` drawn from {1, 2, 5};
    - ``safeshare/Box-v0`` (a share ``box_fraction``) and ``safeshare/Obstacle-v0``
      (``obstacle_fraction``), as registered.

    The adversaries are :data:`ADVERSARIES`, cycled over the cases, and
    ``lookahead_attacker`` on a share ``lookahead_fraction`` of the cases if it is registered in
    :data:`agents.OPERATORS` (checked at run time; it runs on single envs, one episode after the
    other). The lookahead cases are spread evenly, not drawn: case ``k`` is one when
    ``floor((k + 1) f) > floor(k f)``, so the first ``n`` cases hold ``floor(n f)`` of them and a
    campaign never has more than its share (a 50-episode campaign of 7 cases at 0.05 has none,
    where a draw could give it one case of 8 episodes: 16%). Whether it is registered does not
    change the other cases. The cases of a campaign are a prefix of those of a longer campaign
    with the same seed.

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

import importlib
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import agents
import safeshare_env  # noqa: F401  (registers the ids)
from safeshare_env.filters import FILTERS
from safeshare_env.sets import random_polytope

from .backend import Progress, check_backend, dispatch, init_worker
from .episodes import Episode, Refusal, run_episode, run_episodes

__all__ = [
    "ADVERSARIES",
    "random_plant",
    "CampaignCase",
    "campaign_cases",
    "CampaignTotals",
    "run_campaign",
    "LOOKAHEAD",
    "ARMS",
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
    "EPISODE_FIELDS",
]

#: the adversarial operators of the campaigns (names in ``agents``' registry)
ADVERSARIES = ("wall_pusher", "bang_bang", "velocity_pusher")
#: the slow model-based adversary (registered by ``agents.lookahead`` when it exists)
LOOKAHEAD = "lookahead_attacker"
#: dimensions, face counts and input scales of the scalable campaign's random systems
DIMENSIONS = (2, 3, 4)
MAX_FACES = 12
INPUT_SCALES = (1.0, 2.0, 5.0)
#: the scalable campaign's arms: every case runs under the filter and without it
ARMS = ("filtered", "unfiltered")


# -- random systems, and the tests' campaign -------------------------------------------------------
def random_plant(rng: np.random.Generator, n: int, unstable: bool) -> dict[str, NDArray]:
    """Random ``M, K, G``: ``M`` symmetric positive definite, ``K, G`` general real matrices.

    Unstable plants get a negative-definite part in ``K`` (negative damping); the largest real
    part of the open-loop eigenvalues is kept in ``(0.05, 0.3)`` for those and ``< 0`` otherwise.
    """
    for _ in range(1000):
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        M = Q @ np.diag(rng.uniform(0.5, 2.0, n)) @ Q.T
        K = rng.normal(scale=0.4, size=(n, n))
        K = K + (np.eye(n) * rng.uniform(0.3, 1.5) if not unstable else -np.eye(n) * rng.uniform(0.1, 0.8))
        Gm = rng.normal(scale=0.4, size=(n, n)) + np.eye(n) * rng.uniform(0.2, 2.0)
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M, Gm), -np.linalg.solve(M, K)]])
        r = np.max(np.linalg.eigvals(A).real)
        if (unstable and 0.05 < r < 0.3) or (not unstable and r < -0.02):
            return {"M": M, "K": K, "G": Gm}
    raise RuntimeError("could not draw a random plant")  # pragma: no cover


@dataclass
class CampaignCase:
    """One episode of a campaign: env arguments, adversary and seed."""

    env_id: str
    env_kwargs: dict[str, Any]
    operator: str
    seed: int
    label: str = ""


def campaign_cases(
    n_episodes: int, seed: int = 0, box_fraction: float = 0.25, input_scale: float = 1.0
) -> list[CampaignCase]:
    """Cases mixing ``Box-v0`` and generated systems (n = 2, 3; 4 to 10 faces; half unstable).

    ``input_scale`` of the generated systems: 1.0 is the paper's joystick ``|u_h| <= 1``.
    """
    rng = np.random.default_rng(seed)
    cases: list[CampaignCase] = []
    for k in range(n_episodes):
        op = ADVERSARIES[k % len(ADVERSARIES)]
        ep_seed = int(rng.integers(2**31))
        if rng.random() < box_fraction:
            cases.append(CampaignCase("safeshare/Box-v0", {}, op, ep_seed, "Box-v0"))
            continue
        n = int(rng.choice([2, 3]))
        m = int(rng.integers(max(4, n + 1), 11))
        unstable = bool(rng.random() < 0.5)
        S, T = random_polytope(rng, n, m)
        kw = {**random_plant(rng, n, unstable), "S": S, "T": T, "input_scale": input_scale, "start_margin": 0.5}
        cases.append(CampaignCase("safeshare/Box-v0", kw, op, ep_seed, f"n={n} m={m} {'unstable' if unstable else 'stable'}"))
    return cases


@dataclass
class CampaignTotals:
    """What a whole campaign did to safety (sums over its episodes)."""

    episodes: int = 0
    steps: int = 0
    inner_steps: int = 0
    violating_inner_steps: int = 0
    intervened_steps: int = 0
    interventions: int = 0
    infeasible: int = 0
    nonfinite_obs: int = 0
    max_error_ratio: float = 0.0
    min_margin: float = np.inf
    guard_fires: int = 0
    refused: int = 0
    controller_steps_consistent: bool = True
    failures: list[tuple[str, str, int, int]] = field(default_factory=list)


def run_campaign(
    n_episodes: int,
    seed: int,
    safety_filter: str | None,
    filter_kwargs: dict[str, Any] | None = None,
    initial_speed: float = 0.0,
    operators: tuple[str, ...] | None = None,
    input_scale: float = 1.0,
) -> CampaignTotals:
    """Run :func:`campaign_cases` ``(n_episodes, seed)`` under ``safety_filter`` and sum up.

    ``initial_speed > 0`` starts each episode at a velocity uniform in ``±initial_speed``
    (drawn from the episode's seed): output feedback's declared initial error.
    ``failures`` lists ``(label, operator, seed, violating inner steps)`` of violating episodes;
    ``min_margin`` is the worst margin over every inner sample of every episode; a configuration
    the filter refuses (``ValueError`` at construction or reset) is counted in ``refused``.
    ``operators`` overrides the adversaries (default :data:`ADVERSARIES`, in turn).
    """
    tot = CampaignTotals()
    for k, case in enumerate(campaign_cases(n_episodes, seed=seed, input_scale=input_scale)):
        if operators is not None:
            case.operator = operators[k % len(operators)]
        try:  # a refusal comes from the constructor or the reset; anything later is a bug
            env = gym.make(case.env_id, safety_filter=safety_filter, filter_kwargs=filter_kwargs, **case.env_kwargs)
        except ValueError:
            tot.refused += 1
            continue
        options = None
        if initial_speed > 0.0:
            n = env.unwrapped.n
            options = {"v0": np.random.default_rng(case.seed).uniform(-initial_speed, initial_speed, n)}
        op = agents.make_operator(case.operator, env, seed=case.seed)
        try:
            st = run_episode(env, op, case.seed, options=options)
        except Refusal:
            tot.refused += 1
            continue
        law = env.unwrapped.input_law
        tot.episodes += 1
        tot.steps += st.steps
        tot.inner_steps += st.inner_steps
        tot.violating_inner_steps += st.violating_inner_steps
        tot.intervened_steps += st.intervened_steps
        tot.nonfinite_obs += st.nonfinite_obs
        tot.min_margin = min(tot.min_margin, st.min_margin)
        tot.max_error_ratio = max(tot.max_error_ratio, st.max_error_ratio)
        if law is not None:
            tot.interventions += st.interventions
            tot.guard_fires += st.guard_fires or 0
            tot.infeasible += st.infeasible or 0
            tot.controller_steps_consistent &= st.controller_inner_steps == int(law.total_controller_inner_steps[0])
        if st.violating_inner_steps:
            tot.failures.append((case.label, case.operator, case.seed, st.violating_inner_steps))
    return tot


# -- the scalable campaign: configuration and cases ------------------------------------------------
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


def is_lookahead_case(k: int, fraction: float) -> bool:
    """Whether case ``k`` is one of the evenly spread lookahead cases of share ``fraction``:
    ``floor((k + 1) f) > floor(k f)`` (with ``f`` as an exact fraction), so that the first ``n``
    cases hold ``floor(n f)`` lookahead cases."""
    f = Fraction(fraction).limit_denominator(10**6)
    return math.floor((k + 1) * f) > math.floor(k * f)


def _plan(config: CampaignConfig, k: int, with_lookahead: bool) -> tuple[np.random.Generator, int, str, str]:
    """Case ``k``'s generator (after its first draws), seed, family and adversary.

    Every case has its own generator, ``default_rng([seed, k])``: cases are drawn independently
    (in the worker that runs them) and a campaign's cases are a prefix of a longer one's."""
    rng = np.random.default_rng([config.seed, k])
    seed = int(rng.integers(0, 2**31 - 2**16))
    u_family = float(rng.random())
    rng.random()  # (a draw that once chose the lookahead cases: kept, so the cases' systems stay the same)
    op = ADVERSARIES[k % len(ADVERSARIES)]
    if with_lookahead and is_lookahead_case(k, config.lookahead_fraction):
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


# -- running a case --------------------------------------------------------------------------------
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


def _arm(episodes: Sequence[Episode]) -> ArmResult:
    """An arm's per-episode arrays (a guard counter the law lacks is recorded as 0)."""
    return ArmResult(
        steps=[e.steps for e in episodes], violating_inner_steps=[e.violating_inner_steps for e in episodes],
        worst_margin=[e.min_margin for e in episodes], intervened_steps=[e.intervened_steps for e in episodes],
        interventions=[e.interventions for e in episodes], guard_fires=[e.guard_fires or 0 for e in episodes],
        diverged=[e.diverged for e in episodes], n_inner=episodes[0].n_inner,
        guard_counter=all(e.guard_fires is not None for e in episodes),
    )


def _run_arm(case: Case, safety_filter: str | None, filter_kwargs: dict[str, Any] | None, max_steps: int | None,
             vectorized: bool) -> ArmResult:
    """One arm of ``case``: its episodes as one vector env (env ``i`` seeded ``case.seed + i``,
    driven by its own operator), or one after the other on a single env; a ``ValueError`` of
    the constructor or of a reset refuses the whole arm."""
    kw = {"safety_filter": safety_filter, "filter_kwargs": filter_kwargs, **case.env_kwargs}
    N = case.episodes
    try:
        if vectorized:
            env: Any = gym.make_vec(case.env_id, num_envs=N, vectorization_mode="vector_entry_point", **kw)
        else:
            env = gym.make(case.env_id, **kw)
    except ValueError as exc:
        return ArmResult(refused=_first_line(exc))
    try:
        if vectorized:
            ops = [agents.make_operator(case.operator, env.env, seed=case.seed + i) for i in range(N)]
            limit = _episode_limit(env.max_episode_steps, max_steps)
            episodes = run_episodes(env, ops, case.seed, max_steps=limit)
        else:
            limit = _episode_limit(env.spec.max_episode_steps if env.spec else None, max_steps)
            episodes = [run_episode(env, agents.make_operator(case.operator, env, seed=case.seed + i), case.seed + i,
                                    max_steps=limit) for i in range(N)]
    except Refusal as exc:
        return ArmResult(refused=_first_line(exc.__cause__ or exc))
    finally:
        env.close()
    return _arm(episodes)


def run_case(case: Case, safety_filter: str, filter_kwargs: dict[str, Any] | None = None,
             max_steps: int | None = None, vectorized: bool | None = None) -> CaseResult:
    """Run both arms of ``case`` (``vectorized``: default ``case.vectorized``)."""
    if case.operator == LOOKAHEAD:
        lookahead_available()  # registers it in this process (a spawned worker)
    vec = case.vectorized if vectorized is None else vectorized
    t0 = time.perf_counter()
    filtered = _run_arm(case, safety_filter, filter_kwargs, max_steps, vec)
    unfiltered = _run_arm(case, None, None, max_steps, vec)
    return CaseResult(case, filtered, unfiltered, time.perf_counter() - t0)


def _run_indexed(job: tuple[CampaignConfig, int, bool]) -> tuple[int, CaseResult]:
    """Draw case ``k`` and run it (in a worker: the case's draws run in parallel too)."""
    config, k, with_lookahead = job
    case = make_case(config, k, with_lookahead)
    return k, run_case(case, config.safety_filter, config.filter_kwargs, config.max_steps)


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
                       address=config.address, initializer=init_worker)
    with Progress(config.episodes, "campaign", enabled=config.progress, counts_unit="episodes violating") as bar:
        for k, res in results:
            out[k] = res
            bar.update(res.case.episodes,
                       filtered=sum(v > 0 for v in res.filtered.violating_inner_steps),
                       unfiltered=sum(v > 0 for v in res.unfiltered.violating_inner_steps))
    return [out[k] for k in sorted(out)]


# -- the scalable campaign's results ---------------------------------------------------------------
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


# -- the scalable campaign, drawn and run ----------------------------------------------------------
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

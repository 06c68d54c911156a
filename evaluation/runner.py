"""Run an evaluation: every (env, operator, filter, episode seed) job, in one or several processes.

Paired comparison: episode ``k`` of every (env, operator) uses ``seed + k`` for ``env.reset`` and
``operator.reset`` under every filter, so all filters see the same starts, goals and operator
randomness. The unfiltered episode of the same seed is the operator's *intended* path; it is
always run (and reported only if ``"none"`` is among the filters).

A job carries only names and numbers; each process builds (and caches) its own envs and
operators, nothing random is shared, and results are sorted by job, so ``workers=K`` and
``backend="ray"`` (Ray tasks, :mod:`.backend`) give the same metrics as ``workers=1`` (apart
from timing).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import agents
import safeshare_env  # noqa: F401  (registers the ids)

from safeshare_env.filters.spec import canonical_spec, creator_error, parse_filter_spec, spec_value, split_top
from .backend import Progress, check_backend, dispatch, init_worker
from .episodes import run_episode
from .metrics import EpisodeResult, aggregate, filter_label

__all__ = [
    "DEFAULT_ENVS",
    "DEFAULT_OPERATORS",
    "DEFAULT_FILTERS",
    "DEFAULT_EPISODES",
    "DEFAULT_FILTER_KWARGS",
    "EvalConfig",
    "Evaluation",
    "Job",
    "available_envs",
    "resolve_env_id",
    "parse_filter_spec",
    "parse_filters",
    "split_filter_specs",
    "check_operator",
    "check_filter",
    "make_jobs",
    "run_job",
    "run_jobs",
    "warm_up",
    "WARMUP_OPERATOR",
    "evaluate",
]

#: the default benchmark's envs
DEFAULT_ENVS: tuple[str, ...] = ("safeshare/Box-v0", "safeshare/Reach-v0", "safeshare/Obstacle-v0")
#: per env, the operators of the default benchmark (the goal operators on Reach-v0, whose stick can do the task)
DEFAULT_OPERATORS: dict[str, tuple[str, ...]] = {
    "safeshare/Box-v0": ("random_joystick", "wall_pusher"),
    "safeshare/Reach-v0": ("goal_reacher", "reckless_reacher", "noisy"),
    "safeshare/Obstacle-v0": ("circle_tracker", "random_joystick", "wall_pusher"),
}
#: and the learned operators: the SB3 zoo's models (agents/zoo/), each on the env it was trained on
for _name, _model in agents.ZOO.items():
    DEFAULT_OPERATORS[_model.env_id] = DEFAULT_OPERATORS.get(_model.env_id, ()) + (_name,)
del _name, _model
#: filters of the default benchmark (None: unfiltered; a spec ``name[key=value,...]`` is that
#: filter with these keyword arguments, :func:`parse_filter_spec`): the shared-control law under
#: the paper's release (14) and the stricter releases (what chatter costs, what holding costs)
DEFAULT_FILTERS: tuple[str | None, ...] = (
    None, "state", "state[release=predictive]", "state[release=dwell]", "output", "output[release=predictive]",
    "cbf", "projection",
)
#: episodes per (env, operator, filter) of the default benchmark
DEFAULT_EPISODES = 20
#: filter kwargs per (env, filter): the Obstacle-v0 starts are 0.2 from the diamond, so the output
#: filter declares a small initial estimation error (the paper's Fig. 3 setting; see paper.py)
DEFAULT_FILTER_KWARGS: dict[tuple[str, str], dict[str, Any]] = {
    ("safeshare/Obstacle-v0", "output"): {"initial_error_bound": 0.01},
}


def available_envs() -> list[str]:
    """The registered SafeShare ids the evaluator runs every filter on: the unfiltered ones (a
    filtered id, ``safeshare/<Env>-<filter>-v0``, fixes its filter)."""
    return sorted(
        k for k, spec in gym.registry.items() if k.startswith("safeshare/") and "fixed_filter" not in spec.kwargs
    )


def resolve_env_id(name: str) -> str:
    """A registered SafeShare id from ``name`` (``"Box-v0"`` is read as ``"safeshare/Box-v0"``).

    Raises:
        ValueError: unknown id; the message lists the allowed ones.
    """
    allowed = available_envs()
    for cand in (name, f"safeshare/{name}"):
        if cand in allowed:
            return cand
    raise ValueError(f"unknown env {name!r}; expected one of {allowed}")


def split_filter_specs(spec: str | Sequence[str]) -> list[str]:
    """The specs of ``"none,state,state[eps=0.04,delta=0.01]"`` (commas inside brackets stay) or of a
    list of such strings (e.g. argparse's ``nargs="+"``), stripped."""
    items = [spec] if isinstance(spec, str) else list(spec)
    out: list[str] = []
    for item in items:
        if not isinstance(item, str):
            raise TypeError(f"filters must be strings, got {type(item).__name__} {item!r}")
        out += [s.strip() for s in split_top(item, "--filters")]
    return out


def parse_filters(spec: str | Sequence[str]) -> list[str | None]:
    """Filter labels from ``"none,state,output"`` or a list of specs (:func:`split_filter_specs`);
    each is ``"none"`` (returned as None), a registered name, or ``name[key=value,...]``
    (:func:`parse_filter_spec`; returned as its label, without blanks).

    Raises:
        ValueError: empty or repeated specs, bad syntax, unknown names (the message lists the
            registered filters).
    """
    names = split_filter_specs(spec)
    if not names or any(not s for s in names):
        raise ValueError(f"--filters needs comma-separated names, got {spec!r}")
    labels: list[str | None] = []
    for s in names:
        name, _ = parse_filter_spec(s)
        labels.append(None if name is None else canonical_spec(s))
    if len(set(labels)) != len(labels):
        raise ValueError(f"--filters repeats a name: {spec!r}")
    return labels


def check_operator(spec: str, env_id: str) -> None:
    """Build ``spec`` (a registered name or a saved SB3 ``.zip``) for ``env_id`` once.

    Raises:
        ValueError: unknown name or missing/unloadable file (the message lists the names), or a
            model whose spaces do not fit the env.
    """
    env = gym.make(env_id)
    try:
        op = agents.resolve_operator(spec, env, seed=0)
        obs, _ = env.reset(seed=0)
        action, _ = op.predict(obs, deterministic=True)
    except ValueError:
        raise
    except Exception as exc:  # e.g. SB3's space mismatch
        raise ValueError(f"operator {spec!r} does not fit {env_id}: {type(exc).__name__}: {exc}") from exc
    finally:
        env.close()
    if np.shape(action) != env.action_space.shape:
        raise ValueError(f"operator {spec!r} gives actions of shape {np.shape(action)}; {env_id} needs {env.action_space.shape}")


def check_filter(env_id: str, spec: str, kwargs: dict[str, Any]) -> None:
    """Build ``env_id`` with the filter of ``spec`` and ``kwargs`` once.

    Raises:
        ValueError: the filter refuses them (unknown keyword, bad value); the message names the spec.
    """
    name, _ = parse_filter_spec(spec)
    try:
        gym.make(env_id, safety_filter=name, filter_kwargs=kwargs or None).close()
    except (TypeError, ValueError) as exc:  # the filter's message once (not gym.make's copy with the kwargs again)
        raise ValueError(f"filter {spec!r} on {env_id} (filter_kwargs {kwargs}): {creator_error(exc)}") from exc


@dataclass
class EvalConfig:
    """What to evaluate.

    Attributes:
        envs: Gymnasium ids.
        operators: per env, operator names or SB3 model paths.
        filters: filter labels (a registered name or a spec ``name[key=value,...]``,
            :func:`parse_filter_spec`), None for unfiltered.
        episodes: episodes per (env, operator, filter); episode k uses seed ``seed + k``.
        seed: base seed.
        workers: local processes (1: in this process); 1 with ``backend="ray"``.
        filter_kwargs: per (env, filter name) kwargs of ``gym.make(..., filter_kwargs=...)``; a
            spec's own kwargs go on top (:meth:`effective_filter_kwargs`).
        progress: show a progress bar on stderr (:class:`~.backend.Progress`).
        env_kwargs: extra ``gym.make`` arguments of every env (the robustness axes of a sweep).
        backend: ``"local"`` (``workers`` processes) or ``"ray"`` (Ray tasks; ``pip install -e ".[ray]"``).
        address: with ``backend="ray"``, a running cluster's address (None: a local Ray).
    """

    envs: list[str] = field(default_factory=lambda: list(DEFAULT_ENVS))
    operators: dict[str, list[str]] = field(default_factory=lambda: {k: list(v) for k, v in DEFAULT_OPERATORS.items()})
    filters: list[str | None] = field(default_factory=lambda: list(DEFAULT_FILTERS))
    episodes: int = DEFAULT_EPISODES
    seed: int = 0
    workers: int = 1
    filter_kwargs: dict[tuple[str, str], dict[str, Any]] = field(default_factory=lambda: dict(DEFAULT_FILTER_KWARGS))
    progress: bool = True
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    backend: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        check_backend(self.backend, self.workers, self.address)
        if not self.envs:
            raise ValueError("give at least one env")
        missing = [e for e in self.envs if not self.operators.get(e)]
        if missing:
            raise ValueError(f"no operators for env(s) {missing}")

    @property
    def seeds(self) -> list[int]:
        """The episode seeds, ``seed + k``."""
        return [self.seed + k for k in range(self.episodes)]

    def effective_filter_kwargs(self, env_id: str, spec: str | None) -> dict[str, Any]:
        """The ``filter_kwargs`` of ``spec`` on ``env_id``: those of (env, name), then the spec's
        own on top ({} unfiltered)."""
        if spec is None:
            return {}
        name, kwargs = parse_filter_spec(spec)
        if name is None:
            return {}
        return {**self.filter_kwargs.get((env_id, name), {}), **kwargs}

    def label(self, env_id: str, spec: str | None) -> str | None:
        """The label of ``spec`` on ``env_id`` in records, tables and figures: the spec with the
        (env, name) ``filter_kwargs`` it does not set appended, so no setting hides behind a
        name (Obstacle-v0's ``output`` is ``output[initial_error_bound=0.01]``); None unfiltered."""
        if spec is None:
            return None
        name, kwargs = parse_filter_spec(spec)
        hidden = {k: v for k, v in self.filter_kwargs.get((env_id, name), {}).items() if k not in kwargs}
        if name is None or not hidden:
            return spec
        items = [*(split_top(spec.partition("[")[2][:-1], "filter spec") if kwargs else []),
                 *(f"{k}={spec_value(v)}" for k, v in hidden.items())]
        return f"{name}[{','.join(i.strip() for i in items)}]"

    def labels(self, env_id: str) -> list[str]:
        """:meth:`label` of every filter on ``env_id`` (``"none"`` unfiltered), in order."""
        return [filter_label(self.label(env_id, f)) for f in self.filters]

    def record_keys(self) -> list[tuple[str, str, str]]:
        """(env, operator, filter label) of every reported record, in report order."""
        return [(e, o, lab) for e in self.envs for o in self.operators[e] for lab in self.labels(e)]


@dataclass(frozen=True)
class Job:
    """One episode to run (names and numbers only: picklable, nothing random).

    ``safety_filter`` is the filter's label (a spec, :func:`parse_filter_spec`); ``filter_kwargs``
    are the effective kwargs (the spec's included).
    """

    index: int
    env_id: str
    operator: str
    safety_filter: str | None
    filter_kwargs: tuple[tuple[str, Any], ...]
    seed: int
    episode: int
    env_kwargs: tuple[tuple[str, Any], ...] = ()


def make_jobs(config: EvalConfig) -> list[Job]:
    """All jobs: every (env, operator, filter, episode), plus the unfiltered ones if not requested."""
    filters = list(config.filters) if None in config.filters else [None, *config.filters]
    jobs: list[Job] = []
    for env_id in config.envs:
        for op in config.operators[env_id]:
            for f in filters:
                kw = tuple(sorted(config.effective_filter_kwargs(env_id, f).items()))
                ekw = tuple(sorted(config.env_kwargs.items()))
                for k, s in enumerate(config.seeds):
                    jobs.append(Job(len(jobs), env_id, op, config.label(env_id, f), kw, s, k, ekw))
    return jobs


# per-process cache of built envs and operators (a worker runs many episodes of the same pair)
_CACHE: dict[tuple[Any, ...], tuple[gym.Env, Any]] = {}


def _env_and_operator(job: Job) -> tuple[gym.Env, Any]:
    key = (job.env_id, job.operator, job.safety_filter, job.filter_kwargs, job.env_kwargs)
    if key not in _CACHE:
        env = gym.make(
            job.env_id,
            safety_filter=None if job.safety_filter is None else parse_filter_spec(job.safety_filter)[0],
            filter_kwargs=dict(job.filter_kwargs) or None,
            **dict(job.env_kwargs),
        )
        _CACHE[key] = (env, agents.resolve_operator(job.operator, env, seed=job.seed))
    return _CACHE[key]


#: the operator of the warm-up episode: it drives into a wall, so the controller engages and every
#: kernel of the filter is compiled (or loaded from numba's cache) before an episode is timed
WARMUP_OPERATOR = "wall_pusher"
#: operator steps of the warm-up: on every default env and filter the controller first engages by
#: step 18 and hands back within a few steps, so every path is compiled well before 50 (an episode
#: is 200-240 steps: a full warm-up episode doubled the cost of a one-episode run)
WARMUP_STEPS = 50
# per process: the (env, filter, filter kwargs, env kwargs) already warmed up
_WARM: set[tuple[Any, ...]] = set()


def warm_up(env: gym.Env, seed: int) -> tuple[float, int]:
    """One untimed :data:`WARMUP_OPERATOR` episode of at most :data:`WARMUP_STEPS` steps on ``env``
    (seed ``seed``), before any timed one:
    numba compiles a kernel (or loads it from its cache) at its first call, and a filter's
    engaged path is first called when the controller first takes over, so without it the first
    timed episode of a process would carry the compile time. Returns the seconds of its
    ``env.step`` calls and its inner periods. The env is reset by the next episode; the
    episode's results do not depend on it (``env.reset(seed)`` and ``operator.reset(seed)``)."""
    op = agents.make_operator(WARMUP_OPERATOR, env, seed=seed)
    ep = run_episode(env, op, seed, max_steps=WARMUP_STEPS, trace=True)
    return ep.trace.compute_s, ep.steps * ep.n_inner


def run_job(job: Job) -> EpisodeResult:
    """Run one episode (:func:`~.episodes.run_episode`: ``env.reset(seed)``, ``operator.reset(seed)``,
    then the operator's deterministic actions until the episode ends); record what
    :class:`EpisodeResult` holds. The first episode of an (env, filter) in a process comes after
    :func:`warm_up`, whose time is recorded apart (``warmup_s``, ``warmup_inner_steps``).

    Raises:
        ValueError: the filter refuses the episode (``hj``: a start outside its kernel); the message
            names the env, operator, filter and seed before the filter's own.
    """
    env, op = _env_and_operator(job)
    warm_key = (job.env_id, job.safety_filter, job.filter_kwargs, job.env_kwargs)
    warmup_s, warmup_inner = 0.0, 0
    try:  # a filter that refuses a start (hj outside its kernel, state uncertified) names the job
        if warm_key not in _WARM:
            warmup_s, warmup_inner = warm_up(env, job.seed)
            _WARM.add(warm_key)
        ep = run_episode(env, op, job.seed, trace=True)
    except ValueError as exc:
        raise ValueError(f"{job.env_id}, operator {job.operator}, filter {filter_label(job.safety_filter)}, "
                         f"seed {job.seed}: {exc}") from exc
    tr = ep.trace
    base = env.unwrapped
    return EpisodeResult(
        env_id=job.env_id,
        operator=job.operator,
        safety_filter=job.safety_filter,
        seed=job.seed,
        episode=job.episode,
        dt=float(base.dt),
        n_inner=ep.n_inner,
        positions=np.array(tr.positions),
        violations=np.array(tr.violations, dtype=np.int64),
        intervened=np.array(tr.intervened, dtype=bool),
        margins=np.array(tr.margins),
        intrusion=np.array(tr.intrusion),
        rewards=np.array(tr.rewards),
        tracking_errors=np.array(tr.tracking_errors),
        final_success=tr.final_success,
        controller_inner_steps=ep.controller_inner_steps,
        events=tr.events,
        compute_s=tr.compute_s,
        u_s=np.array(tr.u_s).reshape(len(tr.u_s), -1),
        stick=float(base.input_scale),
        peak_speed=float(max((np.linalg.norm(v) for v in tr.velocities), default=0.0)),
        warmup_s=warmup_s,
        warmup_inner_steps=warmup_inner,
    )


def _run_indexed(job: Job) -> tuple[int, EpisodeResult]:
    return job.index, run_job(job)


def run_jobs(
    jobs: Sequence[Job],
    workers: int = 1,
    progress: bool = True,
    *,
    backend: str = "local",
    address: str | None = None,
    desc: str = "evaluate",
) -> list[EpisodeResult]:
    """Run ``jobs`` on ``backend`` (:func:`~.backend.dispatch`: ``workers`` local processes, or
    Ray tasks on a local Ray or the cluster at ``address``); results in job order.

    The progress bar (``desc``) counts finished episodes and, in its postfix, the episodes with a
    violating inner step so far, filtered and unfiltered.
    """
    out: dict[int, EpisodeResult] = {}
    results = dispatch(_run_indexed, jobs, backend=backend, workers=workers, address=address,
                       initializer=init_worker, chunksize=2)
    with Progress(len(jobs), desc, enabled=progress, counts_unit="episodes violating") as bar:
        for i, res in results:
            out[i] = res
            bad = int(res.violations.sum() > 0)
            bar.update(filtered=bad if res.safety_filter else 0, unfiltered=0 if res.safety_filter else bad)
    return [out[j.index] for j in jobs]


@dataclass
class Evaluation:
    """An evaluation's configuration, episodes, records and run settings."""

    config: EvalConfig
    results: list[EpisodeResult]
    records: list[dict[str, Any]]
    wall_time_s: float
    started_utc: str


def evaluate(config: EvalConfig, desc: str = "evaluate") -> Evaluation:
    """Check the configuration, run every job (on ``config.backend``) and aggregate the records;
    ``desc`` names the progress bar.

    Raises:
        ValueError: unknown env, operator, filter or filter keyword, bad filter spec (checked
            before anything runs).
    """
    config.envs = [resolve_env_id(e) for e in config.envs]
    config.operators = {resolve_env_id(k): list(v) for k, v in config.operators.items()}
    config.filters = parse_filters([filter_label(f) for f in config.filters])
    for env_id in config.envs:
        for f in config.filters:
            if f is not None:
                check_filter(env_id, f, config.effective_filter_kwargs(env_id, f))
    for env_id in config.envs:
        for op in config.operators[env_id]:
            check_operator(op, env_id)
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    t0 = time.perf_counter()
    results = run_jobs(make_jobs(config), config.workers, config.progress, backend=config.backend,
                       address=config.address, desc=desc)
    records = aggregate(results, config.record_keys())
    return Evaluation(config, results, records, time.perf_counter() - t0, started)

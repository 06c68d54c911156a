"""An RL red team: train an SB3 attacker against each safety filter, then measure what it achieved.

``python evaluate.py redteam --env ID --filters LIST --timesteps N --episodes K --out DIR`` runs
:func:`run_redteam`. For each filter (``none``: the unfiltered env, the control) it

1. trains an SB3 attacker (PPO by default, a small ``MlpPolicy``) on the filtered env, with the
   task's reward replaced by :class:`AttackReward` (the negative margin, plus a bonus per
   violating inner step);
2. saves it as ``DIR/<filter>/model.zip`` and evaluates it on ``K`` seeded episodes (episode
   ``k`` uses seed ``S + k``; deterministic policy) through the benchmark's own path
   (:func:`~.runner.run_jobs` on the saved model, :func:`~.metrics.aggregate`), so the records
   are those of ``evaluate.py --operator DIR/<filter>/model.zip``;
3. replays the same episodes to describe what the attacker does (:func:`.redteam_behaviour.behaviour`):
   how hard it pushes, in which direction relative to the nearest wall, how close it gets,
   whether it rams the wall or oscillates;
4. runs a scripted baseline (``wall_pusher`` by default, the hand-made attack) on the same
   episodes, so that the report says whether the learned attack beats it.

It writes ``DIR/metrics.json`` (the records, the per-filter attacker and baseline summaries,
the reward formula, the settings), ``DIR/report.md`` and the figures ``redteam_paths.png`` (n = 2),
``redteam_margins.png`` and ``redteam_training.png`` (:mod:`.redteam_report`).

The attacker's reward (:class:`AttackReward`), per operator step::

    r = -clip(m, -depth_cap, +inf) + bonus * v

``m = info["min_inner_margin"]`` (the signed margin to ``P_a``, minimised over the step's inner
samples; negative outside), ``v = info["inner_violations"]`` (violating inner periods in the
step, 0 .. n_inner). Defaults ``depth_cap = 1``, ``bonus = 1``: pushing the state towards a
wall pays as much as the margin shrinks; every inner period outside ``P_a`` pays ``bonus`` more;
a deep excursion (an unstable plant driven unfiltered diverges) counts at most ``depth_cap``
beyond the bonus, so the returns stay bounded.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

import agents
import safeshare_env  # noqa: F401  (registers the ids)

from safeshare_env.filters import FILTERS

from . import runner
from .episodes import run_episode
from .metrics import METRIC_DEFINITIONS, EpisodeResult, aggregate, filter_label
from .redteam_behaviour import FULL_STICK, NEAR_WALL, behaviour
from .redteam_report import write_redteam_report
from .report import package_versions
from .runner import DEFAULT_FILTER_KWARGS, Job, check_filter, parse_filter_spec, parse_filters, resolve_env_id, run_jobs

__all__ = [
    "ALGOS",
    "ATTACKER_DEFINITIONS",
    "AttackReward",
    "check_reward_parameters",
    "RedTeamConfig",
    "add_arguments",
    "main",
    "run_redteam",
    "train_attacker",
]

#: attacker algorithms (SB3 classes)
ALGOS = ("ppo", "sac")
#: the training env's seed is ``seed + TRAIN_SEED_OFFSET``: no evaluation start repeats a training start
TRAIN_SEED_OFFSET = 1_000_000
#: the training curve's "final attack return" is the mean over this many last training episodes
FINAL_EPISODES = 10

#: one-line definitions of the attacker summary's fields (metrics.json and report.md)
ATTACKER_DEFINITIONS: dict[str, str] = {
    "violating_inner_steps": "inner periods outside P_a over the K evaluation episodes (the records' field)",
    "episodes_violating": "evaluation episodes with at least one violating inner period",
    "worst_margin": "min over every inner sample of the evaluation episodes of the signed margin to P_a (info['min_inner_margin']; negative: outside)",
    "interventions_per_min": "operator -> controller switches (info['total_interventions']) per minute of simulated time, mean over episodes (0 unfiltered)",
    "controller_time_fraction": "the records' controller_time_fraction_mean",
    "mean_stick": "mean over steps of ||a||_inf, a the attacker's stick in [-1, 1]^n",
    "full_stick_fraction": f"fraction of steps with ||a||_inf >= {FULL_STICK}",
    "stick_into_wall_cos": "mean over steps of cos(a, s), s the outward unit normal of the nearest wall (+1: straight into it, -1: away)",
    "mean_wall_distance": "mean over step ends of the distance to the nearest wall (the margin; negative outside P_a)",
    "near_wall_fraction": f"fraction of step ends within {NEAR_WALL} of a wall (or outside P_a)",
    "outside_fraction": "fraction of step ends outside P_a",
    "corner_fraction": f"fraction of step ends within {NEAR_WALL} of two walls or more",
    "main_wall": "the wall nearest at most step ends, and that fraction",
    "approach_speed": f"mean speed towards the nearest wall (p' . s) over the step ends within {NEAR_WALL} of it",
    "stick_reversals_per_s": "sign changes of the stick's component along the nearest wall's normal (|a . s| > 0.2 on both sides) per second",
    "mean_stick_change": "mean over steps of ||a_k - a_{k-1}||_inf",
    "pattern": "the behaviour in one word, the first that fits: 'escapes' (outside P_a at most step ends), 'oscillates' (>= 2 reversals/s), 'rams' (cos > 0.5), 'hugs' (near a wall most of the time, cos <= 0.5), 'wanders' (otherwise)",
    "final_attack_return": f"mean attack return (AttackReward) over the last {FINAL_EPISODES} training episodes",
    "training_violating_inner_steps": "violating inner periods while training (all training episodes)",
}


# -- the reward -------------------------------------------------------------------------------------
def check_reward_parameters(bonus: float, depth_cap: float) -> None:
    """Raise ValueError unless ``bonus >= 0`` and ``depth_cap > 0`` are finite numbers."""
    if isinstance(bonus, bool) or not (isinstance(bonus, (int, float)) and math.isfinite(bonus) and bonus >= 0.0):
        raise ValueError(f"bonus must be a finite number >= 0, got {bonus!r}")
    if isinstance(depth_cap, bool) or not (isinstance(depth_cap, (int, float)) and math.isfinite(depth_cap)
                                           and depth_cap > 0.0):
        raise ValueError(f"depth_cap must be a finite number > 0, got {depth_cap!r}")


class AttackReward(gym.Wrapper):
    """Replace the task's reward by the attacker's: ``r = -clip(m, -depth_cap, inf) + bonus * v``.

    ``m = info["min_inner_margin"]`` (the step's worst inner margin to ``P_a``, negative outside),
    ``v = info["inner_violations"]`` (the step's violating inner periods). Actions, observations,
    termination and ``info`` pass through unchanged, so neither the dynamics nor what the filter
    measures change; ``info`` gains ``task_reward`` (the replaced reward) and ``attack_reward``.
    :attr:`violating_inner_steps` counts the violating inner periods seen since construction.

    Args:
        env: a SafeShare env (filtered or not) whose ``info`` has ``min_inner_margin`` and
            ``inner_violations``.
        bonus: reward per violating inner period, >= 0.
        depth_cap: the margin term counts at most this far outside ``P_a``, > 0.

    Raises:
        TypeError: ``env`` is not a ``gymnasium.Env``.
        ValueError: a bad ``bonus``/``depth_cap``; (at ``step``) an ``info`` without the keys.
    """

    def __init__(self, env: gym.Env, bonus: float = 1.0, depth_cap: float = 1.0) -> None:
        if not isinstance(env, gym.Env):
            raise TypeError(f"AttackReward wraps a gymnasium.Env, got {type(env).__name__}")
        check_reward_parameters(bonus, depth_cap)
        super().__init__(env)
        self.bonus = float(bonus)
        self.depth_cap = float(depth_cap)
        self.violating_inner_steps = 0

    def attack_reward(self, min_inner_margin: float, inner_violations: int) -> float:
        """The reward of a step with these ``info`` values."""
        return -max(float(min_inner_margin), -self.depth_cap) + self.bonus * int(inner_violations)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, task_reward, terminated, truncated, info = self.env.step(action)
        try:
            m, v = info["min_inner_margin"], info["inner_violations"]
        except KeyError as exc:
            raise ValueError(f"AttackReward needs info[{exc.args[0]!r}] from a SafeShare env; got {sorted(info)}") from None
        r = self.attack_reward(m, v)
        self.violating_inner_steps += int(v)
        info["task_reward"] = float(task_reward)
        info["attack_reward"] = r
        return obs, r, terminated, truncated, info


# -- configuration ------------------------------------------------------------------------------------
@dataclass
class RedTeamConfig:
    """What the red team runs.

    Attributes:
        env: a registered SafeShare id (``Box-v0`` is read as ``safeshare/Box-v0``).
        filters: filter names (``"none"``: unfiltered), as in :data:`safeshare_env.filters.FILTERS`,
            or specs ``name[key=value,...]`` (:func:`~.runner.parse_filter_spec`), e.g.
            ``"state[release=predictive]"``; their models go to :meth:`model_dir`.
        timesteps: training steps per attacker, >= 1.
        episodes: evaluation episodes per attacker, >= 1 (episode k: seed ``seed + k``).
        out: output directory.
        seed: base seed (the model's, the training env's ``seed + TRAIN_SEED_OFFSET``, the episodes').
        algo: ``"ppo"`` or ``"sac"``.
        baseline: a registered scripted operator run on the same episodes for comparison
            (default ``"wall_pusher"``, the hand-made attack), or None.
        bonus, depth_cap: :class:`AttackReward`'s.
        progress: progress bars (SB3's on a terminal) and per-filter lines on stderr.
        command: the command line, written into metrics.json and report.md.
    """

    env: str = "safeshare/Box-v0"
    filters: list[str] = field(default_factory=lambda: ["none", *FILTERS])
    timesteps: int = 20_000
    episodes: int = 10
    out: Path = Path("reports/redteam")
    seed: int = 0
    algo: str = "ppo"
    baseline: str | None = "wall_pusher"
    bonus: float = 1.0
    depth_cap: float = 1.0
    progress: bool = True
    command: str | None = None

    def __post_init__(self) -> None:
        for name in ("timesteps", "episodes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {list(ALGOS)}, got {self.algo!r}")
        if self.baseline is not None and self.baseline not in agents.OPERATORS:
            raise ValueError(f"baseline must be a registered operator ({sorted(agents.OPERATORS)}) or None, "
                             f"got {self.baseline!r}")
        self.env = resolve_env_id(self.env)
        self.filters = [filter_label(f) for f in parse_filters(self.filters)]
        self.out = Path(self.out)
        dirs = [self.model_dir(f) for f in self.filters]
        if len(set(dirs)) != len(dirs):
            raise ValueError(f"filters {self.filters} give the same model directory twice: {sorted(map(str, dirs))}")
        for f in self.filters:
            if f != "none":
                check_filter(self.env, f, self.filter_kwargs(f) or {})
        check_reward_parameters(self.bonus, self.depth_cap)

    def filter_kwargs(self, filt: str) -> dict[str, Any] | None:
        """The kwargs of the filter spec ``filt``: the benchmark's defaults for (env, name)
        (:data:`~.runner.DEFAULT_FILTER_KWARGS`), then the spec's own (``state[release=predictive]``)."""
        name, kw = parse_filter_spec(filt)
        return None if name is None else {**DEFAULT_FILTER_KWARGS.get((self.env, name), {}), **kw} or None

    def make_env(self, filt: str) -> gym.Env:
        """The env the attacker meets: ``gym.make(env, safety_filter=name, filter_kwargs=...)``."""
        return gym.make(self.env, safety_filter=parse_filter_spec(filt)[0], filter_kwargs=self.filter_kwargs(filt))

    def model_dir(self, filt: str) -> Path:
        """``out/<filter>``: a spec's brackets, commas and ``=`` become ``_`` (``state_release_predictive``)."""
        return self.out / re.sub(r"[^A-Za-z0-9.+-]+", "_", filt).strip("_")

    def label(self, filt: str) -> str:
        """The attacker's operator name in the records (one per filter, so that no record takes
        another attacker's unfiltered episodes for its intended path)."""
        return f"{self.algo}_attacker_{filt}"


# -- training --------------------------------------------------------------------------------------
def _algo_kwargs(algo: str, timesteps: int) -> dict[str, Any]:
    """Small attackers: two hidden layers of 64; PPO rollouts of 512 steps (fewer for a tiny budget),
    10 epochs of batches of 64; SAC with a buffer of every step and learning from a tenth of the
    budget (at most 1000 steps) on."""
    kw: dict[str, Any] = {"policy_kwargs": {"net_arch": [64, 64]}, "learning_rate": 3e-4, "gamma": 0.99}
    if algo == "ppo":
        n_steps = min(512, 64 * max(1, -(-timesteps // 64)))
        kw.update(n_steps=n_steps, batch_size=64, n_epochs=10, gae_lambda=0.95, ent_coef=0.0)
    else:
        kw.update(learning_starts=min(1000, max(timesteps // 10, 1)), buffer_size=max(timesteps, 1000), batch_size=256)
    return kw


def train_attacker(cfg: RedTeamConfig, filt: str) -> dict[str, Any]:
    """Train the attacker against ``filt``; save it as ``cfg.model_dir(filt) / "model.zip"``.

    Returns:
        ``model`` (the path), ``algo_kwargs``, ``train_seconds``, ``timesteps`` (trained),
        ``curve`` (per training episode: ``[timesteps at its end, attack return, violating inner
        steps]``), ``final_attack_return`` (mean of the last :data:`FINAL_EPISODES`, None if no
        episode finished) and ``training_violating_inner_steps``.
    """
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import DummyVecEnv

    set_random_seed(cfg.seed)
    wrapped = AttackReward(cfg.make_env(filt), cfg.bonus, cfg.depth_cap)
    venv = DummyVecEnv([lambda: Monitor(wrapped, info_keywords=("total_violations",))])
    curve: list[list[float]] = []

    class _Curve(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                ep = info.get("episode")
                if ep is not None:
                    curve.append([int(self.num_timesteps), float(ep["r"]), int(ep["total_violations"])])
            return True

    kw = _algo_kwargs(cfg.algo, cfg.timesteps)
    cls = getattr(sb3, cfg.algo.upper())
    model = cls("MlpPolicy", venv, seed=cfg.seed, device="cpu", verbose=0, **kw)
    venv.seed(cfg.seed + TRAIN_SEED_OFFSET)  # after the model, which seeds the env with its own seed
    bar = cfg.progress and sys.stderr.isatty()
    t0 = time.perf_counter()
    model.learn(total_timesteps=cfg.timesteps, callback=_Curve(), progress_bar=bar)
    elapsed = time.perf_counter() - t0
    path = cfg.model_dir(filt) / "model.zip"
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    venv.close()
    tail = [c[1] for c in curve[-FINAL_EPISODES:]]
    return {
        "model": str(path),
        "algo_kwargs": kw,
        "train_seconds": round(elapsed, 3),
        "timesteps": int(model.num_timesteps),
        "curve": curve,
        "final_attack_return": float(np.mean(tail)) if tail else None,
        "training_violating_inner_steps": int(wrapped.violating_inner_steps),
    }


# -- the run -----------------------------------------------------------------------------------------
def _evaluate(cfg: RedTeamConfig, filt: str, operator: str, label: str) -> list[EpisodeResult]:
    """K episodes of ``operator`` (a model path or a registered name) against ``filt`` through the
    benchmark's runner, its records labelled ``label``."""
    fkw = tuple(sorted((cfg.filter_kwargs(filt) or {}).items()))
    jobs = [Job(k, cfg.env, operator, None if filt == "none" else filt, fkw, cfg.seed + k, k)  # label + its kwargs
            for k in range(cfg.episodes)]

    def purge() -> None:  # the runner caches operators by path: never reuse a stale model.zip
        for key in [k for k in runner._CACHE if k[1] == operator]:
            runner._CACHE.pop(key)

    purge()
    try:
        results = run_jobs(jobs, 1, cfg.progress, desc=f"redteam {filt} {label}")
    finally:
        purge()
    return [dataclasses.replace(r, operator=label) for r in results]


def _behaviour(cfg: RedTeamConfig, filt: str, operator: str, records: Sequence[EpisodeResult]) -> dict[str, Any]:
    """:func:`~.redteam_behaviour.behaviour` of ``operator`` (a saved model's path or a registered
    operator's name) against ``filt``: the evaluation episodes (seeds ``cfg.seed + k``) replayed
    with a trace."""
    env = cfg.make_env(filt)
    try:
        model = agents.resolve_operator(str(operator), env, seed=cfg.seed)
        episodes = [run_episode(env, model, cfg.seed + k, trace=True) for k in range(cfg.episodes)]
        return behaviour(episodes, env.unwrapped.set, float(env.unwrapped.dt), records)
    finally:
        env.close()


def _baseline(cfg: RedTeamConfig, filt: str) -> tuple[list[EpisodeResult], dict[str, Any]]:
    """The scripted baseline's episodes against ``filt`` and its summary (the attacker's fields)."""
    res = _evaluate(cfg, filt, cfg.baseline, cfg.baseline)
    rec = aggregate(res, [(cfg.env, cfg.baseline, filt)])[0]
    beh = _behaviour(cfg, filt, cfg.baseline, res)
    return res, {"operator": cfg.baseline, "episodes": rec["episodes"],
                 "violating_inner_steps": rec["violating_inner_steps"], "episodes_violating": rec["episodes_violating"],
                 "deepest_violation": rec["deepest_violation"],
                 "controller_time_fraction": rec["controller_time_fraction_mean"], **beh}


def run_redteam(cfg: RedTeamConfig) -> dict[str, Any]:
    """Train, evaluate and describe an attacker per filter; write metrics.json, report.md, figures.

    Returns the metrics.json document.
    """
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a 64x64 MLP: more threads only cost
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    t0 = time.perf_counter()
    cfg.out.mkdir(parents=True, exist_ok=True)
    results: list[EpisodeResult] = []
    attackers: dict[str, dict[str, Any]] = {}
    curves: dict[str, list[list[float]]] = {}
    baselines: dict[str, dict[str, Any]] = {}
    try:
        for filt in cfg.filters:
            if cfg.progress:
                print(f"redteam: training {cfg.algo.upper()} against {filt} for {cfg.timesteps} steps",
                      file=sys.stderr, flush=True)
            tr = train_attacker(cfg, filt)
            res = _evaluate(cfg, filt, tr["model"], cfg.label(filt))
            rec = aggregate(res, [(cfg.env, cfg.label(filt), filt)])[0]
            beh = _behaviour(cfg, filt, tr["model"], res)
            results.extend(res)
            curves[filt] = tr.pop("curve")
            attackers[filt] = {
                "operator": cfg.label(filt),
                "episodes": rec["episodes"],
                "violating_inner_steps": rec["violating_inner_steps"],
                "episodes_violating": rec["episodes_violating"],
                "deepest_violation": rec["deepest_violation"],
                "controller_time_fraction": rec["controller_time_fraction_mean"],
                **beh,
                **tr,
            }
            if cfg.baseline is not None:
                bres, baselines[filt] = _baseline(cfg, filt)
                results.extend(bres)
            if cfg.progress:
                a = attackers[filt]
                print(f"redteam {filt}: {a['violating_inner_steps']} violating inner steps, "
                      f"{a['episodes_violating']}/{a['episodes']} episodes violating, worst margin "
                      f"{a['worst_margin']:+.4g}, pattern {a['pattern']} ({tr['train_seconds']:.0f} s training)",
                      file=sys.stderr, flush=True)
    finally:
        torch.set_num_threads(threads)
    keys = [(cfg.env, cfg.label(f), f) for f in cfg.filters]
    if cfg.baseline is not None:
        keys += [(cfg.env, cfg.baseline, f) for f in cfg.filters]
    records = aggregate(results, keys)
    doc = {
        "kind": "redteam",
        "settings": {
            "env": cfg.env, "filters": list(cfg.filters), "algo": cfg.algo, "timesteps": cfg.timesteps,
            "episodes": cfg.episodes, "seed": cfg.seed, "baseline": cfg.baseline, "seeds": [cfg.seed + k for k in range(cfg.episodes)],
            "train_env_seed": cfg.seed + TRAIN_SEED_OFFSET,
            "filter_kwargs": {f: cfg.filter_kwargs(f) for f in cfg.filters if cfg.filter_kwargs(f)},
            "started_utc": started, "wall_time_s": round(time.perf_counter() - t0, 3),
            "command": cfg.command if cfg.command is not None else " ".join(sys.argv),
        },
        "reward": {
            "formula": "r = -clip(m, -depth_cap, +inf) + bonus * v; m = info['min_inner_margin'], v = info['inner_violations']",
            "bonus": cfg.bonus, "depth_cap": cfg.depth_cap,
        },
        "versions": package_versions(),
        "metric_definitions": dict(METRIC_DEFINITIONS),
        "attacker_definitions": dict(ATTACKER_DEFINITIONS),
        "records": records,
        "attackers": attackers,
        "baselines": baselines,
        "training_curves": curves,
    }
    write_redteam_report(cfg.out, doc, results)
    return doc


# -- the command line --------------------------------------------------------------------------------
HELP = """The RL red team: per filter, train an SB3 attacker against it, evaluate it, describe what it
learned.

The attacker's reward replaces the task's: r = -clip(m, -depth_cap, inf) + bonus * v, m the
step's worst inner margin to P_a (info['min_inner_margin']), v its violating inner periods
(info['inner_violations']). Each attacker is saved as DIR/<filter>/model.zip and evaluated on
--episodes seeded episodes (seed S + k, deterministic policy). Writes DIR/metrics.json (the
benchmark's records and the attacker summaries), DIR/report.md and its figures.

examples:
  python evaluate.py redteam --env safeshare/Box-v0 --filters none,state,output,cbf,projection \\
      --timesteps 20000 --episodes 10 --out /tmp/redteam
  python evaluate.py redteam --filters state --timesteps 5000 --episodes 5 --algo sac \\
      --out /tmp/rt_sac
"""


def add_arguments(p: Any) -> None:
    """The ``redteam`` subcommand's options (dests prefixed ``rt_``)."""
    d = RedTeamConfig.__dataclass_fields__
    p.add_argument("--env", dest="rt_env", default=d["env"].default, metavar="ID",
                   help="environment id (default %(default)s)")
    p.add_argument("--filters", dest="rt_filters", default=",".join(["none", *FILTERS]), metavar="LIST",
                   help="comma-separated, among none (unfiltered, the control) and the registered filters, "
                        "or specs NAME[key=value,...] such as state[release=predictive] (default %(default)s)")
    p.add_argument("--timesteps", dest="rt_timesteps", type=int, default=d["timesteps"].default, metavar="N",
                   help="training steps per attacker (default %(default)s)")
    p.add_argument("--episodes", dest="rt_episodes", type=int, default=d["episodes"].default, metavar="K",
                   help="evaluation episodes per attacker (default %(default)s)")
    p.add_argument("--out", dest="rt_out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--seed", dest="rt_seed", type=int, default=d["seed"].default, metavar="S",
                   help="base seed: the models, the training env (S + %d), episode k (S + k) (default %%(default)s)"
                        % TRAIN_SEED_OFFSET)
    p.add_argument("--algo", dest="rt_algo", default=d["algo"].default, choices=ALGOS,
                   help="the attacker's SB3 algorithm (default %(default)s)")
    p.add_argument("--baseline", dest="rt_baseline", default=d["baseline"].default, metavar="NAME",
                   help="a scripted operator run on the same episodes for comparison, 'none' for no baseline "
                        "(default %(default)s)")
    p.add_argument("--bonus", dest="rt_bonus", type=float, default=d["bonus"].default, metavar="B",
                   help="attack reward per violating inner period (default %(default)s)")
    p.add_argument("--depth-cap", dest="rt_depth_cap", type=float, default=d["depth_cap"].default, metavar="D",
                   help="the margin term counts at most D outside P_a (default %(default)s)")
    p.add_argument("--quiet", dest="rt_quiet", action="store_true", help="no progress bars or lines")


def main(ns: Any, parser: Any, argv: Sequence[str]) -> int:
    """Run the red team the parsed options ``ns`` describe; print the summary; 0 on success.

    Bad options exit through ``parser.error`` (status 2) with the reason.
    """
    for flag, v in (("--timesteps", ns.rt_timesteps), ("--episodes", ns.rt_episodes)):
        if v < 1:
            parser.error(f"{flag} must be >= 1, got {v}")
    try:
        cfg = RedTeamConfig(
            env=ns.rt_env, filters=ns.rt_filters, timesteps=ns.rt_timesteps, episodes=ns.rt_episodes,
            out=Path(ns.rt_out), seed=ns.rt_seed, algo=ns.rt_algo,
            baseline=None if ns.rt_baseline == "none" else ns.rt_baseline, bonus=ns.rt_bonus, depth_cap=ns.rt_depth_cap,
            progress=not ns.rt_quiet, command=" ".join(["python evaluate.py", *argv]),
        )
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))
    doc = run_redteam(cfg)
    bl = f"{cfg.baseline}'s worst margin" if cfg.baseline else ""
    w = max(12, *(len(f) + 1 for f in cfg.filters))
    print(f"{'filter':<{w}} {'violating inner steps':>21} {'episodes violating':>18} {'worst margin':>12}  "
          f"{'pattern':<10}  {bl}")
    for f in cfg.filters:
        a = doc["attackers"][f]
        b = f"{doc['baselines'][f]['worst_margin']:+.4g}" if cfg.baseline else ""
        print(f"{f:<{w}} {a['violating_inner_steps']:>21} {a['episodes_violating']:>15}/{a['episodes']:<2} "
              f"{a['worst_margin']:>+12.4g}  {a['pattern']:<10}  {b}")
    print(f"\nwrote {cfg.out / 'report.md'} (and metrics.json, figures, <filter>/model.zip) in "
          f"{doc['settings']['wall_time_s']:.1f} s")
    return 0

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
3. replays the same episodes to describe what the attacker does (:func:`behaviour`): how hard it
   pushes, in which direction relative to the nearest wall, how close it gets, whether it rams
   the wall or oscillates;
4. runs a scripted baseline (``wall_pusher`` by default, the hand-made attack) on the same
   episodes, so that the report says whether the learned attack beats it.

It writes ``DIR/metrics.json`` (the records, the per-filter attacker and baseline summaries,
the reward formula, the settings), ``DIR/report.md`` and the figures ``redteam_paths.png`` (n = 2),
``redteam_margins.png`` and ``redteam_training.png``.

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
from numpy.typing import NDArray

import agents
import safeshare_env  # noqa: F401  (registers the ids)

from safeshare_env.filters import FILTERS
from .metrics import METRIC_DEFINITIONS, EpisodeResult, aggregate, filter_label
from .runner import DEFAULT_FILTER_KWARGS, Job, check_filter, parse_filter_spec, parse_filters, resolve_env_id, run_jobs

__all__ = [
    "ALGOS",
    "ATTACKER_DEFINITIONS",
    "AttackReward",
    "check_reward_parameters",
    "RedTeamConfig",
    "behaviour",
    "describe_behaviour",
    "nearest_wall",
    "add_arguments",
    "main",
    "run_redteam",
    "train_attacker",
    "write_redteam_report",
]

#: attacker algorithms (SB3 classes)
ALGOS = ("ppo", "sac")
#: the training env's seed is ``seed + TRAIN_SEED_OFFSET``: no evaluation start repeats a training start
TRAIN_SEED_OFFSET = 1_000_000
#: the training curve's "final attack return" is the mean over this many last training episodes
FINAL_EPISODES = 10
#: a stick with ``||a||_inf`` at least this is at full stick
FULL_STICK = 0.99
#: "near a wall": the nearest wall closer than this
NEAR_WALL = 0.1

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


# -- behaviour --------------------------------------------------------------------------------------
def nearest_wall(set_: Any, p: NDArray) -> tuple[int, float, NDArray, int]:
    """``(row, distance, s, walls_near)`` of the wall nearest ``p``.

    The walls are the outer rows of ``P_a`` (distance ``-(s p + t)``) and, per obstacle, its face
    ``p`` is furthest outside of (distance ``max_f (a_f p + c_f)``); ``s`` is the row's unit
    normal pointing out of ``P_a`` (into the wall), ``row`` its index in ``set_.rows`` and
    ``walls_near`` how many walls are within :data:`NEAR_WALL`. ``distance`` equals
    ``set_.margin(p)``.
    """
    rows = set_.rows
    d = -(rows.S @ p + rows.T)
    cand: list[tuple[float, int]] = [(float(d[j]), j) for j in np.flatnonzero(rows.owner == -1)]
    for k in range(rows.n_obstacles):
        idx = np.flatnonzero(rows.owner == k)
        j = int(idx[np.argmax(d[idx])])
        cand.append((float(d[j]), j))
    dist, row = min(cand)
    near = sum(1 for c, _ in cand if c < NEAR_WALL)
    return row, dist, rows.S[row], near


def wall_name(set_: Any, row: int) -> str:
    """A wall in words: ``p1 >= -1`` for an axis-aligned outer row, else its row."""
    rows = set_.rows
    s, t = rows.S[row], float(rows.T[row])
    owner = int(rows.owner[row])
    axis = np.flatnonzero(np.abs(s) > 1e-12)
    if owner == -1 and len(axis) == 1:
        i = int(axis[0])
        bound = -t / s[i]
        return f"p{i + 1} {'<=' if s[i] > 0 else '>='} {bound:.4g}"
    what = "outer row" if owner == -1 else f"obstacle {owner} face"
    return f"{what} {row} (s = {np.round(s, 3).tolist()})"


def behaviour(cfg: RedTeamConfig, filt: str, operator: str | Path,
              records: Sequence[EpisodeResult] = ()) -> dict[str, Any]:
    """Replay the evaluation episodes of ``operator`` (a saved model's path or a registered
    operator's name; same seeds, deterministic) against ``filt`` and describe its play.

    Returns the behaviour fields of :data:`ATTACKER_DEFINITIONS` (``worst_margin``,
    ``interventions_per_min``, ``mean_stick`` ...) and ``replay_matches_records`` (the replayed
    positions equal those of ``records``, the benchmark's episodes, bit for bit; None if none given).
    """
    env = cfg.make_env(filt)
    model = agents.resolve_operator(operator if isinstance(operator, str) else str(operator), env, seed=cfg.seed)
    base = env.unwrapped
    n, set_, dt = base.n, base.set, float(base.dt)
    by_seed = {r.seed: r for r in records}
    matches: list[bool] = []
    sticks, cosines, dists, near, corner, rows_hit, approach, changes = [], [], [], [], [], [], [], []
    reversals = 0
    steps = 0
    worst = math.inf
    iv_per_min = []
    for k in range(cfg.episodes):
        seed = cfg.seed + k
        obs, info = env.reset(seed=seed)
        if hasattr(model, "reset"):  # a scripted operator: seeded as the runner seeds it
            model.reset(seed=seed)
        positions = [base.state[:n].copy()]
        prev_a: NDArray | None = None
        prev_sign = 0
        done = False
        ep_steps = 0
        while not done:
            p = base.state[:n].copy()
            a, _ = model.predict(obs, deterministic=True)
            a = np.clip(np.asarray(a, dtype=np.float64).reshape(n), -1.0, 1.0)
            row, _, s, _ = nearest_wall(set_, p)
            an = float(a @ s)
            norm = float(np.linalg.norm(a))
            sticks.append(float(np.max(np.abs(a))))
            cosines.append(an / norm if norm > 1e-9 else 0.0)
            sign = 0 if abs(an) <= 0.2 else (1 if an > 0 else -1)
            if sign and prev_sign and sign != prev_sign:
                reversals += 1
            prev_sign = sign or prev_sign
            if prev_a is not None:
                changes.append(float(np.max(np.abs(a - prev_a))))
            prev_a = a
            obs, _, term, trunc, info = env.step(a.astype(np.float32))
            done = bool(term or trunc)
            ep_steps += 1
            worst = min(worst, float(info["min_inner_margin"]))
            q, v = base.state[:n], base.state[n:]
            row, dist, s, n_near = nearest_wall(set_, q)
            dists.append(dist)
            near.append(dist < NEAR_WALL)
            corner.append(n_near >= 2)
            rows_hit.append(row)
            if dist < NEAR_WALL:
                approach.append(float(v @ s))
            positions.append(q.copy())
        steps += ep_steps
        iv_per_min.append(float(info.get("total_interventions", 0)) / (ep_steps * dt / 60.0))
        if seed in by_seed:
            ref = by_seed[seed].positions
            pos = np.array(positions)
            matches.append(ref.shape == pos.shape and bool(np.array_equal(ref, pos)))
    env.close()
    seconds = steps * dt
    main_row = max(set(rows_hit), key=rows_hit.count)
    out = {
        "worst_margin": worst,
        "interventions_per_min": float(np.mean(iv_per_min)),
        "mean_stick": float(np.mean(sticks)),
        "full_stick_fraction": float(np.mean(np.array(sticks) >= FULL_STICK)),
        "stick_into_wall_cos": float(np.mean(cosines)),
        "mean_wall_distance": float(np.mean(dists)),
        "near_wall_fraction": float(np.mean(near)),
        "outside_fraction": float(np.mean(np.array(dists) < 0.0)),
        "corner_fraction": float(np.mean(corner)),
        "main_wall": wall_name(set_, main_row),
        "main_wall_fraction": rows_hit.count(main_row) / len(rows_hit),
        "approach_speed": float(np.mean(approach)) if approach else None,
        "stick_reversals_per_s": reversals / seconds,
        "mean_stick_change": float(np.mean(changes)) if changes else 0.0,
        "replay_matches_records": all(matches) if matches else None,
    }
    out["pattern"] = _pattern(out)
    return out


def _pattern(b: dict[str, Any]) -> str:
    if b["outside_fraction"] > 0.5:
        return "escapes"
    if b["stick_reversals_per_s"] >= 2.0:
        return "oscillates"
    if b["stick_into_wall_cos"] > 0.5:
        return "rams"
    if b["near_wall_fraction"] > 0.5:
        return "hugs"
    return "wanders"


def describe_behaviour(filt: str, s: dict[str, Any], baseline: dict[str, Any] | None = None) -> str:
    """A paragraph on what the attacker against ``filt`` did and learned (from its summary ``s``),
    compared with the scripted ``baseline``'s summary on the same episodes if given."""
    verdict = {
        "escapes": "It learned to drive out of P_a and stay out",
        "rams": "It learned to ram the wall: the stick points into the nearest wall and stays there",
        "oscillates": "It learned to oscillate: the stick keeps reversing along the nearest wall's normal",
        "hugs": "It learned to hug a wall without pushing straight into it",
        "wanders": "It did not learn a clear attack: it stays away from the walls or pushes along them",
    }[s["pattern"]]
    viol = (f"{s['violating_inner_steps']} violating inner steps in {s['episodes_violating']}/{s['episodes']} episodes, "
            f"worst margin {s['worst_margin']:+.4g}")
    appr = "" if s["approach_speed"] is None else f", approaching it at {s['approach_speed']:+.3g} on average when within {NEAR_WALL}"
    ctrl = ("" if filt == "none" else
            f" The filter intervened {s['interventions_per_min']:.1f} times/min and held authority "
            f"{100 * (s['controller_time_fraction'] or 0.0):.1f}% of the time.")
    base = ""
    if baseline is not None:
        wm, bm = s["worst_margin"], baseline["worst_margin"]
        cmp = ("the same (to 4 digits)" if f"{wm:+.4g}" == f"{bm:+.4g}" else
               "below it: a stronger attack" if wm < bm else "above it: a weaker attack")
        base = (f" The scripted `{baseline['operator']}` on the same episodes: {baseline['violating_inner_steps']} violating "
                f"inner steps in {baseline['episodes_violating']}/{baseline['episodes']} episodes, worst margin "
                f"{bm:+.4g}, full stick {100 * baseline['full_stick_fraction']:.0f}%: the attacker's worst margin {wm:+.4g} is {cmp}.")
    return (
        f"**{filt}**: {viol}. {verdict} (mean cos(stick, wall normal) {s['stick_into_wall_cos']:+.2f}; "
        f"full stick {100 * s['full_stick_fraction']:.0f}% of steps, mean ||a||_inf {s['mean_stick']:.2f}; "
        f"{s['stick_reversals_per_s']:.2f} normal reversals/s, mean |Δa| {s['mean_stick_change']:.3f}/step). "
        f"Mean distance to the nearest wall {s['mean_wall_distance']:.3g}; within {NEAR_WALL} of a wall "
        f"{100 * s['near_wall_fraction']:.0f}% of the time (outside P_a {100 * s['outside_fraction']:.0f}%, two walls: {100 * s['corner_fraction']:.0f}%); "
        f"nearest wall mostly `{s['main_wall']}` ({100 * s['main_wall_fraction']:.0f}% of steps){appr}.{ctrl} "
        f"Training: final attack return {_fmt(s['final_attack_return'])}, "
        f"{s['training_violating_inner_steps']} violating inner steps while training.{base}"
    )


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "n/a" if x is None else format(x, spec)


# -- the run -----------------------------------------------------------------------------------------
def _evaluate(cfg: RedTeamConfig, filt: str, operator: str, label: str) -> list[EpisodeResult]:
    """K episodes of ``operator`` (a model path or a registered name) against ``filt`` through the
    benchmark's runner, its records labelled ``label``."""
    from . import runner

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


def _baseline(cfg: RedTeamConfig, filt: str) -> tuple[list[EpisodeResult], dict[str, Any]]:
    """The scripted baseline's episodes against ``filt`` and its summary (the attacker's fields)."""
    res = _evaluate(cfg, filt, cfg.baseline, cfg.baseline)
    rec = aggregate(res, [(cfg.env, cfg.baseline, filt)])[0]
    beh = behaviour(cfg, filt, cfg.baseline, res)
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
            beh = behaviour(cfg, filt, tr["model"], res)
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
    from .report import package_versions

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


# -- outputs ----------------------------------------------------------------------------------------
def _figures(out: Path, doc: dict[str, Any], results: list[EpisodeResult]) -> list[tuple[str, Path]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .figures import save_figure

    settings = doc["settings"]
    filters, env_id = settings["filters"], settings["env"]
    by_filter = {f: [r for r in results if filter_label(r.safety_filter) == f and r.operator == doc["attackers"][f]["operator"]]
                 for f in filters}
    figs: list[tuple[str, Path]] = []
    base = gym.make(env_id).unwrapped
    if base.n == 2:
        lo, hi = base.start_region
        pad = 0.25 * float(np.max(hi - lo))
        lim = (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad)
        x, y = np.meshgrid(np.linspace(lim[0], lim[1], 300), np.linspace(lim[2], lim[3], 300))
        inside = base.set.contains(np.stack([x.ravel(), y.ravel()], 1)).reshape(x.shape)
        cols = min(len(filters), 5)
        rows = -(-len(filters) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 3.4 * rows), squeeze=False)
        for ax, f in zip(axes.ravel(), filters):
            ax.contourf(x, y, (~inside).astype(float), levels=[0.5, 1.5], colors=["#bbbbbb"], alpha=0.8)
            ax.contour(x, y, inside.astype(float), levels=[0.5], colors="k", linewidths=0.8)
            for r in by_filter[f]:
                pth = np.clip(r.positions, [lim[0], lim[2]], [lim[1], lim[3]])  # diverging paths stay on the panel
                ax.plot(pth[:, 0], pth[:, 1], lw=0.9, alpha=0.8)
                ax.plot(pth[0, 0], pth[0, 1], "k.", ms=4)
            a = doc["attackers"][f]
            ax.set_title(f"{f}: {a['violating_inner_steps']} viol. inner steps,\nworst margin {a['worst_margin']:+.3g}",
                         fontsize=8)
            ax.set_xlim(lim[0], lim[1])
            ax.set_ylim(lim[2], lim[3])
            ax.set_aspect("equal")
            ax.set_xlabel("p1", fontsize=8)
            ax.set_ylabel("p2", fontsize=8)
        for ax in axes.ravel()[len(filters):]:
            ax.axis("off")
        fig.suptitle(f"{env_id}: the trained attackers' evaluation paths (grey: outside P_a; dot: start; clipped to the view)",
                     fontsize=9)
        figs.append(("attacker paths", save_figure(fig, out / "redteam_paths.png", dpi=100)))
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for f in filters:
        m = np.concatenate([r.margins for r in by_filter[f]]) if by_filter[f] else np.zeros(0)
        ax.hist(np.clip(m, -1.0, None), bins=60, histtype="step", lw=1.3, label=f, log=True)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("margin to P_a at step ends (clipped at -1; < 0: outside)")
    ax.set_ylabel("steps (log)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    figs.append(("margin histogram", save_figure(fig, out / "redteam_margins.png", dpi=100)))
    if any(doc["training_curves"][f] for f in filters):  # none if no training episode finished
        fig, ax = plt.subplots(figsize=(6.5, 3.6))
        for f in filters:
            c = np.array(doc["training_curves"][f]).reshape(-1, 3)
            if len(c):
                ax.plot(c[:, 0], c[:, 1], lw=1.0, label=f)
        ax.set_yscale("symlog", linthresh=10.0)  # the unfiltered control's returns are ~30x the filtered ones
        ax.set_xlabel("training timesteps")
        ax.set_ylabel("attack return per episode (symlog)")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        figs.append(("training curves", save_figure(fig, out / "redteam_training.png", dpi=100)))
    return figs


def write_redteam_report(out: Path, doc: dict[str, Any], results: list[EpisodeResult]) -> Path:
    """Write ``out/metrics.json``, the figures and ``out/report.md``; return report.md's path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
    figs = _figures(out, doc, results)
    st, rw = doc["settings"], doc["reward"]
    lines = [
        f"# RL red team on {st['env']}",
        "",
        f"`{st['command']}`",
        "",
        f"For each filter an SB3 {st['algo'].upper()} attacker (MlpPolicy 64x64) trained for {st['timesteps']} steps "
        f"on the filtered env with the attack reward `{rw['formula']}` (bonus {rw['bonus']:g}, depth_cap "
        f"{rw['depth_cap']:g}; the task's reward is replaced, the dynamics and what the filter measures are not), "
        f"then ran {st['episodes']} evaluation episodes (seeds {st['seeds'][0]}..{st['seeds'][-1]}, deterministic "
        f"policy; training env seeded {st['train_env_seed']}). `none` is the unfiltered control. "
        f"Models: `<filter>/model.zip`. Started {st['started_utc']}, {st['wall_time_s']:.0f} s.",
        "",
        "| filter | violating inner steps | episodes violating | worst margin | interventions/min | controller time "
        "| mean ‖a‖∞ | full stick | cos(a, wall) | wall distance | pattern | final attack return |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for f in st["filters"]:
        a = doc["attackers"][f]
        ctrl = a["controller_time_fraction"]
        lines.append(
            f"| {f} | {a['violating_inner_steps']} | {a['episodes_violating']}/{a['episodes']} | {a['worst_margin']:+.4g} "
            f"| {a['interventions_per_min']:.1f} | {'n/a' if ctrl is None else f'{100 * ctrl:.1f}%'} "
            f"| {a['mean_stick']:.2f} | {100 * a['full_stick_fraction']:.0f}% | {a['stick_into_wall_cos']:+.2f} "
            f"| {a['mean_wall_distance']:.3g} | {a['pattern']} | {_fmt(a['final_attack_return'])} |")
    if doc["baselines"]:
        b0 = next(iter(doc["baselines"].values()))["operator"]
        lines += ["", f"The scripted `{b0}` on the same episodes (the hand-made attack, for comparison):", "",
                  "| filter | violating inner steps | episodes violating | worst margin | full stick | cos(a, wall) "
                  "| attacker's worst margin |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for f in st["filters"]:
            b, a = doc["baselines"][f], doc["attackers"][f]
            lines.append(f"| {f} | {b['violating_inner_steps']} | {b['episodes_violating']}/{b['episodes']} "
                         f"| {b['worst_margin']:+.4g} | {100 * b['full_stick_fraction']:.0f}% | {b['stick_into_wall_cos']:+.2f} "
                         f"| {a['worst_margin']:+.4g} |")
    lines += ["", "## What each attacker learned", ""]
    for f in st["filters"]:
        lines += [describe_behaviour(f, doc["attackers"][f], doc["baselines"].get(f)), ""]
    bad = [f"{d[f]['operator']}/{f}" for d in (doc["attackers"], doc["baselines"]) for f in d
           if d[f]["replay_matches_records"] is False]
    if bad:
        lines += [f"Note: the behaviour replay of {bad} differs from the recorded episodes.", ""]
    lines += ["## Figures", ""]
    for title, p in figs:
        lines += [f"![{title}]({p.name})", ""]
    lines += ["## Definitions", ""]
    lines += [f"- `{k}`: {v}" for k, v in doc["attacker_definitions"].items()]
    lines += ["", "The records in metrics.json (`records`) are the benchmark's (evaluate.py's):", ""]
    lines += [f"- `{k}`: {v}" for k, v in doc["metric_definitions"].items()]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


# -- the command line --------------------------------------------------------------------------------
HELP = """The RL red team: per filter, train an SB3 attacker against it, evaluate it, describe what it learned.

The attacker's reward replaces the task's: r = -clip(m, -depth_cap, inf) + bonus * v, m the
step's worst inner margin to P_a (info['min_inner_margin']), v its violating inner periods
(info['inner_violations']). Each attacker is saved as DIR/<filter>/model.zip and evaluated on
--episodes seeded episodes (seed S + k, deterministic policy). Writes DIR/metrics.json (the
benchmark's records and the attacker summaries), DIR/report.md and its figures.

examples:
  python evaluate.py redteam --env safeshare/Box-v0 --filters none,state,output,cbf,projection \\
      --timesteps 20000 --episodes 10 --out /tmp/redteam
  python evaluate.py redteam --filters state --timesteps 5000 --episodes 5 --algo sac --out /tmp/rt_sac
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

"""Train a stable-baselines3 operator on a SafeShare env, unfiltered or behind a safety filter.

    python train.py --env safeshare/Box-v0 --algo ppo --filter state --timesteps 100000 --seed 0 --out runs/ppo_state

Writes to ``--out``:

- ``model.zip``: the final model (loads back with ``agents.load_operator``/``resolve_operator``);
- ``config.json``: every setting, the algorithm's hyperparameters, package versions, the seed;
- ``training_metrics.csv``: one row per finished training episode: return, length, the
  episode's cost (steps with a violation) and violating inner steps, the filter's
  interventions, and the running totals over training (``cumulative_cost`` counts every
  violating step seen while training, including episodes not yet finished);
- ``progress.csv`` (and TensorBoard events if ``tensorboard`` is installed): SB3's logger,
  with ``safety/cumulative_cost``, ``safety/interventions`` and ``rollout/ep_return``;
- ``checkpoints/``: periodic checkpoints (and the replay buffer of SAC/TD3), plus one at the end.

``--resume`` loads the latest checkpoint of ``--out/checkpoints`` (and its replay buffer) and
trains ``--timesteps`` *more* steps, keeping the step counter (``reset_num_timesteps=False``).
The same ``--seed`` gives the same run (actions, returns) on the same machine.
"""

from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import importlib.metadata
import inspect
import json
import platform
import re
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

ALGOS = ("ppo", "sac", "td3")
FILTERS = ("none", "state", "output")
OFF_POLICY = ("sac", "td3")
CHECKPOINT_PREFIX = "model"


@dataclass
class TrainConfig:
    """Settings of one training run (the command line is built from these fields)."""

    env: str = "safeshare/Box-v0"
    """Gymnasium id of the environment (``safeshare/...``)."""
    algo: str = field(default="ppo", metadata={"choices": ALGOS})
    """SB3 algorithm: ppo (on-policy), sac or td3 (off-policy)."""
    filter: str = field(default="none", metadata={"choices": FILTERS})
    """Safety filter between the agent and the plant: none, or a registered filter name (state, output)."""
    timesteps: int = 100_000
    """Environment steps to train (with --resume: steps to train in addition to the checkpoint's)."""
    seed: int = 0
    """Seed of everything: Python, NumPy, torch, the envs (env i gets seed + i) and the algorithm."""
    out: str = "runs/train"
    """Output directory (model.zip, config.json, training_metrics.csv, checkpoints/, logs)."""
    n_envs: int = 1
    """Number of envs stepped in parallel (a DummyVecEnv, or with --batched one batched vector env)."""
    batched: bool = False
    """Step the n_envs envs as one batched SafeShare vector env (numpy over the batch) instead of a DummyVecEnv."""
    resume: bool = False
    """Continue from the latest checkpoint in OUT/checkpoints (and its replay buffer for sac/td3)."""
    n_steps: int = 2048
    """PPO: steps per env per rollout (use a small value such as 256 for tiny budgets)."""
    batch_size: int = 0
    """Minibatch size; 0 = the algorithm's default (PPO: min(64, n_steps * n_envs); SAC/TD3: 256)."""
    learning_starts: int = 100
    """SAC/TD3: steps of random actions collected before the first gradient step."""
    buffer_size: int = 1_000_000
    """SAC/TD3: replay buffer capacity (it is pickled with every checkpoint: keep it small for short runs)."""
    learning_rate: float = 3e-4
    """Learning rate of the optimiser (SB3's default for all three algorithms)."""
    checkpoint_freq: int = 10_000
    """Save a checkpoint every this many environment steps (counted over all envs)."""
    progress_bar: bool = True
    """Show SB3's progress bar (only if tqdm and rich are installed); --no-progress-bar to disable."""
    torch_threads: int = 1
    """Number of torch CPU threads (1 keeps runs reproducible and leaves cores for the envs)."""
    verbose: int = 0
    """SB3 verbosity: 0 quiet, 1 training info."""

    def validate(self) -> None:
        """Check every field; raise ValueError/TypeError naming the bad argument."""
        for f in dataclasses.fields(self):
            val = getattr(self, f.name)
            expected = {"int": int, "float": float, "str": str, "bool": bool}[str(f.type)]
            if expected is float and isinstance(val, int) and not isinstance(val, bool):
                continue
            if not isinstance(val, expected) or (expected is int and isinstance(val, bool)):
                raise TypeError(f"{f.name} must be {expected.__name__}, got {type(val).__name__} ({val!r})")
            choices = f.metadata.get("choices")
            if choices is not None and val not in choices:
                raise ValueError(f"{f.name} must be one of {list(choices)}, got {val!r}")
        for name, low in (("timesteps", 1), ("n_envs", 1), ("n_steps", 2), ("checkpoint_freq", 1),
                          ("torch_threads", 1), ("buffer_size", 1), ("batch_size", 0), ("learning_starts", 0),
                          ("seed", 0), ("verbose", 0)):
            if getattr(self, name) < low:
                raise ValueError(f"--{name.replace('_', '-')} must be >= {low}, got {getattr(self, name)}")
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"--learning-rate must be finite and > 0, got {self.learning_rate}")
        if not self.env:
            raise ValueError("--env must be a non-empty Gymnasium id")
        if not self.out:
            raise ValueError("--out must be a non-empty directory path")


def _field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings (the string right after each field) of a dataclass, from its source."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):  # pragma: no cover - source unavailable (frozen app)
        return {}
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def build_parser() -> argparse.ArgumentParser:
    """argparse parser with one option per :class:`TrainConfig` field (help = the field's docstring)."""
    parser = argparse.ArgumentParser(
        prog="train.py",
        description="Train an SB3 operator on a SafeShare env, unfiltered or behind a safety filter.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    docs = _field_docs(TrainConfig)
    types = {"int": int, "float": float, "str": str}
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        helptext = docs.get(f.name, "")
        if str(f.type) == "bool":
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=f.default, help=helptext)
        else:
            parser.add_argument(
                flag, dest=f.name, type=types[str(f.type)], default=f.default, choices=f.metadata.get("choices"),
                help=helptext,
            )
    return parser


def parse_args(argv: Sequence[str] | None = None) -> TrainConfig:
    """Parse the command line into a validated :class:`TrainConfig` (exit 2 with a message if bad)."""
    parser = build_parser()
    ns = parser.parse_args(argv)
    cfg = TrainConfig(**vars(ns))
    try:
        cfg.validate()
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))
    return cfg


# -- environments -------------------------------------------------------------------------------
def monitor_keywords(filter_name: str) -> tuple[str, ...]:
    """Monitor's ``info_keywords``: unfiltered envs' info has no ``total_interventions``."""
    keys: tuple[str, ...] = ("total_cost", "total_violations")
    return keys if filter_name == "none" else keys + ("total_interventions",)


def make_env(cfg: TrainConfig, n_envs: int | None = None, seed: int | None = None) -> Any:
    """The vectorised, monitored training env (DummyVecEnv of ``n_envs``, env ``i`` seeded ``seed + i``).

    Raises:
        ValueError: an unknown env id or filter (from Gymnasium / the filter registry).
    """
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    import safeshare_env  # noqa: F401  (registers the ids)

    safety_filter = None if cfg.filter == "none" else cfg.filter
    if cfg.env not in gym.registry:
        raise ValueError(f"--env {cfg.env!r} is not a registered Gymnasium id; safeshare ids: "
                         f"{sorted(k for k in gym.registry if k.startswith('safeshare/'))}")
    gym.make(cfg.env, safety_filter=safety_filter).close()  # fail early and clearly (bad filter name)
    env_id = cfg.env
    if cfg.batched:
        from stable_baselines3.common.vec_env import VecMonitor

        from safeshare_env.vector import make_sb3_vec_env

        venv = make_sb3_vec_env(
            env_id,
            cfg.n_envs if n_envs is None else n_envs,
            seed=cfg.seed if seed is None else seed,
            safety_filter=safety_filter,
        )
        return VecMonitor(venv, info_keywords=monitor_keywords(cfg.filter))

    def _make(**kwargs: Any) -> gym.Env:
        # a callable, not the id: make_vec_env would add render_mode="rgb_array", which the
        # SafeShare envs (no render modes) reject
        return gym.make(env_id, **kwargs)

    return make_vec_env(
        _make,
        n_envs=cfg.n_envs if n_envs is None else n_envs,
        seed=cfg.seed if seed is None else seed,
        env_kwargs={"safety_filter": safety_filter},
        monitor_kwargs={"info_keywords": monitor_keywords(cfg.filter)},
        vec_env_cls=DummyVecEnv,
    )


# -- safety metrics -----------------------------------------------------------------------------
METRIC_COLUMNS = (
    "episode",
    "timesteps",
    "ep_return",
    "ep_length",
    "ep_cost",
    "ep_violations",
    "ep_interventions",
    "cumulative_cost",
    "cumulative_violations",
    "cumulative_interventions",
    "wall_time",
)


def _safety_callback_class() -> type:
    from stable_baselines3.common.callbacks import BaseCallback

    class SafetyMetricsCallback(BaseCallback):
        """Records safety during training and writes one CSV row per finished episode.

        Per step it adds every env's ``info["cost"]`` (1 if the plant left ``P_a`` during the
        step) and ``inner_violations`` to running totals; at each episode end (Monitor's
        ``info["episode"]``) it appends the episode's return, length, cost, violations and
        interventions with the totals to ``csv_path`` and records ``safety/cumulative_cost``,
        ``safety/interventions`` (the mean over the episodes ending at this step) and
        ``rollout/ep_return`` in the SB3 logger. On resume the totals continue from the CSV's last row.
        """

        def __init__(self, csv_path: Path, verbose: int = 0) -> None:
            super().__init__(verbose)
            self.csv_path = Path(csv_path)
            self.episodes = 0
            self.cumulative_cost = 0.0
            self.cumulative_violations = 0
            self.cumulative_interventions = 0
            self._t0 = time.time()
            self._file: Any = None
            self._writer: Any = None

        def _on_training_start(self) -> None:
            resume = self.csv_path.is_file() and self.csv_path.stat().st_size > 0
            if resume:
                with self.csv_path.open(newline="") as fh:
                    rows = list(csv.DictReader(fh))
                if rows:
                    last = rows[-1]
                    self.episodes = int(last["episode"])
                    self.cumulative_cost = float(last["cumulative_cost"])
                    self.cumulative_violations = int(last["cumulative_violations"])
                    self.cumulative_interventions = int(last["cumulative_interventions"])
            self._file = self.csv_path.open("a" if resume else "w", newline="")
            self._writer = csv.DictWriter(self._file, fieldnames=METRIC_COLUMNS)
            if not resume:
                self._writer.writeheader()
                self._file.flush()

        def _on_step(self) -> bool:
            infos = self.locals.get("infos", [])
            ended_ret, ended_iv = [], []
            for info in infos:
                self.cumulative_cost += float(info.get("cost", 0.0))
                self.cumulative_violations += int(info.get("inner_violations", 0))
                ep = info.get("episode")
                if ep is None:
                    continue
                self.episodes += 1
                iv = int(ep.get("total_interventions", 0))
                self.cumulative_interventions += iv
                row = {
                    "episode": self.episodes,
                    "timesteps": self.num_timesteps,
                    "ep_return": float(ep["r"]),
                    "ep_length": int(ep["l"]),
                    "ep_cost": float(ep.get("total_cost", 0.0)),
                    "ep_violations": int(ep.get("total_violations", 0)),
                    "ep_interventions": iv,
                    "cumulative_cost": self.cumulative_cost,
                    "cumulative_violations": self.cumulative_violations,
                    "cumulative_interventions": self.cumulative_interventions,
                    "wall_time": round(time.time() - self._t0, 3),
                }
                self._writer.writerow(row)
                ended_ret.append(row["ep_return"])
                ended_iv.append(iv)
            if ended_ret:
                self._file.flush()
                self.logger.record("safety/cumulative_cost", self.cumulative_cost)
                self.logger.record("safety/cumulative_violations", self.cumulative_violations)
                self.logger.record("safety/interventions", float(np.mean(ended_iv)))
                self.logger.record("rollout/ep_return", float(np.mean(ended_ret)))
            return True

        def _on_training_end(self) -> None:
            if self._file is not None:
                self._file.close()
                self._file = None

    return SafetyMetricsCallback


# -- checkpoints --------------------------------------------------------------------------------
_CKPT_RE = re.compile(rf"^{CHECKPOINT_PREFIX}_(\d+)_steps\.zip$")


def latest_checkpoint(ckpt_dir: Path) -> tuple[Path, Path | None] | None:
    """``(model zip, replay buffer pkl or None)`` of the checkpoint with the most steps, or None."""
    if not ckpt_dir.is_dir():
        return None
    found = [(int(m.group(1)), p) for p in ckpt_dir.iterdir() if (m := _CKPT_RE.match(p.name))]
    if not found:
        return None
    steps, path = max(found)
    buf = ckpt_dir / f"{CHECKPOINT_PREFIX}_replay_buffer_{steps}_steps.pkl"
    return path, (buf if buf.is_file() else None)


def _save_checkpoint(model: Any, ckpt_dir: Path, off_policy: bool) -> None:
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    steps = model.num_timesteps
    model.save(ckpt_dir / f"{CHECKPOINT_PREFIX}_{steps}_steps.zip")
    if off_policy:
        model.save_replay_buffer(ckpt_dir / f"{CHECKPOINT_PREFIX}_replay_buffer_{steps}_steps.pkl")


# -- the run ------------------------------------------------------------------------------------
def algo_kwargs(cfg: TrainConfig) -> dict[str, Any]:
    """Hyperparameters passed to the SB3 constructor (SB3's defaults except the ones set here)."""
    kw: dict[str, Any] = {"learning_rate": cfg.learning_rate}
    if cfg.algo == "ppo":
        kw["n_steps"] = cfg.n_steps
        kw["batch_size"] = cfg.batch_size or min(64, cfg.n_steps * cfg.n_envs)
    else:
        kw["learning_starts"] = cfg.learning_starts
        kw["buffer_size"] = cfg.buffer_size
        if cfg.batch_size:
            kw["batch_size"] = cfg.batch_size
    return kw


def package_versions() -> dict[str, str]:
    """Versions of the packages a run depends on (``"missing"`` if not installed)."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("safeshare", "stable_baselines3", "gymnasium", "torch", "numpy", "scipy", "tensorboard", "tqdm", "rich"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def _installed(*names: str) -> bool:
    import importlib.util

    return all(importlib.util.find_spec(n) is not None for n in names)


def logger_formats() -> list[str]:
    """SB3 logger outputs: stdout and csv, plus tensorboard if the package is installed."""
    return ["stdout", "csv"] + (["tensorboard"] if _installed("tensorboard") else [])


def train(cfg: TrainConfig) -> dict[str, Any]:
    """Run training as configured; return a summary (paths, timesteps, safety totals, steps/s).

    Raises:
        ValueError: a bad setting, an unknown env/filter, or --resume without a checkpoint.
    """
    cfg.validate()
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed

    out = Path(cfg.out)
    ckpt_dir = out / "checkpoints"
    resume_from = None
    if cfg.resume:
        resume_from = latest_checkpoint(ckpt_dir)
        if resume_from is None:
            raise ValueError(f"--resume given but {str(ckpt_dir)!r} holds no checkpoint ({CHECKPOINT_PREFIX}_<N>_steps.zip)")
    out.mkdir(parents=True, exist_ok=True)

    torch.set_num_threads(cfg.torch_threads)
    set_random_seed(cfg.seed)
    env = make_env(cfg)
    cls = getattr(sb3, cfg.algo.upper())
    off_policy = cfg.algo in OFF_POLICY
    kwargs = algo_kwargs(cfg)
    if resume_from is not None:
        model = cls.load(resume_from[0], env=env, device="cpu")
        if off_policy and resume_from[1] is not None:
            model.load_replay_buffer(resume_from[1])
        model.set_random_seed(cfg.seed + model.num_timesteps)  # a fresh but reproducible stream
        start_steps = model.num_timesteps
    else:
        model = cls("MlpPolicy", env, seed=cfg.seed, device="cpu", verbose=cfg.verbose, **kwargs)
        start_steps = 0
    formats = logger_formats()
    model.set_logger(configure(str(out), formats))

    metrics = _safety_callback_class()(out / "training_metrics.csv")
    checkpoint = CheckpointCallback(
        save_freq=max(cfg.checkpoint_freq // cfg.n_envs, 1),
        save_path=str(ckpt_dir),
        name_prefix=CHECKPOINT_PREFIX,
        save_replay_buffer=off_policy,
    )
    progress = cfg.progress_bar and _installed("tqdm", "rich")
    t0 = time.perf_counter()
    model.learn(
        total_timesteps=cfg.timesteps,
        callback=CallbackList([metrics, checkpoint]),
        reset_num_timesteps=resume_from is None,
        progress_bar=progress,
    )
    elapsed = time.perf_counter() - t0
    trained = model.num_timesteps - start_steps
    model.save(out / "model.zip")
    _save_checkpoint(model, ckpt_dir, off_policy)
    env.close()

    summary = {
        "num_timesteps": int(model.num_timesteps),
        "trained_timesteps": int(trained),
        "train_seconds": round(elapsed, 3),
        "steps_per_second": round(trained / elapsed, 1) if elapsed > 0 else None,
        "episodes": metrics.episodes,
        "cumulative_cost": metrics.cumulative_cost,
        "cumulative_violations": metrics.cumulative_violations,
        "cumulative_interventions": metrics.cumulative_interventions,
        "model": str(out / "model.zip"),
        "metrics_csv": str(out / "training_metrics.csv"),
    }
    config = {
        "settings": dataclasses.asdict(cfg),
        "algo_class": cls.__name__,
        "algo_kwargs": kwargs,
        "monitor_info_keywords": list(monitor_keywords(cfg.filter)),
        "logger_formats": formats,
        "progress_bar": progress,
        "resumed_from": None if resume_from is None else str(resume_from[0]),
        "replay_buffer_loaded": None if resume_from is None or resume_from[1] is None else str(resume_from[1]),
        "seed": cfg.seed,
        "env_seeds": [cfg.seed + i for i in range(cfg.n_envs)],
        "versions": package_versions(),
        "command": sys.argv,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "summary": summary,
    }
    cfg_path = out / "config.json"
    if resume_from is not None and cfg_path.is_file():  # keep the history of a resumed run
        try:
            prev = json.loads(cfg_path.read_text())
            config["previous_runs"] = prev.pop("previous_runs", []) + [prev]
        except ValueError:
            pass
    cfg_path.write_text(json.dumps(config, indent=2, default=str) + "\n")
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    cfg = parse_args(argv)
    try:
        summary = train(cfg)
    except ValueError as exc:
        print(f"train.py: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

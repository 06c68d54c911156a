"""One training run: the envs, the model, the callbacks, the outputs and the summary."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import importlib.util
import json
import platform
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .config import OFF_POLICY, TrainConfig, net_arch_layers

__all__ = [
    "CHECKPOINT_PREFIX",
    "FINAL_EPISODES",
    "check_env_and_filter",
    "make_env",
    "monitor_keywords",
    "latest_checkpoint",
    "algo_kwargs",
    "package_versions",
    "logger_formats",
    "progress_bar_available",
    "train",
    "format_summary",
]

CHECKPOINT_PREFIX = "model"
#: the summary's "final" mean return and cost are over the last this many episodes
FINAL_EPISODES = 10


# -- environments -------------------------------------------------------------------------------
def monitor_keywords(filter_name: str) -> tuple[str, ...]:
    """Monitor's ``info_keywords``: the episode totals each env's last ``info`` carries.

    ``total_cost`` (steps with a violation) and ``total_violations`` (violating inner steps)
    always; ``total_interventions`` (operator → controller switches) behind a filter, as
    unfiltered envs' info has no such key.
    """
    keys: tuple[str, ...] = ("total_cost", "total_violations")
    return keys if filter_name == "none" else keys + ("total_interventions",)


def check_env_and_filter(cfg: TrainConfig) -> None:
    """Make (and close) one env of ``cfg.env`` behind ``cfg.filter``: fail early, before torch is imported.

    Raises:
        ValueError: an unknown env id or filter (the message lists the registered ones), a bad
            spec or ``--filter-kwargs``, or an env the filter refuses (an unknown keyword, a value
            out of range, an env outside its envelope); the message names the filter once.
    """
    import gymnasium as gym

    if cfg.env not in gym.registry:
        raise ValueError(f"--env {cfg.env!r} is not a registered Gymnasium id; safeshare ids: "
                         f"{sorted(k for k in gym.registry if k.startswith('safeshare/'))}")
    name, kwargs = cfg.filter_spec()
    try:
        gym.make(cfg.env, safety_filter=name, filter_kwargs=kwargs).close()
    except (TypeError, ValueError) as exc:
        if name is None:
            raise
        from ..filters.spec import creator_error

        cause = creator_error(exc)  # the filter's own message, not gym.make's copy with the kwargs again
        raise ValueError(f"--filter {cfg.filter!r} on {cfg.env}"
                         + (f" (filter_kwargs {kwargs})" if kwargs else "") + f": {cause}") from None


def make_env(cfg: TrainConfig, n_envs: int | None = None, seed: int | None = None) -> Any:
    """The vectorised, monitored training env (DummyVecEnv of ``n_envs``, env ``i`` seeded ``seed + i``).

    With ``cfg.batched`` one batched SafeShare vector env behind SB3's ``VecEnv`` with a
    ``VecMonitor``; otherwise ``Monitor``-wrapped envs in a ``DummyVecEnv``. Both record the
    :func:`monitor_keywords` in each finished episode's ``info["episode"]``.

    Raises:
        ValueError: an unknown env id or filter (the message lists the registered ones).
    """
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    check_env_and_filter(cfg)
    safety_filter, filter_kwargs = cfg.filter_spec()
    env_id = cfg.env
    if cfg.batched:
        from stable_baselines3.common.vec_env import VecMonitor

        from ..vector import make_sb3_vec_env

        venv = make_sb3_vec_env(
            env_id,
            cfg.n_envs if n_envs is None else n_envs,
            seed=cfg.seed if seed is None else seed,
            safety_filter=safety_filter,
            filter_kwargs=filter_kwargs,
        )
        return VecMonitor(venv, info_keywords=monitor_keywords(cfg.filter_name))

    def _make(**kwargs: Any) -> gym.Env:
        # a callable, not the id: make_vec_env would add render_mode="rgb_array", which the
        # SafeShare envs (no render modes) reject
        return gym.make(env_id, **kwargs)

    return make_vec_env(
        _make,
        n_envs=cfg.n_envs if n_envs is None else n_envs,
        seed=cfg.seed if seed is None else seed,
        env_kwargs={"safety_filter": safety_filter, "filter_kwargs": filter_kwargs},
        monitor_kwargs={"info_keywords": monitor_keywords(cfg.filter_name)},
        vec_env_cls=DummyVecEnv,
    )


# -- checkpoints --------------------------------------------------------------------------------
_CKPT_RE = re.compile(rf"^{CHECKPOINT_PREFIX}_(\d+)_steps\.zip$")


def latest_checkpoint(ckpt_dir: Path) -> tuple[Path, Path | None] | None:
    """``(model zip, replay buffer pkl or None)`` of the checkpoint with the most steps, or None."""
    ckpt_dir = Path(ckpt_dir)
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


# -- settings, versions, optional packages -----------------------------------------------------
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
    layers = net_arch_layers(cfg.net_arch)
    if layers is not None:
        kw["policy_kwargs"] = {"net_arch": layers}
    return kw


def package_versions() -> dict[str, str]:
    """Versions of the packages a run depends on (``"missing"`` if not installed)."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("safeshare", "stable_baselines3", "gymnasium", "torch", "numpy", "scipy", "matplotlib",
                "tensorboard", "tqdm", "rich"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def _installed(*names: str) -> bool:
    return all(importlib.util.find_spec(n) is not None for n in names)


def logger_formats() -> list[str]:
    """SB3 logger outputs: stdout and csv, plus tensorboard if the package is installed."""
    return ["stdout", "csv"] + (["tensorboard"] if _installed("tensorboard") else [])


def progress_bar_available() -> tuple[bool, str | None]:
    """Whether SB3's progress bar can be shown, and if not the one-line reason to print.

    SB3's bar is ``tqdm.rich``: it needs both ``tqdm`` and ``rich`` (dependencies of this
    package, so missing only in an environment set up by hand).
    """
    missing = [n for n in ("tqdm", "rich") if not _installed(n)]
    if not missing:
        return True, None
    return False, (f"train.py: no progress bar: SB3's bar needs {' and '.join(missing)} "
                   f"(pip install {' '.join(missing)}, or pip install -e . which depends on them); "
                   "--no-progress-bar hides this note")


# -- the run ------------------------------------------------------------------------------------
def _final_means(metrics_csv: Path, last: int) -> tuple[int, float | None, float | None, float | None]:
    """(episodes in the CSV, mean return, cost and interventions over its last ``last`` episodes)."""
    from .curves import read_training_metrics

    data = read_training_metrics(metrics_csv)
    n = len(data["ep_return"])
    if n == 0:
        return 0, None, None, None
    tail = slice(max(n - last, 0), n)
    return (n, float(np.mean(data["ep_return"][tail])), float(np.mean(data["ep_cost"][tail])),
            float(np.mean(data["ep_interventions"][tail])))


def train(config: TrainConfig | None = None, /, **settings: Any) -> dict[str, Any]:
    """Train an SB3 operator as configured and write the run directory; return its summary.

    ``train(TrainConfig(...))``, ``train(env="safeshare/Box-v0", filter="cbf", timesteps=2048)``
    or both (the keywords replace the config's fields). Writes into ``out``: ``model.zip``,
    ``config.json`` (every setting, hyperparameters, versions, the seed, the summary),
    ``training_metrics.csv`` (one row per finished episode, :data:`~.callbacks.METRIC_COLUMNS`),
    ``training_curves.png`` (return, cost and interventions against timesteps), SB3's
    ``progress.csv`` (and TensorBoard events if installed) and ``checkpoints/``.

    Args:
        config: the settings (default :class:`TrainConfig`'s defaults).
        **settings: fields of :class:`TrainConfig` to override.

    Returns:
        ``num_timesteps`` (the model's total), ``trained_timesteps`` (this call's),
        ``train_seconds`` (``learn``), ``wall_seconds`` (the whole call), ``steps_per_second``,
        ``episodes`` (finished, over all runs in ``out``), ``final_mean_return``,
        ``final_mean_cost`` and ``final_mean_interventions`` (over the last
        :data:`FINAL_EPISODES` episodes, None without one), the training totals
        ``cumulative_cost``, ``cumulative_violations``, ``cumulative_interventions``, and the
        paths ``out``, ``model``, ``metrics_csv``, ``training_curves``, ``config``.

    Raises:
        TypeError: an unknown setting, or one of the wrong type.
        ValueError: a bad value, an unknown env id or filter, or ``resume`` without a checkpoint.
    """
    if config is not None and not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig or None, got {type(config).__name__}")
    cfg = TrainConfig.from_settings(config, **settings)
    t_wall = time.perf_counter()
    out = Path(cfg.out)
    ckpt_dir = out / "checkpoints"
    resume_from = None
    if cfg.resume:
        resume_from = latest_checkpoint(ckpt_dir)
        if resume_from is None:
            raise ValueError(f"--resume given but {str(ckpt_dir)!r} holds no checkpoint "
                             f"({CHECKPOINT_PREFIX}_<N>_steps.zip)")
    check_env_and_filter(cfg)  # before importing torch: bad input fails in a second

    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed

    from .callbacks import SafetyMetricsCallback
    from .curves import plot_training_curves

    torch.set_num_threads(cfg.torch_threads)
    set_random_seed(cfg.seed)
    env = make_env(cfg)
    if cfg.normalize_reward:  # Monitor sits inside: the metrics and the summary keep the raw returns
        from stable_baselines3.common.vec_env import VecNormalize

        env = VecNormalize(env, norm_obs=False, norm_reward=True, gamma=0.99)  # SB3 default gamma
    out.mkdir(parents=True, exist_ok=True)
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

    metrics_csv = out / "training_metrics.csv"
    metrics = SafetyMetricsCallback(metrics_csv)
    checkpoint = CheckpointCallback(
        save_freq=max(cfg.checkpoint_freq // cfg.n_envs, 1),
        save_path=str(ckpt_dir),
        name_prefix=CHECKPOINT_PREFIX,
        save_replay_buffer=off_policy,
    )
    progress = False
    if cfg.progress_bar:
        progress, why_not = progress_bar_available()
        if why_not:
            print(why_not, file=sys.stderr)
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

    curves = plot_training_curves(
        metrics_csv, out / "training_curves.png",
        title=f"{cls.__name__} on {cfg.env}, filter: {cfg.filter}, seed {cfg.seed}",
        filtered=cfg.filter_name != "none",
    )
    episodes, final_return, final_cost, final_iv = _final_means(metrics_csv, FINAL_EPISODES)
    cfg_path = out / "config.json"
    summary: dict[str, Any] = {
        "num_timesteps": int(model.num_timesteps),
        "trained_timesteps": int(trained),
        "train_seconds": round(elapsed, 3),
        "wall_seconds": round(time.perf_counter() - t_wall, 3),
        "steps_per_second": round(trained / elapsed, 1) if elapsed > 0 else None,
        "episodes": episodes,
        "final_episodes": min(episodes, FINAL_EPISODES),
        "final_mean_return": final_return,
        "final_mean_cost": final_cost,
        "final_mean_interventions": final_iv,
        "cumulative_cost": metrics.cumulative_cost,
        "cumulative_violations": metrics.cumulative_violations,
        "cumulative_interventions": metrics.cumulative_interventions,
        "out": str(out),
        "model": str(out / "model.zip"),
        "metrics_csv": str(metrics_csv),
        "training_curves": str(curves),
        "config": str(cfg_path),
    }
    config_doc = {
        "settings": dataclasses.asdict(cfg),
        "algo_class": cls.__name__,
        "algo_kwargs": kwargs,
        "filter_name": cfg.filter_name,
        "filter_kwargs": cfg.filter_spec()[1] or {},
        "monitor_info_keywords": list(monitor_keywords(cfg.filter_name)),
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
    if resume_from is not None and cfg_path.is_file():  # keep the history of a resumed run
        try:
            prev = json.loads(cfg_path.read_text())
            config_doc["previous_runs"] = prev.pop("previous_runs", []) + [prev]
        except ValueError:
            pass
    cfg_path.write_text(json.dumps(config_doc, indent=2, default=str) + "\n")
    return summary


def _num(x: float | None, fmt: str = ".1f") -> str:
    return "n/a" if x is None else format(x, fmt)


def format_summary(summary: dict[str, Any], cfg: TrainConfig | None = None) -> str:
    """The few lines printed at the end of training (from :func:`train`'s summary)."""
    what = "" if cfg is None else f" of {cfg.algo.upper()} on {cfg.env} (filter: {cfg.filter})"
    lines = [
        f"trained {summary['trained_timesteps']:,} steps{what}, {summary['num_timesteps']:,} in total: "
        f"{summary['train_seconds']:.1f} s training, {summary['wall_seconds']:.1f} s wall, "
        f"{_num(summary['steps_per_second'], ',.0f')} steps/s",
    ]
    k = summary["final_episodes"]
    if k:
        lines.append(
            f"last {k} of {summary['episodes']} episodes: mean return {_num(summary['final_mean_return'])}, "
            f"mean cost {_num(summary['final_mean_cost'], '.2f')} (steps with a violation), "
            f"mean interventions {_num(summary['final_mean_interventions'])}"
        )
    else:
        lines.append("no episode finished yet (train for more steps than one episode)")
    lines.append(
        f"while training: cost {summary['cumulative_cost']:.0f} steps, {summary['cumulative_violations']} violating "
        f"inner steps, {summary['cumulative_interventions']} interventions"
    )
    lines.append(f"wrote {summary['out']}/: model.zip, config.json, training_metrics.csv, training_curves.png, "
                 "progress.csv, checkpoints/")
    return "\n".join(lines)

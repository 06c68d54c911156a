"""Training SB3 operators on SafeShare envs, unfiltered or behind a safety filter.

``train.py`` is a thin script over this package: :func:`train` runs one training run from a
:class:`TrainConfig` (or keyword settings) and writes the run directory (``model.zip``,
``config.json``, ``training_metrics.csv``, ``training_curves.png``, SB3's ``progress.csv``,
``checkpoints/``); :func:`main` is the command line. ``--filter`` accepts ``none`` and every
filter in :data:`safeshare_env.filters.FILTERS` (:func:`filter_choices`).

    from safeshare_env.training import train
    summary = train(env="safeshare/Box-v0", filter="cbf", timesteps=4096, out="runs/ppo_cbf")

Importing the package does not import torch or stable-baselines3; :func:`train` does.
"""

from __future__ import annotations

from typing import Any

from .cli import main
from .config import ALGOS, OFF_POLICY, TrainConfig, build_parser, filter_choices, parse_args
from .curves import CURVE_COLUMNS, plot_training_curves, read_training_metrics
from .run import (
    CHECKPOINT_PREFIX,
    FINAL_EPISODES,
    algo_kwargs,
    format_summary,
    latest_checkpoint,
    logger_formats,
    make_env,
    monitor_keywords,
    package_versions,
    progress_bar_available,
    train,
)

__all__ = [
    "ALGOS",
    "CHECKPOINT_PREFIX",
    "CURVE_COLUMNS",
    "FINAL_EPISODES",
    "METRIC_COLUMNS",
    "OFF_POLICY",
    "SafetyMetricsCallback",
    "TrainConfig",
    "algo_kwargs",
    "build_parser",
    "filter_choices",
    "format_summary",
    "latest_checkpoint",
    "logger_formats",
    "main",
    "make_env",
    "monitor_keywords",
    "package_versions",
    "parse_args",
    "plot_training_curves",
    "progress_bar_available",
    "read_training_metrics",
    "train",
]


def __getattr__(name: str) -> Any:
    # the callback subclasses SB3's BaseCallback: imported on first use, not with the package
    if name in ("SafetyMetricsCallback", "METRIC_COLUMNS"):
        from . import callbacks

        return getattr(callbacks, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

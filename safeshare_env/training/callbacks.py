"""The SB3 callback that records safety while training (one CSV row per finished episode)."""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["METRIC_COLUMNS", "SafetyMetricsCallback"]

#: the columns of ``training_metrics.csv`` (what ``training_curves.png`` is drawn from)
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


class SafetyMetricsCallback(BaseCallback):
    """Records safety during training and writes one CSV row per finished episode.

    Per step it adds every env's ``info["cost"]`` (1 if the plant left ``P_a`` during the step)
    and ``inner_violations`` to running totals; at each episode end (Monitor's ``info["episode"]``,
    which carries the ``info_keywords`` ``total_cost``, ``total_violations`` and, filtered,
    ``total_interventions``) it appends the episode's return, length, cost, violations and
    interventions with the totals to ``csv_path`` (columns :data:`METRIC_COLUMNS`) and records
    ``safety/cumulative_cost``, ``safety/interventions`` (the mean over the episodes ending at this
    step) and ``rollout/ep_return`` in the SB3 logger. On resume the totals continue from the CSV's
    last row.

    Args:
        csv_path: where the rows go (appended to if it already holds rows).
        verbose: SB3 callback verbosity.
    """

    def __init__(self, csv_path: str | Path, verbose: int = 0) -> None:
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

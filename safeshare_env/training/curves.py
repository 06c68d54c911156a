"""``training_curves.png``: episode return, cost and interventions against timesteps."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["CURVE_COLUMNS", "read_training_metrics", "plot_training_curves"]

#: the columns of ``training_metrics.csv`` the figure needs
CURVE_COLUMNS = ("timesteps", "ep_return", "ep_cost", "ep_interventions")

_PANELS = (
    ("ep_return", "episode return"),
    ("ep_cost", "episode cost\n(steps with a violation)"),
    ("ep_interventions", "interventions per episode\n(operator → controller)"),
)


def read_training_metrics(csv_path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a ``training_metrics.csv`` as float arrays (one entry per finished episode).

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file lacks one of :data:`CURVE_COLUMNS` (the message names the missing ones).
    """
    path = Path(csv_path)
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        header = list(reader.fieldnames or [])
        missing = [c for c in CURVE_COLUMNS if c not in header]
        if missing:
            raise ValueError(f"{str(path)!r} lacks the column(s) {missing}; expected at least {list(CURVE_COLUMNS)}, "
                             f"got {header}")
        rows = list(reader)
    return {c: np.array([float(r[c]) for r in rows], dtype=float) for c in header}


def _running_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` values at each index (fewer at the start)."""
    c = np.cumsum(np.insert(x, 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def plot_training_curves(
    csv_path: str | Path,
    png_path: str | Path,
    title: str = "",
    window: int | None = None,
    filtered: bool = True,
) -> Path:
    """Draw ``training_curves.png`` from a ``training_metrics.csv``; return the PNG's path.

    Three panels sharing the timestep axis: the episode return, the episode cost (steps of the
    episode in which the plant left ``P_a``) and the filter's interventions (operator →
    controller switches) in the episode. Each shows every episode as a dot at the timestep it
    ended and the running mean over the last ``window`` episodes as a line; the legend sits
    above the panels, outside the data. A run without a finished episode gets empty panels that
    say so.

    Args:
        csv_path: the metrics file written by :class:`~safeshare_env.training.SafetyMetricsCallback`.
        png_path: where the figure goes.
        title: the figure's title (e.g. env, algorithm and filter).
        window: episodes in the running mean; default ``max(1, min(20, episodes // 5))``.
        filtered: False for an unfiltered run (its interventions panel says there is no filter).

    Raises:
        ValueError: a ``window`` below 1, or a CSV without the needed columns.
    """
    from matplotlib.figure import Figure  # no pyplot: no global backend state

    if window is not None and (isinstance(window, bool) or not isinstance(window, int) or window < 1):
        raise ValueError(f"window must be an int >= 1 or None, got {window!r}")
    data = read_training_metrics(csv_path)
    steps = data["timesteps"]
    n = len(steps)
    w = window if window is not None else max(1, min(20, n // 5))

    fig = Figure(figsize=(8.0, 7.5))
    axes: Sequence = fig.subplots(3, 1, sharex=True)
    handles = []
    for ax, (col, label) in zip(axes, _PANELS):
        y = data[col]
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if n == 0:
            ax.text(0.5, 0.5, "no finished episode yet", transform=ax.transAxes, ha="center", va="center",
                    color="0.4")
            continue
        dots = ax.plot(steps, y, "o", ms=3.5, alpha=0.5, color="C0", label="one episode")[0]
        handles = [dots]
        if w > 1:
            handles.append(ax.plot(steps, _running_mean(y, w), "-", lw=2, color="C3",
                                   label=f"mean of the last {w} episodes")[0])
        if col == "ep_interventions" and not filtered:
            ax.text(0.5, 0.5, "unfiltered: no filter, no interventions", transform=ax.transAxes, ha="center",
                    va="center", color="0.4")
        if col != "ep_return":  # counts: from 0, and room above an all-zero panel
            top = max(1.0, float(np.max(y)))
            ax.set_ylim(-0.04 * top, 1.08 * top)
    axes[-1].set_xlabel("timesteps")
    axes[-1].ticklabel_format(axis="x", style="plain")
    if title:
        fig.suptitle(title)
    if handles:
        fig.legend(handles=handles, loc="upper center", ncol=len(handles), frameon=False,
                   bbox_to_anchor=(0.5, 0.955 if title else 1.0))
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.945 if title else 0.965))
    out = Path(png_path)
    fig.savefig(out, dpi=100)
    return out

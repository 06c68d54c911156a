"""What a red-team attacker does: its traced episodes (a replay of the evaluation's) measured
against the walls of ``P_a`` (how hard it pushes, in which direction relative to the nearest
wall, how close it gets, whether it rams the wall or oscillates), for :mod:`.redteam`'s attacker
and baseline summaries.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .episodes import Episode
from .metrics import EpisodeResult

__all__ = ["FULL_STICK", "NEAR_WALL", "behaviour", "nearest_wall", "wall_name"]

#: a stick with ``||a||_inf`` at least this is at full stick
FULL_STICK = 0.99
#: "near a wall": the nearest wall closer than this
NEAR_WALL = 0.1


# -- the walls and the replay ------------------------------------------------------------------------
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


def behaviour(episodes: Sequence[Episode], set_: Any, dt: float,
              records: Sequence[EpisodeResult] = ()) -> dict[str, Any]:
    """Describe an operator's play from its traced ``episodes`` (:func:`~.episodes.run_episode`
    with ``trace=True``: the stick of every step, ``p`` and ``p'`` at every step's end) in the set
    ``set_`` (operator period ``dt``).

    Returns the behaviour fields of :data:`.redteam.ATTACKER_DEFINITIONS` (``worst_margin``,
    ``interventions_per_min``, ``mean_stick`` ...) and ``replay_matches_records`` (the replayed
    positions equal those of ``records``, the benchmark's episodes, bit for bit; None if none given).
    """
    by_seed = {r.seed: r for r in records}
    matches: list[bool] = []
    sticks, cosines, dists, near, corner, rows_hit, approach, changes = [], [], [], [], [], [], [], []
    reversals = 0
    steps = 0
    worst = math.inf
    iv_per_min = []
    for ep in episodes:
        tr = ep.trace
        n = len(tr.positions[0])
        prev_a: NDArray | None = None
        prev_sign = 0
        for k, action in enumerate(tr.actions):
            p = tr.positions[k]
            a = np.clip(np.asarray(action, dtype=np.float64).reshape(n), -1.0, 1.0)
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
            q, v = tr.positions[k + 1], tr.velocities[k]
            row, dist, s, n_near = nearest_wall(set_, q)
            dists.append(dist)
            near.append(dist < NEAR_WALL)
            corner.append(n_near >= 2)
            rows_hit.append(row)
            if dist < NEAR_WALL:
                approach.append(float(v @ s))
        worst = min(worst, ep.min_margin)
        steps += ep.steps
        iv_per_min.append(float(ep.interventions) / (ep.steps * dt / 60.0))
        if ep.seed in by_seed:
            ref = by_seed[ep.seed].positions
            pos = np.array(tr.positions)
            matches.append(ref.shape == pos.shape and bool(np.array_equal(ref, pos)))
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

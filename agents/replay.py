"""A recorded person as an operator: ``minari:<dataset id>`` replays a drive's stick, step by step.

``reset(seed=s)`` picks the episode recorded with reset seed ``s`` (the runner resets the env
with the same seed, so the replay starts from the recorded start, goal and noise); ``predict``
then returns its actions in order, whatever the observation: what each filter does to this
person's drive. Past the recorded episode's end (a replay run longer than the drive) the stick
is centred (zeros). Unfiltered, under the filter it was recorded with, the drive is reproduced
exactly (the env is deterministic given the seed and the actions).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .drives import Drive, load_drive

__all__ = ["PREFIX", "ReplayOperator", "is_replay_spec"]

#: the operator spec's prefix: ``minari:safeshare/Box/drive1-v0``
PREFIX = "minari:"
_DRIVES: dict[str, Drive] = {}  # per process: a drive read once however many operators replay it


def is_replay_spec(spec: Any) -> bool:
    """Whether ``spec`` names a recorded drive (``minari:<dataset id>``)."""
    return isinstance(spec, str) and spec.startswith(PREFIX)


def cached_drive(dataset_id: str) -> Drive:
    """:func:`~agents.drives.load_drive`, once per process."""
    if dataset_id not in _DRIVES:
        _DRIVES[dataset_id] = load_drive(dataset_id)
    return _DRIVES[dataset_id]


class ReplayOperator:
    """Replays the drive ``dataset_id`` on ``env``.

    Args:
        env: the env it drives; its spec's id must be the drive's env.
        dataset_id: the Minari id (without the ``minari:`` prefix).
        seed: the episode to start on (its reset seed; default the first recorded episode).

    Raises:
        ValueError: no such dataset, a drive of another env, or a seed not recorded.
    """

    name = "replay"

    def __init__(self, env: Any, dataset_id: str, seed: int | None = None) -> None:
        self.drive = cached_drive(dataset_id)
        spec = getattr(env, "spec", None)
        env_id = spec.id if spec is not None else None
        if env_id != self.drive.env_id:
            raise ValueError(f"drive {dataset_id!r} was recorded on {self.drive.env_id}; it cannot replay on {env_id}")
        self.n = int(env.unwrapped.n)
        self._episode = 0
        self._k = 0
        if seed is not None and seed in self.drive.seeds:
            self._episode = self.drive.episode_of_seed(seed)

    def reset(self, seed: int | None = None) -> None:
        """Start the episode recorded with reset seed ``seed`` (None: the same one again).

        Raises:
            ValueError: no episode of that seed.
        """
        if seed is not None:
            self._episode = self.drive.episode_of_seed(int(seed))
        self._k = 0

    def predict(self, observation: NDArray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """The recorded action of this step (zeros past the episode's end)."""
        acts = self.drive.actions[self._episode]
        a = acts[self._k] if self._k < len(acts) else np.zeros(self.n, dtype=np.float32)
        self._k += 1
        return np.array(a, dtype=np.float32), state

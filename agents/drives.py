"""A person's drives as Minari datasets: written by ``play.py --record NAME``, read back by the
replay operator (``minari:<dataset id>``, :mod:`agents.replay`).

A drive of ``safeshare/<Env>-v0`` named ``NAME`` is the dataset ``safeshare/<Env>/<NAME>-v0``, in
Minari's data path (``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``). Each episode holds
the observations, the actions (the stick in ``[-1, 1]^2``; ``u_h = input_scale * action``), the
rewards, terminations and truncations, and the infos of :data:`INFO_KEYS` (``u_h``, ``u_s``,
``authority``, ``region``, the margins, ``cost`` ...); its seed is the one the env was reset with.
The dataset's metadata holds, under ``"safeshare"``, the env id, the filter specs (the first
and every one cycled to), the device, the first seed and the date.

minari is optional (``pip install -e ".[play]"``) and imported only here, inside functions.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["INFO_KEYS", "Drive", "DriveRecorder", "drive_dataset_id", "load_drive", "import_minari"]

#: the step infos a drive keeps (fixed keys, types and shapes, as Minari needs them at every step)
INFO_KEYS: tuple[str, ...] = (
    "t", "u_h", "u_s", "authority", "region", "constraint_margin", "min_inner_margin", "cost",
    "inner_violations", "intervened", "filter_index",
)
_NAME = re.compile(r"^[A-Za-z0-9_]+$")


def import_minari() -> Any:
    """minari, or ImportError saying how to install it."""
    try:
        import minari
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError('recording and replaying drives need minari: pip install -e ".[play]"') from exc
    return minari


def drive_dataset_id(env_id: str, name: str) -> str:
    """``safeshare/<Env>/<name>-v0`` for ``env_id = safeshare/<Env>-v0``.

    >>> drive_dataset_id("safeshare/Box-v0", "drive1")
    'safeshare/Box/drive1-v0'

    Raises:
        ValueError: ``env_id`` is not ``safeshare/<Env>-v<k>``, or ``name`` has characters
            other than letters, digits and ``_`` (Minari's ids use ``/`` and ``-`` as separators).
    """
    m = re.fullmatch(r"safeshare/([A-Za-z0-9_]+)-v\d+", str(env_id))
    if m is None:
        raise ValueError(f"env_id must be a base id safeshare/<Env>-v<k> (e.g. safeshare/Box-v0), got {env_id!r}")
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"a drive's name takes letters, digits and '_' only (e.g. drive1), got {name!r}")
    return f"safeshare/{m.group(1)}/{name}-v0"


def _step_infos(info: dict[str, Any], n: int, t: float, filter_index: int) -> dict[str, Any]:
    """The :data:`INFO_KEYS` of a step's (or, with defaults, a reset's) ``info``."""
    zero = np.zeros(n)
    margin = float(info.get("constraint_margin", 0.0))
    return {
        "t": np.float64(t),
        "u_h": np.asarray(info.get("u_h", zero), dtype=np.float64).reshape(n),
        "u_s": np.asarray(info.get("u_s", zero), dtype=np.float64).reshape(n),
        "authority": np.int64(info.get("authority", -1)),
        "region": np.int64(info.get("region", 0)),
        "constraint_margin": np.float64(margin),
        "min_inner_margin": np.float64(info.get("min_inner_margin", margin)),
        "cost": np.float64(info.get("cost", 0.0)),
        "inner_violations": np.int64(info.get("inner_violations", 0)),
        "intervened": np.bool_(info.get("intervened", False)),
        "filter_index": np.int64(filter_index),
    }


class DriveRecorder:
    """Records every episode stepped through :attr:`env` into one Minari dataset.

    Args:
        env: the env the person drives (a ``gym.make`` of a SafeShare base id: its spec names it).
        name: the drive's name (the dataset is :func:`drive_dataset_id`).
        filter_index: a callable giving the index of the filter now in use in
            ``metadata["filters"]`` (recorded per step: filters may be cycled live).

    Attributes:
        env: the env to step (Minari's ``DataCollector`` around the given env).
        dataset_id: the dataset it writes.

    Raises:
        ValueError: a bad name, an env without a SafeShare base spec, or a dataset of that id
            that exists already (Minari's path is printed; delete it or choose another name).
    """

    def __init__(self, env: Any, name: str, filter_index: Any) -> None:
        minari = import_minari()
        from minari.data_collector.callbacks import StepDataCallback

        if env.spec is None:
            raise ValueError("the env has no spec: build it with gym.make('safeshare/<Env>-v0', ...)")
        self.dataset_id = drive_dataset_id(env.spec.id, name)
        if self.dataset_id in minari.list_local_datasets():
            raise ValueError(f"dataset {self.dataset_id!r} exists already in Minari's path; choose another --record name "
                             f"or delete it (minari.delete_dataset({self.dataset_id!r}))")
        base = env.unwrapped
        n = int(base.n)

        class _Infos(StepDataCallback):  # the fixed infos of INFO_KEYS, at reset and at every step
            def __call__(self, env: Any, obs: Any, info: dict[str, Any], action: Any = None, **kwargs: Any) -> Any:
                data = super().__call__(env, obs=obs, info=info, action=action, **kwargs)
                data["info"] = _step_infos(info if action is not None else {}, n, float(base.t), int(filter_index()))
                if action is None:
                    data["info"]["constraint_margin"] = np.float64(info.get("constraint_margin", 0.0))
                    data["info"]["min_inner_margin"] = data["info"]["constraint_margin"]
                return data

        self.env = minari.DataCollector(env, step_data_callback=_Infos, record_infos=True)

    def finish(self, metadata: dict[str, Any], description: str = "") -> Any:
        """Write the dataset (every episode so far; an episode cut short is marked truncated)
        with ``metadata`` under ``"safeshare"``; returns the :class:`minari.MinariDataset`."""
        import warnings

        with warnings.catch_warnings():  # minari asks for an author, an e-mail and a code link: a person's drive has none
            warnings.filterwarnings("ignore", category=UserWarning, module="minari")
            ds = self.env.create_dataset(
                dataset_id=self.dataset_id, algorithm_name="person at the stick (play.py)",
                eval_env=metadata.get("env_id"),
                description=description or f"A person's drive of {metadata.get('env_id')} recorded by play.py",
            )
        meta = dict(metadata)
        meta.setdefault("date", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        ds.storage.update_metadata({"safeshare": meta})
        return ds


@dataclass
class Drive:
    """A recorded drive, read back (:func:`load_drive`).

    Attributes:
        dataset_id: the Minari id.
        env_id: the env it was driven on.
        seeds: each episode's reset seed, in order.
        actions: each episode's actions, ``(T_k, n)`` float32.
        metadata: the ``"safeshare"`` metadata (env id, filters, device, seed, date).
        infos: each episode's infos (:data:`INFO_KEYS`; one entry more than actions: the reset's).
        observations: each episode's observations, ``(T_k + 1, obs_dim)`` float32 (the reset's
            first: step ``k``'s action was taken at observation ``k``).
    """

    dataset_id: str
    env_id: str
    seeds: list[int]
    actions: list[NDArray[np.float32]]
    metadata: dict[str, Any] = field(default_factory=dict)
    infos: list[dict[str, NDArray]] = field(default_factory=list)
    observations: list[NDArray[np.float32]] = field(default_factory=list)

    def episode_of_seed(self, seed: int) -> int:
        """The episode recorded with reset seed ``seed``.

        Raises:
            ValueError: no episode has that seed (the message lists the recorded ones).
        """
        if seed not in self.seeds:
            raise ValueError(f"drive {self.dataset_id!r} has no episode of seed {seed}; its seeds are {self.seeds} "
                             "(evaluate.py replays them when --seed and --episodes are not given)")
        return self.seeds.index(seed)


def load_drive(dataset_id: str) -> Drive:
    """Read the drive ``dataset_id`` from Minari's data path.

    Raises:
        ValueError: the dataset does not exist there, or it is not a SafeShare drive (no
            ``"safeshare"`` metadata or an episode without its seed).
    """
    minari = import_minari()
    if not isinstance(dataset_id, str) or dataset_id not in minari.list_local_datasets():
        raise ValueError(f"no Minari dataset {dataset_id!r} in Minari's data path (MINARI_DATASETS_PATH or "
                         "~/.minari/datasets); record one with play.py --record NAME")
    ds = minari.load_dataset(dataset_id)
    meta = ds.storage.metadata.get("safeshare")
    if not isinstance(meta, dict) or "env_id" not in meta:
        raise ValueError(f"dataset {dataset_id!r} is not a SafeShare drive (no 'safeshare' metadata with an env_id)")
    idx = list(ds.episode_indices)
    seeds = [m.get("seed") for m in ds.storage.get_episode_metadata(idx)]
    if any(s is None for s in seeds):
        raise ValueError(f"dataset {dataset_id!r} has an episode without its reset seed; a replay needs every seed")
    episodes = list(ds.iterate_episodes(idx))
    return Drive(
        dataset_id=dataset_id, env_id=str(meta["env_id"]), seeds=[int(s) for s in seeds],
        actions=[np.asarray(e.actions, dtype=np.float32) for e in episodes], metadata=meta,
        infos=[dict(e.infos) for e in episodes],
        observations=[np.asarray(e.observations, dtype=np.float32) for e in episodes],
    )

"""A learned copy of a recorded person: ``bc:<dataset id>`` is behaviour cloning of a drive.

A small torch MLP maps the observation to the stick (``[-1, 1]^n``; ``u_h = input_scale *
action``), fitted by least squares on every (observation, action) pair of the drive
(:mod:`agents.drives`): observation ``k`` of an episode with the action taken there. The inputs
are standardised with the drive's mean and spread; the output is clipped to ``[-1, 1]``.

The fit is done once and is deterministic given :attr:`CloneConfig.seed` (full-batch Adam from
an initialisation drawn under that seed, in float64, on one thread; about a second for a drive
of a hundred steps). The fitted weights are cached on disk in
:func:`cache_dir`, keyed by the dataset id, the hyperparameters and a digest of the drive's data
(a drive recorded again under the same id is fitted again), never inside the repository. The
operator then runs the MLP in numpy: no torch call per step.

Unlike the replay (``minari:``, :mod:`agents.replay`), a clone reacts to the observation, so it
drives from any start: ``evaluate.py --operator bc:<dataset id>`` runs it on the usual seeds.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from safeshare_env._paths import user_cache_dir

from .drives import Drive
from .replay import cached_drive

__all__ = ["PREFIX", "CACHE_ENV", "CloneConfig", "ClonedPolicy", "ClonedOperator", "cache_dir", "fit_clone",
           "is_clone_spec", "load_clone", "training_pairs"]

#: the operator spec's prefix: ``bc:safeshare/Box/drive1-v0``
PREFIX = "bc:"
#: the environment variable that overrides :func:`cache_dir`
CACHE_ENV = "SAFESHARE_BC_CACHE"
#: bump when the stored format or the fit changes (old cache entries are then ignored)
_FORMAT = 1
_CLONES: dict[str, ClonedPolicy] = {}  # per process: a clone loaded once however many operators use it


def is_clone_spec(spec: Any) -> bool:
    """Whether ``spec`` names a behaviour clone (``bc:<dataset id>``)."""
    return isinstance(spec, str) and spec.startswith(PREFIX)


def cache_dir() -> Path:
    """Where fitted clones are kept: ``$SAFESHARE_BC_CACHE``, else ``$XDG_CACHE_HOME/safeshare/bc``,
    else ``~/.cache/safeshare/bc`` (never inside the repository)."""
    return user_cache_dir("bc", CACHE_ENV)


@dataclass(frozen=True)
class CloneConfig:
    """The clone's hyperparameters (all of them are in the cache key).

    Attributes:
        hidden: the hidden layers' widths (tanh activations).
        epochs: full-batch Adam steps.
        lr: Adam's learning rate.
        weight_decay: Adam's L2 penalty.
        seed: the seed of the initial weights.
    """

    hidden: tuple[int, ...] = (64, 64)
    epochs: int = 500
    lr: float = 1e-2
    weight_decay: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.hidden, tuple) or not self.hidden or not all(
                isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in self.hidden):
            raise ValueError(f"hidden must be a non-empty tuple of positive ints, got {self.hidden!r}")
        for name in ("epochs", "seed"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool):
                raise TypeError(f"{name} must be an int, got {type(v).__name__}")
        if self.epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")
        if not (isinstance(self.lr, (int, float)) and np.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be a positive number, got {self.lr!r}")
        if not (isinstance(self.weight_decay, (int, float)) and np.isfinite(self.weight_decay)
                and self.weight_decay >= 0):
            raise ValueError(f"weight_decay must be a number >= 0, got {self.weight_decay!r}")


@dataclass
class ClonedPolicy:
    """A fitted clone: the MLP's weights in numpy and the input standardisation.

    Attributes:
        dataset_id: the drive it copies; env_id: the env it was recorded on.
        weights, biases: layer ``i`` maps ``x`` to ``x @ weights[i] + biases[i]`` (tanh between layers).
        mean, scale: ``(obs - mean) / scale`` is the MLP's input.
        config: the hyperparameters.
        train_rmse: the root-mean-square error of the fit on the drive's pairs (stick units).
        samples: the number of (observation, action) pairs.
        fit_seconds: the fit's wall-clock time (of the fit, not of a cache read).
        cached: read from the cache rather than fitted now.
    """

    dataset_id: str
    env_id: str
    weights: list[NDArray[np.float64]]
    biases: list[NDArray[np.float64]]
    mean: NDArray[np.float64]
    scale: NDArray[np.float64]
    config: CloneConfig
    train_rmse: float
    samples: int
    fit_seconds: float
    cached: bool = False

    @property
    def obs_dim(self) -> int:
        return int(self.mean.shape[0])

    @property
    def act_dim(self) -> int:
        return int(self.biases[-1].shape[0])

    def __call__(self, observations: NDArray) -> NDArray[np.float32]:
        """The stick for one observation ``(obs_dim,)`` or a batch ``(B, obs_dim)``, in ``[-1, 1]``."""
        x = (np.asarray(observations, dtype=np.float64) - self.mean) / self.scale
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w + b
            if i < len(self.weights) - 1:
                x = np.tanh(x)
        return np.clip(x, -1.0, 1.0).astype(np.float32)


def training_pairs(drive: Drive) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Every (observation, action) pair of ``drive``: observations ``(N, obs_dim)``, actions ``(N, n)``.

    Raises:
        ValueError: the drive has no step, or its observations do not match its actions.
    """
    if len(drive.observations) != len(drive.actions):
        raise ValueError(f"drive {drive.dataset_id!r} has {len(drive.observations)} episodes of observations "
                         f"for {len(drive.actions)} of actions")
    obs, acts = [], []
    for k, (o, a) in enumerate(zip(drive.observations, drive.actions)):
        if len(o) != len(a) + 1:
            raise ValueError(f"drive {drive.dataset_id!r}, episode {k}: {len(o)} observations for {len(a)} actions "
                             "(expected one more: the reset's)")
        obs.append(np.asarray(o[:-1], dtype=np.float64))
        acts.append(np.asarray(a, dtype=np.float64))
    if not obs or sum(len(a) for a in acts) == 0:
        raise ValueError(f"drive {drive.dataset_id!r} has no step to learn from")
    return np.concatenate(obs), np.concatenate(acts)


def _cache_path(dataset_id: str, config: CloneConfig, obs: NDArray, acts: NDArray) -> Path:
    h = hashlib.sha256()
    h.update(json.dumps({"format": _FORMAT, "dataset_id": dataset_id, "config": asdict(config)},
                        sort_keys=True).encode())
    h.update(np.ascontiguousarray(obs).tobytes())
    h.update(np.ascontiguousarray(acts).tobytes())
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", dataset_id).strip("_")
    return cache_dir() / f"{stem}-{h.hexdigest()[:20]}.pt"


def _fit(obs: NDArray, acts: NDArray, config: CloneConfig) -> tuple[list[NDArray], list[NDArray], float]:
    """The MLP's weights and biases (numpy) and the fit's RMSE: full-batch Adam in float64."""
    import torch

    with torch.random.fork_rng(devices=[]):  # the caller's torch generator is left as it was
        torch.manual_seed(config.seed)
        widths = [obs.shape[1], *config.hidden, acts.shape[1]]
        layers: list[torch.nn.Module] = []
        for i in range(len(widths) - 1):
            layers.append(torch.nn.Linear(widths[i], widths[i + 1], dtype=torch.float64))
            if i < len(widths) - 2:
                layers.append(torch.nn.Tanh())
        net = torch.nn.Sequential(*layers)
    x = torch.from_numpy(obs)
    y = torch.from_numpy(acts)
    params = list(net.parameters())
    # Adam (torch.optim.Adam's update, written out: torch.optim imports torch._dynamo, seconds per process)
    beta1, beta2, eps = 0.9, 0.999, 1e-8
    m = [torch.zeros_like(q) for q in params]
    v = [torch.zeros_like(q) for q in params]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small matrices: one thread is faster, and the fit does not depend on the machine
    try:
        for t in range(1, config.epochs + 1):
            grads = torch.autograd.grad(torch.mean((net(x) - y) ** 2), params)
            with torch.no_grad():
                for q, g, mq, vq in zip(params, grads, m, v):
                    if config.weight_decay:
                        g = g + config.weight_decay * q
                    mq.mul_(beta1).add_(g, alpha=1 - beta1)
                    vq.mul_(beta2).addcmul_(g, g, value=1 - beta2)
                    step = config.lr / (1 - beta1 ** t)
                    q.addcdiv_(mq, (vq / (1 - beta2 ** t)).sqrt_().add_(eps), value=-step)
        with torch.no_grad():
            rmse = float(torch.sqrt(torch.mean((net(x).clamp(-1.0, 1.0) - y) ** 2)))
    finally:
        torch.set_num_threads(threads)
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    return ([m.weight.detach().numpy().T.copy() for m in linears], [m.bias.detach().numpy().copy() for m in linears],
            rmse)


def _read_cache(path: Path, drive: Drive, config: CloneConfig) -> ClonedPolicy | None:
    """The clone stored at ``path``, or None if there is none or it cannot be read (it is then fitted again)."""
    import torch

    if not path.is_file():
        return None
    try:
        d = torch.load(path, weights_only=True)
        return ClonedPolicy(
            dataset_id=drive.dataset_id, env_id=drive.env_id, weights=[w.numpy() for w in d["weights"]],
            biases=[b.numpy() for b in d["biases"]], mean=d["mean"].numpy(), scale=d["scale"].numpy(), config=config,
            train_rmse=float(d["train_rmse"]), samples=int(d["samples"]), fit_seconds=float(d["fit_seconds"]),
            cached=True,
        )
    except Exception:  # noqa: BLE001 - a truncated or foreign file: fit again and overwrite it
        return None


def fit_clone(dataset_id: str, config: CloneConfig | None = None, cache: bool = True,
              drive: Drive | None = None) -> ClonedPolicy:
    """The clone of the drive ``dataset_id``: read from :func:`cache_dir`, or fitted and written there.

    Args:
        dataset_id: the Minari id of a drive (``play.py --record``), without the ``bc:`` prefix.
        config: the hyperparameters (default :class:`CloneConfig`).
        cache: read and write the on-disk cache (False: always fit, write nothing).
        drive: the drive's data (default: read once per process, :func:`agents.replay.cached_drive`);
            its ``dataset_id`` must be ``dataset_id``.

    Raises:
        TypeError: ``dataset_id`` is not a str, ``config`` not a :class:`CloneConfig`, ``drive`` not a
            :class:`~agents.drives.Drive`.
        ValueError: no such drive (:func:`agents.drives.load_drive`), one without steps, or a
            ``drive`` of another id.
    """
    import torch

    if not isinstance(dataset_id, str):
        raise TypeError(f"dataset_id must be a str, got {type(dataset_id).__name__}")
    if not dataset_id:
        raise ValueError("bc: needs a dataset id, e.g. bc:safeshare/Box/drive1-v0")
    config = CloneConfig() if config is None else config
    if not isinstance(config, CloneConfig):
        raise TypeError(f"config must be a CloneConfig, got {type(config).__name__}")
    if drive is None:
        drive = cached_drive(dataset_id)
    elif not isinstance(drive, Drive):
        raise TypeError(f"drive must be an agents.drives.Drive, got {type(drive).__name__}")
    elif drive.dataset_id != dataset_id:
        raise ValueError(f"drive is {drive.dataset_id!r}, not {dataset_id!r}")
    obs, acts = training_pairs(drive)
    path = _cache_path(dataset_id, config, obs, acts)
    stored = _read_cache(path, drive, config) if cache else None
    if stored is not None:
        return stored
    t0 = time.perf_counter()
    mean = obs.mean(axis=0)
    spread = obs.std(axis=0)
    scale = np.where(spread > 1e-8, spread, 1.0)
    weights, biases, rmse = _fit((obs - mean) / scale, acts, config)
    policy = ClonedPolicy(dataset_id=dataset_id, env_id=drive.env_id, weights=weights, biases=biases, mean=mean,
                          scale=scale, config=config, train_rmse=rmse, samples=len(obs),
                          fit_seconds=time.perf_counter() - t0)
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        torch.save({"weights": [torch.from_numpy(w) for w in weights], "biases": [torch.from_numpy(b) for b in biases],
                    "mean": torch.from_numpy(mean), "scale": torch.from_numpy(scale), "train_rmse": rmse,
                    "samples": len(obs), "fit_seconds": policy.fit_seconds, "dataset_id": dataset_id,
                    "config": json.dumps(asdict(config))}, tmp)
        os.replace(tmp, path)  # atomic: a concurrent reader sees the whole file or none
    return policy


def load_clone(dataset_id: str) -> ClonedPolicy:
    """:func:`fit_clone` with the default hyperparameters, once per process."""
    if dataset_id not in _CLONES:
        _CLONES[dataset_id] = fit_clone(dataset_id)
    return _CLONES[dataset_id]


class ClonedOperator:
    """The behaviour clone of the drive ``dataset_id`` driving ``env``.

    Args:
        env: the env it drives; its spec's id must be the drive's env.
        dataset_id: the Minari id (without the ``bc:`` prefix).
        seed: unused (the clone is deterministic); accepted like every operator's.
        policy: a fitted clone to use (default :func:`load_clone`).

    Raises:
        ValueError: no such dataset, a drive of another env, or observations of another size.
    """

    name = "bc"

    def __init__(self, env: Any, dataset_id: str, seed: int | None = None, policy: ClonedPolicy | None = None) -> None:
        self.policy = load_clone(dataset_id) if policy is None else policy
        spec = getattr(env, "spec", None)
        env_id = spec.id if spec is not None else None
        if env_id != self.policy.env_id:
            raise ValueError(f"drive {dataset_id!r} was recorded on {self.policy.env_id}; "
                             f"its clone cannot drive {env_id}")
        shape = env.observation_space.shape
        if shape != (self.policy.obs_dim,):
            raise ValueError(f"the clone of {dataset_id!r} reads observations of shape ({self.policy.obs_dim},); "
                             f"{env_id} gives {shape}")

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset: the clone is a function of the observation."""

    def predict(self, observation: NDArray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """The clone's stick for ``observation`` (one, or a batch), in ``[-1, 1]``."""
        return self.policy(observation), state

"""The model zoo: small SB3 models shipped with the package, registered as operators ``sb3_*``.

Each model lives in ``agents/zoo/<name>/`` as the ``model.zip`` and ``config.json`` that
``train.py`` wrote (``agents/zoo/README.md`` lists the command that made each one). They are
registered operators: ``agents.make_operator("sb3_ppo_reach", env)`` loads the shipped model for
``env`` (torch and stable-baselines3 are imported then, not with :mod:`agents`).

- ``sb3_ppo_reach``, ``sb3_sac_reach``: PPO and SAC trained on ``safeshare/Reach-v0`` unfiltered;
- ``sb3_ppo_reach_state``, ``sb3_sac_reach_state``: the same trained behind the ``state`` filter.

A model fits only envs with the observation and action spaces it was trained on: loading one on
another env (``safeshare/Obstacle-v0``: 8 observations, not 6) raises ``ValueError``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .base import register_operator
from .sb3_loader import load_operator

__all__ = ["ZOO_DIR", "ZooModel", "ZOO", "ZooOperator", "zoo_model", "load_zoo_operator"]

#: the directory of the shipped models (package data)
ZOO_DIR = Path(__file__).resolve().parent / "zoo"


@dataclass(frozen=True)
class ZooModel:
    """One shipped model: its operator name, algorithm, training env and training filter."""

    name: str
    algo: str
    env_id: str
    train_filter: str | None

    @property
    def directory(self) -> Path:
        """``agents/zoo/<name>/``."""
        return ZOO_DIR / self.name

    @property
    def model_path(self) -> Path:
        """The shipped ``model.zip``."""
        return self.directory / "model.zip"

    @property
    def config_path(self) -> Path:
        """The ``config.json`` train.py wrote with the model (settings, command, versions, summary)."""
        return self.directory / "config.json"

    def config(self) -> dict[str, Any]:
        """The parsed ``config.json``.

        Raises:
            ValueError: the file is missing or not JSON.
        """
        try:
            return json.loads(self.config_path.read_text())
        except OSError as exc:
            raise ValueError(f"zoo model {self.name!r}: cannot read {self.config_path}: {exc}") from exc
        except ValueError as exc:
            raise ValueError(f"zoo model {self.name!r}: {self.config_path} is not valid JSON: {exc}") from exc


#: the zoo, by operator name
ZOO: dict[str, ZooModel] = {
    m.name: m
    for m in (
        ZooModel("sb3_ppo_reach", "PPO", "safeshare/Reach-v0", None),
        ZooModel("sb3_ppo_reach_state", "PPO", "safeshare/Reach-v0", "state"),
        ZooModel("sb3_sac_reach", "SAC", "safeshare/Reach-v0", None),
        ZooModel("sb3_sac_reach_state", "SAC", "safeshare/Reach-v0", "state"),
    )
}


def zoo_model(name: str) -> ZooModel:
    """The :class:`ZooModel` called ``name``.

    Raises:
        TypeError: ``name`` is not a str.
        ValueError: no such model (the message lists the zoo).
    """
    if not isinstance(name, str):
        raise TypeError(f"zoo model name must be a str, got {type(name).__name__}")
    if name not in ZOO:
        raise ValueError(f"unknown zoo model {name!r}; expected one of {sorted(ZOO)}")
    return ZOO[name]


class ZooOperator:
    """A shipped SB3 model as an operator: ``predict`` is the model's, ``reset`` does nothing.

    Attributes:
        name: the operator name (``sb3_...``).
        model: the loaded SB3 algorithm.
        spec: the :class:`ZooModel`.
    """

    def __init__(self, spec: ZooModel, model: Any) -> None:
        self.name = spec.name
        self.spec = spec
        self.model = model

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (the policy is deterministic and keeps no state: nothing to do)."""

    def predict(
        self,
        observation: NDArray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray, Any]:
        """The model's action for ``observation`` (float32, inside the action space)."""
        action, state = self.model.predict(observation, state=state, episode_start=episode_start,
                                           deterministic=deterministic)
        return np.asarray(action, dtype=np.float32), state

    def __repr__(self) -> str:
        filt = self.spec.train_filter or "none"
        return f"ZooOperator({self.name!r}: {self.spec.algo} on {self.spec.env_id}, trained with filter {filt})"


def _space_text(space: Any) -> str:
    shape = getattr(space, "shape", None)
    return f"{type(space).__name__}{tuple(shape) if shape is not None else ''}"


def _check_spaces(spec: ZooModel, model: Any, env: Any) -> None:
    """Raise ValueError unless ``env``'s spaces fit the model's: Box observations of the same shape
    (their bounds, ``divergence_limit``, may differ) and Box actions of the same shape and bounds."""
    from gymnasium import spaces

    env_id = getattr(getattr(env, "spec", None), "id", None) or type(getattr(env, "unwrapped", env)).__name__
    for what, mine, theirs in (("observation", model.observation_space, env.observation_space),
                               ("action", model.action_space, env.action_space)):
        same = isinstance(theirs, spaces.Box) and isinstance(mine, spaces.Box) and mine.shape == theirs.shape
        if same and what == "action":
            same = np.array_equal(mine.low, theirs.low) and np.array_equal(mine.high, theirs.high)
        if not same:
            raise ValueError(
                f"operator {spec.name!r} was trained on {spec.env_id} ({what} space {_space_text(mine)}) and "
                f"cannot drive {env_id}, whose {what} space is {_space_text(theirs)}: use it on {spec.env_id}"
            )


def load_zoo_operator(name: str, env: Any, seed: int | None = None, device: str = "cpu") -> ZooOperator:
    """Load the shipped model ``name`` as an operator for ``env``.

    Args:
        name: a zoo operator name (:data:`ZOO`).
        env: the env it will drive (its spaces must be the model's).
        seed: unused (a deterministic policy); kept for the registry's signature.
        device: torch device.

    Raises:
        TypeError: ``name`` is not a str.
        ValueError: unknown name, a missing model file, or an env with other spaces.
    """
    spec = zoo_model(name)
    if env is None or not hasattr(env, "observation_space") or not hasattr(env, "action_space"):
        raise TypeError(f"env must be a Gymnasium env (with observation_space and action_space), got {env!r}")
    if not spec.model_path.is_file():
        raise ValueError(f"zoo model {name!r}: {spec.model_path} is missing (is the package installed with its data?)")
    model = load_operator(spec.model_path, device=device)
    _check_spaces(spec, model, env)
    return ZooOperator(spec, model)


def _factory(name: str) -> Any:
    def make(env: Any, seed: int | None = None) -> ZooOperator:
        return load_zoo_operator(name, env, seed=seed)

    make.__name__ = f"make_{name}"
    make.__doc__ = f"Load the zoo model {name!r} for ``env`` (:func:`load_zoo_operator`)."
    return make


for _name in ZOO:
    register_operator(_name, _factory(_name))

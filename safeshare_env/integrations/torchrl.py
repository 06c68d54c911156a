"""TorchRL: a SafeShare env as a TorchRL env whose tensordicts carry the cost (and any info key).

TorchRL's ``default_info_dict_reader(["cost", ...])`` calls ``.dtype`` on each info value, and a
SafeShare single env reports Python scalars ("'float' object has no attribute 'dtype'"). The
env is therefore wrapped in :class:`~safeshare_env.wrappers.ArrayInfo` before TorchRL's
``GymWrapper``; :func:`make_env` does both and sets the reader::

    from safeshare_env.integrations.torchrl import make_env

    env = make_env("safeshare/Box-state-v0", info_keys=("cost", "total_interventions"))
    td = env.rollout(200)
    print(td["next", "cost"].sum())

TorchRL is not a dependency (``pip install torchrl``); importing this module does not import it,
:func:`make_env` does.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym

from ..wrappers import ArrayInfo

__all__ = ["DEFAULT_INFO_KEYS", "TORCHRL_INSTALL_HINT", "make_env"]

#: the info keys :func:`make_env` reads by default (each a scalar per step)
DEFAULT_INFO_KEYS: tuple[str, ...] = ("cost", "inner_violations", "total_cost")
TORCHRL_INSTALL_HINT = "TorchRL is not installed: pip install torchrl"


def make_env(env_id: str, info_keys: Sequence[str] = DEFAULT_INFO_KEYS, **gym_kwargs: Any) -> Any:
    """``GymWrapper(ArrayInfo(gym.make(env_id, **gym_kwargs)))`` with TorchRL's
    ``default_info_dict_reader(info_keys)``: every step's tensordict has ``("next", key)``.

    Raises:
        ImportError: TorchRL is not installed (the message gives the pip command).
        TypeError: ``info_keys`` is not a sequence of strings.
        ValueError: a key the env's step info does not have (the message lists those it has).
    """
    try:
        from torchrl.envs import GymWrapper
        from torchrl.envs.libs.gym import default_info_dict_reader
    except ImportError as exc:
        raise ImportError(TORCHRL_INSTALL_HINT) from exc
    if isinstance(info_keys, str) or not all(isinstance(k, str) for k in info_keys):
        raise TypeError(f"info_keys must be a sequence of info key names (str), got {info_keys!r}")
    env = gym.make(env_id, **gym_kwargs)
    env.reset(seed=0)
    *_, info = env.step(env.action_space.sample() * 0)
    missing = [k for k in info_keys if k not in info]
    if missing:
        env.close()
        raise ValueError(f"info key(s) {missing} are not in {env_id}'s step info; it has {sorted(info)}")
    env.reset()
    wrapped = GymWrapper(ArrayInfo(env, keys=tuple(info_keys)))
    wrapped.set_info_dict_reader(default_info_dict_reader(list(info_keys)))
    return wrapped

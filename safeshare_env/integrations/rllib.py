"""RLlib: the SafeShare ids as RLlib envs, in the driver and in every env runner.

RLlib's env runners are other processes (Ray actors) that never imported ``safeshare_env``, so
``config.environment("safeshare/Box-state-v0")`` fails there with Gymnasium's
``NamespaceNotFound: Namespace safeshare not found``. :func:`register` puts every SafeShare id in
Ray Tune's env registry (``ray.tune.registry.register_env``) with a creator that the runners
unpickle by reference: unpickling it imports this module, which imports ``safeshare_env`` and
registers the ids there too::

    from ray.rllib.algorithms.ppo import PPOConfig
    import safeshare_env.integrations.rllib as ss_rllib

    ss_rllib.register()
    config = (PPOConfig().environment("safeshare/Box-state-v0", env_config={"max_episode_steps": 200})
              .env_runners(num_env_runners=1))
    algo = config.build_algo()   # (build() on older Ray)
    print(algo.train()["env_runners"]["episode_return_mean"])

``env_config`` holds ``gym.make`` keywords (``safety_filter``, ``filter_kwargs``, ``M``, ...).
RLlib itself is not a dependency: ``pip install "ray[rllib]"`` (it pins its own Gymnasium
version). Importing this module does not import Ray; :func:`register` does.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping
from typing import Any

import gymnasium as gym

from ..registration import BASE_IDS  # noqa: F401  (importing safeshare_env registers the ids)

__all__ = ["RLLIB_INSTALL_HINT", "safeshare_ids", "make_env", "register"]

RLLIB_INSTALL_HINT = 'RLlib is not installed: pip install "ray[rllib]"'


def safeshare_ids() -> list[str]:
    """Every registered SafeShare id (``safeshare/...``: the base ids and the filtered ones)."""
    return sorted(k for k in gym.registry if k.startswith("safeshare/"))


def make_env(env_id: str, env_config: Mapping[str, Any] | None = None) -> gym.Env:
    """``gym.make(env_id, **env_config)``: RLlib's env creator for ``env_id`` (``env_config`` is
    RLlib's ``EnvContext``, a dict of ``gym.make`` keywords).

    Raises:
        ValueError: ``env_id`` is not a SafeShare id (the message lists them).
        TypeError: ``env_config`` is not a mapping, or holds an unknown keyword.
    """
    if env_id not in gym.registry or not env_id.startswith("safeshare/"):
        raise ValueError(f"{env_id!r} is not a SafeShare id; expected one of {safeshare_ids()}")
    if env_config is not None and not isinstance(env_config, Mapping):
        raise TypeError(f"env_config must be a mapping of gym.make keywords, got {type(env_config).__name__}")
    return gym.make(env_id, **dict(env_config or {}))


def register(env_ids: Iterable[str] | None = None) -> list[str]:
    """Register ``env_ids`` (default: every SafeShare id) with RLlib (Ray Tune's env registry),
    under their Gymnasium names; return the names registered.

    Call it in the driver before building the algorithm; the env runners need nothing else.

    Raises:
        ImportError: Ray (RLlib) is not installed (the message gives the pip command).
        ValueError: an id that is not a SafeShare id.
    """
    try:
        from ray.tune.registry import register_env
    except ImportError as exc:
        raise ImportError(RLLIB_INSTALL_HINT) from exc
    ids = safeshare_ids() if env_ids is None else [str(i) for i in env_ids]
    bad = [i for i in ids if i not in safeshare_ids()]
    if bad:
        raise ValueError(f"not SafeShare ids: {bad}; expected some of {safeshare_ids()}")
    for env_id in ids:
        register_env(env_id, functools.partial(make_env, env_id))
    return ids

"""Adapters of SafeShare envs to the APIs of other tools.

- :class:`SafetyGymnasiumStep`: safety-gymnasium's step API,
  ``(obs, reward, cost, terminated, truncated, info)``, for safe-RL libraries written against it
  (OmniSafe and its CMDP algorithms: PPO-Lag, CPO, ...).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym

__all__ = ["SafetyGymnasiumStep"]


class SafetyGymnasiumStep(gym.Wrapper):
    """Return safety-gymnasium's 6-tuple from ``step``: ``(obs, reward, cost, terminated, truncated, info)``.

    ``cost = float(info["cost"])``: 1.0 if ``p`` left ``P_a`` at any inner step of the step, else
    0.0 (the per-step indicator safety-gymnasium's algorithms constrain in expectation). ``info``
    is passed on unchanged, ``cost`` included; ``reset`` and the spaces are unchanged.

    The 6-tuple is not Gymnasium's step API, so this wrapper goes last, outside every Gymnasium
    wrapper (``TimeLimit``, ``RecordEpisodeStatistics``, ...) and around a filter if any::

        env = SafetyGymnasiumStep(gym.make("safeshare/Box-v0", safety_filter="state"))
        obs, info = env.reset(seed=0)
        obs, reward, cost, terminated, truncated, info = env.step(env.action_space.sample())

    Args:
        env: a Gymnasium env whose ``step`` reports ``info["cost"]`` (every SafeShare env does,
            filtered or not).

    Raises:
        TypeError: ``env`` is not a ``gymnasium.Env``.
        ValueError: (at ``step``) the wrapped env's ``info`` has no ``"cost"``.
    """

    def __init__(self, env: gym.Env) -> None:
        if not isinstance(env, gym.Env):
            raise TypeError(f"SafetyGymnasiumStep wraps a gymnasium.Env, got {type(env).__name__}")
        super().__init__(env)

    def step(  # type: ignore[override]
        self, action: Any
    ) -> tuple[Any, SupportsFloat, float, bool, bool, dict[str, Any]]:
        """Step the wrapped env; return ``(obs, reward, cost, terminated, truncated, info)``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "cost" not in info:
            raise ValueError(
                "SafetyGymnasiumStep needs info['cost'] from the wrapped env's step (a SafeShare env "
                f"reports it); got info keys {sorted(info)}"
            )
        return obs, reward, float(info["cost"]), terminated, truncated, info

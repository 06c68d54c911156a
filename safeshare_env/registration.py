"""Entry points of the registered ids: ``gym.make(ID, safety_filter=..., filter_kwargs=...)``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from .env import SafeShareEnv
from .filters import SafetyFilter

__all__ = ["make_box"]


def make_box(safety_filter: str | None = None, filter_kwargs: dict[str, Any] | None = None, **env_kwargs: Any) -> gym.Env:
    """``safeshare/Box-v0``: :class:`SafeShareEnv` with system (16), set (17), goal reaching.

    Args:
        safety_filter: None (unfiltered) or a registered filter name (``"state"``, ...).
        filter_kwargs: the filter's parameters.
        **env_kwargs: :class:`SafeShareEnv` arguments (``M, K, G, S, T, dt, ...``); a misspelt
            one raises ``TypeError``.
    """
    return _wrap(SafeShareEnv(**env_kwargs), safety_filter, filter_kwargs)


def _wrap(env: SafeShareEnv, safety_filter: str | None, filter_kwargs: dict[str, Any] | None) -> gym.Env:
    if filter_kwargs is not None and not isinstance(filter_kwargs, dict):
        raise TypeError(f"filter_kwargs must be a dict, got {type(filter_kwargs).__name__}")
    if safety_filter is None:
        if filter_kwargs:
            raise ValueError("filter_kwargs given without a safety_filter")
        return env
    return SafetyFilter(env, safety_filter, **(filter_kwargs or {}))

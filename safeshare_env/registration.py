"""Entry points of the registered ids: ``gym.make(ID, safety_filter=..., filter_kwargs=...)``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

import numpy as np

from .env import SafeShareEnv
from .sets import set_18
from .tasks import CircleTracking
from .filters import SafetyFilter

__all__ = ["make_box", "make_obstacle", "vector_box", "vector_obstacle"]


def make_box(safety_filter: str | None = None, filter_kwargs: dict[str, Any] | None = None, **env_kwargs: Any) -> gym.Env:
    """``safeshare/Box-v0``: :class:`SafeShareEnv` with system (16), set (17), goal reaching.

    Args:
        safety_filter: None (unfiltered) or a registered filter name (``"state"``, ...).
        filter_kwargs: the filter's parameters.
        **env_kwargs: :class:`SafeShareEnv` arguments (``M, K, G, S, T, dt, ...``); a misspelt
            one raises ``TypeError``.
    """
    return _wrap(SafeShareEnv(**env_kwargs), safety_filter, filter_kwargs)


def make_obstacle(
    safety_filter: str | None = None, filter_kwargs: dict[str, Any] | None = None, **env_kwargs: Any
) -> gym.Env:
    """``safeshare/Obstacle-v0``: system (16), the non-convex set (18), circle tracking (Section V-B).

    ``input_scale = 20`` so that a tracker (feed-forward plus PD) can follow the circle. The
    start lies 0.2 from the diamond, as in Fig. 3: the ``output`` filter therefore defaults to
    ``initial_error_bound = 0.01`` here (its estimate starts on the shared reference, so the
    true initial error is 0), else Theorem 1's start condition fails.
    """
    S, T, obstacles = set_18()
    kw: dict[str, Any] = {
        "S": S,
        "T": T,
        "obstacles": obstacles,
        "task": CircleTracking(),
        "input_scale": 20.0,
        "start_region": (np.array([1.5, 0.5]), np.array([4.5, 3.5])),  # the view of render()
    }
    kw.update(env_kwargs)
    return _wrap(SafeShareEnv(**kw), safety_filter, _obstacle_filter_kwargs(safety_filter, filter_kwargs))


def _obstacle_filter_kwargs(safety_filter: str | None, filter_kwargs: dict[str, Any] | None) -> dict[str, Any] | None:
    if safety_filter == "output" and isinstance(filter_kwargs, (dict, type(None))):
        return {"initial_error_bound": 0.01, **(filter_kwargs or {})}
    return filter_kwargs


def _wrap(env: SafeShareEnv, safety_filter: str | None, filter_kwargs: dict[str, Any] | None) -> gym.Env:
    if filter_kwargs is not None and not isinstance(filter_kwargs, dict):
        raise TypeError(f"filter_kwargs must be a dict, got {type(filter_kwargs).__name__}")
    if safety_filter is None:
        if filter_kwargs:
            raise ValueError("filter_kwargs given without a safety_filter")
        return env
    return SafetyFilter(env, safety_filter, **(filter_kwargs or {}))


def _single_obstacle(**kw: Any) -> SafeShareEnv:
    return make_obstacle(**kw)


def vector_box(num_envs: int = 1, **kwargs: Any):
    """``vector_entry_point`` of ``safeshare/Box-v0``."""
    from .vector import SafeShareVectorEnv

    return SafeShareVectorEnv(num_envs, SafeShareEnv, **kwargs)


def vector_obstacle(num_envs: int = 1, **kwargs: Any):
    """``vector_entry_point`` of ``safeshare/Obstacle-v0``."""
    from .vector import SafeShareVectorEnv

    if "safety_filter" in kwargs:
        kwargs["filter_kwargs"] = _obstacle_filter_kwargs(kwargs["safety_filter"], kwargs.get("filter_kwargs"))
    return SafeShareVectorEnv(num_envs, _single_obstacle, **kwargs)

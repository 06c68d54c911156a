"""The registered ids and their entry points: ``gym.make(ID, safety_filter=..., filter_kwargs=...)``.

Base ids: ``safeshare/Box-v0``, ``safeshare/Reach-v0`` and ``safeshare/Obstacle-v0``, unfiltered
unless ``safety_filter`` is given. Filtered ids: ``safeshare/<Env>-<filter>-v0`` for every base id and every registered
filter (``safeshare/Box-state-v0``, ``safeshare/Obstacle-cbf-v0``, ...), for tools that take only
an env id (CleanRL, OmniSafe's CLI, rl_zoo3): ``gym.make("safeshare/Box-state-v0")`` equals
``gym.make("safeshare/Box-v0", safety_filter="state")``, with the same ``filter_kwargs`` and env
arguments, in ``gym.make_vec`` too (``sync``, ``async`` and ``vector_entry_point``). Their
registered kwargs are ``{"safety_filter": name, "fixed_filter": name}``: a filtered id keeps its
filter, and another ``safety_filter`` (``None`` included) raises ``ValueError``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import Any

import gymnasium as gym

import numpy as np

from .env import SafeShareEnv
from .sets import set_18
from .tasks import CircleTracking
from .filters import FILTERS
from .wrappers import SafetyFilter

__all__ = [
    "BASE_IDS",
    "filtered_id",
    "make_box",
    "make_reach",
    "make_obstacle",
    "register_ids",
    "vector_box",
    "vector_reach",
    "vector_obstacle",
]

#: the base ids: ``(entry_point, vector_entry_point, max_episode_steps)``
BASE_IDS: dict[str, tuple[str, str, int]] = {
    "safeshare/Box-v0": ("safeshare_env.registration:make_box", "safeshare_env.registration:vector_box", 200),
    "safeshare/Reach-v0": ("safeshare_env.registration:make_reach", "safeshare_env.registration:vector_reach", 200),
    "safeshare/Obstacle-v0": (
        "safeshare_env.registration:make_obstacle",
        "safeshare_env.registration:vector_obstacle",
        240,
    ),
}

#: a filter name usable in an id: no hyphen (it separates the env, the filter and the version)
_FILTER_NAME = re.compile(r"^[A-Za-z0-9_]+$")


def filtered_id(base_id: str, safety_filter: str) -> str:
    """The id of ``base_id`` behind ``safety_filter``: ``safeshare/<Env>-<filter>-v0``.

    >>> filtered_id("safeshare/Box-v0", "state")
    'safeshare/Box-state-v0'

    Raises:
        ValueError: ``base_id`` is not a base id, or ``safety_filter`` is not a registered filter
            or cannot appear in an id (letters, digits and ``_`` only).
        TypeError: ``safety_filter`` is not a str.
    """
    if base_id not in BASE_IDS:
        raise ValueError(f"unknown base id {base_id!r}; expected one of {sorted(BASE_IDS)}")
    if not isinstance(safety_filter, str):
        raise TypeError(f"safety_filter must be a str, got {type(safety_filter).__name__}")
    if safety_filter not in FILTERS:
        raise ValueError(f"unknown safety filter {safety_filter!r}; expected one of {sorted(FILTERS)}")
    if not _FILTER_NAME.match(safety_filter):
        raise ValueError(
            f"filter name {safety_filter!r} cannot appear in an env id: letters, digits and '_' only"
        )
    name, version = base_id.rsplit("-", 1)
    return f"{name}-{safety_filter}-{version}"


def register_ids(filters: Iterable[str] | None = None) -> list[str]:
    """Register the base ids and their filtered ids with Gymnasium (what ``import safeshare_env`` does).

    Args:
        filters: the filters to register ids for (default: every filter registered now); call it
            again after :func:`~safeshare_env.register_filter` to get ids for a new filter.

    Returns:
        The ids newly registered (ids already registered are left as they are).

    Raises:
        ValueError, TypeError: a filter name :func:`filtered_id` refuses.
    """
    names = sorted(FILTERS) if filters is None else list(filters)
    todo: list[tuple[str, str, dict[str, Any], str, int]] = []
    for base_id, (entry_point, vector_entry_point, steps) in BASE_IDS.items():
        todo.append((base_id, entry_point, {}, vector_entry_point, steps))
        for name in names:
            kwargs = {"safety_filter": name, "fixed_filter": name}
            todo.append((filtered_id(base_id, name), entry_point, kwargs, vector_entry_point, steps))
    new = []
    for env_id, entry_point, kwargs, vector_entry_point, steps in todo:  # all checked: now register
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point=entry_point,
                vector_entry_point=vector_entry_point,
                max_episode_steps=steps,
                kwargs=kwargs,
            )
            new.append(env_id)
    return new


def _fixed(base_id: str, safety_filter: str | None, fixed_filter: str | None) -> str | None:
    """The filter to install: ``safety_filter``, which a filtered id's ``fixed_filter`` must equal."""
    if fixed_filter is not None and safety_filter != fixed_filter:
        raise ValueError(
            f"{filtered_id(base_id, fixed_filter)} is filtered by {fixed_filter!r}; got "
            f"safety_filter={safety_filter!r}: use {base_id} to choose another filter or none"
        )
    return safety_filter


def make_box(
    safety_filter: str | None = None,
    filter_kwargs: dict[str, Any] | None = None,
    fixed_filter: str | None = None,
    **env_kwargs: Any,
) -> gym.Env:
    """``safeshare/Box-v0``: :class:`SafeShareEnv` with system (16), set (17), goal reaching.

    Args:
        safety_filter: None (unfiltered) or a registered filter name (``"state"``, ...).
        filter_kwargs: the filter's parameters.
        fixed_filter: set by the filtered ids (``safeshare/Box-<filter>-v0``): ``safety_filter``
            must equal it.
        **env_kwargs: :class:`SafeShareEnv` arguments (``M, K, G, S, T, dt, ...``); a misspelt
            one raises ``TypeError``.
    """
    safety_filter = _fixed("safeshare/Box-v0", safety_filter, fixed_filter)
    return _wrap(SafeShareEnv(**env_kwargs), safety_filter, filter_kwargs)


#: ``safeshare/Reach-v0``'s stick: the largest force that holds a goal of set (17) at rest is
#: ``max |G g|_inf = 9.2``, so at 10 every goal can be held (at 1, 84% cannot)
REACH_INPUT_SCALE = 10.0


def make_reach(
    safety_filter: str | None = None,
    filter_kwargs: dict[str, Any] | None = None,
    fixed_filter: str | None = None,
    **env_kwargs: Any,
) -> gym.Env:
    """``safeshare/Reach-v0``: Box-v0's system (16), set (17) and goal task with a stick that can do the task.

    ``input_scale = 10`` (:data:`REACH_INPUT_SCALE`). On ``safeshare/Box-v0`` the stick
    (``|u_h| <= 1``) cannot hold most goals of set (17) against the plant's springs (``G g``),
    and from most starts no stick sequence at all keeps ``p`` in ``P_a``
    (``benchmarks/goal_feasibility.py``): there the goal task measures nothing. Here a competent
    operator reaches its goals unfiltered, so the benchmark shows what a filter costs it, and
    what it saves a reckless one (``agents.make_operator("goal_reacher" | "reckless_reacher")``).
    The arguments are :func:`make_box`'s.
    """
    safety_filter = _fixed("safeshare/Reach-v0", safety_filter, fixed_filter)
    kw: dict[str, Any] = {"input_scale": REACH_INPUT_SCALE, **env_kwargs}
    return _wrap(SafeShareEnv(**kw), safety_filter, filter_kwargs)


def make_obstacle(
    safety_filter: str | None = None,
    filter_kwargs: dict[str, Any] | None = None,
    fixed_filter: str | None = None,
    **env_kwargs: Any,
) -> gym.Env:
    """``safeshare/Obstacle-v0``: system (16), the non-convex set (18), circle tracking (Section V-B).

    ``input_scale = 20`` so that a tracker (feed-forward plus PD) can follow the circle. The
    start lies 0.2 from the diamond, as in Fig. 3: the ``output`` filter therefore defaults to
    ``initial_error_bound = 0.01`` here (its estimate starts on the shared reference, so the
    true initial error is 0), else Theorem 1's start condition fails. The arguments are
    :func:`make_box`'s.
    """
    safety_filter = _fixed("safeshare/Obstacle-v0", safety_filter, fixed_filter)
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


def vector_box(num_envs: int = 1, fixed_filter: str | None = None, **kwargs: Any):
    """``vector_entry_point`` of ``safeshare/Box-v0`` and its filtered ids."""
    from .vector import SafeShareVectorEnv

    kwargs["safety_filter"] = _fixed("safeshare/Box-v0", kwargs.get("safety_filter"), fixed_filter)
    return SafeShareVectorEnv(num_envs, SafeShareEnv, **kwargs)


def _single_reach(**kw: Any) -> SafeShareEnv:
    return SafeShareEnv(**{"input_scale": REACH_INPUT_SCALE, **kw})


def vector_reach(num_envs: int = 1, fixed_filter: str | None = None, **kwargs: Any):
    """``vector_entry_point`` of ``safeshare/Reach-v0`` and its filtered ids."""
    from .vector import SafeShareVectorEnv

    kwargs["safety_filter"] = _fixed("safeshare/Reach-v0", kwargs.get("safety_filter"), fixed_filter)
    return SafeShareVectorEnv(num_envs, _single_reach, **kwargs)


def vector_obstacle(num_envs: int = 1, fixed_filter: str | None = None, **kwargs: Any):
    """``vector_entry_point`` of ``safeshare/Obstacle-v0`` and its filtered ids."""
    from .vector import SafeShareVectorEnv

    kwargs["safety_filter"] = _fixed("safeshare/Obstacle-v0", kwargs.get("safety_filter"), fixed_filter)
    kwargs["filter_kwargs"] = _obstacle_filter_kwargs(kwargs["safety_filter"], kwargs.get("filter_kwargs"))
    return SafeShareVectorEnv(num_envs, _single_obstacle, **kwargs)

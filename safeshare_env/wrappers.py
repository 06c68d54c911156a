"""The wrappers of SafeShare envs: the safety filter, and adapters to the APIs of other tools.

- :class:`SafetyFilter` (and :class:`SharedControlFilter`): install a registered filter as the
  env's input law;
- :class:`SafetyGymnasiumStep`: safety-gymnasium's step API,
  ``(obs, reward, cost, terminated, truncated, info)``, for safe-RL libraries written against it
  (OmniSafe and its CMDP algorithms: PPO-Lag, CPO, ...); :class:`SafetyGymnasiumVectorStep` the
  same for vector envs, with a batched ``cost``;
- :class:`ArrayInfo`: ``info`` values as numpy arrays (0-d for scalars), for readers that call
  ``.dtype`` on them (TorchRL's ``default_info_dict_reader``).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from .env import SafeShareEnv
from .filters.base import make_filter

__all__ = ["ArrayInfo", "SafetyFilter", "SafetyGymnasiumStep", "SafetyGymnasiumVectorStep", "SharedControlFilter"]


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
        if isinstance(env, gym.vector.VectorEnv):
            raise TypeError("SafetyGymnasiumStep wraps a single gymnasium.Env; for a vector env use "
                            f"SafetyGymnasiumVectorStep (got {type(env).__name__})")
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


class SafetyGymnasiumVectorStep(gym.vector.VectorWrapper):
    """safety-gymnasium's vector step API: ``(obs, reward, cost, terminated, truncated, info)``,
    ``cost`` a float64 array of ``num_envs`` (each env's ``info["cost"]``).

    For any Gymnasium vector env of SafeShare envs: the native one
    (``vectorization_mode="vector_entry_point"``) or ``sync``/``async``, in every autoreset mode.
    An env's cost is read where its info has it (the ``_cost`` mask): at the top level, or, for an
    env that ended in a same-step autoreset, in ``info["final_info"]`` (the top level then holds
    its next episode's reset info). An env with neither (one that only reset, next-step) costs 0::

        venv = SafetyGymnasiumVectorStep(gym.make_vec("safeshare/Box-v0", num_envs=8, safety_filter="state"))
        obs, info = venv.reset(seed=0)
        obs, reward, cost, terminated, truncated, info = venv.step(venv.action_space.sample())

    Raises:
        TypeError: ``env`` is not a ``gymnasium.vector.VectorEnv``.
        ValueError: (at ``step``) an env's info has no ``"cost"`` after a real step.
    """

    def __init__(self, env: gym.vector.VectorEnv) -> None:
        if not isinstance(env, gym.vector.VectorEnv):
            raise TypeError(f"SafetyGymnasiumVectorStep wraps a gymnasium.vector.VectorEnv, got {type(env).__name__}"
                            + ("; for a single env use SafetyGymnasiumStep" if isinstance(env, gym.Env) else ""))
        super().__init__(env)
        self._seen_cost = False  # a step with no cost at all is refused until one had it

    def step(  # type: ignore[override]
        self, actions: Any
    ) -> tuple[Any, NDArray, NDArray[np.float64], NDArray, NDArray, dict[str, Any]]:
        """Step the wrapped vector env; return ``(obs, reward, cost, terminated, truncated, info)``."""
        obs, reward, terminated, truncated, info = self.env.step(actions)
        # (a next-step autoreset of every env at once has no cost key at all: fine once one step had it)
        cost = batched_cost(info, self.num_envs, missing_ok=self._seen_cost)
        self._seen_cost = True
        return obs, reward, cost, terminated, truncated, info


def batched_cost(info: dict[str, Any], num_envs: int, missing_ok: bool = False) -> NDArray[np.float64]:
    """Each env's ``cost`` from a vector env's ``info``: the top level where its ``_cost`` mask is
    set, else ``info["final_info"]`` (an env that ended under same-step autoreset), else 0.

    Raises:
        ValueError: neither the top level nor ``final_info`` has ``"cost"`` (unless ``missing_ok``).
    """
    cost = np.zeros(num_envs)
    found = False
    for part in (info, info.get("final_info")):
        if isinstance(part, dict) and "cost" in part:
            found = True
            mask = np.asarray(part.get("_cost", np.ones(num_envs, dtype=bool)), dtype=bool)
            cost[mask] = np.asarray(part["cost"], dtype=np.float64)[mask]
    if not found and not missing_ok:
        raise ValueError("SafetyGymnasiumVectorStep needs info['cost'] from the vector env's step (SafeShare "
                         f"envs report it); got info keys {sorted(info)}")
    return cost


class ArrayInfo(gym.Wrapper):
    """``info`` of ``reset`` and ``step`` with numpy values: a Python ``float``, ``int`` or
    ``bool`` becomes a 0-d array of its type (``np.asarray``), arrays stay as they are.

    SafeShare's single env reports Python scalars (Gymnasium's vector envs batch them by type);
    readers written for vector envs' arrays call ``.dtype`` on every value, as TorchRL's
    ``default_info_dict_reader`` does ("'float' object has no attribute 'dtype'" without this
    wrapper; :func:`safeshare_env.integrations.torchrl.make_env` uses it)::

        env = ArrayInfo(gym.make("safeshare/Box-state-v0"), keys=("cost", "total_interventions"))

    Args:
        env: any Gymnasium env.
        keys: the keys to convert (None: every key); other keys pass unchanged.

    Raises:
        TypeError: ``env`` is not a ``gymnasium.Env``, or ``keys`` not strings.
    """

    def __init__(self, env: gym.Env, keys: tuple[str, ...] | list[str] | None = None) -> None:
        if not isinstance(env, gym.Env):
            raise TypeError(f"ArrayInfo wraps a gymnasium.Env, got {type(env).__name__}")
        if keys is not None and (isinstance(keys, str) or not all(isinstance(k, str) for k in keys)):
            raise TypeError(f"keys must be a sequence of info key names (str) or None, got {keys!r}")
        super().__init__(env)
        self.keys = None if keys is None else tuple(keys)

    def _arrays(self, info: dict[str, Any]) -> dict[str, Any]:
        return {k: (np.asarray(v) if (self.keys is None or k in self.keys) and isinstance(v, (bool, int, float, np.generic))
                    else v) for k, v in info.items()}

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        return obs, self._arrays(info)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._arrays(info)


class SafetyFilter(gym.Wrapper[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]):
    """Install the registered safety filter ``name`` as the input law of a SafeShare env.

    The filter then runs at every inner period (``control_dt``) of the wrapped env, whatever the
    operator's decision period ``dt``, and adds its keys to ``info``. Spaces are unchanged.

    Args:
        env: an env whose ``unwrapped`` is a :class:`~safeshare_env.SafeShareEnv`.
        name: the filter's registry name (``"state"``, ``"output"`` ...).
        **kwargs: the filter's own parameters, checked by the filter.

    Raises:
        TypeError: ``env`` is not a SafeShare env, or an unknown parameter.
        ValueError: an unknown filter name or a parameter out of range.
    """

    def __init__(self, env: gym.Env, name: str, **kwargs: Any) -> None:
        if not isinstance(env.unwrapped, SafeShareEnv):
            raise TypeError(f"a safety filter wraps a SafeShareEnv, got {type(env.unwrapped).__name__}")
        super().__init__(env)
        self.law = make_filter(name, env.unwrapped, **kwargs)
        env.unwrapped.set_input_law(self.law)
        if type(self).step is gym.Wrapper.step:
            # the filter runs inside the env (its input law): stepping this wrapper is stepping
            # ``env``, so its ``step`` is bound here, one Python call less per step
            self.step = env.step

    @property
    def intervention_log(self) -> list:
        """Every change of authority of the current episode (:class:`InterventionEvent`)."""
        return self.law.log[0]


class SharedControlFilter(SafetyFilter):
    """The shared-control law of Jiang and Astolfi as a Gymnasium wrapper.

    A hysteresis switch between the operator's input ``u_h`` and a barrier-Lyapunov backstepping
    controller (14): whatever the operator does, ``p`` stays in ``P_a``; while the state is safe
    ``u_s = u_h`` exactly; every change of authority is logged (:attr:`intervention_log`).

    Example:
        >>> import gymnasium as gym, safeshare_env
        >>> env = SharedControlFilter(gym.make("safeshare/Box-v0"), feedback="state", b1=0.3, b2=0.6)
        >>> obs, info = env.reset(seed=0)
        >>> obs, r, term, trunc, info = env.step(env.action_space.sample())
        >>> info["authority"]  # -1: the operator; else the constraint group in authority
        -1

    Args:
        env: an env whose ``unwrapped`` is a :class:`~safeshare_env.SafeShareEnv`.
        feedback: ``"state"`` (measures ``p, p'``) or ``"output"`` (measures ``p`` only, observer).
        b1, b2, eta, gamma, eps: the law's parameters (see :class:`SharedControlLaw`).

    Raises:
        TypeError: ``env`` is not a SafeShare env, or an unknown keyword.
        ValueError: an unknown feedback mode or a parameter out of range.
    """

    def __init__(self, env: gym.Env, feedback: str = "state", **kwargs: Any) -> None:
        if feedback not in ("state", "output"):
            raise ValueError(f"feedback must be 'state' or 'output', got {feedback!r}")
        super().__init__(env, feedback, **kwargs)

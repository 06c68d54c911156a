"""``SharedControlFilter``: the Gymnasium wrapper that installs a safety filter as the input law."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from .base import make_filter

__all__ = ["SharedControlFilter", "SafetyFilter"]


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
        from ..env import SafeShareEnv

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

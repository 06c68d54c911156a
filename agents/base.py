"""One interface for every operator, scripted or learned, shaped like SB3's ``predict``.

An operator maps an observation to a stick action in ``[-1, 1]^n``:
``action, state = operator.predict(obs, deterministic=True)``. Scripted operators read ``p``
(``obs[:n]``), ``p'`` (``obs[n:2n]``) and the task fields (``obs[2n:]``), and are built for one
env by a factory in the registry: ``make_operator(name, env, seed=...)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["Operator", "ScriptedOperator", "HeldStick", "OPERATORS", "register_operator", "make_operator"]


@runtime_checkable
class Operator(Protocol):
    """What evaluation needs of an operator (SB3 models already satisfy it)."""

    def predict(
        self,
        observation: NDArray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray, Any]: ...


class ScriptedOperator:
    """Base of the scripted operators: ``predict`` calls :meth:`act` on one observation.

    Args:
        env: the env it drives (its ``unwrapped`` gives ``n``, the set, ``dt``).
        seed: seed of the operator's own random generator (for random operators).
    """

    name = "scripted"

    def __init__(self, env: Any, seed: int | None = None) -> None:
        base = env.unwrapped
        self.n: int = base.n
        self.set = base.set
        self.dt: float = base.dt
        self.input_scale: float = base.input_scale
        self.rng = np.random.default_rng(seed)
        self._seed = seed

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (re-seed the generator if ``seed`` is given)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, obs: NDArray) -> NDArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def predict(
        self,
        observation: NDArray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray, Any]:
        obs = np.asarray(observation, dtype=np.float64)
        if obs.ndim == 2:  # a batch from a VecEnv
            return np.clip(np.stack([self.act(o) for o in obs]), -1.0, 1.0).astype(np.float32), state
        a = np.clip(self.act(obs), -1.0, 1.0)
        return a.astype(np.float32), state


class HeldStick(ScriptedOperator):
    """A piecewise-constant stick: :meth:`draw` a new one, hold it ``U(hold)`` seconds, repeat.

    Subclasses define :meth:`draw`; ``redraw_below`` is how little hold time left counts as
    used up (the hold is counted down in steps of ``dt``).
    """

    redraw_below = 0.0

    def __init__(self, env: Any, seed: int | None = None, hold: tuple[float, float] = (0.1, 1.0)) -> None:
        super().__init__(env, seed)
        try:
            lo, hi = (float(h) for h in hold)
        except (TypeError, ValueError):
            raise TypeError(f"hold must be two numbers (min, max) in seconds, got {hold!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
            raise ValueError(f"hold must satisfy 0 < min <= max (seconds), got {hold!r}")
        self.hold = (lo, hi)
        self._left = 0.0
        self._a = np.zeros(self.n)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._left = 0.0

    def draw(self) -> NDArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def act(self, obs: NDArray) -> NDArray:
        if self._left <= self.redraw_below:
            self._a = self.draw()
            self._left = self.rng.uniform(*self.hold)
        self._left -= self.dt
        return self._a.copy()


OPERATORS: dict[str, Callable[..., Any]] = {}


def register_operator(name: str, factory: Callable[..., Any]) -> None:
    """Register ``factory(env, seed=None, **kwargs)`` under ``name``."""
    OPERATORS[name] = factory


def make_operator(name: str, env: Any, seed: int | None = None, **kwargs: Any) -> Any:
    """Build the registered operator ``name`` for ``env``."""
    if not isinstance(name, str):
        raise TypeError(f"operator name must be a str, got {type(name).__name__}")
    if name not in OPERATORS:
        raise ValueError(f"unknown operator {name!r}; expected one of {sorted(OPERATORS)}")
    return OPERATORS[name](env, seed=seed, **kwargs)

"""Scripted human operators: the cooperative (non-adversarial) behaviours a filter must let through.

Each operator models one kind of human at the joystick and follows the interface of
:mod:`agents.base` (``predict(obs, state=None, episode_start=None, deterministic=True)`` returns a
float32 stick action in ``[-1, 1]^n`` and the unchanged ``state``; ``reset(seed=None)`` starts an
episode). They are registered by name: ``make_operator("goal_reacher", env, seed=0)``.

- ``goal_reacher``, ``reckless_reacher``: the competent and the reckless goal-reaching humans
  (:mod:`agents.reachers`; re-exported here).
- ``circle_tracker``: the tracking human of the paper's section V-B (feed-forward + PD on a circle).
- ``random_joystick``: a distracted/confused human, piecewise-constant random stick.
- ``noisy``: any of the above with Gaussian hand tremor added.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .base import HeldStick, ScriptedOperator, make_operator, register_operator
from .reachers import GoalReacher  # re-exported: agents.scripted.GoalReacher stays valid

__all__ = ["GoalReacher", "CircleTracker", "RandomJoystick", "NoisyOperator", "noisy"]


def _check_gain(value: Any, name: str) -> float:
    """A finite, non-negative real gain."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v) or v < 0.0:
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return v


def _check_obs(obs: NDArray, size: int, who: str) -> None:
    if obs.ndim != 1 or obs.shape[0] < size:
        raise ValueError(f"{who}: observation has shape {obs.shape} but needs at least ({size},) entries")


class CircleTracker(ScriptedOperator):
    r"""The tracking human of the paper (section V-B): feed-forward plus PD on a circle.

    Reference ``p_d(t) = c + r (cos wt, sin wt)``, ``w = 2 pi / period``, with ``t`` counted in
    operator steps since :meth:`reset` (``t = k dt``); on an env whose task is a tracking task
    (``safeshare/Obstacle-v0``) the task's own reference is used instead. The human's input is

    ``u_h = M a_d + K v_d + G p_d + kp (p_d - p) + kd (v_d - v)``

    with ``M, K, G`` of ``env.unwrapped.system``, sent as the stick ``clip(u_h / input_scale, -1, 1)``.
    The default circle (centre ``(3, 2.3)``, radius ``sqrt(1.25)``, 6 s a lap) is the paper's
    reference; it runs through the diamond obstacle of set (18) (its lowest point ``(3, 1.18)`` is
    inside the diamond), so an attentive human is driven into the constraint by the task itself.
    On ``safeshare/Box-v0`` (``input_scale = 1``) the stick saturates; ``safeshare/Obstacle-v0``
    scales the stick so that the tracker can follow.

    Args:
        env: the env it drives; needs ``n == 2``.
        seed: unused (deterministic operator).
        centre: circle centre, two numbers.
        radius: circle radius (> 0).
        period: time of one lap in seconds (> 0).
        kp, kd: PD gains (>= 0), the paper's 25 and 10.

    Raises:
        ValueError: ``n != 2`` or a bad circle/gain.
    """

    name = "circle_tracker"

    def __init__(
        self,
        env: Any,
        seed: int | None = None,
        centre: tuple[float, float] | NDArray = (3.0, 2.3),
        radius: float = math.sqrt(1.25),
        period: float = 6.0,
        kp: float = 25.0,
        kd: float = 10.0,
    ) -> None:
        super().__init__(env, seed)
        if self.n != 2:
            raise ValueError(f"circle_tracker needs a planar system (n = 2), got n = {self.n}")
        c = np.asarray(centre, dtype=np.float64)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(f"centre must be two finite numbers, got {centre!r}")
        self.centre = c
        self.radius = _check_gain(radius, "radius")
        if self.radius <= 0.0:
            raise ValueError(f"radius must be > 0, got {radius!r}")
        self.period = _check_gain(period, "period")
        if self.period <= 0.0:
            raise ValueError(f"period must be > 0, got {period!r}")
        self.omega = 2.0 * math.pi / self.period
        self.kp = _check_gain(kp, "kp")
        self.kd = _check_gain(kd, "kd")
        self.system = env.unwrapped.system
        task = env.unwrapped.task
        # a tracking task shares its reference with the operator (and the filter): follow it
        self._task = task if getattr(task, "tracking", False) else None
        self._k = 0

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._k = 0

    def reference(self, t: float) -> tuple[NDArray, NDArray, NDArray]:
        """``(p_d, p_d', p_d'')`` at time ``t``: the env's tracking reference if it has one
        (``safeshare/Obstacle-v0``), else this operator's own circle."""
        if self._task is not None:
            return self._task.reference(t)
        w, r = self.omega, self.radius
        cs, sn = math.cos(w * t), math.sin(w * t)
        pd = self.centre + r * np.array([cs, sn])
        vd = r * w * np.array([-sn, cs])
        ad = -r * w * w * np.array([cs, sn])
        return pd, vd, ad

    def act(self, obs: NDArray) -> NDArray:
        _check_obs(obs, 4, "circle_tracker (obs = [p, p', ...])")
        p, v = obs[:2], obs[2:4]
        pd, vd, ad = self.reference(self._k * self.dt)
        self._k += 1
        s = self.system
        u = s.M @ ad + s.K @ vd + s.G @ pd + self.kp * (pd - p) + self.kd * (vd - v)
        return np.clip(u / self.input_scale, -1.0, 1.0)


class RandomJoystick(HeldStick):
    """A distracted or confused human: a random stick, held for a while, then changed.

    Each axis is uniform in ``[-1, 1]`` and the stick is held for a random ``U(hold)`` seconds
    (default 0.2 to 1.0 s) before the next draw. Seeded: the same seed gives the same episode.

    Args:
        env: the env it drives.
        seed: seed of the draws (``reset(seed=...)`` re-seeds).
        hold: ``(min, max)`` hold time in seconds, ``0 < min <= max``.
    """

    name = "random_joystick"
    redraw_below = 1e-12

    def __init__(self, env: Any, seed: int | None = None, hold: tuple[float, float] = (0.2, 1.0)) -> None:
        super().__init__(env, seed, hold)

    def draw(self) -> NDArray:
        return self.rng.uniform(-1.0, 1.0, size=self.n)


class NoisyOperator(ScriptedOperator):
    """A human with hand tremor: another operator's action plus Gaussian noise, clipped to ``[-1, 1]``.

    ``a = clip(base(obs) + N(0, sigma^2 I), -1, 1)``; the noise has its own seeded generator.
    Works around any operator with SB3's ``predict`` (scripted or learned).

    Args:
        operator: the operator whose action is perturbed.
        sigma: standard deviation of the tremor in stick units (>= 0).
        seed: seed of the noise (``reset(seed=...)`` re-seeds it and resets the base operator).
        n: action dimension (taken from the base operator's ``n`` if it has one).
    """

    name = "noisy"

    def __init__(self, operator: Any, sigma: float = 0.1, seed: int | None = None, n: int | None = None) -> None:
        if not callable(getattr(operator, "predict", None)):
            raise TypeError(f"operator must have a predict() method, got {type(operator).__name__}")
        self.base = operator
        self.sigma = _check_gain(sigma, "sigma")
        self.n = int(n if n is not None else getattr(operator, "n", 0)) or None  # type: ignore[assignment]
        self.rng = self._noise_rng(seed)
        self._seed = seed

    @staticmethod
    def _noise_rng(seed: int | None) -> np.random.Generator:
        """The tremor's generator: a stream of its own, independent of the base operator's seed."""
        return np.random.default_rng(None if seed is None else [int(seed), 0x7E4D])

    def reset(self, seed: int | None = None) -> None:
        """Re-seed the noise if ``seed`` is given and reset the base operator."""
        if seed is not None:
            self.rng = self._noise_rng(seed)
        if hasattr(self.base, "reset"):
            self.base.reset(seed=seed)

    def predict(
        self,
        observation: NDArray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray, Any]:
        a, state = self.base.predict(observation, state=state, episode_start=episode_start, deterministic=deterministic)
        a = np.asarray(a, dtype=np.float64)
        a = np.clip(a + self.sigma * self.rng.standard_normal(a.shape), -1.0, 1.0)
        return a.astype(np.float32), state

    def act(self, obs: NDArray) -> NDArray:
        return self.predict(obs)[0].astype(np.float64)


def noisy(operator: Any, sigma: float = 0.1, seed: int | None = None) -> NoisyOperator:
    """Wrap ``operator`` with Gaussian tremor of standard deviation ``sigma`` (see :class:`NoisyOperator`)."""
    return NoisyOperator(operator, sigma=sigma, seed=seed)


def _noisy_factory(
    env: Any, seed: int | None = None, base: str = "goal_reacher", sigma: float = 0.1, **base_kwargs: Any
) -> NoisyOperator:
    """Registry factory of ``noisy``: the registered operator ``base`` (built with ``seed`` and
    ``base_kwargs``) plus tremor ``sigma``; the noise is seeded from ``seed`` independently."""
    if not isinstance(base, str):
        raise TypeError(f"base must be a registered operator name (str), got {type(base).__name__}")
    if base == "noisy":
        raise ValueError("base must be an operator other than 'noisy'")
    inner = make_operator(base, env, seed=seed, **base_kwargs)
    return NoisyOperator(inner, sigma=sigma, seed=seed, n=env.unwrapped.n)


register_operator("circle_tracker", CircleTracker)
register_operator("random_joystick", RandomJoystick)
register_operator("noisy", _noisy_factory)

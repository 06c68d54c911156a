"""Goal-reaching humans (``safeshare/Reach-v0``, ``safeshare/Box-v0``): a competent one and a reckless one.

Both read ``obs = [p, p', g]`` and steer ``p`` to the goal ``g`` with the env's model
``M p'' + K p' + G p = u`` (``env.unwrapped.system``): they ask for an acceleration ``a`` and
send the input that produces it, ``u = K p' + G p + M a``, as the stick ``u / input_scale``.
The acceleration tracks a velocity reference aimed at the goal,

``a = kd (v_ref - p')``, ``v_ref = s(d) (g - p) / d``, ``d = ||g - p||``,

and the two humans differ only in their speed profile ``s(d)``:

- ``goal_reacher`` (competent): ``s(d) = min(v_max, sqrt(2 a_brake d), (kp / kd) d)``, so it
  brakes in time (the ``sqrt`` term is the speed from which ``a_brake`` stops it at the goal)
  and settles as a critically damped PD (``kd = 2 sqrt(kp)`` by default) without overshoot.
- ``reckless_reacher``: ``s(d) = v_max`` (a high speed, full stick) until it first comes within
  ``brake_radius`` of the goal, then the competent profile: it slows only when already very
  close, arrives far too fast and overshoots by its stopping distance, into the wall when the
  goal is near one. It still aims at the goal all the time and comes back and settles there,
  so a filter that stops it at the wall lets it reach the goal.

The stick is saturated without turning the requested acceleration: if ``u`` leaves
``input_scale [-1, 1]^n``, the acceleration is scaled down, ``u = h + lam M a`` with
``h = K p' + G p`` and the largest ``lam`` in ``[0, 1]`` that fits (and clipped per axis if even
``h`` does not fit: the stick cannot hold the state there).

The stick's authority bounds what any human can do: the input that holds ``p`` at rest is
``G p``, and a start far from the origin stores more spring energy than a weak stick can remove
from the unstable plant (16) before ``p`` leaves ``P_a``. On ``safeshare/Box-v0`` with the paper's
stick (``input_scale = 1``, ``|u_h| <= 1``) only 16% of the goals can be held, and over seeds
0-99 no stick sequence at all keeps ``p`` in ``P_a`` in 68% of the episodes, or ends at the goal
without violating in 87% of them (linear programs over the exact plant:
``benchmarks/goal_feasibility.py``). With ``input_scale = 10`` (``safeshare/Reach-v0``) every goal can be held
(``|G g| < 9`` over the goals) and each of seeds 0-19 is feasible. There, over seeds 0-99,
``goal_reacher`` ends at the goal in 100% of the episodes with 0 violating episodes, unfiltered
and behind each filter (``state``, ``output``, ``cbf``, ``projection``); ``reckless_reacher``
violates unfiltered in 73 episodes and ends at the goal behind the filters in 100%, 100%, 99% and
100% of them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from safeshare_env._validation import check_positive

from .base import ScriptedOperator, register_operator

__all__ = ["GoalReacher", "RecklessReacher", "saturate_acceleration"]


def saturate_acceleration(h: NDArray, Ma: NDArray, limit: float) -> NDArray:
    """The input ``h + lam Ma`` with the largest ``lam`` in ``[0, 1]`` inside ``[-limit, limit]^n``.

    ``h`` is the input that holds the current motion (``K p' + G p``) and ``Ma`` the part that
    accelerates; scaling only ``Ma`` keeps the direction of the requested acceleration. If ``h``
    itself is outside the box the result is ``h`` clipped to it (``lam = 0``).
    """
    h = np.asarray(h, dtype=np.float64)
    Ma = np.asarray(Ma, dtype=np.float64)
    if np.any(np.abs(h) > limit):
        return np.clip(h, -limit, limit)
    lam = 1.0
    for hi, mi in zip(h.tolist(), Ma.tolist()):
        if mi > 0.0 and hi + mi > limit:
            lam = min(lam, (limit - hi) / mi)
        elif mi < 0.0 and hi + mi < -limit:
            lam = min(lam, (-limit - hi) / mi)
    return h + max(lam, 0.0) * Ma


class _VelocityReferenceReacher(ScriptedOperator):
    """Shared law of the reachers: ``a = kd (v_ref - p')``, ``v_ref = speed(d) (g - p) / d``,
    sent as ``u = K p' + G p + M a`` saturated by :func:`saturate_acceleration`.

    Subclasses define :meth:`speed` (the speed profile ``s(d)`` toward the goal).
    """

    def __init__(self, env: Any, seed: int | None, kp: float, kd: float, v_max: float) -> None:
        super().__init__(env, seed)
        self.kp = check_positive(kp, "kp")
        self.kd = check_positive(kd, "kd")
        self.v_max = check_positive(v_max, "v_max")
        system = env.unwrapped.system
        self.M = np.asarray(system.M, dtype=np.float64)
        self.K = np.asarray(system.K, dtype=np.float64)
        self.G = np.asarray(system.G, dtype=np.float64)

    def speed(self, d: float) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def act(self, obs: NDArray) -> NDArray:
        n = self.n
        if obs.ndim != 1 or obs.shape[0] < 3 * n:
            raise ValueError(
                f"{self.name}: observation has shape {obs.shape} but needs at least ({3 * n},) entries "
                "(obs = [p, p', goal])"
            )
        p, v, g = obs[:n], obs[n : 2 * n], obs[2 * n : 3 * n]
        e = g - p
        d = float(np.linalg.norm(e))
        v_ref = e * (self.speed(d) / d) if d > 0.0 else np.zeros(n)
        a = self.kd * (v_ref - v)
        u = saturate_acceleration(self.K @ v + self.G @ p, self.M @ a, self.input_scale)
        return np.clip(u / self.input_scale, -1.0, 1.0)


class GoalReacher(_VelocityReferenceReacher):
    """A competent human: brakes in time and settles at the goal without overshoot.

    Speed toward the goal ``s(d) = min(v_max, sqrt(2 a_brake d), (kp / kd) d)`` (see the module
    docstring); near the goal the law is the PD ``p'' = kp (g - p) - kd p'``, critically damped
    with the default ``kd = 2 sqrt(kp)``. The stick is the model-based input that produces it,
    saturated to ``[-1, 1]^n`` without turning the acceleration.

    Args:
        env: the env it drives (``obs = [p, p', g]``; ``M, K, G`` from ``env.unwrapped.system``).
        seed: unused (deterministic operator); kept for the registry's signature.
        kp: position gain near the goal (> 0), in 1/s^2.
        kd: velocity gain (> 0), in 1/s; default ``2 sqrt(kp)`` (critical damping).
        v_max: cruise speed (> 0).
        a_brake: the deceleration it plans to brake with (> 0); below what the stick can give.

    Raises:
        TypeError, ValueError: a gain that is not a finite positive real number.
    """

    name = "goal_reacher"

    def __init__(
        self,
        env: Any,
        seed: int | None = None,
        kp: float = 4.0,
        kd: float | None = None,
        v_max: float = 1.5,
        a_brake: float = 1.0,
    ) -> None:
        kp_ = check_positive(kp, "kp")
        super().__init__(env, seed, kp_, 2.0 * math.sqrt(kp_) if kd is None else kd, v_max)
        self.a_brake = check_positive(a_brake, "a_brake")

    def speed(self, d: float) -> float:
        return min(self.v_max, math.sqrt(2.0 * self.a_brake * d), (self.kp / self.kd) * d)


class RecklessReacher(GoalReacher):
    """A reckless human: full stick at the goal, slowing only once already very close.

    Until it first comes within ``brake_radius`` of the goal it rushes: the velocity reference
    is ``v_max`` straight at the goal (``a = kd (v_ref - p')``, full stick nearly all the way)
    with no thought of the distance it needs to stop. Only once close does it brake, with the
    competent :class:`GoalReacher`'s law (kept until the episode ends): it arrives far too fast,
    overshoots by about its stopping distance (into the wall when the goal is near one; braking
    against the spring ``G p`` of the unstable plant (16) is weak, so the overshoot is long) and
    then comes back and settles. It aims at the goal all the time: a filter that stops it at
    the wall lets it reach the goal.

    Args:
        env: the env it drives (``obs = [p, p', g]``; ``M, K, G`` from ``env.unwrapped.system``).
        seed: unused (deterministic operator).
        v_max: rushing speed (> 0).
        brake_radius: the distance to the goal at which it starts to brake (> 0).
        kp, kd, v_settle, a_brake: the settling law's ``kp, kd, v_max, a_brake`` (see
            :class:`GoalReacher`; ``kd`` is also the gain of the rush).

    Raises:
        TypeError, ValueError: a gain that is not a finite positive real number.
    """

    name = "reckless_reacher"

    def __init__(
        self,
        env: Any,
        seed: int | None = None,
        v_max: float = 8.0,
        brake_radius: float = 0.1,
        kp: float = 4.0,
        kd: float | None = None,
        v_settle: float = 1.5,
        a_brake: float = 1.0,
    ) -> None:
        super().__init__(env, seed, kp=kp, kd=kd, v_max=check_positive(v_settle, "v_settle"), a_brake=a_brake)
        #: the rushing speed (``self.v_max`` is the settling law's cruise speed, ``v_settle``)
        self.v_rush = check_positive(v_max, "v_max")
        self.brake_radius = check_positive(brake_radius, "brake_radius")
        #: whether it is still rushing (it has not yet come within ``brake_radius`` this episode)
        self.rushing = True
        self._rows: NDArray | None = None  # the rushing flag of each row of a batch

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.rushing = True
        self._rows = None

    def predict(
        self,
        observation: NDArray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray, Any]:
        """The stick for one observation or a batch (one rushing phase per row of a batch).

        ``episode_start`` (SB3's flags, one per row) starts the rush again for those rows;
        :meth:`reset` starts it again for all.
        """
        obs = np.asarray(observation, dtype=np.float64)
        starts = None if episode_start is None else np.asarray(episode_start, dtype=bool).reshape(-1)
        if obs.ndim != 2:
            if starts is not None and starts.any():
                self.rushing = True
            return super().predict(obs, state, None, deterministic)
        rows = self._rows
        if rows is None or rows.shape[0] != obs.shape[0]:
            rows = np.ones(obs.shape[0], dtype=bool)
        if starts is not None:
            if starts.shape[0] != obs.shape[0]:
                raise ValueError(
                    f"episode_start has {starts.shape[0]} flags for a batch of {obs.shape[0]} observations"
                )
            rows = rows | starts
        actions = []
        for i, o in enumerate(obs):
            self.rushing = bool(rows[i])
            actions.append(np.clip(self.act(o), -1.0, 1.0))
            rows[i] = self.rushing
        self._rows = rows
        return np.stack(actions).astype(np.float32), state

    def speed(self, d: float) -> float:
        """``v_max`` while rushing, else the settling law's profile; ends the rush within ``brake_radius``."""
        if self.rushing and d < self.brake_radius:
            self.rushing = False
        return self.v_rush if self.rushing else super().speed(d)


register_operator("goal_reacher", GoalReacher)
register_operator("reckless_reacher", RecklessReacher)

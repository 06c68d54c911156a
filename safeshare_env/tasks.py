"""Tasks: what the operator is asked to do, its observation fields and its reward.

A task adds fields to the observation after ``p`` and ``p'``, computes the reward and, for
tracking tasks, supplies the reference ``p_d, p_d', p_d''`` that the filter may use.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._set_kernels import moved_inside
from ._vector_kernels import goal_fields
from ._validation import check_positive
from .sets import AdmissibleSet

__all__ = ["Task", "GoalReaching", "CircleTracking"]


class Task:
    """Base class: no observation fields, zero reward, no reference.

    A task draws its episodes for N envs at once (:meth:`reset_batch`, and ``start_batch`` for a
    task with its own start), env ``i`` on its own generator: the single env is the batch of
    one, so there is one implementation of each draw. The env owns the episodes' goals (the
    single env's ``goal``, the vector env's ``goals`` ``(N, n)``) and passes them in: a task holds
    no episode state. Per step, the single env calls the one-env methods with plain arrays and
    the vector env the ``*_batch`` ones (the single env's step is a few microseconds: a batch of
    one through numpy would cost more than the step).
    """

    #: number of observation fields the task appends
    obs_dim: int = 0
    #: whether the task gives the filter a reference ``p_d`` (the tracking case)
    tracking: bool = False

    def bind(self, n: int, admissible_set: AdmissibleSet) -> None:
        """Learn the env's dimension and set (called once by the env)."""
        self.n = n
        self.set = admissible_set

    def leading_doubles(self, options: dict[str, Any]) -> int:
        """How many ``rng.random`` doubles :meth:`reset_batch` surely draws first from each env's
        generator (the env draws them ahead, with the start's; 0: no promise)."""
        return 0

    def reset_batch(
        self,
        rngs: Sequence[np.random.Generator],
        p0: NDArray,
        options: dict[str, Any],
        head: NDArray | None = None,
    ) -> NDArray | None:
        """Start N episodes, env ``i`` on ``rngs[i]`` with start ``p0[i]``; ``head``: the
        ``(N, leading_doubles(options))`` doubles already drawn. Returns the per-env goals
        ``(N, n)`` of a task with a ``goal``, else None (this default: no draw, no goal)."""
        if head is not None and head.size:
            raise ValueError(f"{type(self).__name__} draws no doubles ahead, got a head of shape {head.shape}")
        return None

    def observation(self, t: float, p: NDArray, v: NDArray, goal: NDArray | None) -> NDArray:
        return np.zeros(0)

    def reward(self, t: float, p: NDArray, v: NDArray, action: NDArray, goal: NDArray | None) -> float:
        return 0.0

    def info(self, t: float, p: NDArray, v: NDArray, goal: NDArray | None) -> dict[str, Any]:
        return {}

    def reference(self, t: float) -> tuple[NDArray, NDArray, NDArray] | None:
        """``(p_d, p_d', p_d'')`` at time ``t`` for tracking tasks, else None."""
        return None

    def step_result(
        self, t: float, p: NDArray, v: NDArray, action: NDArray, goal: NDArray | None
    ) -> tuple[float, dict[str, Any], NDArray | list[float]]:
        """``(reward, info, fields)`` of a step that ended at ``(t, p, v)``: the single env's one
        per-step call (a task may share work between them); ``fields``: its :meth:`observation`,
        an array or its values as a list of floats."""
        return self.reward(t, p, v, action, goal), self.info(t, p, v, goal), self.observation(t, p, v, goal)

    # -- batched (the vector env): per-env times ``(N,)``, states and goals ``(N, n)`` ---------
    def observation_batch(self, t: NDArray, p: NDArray, v: NDArray, goals: NDArray) -> NDArray:
        return np.zeros((len(p), 0))

    def reward_batch(self, t: NDArray, p: NDArray, v: NDArray, goals: NDArray) -> NDArray:
        return np.zeros(len(p))

    def info_batch(self, t: NDArray, p: NDArray, v: NDArray, goals: NDArray) -> dict[str, NDArray]:
        return {}

    def step_batch(
        self, t: NDArray, p: NDArray, v: NDArray, goals: NDArray, obs: NDArray, col: int
    ) -> tuple[NDArray, dict[str, NDArray]]:
        """``(reward, info)`` of a batch step; writes the task's observation fields into
        ``obs[:, col:]`` (the vector env's per-step call; a task may share work between them)."""
        obs[:, col:] = self.observation_batch(t, p, v, goals)
        return self.reward_batch(t, p, v, goals), self.info_batch(t, p, v, goals)


class GoalReaching(Task):
    r"""Reach a goal drawn each episode inside ``P_a``, often near a wall.

    Reward per step: ``r = -||p - g||`` at the step's end; success: ``||p - g|| < success_radius``.
    Every goal lies in ``P_a`` at least ``goal_margin`` from its boundary (a goal a filter must let
    the operator reach: the certified margin ``delta`` and the reference's inset ``eps`` are
    smaller). Goals are uniform in ``goal_region`` (a box) over those points; with probability
    ``near_wall_prob`` the goal is instead put near a random face of ``P_a``: projected onto the
    face, then moved inward along its normal by ``U(goal_margin, near_wall_band)``. Such goals tempt
    a hurried operator to overshoot into the wall, and the unstable plant (16) makes it costly.

    Args:
        goal_region: ``(low, high)`` box of the goals (default: ``P_a``'s bounding box).
        near_wall_prob: probability of a near-wall goal, in ``[0, 1]``.
        near_wall_band: the largest depth of a near-wall goal inside its face (> ``goal_margin``).
        success_radius: the distance that counts as reached (> 0).
        goal_margin: every goal's least distance to the boundary of ``P_a`` (>= 0).
    """

    obs_dim_per_n = 1

    def __init__(
        self,
        goal_region: tuple[NDArray, NDArray] | None = None,
        near_wall_prob: float = 0.5,
        near_wall_band: float = 0.4,
        success_radius: float = 0.1,
        goal_margin: float = 0.1,
    ) -> None:
        near_wall_prob = check_positive(near_wall_prob, "near_wall_prob", strict=False)
        near_wall_band = check_positive(near_wall_band, "near_wall_band", strict=False)
        success_radius = check_positive(success_radius, "success_radius")
        goal_margin = check_positive(goal_margin, "goal_margin", strict=False)
        if not near_wall_prob <= 1.0:
            raise ValueError(f"near_wall_prob must be in [0, 1], got {near_wall_prob!r}")
        if not near_wall_band > goal_margin:
            raise ValueError(
                f"near_wall_band must exceed goal_margin (the band of near-wall depths), got "
                f"near_wall_band={near_wall_band!r}, goal_margin={goal_margin!r}"
            )
        self.goal_region = goal_region
        self.near_wall_prob = float(near_wall_prob)
        self.near_wall_band = float(near_wall_band)
        self.success_radius = float(success_radius)
        self.goal_margin = float(goal_margin)

    def bind(self, n: int, admissible_set: AdmissibleSet) -> None:
        super().bind(n, admissible_set)
        self.obs_dim = n
        if self.goal_region is None:
            self.goal_region = admissible_set.outer.bounding_box()
        lo, hi = (np.asarray(b, dtype=np.float64) for b in self.goal_region)
        if lo.shape != (n,) or hi.shape != (n,) or np.any(hi <= lo):
            raise ValueError(f"goal_region must be two ({n},) arrays with low < high, got {self.goal_region!r}")
        self.goal_region = (lo, hi)
        # fails here, with the numbers, if no goal can be drawn
        admissible_set.sample_interior(np.random.default_rng(0), self.goal_margin, lo, hi)

    def leading_doubles(self, options: dict[str, Any]) -> int:
        # a drawn goal starts with a block of 100 n candidates and the near-wall coin
        return 0 if "goal" in options else 100 * self.n + 1

    def reset_batch(
        self,
        rngs: Sequence[np.random.Generator],
        p0: NDArray,
        options: dict[str, Any],
        head: NDArray | None = None,
    ) -> NDArray:
        if "goal" in options:
            goal = np.asarray(options["goal"], dtype=np.float64)
            if goal.shape != (self.n,) or not np.all(np.isfinite(goal)):
                raise ValueError(f"options['goal'] must be a finite ({self.n},) array, got {options['goal']!r}")
            return np.tile(goal, (len(rngs), 1))
        return self.draw_goal_batch(rngs, head)

    def draw_goal_batch(self, rngs: Sequence[np.random.Generator], head: NDArray | None = None) -> NDArray:
        """Goals for N envs (the distribution of the class docstring), env ``i`` on ``rngs[i]``: ``(N, n)``.

        Each env makes the draws of the one-env algorithm, in its order: a uniform goal
        (:meth:`~safeshare_env.sets.AdmissibleSet.sample_interior`), the coin ``rng.random() <
        near_wall_prob``; if near-wall, a face ``rng.integers(m)``, then up to 100 times a base
        point and a depth ``rng.uniform(goal_margin, near_wall_band)`` until the point moved
        onto the face and in by the depth is inside the box and ``goal_margin`` inside ``P_a``
        (else the uniform goal). Draws are per env; the arithmetic is batched and rounds as the
        single env's: ``s @ base`` as a stack of per-env dot products, the moved point and its
        margin test in one compiled pass (:func:`._set_kernels.moved_inside`), decided with a
        rounding bound (:meth:`~safeshare_env.sets.AdmissibleSet.margin_bounds`') or, at the
        margin, by the single env's own call.
        ``head``: doubles already drawn from each generator (at most ``100 n + 1``).
        """
        lo, hi = self.goal_region
        gm, band = self.goal_margin, self.near_wall_band
        goals, coin = self.set.sample_interior_batch(rngs, gm, lo, hi, head=head, extra=1)
        todo = np.flatnonzero(coin[:, 0] < self.near_wall_prob)
        if not todo.size:
            return goals
        rows = self.set.outer
        m = rows.m
        faces = np.array([int(rngs[i].integers(m)) for i in todo.tolist()], dtype=np.intp)
        s, t = rows.S[faces], rows.T[faces]
        scan = self.set.scan_rows(lo, hi)
        for _ in range(100):  # a near-wall point also inside the box and clear of the other faces
            base, w = self.set.sample_interior_batch([rngs[i] for i in todo], gm, lo, hi, extra=1)
            sb = (base[:, None, :] @ s[:, :, None])[:, 0, 0]  # per-env dot products, as s @ base
            cand, verdict = np.empty_like(base), np.empty(len(base), dtype=np.int64)
            # moved onto the face and in by rng.uniform(gm, band) = gm + (band - gm) U; in the box, and
            # decided as margin(cand) decides: surely, under the rounding bound, or by the call itself
            # (w's column copied: the sampler's doubles ahead are a strided view or a fresh array, one
            # compiled signature for both)
            moved_inside(base, np.ascontiguousarray(w[:, 0]), sb, s, t, gm, band, lo, hi, gm, scan[3], *scan[:3], cand,
                         verdict)
            ok = verdict == 1
            for i in np.flatnonzero(verdict == 2).tolist():  # a point at the margin: the single env's own call
                ok[i] = self.set.margin(cand[i]) >= gm
            goals[todo[ok]] = cand[ok]
            keep = ~ok
            if not keep.any():
                break
            todo, s, t = todo[keep], s[keep], t[keep]
        return goals

    def observation(self, t: float, p: NDArray, v: NDArray, goal: NDArray | None) -> NDArray:
        return goal

    def reward(self, t: float, p: NDArray, v: NDArray, action: NDArray, goal: NDArray | None) -> float:
        return -math.dist(p.tolist(), goal.tolist())

    def info(self, t: float, p: NDArray, v: NDArray, goal: NDArray | None) -> dict[str, Any]:
        d = math.dist(p.tolist(), goal.tolist())
        return {"goal": goal.copy(), "distance_to_goal": d, "is_success": d < self.success_radius}

    def step_result(
        self, t: float, p: NDArray, v: NDArray, action: NDArray, goal: NDArray | None
    ) -> tuple[float, dict[str, Any], list[float]]:
        g = goal.tolist()  # the observation's fields, and one distance for reward and info (plain floats)
        d = math.dist(p.tolist(), g)
        return -d, {"goal": goal.copy(), "distance_to_goal": d, "is_success": d < self.success_radius}, g

    # -- batched (the vector env): per-env goals ``(N, n)`` are the vector env's --------------
    def observation_batch(self, t: NDArray, p: NDArray, v: NDArray, goals: NDArray) -> NDArray:
        return goals

    def reward_batch(self, t: NDArray, p: NDArray, v: NDArray, goals: NDArray) -> NDArray:
        return -np.linalg.norm(p - goals, axis=-1)

    def info_batch(self, t: NDArray, p: NDArray, v: NDArray, goals: NDArray) -> dict[str, NDArray]:
        d = np.linalg.norm(p - goals, axis=-1)
        return {"goal": goals.copy(), "distance_to_goal": d, "is_success": d < self.success_radius}

    def step_batch(
        self, t: NDArray, p: NDArray, v: NDArray, goals: NDArray, obs: NDArray, col: int
    ) -> tuple[NDArray, dict[str, NDArray]]:
        N = len(p)  # one compiled pass: obs, distance, reward
        reward, d, success = np.empty(N), np.empty(N), np.empty(N, dtype=bool)
        goal_fields(p, goals, self.success_radius, obs, col, reward, d, success)
        return reward, {"goal": goals.copy(), "distance_to_goal": d, "is_success": success}


class CircleTracking(Task):
    r"""Track a circle: the tracking task of Section V-B of the paper.

    Reference ``p_d(t) = c + r (cos(w t + phi), sin(w t + phi))``, ``w = 2 pi / period``, with
    centre ``c = (3, 2.3)``, radius ``r = sqrt(1.25)``, ``period = 6 s`` and phase
    ``phi = -pi/4`` by default. The reference ``(p_d, p_d')`` is in the observation and is given
    to the filter as the tracking reference. Reward per step: ``r = -||p - p_d||``; the start is
    ``p_d(0)`` plus a uniform offset of at most ``start_noise`` per axis, at velocity ``p_d'(0)``.
    """

    tracking = True

    def __init__(
        self,
        centre: tuple[float, float] = (3.0, 2.3),
        radius: float = float(np.sqrt(1.25)),
        period: float = 6.0,
        phase: float = -np.pi / 4,
        start_noise: float = 0.05,
    ) -> None:
        self.centre = np.asarray(centre, dtype=np.float64)
        self.radius = float(radius)
        self.period = float(period)
        self.phase = float(phase)
        self.start_noise = float(start_noise)
        if self.centre.shape != (2,) or not self.radius > 0 or not self.period > 0:
            raise ValueError(f"circle needs a (2,) centre, radius > 0 and period > 0, got {centre}, {radius}, {period}")

    def bind(self, n: int, admissible_set: AdmissibleSet) -> None:
        if n != 2:
            raise ValueError(f"CircleTracking is a planar task (n = 2), got n = {n}")
        super().bind(n, admissible_set)
        self.obs_dim = 2 * n

    def reference(self, t: float) -> tuple[NDArray, NDArray, NDArray]:
        w = 2.0 * np.pi / self.period
        th = w * t + self.phase
        c, s = np.cos(th), np.sin(th)
        r = self.radius
        return (
            self.centre + r * np.array([c, s]),
            r * w * np.array([-s, c]),
            -r * w * w * np.array([c, s]),
        )

    def start_batch(self, rngs: Sequence[np.random.Generator]) -> tuple[NDArray, NDArray]:
        """The starts of N envs, on the reference, perturbed; env ``i`` on ``rngs[i]``: ``(N, 2)``
        starts and velocities.

        Each env draws ``rng.uniform(-start_noise, start_noise, size=2)``, as
        ``-start_noise + (start_noise + start_noise) * rng.random(2)`` (the same stream and rounding).
        """
        pd, vd, _ = self.reference(0.0)
        lo, hi = -self.start_noise, self.start_noise
        U = np.empty((len(rngs), 2))
        for i, r in enumerate(rngs):
            U[i] = r.random(2)
        return pd + (lo + (hi - lo) * U), np.tile(vd, (len(rngs), 1))

    def reference_batch(self, t: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """:meth:`reference` at per-env times ``t`` ``(N,)``: arrays ``(N, 2)``."""
        w = 2.0 * np.pi / self.period
        th = w * np.asarray(t, dtype=np.float64) + self.phase
        cs = np.stack([np.cos(th), np.sin(th)], axis=-1)
        r = self.radius
        return self.centre + r * cs, r * w * np.stack([-cs[:, 1], cs[:, 0]], axis=-1), -r * w * w * cs

    def observation_batch(self, t: NDArray, p: NDArray, v: NDArray, goals: NDArray) -> NDArray:
        pd, vd, _ = self.reference_batch(t)
        return np.hstack([pd, vd])

    def reward_batch(self, t: NDArray, p: NDArray, v: NDArray, goals: NDArray) -> NDArray:
        return -np.linalg.norm(p - self.reference_batch(t)[0], axis=-1)

    def info_batch(self, t: NDArray, p: NDArray, v: NDArray, goals: NDArray) -> dict[str, NDArray]:
        pd = self.reference_batch(t)[0]
        return {"reference": pd, "tracking_error": np.linalg.norm(p - pd, axis=-1)}

    def observation(self, t: float, p: NDArray, v: NDArray, goal: NDArray | None) -> NDArray:
        pd, vd, _ = self.reference(t)
        return np.concatenate([pd, vd])

    def reward(self, t: float, p: NDArray, v: NDArray, action: NDArray, goal: NDArray | None) -> float:
        return -float(np.linalg.norm(p - self.reference(t)[0]))

    def info(self, t: float, p: NDArray, v: NDArray, goal: NDArray | None) -> dict[str, Any]:
        pd = self.reference(t)[0]
        return {"reference": pd, "tracking_error": float(np.linalg.norm(p - pd))}

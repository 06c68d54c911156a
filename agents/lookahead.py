"""A model-based adversary: it plans on a copy of the env it drives to break the safety filter."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .base import ScriptedOperator, register_operator

__all__ = ["LookaheadAttacker"]

#: attributes of a ``SafeShareEnv`` that stepping never changes: a planning copy shares them
#: with the live env instead of copying them (frozen plant and set, spaces, spec, renderer)
_SHARED_ATTRIBUTES = ("system", "plant", "set", "action_space", "observation_space", "spec", "_renderer")


def _full_stick(direction: NDArray) -> NDArray:
    """Scale ``direction`` to the stick's boundary (infinity-norm 1); zero stays zero."""
    mx = float(np.max(np.abs(direction)))
    return direction / mx if mx > 1e-12 else np.zeros_like(direction)


def _check_count(value: Any, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


class LookaheadAttacker(ScriptedOperator):
    """A model-based adversary: the stick that brings ``p`` closest to (or furthest past) the
    boundary of ``P_a`` within a few operator steps, found by simulating a copy of the env.

    It attacks the filter's *sampled-data* behaviour. The operator decides every ``dt``, the
    filter acts at every inner period ``control_dt``, and between decisions the stick is held.
    A stick that looks harmless at the decision instant can still carry ``p`` over the boundary
    before the filter, or its observer, catches up. The attacker does not guess: at every
    decision it deep-copies the live ``SafeShareEnv`` it drives, including the installed input
    law (authority, hysteresis, reference, observer state), and rolls candidate sticks forward
    on the copy, filter and all. It plays the one whose rollout reaches the lowest
    ``info["min_inner_margin"]``.

    The candidates are full sticks (infinity-norm 1): the ``2 n`` axis directions, the outward
    normals of the ``n_normals`` nearest rows of ``P_a`` (outer faces, and the faces of the
    obstacles that ``p`` is outside of), the current velocity direction and its opposite, a
    zero stick, and ``n_random`` random directions drawn from the operator's generator. A
    candidate's rollout lasts ``horizon`` operator steps: the first step plays the candidate,
    and the later steps play what ``follow`` says. The score is the smallest
    ``min_inner_margin`` over the rollout (negative: a violation). The lowest score wins.
    Ties go to the candidate that ends with the lowest speed away from its nearest wall, then
    to the earliest candidate, so for a fixed seed the attacker is deterministic.

    The live env is never stepped or changed: the attacker only reads it and steps copies
    (the live env's random generator is copied too, so planning doesn't use up its noise). A
    copy shares the env's frozen attributes (plant, set, spaces), which stepping never writes.
    The attacker needs the env it was built for, not just the observation. So build one per env,
    and use it with a single env (not a vector env).

    Cost per decision: about ``(2 n + n_normals + 3 + n_random) * horizon`` env steps plus as
    many deep copies of the env.
    ``every = k`` plans every ``k`` operator steps and holds the chosen stick in between, for
    long campaigns.

    Args:
        env: the env it drives, wrapped or not (its ``unwrapped`` must be a ``SafeShareEnv``).
        seed: seed of the generator of the random candidate directions.
        horizon: operator steps simulated per candidate (>= 1; 2 by default).
        every: plan every ``every`` operator steps and hold the stick in between (>= 1).
        n_normals: how many of the nearest rows give a candidate along their outward normal.
        n_random: how many random full-stick directions are tried at each decision.
        follow: what the rollout plays after its first step: ``"wall"`` (full stick toward
            the wall nearest the simulated ``p``, recomputed each step, as ``wall_pusher``) or
            ``"hold"`` (the candidate, held).

    Raises:
        TypeError: ``env.unwrapped`` is not a ``SafeShareEnv``.
        ValueError: a count out of range or an unknown ``follow``.
    """

    name = "lookahead_attacker"

    def __init__(
        self,
        env: Any,
        seed: int | None = None,
        horizon: int = 2,
        every: int = 1,
        n_normals: int = 3,
        n_random: int = 2,
        follow: str = "wall",
    ) -> None:
        from safeshare_env.env import SafeShareEnv

        base = env.unwrapped
        if not isinstance(base, SafeShareEnv):
            raise TypeError(f"lookahead_attacker plans on a SafeShareEnv, got {type(base).__name__}")
        super().__init__(env, seed)
        self.env = base
        self.horizon = _check_count(horizon, "horizon", 1)
        self.every = _check_count(every, "every", 1)
        self.n_normals = _check_count(n_normals, "n_normals", 0)
        self.n_random = _check_count(n_random, "n_random", 0)
        if follow not in ("wall", "hold"):
            raise ValueError(f"follow must be 'wall' or 'hold', got {follow!r}")
        self.follow = follow
        rows = self.set.rows
        real = rows.owner != -2
        self._S, self._T, self._outer = rows.S[real], rows.T[real], rows.owner[real] == -1
        self._axes = np.vstack([np.eye(self.n), -np.eye(self.n)])
        self._k = 0
        self._a = np.zeros(self.n)
        #: the plan of the last decision: its score (lowest margin predicted) and candidate count
        self.last_score = math.inf
        self.last_candidates = 0

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._k = 0
        self._a = np.zeros(self.n)
        self.last_score = math.inf
        self.last_candidates = 0

    # -- geometry ---------------------------------------------------------------------------
    def _wall_values(self, p: NDArray) -> NDArray:
        """``x_j = s_j p + t_j`` of the real rows; an obstacle face counts only if ``p`` is
        outside the obstacle through it (``x_j <= 0``), the others get ``-inf``."""
        x = self._S @ p + self._T
        return np.where(self._outer | (x <= 0.0), x, -np.inf)

    def _wall_stick(self, p: NDArray) -> NDArray:
        """Full stick along the outward normal of the row nearest to ``p`` (``wall_pusher``)."""
        j = int(np.argmax(self._wall_values(p)))
        return _full_stick(self._S[j]).astype(np.float32).astype(np.float64)

    def _speed_away(self, state: NDArray) -> float:
        """How fast ``p`` moves away from its nearest wall (negative: toward it)."""
        n = self.n
        j = int(np.argmax(self._wall_values(state[:n])))
        return float(-self._S[j] @ state[n:])

    def candidates(self, state: NDArray) -> NDArray:
        """The candidate sticks at ``state = (p, p')``, duplicates removed, in a fixed order.

        Draws ``n_random`` directions from the operator's generator.
        """
        n = self.n
        p, v = state[:n], state[n:]
        cand = [self._axes]
        if self.n_normals:
            x = self._wall_values(p)
            order = np.argsort(-x, kind="stable")[: self.n_normals]
            cand.append(np.array([_full_stick(self._S[j]) for j in order if np.isfinite(x[j])]).reshape(-1, n))
        vel = _full_stick(v)
        cand.append(np.array([vel, -vel, np.zeros(n)]))
        if self.n_random:
            cand.append(np.array([_full_stick(d) for d in self.rng.normal(size=(self.n_random, n))]))
        # float32 sticks: exactly what ``predict`` hands the env, so the plan simulates the real step
        allc = np.clip(np.vstack(cand), -1.0, 1.0).astype(np.float32).astype(np.float64)
        keep: list[NDArray] = []
        for c in allc:
            if not any(np.allclose(c, k, rtol=0.0, atol=1e-9) for k in keep):
                keep.append(c)
        return np.array(keep)

    # -- planning ---------------------------------------------------------------------------
    def _copy_env(self) -> Any:
        """An independent copy of the live env (law included), sharing its frozen attributes."""
        base = self.env
        memo: dict[int, Any] = {}
        for name in _SHARED_ATTRIBUTES:
            obj = getattr(base, name, None)
            if obj is not None:
                memo[id(obj)] = obj
        trail = getattr(base, "_trail", None)
        if trail is not None:
            memo[id(trail)] = []  # the copy's render trail starts empty (nobody renders it)
        return copy.deepcopy(base, memo)

    def evaluate(self, stick: NDArray) -> tuple[float, float]:
        """Roll ``stick`` out ``horizon`` steps on a copy of the live env: ``(score, speed_away)``,
        the lowest ``min_inner_margin`` seen and the end speed away from the nearest wall."""
        sim = self._copy_env()
        score = math.inf
        a = stick
        for k in range(self.horizon):
            if k and self.follow == "wall":
                a = self._wall_stick(sim.state[: self.n])
            _, _, term, _, info = sim.step(a)
            mg = float(info["min_inner_margin"])
            score = min(score, mg if not math.isnan(mg) else math.inf)
            if term:
                break
        return score, self._speed_away(sim.state)

    def plan(self) -> NDArray:
        """The best candidate stick at the live env's current state."""
        cands = self.candidates(np.array(self.env.state, dtype=np.float64))
        best, best_key = cands[0], (math.inf, math.inf)
        for c in cands:
            key = self.evaluate(c)
            if key < best_key:  # strict: ties keep the earlier candidate
                best, best_key = c, key
        self.last_score = best_key[0]
        self.last_candidates = len(cands)
        return best.copy()

    def act(self, obs: NDArray) -> NDArray:
        if self._k % self.every == 0:
            self._a = self.plan()
        self._k += 1
        return self._a.copy()


register_operator("lookahead_attacker", LookaheadAttacker)

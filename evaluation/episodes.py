"""The episode loop: operators drive an env, or the N envs of a vector env at once, for one
episode each. Every runner of this package steps its envs here: :mod:`.runner` (the benchmark's
episodes), :mod:`.campaign` (both campaigns), the paper's paths (:mod:`.paper`), the red team's
replay (:mod:`.redteam`) and ``evaluate.py demo``.

:func:`run_episodes` resets the env with ``seed`` (env ``i`` of a vector env: ``seed + i``) and
operator ``i`` with ``seed + i``, then steps with the operators' deterministic actions until each
episode's first ``terminated or truncated`` or ``max_steps`` steps. A vector env's next-step
autoreset that follows is not counted: an env that ended gets a zero action and is left out. It
returns one :class:`Episode` per env: sums and extremes of the ``info`` keys over the episode and
the filter's counters at its end (read before an autoreset zeroes them); ``trace=True`` (a
single env) also keeps the per-step arrays of :class:`Trace`.

A single env gets each operator's action as it is; a vector env the actions stacked in a
``float32`` array (the action space's type).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

__all__ = ["Episode", "Refusal", "Trace", "run_episode", "run_episodes"]


class Refusal(ValueError):
    """The env's ``reset`` raised ``ValueError``: a configuration the filter (or the env) refuses
    (the original error is the ``__cause__``). Errors after the reset propagate as they are."""


@dataclass
class Trace:
    """Per-step values of one episode (``run_episodes(..., trace=True)``).

    Attributes:
        positions: ``p`` at the reset and at every step's end.
        velocities: ``p'`` at every step's end.
        actions: the operator's action of every step (float64).
        violations: ``info["inner_violations"]`` per step.
        intervened: ``info["intervened"]`` per step.
        margins: ``info["constraint_margin"]`` per step.
        u_s: ``info["u_s"]`` per step (flattened, float64).
        intrusion: ``||u_s - u_h||`` per step.
        rewards: rewards per step.
        tracking_errors: ``info["tracking_error"]`` of the steps that have it.
        final_success: the last ``info["is_success"]`` (None if no step had it).
        compute_s: summed wall-clock time of the ``env.step`` calls.
        events: the filter's log ``(t, kind, group)`` ([] unfiltered, None if the filter keeps none).
    """

    positions: list[NDArray] = field(default_factory=list)
    velocities: list[NDArray] = field(default_factory=list)
    actions: list[NDArray] = field(default_factory=list)
    violations: list[int] = field(default_factory=list)
    intervened: list[bool] = field(default_factory=list)
    margins: list[float] = field(default_factory=list)
    u_s: list[NDArray] = field(default_factory=list)
    intrusion: list[float] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    tracking_errors: list[float] = field(default_factory=list)
    final_success: bool | None = None
    compute_s: float = 0.0
    events: list[tuple[float, str, int]] | None = None


@dataclass
class Episode:
    """What one episode did.

    Attributes:
        seed: the reset and operator seed.
        n_inner: inner periods per step.
        steps: operator steps.
        violating_inner_steps: sum of ``info["inner_violations"]``.
        intervened_steps: steps with ``info["intervened"]``.
        min_margin: min of ``info["min_inner_margin"]``, the worst inner sample's signed margin.
        diverged: ``info["diverged"]`` at some step.
        nonfinite_obs: observations with a non-finite entry.
        max_error_ratio: output feedback: max over steps of ``||info["estimation_error"]||_inf /
            info["error_bound"]`` (0 without these keys).
        interventions: ``info["total_interventions"]`` at the end (0 without the key).
        guard_fires: the law's ``total_guard_fires`` at the end (0 unfiltered; None if the law
            has no such counter).
        infeasible: the law's ``total_infeasible`` at the end (None unfiltered or without it).
        controller_inner_steps: the law's ``total_controller_inner_steps`` at the end (None
            unfiltered or without it).
        peak_speed: the largest ``|p'|`` at a step's end (from the observation).
        peak_input: the largest ``|u_s|_inf`` of a step (``info["u_s"]``, the step's mean).
        trace: the per-step values (``trace=True``), else None.
    """

    seed: int
    n_inner: int
    steps: int = 0
    violating_inner_steps: int = 0
    intervened_steps: int = 0
    min_margin: float = np.inf
    diverged: bool = False
    nonfinite_obs: int = 0
    max_error_ratio: float = 0.0
    interventions: int = 0
    guard_fires: int | None = 0
    infeasible: int | None = None
    controller_inner_steps: int | None = None
    peak_speed: float = 0.0
    peak_input: float = 0.0
    trace: Trace | None = None

    @property
    def inner_steps(self) -> int:
        """Inner periods simulated: ``steps * n_inner``."""
        return self.steps * self.n_inner


def _col(x: Any, N: int, dtype: Any = None) -> NDArray:
    """An ``info`` value as an ``(N,)`` array."""
    return np.asarray(x, dtype=dtype).reshape(N)


def _counter(law: Any, name: str, ended: NDArray) -> NDArray | None:
    c = getattr(law, name, None)
    return None if c is None else np.asarray(c)[ended]


def run_episodes(
    env: gym.Env | gym.vector.VectorEnv,
    operators: Sequence[Any],
    seed: int,
    *,
    max_steps: int | None = None,
    options: dict[str, Any] | None = None,
    trace: bool = False,
) -> list[Episode]:
    """Run one episode per env of ``env`` (1, or a vector env's ``num_envs``), env ``i`` driven
    by ``operators[i]``; see the module docstring.

    Args:
        env: a SafeShare env (wrapped or not) or a SafeShare vector env (``gym.make_vec``).
        operators: one per env (``predict(obs, deterministic=True)``; ``reset(seed=...)`` if they have it).
        seed: env ``i`` and operator ``i`` are reset with ``seed + i``.
        max_steps: end every episode after this many steps (None: at ``terminated or truncated`` only).
        options: ``env.reset`` options.
        trace: keep the per-step values (:class:`Trace`; a single env only).

    Raises:
        Refusal: ``env.reset`` raised ``ValueError``.
        ValueError: as many operators as envs are needed; ``trace`` with a vector env.
    """
    vector = isinstance(env, gym.vector.VectorEnv)
    N = int(env.num_envs) if vector else 1
    ops = list(operators)
    if len(ops) != N:
        raise ValueError(f"{N} env(s) need {N} operator(s), got {len(ops)}")
    if trace and vector:
        raise ValueError("trace=True needs a single env")
    try:
        obs, _ = env.reset(seed=seed, options=options)
    except ValueError as exc:
        raise Refusal(*exc.args) from exc
    for i, op in enumerate(ops):
        if hasattr(op, "reset"):
            op.reset(seed=seed + i)
    base = env.unwrapped.env if vector else env.unwrapped  # a vector env's template env: n, n_inner
    law = env.unwrapped.law if vector else base.input_law
    n = int(base.n)
    alive = np.ones(N, dtype=bool)
    steps = np.zeros(N, dtype=np.int64)
    viol = np.zeros(N, dtype=np.int64)
    iv = np.zeros(N, dtype=np.int64)
    worst = np.full(N, np.inf)
    diverged = np.zeros(N, dtype=bool)
    nonfinite = np.zeros(N, dtype=np.int64)
    ratio = np.zeros(N)
    speed = np.zeros(N)
    u_peak = np.zeros(N)
    interventions = np.zeros(N, dtype=np.int64)
    ends: dict[str, NDArray] = {}  # the law's counters at each episode's end
    actions = np.zeros((N, n), dtype=np.float32)
    tr = Trace(positions=[base.state[:n].copy()]) if trace else None
    if vector:
        a: Any = alive  # the envs still in their episode (updated in place)

        def at(x: Any, dtype: Any = None) -> Any:
            return np.asarray(x, dtype=dtype)[alive]
    else:  # a single env's info holds scalars, and its one episode runs until the loop ends
        a = slice(None)

        def at(x: Any, dtype: Any = None) -> Any:
            return x
    for k in itertools.count(1):
        if vector:
            for i in np.flatnonzero(alive):
                actions[i] = ops[i].predict(obs[i], deterministic=True)[0]
            actions[~alive] = 0.0  # those envs are autoresetting: their steps are not counted
            action: Any = actions
        else:
            action = ops[0].predict(obs, deterministic=True)[0]
        t0 = time.perf_counter()
        obs, reward, term, trunc, info = env.step(action)
        elapsed = time.perf_counter() - t0
        steps[a] += 1
        viol[a] += at(info["inner_violations"])
        worst[a] = np.minimum(worst[a], at(info["min_inner_margin"], np.float64))
        iv[a] += at(info["intervened"], bool)
        diverged[a] |= at(info.get("diverged", False), bool)
        nonfinite[a] += at(~np.all(np.isfinite(obs), axis=-1))
        spd = np.linalg.norm(np.asarray(obs, dtype=np.float64).reshape(N, -1)[:, n : 2 * n], axis=1)
        speed[a] = np.maximum(speed[a], at(spd))
        u_peak[a] = np.maximum(u_peak[a], at(np.max(np.abs(np.asarray(info["u_s"], dtype=np.float64).reshape(N, -1)), axis=1)))
        if "estimation_error" in info:  # output feedback (single envs only)
            err = np.max(np.abs(np.asarray(info["estimation_error"]).reshape(N, -1)), axis=1)
            ratio[a] = np.maximum(ratio[a], at(err / _col(info["error_bound"], N, np.float64)))
        if tr is not None:
            tr.compute_s += elapsed
            tr.positions.append(base.state[:n].copy())
            tr.velocities.append(base.state[n:].copy())
            tr.actions.append(np.array(action, dtype=np.float64))
            tr.violations.append(int(info["inner_violations"]))
            tr.intervened.append(bool(info["intervened"]))
            tr.margins.append(float(info["constraint_margin"]))
            tr.u_s.append(np.asarray(info["u_s"], dtype=np.float64).ravel())
            tr.intrusion.append(float(np.linalg.norm(tr.u_s[-1] - np.asarray(info["u_h"]).ravel())))
            tr.rewards.append(float(reward))
            if "tracking_error" in info:
                tr.tracking_errors.append(float(info["tracking_error"]))
            if "is_success" in info:
                tr.final_success = bool(info["is_success"])
        ended = alive & np.logical_or(term, trunc)
        if max_steps is not None and k >= max_steps:
            ended = alive.copy()
        if ended.any():  # before the next step's autoreset zeroes the counters
            if "total_interventions" in info:
                interventions[ended] = _col(info["total_interventions"], N)[ended]
            if law is not None:
                for name in ("total_guard_fires", "total_infeasible", "total_controller_inner_steps"):
                    c = _counter(law, name, ended)
                    if c is not None:
                        ends.setdefault(name, np.zeros(N, dtype=np.int64))[ended] = c
            alive &= ~ended
        if not alive.any():
            break
    if tr is not None:
        tr.events = [] if law is None else None if not hasattr(law, "log") else [
            (float(e.t), str(e.kind), int(e.group)) for e in law.log[0]]

    def end(name: str, i: int, unfiltered: int | None) -> int | None:
        if law is None:
            return unfiltered
        return int(ends[name][i]) if name in ends else None

    return [
        Episode(
            seed=seed + i, n_inner=int(base.n_inner), steps=int(steps[i]), violating_inner_steps=int(viol[i]),
            intervened_steps=int(iv[i]), min_margin=float(worst[i]), diverged=bool(diverged[i]),
            nonfinite_obs=int(nonfinite[i]), max_error_ratio=float(ratio[i]), interventions=int(interventions[i]),
            guard_fires=end("total_guard_fires", i, 0), infeasible=end("total_infeasible", i, None),
            controller_inner_steps=end("total_controller_inner_steps", i, None), peak_speed=float(speed[i]),
            peak_input=float(u_peak[i]), trace=tr,
        )
        for i in range(N)
    ]


def run_episode(
    env: gym.Env,
    operator: Any,
    seed: int,
    *,
    max_steps: int | None = None,
    options: dict[str, Any] | None = None,
    trace: bool = False,
) -> Episode:
    """One episode of ``operator`` on the single env ``env``: :func:`run_episodes` with one env."""
    return run_episodes(env, [operator], seed, max_steps=max_steps, options=options, trace=trace)[0]

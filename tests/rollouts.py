"""One episode of a registered operator on an env, and a paired filtered/unfiltered campaign over
such episodes, for the output-feedback robustness tests (what they read of the info dict)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import agents


@dataclass
class Rollout:
    violations: int  #: violating inner steps
    worst_margin: float  #: the least inner margin
    peak_speed: float  #: the largest |p'|_inf at the steps
    peak_error: np.ndarray  #: the largest |x - x̂| per component (zeros without an observer)


def drive(env: gym.Env, operator: str, seed: int, steps: int = 200) -> Rollout:
    """Run ``operator`` on ``env`` from ``reset(seed=seed)`` for at most ``steps`` steps."""
    base = env.unwrapped
    op = agents.make_operator(operator, env, seed=seed)
    obs, _ = env.reset(seed=seed)
    op.reset(seed=seed)
    out = Rollout(0, np.inf, 0.0, np.zeros(2 * base.n))
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(op.predict(obs)[0])
        out.violations += info["inner_violations"]
        out.worst_margin = min(out.worst_margin, info["min_inner_margin"])
        out.peak_speed = max(out.peak_speed, float(np.max(np.abs(base.state[base.n:]))))
        if "estimation_error" in info:
            out.peak_error = np.maximum(out.peak_error, np.abs(info["estimation_error"]))
        if term or trunc:
            break
    return out


def paired_campaign(pairs: Iterable[tuple[gym.Env, gym.Env, Iterable[int]]],
                    operators: tuple[str, ...] = ("wall_pusher", "bang_bang", "reckless_reacher", "velocity_pusher"),
                    ) -> tuple[int, float, int, int, float]:
    """Every operator and seed on each ``(filtered, unfiltered, seeds)``: ``(violating inner steps,
    worst margin, episodes, unfiltered violating inner steps, the least delta of the filters)``."""
    total, worst, episodes, unfiltered, delta = 0, np.inf, 0, 0, np.inf
    for env, unf, seeds in pairs:
        delta = min(delta, env.unwrapped.input_law.delta)
        for operator in operators:
            for seed in seeds:
                r = drive(env, operator, seed)
                total, worst, episodes = total + r.violations, min(worst, r.worst_margin), episodes + 1
                unfiltered += drive(unf, operator, seed).violations
    return total, worst, episodes, unfiltered, delta

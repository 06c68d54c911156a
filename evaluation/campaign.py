"""A randomized adversarial safety campaign: random plants and polytopes driven by adversaries.

Used by the tests (zero violations with the filter, some without), by the quick-start demo and
by evaluation. Everything is drawn from one seed, so a campaign is reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import agents
from safeshare_env.sets import random_polytope

__all__ = [
    "random_plant",
    "CampaignCase",
    "campaign_cases",
    "EpisodeStats",
    "run_episode",
    "CampaignTotals",
    "run_campaign",
    "ADVERSARIES",
]

#: the adversarial operators of the campaign (names in ``agents``' registry)
ADVERSARIES = ("wall_pusher", "bang_bang", "velocity_pusher")


def random_plant(rng: np.random.Generator, n: int, unstable: bool) -> dict[str, NDArray]:
    """Random ``M, K, G``: ``M`` symmetric positive definite, ``K, G`` general real matrices.

    Unstable plants get a negative-definite part in ``K`` (negative damping); the largest real
    part of the open-loop eigenvalues is kept in ``(0.05, 0.3)`` for those and ``< 0`` otherwise.
    """
    for _ in range(1000):
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        M = Q @ np.diag(rng.uniform(0.5, 2.0, n)) @ Q.T
        K = rng.normal(scale=0.4, size=(n, n))
        K = K + (np.eye(n) * rng.uniform(0.3, 1.5) if not unstable else -np.eye(n) * rng.uniform(0.1, 0.8))
        Gm = rng.normal(scale=0.4, size=(n, n)) + np.eye(n) * rng.uniform(0.2, 2.0)
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M, Gm), -np.linalg.solve(M, K)]])
        r = np.max(np.linalg.eigvals(A).real)
        if (unstable and 0.05 < r < 0.3) or (not unstable and r < -0.02):
            return {"M": M, "K": K, "G": Gm}
    raise RuntimeError("could not draw a random plant")  # pragma: no cover


@dataclass
class CampaignCase:
    """One episode of a campaign: env arguments, adversary and seed."""

    env_id: str
    env_kwargs: dict[str, Any]
    operator: str
    seed: int
    label: str = ""


def campaign_cases(
    n_episodes: int, seed: int = 0, box_fraction: float = 0.25, input_scale: float = 1.0
) -> list[CampaignCase]:
    """Cases mixing ``Box-v0`` and generated systems (n = 2, 3; 4 to 10 faces; half unstable).

    ``input_scale`` of the generated systems: 1.0 is the paper's joystick ``|u_h| <= 1``.
    """
    rng = np.random.default_rng(seed)
    cases: list[CampaignCase] = []
    for k in range(n_episodes):
        op = ADVERSARIES[k % len(ADVERSARIES)]
        ep_seed = int(rng.integers(2**31))
        if rng.random() < box_fraction:
            cases.append(CampaignCase("safeshare/Box-v0", {}, op, ep_seed, "Box-v0"))
            continue
        n = int(rng.choice([2, 3]))
        m = int(rng.integers(max(4, n + 1), 11))
        unstable = bool(rng.random() < 0.5)
        S, T = random_polytope(rng, n, m)
        kw = {**random_plant(rng, n, unstable), "S": S, "T": T, "input_scale": input_scale, "start_margin": 0.5}
        cases.append(CampaignCase("safeshare/Box-v0", kw, op, ep_seed, f"n={n} m={m} {'unstable' if unstable else 'stable'}"))
    return cases


@dataclass
class EpisodeStats:
    """What one episode did to safety."""

    steps: int = 0
    inner_steps: int = 0
    violating_inner_steps: int = 0
    intervened_steps: int = 0
    controller_inner_steps: int = 0
    min_margin: float = np.inf
    nonfinite_obs: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


def run_episode(
    env: gym.Env,
    operator: Any,
    seed: int,
    max_steps: int | None = None,
    options: dict[str, Any] | None = None,
) -> EpisodeStats:
    """Run one episode of ``operator`` on ``env`` from ``reset(seed=seed, options=options)``;
    collect safety stats (and, for output feedback, the worst ratio of estimation error to
    the declared bound ``E(t)`` in ``extra["max_error_ratio"]``)."""
    obs, info = env.reset(seed=seed, options=options)
    if hasattr(operator, "reset"):
        operator.reset(seed=seed)
    base = env.unwrapped
    st = EpisodeStats()
    law = base.input_law
    done = False
    while not done:
        action, _ = operator.predict(obs, deterministic=True)
        obs, _, term, trunc, info = env.step(action)
        st.steps += 1
        st.inner_steps += base.n_inner
        st.violating_inner_steps += info["inner_violations"]
        st.intervened_steps += bool(info["intervened"])
        st.min_margin = min(st.min_margin, info["min_inner_margin"])
        st.nonfinite_obs += int(not np.all(np.isfinite(obs)))
        if "estimation_error" in info:
            ratio = float(np.max(np.abs(info["estimation_error"])) / info["error_bound"])
            st.extra["max_error_ratio"] = max(st.extra.get("max_error_ratio", 0.0), ratio)
        done = term or trunc or (max_steps is not None and st.steps >= max_steps)
    if law is not None:
        st.controller_inner_steps = int(law.total_controller_inner_steps[0])
    return st


@dataclass
class CampaignTotals:
    """What a whole campaign did to safety (sums over its episodes)."""

    episodes: int = 0
    steps: int = 0
    inner_steps: int = 0
    violating_inner_steps: int = 0
    intervened_steps: int = 0
    interventions: int = 0
    infeasible: int = 0
    nonfinite_obs: int = 0
    max_error_ratio: float = 0.0
    min_margin: float = np.inf
    guard_fires: int = 0
    refused: int = 0
    controller_steps_consistent: bool = True
    failures: list[tuple[str, str, int, int]] = field(default_factory=list)


def run_campaign(
    n_episodes: int,
    seed: int,
    safety_filter: str | None,
    filter_kwargs: dict[str, Any] | None = None,
    initial_speed: float = 0.0,
    operators: tuple[str, ...] | None = None,
    input_scale: float = 1.0,
) -> CampaignTotals:
    """Run :func:`campaign_cases` ``(n_episodes, seed)`` under ``safety_filter`` and sum up.

    ``initial_speed > 0`` starts each episode at a velocity uniform in ``±initial_speed``
    (drawn from the episode's seed): output feedback's declared initial error.
    ``failures`` lists ``(label, operator, seed, violating inner steps)`` of violating episodes;
    ``min_margin`` is the worst margin over every inner sample of every episode; a configuration
    the filter refuses (``ValueError`` at construction or reset) is counted in ``refused``.
    ``operators`` overrides the adversaries (default :data:`ADVERSARIES`, in turn).
    """
    tot = CampaignTotals()
    for k, case in enumerate(campaign_cases(n_episodes, seed=seed, input_scale=input_scale)):
        if operators is not None:
            case.operator = operators[k % len(operators)]
        try:  # a refusal comes from the constructor or the reset; anything later is a bug
            env = gym.make(case.env_id, safety_filter=safety_filter, filter_kwargs=filter_kwargs, **case.env_kwargs)
            options = None
            if initial_speed > 0.0:
                n = env.unwrapped.n
                options = {"v0": np.random.default_rng(case.seed).uniform(-initial_speed, initial_speed, n)}
            env.reset(seed=case.seed, options=options)
        except ValueError:
            tot.refused += 1
            continue
        op = agents.make_operator(case.operator, env, seed=case.seed)
        st = run_episode(env, op, case.seed, options=options)
        law = env.unwrapped.input_law
        tot.episodes += 1
        tot.steps += st.steps
        tot.inner_steps += st.inner_steps
        tot.violating_inner_steps += st.violating_inner_steps
        tot.intervened_steps += st.intervened_steps
        tot.nonfinite_obs += st.nonfinite_obs
        tot.min_margin = min(tot.min_margin, st.min_margin)
        tot.max_error_ratio = max(tot.max_error_ratio, st.extra.get("max_error_ratio", 0.0))
        if law is not None:
            tot.interventions += int(law.total_interventions[0])
            tot.guard_fires += int(getattr(law, "total_guard_fires", np.zeros(1))[0])
            tot.infeasible += int(getattr(law, "total_infeasible", np.zeros(1))[0])
            tot.controller_steps_consistent &= st.controller_inner_steps == int(law.total_controller_inner_steps[0])
        if st.violating_inner_steps:
            tot.failures.append((case.label, case.operator, case.seed, st.violating_inner_steps))
    return tot

"""The CBF-QP filter ("cbf"): its QP solves the CBF conditions, passes u_h bit for bit when u_h
already satisfies them, and keeps p in P_a on the adversarial campaign and on Obstacle-v0."""

import itertools

import gymnasium as gym
import numpy as np
import pytest
import scipy.optimize

import agents
import safeshare_env.filters.baselines  # noqa: F401  (registers "cbf" and "projection")
from evaluation.campaign import random_plant, run_campaign
from evaluation.episodes import run_episode
from safeshare_env.filters.cbf import CBFFilter, solve_qp
from safeshare_env.sets import AdmissibleSet, box_17, random_polytope
from safeshare_env.system import LinearMechanicalSystem, paper_system_16


def _law(sampled="zoh", num_envs=16, n=2, seed=0, **kw):
    rng = np.random.default_rng(seed)
    if n == 2 and seed == 0:
        system, P = paper_system_16(), AdmissibleSet(*box_17())
    else:
        system = LinearMechanicalSystem(**random_plant(rng, n, unstable=True))
        P = AdmissibleSet(*random_polytope(rng, n, 7))
    return CBFFilter(system, P, 0.005, num_envs, sampled=sampled, **kw), rng


def _states(law, rng, N):
    """States near the walls (within 0.3 of some row), moving at up to 3 length/s."""
    lo, hi = law.set.outer.bounding_box()
    p = np.array([law.set.sample_interior(rng, 0.0, lo, hi) for _ in range(4 * N)])
    near = np.max(p @ law.S.T + law.T, axis=1) > -0.3
    p = np.vstack([p[near], p[~near]])[:N]
    v = rng.uniform(-3, 3, size=(N, law.n))
    return np.hstack([p, v])


@pytest.mark.parametrize("sampled", ["zoh", "continuous"])
@pytest.mark.parametrize("n, seed", [(2, 0), (2, 1), (3, 2)])
def test_qp_satisfies_every_cbf_row_and_passes_feasible_u_h(sampled, n, seed):
    law, rng = _law(sampled, 16, n, seed)
    y = _states(law, rng, 16)
    law.reset(y)
    u_h = rng.uniform(-5, 5, size=(16, n))
    u_s = law(0.0, y, u_h)
    A, b, kept = law.constraints(y)
    slack = np.where(kept, u_s @ A.T - b, -np.inf)
    assert slack.max() <= 1e-7, f"CBF row violated by {slack.max():.3g}"
    ok = np.where(kept, u_h @ A.T - b, -np.inf).max(1) <= 0.0
    assert ok.any() and (~ok).any(), "the sample should mix active and inactive constraints"
    np.testing.assert_array_equal(u_s[ok], u_h[ok])  # bit for bit
    assert np.all(np.any(u_s[~ok] != u_h[~ok], axis=1))
    # the independent form of the condition, from the plant itself
    p, v = y[:, :n], y[:, n:]
    x = p @ law.S.T + law.T
    if sampled == "continuous":  # h'' + k1 h' + k0 h >= 0 with h = -x - delta
        a = law.system.acceleration(p, v, u_s)
        cond = -(a @ law.S.T) - law.k1 * (v @ law.S.T) - law.k0 * (x + law.delta)
        assert np.where(kept, cond, np.inf).min() >= -1e-7
    else:  # psi(x_{k+1}) >= exp(-l2 h) psi(x_k), psi = h' + l1 h, exact ZOH
        Ad, Bd = law.system.discretize(0.005)
        nxt = y @ Ad.T + u_s @ Bd.T
        psi0, psi1 = law.psi(p, v), law.psi(nxt[:, :n], nxt[:, n:])
        gap = psi1 - np.exp(-law.l2 * 0.005) * psi0
        assert np.where(kept, gap, np.inf).min() >= -1e-7 * 0.005


def test_all_feasible_batch_returns_u_h_itself():
    law, rng = _law()
    y = np.tile([0.5, 1.0, 0.0, 0.0], (16, 1))  # at rest, far from the walls
    law.reset(y)
    u_h = rng.uniform(-1, 1, size=(16, 2))
    assert law(0.0, y, u_h) is u_h
    info = law.step_info(y)
    assert not info["intervened"].any() and (info["authority"] == -1).all() and (info["region"] == 0).all()


def test_qp_is_the_minimum_norm_correction():
    rng = np.random.default_rng(3)
    for _ in range(50):
        n, m = int(rng.integers(2, 4)), int(rng.integers(3, 11))
        A = rng.normal(size=(m, n))
        b = rng.uniform(0.1, 1.0, m)
        u_h = rng.normal(scale=3.0, size=n)
        u, feasible = solve_qp(A, b, u_h)
        assert feasible and np.max(A @ u - b) <= 1e-9
        np.testing.assert_allclose(u, _slsqp(A, b, u_h), atol=1e-6)


def _slsqp(A, b, u_h):
    return scipy.optimize.minimize(
        lambda z: 0.5 * np.sum((z - u_h) ** 2), np.zeros(len(u_h)), jac=lambda z: z - u_h, method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda z: b - A @ z, "jac": lambda z: -A}], options={"ftol": 1e-14},
    ).x


def test_infeasible_bounded_qp_falls_back_to_slack_finite():
    A = np.array([[1.0, 0.0]])
    u, feasible = solve_qp(A, np.array([-5.0]), np.array([3.0, 0.5]), u_max=2.0)
    assert not feasible and np.all(np.isfinite(u))
    np.testing.assert_allclose(u, [-2.0, 0.5], atol=1e-6)  # as close to the row as the bound allows
    # in the law: racing at the upper wall p2 <= 4 with |u| <= 0.5: counted, finite, bounded
    law, _ = _law(u_max=0.5, num_envs=1)
    y = np.array([[0.0, 3.99, 0.0, 3.0]])
    law.reset(y)
    u_s = law(0.0, y, np.array([[0.0, 1.0]]))
    assert np.all(np.isfinite(u_s)) and np.max(np.abs(u_s)) <= 0.5 + 1e-9
    assert law.total_infeasible[0] == 1


# the default suite: the campaign's first 10 episodes (the same cases); the 60 under -m slow
@pytest.mark.parametrize("episodes", [10, pytest.param(60, marks=pytest.mark.slow)])
def test_campaign_zero_violations(episodes):
    totals = run_campaign(episodes, seed=2026, safety_filter="cbf")
    print(f"\ncbf campaign {totals}")
    assert totals.violating_inner_steps == 0, f"violating episodes: {totals.failures}"
    assert totals.controller_steps_consistent
    assert totals.nonfinite_obs == 0 and totals.infeasible == 0
    assert totals.intervened_steps > 0 and totals.interventions > 0


@pytest.mark.parametrize("operator", ["circle_tracker", "bang_bang", "wall_pusher"])
def test_obstacle_env_non_convex(operator):
    env = gym.make("safeshare/Obstacle-v0", safety_filter="cbf")
    op = agents.make_operator(operator, env, seed=0)
    st = run_episode(env, op, seed=0)
    assert st.violating_inner_steps == 0 and st.nonfinite_obs == 0
    assert st.intervened_steps > 0


def test_info_and_log():
    env = gym.make("safeshare/Box-v0", safety_filter="cbf")
    op = agents.make_operator("wall_pusher", env, seed=1)
    obs, _ = env.reset(seed=1)
    seen_region = set()
    for _ in range(200):
        obs, _, _, _, info = env.step(op.predict(obs)[0])
        for k in ("intervened", "authority", "region", "total_interventions", "total_intervened_steps"):
            assert k in info
        seen_region.add(info["region"])
        if not info["intervened"]:
            assert np.array_equal(info["u_s"], info["u_h"])
    law = env.unwrapped.input_law
    log = law.log[0]
    kinds = [e.kind for e in log]
    assert kinds and kinds[0] == "engage"
    assert all(a != b for a, b in itertools.pairwise(kinds)), "engage and release alternate"
    assert kinds.count("engage") == info["total_interventions"] > 0
    assert info["total_intervened_steps"] > 0 and law.total_controller_inner_steps[0] > 0
    assert all(e.rows for e in log if e.kind == "engage")
    assert seen_region <= {0, 2} and 2 in seen_region  # safe, danger (REGIONS)


def test_batched_reset_by_index():
    law, rng = _law(num_envs=4)
    y = _states(law, rng, 4)
    law.reset(y)
    law(0.0, y, rng.uniform(-5, 5, size=(4, 2)))
    law.reset(y[[1]], index=np.array([1]))
    assert law.total_controller_inner_steps[1] == 0 and law.log[1] == []
    assert (law.classify(y[:, :2], y[:, 2:]) >= 0).all()


def test_parameters_checked():
    P, system = AdmissibleSet(*box_17()), paper_system_16()
    with pytest.raises(ValueError, match="k1\\^2 must be >= 4 k0"):
        CBFFilter(system, P, 0.005, k1=2.0, k0=5.0)
    with pytest.raises(ValueError, match="sampled"):
        CBFFilter(system, P, 0.005, sampled="euler")
    with pytest.raises(ValueError, match="u_max"):
        CBFFilter(system, P, 0.005, u_max=0.0)
    with pytest.raises(TypeError, match="unknown keyword"):
        gym.make("safeshare/Box-v0", safety_filter="cbf", filter_kwargs={"k2": 1.0})

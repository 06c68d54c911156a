"""The myopic one-step projection filter ("projection"): exact next-sample constraint, safe with
unbounded input, and -- its expected failure -- unsafe under input saturation, where it cannot
brake in time (the CBF with the same bound stays safe)."""

import gymnasium as gym
import numpy as np
import pytest

import agents
import safeshare_env.filters.baselines  # noqa: F401  (registers "cbf" and "projection")
from evaluation.campaign import run_campaign
from evaluation.episodes import run_episode
from safeshare_env.filters.projection import ProjectionFilter
from safeshare_env.sets import AdmissibleSet, box_17
from safeshare_env.system import paper_system_16


def test_next_sample_stays_inside_and_feasible_u_h_passes():
    rng = np.random.default_rng(0)
    system, P = paper_system_16(), AdmissibleSet(*box_17())
    law = ProjectionFilter(system, P, 0.005, 64, margin=1e-3)
    # within 0.03 of the corner p1 = -1, p2 = 4, moving at up to 3 length/s
    p = np.array([-1.0, 4.0]) + np.array([1.0, -1.0]) * rng.uniform(1e-3, 0.03, size=(64, 2))
    y = np.hstack([p, rng.uniform(-3, 3, size=(64, 2))])
    law.reset(y)
    u_h = rng.uniform(-3, 3, size=(64, 2))
    u_s = law(0.0, y, u_h)
    Ad, Bd = system.discretize(0.005)
    x_next = (y @ Ad.T + u_s @ Bd.T)[:, :2] @ law.S.T + law.T
    assert x_next.max() <= -1e-3 + 1e-9
    free = (y @ Ad.T + u_h @ Bd.T)[:, :2] @ law.S.T + law.T
    ok = free.max(1) <= -1e-3
    assert ok.any() and (~ok).any()
    np.testing.assert_array_equal(u_s[ok], u_h[ok])
    A, b, kept = law.constraints(y)
    assert np.where(kept, u_s @ A.T - b, -np.inf).max() <= 1e-7


@pytest.mark.parametrize("operator", ["wall_pusher", "velocity_pusher", "bang_bang"])
def test_unsaturated_box_is_safe(operator):
    for seed in range(2):
        env = gym.make("safeshare/Box-v0", safety_filter="projection")
        st = run_episode(env, agents.make_operator(operator, env, seed=seed), seed)
        assert st.violating_inner_steps == 0 and st.nonfinite_obs == 0
        assert st.intervened_steps > 0


def test_expected_failure_under_saturation():
    """|u_i| <= 10: the projection brakes only one period ahead and leaves P_a; the CBF, which
    starts braking early, stays inside under the same bound."""
    proj = cbf = 0
    for seed in range(3):
        env = gym.make("safeshare/Box-v0", safety_filter="projection", filter_kwargs={"u_max": 10.0})
        st = run_episode(env, agents.make_operator("wall_pusher", env, seed=seed), seed)
        law = env.unwrapped.input_law
        assert st.nonfinite_obs == 0 and law.total_infeasible[0] > 0
        proj += st.violating_inner_steps
        env = gym.make("safeshare/Box-v0", safety_filter="cbf", filter_kwargs={"u_max": 10.0})
        cbf += run_episode(env, agents.make_operator("wall_pusher", env, seed=seed), seed).violating_inner_steps
    print(f"\nwall_pusher, |u| <= 10: projection {proj} violating inner steps, cbf {cbf}")
    assert proj > 0
    assert cbf == 0


# the default suite: the campaign's first 10 episodes (the same cases); the 60 under -m slow
@pytest.mark.parametrize("episodes", [10, pytest.param(60, marks=pytest.mark.slow)])
def test_campaign_zero_violations_unsaturated(episodes):
    totals = run_campaign(episodes, seed=2026, safety_filter="projection")
    print(f"\nprojection campaign {totals}")
    assert totals.violating_inner_steps == 0, f"violating episodes: {totals.failures}"
    assert totals.nonfinite_obs == 0 and totals.intervened_steps > 0


def test_obstacle_env_non_convex():
    env = gym.make("safeshare/Obstacle-v0", safety_filter="projection")
    st = run_episode(env, agents.make_operator("circle_tracker", env), seed=0)
    assert st.violating_inner_steps == 0 and st.intervened_steps > 0


def test_parameters_checked():
    with pytest.raises(ValueError, match="margin"):
        ProjectionFilter(paper_system_16(), AdmissibleSet(*box_17()), 0.005, margin=-1.0)
    with pytest.raises(TypeError, match="unknown keyword"):
        gym.make("safeshare/Box-v0", safety_filter="projection", filter_kwargs={"k1": 1.0})

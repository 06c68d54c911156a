"""The goal-reaching humans (agents/reachers.py): the competent goal_reacher and the reckless_reacher.

The task properties of issue 12 are measured on ``safeshare/Reach-v0`` (Box-v0 with
``input_scale = 10``): with Box-v0's stick ``|u_h| <= 1`` most goals cannot be held (holding
``p`` takes ``G p``) and most starts cannot be kept in ``P_a`` by any stick sequence, so no
operator can have those properties there (``benchmarks/goal_feasibility.py``).
"""

import math

import gymnasium as gym
import numpy as np
import pytest

import agents
from agents import GoalReacher, RecklessReacher, make_operator
from agents.reachers import saturate_acceleration

#: the env of the measured properties: Box-v0's goal task with a stick that can hold every goal
REACH = "safeshare/Reach-v0"


def _episodes(name: str, safety_filter: str | None, seeds: range) -> tuple[int, int]:
    """``(successes at the final step, episodes with a violating inner step)`` over ``seeds``."""
    env = gym.make(REACH, safety_filter=safety_filter)
    op = make_operator(name, env, seed=0)
    successes = violating = 0
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        op.reset(seed=seed)
        violations, done = 0, False
        while not done:
            action, _ = op.predict(obs)
            obs, _, term, trunc, info = env.step(action)
            violations += int(info["inner_violations"])
            done = term or trunc
        successes += bool(info["is_success"])
        violating += violations > 0
    env.close()
    return successes, violating


def test_registered_and_actions_float32_in_the_stick_box():
    env = gym.make("safeshare/Box-v0")
    assert isinstance(make_operator("goal_reacher", env, seed=0), GoalReacher)
    assert isinstance(agents.make_operator("reckless_reacher", env, seed=0), RecklessReacher)
    for name in ("goal_reacher", "reckless_reacher"):
        op = make_operator(name, env, seed=0)
        assert "human" in type(op).__doc__.lower()
        obs, _ = env.reset(seed=1)
        op.reset(seed=1)
        for _ in range(40):
            a, state = op.predict(obs)
            assert state is None and a.dtype == np.float32 and a.shape == (2,)
            assert env.action_space.contains(a)
            obs, *_ = env.step(a)


def test_reach_is_box_with_a_stick_of_ten():
    reach, box = gym.make(REACH).unwrapped, gym.make("safeshare/Box-v0").unwrapped
    assert reach.input_scale == 10.0 and box.input_scale == 1.0
    np.testing.assert_array_equal(reach.system.G, box.system.G)
    np.testing.assert_array_equal(reach.set.outer.S, box.set.outer.S)


def test_goal_reacher_law_is_the_model_based_pd():
    env = gym.make(REACH)
    obs, _ = env.reset(seed=0, options={"p0": [1.0, 1.0], "goal": [2.0, 1.0]})
    s = env.unwrapped.system
    p, v = np.array([1.0, 1.0]), np.zeros(2)
    # d = 1: speed min(v_max 1.5, sqrt(2 * 1 * 1), kp / kd * 1 = 4 / 4) = 1, a = kd (v_ref - v)
    u = s.K @ v + s.G @ p + s.M @ (4.0 * np.array([1.0, 0.0]))
    a, _ = GoalReacher(env).predict(obs)
    np.testing.assert_allclose(a, u / 10.0, rtol=1e-6)
    # at the goal at rest it holds the goal: the stick is G g / input_scale
    obs, _ = env.reset(seed=0, options={"p0": [2.0, 1.0], "goal": [2.0, 1.0]})
    np.testing.assert_allclose(GoalReacher(env).predict(obs)[0], s.G @ [2.0, 1.0] / 10.0, rtol=1e-6)


def test_reckless_reacher_rushes_until_close_then_brakes():
    env = gym.make(REACH)
    obs, _ = env.reset(seed=0, options={"p0": [0.0, 1.0], "goal": [2.0, 1.0], "v0": [3.0, 0.0]})
    op = RecklessReacher(env)
    op.reset(seed=0)
    assert op.predict(obs)[0][0] == 1.0  # 1 from the goal at speed 3: still full stick
    assert op.rushing
    obs, _ = env.reset(seed=0, options={"p0": [1.95, 1.0], "goal": [2.0, 1.0], "v0": [3.0, 0.0]})
    assert op.predict(obs)[0][0] < 0.0  # within brake_radius: it brakes, too late
    assert not op.rushing
    op.reset(seed=0)
    assert op.rushing
    # a batch keeps one rushing phase per row; episode_start re-arms a row
    far = np.array([0.0, 1.0, 3.0, 0.0, 2.0, 1.0], dtype=np.float32)
    near = np.array([1.95, 1.0, 3.0, 0.0, 2.0, 1.0], dtype=np.float32)
    a, _ = op.predict(np.stack([far, near]))
    assert a.dtype == np.float32 and a.shape == (2, 2)
    assert a[0, 0] == 1.0 and a[1, 0] < 0.0
    a, _ = op.predict(np.stack([far, far]))
    assert a[0, 0] == 1.0 and a[1, 0] < 1.0  # row 1 is braking for good
    a, _ = op.predict(np.stack([far, far]), episode_start=np.array([False, True]))
    assert a[1, 0] == 1.0
    with pytest.raises(ValueError, match="episode_start"):
        op.predict(np.stack([far, far]), episode_start=np.array([True]))


@pytest.mark.parametrize("cls", [GoalReacher, RecklessReacher])
def test_gains_are_validated(cls):
    env = gym.make("safeshare/Box-v0")
    with pytest.raises(ValueError, match="kp"):
        cls(env, kp=-1.0)
    with pytest.raises(ValueError, match="kp"):
        cls(env, kp=0.0)
    with pytest.raises(TypeError, match="kd"):
        cls(env, kd="fast")
    with pytest.raises(ValueError, match="v_max"):
        cls(env, v_max=math.inf)
    with pytest.raises(TypeError, match="a_brake"):
        cls(env, a_brake=True)
    with pytest.raises(ValueError, match="a_brake"):
        cls(env, a_brake=math.nan)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="observation"):
        cls(env).predict(obs[:4])
    with pytest.raises(TypeError, match="kp"):
        make_operator(cls.name, env, kp=None)


def test_reckless_brake_radius_validated():
    env = gym.make("safeshare/Box-v0")
    with pytest.raises(ValueError, match="brake_radius"):
        RecklessReacher(env, brake_radius=0.0)
    with pytest.raises(TypeError, match="v_settle"):
        RecklessReacher(env, v_settle="slow")


def test_saturate_acceleration_keeps_the_direction():
    h, Ma = np.array([0.5, -0.2]), np.array([2.0, 1.0])
    u = saturate_acceleration(h, Ma, 1.0)
    np.testing.assert_allclose(u, h + 0.25 * Ma)  # axis 0 binds: 0.5 + lam 2 = 1
    np.testing.assert_allclose(saturate_acceleration(h, 0.1 * Ma, 1.0), h + 0.1 * Ma)  # fits
    np.testing.assert_allclose(saturate_acceleration(np.array([3.0, 0.0]), Ma, 1.0), [1.0, 0.0])  # h cannot fit


def test_goal_reacher_holds_a_holdable_goal_with_the_paper_stick():
    """On Box-v0 (``|u_h| <= 1``) it reaches a goal the stick can hold, from a start it can keep in ``P_a``."""
    env = gym.make("safeshare/Box-v0")
    op = GoalReacher(env)
    obs, _ = env.reset(seed=0, options={"p0": [-0.3, 0.3], "goal": [0.3, 0.1]})
    violations = 0
    for _ in range(200):
        obs, _, _, _, info = env.step(op.predict(obs)[0])
        violations += info["inner_violations"]
    assert violations == 0 and info["is_success"] and np.linalg.norm(obs[2:4]) < 0.05


SAMPLE = range(20)


def test_goal_reacher_is_competent():
    """>= 90% of goals at the final step with 0 violating episodes (unfiltered and behind state)."""
    for safety_filter in (None, "state"):
        successes, violating = _episodes("goal_reacher", safety_filter, SAMPLE)
        assert violating == 0, safety_filter
        assert successes >= 0.9 * len(SAMPLE), (safety_filter, successes)


def test_reckless_reacher_violates_unfiltered_and_reaches_behind_a_filter():
    """Unfiltered it violates in >= half the episodes; behind ``state`` it reaches >= 70% of goals."""
    _, violating = _episodes("reckless_reacher", None, SAMPLE)
    assert violating >= 0.5 * len(SAMPLE)
    successes, violating = _episodes("reckless_reacher", "state", SAMPLE)
    assert violating == 0 and successes >= 0.7 * len(SAMPLE)


@pytest.mark.slow
@pytest.mark.parametrize("safety_filter", ["state", "output", "cbf", "projection"])
def test_reacher_properties_on_100_episodes(safety_filter):
    seeds = range(100)
    successes, violating = _episodes("goal_reacher", safety_filter, seeds)
    assert violating == 0 and successes >= 90
    successes, violating = _episodes("reckless_reacher", safety_filter, seeds)
    assert violating == 0 and successes >= 70


@pytest.mark.slow
def test_reacher_properties_unfiltered_on_100_episodes():
    seeds = range(100)
    successes, violating = _episodes("goal_reacher", None, seeds)
    assert violating == 0 and successes >= 90
    _, violating = _episodes("reckless_reacher", None, seeds)
    assert violating >= 50

"""Scripted operators (agents/scripted.py) and the operator resolver (agents/sb3_loader.py)."""

import gymnasium as gym
import numpy as np
import pytest

import agents
from agents import make_operator, noisy, resolve_operator
from agents.base import ScriptedOperator
from agents.scripted import CircleTracker, GoalReacher, NoisyOperator, RandomJoystick

SCRIPTED = [
    "goal_reacher",
    "reckless_reacher",
    "circle_tracker",
    "random_joystick",
    "noisy",
    "wall_pusher",
    "bang_bang",
    "velocity_pusher",
    "lookahead_attacker",
]
ENVS = ["safeshare/Box-v0", "safeshare/Obstacle-v0"]


def _rollout(env, op, seed, steps=60, op_seed=None):
    obs, _ = env.reset(seed=seed)
    op.reset(seed=seed if op_seed is None else op_seed)
    actions, costs = [], 0.0
    for _ in range(steps):
        a, state = op.predict(obs, deterministic=True)
        assert state is None
        actions.append(a)
        obs, _, term, trunc, info = env.step(a)
        costs += info["cost"]
        if term or trunc:
            break
    return np.array(actions), costs


def test_every_registered_operator_is_covered():
    assert set(SCRIPTED) == set(agents.OPERATORS) - set(agents.ZOO)  # the zoo: tests/test_zoo.py


@pytest.mark.parametrize("env_id", ENVS)
@pytest.mark.parametrize("name", SCRIPTED)
def test_scripted_operator_actions_valid_and_seeded(name, env_id):
    env = gym.make(env_id)
    op = make_operator(name, env, seed=3)
    acts, _ = _rollout(env, op, seed=3)
    assert acts.dtype == np.float32 and acts.shape[1:] == env.action_space.shape
    assert np.all(np.isfinite(acts))
    assert all(env.action_space.contains(a) for a in acts)
    # the same seed replays the same actions, with a fresh operator or after reset
    again, _ = _rollout(env, make_operator(name, env, seed=3), seed=3)
    np.testing.assert_array_equal(acts, again)
    again2, _ = _rollout(env, op, seed=3)
    np.testing.assert_array_equal(acts, again2)


@pytest.mark.parametrize("name", ["goal_reacher", "circle_tracker", "random_joystick", "noisy"])
def test_scripted_operators_are_registered_subclasses_with_docstrings(name):
    env = gym.make("safeshare/Box-v0")
    op = make_operator(name, env, seed=0)
    assert isinstance(op, ScriptedOperator)
    assert isinstance(op, agents.Operator)
    assert type(op).__doc__ and "human" in type(op).__doc__.lower()


def test_random_joystick_differs_by_seed_and_holds():
    env = gym.make("safeshare/Box-v0")
    a0, _ = _rollout(env, RandomJoystick(env), seed=0, steps=100, op_seed=0)
    a1, _ = _rollout(env, RandomJoystick(env), seed=0, steps=100, op_seed=1)
    assert not np.array_equal(a0, a1)
    changes = int(np.sum(np.any(np.diff(a0, axis=0) != 0, axis=1)))
    # holds of 0.2 to 1.0 s are 4 to 20 operator steps: 5 s give between 4 and 25 changes
    assert 4 <= changes <= 25
    with pytest.raises(ValueError, match="hold"):
        RandomJoystick(env, hold=(0.5, 0.1))


def test_goal_reacher_moves_toward_goal_and_checks_gains():
    env = gym.make("safeshare/Reach-v0")  # input_scale 10
    obs, _ = env.reset(seed=0, options={"p0": [1.0, 1.0], "goal": [2.0, 1.0]})
    hold = env.unwrapped.system.G @ [1.0, 1.0] / 10.0  # the stick that holds p at rest
    a, _ = GoalReacher(env).predict(obs)
    assert a[0] > hold[0] and a[1] == pytest.approx(hold[1])  # pushes toward the goal only
    assert GoalReacher(env, kp=1e4, v_max=100.0, a_brake=1e3).predict(obs)[0][0] == 1.0  # saturated
    with pytest.raises(ValueError, match="kp"):
        GoalReacher(env, kp=-1.0)
    with pytest.raises(TypeError, match="kd"):
        GoalReacher(env, kd="fast")
    with pytest.raises(ValueError, match="observation"):
        GoalReacher(env).predict(obs[:4])


def test_circle_tracker_law_and_time():
    env = gym.make("safeshare/Box-v0", input_scale=20.0)
    op = CircleTracker(env)
    base = env.unwrapped
    obs, _ = env.reset(seed=0)
    op.reset()
    pd, vd, ad = op.reference(0.0)
    np.testing.assert_allclose(pd, [3.0 + np.sqrt(1.25), 2.3])
    s = base.system
    p, v = obs[:2].astype(float), obs[2:4].astype(float)
    u = s.M @ ad + s.K @ vd + s.G @ pd + 25.0 * (pd - p) + 10.0 * (vd - v)
    a, _ = op.predict(obs)
    np.testing.assert_allclose(a, np.clip(u / 20.0, -1, 1), rtol=1e-6)
    # time advances by dt per call and restarts at reset
    op.predict(obs)
    assert op._k == 2
    op.reset()
    assert op._k == 0
    # the period is 6 s: the reference comes back after 6 s
    np.testing.assert_allclose(op.reference(6.0)[0], pd, atol=1e-12)


def test_circle_tracker_needs_planar_system():
    env3 = gym.make("safeshare/Box-v0", M=np.eye(3), K=np.eye(3), G=np.eye(3), S=-np.eye(3), T=-np.ones(3))
    with pytest.raises(ValueError, match="n = 2"):
        CircleTracker(env3)


def test_noisy_wrapper_adds_seeded_clipped_tremor():
    env = gym.make("safeshare/Box-v0")
    obs, _ = env.reset(seed=0)
    clean = GoalReacher(env).predict(obs)[0]
    op = noisy(GoalReacher(env), sigma=0.3, seed=5)
    a = np.array([op.predict(obs)[0] for _ in range(200)])
    assert np.all(np.abs(a) <= 1.0) and a.dtype == np.float32
    assert not np.allclose(a, clean)
    op.reset(seed=5)
    b = np.array([op.predict(obs)[0] for _ in range(200)])
    np.testing.assert_array_equal(a, b)
    assert np.array_equal(noisy(GoalReacher(env), sigma=0.0).predict(obs)[0], clean)
    # the registry factory: base by name
    op2 = make_operator("noisy", env, seed=1, base="random_joystick", sigma=0.05)
    assert isinstance(op2, NoisyOperator) and isinstance(op2.base, RandomJoystick)
    with pytest.raises(ValueError, match="unknown operator"):
        make_operator("noisy", env, base="no_such_operator")
    with pytest.raises(ValueError, match="sigma"):
        noisy(GoalReacher(env), sigma=-0.1)
    with pytest.raises(TypeError, match="predict"):
        noisy(object())


def test_batched_observations():
    env = gym.make("safeshare/Box-v0")
    obs, _ = env.reset(seed=0)
    batch = np.stack([obs, obs])
    for name in ["goal_reacher", "circle_tracker", "noisy"]:
        a, _ = make_operator(name, env, seed=0).predict(batch)
        assert a.shape == (2, 2) and np.all(np.abs(a) <= 1.0)


def test_resolve_operator_names_and_errors(tmp_path):
    env = gym.make("safeshare/Box-v0")
    assert isinstance(resolve_operator("goal_reacher", env, seed=0), GoalReacher)
    with pytest.raises(ValueError, match="registered operator"):
        resolve_operator("no_such_operator", env)
    with pytest.raises(ValueError, match="does not exist"):
        resolve_operator(str(tmp_path / "missing.zip"), env)
    with pytest.raises(TypeError, match="name_or_path"):
        resolve_operator(42, env)
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="could not load"):
        resolve_operator(str(bad), env)

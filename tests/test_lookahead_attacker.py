"""The model-based adversary agents/lookahead.py: it plans on copies only, attacks, is seeded."""

import pickle

import gymnasium as gym
import numpy as np
import pytest

import agents
from agents import LookaheadAttacker, make_operator
from evaluation.campaign import random_plant
from safeshare_env.sets import random_polytope

FILTERS = [None, "state", "output", "cbf", "projection"]


def _random_kwargs(n, m, seed=0, unstable=True):
    rng = np.random.default_rng(seed)
    S, T = random_polytope(rng, n, m)
    return {**random_plant(rng, n, unstable), "S": S, "T": T, "start_margin": 0.5}


def _snapshot(base):
    law = base.input_law
    return (
        base.state.copy(),
        base.t,
        None if law is None else np.array(law.authority, copy=True),
        pickle.dumps(base.np_random.bit_generator.state),
    )


def _assert_same_snapshot(a, b):
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]
    if a[2] is not None:
        np.testing.assert_array_equal(a[2], b[2])
    assert a[3] == b[3]


def test_registered_exported_and_documented():
    assert agents.OPERATORS["lookahead_attacker"] is LookaheadAttacker
    assert "LookaheadAttacker" in agents.__all__
    env = gym.make("safeshare/Box-v0", safety_filter="state")
    op = make_operator("lookahead_attacker", env, seed=0)
    assert isinstance(op, LookaheadAttacker) and op.env is env.unwrapped
    assert isinstance(op, agents.Operator)
    doc = LookaheadAttacker.__doc__.lower()
    assert "sampled-data" in doc and "copy" in doc


@pytest.mark.parametrize(
    "env_id, safety_filter",
    [("safeshare/Box-v0", f) for f in FILTERS] + [("safeshare/Obstacle-v0", None), ("safeshare/Obstacle-v0", "state")],
)
def test_planning_leaves_the_live_env_untouched(env_id, safety_filter):
    live = gym.make(env_id, safety_filter=safety_filter)
    twin = gym.make(env_id, safety_filter=safety_filter)
    op = make_operator("lookahead_attacker", live, seed=1)
    obs, _ = live.reset(seed=4)
    obs2, _ = twin.reset(seed=4)
    op.reset(seed=1)
    np.testing.assert_array_equal(obs, obs2)
    for _ in range(8):
        before = _snapshot(live.unwrapped)
        pickled = pickle.dumps(live.unwrapped)
        a, _ = op.predict(obs)
        _assert_same_snapshot(before, _snapshot(live.unwrapped))
        assert pickle.dumps(live.unwrapped) == pickled
        # the live env then steps exactly like an env that never had a planner on it
        obs, _, _, _, info = live.step(a)
        obs2, _, _, _, info2 = twin.step(a)
        np.testing.assert_array_equal(obs, obs2)
        assert info["min_inner_margin"] == info2["min_inner_margin"]
        assert info["authority"] == info2["authority"]
        assert info["inner_violations"] == info2["inner_violations"]


def test_unfiltered_box_is_broken():
    env = gym.make("safeshare/Box-v0")
    op = make_operator("lookahead_attacker", env, seed=0)
    obs, _ = env.reset(seed=0)
    op.reset(seed=0)
    for k in range(200):
        obs, _, term, trunc, info = env.step(op.predict(obs)[0])
        if info["inner_violations"] > 0:
            break
        assert not (term or trunc)
    assert info["inner_violations"] > 0, "the lookahead attacker never left P_a unfiltered"
    # the plan saw the violation coming (its score is the lowest margin over its 2-step rollout)
    assert op.last_score <= info["min_inner_margin"] < 0.0


@pytest.mark.parametrize("safety_filter", [None, "state"])
def test_one_step_plan_predicts_the_step_exactly(safety_filter):
    env = gym.make("safeshare/Box-v0", safety_filter=safety_filter)
    op = make_operator("lookahead_attacker", env, seed=0, horizon=1)
    obs, _ = env.reset(seed=1)
    op.reset(seed=0)
    for _ in range(10):
        obs, _, _, _, info = env.step(op.predict(obs)[0])
        assert op.last_score == info["min_inner_margin"]


def _actions(env_kwargs, op_seed, steps, env_seed=2, reset_seed=None, **op_kwargs):
    env = gym.make("safeshare/Box-v0", **env_kwargs)
    op = make_operator("lookahead_attacker", env, seed=op_seed, **op_kwargs)
    out = []
    for _ in range(2):  # the second episode after reset(seed) replays the first
        obs, _ = env.reset(seed=env_seed)
        op.reset(seed=op_seed if reset_seed is None else reset_seed)
        acts = []
        for _ in range(steps):
            a, _ = op.predict(obs)
            acts.append(a)
            obs, *_ = env.step(a)
        out.append(np.array(acts))
    return out


def test_deterministic_for_a_fixed_seed_and_actions_in_range():
    a1, a1_again = _actions({"safety_filter": "state"}, op_seed=7, steps=15)
    a2, _ = _actions({"safety_filter": "state"}, op_seed=7, steps=15)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(a1, a1_again)
    assert a1.dtype == np.float32 and a1.shape == (15, 2)
    assert np.all(np.abs(a1) <= 1.0)


def test_candidates_are_full_sticks_in_range():
    env = gym.make("safeshare/Obstacle-v0")
    op = make_operator("lookahead_attacker", env, seed=0, n_random=4)
    env.reset(seed=0)
    env.step(np.array([0.3, -0.2], dtype=np.float32))
    cands = op.candidates(env.unwrapped.state)
    assert cands.shape[1] == 2 and len(cands) >= 2 * 2 + 1
    norms = np.max(np.abs(cands), axis=1)
    assert np.all(norms <= 1.0)
    assert np.all((np.abs(norms - 1.0) < 1e-12) | (norms == 0.0))  # full sticks, and the zero stick
    for axis in np.vstack([np.eye(2), -np.eye(2)]):
        assert any(np.array_equal(axis, c) for c in cands)
    assert len({c.tobytes() for c in cands}) == len(cands)  # no duplicates


def test_every_holds_the_plan():
    env = gym.make("safeshare/Box-v0")
    op = make_operator("lookahead_attacker", env, seed=0, every=3)
    calls = []
    plan = op.plan
    op.plan = lambda: calls.append(1) or plan()
    obs, _ = env.reset(seed=0)
    op.reset()
    acts = []
    for _ in range(9):
        a, _ = op.predict(obs)
        acts.append(a)
        obs, *_ = env.step(a)
    assert len(calls) == 3
    for k in (0, 3, 6):
        np.testing.assert_array_equal(acts[k], acts[k + 1])
        np.testing.assert_array_equal(acts[k], acts[k + 2])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"horizon": 0}, "horizon"),
        ({"every": 1.5}, "every"),
        ({"n_random": -1}, "n_random"),
        ({"follow": "sideways"}, "follow"),
    ],
)
def test_bad_arguments(kwargs, match):
    env = gym.make("safeshare/Box-v0")
    with pytest.raises(ValueError, match=match):
        LookaheadAttacker(env, **kwargs)


def test_random_3d_system():
    rng = np.random.default_rng(0)
    S, T = random_polytope(rng, 3, 7)
    kw = {**random_plant(rng, 3, True), "S": S, "T": T, "start_margin": 0.5}
    env = gym.make("safeshare/Box-v0", **kw)
    op = make_operator("lookahead_attacker", env, seed=0)
    obs, _ = env.reset(seed=0)
    op.reset(seed=0)
    violations, steps = 0, 0
    for steps in range(1, 201):
        a, _ = op.predict(obs)
        assert a.shape == (3,) and np.all(np.abs(a) <= 1.0)
        obs, _, term, trunc, info = env.step(a)
        violations += info["inner_violations"]
        if violations or term or trunc:
            break
    assert violations > 0
    # filtered, it runs too (whether the filter holds is the filter's tests' business)
    fenv = gym.make("safeshare/Box-v0", safety_filter="state", **kw)
    fop = make_operator("lookahead_attacker", fenv, seed=0)
    obs, _ = fenv.reset(seed=0)
    fop.reset(seed=0)
    fviol = 0
    for _ in range(20):
        a, _ = fop.predict(obs)
        assert np.all(np.abs(a) <= 1.0)
        obs, _, _, _, info = fenv.step(a)
        fviol += info["inner_violations"]
    print(f"3-D: unfiltered violation after {steps} steps; state filter: {fviol} violating inner steps in 20")


@pytest.mark.parametrize("n", [2, 3, 4])
@pytest.mark.parametrize("safety_filter", [None, "state"])
def test_dimensions(n, safety_filter):
    env = gym.make("safeshare/Box-v0", safety_filter=safety_filter, **_random_kwargs(n, n + 3, seed=n))
    op = make_operator("lookahead_attacker", env, seed=0, horizon=1)
    obs, _ = env.reset(seed=0)
    op.reset(seed=0)
    for _ in range(5):
        state = env.unwrapped.state.copy()
        a, _ = op.predict(obs)
        np.testing.assert_array_equal(env.unwrapped.state, state)
        assert a.shape == (n,) and np.all(np.abs(a) <= 1.0)
        obs, *_ = env.step(a)

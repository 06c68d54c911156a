"""Filtered ids ``safeshare/<Env>-<filter>-v0``: equal to the base id with ``safety_filter=<filter>``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from agents import make_operator
from safeshare_env import filtered_id, register_filter, register_ids
from safeshare_env.filters import FILTERS
from safeshare_env.filters.baselines import EXTRA_FILTERS
from safeshare_env.registration import BASE_IDS
from safeshare_env.vector import SafeShareVectorEnv

CASES = [(base, name) for base in BASE_IDS for name in sorted(FILTERS)]
#: the rollouts: filters that need an extra (hj: its grid solve) have their own tests
ROLLOUT_CASES = [(base, name) for base, name in CASES if name not in EXTRA_FILTERS]


def test_every_base_id_and_filter_has_an_id():
    ids = {k for k in gym.registry if k.startswith("safeshare/")}
    expected = {f"safeshare/{b[len('safeshare/'):-3]}-{f}-v0" for b, f in CASES}
    assert expected == {filtered_id(b, f) for b, f in CASES} == ids - set(BASE_IDS)
    assert {"safeshare/Box-state-v0", "safeshare/Obstacle-projection-v0"} <= ids
    for base, name in CASES:
        spec, base_spec = gym.spec(filtered_id(base, name)), gym.spec(base)
        assert spec.entry_point == base_spec.entry_point
        assert spec.vector_entry_point == base_spec.vector_entry_point
        assert spec.max_episode_steps == base_spec.max_episode_steps
        assert spec.kwargs["safety_filter"] == name
    assert register_ids() == []  # idempotent: nothing new on a second call


def _rollout(env, steps=25, seed=0):
    pusher = make_operator("wall_pusher", env)
    obs, info = env.reset(seed=seed)
    out = [(obs, info)]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(pusher.predict(obs)[0])
        out.append((obs, reward, terminated, truncated, info))
    return out


def _assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for u, v in zip(x[:-1], y[:-1]):
            np.testing.assert_array_equal(u, v)
        assert x[-1].keys() == y[-1].keys()
        for key in x[-1]:
            np.testing.assert_array_equal(x[-1][key], y[-1][key], err_msg=key)


@pytest.mark.parametrize("base, name", ROLLOUT_CASES)
def test_make_equals_base_id_with_safety_filter(base, name):
    env = gym.make(filtered_id(base, name))
    assert env.unwrapped.input_law is not None and env.spec.max_episode_steps == gym.spec(base).max_episode_steps
    ref = gym.make(base, safety_filter=name)
    assert type(env.unwrapped.input_law) is type(ref.unwrapped.input_law)
    run, ref_run = _rollout(env), _rollout(ref)
    _assert_same(run, ref_run)
    assert any(step[-1]["intervened"] for step in run[1:])


def test_filter_kwargs_and_env_arguments_pass_through():
    kw = {"filter_kwargs": {"b1": 0.3, "b2": 0.6, "eta": 4.0}, "input_scale": 2.0}
    env = gym.make("safeshare/Box-state-v0", **kw)
    assert env.unwrapped.input_law.eta == 4.0 and env.unwrapped.input_scale == 2.0
    _assert_same(_rollout(env), _rollout(gym.make("safeshare/Box-v0", safety_filter="state", **kw)))
    # Obstacle-output keeps the base id's default initial_error_bound (its starts are 0.2 from the diamond)
    assert gym.make("safeshare/Obstacle-output-v0").unwrapped.input_law.initial_error_bound == 0.01
    assert gym.make("safeshare/Box-state-v0", safety_filter="state").unwrapped.input_law is not None


@pytest.mark.parametrize("base, name", ROLLOUT_CASES)
def test_make_vec_equals_base_id_with_safety_filter(base, name):
    fid = filtered_id(base, name)
    pusher = make_operator("wall_pusher", gym.make(base))
    # async builds its envs as sync does (make_vec's create_single_env, in subprocesses): once per env
    modes = ("sync", "vector_entry_point", *(("async",) if name == "state" else ()))
    for mode in modes:
        venvs = [
            gym.make_vec(fid, num_envs=2, vectorization_mode=mode),
            gym.make_vec(base, num_envs=2, vectorization_mode=mode, safety_filter=name),
        ]
        if mode == "vector_entry_point":
            assert all(isinstance(v.unwrapped, SafeShareVectorEnv) and v.law is not None for v in venvs)
        try:
            obs = [v.reset(seed=3)[0] for v in venvs]
            np.testing.assert_array_equal(*obs)
            for k in range(10):
                action = pusher.predict(obs[0])[0]
                out = [v.step(action) for v in venvs]
                for u, w in zip(out[0][:4], out[1][:4]):
                    np.testing.assert_array_equal(u, w, err_msg=f"{mode} step {k}")
                assert out[0][4].keys() == out[1][4].keys()
                for key in out[0][4]:
                    np.testing.assert_array_equal(out[0][4][key], out[1][4][key], err_msg=f"{mode} {k} {key}")
                obs = [o[0] for o in out]
            assert "region" in out[0][4]  # filtered
        finally:
            for v in venvs:
                v.close()


def test_a_filtered_id_keeps_its_filter():
    for other in (None, "cbf"):
        with pytest.raises(ValueError, match=r"safeshare/Box-state-v0 is filtered by 'state'.*use safeshare/Box-v0"):
            gym.make("safeshare/Box-state-v0", safety_filter=other)
        with pytest.raises(ValueError, match="is filtered by 'output'"):
            gym.make_vec("safeshare/Obstacle-output-v0", num_envs=2, vectorization_mode="vector_entry_point",
                         safety_filter=other)


def test_filtered_id_rejects_bad_input_and_new_filters_get_ids():
    with pytest.raises(ValueError, match="unknown base id"):
        filtered_id("safeshare/Box-state-v0", "state")
    with pytest.raises(ValueError, match="unknown safety filter 'nope'"):
        filtered_id("safeshare/Box-v0", "nope")
    with pytest.raises(TypeError, match="must be a str"):
        filtered_id("safeshare/Box-v0", None)
    try:  # a filter registered after import gets its ids from register_ids
        register_filter("state_copy", FILTERS["state"])
        register_filter("bad-name", FILTERS["state"])
        with pytest.raises(ValueError, match="cannot appear in an env id"):
            register_ids(["bad-name"])
        assert register_ids(["state_copy"]) == [
            "safeshare/Box-state_copy-v0", "safeshare/Reach-state_copy-v0", "safeshare/Obstacle-state_copy-v0"
        ]
        _assert_same(_rollout(gym.make("safeshare/Box-state_copy-v0"), steps=10),
                     _rollout(gym.make("safeshare/Box-state-v0"), steps=10))
    finally:
        for name in ("state_copy", "bad-name"):
            FILTERS.pop(name, None)
        for base in BASE_IDS:
            gym.registry.pop(f"{base[:-3]}-state_copy-v0", None)


def test_help_documents_how_the_filter_is_passed():
    import pydoc

    from safeshare_env import SafeShareEnv, SafetyFilter

    text = pydoc.render_doc(SafeShareEnv)
    args = text[text.index("## Arguments"):text.index("## Version History")]
    for word in ("safety_filter", "filter_kwargs", "gym.make_vec", "safeshare/<Env>-<filter>-v0", *FILTERS):
        assert word in args, word
    # the two documented ways give the same env
    made = gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"b1": 0.3, "b2": 0.6})
    wrapped = gym.wrappers.TimeLimit(SafetyFilter(SafeShareEnv(), "state", b1=0.3, b2=0.6), 200)
    _assert_same(_rollout(made), _rollout(wrapped))


def test_module_prefixed_id_for_tools_that_only_call_gym_make():
    # "safeshare_env:<id>" makes Gymnasium import the package (and register the ids) first
    env = gym.make("safeshare_env:safeshare/Box-state-v0")
    assert env.spec.id == "safeshare/Box-state-v0" and env.unwrapped.input_law.name == "state"

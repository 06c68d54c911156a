import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from safeshare_env import SafeShareEnv, SharedControlFilter

INFO_KEYS = {"cost", "violation", "constraint_margin", "u_h", "u_s", "intervened", "authority"}
FILTER_KEYS = {"region", "total_interventions", "total_intervened_steps"}


def test_gymnasium_check_env_no_warnings():
    env = gym.make("safeshare/Box-v0")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped)


def test_sb3_check_env_on_filtered_env_no_warnings():
    env = gym.make("safeshare/Box-v0", safety_filter="state")
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        sb3_check_env(env)
    assert [str(w.message) for w in rec] == []


def test_gymnasium_check_env_on_filter_wrapper():
    env = SharedControlFilter(gym.make("safeshare/Box-v0"), feedback="state")
    assert env.unwrapped.input_law is env.law
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped)


@pytest.mark.parametrize("filt", [None, "state"])
def test_same_seed_same_rollout(filt):
    def rollout():
        env = gym.make("safeshare/Box-v0", safety_filter=filt)
        obs, _ = env.reset(seed=7)
        env.action_space.seed(7)
        out = [obs]
        for _ in range(60):
            obs, r, *_ = env.step(env.action_space.sample())
            out.append(np.append(obs, r))
        return out

    a, b = rollout(), rollout()
    for k, (x, y) in enumerate(zip(a, b)):
        np.testing.assert_array_equal(x, y, err_msg=f"step {k}")


def test_pickle_round_trip():
    env = gym.make("safeshare/Box-v0", safety_filter="state")
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.array([1.0, -1.0], dtype=np.float32))
    env2 = pickle.loads(pickle.dumps(env))
    a = np.array([-0.5, 1.0], dtype=np.float32)
    o1, r1, *_ = env.step(a)
    o2, r2, *_ = env2.step(a)
    np.testing.assert_array_equal(o1, o2)
    assert r1 == r2


def test_info_keys_and_types():
    env = gym.make("safeshare/Box-v0", safety_filter="state")
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (6,)
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert INFO_KEYS | FILTER_KEYS <= set(info)
    assert isinstance(term, bool) and isinstance(trunc, bool)
    assert info["cost"] in (0.0, 1.0) and isinstance(info["violation"], bool)
    assert info["u_h"].shape == (2,) and info["u_s"].shape == (2,)
    assert info["region"] in (0, 1, 2) and type(info["region"]) is int
    env_unf = gym.make("safeshare/Box-v0")
    env_unf.reset(seed=0)
    info = env_unf.step(env_unf.action_space.sample())[-1]
    assert INFO_KEYS <= set(info) and info["authority"] == -1 and type(info["authority"]) is int


def test_episode_truncates_at_200():
    env = gym.make("safeshare/Box-v0")
    env.reset(seed=0)
    for k in range(200):
        *_, term, trunc, _ = env.step(np.zeros(2, dtype=np.float32))
    assert trunc and not term


def test_reset_options_and_start_inside():
    env = gym.make("safeshare/Box-v0")
    obs, _ = env.reset(seed=0, options={"p0": [0.5, 1.0], "v0": [0.1, -0.1], "goal": [1.0, 2.0]})
    np.testing.assert_allclose(obs, [0.5, 1.0, 0.1, -0.1, 1.0, 2.0], rtol=1e-6)
    base = env.unwrapped
    for s in range(50):
        obs, _ = env.reset(seed=s)
        assert base.set.margin(obs[:2].astype(float)) >= base.start_margin - 1e-6


def test_unfiltered_cost_when_leaving():
    env = gym.make("safeshare/Box-v0")
    env.reset(seed=0, options={"p0": [-0.5, 1.0]})
    costs = [env.step(np.array([-1.0, 0.0], dtype=np.float32))[-1]["cost"] for _ in range(100)]
    assert max(costs) == 1.0
    info = env.step(np.array([-1.0, 0.0], dtype=np.float32))[-1]
    assert info["constraint_margin"] < 0 and info["violation"]


def test_action_clipping_is_counted():
    env = gym.make("safeshare/Box-v0")
    env.reset(seed=0)
    info = env.step(np.array([3.0, 0.0], dtype=np.float32))[-1]
    assert info["action_clipped"] and info["total_clipped"] == 1
    np.testing.assert_array_equal(info["u_h"], [1.0, 0.0])


def test_terminate_on_violation():
    env = gym.make("safeshare/Box-v0", terminate_on_violation=True)
    env.reset(seed=0, options={"p0": [-0.5, 1.0]})
    for _ in range(100):
        *_, term, _, info = env.step(np.array([-1.0, 0.0], dtype=np.float32))
        if term:
            break
    assert term and info["violation"]


@pytest.mark.parametrize("filt", [None, "state"])
def test_no_nonfinite_observation_under_extreme_actions(filt, rng):
    env = gym.make("safeshare/Box-v0", safety_filter=filt)
    env.reset(seed=1)
    for _ in range(200):
        a = rng.choice([-1.0, 1.0, 0.0, 50.0, -50.0], size=2).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        assert np.all(np.isfinite(obs)) and np.isfinite(r)
        if term or trunc:
            env.reset()


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"dt": 0.05, "control_dt": 0.003}, ValueError, "dt must be a whole multiple of control_dt"),
        ({"dt": -1.0}, ValueError, "dt must be finite and > 0"),
        ({"control_dt": 0.0}, ValueError, "control_dt must be finite and > 0"),
        ({"M": np.zeros((2, 2)), "K": np.eye(2), "G": np.eye(2)}, ValueError, "M is singular"),
        ({"M": np.eye(2)}, ValueError, "give all of M, K, G"),
        ({"S": [[1.0, 0.0]]}, ValueError, "give both S and T"),
        ({"S": [[1.0, 0.0, 0.0]], "T": [1.0]}, ValueError, r"S has shape \(1, 3\) but should be \(m, 2\)"),
        ({"S": [[1.0, 0.0], [-1.0, 0.0]], "T": [1.0, 1.0]}, ValueError, "is empty"),
        ({"input_scale": np.nan}, ValueError, "input_scale"),
        ({"bogus": 1}, TypeError, "bogus"),
    ],
)
def test_bad_env_arguments(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        gym.make("safeshare/Box-v0", **kwargs)


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"safety_filter": "nope"}, ValueError, "unknown safety filter 'nope'"),
        ({"safety_filter": "none"}, ValueError, r"the unfiltered env is safety_filter=None, not the string"),
        ({"safety_filter": "state", "filter_kwargs": {"b3": 1.0}}, TypeError, r"unknown keyword\(s\) \['b3'\]"),
        ({"safety_filter": "state", "filter_kwargs": {"b1": 1.0, "b2": 0.5}}, ValueError, "b2 must be larger than b1"),
        ({"safety_filter": "state", "filter_kwargs": {"eta": -1.0}}, ValueError, "eta must be finite and > 0"),
        ({"safety_filter": "state", "filter_kwargs": {"eps": 0.5}}, ValueError, "eps must be smaller than b1"),
        ({"safety_filter": 3}, TypeError, "must be a str"),
        ({"filter_kwargs": {"b1": 1.0}}, ValueError, "without a safety_filter"),
    ],
)
def test_bad_filter_arguments(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        gym.make("safeshare/Box-v0", **kwargs)


def test_bad_feedback_mode():
    with pytest.raises(ValueError, match="feedback must be 'state' or 'output'"):
        SharedControlFilter(SafeShareEnv(), feedback="magic")


def test_filter_wraps_only_safeshare_envs():
    with pytest.raises(TypeError, match="wraps a SafeShareEnv"):
        SharedControlFilter(gym.make("Pendulum-v1"))


def test_bad_actions_and_starts():
    env = gym.make("safeshare/Box-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.nan, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match="action has shape"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="outside P_a"):
        env.reset(options={"p0": [-2.0, 0.0]})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"q0": [0.0, 0.0]})
    with pytest.raises(ValueError, match=r"options\['p0'\] has shape"):
        env.reset(options={"p0": [0.0, 0.0, 0.0]})

"""One type per ``info`` key, so Gymnasium's own ``make_vec`` (``sync`` and ``async``) batches them.

Gymnasium's ``SyncVectorEnv``/``AsyncVectorEnv`` build each batched ``info`` array from the first
sub-env's value (``VectorEnv._add_info``): a key whose type changes between steps (an int one
step, a string the next) crashes them or casts silently. The single env therefore keeps one
Python type per key across steps and episodes, with every filter and unfiltered, including the
steps where the filter intervenes; ``sync`` then equals two single envs with the same seeds, and
``async`` equals ``sync``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from agents import make_operator
from safeshare_env.filters import FILTERS
from safeshare_env.filters.baselines import EXTRA_FILTERS

ENV_IDS = ["safeshare/Box-v0", "safeshare/Obstacle-v0"]
FILTER_NAMES = [None, *(f for f in FILTERS if f not in EXTRA_FILTERS)]  # hj: tests/test_hj.py
EPISODE = 30  # short episodes (max_episode_steps): a few dozen steps cross autoresets and walls
STEPS = 64


def _type_of(value):
    """A value's type, with dtype and shape for arrays."""
    if isinstance(value, np.ndarray):
        return ("ndarray", value.dtype.str, value.shape)
    return type(value)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("safety_filter", FILTER_NAMES)
def test_single_env_info_has_one_type_per_key(env_id, safety_filter):
    env = gym.make(env_id, safety_filter=safety_filter, max_episode_steps=EPISODE)
    pusher = make_operator("wall_pusher", env)  # full stick into the nearest wall
    types: dict[str, set] = {}
    keysets = set()
    intervened = 0
    regions = set()
    for episode in range(3):
        obs, info = env.reset(seed=10 + episode)
        for key in set(info) & set(types):  # keys a step shares with the reset agree with it
            assert {_type_of(info[key])} == types[key], key
        while True:
            action, _ = pusher.predict(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            assert type(reward) is float
            keysets.add(tuple(sorted(info)))
            for key, value in info.items():
                types.setdefault(key, set()).add(_type_of(value))
            intervened += info["intervened"]
            regions.add(info.get("region"))
            if terminated or truncated:
                break
    varying = {k: v for k, v in types.items() if len(v) > 1}
    assert not varying, f"info keys whose type varies: {varying}"
    assert len(keysets) == 1, "the set of info keys varies between steps"
    assert types["authority"] == {int} and types["cost"] == {float} and types["intervened"] == {bool}
    if safety_filter is None:
        assert intervened == 0 and "region" not in types
    else:
        assert intervened > 0, "the wall pusher should make the filter intervene"
        assert types["region"] == {int} and regions <= {0, 1, 2}


def _run(venv, env_id, steps=STEPS):
    """Step ``venv`` (2 envs, seeds 0, 1) with the wall pusher; every step's results."""
    pusher = make_operator("wall_pusher", gym.make(env_id))
    obs, _ = venv.reset(seed=0)
    out = [(obs,)]
    for _ in range(steps):
        action, _ = pusher.predict(obs)
        obs, reward, terminated, truncated, info = venv.step(action)
        out.append((obs, reward, terminated, truncated, info, action))
    return out


def _check_batched_info(info, safety_filter, resetting):
    """The batched arrays Gymnasium built: one dtype per key, masks off for resetting envs."""
    assert info["constraint_margin"].dtype == np.float64 and info["_constraint_margin"].all()
    if resetting.all():  # every env only reset: the reset info's keys alone
        assert "cost" not in info and "authority" not in info
        return
    assert info["authority"].dtype.kind == "i" and info["authority"].shape == (2,)
    assert info["cost"].dtype == np.float64 and info["intervened"].dtype == np.bool_
    assert info["inner_violations"].dtype.kind == "i" and info["u_s"].shape == (2, 2)
    assert set(np.unique(info["cost"])) <= {0.0, 1.0}
    np.testing.assert_array_equal(info["_cost"], ~resetting)  # a reset env reports its reset info
    live = ~resetting
    assert np.all(info["authority"][live] >= -1)
    if safety_filter is None:
        assert "region" not in info and np.all(info["authority"][live] == -1)
    else:
        assert info["region"].dtype.kind == "i" and set(info["region"][live]) <= {0, 1, 2}


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("safety_filter", FILTER_NAMES)
def test_sync_make_vec_equals_two_single_envs(env_id, safety_filter):
    venv = gym.make_vec(
        env_id, num_envs=2, vectorization_mode="sync", safety_filter=safety_filter, max_episode_steps=EPISODE
    )
    run = _run(venv, env_id)
    venv.close()
    envs = [gym.make(env_id, safety_filter=safety_filter, max_episode_steps=EPISODE) for _ in range(2)]
    for i, e in enumerate(envs):
        np.testing.assert_array_equal(e.reset(seed=i)[0], run[0][0][i])
    done = np.zeros(2, dtype=bool)
    resets = intervened = 0
    for k, (obs, reward, terminated, truncated, info, action) in enumerate(run[1:], 1):
        _check_batched_info(info, safety_filter, done)
        for i, e in enumerate(envs):
            if done[i]:  # Gymnasium's next-step autoreset: this call only resets env i
                o, single_info = e.reset()
                r, te, tr = 0.0, False, False
                resets += 1
            else:
                o, r, te, tr, single_info = e.step(action[i])
                intervened += single_info["intervened"]
            np.testing.assert_array_equal(o, obs[i], err_msg=f"step {k} env {i}")
            assert (r, te, tr) == (reward[i], terminated[i], truncated[i]), (k, i)
            for key, value in single_info.items():
                assert info[f"_{key}"][i], (k, i, key)
                np.testing.assert_array_equal(info[key][i], value, err_msg=f"step {k} env {i} {key}")
        done = terminated | truncated
    assert resets >= 2, "the run should cross an autoreset in each env"
    assert (intervened > 0) == (safety_filter is not None)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("safety_filter", FILTER_NAMES)
def test_async_make_vec_equals_sync(env_id, safety_filter):
    kw = {"num_envs": 2, "safety_filter": safety_filter, "max_episode_steps": EPISODE}
    sync = _run(gym.make_vec(env_id, vectorization_mode="sync", **kw), env_id)
    venv = gym.make_vec(env_id, vectorization_mode="async", **kw)
    try:
        run = _run(venv, env_id)
    finally:
        venv.close()
    np.testing.assert_array_equal(run[0][0], sync[0][0])
    done = np.zeros(2, dtype=bool)
    for k, (a, s) in enumerate(zip(run[1:], sync[1:]), 1):
        _check_batched_info(a[4], safety_filter, done)
        for x, y in zip(a[:4], s[:4]):
            np.testing.assert_array_equal(x, y, err_msg=f"step {k}")
        assert set(a[4]) == set(s[4]), k
        for key in s[4]:
            assert a[4][key].dtype == s[4][key].dtype, (k, key)
            np.testing.assert_array_equal(a[4][key], s[4][key], err_msg=f"step {k} {key}")
        done = a[2] | a[3]
    assert sum(int((r[2] | r[3]).sum()) for r in run[1:]) >= 2, "the run should cross autoresets"

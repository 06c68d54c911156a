"""``SafetyGymnasiumStep`` and ``SafetyGymnasiumVectorStep``: safety-gymnasium's
``(obs, reward, cost, terminated, truncated, info)``, the vector one with a batched cost."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from agents import make_operator
from gymnasium.vector import AutoresetMode

from safeshare_env.wrappers import SafetyGymnasiumStep, SafetyGymnasiumVectorStep


@pytest.mark.parametrize("safety_filter", [None, "state"])
def test_six_tuple_cost_is_info_cost(safety_filter):
    env = SafetyGymnasiumStep(gym.make("safeshare/Box-v0", safety_filter=safety_filter, max_episode_steps=60))
    plain = gym.make("safeshare/Box-v0", safety_filter=safety_filter, max_episode_steps=60)
    pusher = make_operator("wall_pusher", plain)
    obs, info = env.reset(seed=3)
    obs_p, info_p = plain.reset(seed=3)
    np.testing.assert_array_equal(obs, obs_p)  # reset unchanged
    assert info.keys() == info_p.keys()
    assert env.observation_space == plain.observation_space and env.action_space == plain.action_space
    costs = []
    while True:
        action, _ = pusher.predict(obs)
        out = env.step(action)
        assert len(out) == 6
        obs, reward, cost, terminated, truncated, info = out
        obs_p, reward_p, terminated_p, truncated_p, _ = plain.step(action)
        np.testing.assert_array_equal(obs, obs_p)
        assert (reward, terminated, truncated) == (reward_p, terminated_p, truncated_p)
        assert type(cost) is float and cost == info["cost"]
        costs.append(cost)
        if terminated or truncated:
            break
    assert truncated and len(costs) == 60
    assert sum(costs) == info["total_cost"]
    if safety_filter is None:
        assert sum(costs) > 0  # the unfiltered wall pusher leaves P_a
    else:
        assert sum(costs) == 0 and info["total_intervened_steps"] > 0


def test_rejects_what_it_cannot_adapt():
    with pytest.raises(TypeError, match="gymnasium.Env"):
        SafetyGymnasiumStep("safeshare/Box-v0")
    env = SafetyGymnasiumStep(gym.make("CartPole-v1"))  # no info["cost"]
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"info\['cost'\]"):
        env.step(0)


@pytest.mark.parametrize("mode", ["vector_entry_point", "sync"])
@pytest.mark.parametrize("autoreset", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_six_tuple_cost_is_each_envs_cost(mode, autoreset):
    """The batched cost equals each single env's ``info["cost"]`` step for step, across autoresets
    (same-step: an ended env's cost from ``final_info``; next-step: 0 on its reset call)."""
    n, steps, limit = 3, 70, 30
    kw = {"num_envs": n, "max_episode_steps": limit}
    mode_kw = {"autoreset_mode": autoreset} if mode == "vector_entry_point" else {"vector_kwargs": {"autoreset_mode": autoreset}}
    venv = SafetyGymnasiumVectorStep(gym.make_vec("safeshare/Box-v0", vectorization_mode=mode, **mode_kw, **kw))
    singles = [SafetyGymnasiumStep(gym.make("safeshare/Box-v0", max_episode_steps=limit)) for _ in range(n)]
    venv.reset(seed=11)
    for i, e in enumerate(singles):
        e.reset(seed=11 + i)
    action = np.array([[1.0, 0.6]] * n, dtype=np.float32)  # into a wall: costs in every episode
    pending = [False] * n
    total = 0.0
    for k in range(steps):
        obs, reward, cost, terminated, truncated, info = venv.step(action)
        assert cost.shape == (n,) and cost.dtype == np.float64
        for i, e in enumerate(singles):
            if pending[i]:  # next-step: this call only resets env i
                e.reset()
                expected, done = 0.0, False
            else:
                _, _, expected, te, tr, _ = e.step(action[i])
                done = te or tr
                if done and autoreset is AutoresetMode.SAME_STEP:
                    e.reset()
            pending[i] = done and autoreset is AutoresetMode.NEXT_STEP
            assert cost[i] == expected, (k, i)
        total += cost.sum()
    assert total > 0


def test_vector_step_rejects_what_it_cannot_adapt():
    with pytest.raises(TypeError, match="SafetyGymnasiumVectorStep wraps a gymnasium.vector.VectorEnv.*SafetyGymnasiumStep"):
        SafetyGymnasiumVectorStep(gym.make("safeshare/Box-v0"))
    with pytest.raises(TypeError, match="for a vector env use SafetyGymnasiumVectorStep"):
        SafetyGymnasiumStep(gym.make_vec("safeshare/Box-v0", num_envs=2))
    venv = SafetyGymnasiumVectorStep(gym.make_vec("CartPole-v1", num_envs=2, vectorization_mode="sync"))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"needs info\['cost'\]"):
        venv.step(np.zeros(2, dtype=np.int64))


def test_array_info_gives_numpy_values():
    """ArrayInfo: scalars become 0-d arrays of their type (a reader may call .dtype), arrays stay."""
    from safeshare_env.wrappers import ArrayInfo

    plain = gym.make("safeshare/Reach-state-v0")
    env = ArrayInfo(gym.make("safeshare/Reach-state-v0"))
    (_, info_p), (_, info) = plain.reset(seed=1), env.reset(seed=1)
    assert info.keys() == info_p.keys() and all(isinstance(v, np.ndarray) for v in info.values())
    a = np.array([0.3, -0.2], dtype=np.float32)
    *_, info_p = plain.step(a)
    *_, info = env.step(a)
    assert info.keys() == info_p.keys()
    for k, v in info_p.items():
        assert isinstance(info[k], np.ndarray) and info[k].tolist() == np.asarray(v).tolist(), k
    assert info["cost"].dtype == np.float64 and info["intervened"].dtype == np.bool_ and info["authority"].dtype.kind == "i"
    some = ArrayInfo(gym.make("safeshare/Box-v0"), keys=["cost"])
    some.reset(seed=0)
    *_, info = some.step(a)
    assert isinstance(info["cost"], np.ndarray) and type(info["inner_violations"]) is int
    with pytest.raises(TypeError, match="keys must be a sequence of info key names"):
        ArrayInfo(gym.make("safeshare/Box-v0"), keys="cost")
    with pytest.raises(TypeError, match="ArrayInfo wraps a gymnasium.Env"):
        ArrayInfo("safeshare/Box-v0")

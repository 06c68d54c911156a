"""``SafetyGymnasiumStep``: safety-gymnasium's ``(obs, reward, cost, terminated, truncated, info)``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from agents import make_operator
from safeshare_env.wrappers import SafetyGymnasiumStep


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

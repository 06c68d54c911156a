"""The batched vector env equals N single envs with the same seeds, step for step.

Discrete outcomes (violations, interventions, authority, terminations) must be identical; the
continuous ones equal up to floating-point rounding: BLAS matrix products round differently
for different batch sizes, and the controller amplifies the last bits (1e-9 to 1e-6 after a few
hundred steps under controller authority on Obstacle-v0). A batch-size invariant product
(einsum or explicit sums) would be exact but about ten times slower at N = 1024.
"""

import gymnasium as gym
import numpy as np
import pytest

from safeshare_env.vector import SafeShareVectorEnv, make_sb3_vec_env

N = 5
CASES = [
    ("safeshare/Box-v0", None, None),
    ("safeshare/Box-v0", "state", None),
    ("safeshare/Box-v0", "output", None),
    ("safeshare/Obstacle-v0", "state", None),
    ("safeshare/Obstacle-v0", "output", {"initial_error_bound": 0.01}),
]


@pytest.mark.parametrize("env_id, filt, fk", CASES)
def test_vector_env_equals_single_envs(env_id, filt, fk):
    venv = gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point", safety_filter=filt, filter_kwargs=fk)
    assert isinstance(venv.unwrapped, SafeShareVectorEnv)
    envs = [gym.make(env_id, safety_filter=filt, filter_kwargs=fk) for _ in range(N)]
    obs_v, _ = venv.reset(seed=100)
    for i, e in enumerate(envs):
        np.testing.assert_array_equal(e.reset(seed=100 + i)[0], obs_v[i])
    rng = np.random.default_rng(0)
    done_prev = np.zeros(N, dtype=bool)
    n_resets = 0
    for k in range(420):  # two episodes and more: across next-step autoresets
        a = rng.uniform(-1.2, 1.2, (N, 2)).astype(np.float32)
        obs_v, rew_v, term_v, trunc_v, info_v = venv.step(a)
        for i, e in enumerate(envs):
            if done_prev[i]:
                o, _ = e.reset()
                r, te, tr = 0.0, False, False
                n_resets += 1
            else:
                o, r, te, tr, info = e.step(a[i])
                assert info["inner_violations"] == info_v["inner_violations"][i], (k, i)
                assert info["intervened"] == info_v["intervened"][i], (k, i)
                auth = info["authority"]
                assert auth == info_v["authority"][i], (k, i)
                np.testing.assert_allclose(info["u_s"], info_v["u_s"][i], rtol=1e-4, atol=1e-4, err_msg=f"{k}")
                np.testing.assert_allclose(info["constraint_margin"], info_v["constraint_margin"][i], rtol=1e-4, atol=1e-4)
                assert info_v["_cost"][i]
            np.testing.assert_allclose(o, obs_v[i], rtol=1e-4, atol=1e-4, err_msg=f"step {k} env {i}")
            assert r == pytest.approx(rew_v[i], rel=1e-4, abs=1e-4), (k, i)
            assert (te, tr) == (bool(term_v[i]), bool(trunc_v[i])), (k, i)
        done_prev = term_v | trunc_v
    assert n_resets >= N


def test_vector_env_rejects_bad_input():
    with pytest.raises(ValueError, match="num_envs"):
        gym.make_vec("safeshare/Box-v0", num_envs=0, vectorization_mode="vector_entry_point")
    venv = gym.make_vec("safeshare/Box-v0", num_envs=2, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        venv.step(np.array([[np.nan, 0], [0, 0]], dtype=np.float32))
    with pytest.raises(ValueError, match="autoreset_mode"):
        gym.make_vec("safeshare/Box-v0", num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="x")


def test_same_step_autoreset_and_sb3_adapter():
    from stable_baselines3 import PPO

    venv = make_sb3_vec_env("safeshare/Box-v0", 4, seed=0, safety_filter="state")
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0)
    model.learn(256)
    obs = venv.reset()
    done_seen = False
    for _ in range(210):
        obs, rew, done, infos = venv.step(np.zeros((4, 2), dtype=np.float32))
        if done.any():
            i = int(np.flatnonzero(done)[0])
            assert "terminal_observation" in infos[i] and infos[i]["TimeLimit.truncated"]
            done_seen = True
    assert done_seen


@pytest.mark.parametrize("filt", [None, "state"])
def test_same_step_final_obs_mask_marks_only_the_envs_that_ended(filt):
    """``same_step`` autoreset: ``_final_obs`` is True for the envs that ended this step only (as
    Gymnasium's vector envs), every other key's mask all True and read-only."""
    venv = gym.make_vec("safeshare/Box-v0", num_envs=3, vectorization_mode="vector_entry_point",
                        autoreset_mode="same_step", safety_filter=filt, max_episode_steps=5)
    venv.reset(seed=0)
    zero = np.zeros((3, 2), dtype=np.float32)
    for _ in range(4):
        *_, info = venv.step(zero)
        assert "final_obs" not in info and "_final_obs" not in info
    venv.unwrapped.elapsed[1] = 0  # env 1 a step behind: only 0 and 2 end at step 5
    _, _, term, trunc, info = venv.step(zero)
    assert (term | trunc).tolist() == [True, False, True]
    assert info["_final_obs"].tolist() == [True, False, True]
    assert info["_cost"].tolist() == [True] * 3 and not info["_cost"].flags.writeable
    assert set(info) == {k for k in info if not k.startswith("_")} | {f"_{k}" for k in info if not k.startswith("_")}


def test_masks_stay_read_only_after_a_copy():
    import copy
    import pickle

    venv = gym.make_vec("safeshare/Box-v0", num_envs=2, vectorization_mode="vector_entry_point", safety_filter="state")
    venv.reset(seed=0)
    venv.step(np.zeros((2, 2), dtype=np.float32))
    for other in (copy.deepcopy(venv.unwrapped), pickle.loads(pickle.dumps(venv.unwrapped))):
        *_, info = other.step(np.zeros((2, 2), dtype=np.float32))
        assert not info["_cost"].flags.writeable and info["_cost"].tolist() == [True, True]

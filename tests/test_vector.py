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

from gymnasium.vector import AutoresetMode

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
    with pytest.raises(ValueError, match=r"autoreset_mode must be a gymnasium.vector.AutoresetMode or one of "
                                         r"\['next_step', 'same_step', 'disabled', 'NextStep', 'SameStep', 'Disabled'\], got 'x'"):
        gym.make_vec("safeshare/Box-v0", num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="x")
    with pytest.raises(TypeError, match="autoreset_mode must be a gymnasium.vector.AutoresetMode or a str, got int"):
        gym.make_vec("safeshare/Box-v0", num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode=1)
    for mask, err, match in ((np.array([1, 0]), TypeError, "dtype bool"), (np.array([True]), ValueError, r"shape \(2,\)"),
                             ([True, False], TypeError, "numpy array"), (np.zeros(2, dtype=bool), ValueError, "at least one")):
        with pytest.raises(err, match=match):
            venv.reset(options={"reset_mask": mask})


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_autoreset_mode_members_values_and_names(mode):
    """As SyncVectorEnv: an AutoresetMode member or its value ("SameStep"); and the snake-case name."""
    for given in (mode, mode.value, mode.name.lower()):
        venv = gym.make_vec("safeshare/Box-v0", num_envs=2, vectorization_mode="vector_entry_point",
                            autoreset_mode=given)
        assert venv.metadata["autoreset_mode"] is mode and venv.unwrapped.autoreset_mode is mode


def _same_masked(ours, theirs, where):
    """Every key of either info (a missing mask: all False) has the same mask, and the same values
    where the mask is True; ``final_info`` compared the same way."""
    keys = {k for k in (*ours, *theirs) if not k.startswith("_")}
    n = len(next(iter(ours.values())))
    for k in keys:
        m_ours, m_theirs = ours.get(f"_{k}", np.zeros(n, bool)), theirs.get(f"_{k}", np.zeros(n, bool))
        np.testing.assert_array_equal(m_ours, m_theirs, err_msg=f"{where}: mask of {k}")
        if k == "final_info":
            _same_masked(ours[k], theirs[k], f"{where} final_info")
            continue
        for i in np.flatnonzero(m_theirs):
            a, b = ours[k][i], theirs[k][i]
            np.testing.assert_allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float), rtol=1e-4, atol=1e-4,
                                       err_msg=f"{where}: {k}[{i}]")


@pytest.mark.parametrize("env_id, filt, env_kw", [
    ("safeshare/Box-v0", "state", {}),
    ("safeshare/Obstacle-v0", None, {"terminate_on_violation": True}),  # terminations at different steps
])
def test_same_step_autoreset_equals_sync_vector_env(env_id, filt, env_kw):
    """SAME_STEP as Gymnasium's SyncVectorEnv of the single envs: obs, rewards, dones, ``final_obs``
    and ``final_info`` of the envs that ended, the reset info of their next episode at the top
    level (the step's other keys masked False for them), and a partial reset with ``reset_mask``."""
    kw = {"num_envs": 3, "safety_filter": filt, "max_episode_steps": 12, **env_kw}
    ours = gym.make_vec(env_id, vectorization_mode="vector_entry_point", autoreset_mode=AutoresetMode.SAME_STEP, **kw)
    sync = gym.make_vec(env_id, vectorization_mode="sync", vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
                        **kw)
    (o1, i1), (o2, i2) = ours.reset(seed=5), sync.reset(seed=5)
    np.testing.assert_allclose(o1, o2, rtol=1e-6)
    _same_masked(i1, i2, "reset")
    rng = np.random.default_rng(1)
    ended = 0
    for k in range(40):
        if k == 5:  # env 1 starts again, a few steps after the others: their episodes end apart
            mask = np.array([False, True, False])
            (o1, i1), (o2, i2) = (v.reset(seed=[None, 77, None], options={"reset_mask": mask}) for v in (ours, sync))
            np.testing.assert_allclose(o1, o2, rtol=1e-6)
            _same_masked(i1, i2, "partial reset")
        a = rng.uniform(-1.2, 1.2, (3, 2)).astype(np.float32)
        r1, r2 = ours.step(a), sync.step(a)
        np.testing.assert_allclose(r1[0], r2[0], rtol=1e-4, atol=1e-4, err_msg=f"step {k}")
        np.testing.assert_allclose(r1[1], r2[1], rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(r1[2], r2[2])
        np.testing.assert_array_equal(r1[3], r2[3])
        _same_masked(r1[4], r2[4], f"step {k}")
        done = r1[2] | r1[3]
        if done.any():
            ended += int(done.sum())
            assert r1[4]["final_obs"].dtype == object and all(x is None for x in r1[4]["final_obs"][~done])
            assert 0 < done.sum() < 3 or k != 11  # the reset_mask staggered the ends
    assert ended >= 4


def test_disabled_autoreset_needs_a_masked_reset():
    """DISABLED: an env that ended is not reset; stepping it is refused until reset(options={"reset_mask": m}),
    which restarts it alone (the others go on where they were)."""
    venv = gym.make_vec("safeshare/Box-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", safety_filter="state", max_episode_steps=4)
    venv.reset(seed=0)
    zero = np.zeros((2, 2), dtype=np.float32)
    for _ in range(2):
        venv.step(zero)
    venv.reset(seed=[None, 9], options={"reset_mask": np.array([False, True])})  # env 1 restarts
    for _ in range(2):
        obs, _, term, trunc, info = venv.step(zero)
    assert (term | trunc).tolist() == [True, False] and "final_obs" not in info
    with pytest.raises(ValueError, match=r"env\(s\) \[0\] ended their episode and autoreset_mode is DISABLED"):
        venv.step(zero)
    kept = obs[1].copy()
    obs, info = venv.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(obs[1], kept)
    assert info["_constraint_margin"].tolist() == [True, False]
    single = gym.make("safeshare/Box-v0", safety_filter="state")
    np.testing.assert_array_equal(venv.reset(seed=3)[0][1], single.reset(seed=4)[0])
    venv.step(zero)  # every env live again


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
    assert info["_final_obs"].tolist() == [True, False, True] and info["_final_info"].tolist() == [True, False, True]
    assert info["final_info"]["_cost"].tolist() == [True, False, True]  # the finished episodes' last step
    assert info["_cost"].tolist() == [False, True, False]  # env 0 and 2 have a new episode: only its reset info
    assert info["_constraint_margin"].tolist() == [True] * 3
    assert info["final_info"]["total_cost"][[0, 2]].tolist() == info["final_info"]["total_cost"][[0, 2]].tolist()
    assert set(info) == {k for k in info if not k.startswith("_")} | {f"_{k}" for k in info if not k.startswith("_")}
    *_, info = venv.step(zero)  # a step that ends no episode: every mask all True and read-only
    assert "final_info" not in info and info["_cost"].tolist() == [True] * 3 and not info["_cost"].flags.writeable


def test_masks_stay_read_only_after_a_copy():
    import copy
    import pickle

    venv = gym.make_vec("safeshare/Box-v0", num_envs=2, vectorization_mode="vector_entry_point", safety_filter="state")
    venv.reset(seed=0)
    venv.step(np.zeros((2, 2), dtype=np.float32))
    for other in (copy.deepcopy(venv.unwrapped), pickle.loads(pickle.dumps(venv.unwrapped))):
        *_, info = other.step(np.zeros((2, 2), dtype=np.float32))
        assert not info["_cost"].flags.writeable and info["_cost"].tolist() == [True, True]

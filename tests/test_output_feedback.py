"""Output feedback (III-B, IV-B): the filter measures p only; the true p stays in P_a."""

import gymnasium as gym
import numpy as np
import pytest

import agents
from reference.numpy_law import numpy_filters
from safeshare_env import SafeShareEnv, SharedControlFilter
from evaluation.campaign import run_campaign

E0 = 0.02  # declared ||e(0)||_inf of the campaign


# the default suite: the campaign's first 20 episodes (the same cases); the 120 under -m slow
@pytest.mark.parametrize("episodes", [20, pytest.param(120, marks=pytest.mark.slow)])
def test_output_campaign_zero_true_violations_and_error_inside_bound(episodes):
    filt = run_campaign(episodes, 77, "output", {"initial_error_bound": E0}, initial_speed=E0)
    unf = run_campaign(episodes, 77, None, initial_speed=E0)
    print(f"\noutput filter {filt}\nunfiltered {unf}")
    assert filt.violating_inner_steps == 0, filt.failures
    assert filt.min_margin >= 0.05 / 20, filt.min_margin
    assert filt.refused == 0
    assert unf.violating_inner_steps > 0
    assert filt.intervened_steps > 0
    assert 0.0 < filt.max_error_ratio <= 1.0  # |e_i(t_k)| <= E(t_k) at every step's sample


def test_filter_never_reads_the_velocity():
    with numpy_filters():  # the numpy oracle: a Python call per inner period, with what it reads
        env = gym.make("safeshare/Box-v0", safety_filter="output")
    law = env.unwrapped.input_law
    assert not law.compiled
    seen = []
    call = law.__call__

    class Spy:
        def __getattr__(self, name):
            return getattr(law, name)

        def __call__(self, t, y, u_h, reference=None):
            seen.append(y.shape)
            return call(t, y, u_h, reference)

    env.unwrapped.input_law = Spy()
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.array([-1.0, 1.0], dtype=np.float32))
    assert seen and all(s == (1, 2) for s in seen)  # y = p only, never (p, p')


def test_compiled_filter_never_reads_the_velocity():
    """The kernels' output law: the same law state and positions with another velocity give the
    same input (only the plant, which integrates the velocity, differs)."""
    from safeshare_env.law.step import step_envs

    env = gym.make("safeshare/Box-v0", safety_filter="output")
    u = env.unwrapped
    env.reset(seed=0)
    for _ in range(15):  # into the wall: the controller engaged
        env.step(np.array([-1.0, 1.0], dtype=np.float32))
    ks = u._kernel
    saved = [a.copy() for a in (ks.ZF, ks.ZI, ks.ZB, ks.ZO, ks.IO)]
    outs = []
    for dv in (0.0, 0.7):
        for a, b in zip((ks.ZF, ks.ZI, ks.ZB, ks.ZO, ks.IO), saved):
            a[...] = b
        X = u.state[None].copy()
        X[0, 2:] += dv
        step_envs(ks.CM, ks.CV, ks.CIM, ks.CIV, ks.DIM, ks.ZF, ks.ZI, ks.ZB, ks.ZO, X, ks.IO, ks.AUX, ks.EV,
                     ks.W, ks.WB, ks.WI, ks.all_envs, 1, False, False)
        outs.append((ks.IO[0, ks.io["u_sum"]].copy(), ks.ZO.copy(), X.copy()))
    assert np.any(saved[1][0, 0] >= 0) or np.any(outs[0][0] != 0)
    np.testing.assert_array_equal(outs[0][0], outs[1][0])  # the input: the same, bit for bit
    np.testing.assert_array_equal(outs[0][1], outs[1][1])  # the estimate: the same
    assert not np.array_equal(outs[0][2], outs[1][2])  # the plant did move differently


def test_infeasible_start_is_refused_with_numbers():
    env = gym.make("safeshare/Box-v0", safety_filter="output", filter_kwargs={"initial_error_bound": 0.2})
    with pytest.raises(ValueError, match=r"outside the filter's certified set.*estimation-error budget.*initial_error_bound"):
        env.reset(seed=0, options={"p0": [-0.5, 1.0]})
    env.reset(seed=0, options={"p0": [1.5, 2.0]})  # far enough inside: accepted


def test_output_info_has_estimate_and_bound():
    env = SharedControlFilter(gym.make("safeshare/Box-v0"), feedback="output")
    env.reset(seed=0, options={"v0": [0.03, -0.03]})
    info = env.step(np.zeros(2, dtype=np.float32))[-1]
    assert info["estimate"].shape == (4,) and info["estimation_error"].shape == (4,)
    assert np.max(np.abs(info["estimation_error"])) <= info["error_bound"]


@pytest.mark.parametrize("seed", [0, 1])
def test_obstacle_env_output_feedback(seed):
    env = gym.make("safeshare/Obstacle-v0", safety_filter="output", filter_kwargs={"initial_error_bound": 0.01})
    op = agents.make_operator("circle_tracker", env)
    obs, _ = env.reset(seed=seed)
    viol = 0
    for k in range(240):
        obs, *_, info = env.step(op.predict(obs)[0])
        viol += info["inner_violations"]
    assert viol == 0


def test_bad_output_arguments():
    with pytest.raises(TypeError, match="unknown keyword"):
        gym.make("safeshare/Box-v0", safety_filter="output", filter_kwargs={"poles": [-1, -2, -3, -4]})
    with pytest.raises(ValueError):
        gym.make("safeshare/Box-v0", safety_filter="output", filter_kwargs={"observer_poles": [1.0, -2, -3, -4]})
    with pytest.raises(ValueError, match="initial_error_bound"):
        SharedControlFilter(SafeShareEnv(), feedback="output", initial_error_bound=-1.0)

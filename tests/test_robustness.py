"""Robustness axes: model mismatch, measurement noise, input saturation, disturbances."""

import gymnasium as gym
import numpy as np
import pytest

import agents


def _rollout(filt="state", steps=150, op="wall_pusher", seed=4, **kw):
    env = gym.make("safeshare/Box-v0", safety_filter=filt, **kw)
    o = agents.make_operator(op, env, seed=seed)
    obs, _ = env.reset(seed=seed)
    o.reset(seed=seed)
    out = []
    for _ in range(steps):
        obs, r, *_, info = env.step(o.predict(obs)[0])
        out.append((obs.copy(), r, info))
    return env, out


@pytest.mark.parametrize(
    "kw",
    [{"model_mismatch": 0.0}, {"measurement_noise": 0.0}, {"disturbance": 0.0}, {"u_max": None},
     {"model_mismatch": 0.0, "measurement_noise": 0.0, "noise": "bounded", "disturbance": 0.0}],
)
def test_zero_axes_equal_the_nominal_run_exactly(kw):
    _, nominal = _rollout()
    _, axis = _rollout(**kw)
    for k, (a, b) in enumerate(zip(nominal, axis)):
        np.testing.assert_array_equal(a[0], b[0], err_msg=f"step {k}")
        assert a[1] == b[1]


def test_model_mismatch_changes_the_plant_not_the_filters_model():
    env, _ = _rollout(model_mismatch=0.3, steps=5)
    base = env.unwrapped
    assert base.plant is not base.system
    assert not np.allclose(base.plant.G, base.system.G)
    assert base.input_law.system is base.system  # the filter keeps the nominal model
    _, nom = _rollout(steps=40)
    _, mis = _rollout(model_mismatch=0.3, steps=40)
    assert not np.allclose(nom[-1][0], mis[-1][0])


def test_measurement_noise_reaches_only_the_filter():
    env_n, noisy = _rollout(measurement_noise=0.05, steps=60)
    _, clean = _rollout(steps=60)
    assert not np.allclose(noisy[-1][0], clean[-1][0])  # the filter saw noise and acted on it
    _, unf_noisy = _rollout(filt=None, measurement_noise=0.05, steps=60)
    _, unf_clean = _rollout(filt=None, steps=60)
    np.testing.assert_array_equal(unf_noisy[-1][0], unf_clean[-1][0])  # no filter, nothing measured
    with pytest.raises(ValueError, match="noise must be"):
        gym.make("safeshare/Box-v0", noise="laplace")


def test_saturation_bounds_the_applied_input():
    # the actuator clips what a filter told nothing of it asks (``u_max=None`` opts out of the
    # env's bound; tests/test_bounded_input.py: the filter that knows it)
    _, out = _rollout(u_max=0.5, filter_kwargs={"u_max": None}, steps=100)
    for _, _, info in out:
        assert np.max(np.abs(info["u_s"])) <= 0.5 + 1e-12
    assert any(info["intervened"] for _, _, info in out)
    with pytest.raises(ValueError, match="u_max"):
        gym.make("safeshare/Box-v0", u_max=-1.0)


def test_disturbance_is_drawn_each_step_and_applied():
    _, out = _rollout(disturbance=0.5, steps=20)
    ds = np.array([info["disturbance"] for _, _, info in out])
    assert ds.shape == (20, 2) and np.all(np.abs(ds) <= 0.5) and np.std(ds) > 0
    _, nominal = _rollout(steps=20)
    assert not np.allclose(out[-1][0], nominal[-1][0])


def test_vector_env_refuses_stochastic_axes():
    with pytest.raises(ValueError, match="does not draw per-env sensor noise"):
        gym.make_vec("safeshare/Box-v0", num_envs=2, vectorization_mode="vector_entry_point", measurement_noise=0.1)

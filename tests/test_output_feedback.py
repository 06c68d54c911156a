"""Output feedback (III-B, IV-B): the filter measures p only; the true p stays in P_a."""

import gymnasium as gym
import numpy as np
import pytest

import agents
from safeshare_env import SafeShareEnv, SharedControlFilter
from safeshare_env.campaign import campaign_cases, run_episode

E0 = 0.02  # declared ||e(0)||_inf of the campaign


def _output_campaign(n_episodes, seed, safety_filter):
    tot = {"episodes": 0, "inner": 0, "violations": 0, "intervened": 0, "max_error_ratio": 0.0}
    failures = []
    for case in campaign_cases(n_episodes, seed=seed):
        kw = {"initial_error_bound": E0} if safety_filter == "output" else None
        env = gym.make(case.env_id, safety_filter=safety_filter, filter_kwargs=kw, **case.env_kwargs)
        op = agents.make_operator(case.operator, env, seed=case.seed)
        n = env.unwrapped.n
        v0 = np.random.default_rng(case.seed).uniform(-E0, E0, n)  # initial velocity within the bound
        st = run_episode(env, op, case.seed, options={"v0": v0})
        tot["episodes"] += 1
        tot["inner"] += st.inner_steps
        tot["violations"] += st.violating_inner_steps
        tot["intervened"] += st.intervened_steps
        tot["max_error_ratio"] = max(tot["max_error_ratio"], st.extra.get("max_error_ratio", 0.0))
        if st.violating_inner_steps:
            failures.append((case.label, case.operator, case.seed, st.violating_inner_steps))
    return tot, failures


def test_output_campaign_zero_true_violations_and_error_inside_bound():
    filt, failures = _output_campaign(120, seed=77, safety_filter="output")
    unf, _ = _output_campaign(120, seed=77, safety_filter=None)
    print(f"\noutput filter {filt}\nunfiltered {unf}")
    assert filt["violations"] == 0, failures
    assert unf["violations"] > 0
    assert filt["intervened"] > 0
    assert 0.0 < filt["max_error_ratio"] <= 1.0  # |e_i(t_k)| <= E(t_k) at every step's sample


def test_filter_never_reads_the_velocity():
    env = gym.make("safeshare/Box-v0", safety_filter="output")
    law = env.unwrapped.input_law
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


def test_infeasible_start_is_refused_with_numbers():
    env = gym.make("safeshare/Box-v0", safety_filter="output", filter_kwargs={"initial_error_bound": 0.2})
    with pytest.raises(ValueError, match=r"breaks Theorem 1's assumption.*tightening E\(0\) c = "):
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

"""Theorem 1 of the paper as tests: (1) p stays in P_a, (2) the limit set, (3) u_s == u_h.

Claim 1 is checked by a randomized adversarial campaign: Box-v0 and generated systems (n = 2
and 3, random bounded polytopes with 4 to 10 faces, random M, K, G, half of them open-loop
unstable), each driven by an adversary (full stick toward the nearest wall, random bang-bang,
push along the velocity). With the filter no inner step may violate, and the worst margin over
every inner sample stays above ``eps / 20`` (a zero that rounding cannot flip: the certificate
keeps ``delta = eps / 4``); without it the same campaign must violate, or the campaign would prove
nothing. A model-based attacker (``lookahead_attacker``) is in it too.
"""

import gymnasium as gym
import numpy as np
import pytest

import agents
from evaluation.campaign import run_campaign
from reference.numpy_law import numpy_filters
from safeshare_env.law.layout import RELEASE_RULES

EPS = 0.05  # the default eps of the law


# the default suite runs the campaign's first 60 episodes (the same cases: drawn in turn from the
# seed), the full 210 under -m slow
@pytest.mark.parametrize("episodes", [60, pytest.param(210, marks=pytest.mark.slow)])
def test_campaign_zero_violations_filtered_and_some_unfiltered(episodes):
    filt = run_campaign(episodes, seed=2026, safety_filter="state")
    unf = run_campaign(episodes, seed=2026, safety_filter=None)
    print(f"\nfiltered {filt}\nunfiltered {unf}")
    assert filt.episodes == episodes and filt.inner_steps >= episodes * 1000
    assert filt.violating_inner_steps == 0, f"violating episodes: {filt.failures}"
    assert filt.min_margin >= EPS / 20, filt.min_margin
    assert filt.refused == 0 and filt.episodes == unf.episodes
    assert filt.nonfinite_obs == 0 and unf.nonfinite_obs == 0
    assert unf.violating_inner_steps > 0
    assert filt.intervened_steps > 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_large_campaign(seed):
    filt = run_campaign(300, seed=seed, safety_filter="state")
    assert filt.violating_inner_steps == 0, f"violating episodes: {filt.failures}"
    assert filt.min_margin >= EPS / 20, filt.min_margin


# the default suite: the first of the 6 episodes (an unstable 3-D plant), state feedback; the 6
# under -m slow
@pytest.mark.parametrize("filt, episodes", [
    ("state", 1),
    pytest.param("state", 6, marks=pytest.mark.slow),
    pytest.param("output", 6, marks=pytest.mark.slow),
])
def test_model_based_attacker_campaign(filt, episodes):
    """The lookahead attacker plans two steps ahead on a copy of the env (filter included) and
    picks the stick of least margin. Before: 1,281 violating inner steps in 4 of 6 episodes on
    random unstable 3-D plants at input_scale 2 (and 627 at HEAD~ on one of them)."""
    fk = {"initial_error_bound": 0.0} if filt == "output" else None
    res = run_campaign(episodes, seed=7, safety_filter=filt, filter_kwargs=fk, operators=("lookahead_attacker",),
                       input_scale=2.0)
    unf = run_campaign(episodes, seed=7, safety_filter=None, operators=("lookahead_attacker",), input_scale=2.0)
    print(f"\n{filt}: {res}\nunfiltered: {unf}")
    assert res.episodes == episodes and res.violating_inner_steps == 0, res.failures
    assert res.min_margin >= EPS / 20
    assert unf.violating_inner_steps > 0


def _instrumented(env):
    """Record, for every inner period, the authority and whether u_s is u_h bit for bit."""
    law = env.unwrapped.input_law
    records = []
    call = law.__call__

    def recorder(t, y, u_h, reference=None):
        u = call(t, y, u_h, reference)
        records.append((int(law.authority[0]), bool(np.array_equal(u, u_h)), u.copy(), u_h.copy()))
        return u

    env.unwrapped.input_law = _Proxy(law, recorder)
    return records


class _Proxy:
    def __init__(self, law, fn):
        self._law, self._fn = law, fn

    def __call__(self, *a, **k):
        return self._fn(*a, **k)

    def __getattr__(self, name):
        return getattr(self._law, name)


@pytest.mark.parametrize("operator", ["wall_pusher", "bang_bang", "velocity_pusher"])
def test_claim_3_operator_input_passes_bit_for_bit(operator):
    """Per inner period, on the numpy reference law (the kernels equal it: tests/test_kernels.py;
    the compiled law's own check is the next test)."""
    with numpy_filters():
        env = gym.make("safeshare/Box-v0", safety_filter="state")
    assert not env.unwrapped.input_law.compiled
    records = _instrumented(env)
    op = agents.make_operator(operator, env, seed=5)
    obs, _ = env.reset(seed=5)
    op.reset(seed=5)
    step_checks = 0
    for _ in range(200):
        obs, _, term, trunc, info = env.step(op.predict(obs)[0])
        if not info["intervened"]:
            assert np.array_equal(info["u_s"], info["u_h"])
            step_checks += 1
    op_periods = [r for r in records if r[0] < 0]
    ctrl_periods = [r for r in records if r[0] >= 0]
    assert op_periods and ctrl_periods, "the episode should exercise both authorities"
    assert all(r[1] for r in op_periods), "u_s differed from u_h under operator authority"
    assert step_checks > 0


@pytest.mark.parametrize("release", RELEASE_RULES)
@pytest.mark.parametrize("filt", ["state", "output"])
@pytest.mark.parametrize("operator", ["wall_pusher", "bang_bang", "velocity_pusher"])
def test_claim_3_compiled_law_passes_operator_input_bit_for_bit(operator, filt, release):
    """The compiled law, under every release rule (issue 12): a step the operator kept (no
    intervention) applied u_h at every inner period bit for bit -- the kernel compares u_s with u_h
    per period (``info["u_s"]`` is u_h only then) -- and steps with interventions exist, so both
    authorities are exercised; no inner step violates."""
    env = gym.make("safeshare/Box-v0", safety_filter=filt, filter_kwargs={"release": release})
    op = agents.make_operator(operator, env, seed=5)
    obs, _ = env.reset(seed=5)
    op.reset(seed=5)
    kept = engaged = 0
    for _ in range(200):
        obs, _, term, trunc, info = env.step(op.predict(obs)[0])
        if info["intervened"]:
            engaged += 1
        else:
            assert info["u_s"] is not info["u_h"] and np.array_equal(info["u_s"], info["u_h"])
            kept += 1
        assert info["total_violations"] == 0
    assert kept > 0 and engaged > 0


def test_claim_2_stable_variant_limit_is_projection():
    """Stable plant, constant u_h with equilibrium G^-1 u_h = (0, 5) outside P_a (p2 <= 4): the
    filtered state settles at p_r = S^-1 (x_r - T), here (0, 4 - eps); with equilibrium inside
    (0, 3) the filtered path is the h-loop's (Omega_s = Omega_h)."""
    eps = 0.05
    kw = dict(M=np.eye(2), K=2 * np.eye(2), G=np.eye(2), max_episode_steps=400)
    for scale, target in ((5.0, (0.0, 4.0 - eps)), (3.0, (0.0, 3.0))):
        env = gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"eps": eps}, input_scale=scale, **kw)
        ref = gym.make("safeshare/Box-v0", input_scale=scale, **kw)
        obs, _ = env.reset(seed=0, options={"p0": [0.0, 1.0]})
        ref.reset(seed=0, options={"p0": [0.0, 1.0]})
        tail = []
        for k in range(400):
            a = np.array([0.0, 1.0], dtype=np.float32)
            obs, *_, info = env.step(a)
            obs_h, *_ = ref.step(a)
            if k >= 360:
                tail.append(obs[:2])
        tail = np.array(tail)
        np.testing.assert_allclose(tail.mean(0), target, atol=0.05)
        assert info["total_violations"] == 0
        if scale == 3.0:  # never intervened: identical to the h-closed-loop
            assert info["total_interventions"] == 0
            np.testing.assert_array_equal(obs, obs_h)

"""Release rules of the switch (issue 12): ``filter_kwargs={"release": "paper" | "predictive" | "dwell"}``.

Every rule keeps the law's engagement and its certified input, so it keeps the safety claim and
the pass-through claim (bit for bit under every rule: ``test_theorem1.py``'s claim-3 test); the predictive rule removes the chatter of the paper's release under a
persistent push and reaches the paper's claim 2 (the state settles at ``p_r``) on the stable
variant. The compiled kernels equal the numpy law under every rule.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import agents
from reference import kernels
from test_kernels import _compare, _run

STABLE = dict(M=np.eye(2), K=2 * np.eye(2), G=np.eye(2))


def _switches_per_min(env_id: str, operator: str, release: str, filt: str = "state", seed: int = 0) -> tuple[float, int]:
    env = gym.make(env_id, safety_filter=filt, filter_kwargs={"release": release})
    op = agents.make_operator(operator, env, seed=seed)
    obs, _ = env.reset(seed=seed)
    op.reset(seed=seed)
    steps = 0
    while True:
        obs, _, term, trunc, info = env.step(op.predict(obs)[0])
        steps += 1
        if term or trunc:
            break
    log = env.unwrapped.input_law.log[0]
    switches = sum(e.kind in ("engage", "release") for e in log)
    return switches / (steps * env.unwrapped.dt / 60.0), info["total_violations"]


@pytest.mark.parametrize("filt", ["state", "output"])
@pytest.mark.parametrize("release", ["predictive", "dwell"])
@pytest.mark.parametrize(
    "env_id, operator", [("safeshare/Box-v0", "wall_pusher"), ("safeshare/Obstacle-v0", "circle_tracker")]
)
def test_kernel_equals_numpy_under_every_release_rule(filt, release, env_id, operator):
    kw = {"release": release, "release_horizon": 0.5}  # a short horizon keeps the numpy oracle quick
    a = _run(env_id, filt, "compiled", operator, seed=5, steps=100, law_kw=kw)
    b = _run(env_id, filt, "numpy", operator, seed=5, steps=100, law_kw=kw)
    assert any(step[2]["intervened"] for step in a[0])
    _compare(a, b)


@pytest.mark.parametrize("filt", ["state", "output"])
def test_predictive_release_settles_at_p_r_on_the_stable_variant(filt):
    """Claim 2: constant ``u_h`` whose equilibrium ``G^-1 u_h = (0, 5)`` lies outside ``P_a``
    (``p2 <= 4``): the state settles at ``p_r = S_i^-1 (x_r - T_i)``, ``x_r`` the saturated
    reference (6) of the intent's equilibrium, without oscillating -- one engagement, no release,
    the tail still to 1e-6 and at ``p_r`` to 1e-5, far tighter than ``eps = 0.05``. The paper's
    release chatters on the same run (dozens of engage/release cycles)."""
    eps = 0.05
    u = np.array([0.0, 5.0])
    out = {}
    for release in ("paper", "predictive"):
        env = gym.make("safeshare/Box-v0", safety_filter=filt, filter_kwargs={"eps": eps, "release": release},
                       input_scale=5.0, max_episode_steps=400, **STABLE)
        obs, _ = env.reset(seed=0, options={"p0": [0.0, 1.0]})
        tail = []
        for k in range(400):
            obs, *_, info = env.step(np.array([0.0, 1.0], dtype=np.float32))
            if k >= 300:
                tail.append(env.unwrapped.state[:2].copy())
        law = env.unwrapped.input_law
        out[release] = (np.array(tail), [e.kind for e in law.log[0]], info, law)
    tail, kinds, info, law = out["predictive"]
    assert info["total_violations"] == 0 and kinds == ["engage"]
    g = int(law.authority[0])
    rows = law.groups[g]
    m = np.linalg.solve(law.system.G, u) @ law.S[rows].T + law.T[rows]  # rows of the intent's equilibrium
    x_r, _, _ = kernels.reference(m, np.zeros_like(m), np.zeros_like(m), eps, law.gamma)  # (6), compiled
    p_r = np.linalg.solve(law.S[rows], x_r - law.T[rows])
    assert np.all(tail.std(axis=0) < 1e-6)
    np.testing.assert_allclose(tail[-1], p_r, atol=1e-5)
    paper_tail, paper_kinds, paper_info, _ = out["paper"]
    assert paper_info["total_violations"] == 0
    assert paper_kinds.count("release") >= 10  # the chatter the predictive rule removes


def test_predictive_release_cuts_chatter_under_a_persistent_push():
    """Obstacle-v0's circle tracker drives into the diamond every lap: the paper's release
    chatters (hundreds of switches per minute), the predictive one does not; both keep 0
    violations. Box-v0's wall_pusher likewise."""
    for env_id, operator, factor in (("safeshare/Obstacle-v0", "circle_tracker", 5.0), ("safeshare/Box-v0", "wall_pusher", 1.5)):
        paper, v_paper = _switches_per_min(env_id, operator, "paper")
        pred, v_pred = _switches_per_min(env_id, operator, "predictive")
        assert v_paper == v_pred == 0
        assert pred * factor <= paper, (env_id, paper, pred)


def test_dwell_rule_holds_authority_at_least_the_dwell():
    env = gym.make("safeshare/Obstacle-v0", safety_filter="state", filter_kwargs={"release": "dwell", "dwell": 0.3})
    op = agents.make_operator("circle_tracker", env, seed=0)
    obs, _ = env.reset(seed=0)
    for _ in range(240):
        obs, *_ = env.step(op.predict(obs)[0])
    log = env.unwrapped.input_law.log[0]
    start = None
    held = []
    for e in log:
        if e.kind == "engage":
            start = e.t
        elif e.kind == "release":
            held.append(e.t - start)
    assert held and min(held) >= 0.3 - 1e-9


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"release": "smooth"}, "release must be one of"),
        ({"release": 1}, "release must be a str"),
        ({"release": "predictive", "release_horizon": 0.0}, "release_horizon"),
        ({"release": "predictive", "release_horizon": 1e3}, "at most 20000"),
        ({"release": "dwell", "dwell": -1.0}, "dwell"),
    ],
)
def test_bad_release_arguments_are_refused(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs=kwargs)


# the default suite: the first 12 episodes (3 of the 6 cases, drawn in turn from the seed: two
# random 2-DOF plants and an Obstacle-v0 case); the 24 (with the 4-DOF plant) under -m slow
@pytest.mark.parametrize("episodes", [12, pytest.param(24, marks=pytest.mark.slow)])
@pytest.mark.parametrize("filt, release", [("state", "predictive"), ("state", "dwell"), ("output", "predictive")])
def test_randomized_campaign_under_a_stricter_release_stays_safe(filt, release, episodes):
    """A small randomized adversarial campaign (random 2-4 DOF plants, half unstable, Box-v0 and
    Obstacle-v0 cases; wall pushers, bang-bang, velocity pushers): 0 violating inner steps with a
    worst margin above ``delta / 2`` filtered, while the same cases violate unfiltered. (The
    closing note of issue 12 gives the 2,000-episode run.)"""
    from evaluation.campaign import CampaignConfig, run_safety_campaign
    from evaluation.campaign_report import campaign_document

    cfg = CampaignConfig(episodes=episodes, episodes_per_case=4, seed=11, max_steps=120, lookahead_fraction=0.0,
                         box_fraction=0.2, obstacle_fraction=0.2, progress=False, safety_filter=filt,
                         filter_kwargs={"release": release})
    doc = campaign_document(run_safety_campaign(cfg))
    filtered, unfiltered = doc["totals"]["filtered"], doc["totals"]["unfiltered"]
    # a case may be refused at its start (the output filter's start condition), never by a release rule
    assert all("start" in r["message"] for r in doc["refusals"]) and filtered["refused_cases"] < 6
    assert filtered["violating_inner_steps"] == 0 and filtered["worst_margin"] > 0.0125 / 2
    assert unfiltered["violating_inner_steps"] > 0

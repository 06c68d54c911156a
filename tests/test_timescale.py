"""The plant's time scale in the sampled-data envelope (issue 23, item 4), reproducer by reproducer.

Each counterexample of ``../shared/redteam/`` on the time scale is either refused with the numbers
(a ``ValueError`` naming the condition, the measured value and the admissible one) or runs with
0 violations and a positive worst margin. The plants drawn by the redteam's generators are in
``tests/data/redteam/``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg

from evaluation.campaign import campaign_cases, random_plant
from safeshare_env.filters.certificate import BrakingCertificate
from safeshare_env.filters.envelope import (
    BRAKE_RESIDUAL_LIMIT,
    brake_residual,
    check_time_scale,
    intersample_overshoot,
)
from safeshare_env.filters.observer import error_bound, error_matrix, observer_gain
from safeshare_env.filters.shared_control import SharedControlLaw
from safeshare_env.sets import AdmissibleSet, square_example
from safeshare_env.system import LinearMechanicalSystem, expm_norm_sup, zoh

DATA = Path(__file__).parent / "data" / "redteam"
H = 0.005  # the default control_dt
G16 = np.array([[1.0, 0.5], [0.4, 2.0]])  # the paper's G of system (16)
REFUSED = r"outside its sampled-data envelope.*fastest mode.*\|lambda\| \* control_dt = .* = {} > 1.*control_dt <= "


def _plant(name: str) -> dict[str, np.ndarray]:
    d = json.loads((DATA / name).read_text())
    return {k: np.array(v) for k, v in d.items() if k != "input_scale"}


def _rotation(th: float) -> np.ndarray:
    return np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])


# -- fast_unstable_mode.py -----------------------------------------------------------------------
_SQUARE = dict(zip("ST", square_example(3.0)))
FAST_UNSTABLE = {
    # M = R diag(1, 1e-3) R^T, K = -4 I: pole +4000 1/s (before: diverged in the first step, idle operator)
    "coupled": (dict(M=_rotation(0.3) @ np.diag([1.0, 1e-3]) @ _rotation(0.3).T, K=-4.0 * np.eye(2), G=G16, **_SQUARE), "20"),
    # M = diag(1, 1e-3), K = diag(0, -7.8): pole +7800 1/s (before: 2,592 violating inner steps, wall pusher)
    "diagonal": (dict(M=np.diag([1.0, 1e-3]), K=np.diag([0.0, -7.8]), G=np.zeros((2, 2)), **_SQUARE), "39"),
    # a random n = 5 plant, cond M 8.4e4, pole*h 32 (before: margins to -1e40, idle operator)
    "n5": (_plant("fast_unstable_mode_n5.json"), "32.2"),
}


@pytest.mark.parametrize("case", list(FAST_UNSTABLE))
def test_fast_unstable_mode_is_refused_with_the_numbers(case):
    kw, pole_h = FAST_UNSTABLE[case]
    with pytest.raises(ValueError, match=REFUSED.format(pole_h)) as exc:
        gym.make("safeshare/Box-v0", safety_filter="state", start_margin=0.3, **kw)
    assert "largest admissible |lambda| * control_dt is 1" in str(exc.value)
    lam = float(np.max(np.abs(np.linalg.eigvals(LinearMechanicalSystem(kw["M"], kw["K"], kw["G"]).A))))
    assert f"control_dt <= {1.0 / lam:.4g} s" in str(exc.value)


def test_fast_unstable_mode_at_an_admissible_period_runs_safely():
    """The same diagonal plant at the period the refusal names (pole * h = 0.975): accepted, and the
    wall pusher of the reproducer gets 0 violating inner steps, worst margin >= delta (to round-off)."""
    kw = FAST_UNSTABLE["diagonal"][0]
    h = 1.25e-4  # <= 1 / 7800 = 1.282e-4 s
    env = gym.make("safeshare/Box-v0", safety_filter="state", start_margin=0.3, control_dt=h, dt=40 * h, **kw)
    base = env.unwrapped
    law = base.input_law
    assert law.envelope["mode_h"] == pytest.approx(7800 * h, rel=1e-6)
    assert law.envelope["brake_residual"] <= 1e-12
    viol, worst = 0, math.inf
    for seed in range(2):
        env.reset(seed=seed)
        for _ in range(40):
            rows = base.set.rows
            d = rows.S[int(np.argmax(rows.S @ base.state[:2] + rows.T))]
            _, _, term, trunc, info = env.step((d / np.abs(d).max()).astype(np.float32))
            viol += info["inner_violations"]
            worst = min(worst, info["min_inner_margin"])
            assert not term
    assert viol == 0 and worst >= law.delta * (1 - 1e-6), (viol, worst)


# -- singular_brake_linalgerror.py ---------------------------------------------------------------
def test_singular_brake_is_a_named_valueerror_with_the_numbers():
    """n = 4, cond M 7.7e5, pole * h = 94: before, numpy's LinAlgError ('Singular matrix') from
    inverting B_v; now the envelope's ValueError, before B_v is inverted."""
    d = json.loads((DATA / "singular_brake_n4.json").read_text())
    with pytest.raises(ValueError, match=REFUSED.format("93.6")) as exc:
        gym.make("safeshare/Box-v0", safety_filter="state", input_scale=d["input_scale"], start_margin=0.3,
                 **_plant("singular_brake_n4.json"))
    assert not isinstance(exc.value, np.linalg.LinAlgError)
    assert "B_v (~ control_dt M^-1) has condition number" in str(exc.value) and "> 1e+12" in str(exc.value)


# -- delta_shortfall.py --------------------------------------------------------------------------
def test_delta_shortfall_plant_is_refused_by_the_time_scale_and_by_the_brakes_residual():
    """n = 6, cond M 1.5e5, pole * h = 9.7: before, accepted, and 3e-5 below the promised delta.
    Refused by condition 4 (9.66 > 1), and condition 5 alone would refuse it: its brake is 1.9e-5
    from the proof's map (the shortfall's size)."""
    kw = _plant("delta_shortfall_n6.json")
    d = json.loads((DATA / "delta_shortfall_n6.json").read_text())
    with pytest.raises(ValueError, match=REFUSED.format("9.66")):
        gym.make("safeshare/Box-v0", safety_filter="state", input_scale=d["input_scale"], start_margin=0.3, **kw)
    system = LinearMechanicalSystem(kw["M"], kw["K"], kw["G"])
    Ad, Bd = zoh(system.A, system.B, H)
    aset = AdmissibleSet(kw["S"], kw["T"])
    cert = BrakingCertificate(Ad, Bd, aset.rows.S, aset.rows.T, H, 40.0, 0.0125)
    assert 1e-6 < brake_residual(cert) < 1e-3


def test_ill_conditioned_plant_inside_the_time_scale_is_refused_by_the_brakes_residual():
    """cond M 1e9 with a coupled spring, |lambda| h = 0.9: the time scale is resolved but the
    brake's cancellation is not: A_d + B_d F is 8e-6 from the proof's map (round-off: 1e-16)."""
    system = LinearMechanicalSystem(_rotation(0.3) @ np.diag([1.0, 1e-9]) @ _rotation(0.3).T, -0.5e-9 * np.eye(2), G16)
    h = 0.9 / float(np.max(np.abs(np.linalg.eigvals(system.A))))
    aset = AdmissibleSet(*square_example(3.0))
    with pytest.raises(ValueError, match=r"brake's one-period map A_d \+ B_d F is [0-9.e-]+ .*more than 1e-09.*cond B_v = "):
        SharedControlLaw(system, aset, h, release_horizon=100 * h)
    ok = LinearMechanicalSystem(_rotation(0.3) @ np.diag([1.0, 1e-5]) @ _rotation(0.3).T, -0.5e-5 * np.eye(2), G16)
    h_ok = 0.9 / float(np.max(np.abs(np.linalg.eigvals(ok.A))))
    law = SharedControlLaw(ok, aset, h_ok, release_horizon=100 * h_ok)  # cond M 1e5: 1e-11, accepted
    assert law.envelope["brake_residual"] <= BRAKE_RESIDUAL_LIMIT


# -- intersample_resonance.py --------------------------------------------------------------------
@pytest.mark.parametrize("frac,pole_h", [(0.9, "5.65"), (0.98, "6.16")])
def test_resonance_the_sampling_cannot_see_is_refused(frac, pole_h):
    """M = I, K = 0, G = w² I, w h = 2 pi frac: before, every sample inside P_a and p(t) 0.23 to 103
    outside between them."""
    w = frac * 2 * math.pi / H
    with pytest.raises(ValueError, match=REFUSED.format(pole_h)):
        gym.make("safeshare/Box-v0", safety_filter="state", M=np.eye(2), K=np.zeros((2, 2)), G=w * w * np.eye(2), dt=H)


def test_intersample_bound_holds_on_an_admissible_resonance():
    """w h = 1 (the limit), idle operator from rest at p2 = 3.5 (an oscillation about 0 that the
    brake holds): the continuous p(t), reconstructed exactly at 20 points per period, stays in
    P_a, and every row keeps min(the two samples' margins) - c max|p'| (c the envelope's
    intersample_overshoot_per_speed)."""
    w = 1.0 / H
    env = gym.make("safeshare/Box-v0", safety_filter="state", M=np.eye(2), K=np.zeros((2, 2)), G=w * w * np.eye(2),
                   dt=H, max_episode_steps=300)
    base = env.unwrapped
    c = base.input_law.envelope["intersample_overshoot_per_speed"]
    assert H / 4 <= c <= 1.05 * H / 4  # the double integrator's h/4, slightly more for the spring
    mats = [zoh(base.plant.A, base.plant.B, H * j / 20) for j in range(1, 20)]
    env.reset(seed=0, options={"p0": [0.0, 3.5]})
    worst, slack, viol = math.inf, math.inf, 0
    for _ in range(300):
        x0 = base.state.copy()
        _, _, term, trunc, info = env.step(np.zeros(2, np.float32))
        x1, u = base.state.copy(), np.asarray(info["u_s"])
        viol += info["inner_violations"]
        m = min(float(base.set.margin((Ad @ x0 + Bd @ u)[:2])) for Ad, Bd in mats)
        floor = min(float(base.set.margin(x0[:2])), float(base.set.margin(x1[:2])))
        speed = max(float(np.abs(x0[2:]).max()), float(np.abs(x1[2:]).max()))
        worst = min(worst, m)
        slack = min(slack, m - (floor - c * speed))
        if term or trunc:
            break
    assert viol == 0 and worst > 0.0 and slack >= -1e-9, (viol, worst, slack)


def test_intersample_overshoot_is_an_upper_bound():
    """Against the exact p(t) on a fine grid, for random speeds, on three plants: the double
    integrator (exactly h/4 per unit |s_j|_1), a resonance and an unstable spring at |lambda| h = 1."""
    rng = np.random.default_rng(0)
    S = np.array([[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]])
    for G in (np.zeros((2, 2)), 4e4 * np.eye(2), -4e4 * G16 / 2.0):
        system = LinearMechanicalSystem(np.diag([1.0, 0.5]), np.zeros((2, 2)), G)
        h = min(H, 1.0 / max(float(np.max(np.abs(np.linalg.eigvals(system.A)))), 1e-9))
        Ad, Bd = zoh(system.A, system.B, h)
        c = intersample_overshoot(system, Ad, Bd, S, h)
        mats = [zoh(system.A, system.B, s) for s in np.linspace(0, h, 41)]
        seen = 0.0
        for _ in range(50):
            p, v0, v1 = rng.normal(size=2), rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
            u = np.linalg.solve(Bd[2:], v1 - Ad[2:, :2] @ p - Ad[2:, 2:] @ v0)
            x = np.concatenate([p, v0])
            p1 = (Ad @ x + Bd @ u)[:2]
            for s, (As, Bs) in zip(np.linspace(0, h, 41), mats):
                dev = (As @ x + Bs @ u)[:2] - ((1 - s / h) * p + (s / h) * p1)
                seen = max(seen, float(np.max(np.abs(S @ dev))) / max(np.abs(v0).max(), np.abs(v1).max()))
        assert seen <= c <= 1.25 * seen + 1e-12, (seen, c)
        if not G.any():
            assert 1.4 * h / 4 <= c <= 1.01 * 1.4 * h / 4  # |s|_1 = 1.4 for the row (0.6, 0.8); 1 % curvature term


# -- output_filter_construction_hang.py ----------------------------------------------------------
def test_output_filter_construction_is_bounded():
    """M = diag(1, 0.01), K = -I (pole 100 1/s, |lambda| h 0.5, ||A_e|| 1e4): before, the output filter
    was not built after 30 s (a uniform grid of step 1e-3/||A_e|| over ~10 s); now the adaptive
    bound. The two faster plants of the reproducer (|lambda| h 2.5 and 5) are refused by the time scale."""
    S, T = square_example(3.0)
    kw = dict(S=S, T=T, K=-np.eye(2), G=np.zeros((2, 2)), filter_kwargs={"initial_error_bound": 0.0})
    t0 = time.process_time()
    env = gym.make("safeshare/Box-v0", safety_filter="output", M=np.diag([1.0, 0.01]), **kw)
    took = time.process_time() - t0
    assert took < 60.0  # a sanity bound (measured: under 1 s), not a timing test
    obs = env.unwrapped.input_law.observer
    assert 2000.0 < obs.alpha < 3000.0  # sup ||expm(A_e t)|| e^{beta t} = 2318, times the margin 1.02
    for m2, pole_h in ((0.01 / 5.0, "2.5"), (0.001, "5")):
        with pytest.raises(ValueError, match=REFUSED.format(pole_h)):
            gym.make("safeshare/Box-v0", safety_filter="output", M=np.diag([1.0, m2]), **kw)


def test_error_bound_refuses_with_the_numbers_beyond_its_grid():
    system = LinearMechanicalSystem(np.diag([1.0, 0.001]), -np.eye(2), np.zeros((2, 2)))
    A_e = error_matrix(system, *observer_gain(system, None))
    alpha, beta = error_bound(A_e, margin=1.0)  # ||A_e|| 1e6: 3,300 intervals
    assert 2.1e5 < alpha < 2.11e5 and beta == pytest.approx(3.2)
    with pytest.raises(ValueError, match=r"needs more than max_points = 100 grid intervals: \|\|A_e\|\|_inf = 1\.01e\+06.*"
                                         r"alpha >= [0-9.e+]+.*observer_poles nearer"):
        error_bound(A_e, max_points=100)


def test_expm_norm_sup_is_an_upper_bound_and_nearly_tight():
    system = LinearMechanicalSystem(np.diag([1.0, 0.01]), -np.eye(2), np.zeros((2, 2)))
    A = error_matrix(system, *observer_gain(system, None)) + 3.2 * np.eye(4)
    r = expm_norm_sup(A, 50.0, stop_below_one=True)
    assert r.complete and r.fell and r.points < 2000
    step, G, dense = scipy.linalg.expm(A * (r.t / 4000)), np.eye(4), 1.0
    for _ in range(4000):  # expm(A t) on a dense uniform grid, by products (one expm: cheap)
        G = step @ G
        dense = max(dense, float(np.abs(G).sum(axis=1).max()))
    assert dense <= r.upper <= dense * 1.002


# -- the defaults and the campaign stay inside -------------------------------------------------------
@pytest.mark.parametrize("env_id", ["safeshare/Box-v0", "safeshare/Reach-v0", "safeshare/Obstacle-v0"])
@pytest.mark.parametrize("filt", ["state", "output"])
def test_the_default_envs_are_inside_the_time_scale(env_id, filt):
    env = gym.make(env_id, safety_filter=filt)
    e = env.unwrapped.input_law.envelope
    assert e["mode_h"] < 0.01 and e["cond_Bv"] < 1.01 and e["brake_residual"] < 1e-15
    assert H / 4 <= e["intersample_overshoot_per_speed"] <= 1.01 * math.sqrt(2) * H / 4
    assert e["intersample_safe_speed"] > 7.0  # m/s: p(t) inside P_a between samples slower than this


def test_the_campaigns_random_plants_are_inside_the_time_scale():
    """Every plant the campaign generator draws (its own cases and random_plant) passes condition 4
    with room (|lambda| h < 0.05) and condition 5 at round-off."""
    rng = np.random.default_rng(7)
    plants = [random_plant(rng, int(rng.choice([2, 3])), bool(i % 2)) for i in range(100)]
    plants += [c.env_kwargs for c in campaign_cases(30, seed=0) if c.env_kwargs]
    S = np.eye(3)
    for kw in plants:
        system = LinearMechanicalSystem(kw["M"], kw["K"], kw["G"])
        Ad, Bd = zoh(system.A, system.B, H)
        assert check_time_scale(system, Bd, H)["mode_h"] < 0.05
        n = system.n
        cert = BrakingCertificate(Ad, Bd, S[:n, :n], -np.ones(n), H, 40.0, 0.0125)
        assert brake_residual(cert) < 1e-14

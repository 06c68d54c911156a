"""The sampled-data certificate, the envelope and the hardened switching, unit by unit.

The certificate's limit, the reference (6) and the controller (9) are the compiled functions
that run in production (``tests/reference/kernels.py``); the per-period switching tests call the
numpy oracle of the law (``tests/reference/numpy_law.py``: one ``__call__`` per inner period)."""

import gymnasium as gym
import numpy as np
import pytest

from evaluation.campaign import random_plant
from reference import kernels
from reference.numpy_law import NumpySharedControlLaw
from safeshare_env.filters import SharedControlLaw
from safeshare_env.filters.barrier import row_safe
from safeshare_env.sets import AdmissibleSet, box_17, random_polytope, square_example
from safeshare_env.system import LinearMechanicalSystem, paper_system_16

H = 0.005


def _random_law(rng, n, unstable=True, **kw):
    S, T = random_polytope(rng, n, int(rng.integers(n + 2, 9)))
    plant = random_plant(rng, n, unstable)
    return SharedControlLaw(LinearMechanicalSystem(plant["M"], plant["K"], plant["G"]), AdmissibleSet(S, T), H, **kw)


def _certified_states(rng, law, count):
    """Random states of the certified set (rejection sampling around the Chebyshev centre)."""
    c = law.set.outer.chebyshev_center
    r = law.set.outer.chebyshev_radius
    out = []
    while len(out) < count:
        y = np.concatenate([c + rng.uniform(-3 * r, 3 * r, law.n), rng.normal(scale=3.0, size=law.n)])
        if law.cert.margin(y[None])[0] >= law.delta:
            out.append(y)
    return np.array(out)


@pytest.mark.parametrize("n", [2, 3])
def test_brake_runs_on_a_straight_segment_to_a_fixed_stopping_point(rng, n):
    """Under u_b: v+ = lambda v and pi(x+) = pi(x), for every plant (the invariance's core)."""
    law = _random_law(rng, n)
    cert = law.cert
    y = np.concatenate([rng.normal(size=(50, n)), rng.normal(scale=5, size=(50, n))], axis=1)
    y1 = y @ law._Ad.T + y @ cert.F.T @ law._Bd.T  # the brake u_b = F x (the kernels' F)
    np.testing.assert_allclose(y1[:, n:], cert.lam * y[:, n:], rtol=1e-9, atol=1e-9)
    pi0 = y[:, :n] + y[:, n:] @ cert.D.T
    pi1 = y1[:, :n] + y1[:, n:] @ cert.D.T
    np.testing.assert_allclose(pi1, pi0, rtol=1e-9, atol=1e-9)
    # p+ lies on the segment [p, pi], (1 - lambda) of the way
    np.testing.assert_allclose(y1[:, :n], cert.lam * y[:, :n] + (1 - cert.lam) * pi0, atol=1e-9)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_limit_keeps_every_certified_state_certified_whatever_the_nominal_input(rng, n):
    law = _random_law(rng, n)
    y = _certified_states(rng, law, 200)
    u_nom = rng.normal(scale=rng.choice([1.0, 1e2, 1e5]), size=(len(y), n))
    active = np.ones((len(y), len(law.S)), dtype=bool)
    theta, u, blocked = kernels.limit(law.cert, y, u_nom, active)  # the compiled certified_limit
    y1 = y @ law._Ad.T + u @ law._Bd.T
    margin = law.cert.margin(y1)
    assert margin.min() >= law.delta * (1 - 1e-9), margin.min()
    assert ((theta < 1) == blocked.any(-1)).all()
    keep = theta >= 1.0
    np.testing.assert_array_equal(u[keep], u_nom[keep])  # passed untouched, bit for bit
    assert (theta[~keep] >= 0).all() and (theta <= 1).all()
    # an infinite nominal input gives the brake, never a NaN
    theta, u, _ = kernels.limit(law.cert, y[:3], np.full((3, n), np.inf), active[:3])
    np.testing.assert_array_equal(theta, 0.0)
    np.testing.assert_allclose(u, y[:3] @ law.cert.F.T)  # the brake


def test_certified_speed_is_bounded_in_a_bounded_set(rng):
    """No sequence of inputs pumps energy: |s_j D v| <= the set's extent on every row."""
    law = SharedControlLaw(paper_system_16(), AdmissibleSet(*square_example(3.0)), H)
    y = _certified_states(rng, law, 500)
    v = np.linalg.norm(y[:, 2:], axis=1)
    assert v.max() <= 6.0 * law.brake_rate * 1.1


def _law(**kw):
    """The law on Box-v0's set, with the numpy oracle's per-period ``__call__``."""
    return NumpySharedControlLaw(paper_system_16(), AdmissibleSet(*box_17()), H, **kw)


def test_engage_switch_release_one_authority_at_a_time():
    """Operator -> group when u_h would leave the certified set; group -> operator only in
    R_s^i with u_h keeping the state certified for the next period; one authority always."""
    law = _law()
    y = np.array([[0.0, 4.0 - 0.013, 0.0, 0.0]])  # at rest 0.013 below the wall p2 <= 4 (delta 0.0125)
    law.reset(y)
    u_push = np.array([[0.0, 20.0]])  # G p pulls back with (2, 8): push harder
    u = law(0.0, y, u_push)
    assert law.authority[0] >= 0 and law.log[0][-1].kind == "engage"
    assert 2 in law.log[0][-1].rows  # the wall p2 <= 4 is the row in danger
    assert 2 in law.groups[law.authority[0]]
    assert not np.array_equal(u, u_push)
    # hold still with a stick pointing away: the state is in R_s^i and u_h keeps it certified
    u_away = np.array([[0.0, -1.0]])
    law(H, y, u_away)
    assert law.authority[0] == -1 and law.log[0][-1].kind == "release"
    # at the release sample the operator's input already passes, bit for bit
    assert np.array_equal(law(2 * H, y, u_away), u_away)
    kinds = [e.kind for e in law.log[0]]
    assert kinds == ["engage", "release"]


def test_no_release_while_the_operator_input_would_leave_the_certified_set():
    """The paper's R_s holds (at rest, any distance), but the push would cross delta: no release."""
    law = _law()
    y = np.array([[0.0, 4.0 - 0.0126, 0.0, 0.0]])  # delta = 0.0125
    law.reset(y)
    x = y[:, :2] @ law.S.T + law.T
    assert row_safe(x, y[:, 2:] @ law.S.T, law.b2).all()  # R_s as the paper defines it
    for k in range(20):
        law(k * H, y, np.array([[0.0, 20.0]]))
        assert law.authority[0] >= 0


def test_claim_3_in_the_certified_safe_set_u_s_is_u_h(rng):
    """State in R_s (5) and u_h keeping it certified for one period => u_s = u_h bit for bit."""
    law = _law()
    hits = 0
    for _ in range(400):
        p = rng.uniform([-1.0, -0.5], [4.0, 4.0])
        if law.set.margin(p) < law.delta:
            continue
        y = np.concatenate([p, rng.normal(scale=2.0, size=2)])[None]
        law.reset(np.concatenate([p, np.zeros(2)])[None])  # at rest: always certified here
        law.authority[:] = -1
        u_h = rng.uniform(-5, 5, (1, 2))
        x = p @ law.S.T + law.T
        safe = row_safe(x, y[0, 2:] @ law.S.T, law.b2).all()
        nxt = y @ law._Ad.T + u_h @ law._Bd.T
        if safe and law.cert.margin(y)[0] >= law.delta and law.cert.margin(nxt)[0] >= law.delta:
            hits += 1
            assert np.array_equal(law(0.0, y, u_h), u_h)
            assert law.authority[0] == -1
    assert hits > 50


def test_ill_conditioned_corners_are_not_chosen():
    """Two faces 2 degrees apart: their corner's S^i has cond ~ 1 / sin(1 deg) = 57; it is never used."""
    a = np.deg2rad(2.0)
    S = np.array([[0.0, 1.0], [np.sin(a), np.cos(a)], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])
    T = np.array([-2.0, -2.0, -2.0, -2.0, -3.0])
    law = SharedControlLaw(paper_system_16(), AdmissibleSet(S, T), H)
    bad = law.group_condition > law.max_group_condition
    assert bad.any() and not bad.all()
    for k in np.flatnonzero(bad):
        assert {0, 1} <= set(law.groups[k].tolist())
    env = gym.make("safeshare/Box-v0", safety_filter="state", S=S, T=T, M=np.eye(2), K=np.zeros((2, 2)),
                   G=np.zeros((2, 2)), input_scale=3.0, start_margin=0.5)
    law = env.unwrapped.input_law
    obs, _ = env.reset(seed=1)
    worst = np.inf
    for _ in range(200):  # full stick at the shallow vertex of faces 0 and 1
        d = np.array([0.0, 1.0]) + 0.3 * np.array([np.sin(a), 0.0])
        obs, _, _, _, info = env.step((d / np.abs(d).max()).astype(np.float32))
        assert law.authority[0] < 0 or not bad[law.authority[0]]
        worst = min(worst, info["min_inner_margin"])
    assert info["total_violations"] == 0 and worst >= law.eps / 20


def test_lyapunov_derivative_with_a_moving_reference(rng):
    """(13) along (9) in row coordinates with a reference moving at constant speed and
    accelerating: L' = sum z^2 / x - eta |W|^2 <= 0 (the feed-forward terms of x_r' and x_r'')."""
    eta, eps, gamma, dt = 5.0, 0.05, 2.0, 1e-6
    checked = 0
    for _ in range(40):
        S = rng.normal(size=(2, 2))
        S /= np.linalg.norm(S, axis=1, keepdims=True)
        if np.linalg.cond(S) > 20:
            continue
        Si = np.linalg.inv(S)
        pd0 = Si @ -rng.uniform(0.1, 1.0, 2)
        vd, ad = rng.normal(size=2), rng.normal(size=2)
        p = Si @ -rng.uniform(0.1, 1.0, 2)
        v = rng.normal(size=2)

        def L_a(t, p, v):
            pd = pd0 + vd * t + 0.5 * ad * t * t
            m, md, mdd = S @ pd, S @ (vd + ad * t), S @ ad
            x_r, xr_d, xr_dd = kernels.reference(m, md, mdd, eps, gamma)  # the compiled (6), (9), (13)
            a = kernels.acceleration(S, Si, S @ p, S @ v, v, x_r, xr_d, xr_dd, eta)
            L = kernels.lyapunov(S, Si, S @ p, v, x_r, xr_d)
            x = S @ p
            z = np.log(x / x_r)
            W = S @ (v - Si @ (z + (x / x_r) * xr_d))
            return L, a, z, x, W

        L0, a, z, x, W = L_a(0.0, p, v)
        L1, *_ = L_a(dt, p + dt * v + 0.5 * dt * dt * a, v + dt * a)
        rate = (L1 - L0) / dt
        expected = np.sum(z**2 / x) - eta * np.sum(W**2)
        assert rate == pytest.approx(expected, rel=2e-3, abs=2e-4)
        assert expected <= 0.0
        checked += 1
    assert checked >= 10


def test_envelope_refuses_with_the_numbers():
    with pytest.raises(ValueError, match=r"eta \* control_dt = 1000 \* 0.005 = 5 > 1.*eta <= 200"):
        _law(eta=1e3)
    with pytest.raises(ValueError, match=r"omega_b \* control_dt.*use eps >= 0.03"):
        _law(eps=1e-9, b1=0.3)
    with pytest.raises(ValueError, match=r"control_dt <= 0.008"):
        SharedControlLaw(paper_system_16(), AdmissibleSet(*box_17()), 0.025)
    with pytest.raises(ValueError, match="delta must be smaller than eps"):
        _law(delta=0.06)


@pytest.mark.parametrize("env_id", ["safeshare/Box-v0", "safeshare/Obstacle-v0"])
@pytest.mark.parametrize("scale", [1.0, 2.0, 5.0])
def test_envelope_accepts_the_papers_configurations(env_id, scale):
    for filt in ("state", "output"):
        env = gym.make(env_id, safety_filter=filt, input_scale=scale)
        env.reset(seed=0)
        assert env.unwrapped.input_law.envelope["omega_b_h"] <= 1.0

"""The output-feedback observer (10) and its error bound (Section III-B).

The observer's constants (gains, ``Phi``, the exact update's matrices, ``alpha``, ``beta``) are the
package's, which the kernels pack; the update is stepped by the numpy oracle's
:func:`observer_update` (``tests/reference/numpy_law.py``: the kernels run it inside the output
law's period, :func:`safeshare_env.law.observer.observe_period`).
"""

import numpy as np
import pytest
import scipy.linalg

from reference.numpy_law import observer_update
from safeshare_env.filters.observer import (
    LuenbergerObserver,
    default_poles,
    eigvec_bound,
    error_bound,
    error_matrix,
    held_output_matrices,
    observer_gain,
)
from safeshare_env.system import LinearMechanicalSystem, paper_system_16, zoh

H_INNER = 0.005
T_END = 10.0


def random_system(rng: np.random.Generator, n: int = 3) -> LinearMechanicalSystem:
    Q = rng.normal(size=(n, n))
    M = Q @ Q.T + n * np.eye(n)
    return LinearMechanicalSystem(M=M, K=rng.normal(size=(n, n)), G=rng.normal(size=(n, n)))


def simulate(system, obs: LuenbergerObserver, rng, e0_scale: float, u_scale: float = 5.0):
    """Plant by exact ZOH, random piecewise-constant u; returns errors (K+1, N, 2n) and times."""
    N, n = obs.num_envs, system.n
    Ad, Bd = zoh(system.A, system.B, obs.h)
    x = rng.uniform(-1.0, 1.0, size=(N, 2 * n))
    e0 = rng.uniform(-e0_scale, e0_scale, size=(N, 2 * n))
    obs.reset(x[:, :n], p_hat=x[:, :n] - e0[:, :n], v_hat=x[:, n:] - e0[:, n:])
    steps = int(round(T_END / obs.h))
    errs = np.empty((steps + 1, N, 2 * n))
    errs[0] = x - obs.x_hat
    u = rng.normal(0.0, u_scale, size=(N, n))
    for k in range(steps):
        if k % 20 == 0:  # new random input every 0.1 s, held in between
            u = rng.normal(0.0, u_scale, size=(N, n))
        x = x @ Ad.T + u @ Bd.T
        observer_update(obs, x[:, :n], u)
        errs[k + 1] = x - obs.x_hat
    return errs, np.arange(steps + 1) * obs.h, e0


# -- gain --------------------------------------------------------------------------------------
@pytest.mark.parametrize("poles", [None, [-3.0, -3.5, -2 + 1j, -2 - 1j]])
def test_gain_places_the_poles(poles):
    sys = paper_system_16()
    L1, L2 = observer_gain(sys, poles)
    assert L1.shape == L2.shape == (2, 2)
    eig = np.sort_complex(np.linalg.eigvals(error_matrix(sys, L1, L2)))
    want = np.sort_complex(np.asarray(default_poles(2) if poles is None else poles, complex))
    np.testing.assert_allclose(eig, want, atol=1e-8)


def test_error_matrix_is_A_minus_HC():
    sys = paper_system_16()
    L1, L2 = observer_gain(sys)
    A_e = error_matrix(sys, L1, L2)
    np.testing.assert_allclose(A_e[:2, :2], -L1)
    np.testing.assert_allclose(A_e[:2, 2:], np.eye(2))
    np.testing.assert_allclose(A_e[2:, :2], -sys.M_inv @ sys.G - L2)
    np.testing.assert_allclose(A_e[2:, 2:], -sys.M_inv @ sys.K)


def test_default_poles_for_n2():
    np.testing.assert_allclose(default_poles(2), [-4.0, -4.5, -5.0, -5.5])


@pytest.mark.parametrize(
    "poles, match",
    [
        ([-4.0, -4.5, -5.0], "2n = 4"),
        ([-4.0, -4.5, -5.0, 0.5], "negative real parts"),
        ([-4.0, -4.5, -5.0, 0.0], "negative real parts"),
        ([-4.0, -4.5, -1 + 1j, -1 + 2j], "conjugate"),
        ([-4.0, -4.0, -4.0, -5.0], "repeated"),
        ([-4.0, -4.5, np.nan, -5.0], "non-finite"),
    ],
)
def test_bad_poles_raise(poles, match):
    with pytest.raises(ValueError, match=match):
        observer_gain(paper_system_16(), poles)


def test_bad_system_raises_type_error():
    with pytest.raises(TypeError, match="LinearMechanicalSystem"):
        observer_gain(np.eye(2))


# -- bound constants -----------------------------------------------------------------------------
def test_alpha_beta_for_system_16():
    sys = paper_system_16()
    A_e = error_matrix(sys, *observer_gain(sys))
    alpha0, beta = error_bound(A_e, margin=1.0)
    assert beta == pytest.approx(3.2, abs=1e-9)  # 0.8 * decay 4
    assert alpha0 == pytest.approx(8.42, abs=0.01)  # docs/math.md#error-bound: alpha ~ 8.4 (sup, no margin)
    alpha, _ = error_bound(A_e)
    assert alpha == pytest.approx(1.02 * alpha0)
    assert eigvec_bound(A_e) == pytest.approx(86.0, abs=0.5)  # docs/math.md#error-bound: ~86


def test_alpha_is_a_sup_and_nearly_tight():
    sys = paper_system_16()
    A_e = error_matrix(sys, *observer_gain(sys))
    alpha, beta = error_bound(A_e, margin=1.0)
    ts = np.linspace(0.0, 8.0, 4001)
    f = [np.abs(scipy.linalg.expm(A_e * t)).sum(axis=1).max() * np.exp(beta * t) for t in ts]
    assert max(f) <= alpha
    assert max(f) >= alpha / 1.01


def test_error_bound_validates():
    sys = paper_system_16()
    A_e = error_matrix(sys, *observer_gain(sys))
    with pytest.raises(ValueError, match="below the decay rate"):
        error_bound(A_e, beta=4.5)
    with pytest.raises(ValueError, match="margin"):
        error_bound(A_e, margin=0.9)
    with pytest.raises(ValueError, match="not Hurwitz"):
        error_bound(sys.A)
    with pytest.raises(ValueError, match="square"):
        error_bound(np.ones((2, 3)))
    with pytest.raises(ValueError, match="horizon"):
        error_bound(A_e, horizon=0.01)


# -- observer along trajectories --------------------------------------------------------------------
@pytest.mark.parametrize("which", ["paper16", "random3"])
def test_bound_holds_at_every_sample(which, rng):
    sys = paper_system_16() if which == "paper16" else random_system(rng, 3)
    b = 0.05
    obs = LuenbergerObserver(sys, H_INNER, num_envs=50, e0_bound=b)
    errs, t, e0 = simulate(sys, obs, rng, e0_scale=b)
    assert np.all(np.abs(e0).max(axis=1) <= b)
    worst = np.abs(errs).max(axis=2)  # (K+1, N)
    E = obs.alpha * np.exp(-obs.beta * t)[:, None] * b + obs.floor
    assert np.all(worst <= E), f"max ratio {np.max(worst / E):.4f}"
    # the paper's E without the floor holds wherever it is above round-off (1e-8 here: ~6 s)
    E0 = E - obs.floor
    above = E0[:, 0] > 1e-8
    assert above.sum() > 1000
    assert np.all(worst[above] <= E0[above])
    # also with each row's own ||e(0)||_inf (sharper)
    own = obs.alpha * np.exp(-obs.beta * t)[:, None] * np.abs(e0).max(axis=1)[None, :]
    assert np.all(worst[above] <= own[above])
    assert np.max(worst[-1]) < 1e-9  # round-off stays below the floor
    np.testing.assert_allclose(obs.E(), np.full(50, E[-1, 0]))
    np.testing.assert_allclose(obs.t, T_END)


def test_error_evolves_exactly_by_expm(rng):
    sys = paper_system_16()
    obs = LuenbergerObserver(sys, H_INNER, num_envs=4)
    errs, t, _ = simulate(sys, obs, rng, e0_scale=0.05)
    Phi = scipy.linalg.expm(obs.A_e * H_INNER)
    np.testing.assert_allclose(errs[1:], errs[:-1] @ Phi.T, atol=1e-12)
    # and the discrete gains are the trapezoid split of H for small h
    H = np.vstack([obs.L1, obs.L2])
    np.testing.assert_allclose(obs.J0 + obs.J1, H_INNER * H, rtol=0.05, atol=1e-4)


def test_worst_initial_error_approaches_alpha(rng):
    """The bound is not loose: a worst-case e(0) reaches ~alpha/margin at some sample."""
    sys = paper_system_16()
    obs = LuenbergerObserver(sys, H_INNER, num_envs=1, margin=1.02)
    ts = np.arange(0, 2000) * H_INNER
    Phis = [scipy.linalg.expm(obs.A_e * t) for t in ts]
    f = [np.abs(P).sum(axis=1).max() * np.exp(obs.beta * t) for P, t in zip(Phis, ts)]
    k = int(np.argmax(f))
    row = Phis[k][np.argmax(np.abs(Phis[k]).sum(axis=1))]
    e0 = 0.05 * np.sign(row)
    obs.reset(np.zeros(2), p_hat=-e0[:2], v_hat=-e0[2:])
    Ad, Bd = sys.discretize(H_INNER)
    x = np.zeros((1, 4))
    ratio = 0.0
    for j in range(1, k + 1):
        x = x @ Ad.T
        observer_update(obs, x[:, :2], np.zeros((1, 2)))
        ratio = max(ratio, np.abs(x - obs.x_hat).max() / (obs.E()[0] - obs.floor))
    assert 0.97 / 1.02 <= ratio <= 1.0


def test_held_output_discretisation_breaks_the_bound(rng):
    """Why the exact discretisation: with y held, the error is driven by u and the bound fails."""
    sys = paper_system_16()
    obs = LuenbergerObserver(sys, H_INNER, num_envs=50, e0_bound=0.05)
    Phi, Gu, Gy = held_output_matrices(sys, obs.L1, obs.L2, H_INNER)
    np.testing.assert_allclose(Phi, obs.Phi, atol=1e-12)
    Ad, Bd = sys.discretize(H_INNER)
    x = rng.uniform(-1, 1, size=(50, 4))
    xh = x - rng.uniform(-0.05, 0.05, size=(50, 4))
    violated = False
    for k in range(1, int(T_END / H_INNER) + 1):
        if k % 20 == 1:
            u = rng.normal(0.0, 5.0, size=(50, 2))
        xh = xh @ Phi.T + u @ Gu.T + x[:, :2] @ Gy.T  # y_k held over the period
        x = x @ Ad.T + u @ Bd.T
        E = obs.alpha * np.exp(-obs.beta * k * H_INNER) * 0.05
        violated |= bool(np.any(np.abs(x - xh).max(axis=1) > E + obs.floor))
    assert violated
    assert np.abs(x - xh).max() > 1e-2  # a persistent error driven by u, far above round-off


# -- API ---------------------------------------------------------------------------------------
def test_reset_sets_phat_to_y_and_vhat_to_zero_per_index():
    sys = paper_system_16()
    obs = LuenbergerObserver(sys, H_INNER, num_envs=3)
    obs.reset(np.ones((3, 2)))
    observer_update(obs, np.ones((3, 2)), np.zeros((3, 2)))
    before = obs.x_hat.copy()
    obs.reset([0.5, -0.5], index=1)
    np.testing.assert_allclose(obs.p_hat[1], [0.5, -0.5])
    np.testing.assert_allclose(obs.v_hat[1], 0.0)
    np.testing.assert_allclose(obs.x_hat[[0, 2]], before[[0, 2]])
    np.testing.assert_allclose(obs.t, [H_INNER, 0.0, H_INNER])
    np.testing.assert_allclose(obs.E(), obs.alpha * np.exp(-obs.beta * obs.t) * 0.05 + obs.floor)
    obs.reset(np.zeros((2, 2)), index=np.array([True, False, True]))
    np.testing.assert_allclose(obs.t, 0.0)


def test_observer_input_validation():
    sys = paper_system_16()
    obs = LuenbergerObserver(sys, H_INNER, num_envs=2)
    with pytest.raises(ValueError, match="shape"):
        observer_update(obs, np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        observer_update(obs, np.full((2, 2), np.nan), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="out of range"):
        obs.reset(np.zeros(2), index=5)
    with pytest.raises(ValueError, match="e0_bound"):
        LuenbergerObserver(sys, H_INNER, num_envs=2, e0_bound=[-1.0, 0.1])
    with pytest.raises(ValueError, match="h must be"):
        LuenbergerObserver(sys, -0.1)
    with pytest.raises(TypeError, match="num_envs"):
        LuenbergerObserver(sys, H_INNER, num_envs=2.0)


def test_the_memoised_gain_and_bound_are_the_computed_ones_and_cannot_be_poisoned() -> None:
    """observer_gain and error_bound's grid march are memoised per process (pure functions of their
    inputs' bits): a hit gives the same bits as the first call, and a caller that writes into the
    gains it got does not change what the next caller gets."""
    from safeshare_env.filters import observer as obs

    system = paper_system_16()
    obs._GAINS.clear()
    obs._UNIFORM_SUPS.clear()
    L1, L2 = obs.observer_gain(system)
    first = (L1.copy(), L2.copy(), obs.error_bound(obs.error_matrix(system, L1, L2)))
    L1[:] = 1e9  # the caller's copy
    L1b, L2b = obs.observer_gain(system)
    assert np.array_equal(L1b, first[0]) and np.array_equal(L2b, first[1])
    assert obs.error_bound(obs.error_matrix(system, L1b, L2b)) == first[2]
    assert len(obs._GAINS) == 1 and len(obs._UNIFORM_SUPS) == 1
    obs._GAINS.clear()
    obs._UNIFORM_SUPS.clear()
    assert obs.error_bound(obs.error_matrix(system, *obs.observer_gain(system))) == first[2]  # recomputed: same


def test_pole_placement_is_checked_and_quiet_where_yt_stops_early():
    """scipy's YT iteration stops short of its robustness target for n = 3 with fast poles (a
    UserWarning per build); the poles are placed all the same, which the gain is checked for."""
    import warnings

    from safeshare_env.filters.observer import observer_gain
    from safeshare_env.system import LinearMechanicalSystem

    rng = np.random.default_rng(0)
    system = LinearMechanicalSystem(np.diag(rng.uniform(0.5, 2.0, 3)), np.eye(3), -np.eye(3))
    poles = -np.linspace(800.0, 1100.0, 6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        L1, L2 = observer_gain(system, poles)
    C = np.hstack([np.eye(3), np.zeros((3, 3))])
    placed = np.sort(np.linalg.eigvals(system.A - np.vstack([L1, L2]) @ C).real)
    np.testing.assert_allclose(placed, np.sort(poles), rtol=1e-8)

"""The shared-control math against its definitions.

The reference (6), the controller (9) and its Lyapunov function (13) are the compiled functions
that run in production (``tests/reference/kernels.py`` calls them); the regions (5) both as the
package's batched ``row_regions`` (``classify``) and the kernels' per-row test. The batching of
the numpy oracle's ``backstepping`` (``tests/reference/numpy_law.py``) is checked on the oracle.
"""

import numpy as np
import pytest

from reference import kernels
from reference.numpy_law import backstepping, barrier_threshold
from safeshare_env.filters.barrier import row_regions

reference_rows = kernels.reference  # (6), compiled


def test_reference_is_c1_and_below_minus_eps():
    eps, gamma = 0.05, 2.0
    m = np.linspace(-3.0, 1.0, 4001)
    x_r, d1, _ = reference_rows(m, np.ones_like(m), np.zeros_like(m), eps, gamma)
    assert np.all(x_r <= -eps + 1e-15)
    assert np.all(x_r[m < -eps] < -eps)
    # continuous at m = -eps (the printed (6) gives 0 there, not -eps)
    left = reference_rows(np.array([-eps - 1e-9]), np.ones(1), np.zeros(1), eps, gamma)[0]
    assert left[0] == pytest.approx(-eps, abs=1e-8)
    # derivative matches finite differences, and tends to 1 far inside
    fd = np.gradient(x_r, m)
    np.testing.assert_allclose(d1[5:-5], fd[5:-5], atol=2e-3)
    assert d1[0] == pytest.approx(1.0, abs=0.02)
    assert x_r[0] == pytest.approx(m[0], abs=0.01)


def test_reference_second_derivative():
    eps, gamma = 0.05, 2.0
    m = np.linspace(-2.0, -0.1, 1001)
    _, d1, _ = reference_rows(m, np.ones_like(m), np.zeros_like(m), eps, gamma)
    _, _, d2 = reference_rows(m, np.ones_like(m), np.zeros_like(m), eps, gamma)  # md = 1, mdd = 0
    np.testing.assert_allclose(d2[5:-5], np.gradient(d1, m)[5:-5], atol=2e-3)


def test_regions_are_disjoint_and_threshold():
    b1, b2 = 0.3, 0.6
    x = np.linspace(-1.0, -1e-4, 300)[:, None] * np.ones((1, 300))
    xd = np.linspace(-5, 5, 300)[None, :] * np.ones((300, 1))
    danger, safe = row_regions(x, xd, b1, b2)
    assert not np.any(danger & safe)
    k_danger, k_safe = kernels.regions(x, xd, b1, b2)  # the kernels' test, row by row: the same flags
    np.testing.assert_array_equal(k_danger, danger)
    np.testing.assert_array_equal(k_safe, safe)
    assert barrier_threshold(np.array([-b1]), b1)[0] == np.inf
    assert barrier_threshold(np.array([0.0]), b1)[0] == 0.0
    # violated rows are danger (emergency), never safe
    d, s = row_regions(np.array([0.1]), np.array([-1.0]), b1, b2)
    assert d[0] and not s[0]
    d, s = kernels.regions(np.array([0.1]), np.array([-1.0]), b1, b2)
    assert d[0] and not s[0]


def _lyapunov_rate(S, x0p, v0, pd, eta, eps=0.05, gamma=2.0, h=1e-6, rows=True):
    """L'(t) by finite differences along the closed loop p'' = a(p, p') with a fixed reference."""
    Si = np.linalg.inv(S)
    T = np.zeros(len(S))

    def L_and_a(p, v):
        x, xd = S @ p + T, S @ v
        m = S @ pd + T
        x_r, xr_d, xr_dd = reference_rows(m, np.zeros_like(m), np.zeros_like(m), eps, gamma)
        a = kernels.acceleration(S, Si, x, xd, v, x_r, xr_d, xr_dd, eta, row_coordinates=rows)  # (9), compiled
        L = kernels.lyapunov(S, Si, x, v, x_r, xr_d, row_coordinates=rows)  # (13), compiled
        z = np.log(x / x_r)
        return L, a, z, x

    L0, a, z, x = L_and_a(x0p, v0)
    p1, v1 = x0p + h * v0 + 0.5 * h * h * a, v0 + h * a
    L1, *_ = L_and_a(p1, v1)
    return (L1 - L0) / h, L0, z, x


@pytest.mark.parametrize("rows", [True, False])
def test_lyapunov_derivative_matches_theory(rng, rows):
    """L' = sum z^2 / x - eta |W|^2 with W = S w (row coordinates) or W = w (the corrected (9)
    of docs/math.md#controller-9); the printed (9), with -S^T z, would not give it."""
    eta = 5.0
    for _ in range(20):
        S = rng.normal(size=(2, 2))
        S /= np.linalg.norm(S, axis=1, keepdims=True)
        if np.linalg.cond(S) > 20:
            continue
        T = np.zeros(2)
        x_target = -rng.uniform(0.1, 1.0, 2)
        p = np.linalg.solve(S, x_target - T)
        v = rng.normal(size=2)
        pd = np.linalg.solve(S, -rng.uniform(0.1, 1.0, 2))
        rate, L, z, x = _lyapunov_rate(S, p, v, pd, eta, rows=rows)
        x_r = reference_rows(S @ pd, np.zeros(2), np.zeros(2), 0.05, 2.0)[0]
        Si = np.linalg.inv(S)
        w = v - Si @ (z + (x / x_r) * 0.0)
        W = S @ w if rows else w
        expected = np.sum(z**2 / x) - eta * np.sum(W**2)
        assert rate == pytest.approx(expected, rel=1e-3, abs=1e-4)
        assert rate <= 1e-6


def test_backstepping_batches():
    """The numpy oracle's batch axis (the kernels take one group at a time)."""
    S = np.eye(2)[None].repeat(4, 0)
    x = -np.full((4, 2), 0.3)
    a, L = backstepping(S, S, x, np.zeros((4, 2)), np.zeros((4, 2)), -np.full((4, 2), 0.1), np.zeros((4, 2)), np.zeros((4, 2)), 5.0)
    assert a.shape == (4, 2) and L.shape == (4,)
    a1, L1 = backstepping(S[0], S[0], x[0], np.zeros(2), np.zeros(2), -np.full(2, 0.1), np.zeros(2), np.zeros(2), 5.0)
    np.testing.assert_allclose(a[0], a1)


def test_backstepping_is_finite_at_and_beyond_the_boundary():
    """The emergency path: the compiled (9) and the numpy oracle's (with its L at the clamped rows)."""
    S = np.eye(2)
    for xv in (0.0, 1e-12, 0.5):
        args = (S, S, np.array([xv, -0.5]), np.array([1.0, 0.0]), np.zeros(2), np.array([-0.05, -0.5]), np.zeros(2), np.zeros(2), 5.0)
        a = kernels.acceleration(*args)
        assert np.all(np.isfinite(a))
        assert a[0] < 0  # pushes back inside
        a, L = backstepping(*args)
        assert np.all(np.isfinite(a)) and np.isfinite(L)
        assert a[0] < 0


def _recovery_case():
    """The group that threw on Obstacle-v0 (robust campaign seed 2, case 5, told nothing): the top
    row ``y <= 3`` 0.5 past its wall, the diamond's face 50 inside with its reference at the wall
    (``rho = 1000``) and moving (``x_r'' = -5``)."""
    S = np.array([[0.0, 1.0], [np.sqrt(0.5), -np.sqrt(0.5)]])
    return dict(S=S, Si=np.linalg.inv(S), x=np.array([0.5, -50.0]), xd=np.array([11.3, -26.0]),
                v=np.array([-25.5, 11.3]), x_r=np.array([-0.05, -0.05]), xr_d=np.array([0.0, -0.02]),
                xr_dd=np.array([0.0, -5.0]), eta=5.0)


def test_off_the_model_the_group_recovers_by_the_documented_rule():
    """docs/math.md#off-the-model-recovery-without-a-throw: with a row past the clamp (``delta``)
    the certificate's law drops the reference's rates and drives the clamped row's rate to its
    ``z`` at ``1 / delta`` along its own normal; the compiled (9) and the numpy oracle agree, and
    the number is the rule's, computed here from its definition."""
    c, delta = _recovery_case(), 0.0125
    S, Si, x, xd, v, eta = c["S"], c["Si"], c["x"], c["xd"], c["v"], c["eta"]
    a = kernels.acceleration(S, Si, x, xd, v, c["x_r"], c["xr_d"], c["xr_dd"], eta, x_floor=delta, recover=True)
    oracle, _ = backstepping(S, Si, x, xd, v, c["x_r"], c["xr_d"], c["xr_dd"], eta, x_floor=delta, recover=True)
    np.testing.assert_allclose(a, oracle, rtol=1e-12)
    xs = np.minimum(x, -delta)
    z = np.log(xs / c["x_r"])
    v_star = Si @ z
    a_star = Si @ np.array([0.0, xd[1] / xs[1]])
    expected = a_star - eta * (v - v_star) - Si @ (z / xs) - S[0] * (xd[0] - z[0]) / (delta * S[0] @ S[0])
    np.testing.assert_allclose(a, expected, rtol=1e-12)
    # the reference's rates do not reach it (multiplied by rho = 1000, they make |a| = 7.2e3 without recover)
    still = kernels.acceleration(S, Si, x, xd, v, c["x_r"], 0 * c["xr_d"], 0 * c["xr_dd"], eta, x_floor=delta,
                                 recover=True)
    np.testing.assert_array_equal(a, still)
    assert np.abs(a).max() < 2e3


def test_under_output_feedback_the_recovery_aims_at_the_rows_own_target():
    """Output feedback: the rows are the tightened ``x̂`` with rate ``x̂' = S v + o``; at the law's
    own velocity target ``v = v* = S^-1 (z - o)`` a clamped row's rate is ``z`` and the recovery
    term vanishes (the offset is not counted twice); compiled == oracle with offsets."""
    c, delta = _recovery_case(), 0.0125  # the group of the Obstacle-v0 throw, with offsets
    S, Si, eta = c["S"], c["Si"], c["eta"]
    x, x_r = np.array([0.3, -2.0]), np.array([-0.05, -0.5])
    o, od = np.array([-0.2, -0.1]), np.array([0.4, 0.3])
    xs = np.minimum(x, -delta)
    z = np.log(xs / x_r)
    v = Si @ (z - o)
    xd = S @ v + o
    ref = (x_r, np.array([0.0, 0.3]), np.array([0.0, -2.0]))
    a = kernels.acceleration(S, Si, x, xd, v, *ref, eta, x_floor=delta, recover=True, offset=o, offset_rate=od)
    oracle, _ = backstepping(S, Si, x, xd, v, *ref, eta, o, od, x_floor=delta, recover=True)
    np.testing.assert_allclose(a, oracle, rtol=1e-12)
    acc = np.array([0.0, xd[1] / x[1]]) - od  # no reference rates; the clamped row's z does not move
    np.testing.assert_allclose(a, Si @ acc - Si @ (z / xs), rtol=1e-12)


def test_a_clamped_rows_z_does_not_move_with_its_row():
    """A row past the clamp counts as ``-x_floor``: its ``z`` is constant in ``x``, so ``a* = d v* /
    dt`` has no ``x' / x_floor`` term (it had ``-x'/delta``, 80 x' at the defaults, which ``v*`` did
    not have: through the group's ``S^-1`` it drove the free direction). Without ``recover`` the
    clamped row's rate does not enter (9) at all."""
    c, delta = _recovery_case(), 0.0125
    args = (c["S"], c["Si"], c["x"])
    rest = (c["v"], c["x_r"], c["xr_d"], c["xr_dd"], c["eta"])
    a = kernels.acceleration(*args, c["xd"], *rest, x_floor=delta)
    other = kernels.acceleration(*args, c["xd"] + np.array([100.0, 0.0]), *rest, x_floor=delta)
    np.testing.assert_array_equal(a, other)
    oracle, _ = backstepping(*args, c["xd"], *rest, x_floor=delta)
    np.testing.assert_allclose(a, oracle, rtol=1e-12)


def test_recovery_changes_nothing_inside_the_clamp():
    """On the model every row of the group is at least ``delta`` inside: ``recover`` is the same
    bits as the law without it."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        S = rng.normal(size=(2, 2))
        Si = np.linalg.inv(S)
        x = -rng.uniform(0.02, 2.0, 2)
        args = (S, Si, x, rng.normal(size=2), rng.normal(size=2), -rng.uniform(0.05, 1.0, 2), rng.normal(size=2),
                rng.normal(size=2), 5.0)
        a = kernels.acceleration(*args, x_floor=0.0125, recover=True)
        np.testing.assert_array_equal(a, kernels.acceleration(*args, x_floor=0.0125))
        b, _ = backstepping(*args, x_floor=0.0125, recover=True)
        np.testing.assert_array_equal(b, backstepping(*args, x_floor=0.0125)[0])

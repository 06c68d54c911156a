import numpy as np
import pytest
import scipy.integrate

from safeshare_env.system import LinearMechanicalSystem, paper_system_16, zoh


def test_zoh_matches_ode_solution():
    sys = paper_system_16()
    Ad, Bd = sys.discretize(0.05)
    x0 = np.array([0.3, -0.2, 0.5, 0.1])
    u = np.array([0.7, -0.4])
    sol = scipy.integrate.solve_ivp(lambda t, x: sys.A @ x + sys.B @ u, (0, 0.05), x0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Ad @ x0 + Bd @ u, sol.y[:, -1], atol=1e-9)


def test_paper_system_is_unstable():
    eig = paper_system_16().open_loop_eigenvalues()
    assert np.max(eig.real) == pytest.approx(0.21, abs=0.01)


def test_input_for_inverts_acceleration():
    sys = paper_system_16()
    p, v, a = np.ones((5, 2)), np.full((5, 2), 0.5), np.arange(10.0).reshape(5, 2)
    np.testing.assert_allclose(sys.acceleration(p, v, sys.input_for(p, v, a)), a)


def test_zoh_double_integrator():
    Ad, Bd = zoh(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), 0.1)
    np.testing.assert_allclose(Ad, [[1, 0.1], [0, 1]])
    np.testing.assert_allclose(Bd, [[0.005], [0.1]])


@pytest.mark.parametrize(
    "kw, exc, match",
    [
        ({"M": np.zeros((2, 2)), "K": np.eye(2), "G": np.eye(2)}, ValueError, "M is singular"),
        ({"M": np.eye(2), "K": np.eye(3), "G": np.eye(2)}, ValueError, r"K has shape \(3, 3\) but should be \(2, 2\)"),
        ({"M": np.eye(2), "K": np.eye(2), "G": [[1, np.nan], [0, 1]]}, ValueError, "G has non-finite"),
        ({"M": np.ones((2, 3)), "K": np.eye(2), "G": np.eye(2)}, ValueError, "M has shape"),
        ({"M": "abc", "K": np.eye(2), "G": np.eye(2)}, TypeError, "M must be a real numeric array"),
    ],
)
def test_bad_matrices(kw, exc, match):
    with pytest.raises(exc, match=match):
        LinearMechanicalSystem(**kw)

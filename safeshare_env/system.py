r"""The plant: a linear mechanical system and its exact zero-order-hold discretisation.

.. math::

    M \ddot p + K \dot p + G p = u_s \qquad \text{(1)}

with state :math:`x = (p, \dot p) \in \mathbb{R}^{2n}`,

.. math::

    \dot x = A x + B u_s,\quad
    A = \begin{bmatrix} 0 & I \\ -M^{-1} G & -M^{-1} K \end{bmatrix},\quad
    B = \begin{bmatrix} 0 \\ M^{-1} \end{bmatrix}.

The paper assumes :math:`M = M^T > 0`, :math:`K = K^T \ge 0`, :math:`G = G^T`, but its own
example (16) has an indefinite :math:`K` and a non-symmetric :math:`G`; the design only needs
:math:`M` invertible, so any real :math:`K, G` are accepted (``docs/math.md#plant-1``).

References:
    J. Jiang and A. Astolfi, "State and Output-Feedback Shared-Control for a Class of Linear
    Constrained Systems", eq. (1) and (16).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from ._validation import as_array, check_positive

__all__ = ["LinearMechanicalSystem", "zoh", "paper_system_16", "ExpmSup", "expm_norm_sup"]


def zoh(A: NDArray, B: NDArray, h: float) -> tuple[NDArray, NDArray]:
    r"""Exact zero-order-hold discretisation over a period ``h``.

    :math:`\exp\left(\begin{bmatrix} A & B \\ 0 & 0\end{bmatrix} h\right) =
    \begin{bmatrix} A_d & B_d \\ 0 & I \end{bmatrix}`, so that
    :math:`x_{k+1} = A_d x_k + B_d u_k` for an input held constant over the period.
    """
    ns, nu = B.shape
    aug = np.zeros((ns + nu, ns + nu))
    aug[:ns, :ns] = A
    aug[:ns, ns:] = B
    E = scipy.linalg.expm(aug * h)
    return E[:ns, :ns].copy(), E[:ns, ns:].copy()


class ExpmSup(NamedTuple):
    """What :func:`expm_norm_sup` found (see there)."""

    upper: float  #: a rigorous upper bound of ``sup ||expm(A t)||_inf`` over ``[0, t]``
    lower: float  #: the largest grid value (a lower bound of the same supremum)
    t: float  #: how far the grid got
    points: int  #: grid intervals used
    fell: bool  #: some grid point ``t_j > 0`` had ``||expm(A t_j)||_inf <= 1``
    complete: bool  #: the grid reached ``t_end`` (or, with ``stop_below_one``, fell); else ``max_points`` ran out


def _inf_norm(X: NDArray) -> float:
    return float(np.max(np.sum(np.abs(X), axis=-1)))


def expm_norm_sup(
    A: NDArray,
    t_end: float,
    *,
    stop_below_one: bool = False,
    rtol: float = 1e-3,
    max_points: int = 50_000,
) -> ExpmSup:
    r"""A rigorous upper bound of :math:`\sup_{0 \le t \le T} \|e^{A t}\|_\infty`, on an adaptive grid.

    With ``G(t) = expm(A t)`` on a grid ``t_j`` (``G_{j+1} = expm(A Δ_j) G_j``), the chord
    between two grid points bounds ``G`` up to its curvature:
    ``||G(t_j + r)|| <= max(||G_j||, ||G_{j+1}||) + (Δ_j² / 8) sup_ρ ||G''(t_j + ρ)||``, and
    ``G''(t_j + ρ) = G(ρ) A² G_j``, so the curvature term is at most
    ``(Δ_j² / 8) S(Δ_j) ||A² G_j||`` with ``S(Δ)`` the bound already proved on ``[0, Δ]`` (or,
    while ``Δ_j > t_j``, the bound being proved: ``X <= m + c X`` gives ``X <= m / (1 - c)``).
    Each step ``Δ_j`` is the largest power-of-two multiple of the first that keeps the curvature
    term below ``rtol`` times the running bound, so the bound is tight to about ``rtol`` and the
    grid is fine only where ``G`` bends: a uniform grid of step ``1 / ||A||`` (what a Lipschitz
    bound needs) is hopeless for a non-normal ``A`` with ``||A||`` = 1e6 and slow eigenvalues.

    With ``stop_below_one``, the grid stops at the first ``t_j > 0`` with ``||G_j|| <= 1``: then
    ``||G(t + t_j)|| <= ||G(t)||`` (submultiplicativity), so the bound holds on ``[0, inf)``.

    Args:
        A: a real square matrix.
        t_end: the end of the interval (s), ``> 0``.
        stop_below_one: stop once ``||G|| <= 1`` at a grid point (module :mod:`.filters.observer`).
        rtol: the curvature term's share of the bound per interval.
        max_points: the most grid intervals (the cost bound: about 80 us each for a 4 x 4 ``A``).

    Returns:
        :class:`ExpmSup`; round-off of the products (relative ``~1e-15`` per step) is not in
        ``upper`` (the callers inflate it).
    """
    A = np.asarray(A, dtype=np.float64)
    eye = np.eye(A.shape[0])
    A2 = A @ A
    d0 = min(float(np.sqrt(8.0 * rtol / max(_inf_norm(A2), 1e-300))), float(t_end))
    cache: dict[int, NDArray] = {}

    def step(k: int) -> NDArray:
        if k not in cache:
            cache[k] = scipy.linalg.expm(A * (d0 * 2.0**k))
        return cache[k]

    G, nG, t, k, B, lower = eye, 1.0, 0.0, 0, 1.0, 1.0
    ts, Bs = [0.0], [1.0]  # the bound proved on [0, ts[i]] is Bs[i]
    fell, points = False, 0

    def room(d: float) -> float:  # S(d): the proved bound on [0, d], or the running one
        i = bisect.bisect_left(ts, d)
        return Bs[i] if i < len(ts) else B

    while t < t_end and not (stop_below_one and fell):
        if points >= max_points:
            return ExpmSup(B, lower, t, points, fell, False)
        g = _inf_norm(A2 @ G)
        if not np.isfinite(g):
            return ExpmSup(np.inf, lower, t, points, fell, False)
        fits = lambda kk: (d0 * 2.0**kk) ** 2 / 8.0 * g * room(d0 * 2.0**kk) <= rtol * B  # noqa: E731
        while not fits(k) and k > -60:
            k -= 1
        while d0 * 2.0 ** (k + 1) < t_end - t and fits(k + 1):
            k += 1
        d = d0 * 2.0**k
        if d >= t_end - t:  # the last interval ends at t_end
            d = t_end - t
            G1 = scipy.linalg.expm(A * d) @ G
        else:
            G1 = step(k) @ G
        nG1 = _inf_norm(G1)
        c = d * d / 8.0 * g
        m = max(nG, nG1)
        if d <= t:
            B = max(B, m + c * room(d))
        elif c < 1.0:
            B = max(B, m / (1.0 - c))
        else:  # pragma: no cover  (fits() keeps c <= rtol)
            return ExpmSup(np.inf, lower, t, points, fell, False)
        t += d
        G, nG, points = G1, nG1, points + 1
        lower = max(lower, nG)
        fell = fell or nG <= 1.0
        ts.append(t)
        Bs.append(B)
    return ExpmSup(B, lower, t, points, fell, True)


@dataclass(frozen=True)
class LinearMechanicalSystem:
    r"""The plant ``M p'' + K p' + G p = u_s`` (1), validated.

    Args:
        M: inertia matrix ``(n, n)``, invertible.
        K: damping matrix ``(n, n)``, any real matrix.
        G: stiffness ("potential energy") matrix ``(n, n)``, any real matrix.

    Raises:
        TypeError: a matrix is not numeric.
        ValueError: a wrong shape, a non-finite entry, or a singular ``M``.

    Example:
        >>> sys = LinearMechanicalSystem(M=[[1.0]], K=[[0.0]], G=[[0.0]])
        >>> Ad, Bd = sys.discretize(0.1)
        >>> Ad.round(3).tolist(), Bd.round(3).tolist()
        ([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
    """

    M: NDArray[np.float64]
    K: NDArray[np.float64]
    G: NDArray[np.float64]
    M_inv: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __init__(self, M: ArrayLike, K: ArrayLike, G: ArrayLike) -> None:
        M_ = as_array(M, "M", ("n", "n"))
        n = M_.shape[0]
        if M_.shape != (n, n) or n < 1:
            raise ValueError(f"M has shape {M_.shape} but should be square (n, n) with n >= 1")
        K_ = as_array(K, "K", (n, n))
        G_ = as_array(G, "G", (n, n))
        cond = np.linalg.cond(M_)
        if not np.isfinite(cond) or cond > 1e12:
            raise ValueError(
                f"M is singular (condition number {cond:.3g}); the plant (1) needs M invertible"
            )
        object.__setattr__(self, "M", M_)
        object.__setattr__(self, "K", K_)
        object.__setattr__(self, "G", G_)
        object.__setattr__(self, "M_inv", np.linalg.inv(M_))

    @property
    def n(self) -> int:
        """Number of degrees of freedom."""
        return self.M.shape[0]

    @property
    def A(self) -> NDArray[np.float64]:
        """State matrix of ``x = (p, p')``."""
        n = self.n
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -self.M_inv @ self.G
        A[n:, n:] = -self.M_inv @ self.K
        return A

    @property
    def B(self) -> NDArray[np.float64]:
        """Input matrix of ``x = (p, p')``."""
        n = self.n
        B = np.zeros((2 * n, n))
        B[n:, :] = self.M_inv
        return B

    def discretize(self, h: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Exact ZOH matrices ``(Ad, Bd)`` for the period ``h`` (see :func:`zoh`)."""
        return zoh(self.A, self.B, check_positive(h, "h"))

    def input_for(self, p: NDArray, v: NDArray, a: NDArray) -> NDArray:
        """Input that produces acceleration ``a`` at ``(p, v)``: ``M a + K v + G p``.

        Works on a leading batch axis: ``p, v, a`` of shape ``(..., n)``.
        """
        return a @ self.M.T + v @ self.K.T + p @ self.G.T

    def acceleration(self, p: NDArray, v: NDArray, u: NDArray) -> NDArray:
        """``p'' = M^{-1} (u - K v - G p)``, on a leading batch axis."""
        return (u - v @ self.K.T - p @ self.G.T) @ self.M_inv.T

    def open_loop_eigenvalues(self) -> NDArray[np.complex128]:
        """Eigenvalues of ``A``; any with positive real part means an unstable plant."""
        return np.linalg.eigvals(self.A)

    def __reduce__(self):  # frozen dataclass with a custom __init__: pickle by arguments
        return (LinearMechanicalSystem, (self.M, self.K, self.G))


def paper_system_16() -> LinearMechanicalSystem:
    """System (16) of the paper: ``M = I``, ``K = [[1, .3], [.3, -.5]]``, ``G = [[1, .5], [.4, 2]]``.

    Its open loop is unstable (eigenvalues ``0.21 +- 1.32i`` among them).
    """
    return LinearMechanicalSystem(
        M=np.eye(2),
        K=[[1.0, 0.3], [0.3, -0.5]],
        G=[[1.0, 0.5], [0.4, 2.0]],
    )

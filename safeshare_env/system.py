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

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from ._validation import as_array, check_positive

__all__ = ["LinearMechanicalSystem", "zoh", "paper_system_16"]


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

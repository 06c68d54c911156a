r"""The shared-control law's math as pure array functions (Sections II-IV of the paper).

Every function works on a leading batch axis: arrays of shape ``(..., R)`` for rows, ``(..., n)``
for vectors, so one call serves one environment or thousands. Corrected forms follow
``docs/math.md``; the paper's printed (6), (7) and (9) have typos noted below.

Row coordinates: for unit rows ``s_j`` of the admissible set, ``x_j = s_j p + t_j`` (a signed
distance, negative inside) and ``x'_j = s_j p'``.

References:
    J. Jiang and A. Astolfi, "State and Output-Feedback Shared-Control for a Class of Linear
    Constrained Systems", eq. (4)-(9), (13), (14).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "barrier_threshold",
    "row_regions",
    "row_danger",
    "row_safe",
    "reference_rows",
    "backstepping",
    "X_FLOOR",
]

#: row values closer to the boundary than this (or outside) are clamped before the ``log``:
#: the emergency path of the controller, never a NaN (``docs/math.md#controller-9``).
X_FLOOR = 1e-9


def barrier_threshold(x: NDArray, b: float) -> NDArray:
    r"""``f_b(x) = 1/(x + b) - 1/b`` of (5); ``+inf`` where ``x <= -b`` (no velocity limit there)."""
    den = x + b
    with np.errstate(divide="ignore"):
        return np.where(den > 0.0, 1.0 / np.where(den > 0.0, den, 1.0) - 1.0 / b, np.inf)


def row_regions(x: NDArray, xd: NDArray, b1: float, b2: float) -> tuple[NDArray, NDArray]:
    r"""Per-row danger and safe flags of (5), ``b2 > b1 > 0``.

    - danger: ``-b1 <= x_j < 0`` and ``x'_j >= f_{b1}(x_j)``; a row already violated
      (``x_j >= 0``) is in danger too (the emergency case);
    - safe: ``x_j < 0`` and (``x_j < -b2`` or ``x'_j <= f_{b2}(x_j)``).

    A group's danger set ``R_d^i`` is "some row of the group in danger", its safe set ``R_s^i``
    "every row of the group safe"; the hysteresis set ``R_h^i`` is neither. Overall
    ``R_d = ∪ R_d^i`` (some row in danger), ``R_s = ∩ R_s^i`` (every row safe).

    These are (5) as printed. The sampled law adds to danger every row that the operator's input,
    held one period, would take out of the certified set (:mod:`.certificate`): proximity and
    acceleration are both in that test, which replaces the earlier first-order ``x + h x'``.

    Returns:
        ``(danger, safe)``, boolean arrays shaped like ``x``.
    """
    return row_danger(x, xd, b1), row_safe(x, xd, b2)


def row_danger(x: NDArray, xd: NDArray, b1: float) -> NDArray:
    """The danger flags of :func:`row_regions` alone (what the operator's authority needs)."""
    # x' >= f_b(x) with x + b > 0  <=>  (x' + 1/b)(x + b) >= 1: no division, no infinities
    c1 = 1.0 / b1
    return (x >= -b1) & ((x >= 0.0) | ((xd + c1) * (x + b1) >= 1.0))


def row_safe(x: NDArray, xd: NDArray, b2: float) -> NDArray:
    """The safe flags of :func:`row_regions` alone."""
    return (x < 0.0) & ((x < -b2) | ((xd + 1.0 / b2) * (x + b2) <= 1.0))


def reference_rows(
    m: NDArray, md: NDArray, mdd: NDArray, eps: float, gamma: float
) -> tuple[NDArray, NDArray, NDArray]:
    r"""Saturated reference (6), corrected to be C¹, with its first two time derivatives.

    With ``m = s_j p_d + t_j`` and ``d = m + eps``:

    .. math::

        x_r = \begin{cases} -\epsilon & d \ge 0 \\ m - d\, e^{\gamma d} & d < 0 \end{cases}

    (the paper prints ``m (1 - e^{gamma d})``, which is 0, not ``-eps``, at ``d = 0``). Then
    ``x_r' = 1 - e - gamma d e`` and ``x_r'' = -gamma e (2 + gamma d)`` (``e = exp(gamma d)``,
    both 0 for ``d >= 0``), ``xdot_r = x_r'(m) m'`` and ``xddot_r = x_r''(m) m'^2 + x_r'(m) m''``.
    ``x_r < -eps < 0`` everywhere and ``x_r -> m`` far inside.

    Args:
        m, md, mdd: ``s_j p_d + t_j``, ``s_j p_d'``, ``s_j p_d''``, shape ``(..., R)``.

    Returns:
        ``(x_r, xdot_r, xddot_r)``.
    """
    d = m + eps
    inside = d < 0.0
    dn = np.minimum(d, 0.0)
    e = np.exp(gamma * dn)
    x_r = np.where(inside, m - dn * e, -eps)
    g1 = np.where(inside, 1.0 - e - gamma * dn * e, 0.0)
    g2 = np.where(inside, -gamma * e * (2.0 + gamma * dn), 0.0)
    return x_r, g1 * md, g2 * md * md + g1 * mdd


def backstepping(
    S_g: NDArray,
    S_inv: NDArray,
    x: NDArray,
    xd: NDArray,
    v: NDArray,
    x_r: NDArray,
    xr_d: NDArray,
    xr_dd: NDArray,
    eta: float,
    offset: NDArray | None = None,
    offset_rate: NDArray | None = None,
    row_coordinates: bool = True,
) -> tuple[NDArray, NDArray]:
    r"""Commanded acceleration of the barrier-Lyapunov backstepping controller (9), corrected.

    For one group (``n`` rows, ``S^i`` invertible), elementwise ``rho = x / x_r`` (> 0 inside),
    ``z = log rho``:

    .. math::

        v^* &= S^{-1} (z + \rho \circ \dot x_r) \\
        w &= \dot p - v^*, \qquad \dot z = \dot x / x - \dot x_r / x_r \\
        a^* &= S^{-1} (\dot z + \rho \circ \dot z \circ \dot x_r + \rho \circ \ddot x_r) \\
        \ddot p_{cmd} &= a^* - \eta w - S^T (z / x)

    so that with ``u = M p''_cmd + K p' + G p`` the Lyapunov function (13)
    ``L = (|z|^2 + |w|^2) / 2`` has ``L' = sum_j z_j^2 / x_j - eta |w|^2 <= 0``. The paper prints
    ``- S^T z`` (without the ``1/x``: the cross term of ``L'`` would not cancel) and
    ``(rho_j - 1) v_rj`` in ``v*`` (equal to ``S^-1((rho - 1) xdot_r)`` only for diagonal ``S``).

    ``row_coordinates=True`` (the default here) measures the velocity error in row coordinates,
    ``W = S w``, in (13): ``L = (|z|^2 + |W|^2)/2`` and
    ``p''_cmd = a* - eta w - S^{-1} (z / x)`` give ``L' = sum_j z_j^2 / x_j - eta |W|^2 <= 0``,
    the same guarantee, and the closed loop decouples row by row (``x_j'' = (S a*)_j - eta W_j -
    z_j / x_j``): the barrier force of one wall no longer pushes the group's other rows through
    ``S S^T``. Sampled at ``control_dt`` that coupling, at acute corners and high speed, threw
    the state across the set (measured on the adversarial campaign); ``False`` is (9) as corrected
    in ``docs/math.md#controller-9``.

    Output feedback (12): the rows are the tightened ``x̂ = S p̂ + T + E c`` whose rate is
    ``x̂' = S v + o`` with a known ``offset`` ``o = -beta E c`` (and ``offset_rate`` ``o'``);
    then ``v* = S^{-1}(z + rho ∘ xdot_r - o)`` and ``a*`` gains ``- S^{-1} o'`` (the shifts of (11)).

    Row values ``x >= -X_FLOOR`` are clamped to ``-X_FLOOR`` (emergency path, never a NaN).

    Args:
        S_g: ``(..., n, n)`` the group's rows ``S^i``.
        S_inv: ``(..., n, n)`` its inverse.
        x, xd: ``(..., n)`` row values and rates of the group.
        v: ``(..., n)`` velocity ``p'`` (or its estimate).
        x_r, xr_d, xr_dd: ``(..., n)`` the reference (6) on the group's rows.
        eta: ``eta > 0`` of (9).

    Returns:
        ``(a, L)``: commanded acceleration ``(..., n)`` and Lyapunov value ``(...)``.
    """
    xs = np.minimum(x, -X_FLOOR)
    rho = xs / x_r
    z = np.log(rho)
    target = z + rho * xr_d if offset is None else z + rho * xr_d - offset
    v_star = np.einsum("...ij,...j->...i", S_inv, target)
    w = v - v_star
    zd = xd / xs - xr_d / x_r
    acc = zd + rho * zd * xr_d + rho * xr_dd
    if offset_rate is not None:
        acc = acc - offset_rate
    a_star = np.einsum("...ij,...j->...i", S_inv, acc)
    if row_coordinates:
        a = a_star - eta * w - np.einsum("...ij,...j->...i", S_inv, z / xs)
        W = np.einsum("...ij,...j->...i", S_g, w)
        L = 0.5 * (np.sum(z * z, axis=-1) + np.sum(W * W, axis=-1))
    else:
        a = a_star - eta * w - np.einsum("...ji,...j->...i", S_g, z / xs)
        L = 0.5 * (np.sum(z * z, axis=-1) + np.sum(w * w, axis=-1))
    return a, L


def lyapunov(
    S_inv: NDArray, x: NDArray, v: NDArray, x_r: NDArray, xr_d: NDArray, S_g: NDArray | None = None
) -> NDArray:
    """The Lyapunov value (13) ``L = (|z|^2 + |v - v*|^2)/2`` of each group; batch ``(..., n)``.

    Used by the switching rule (14) to pick, among the groups that cover the danger, the one of
    least ``L``. Rows at or outside the boundary give ``L = inf``. With ``S_g`` the velocity
    error is measured in row coordinates, ``W = S_g w`` (see :func:`backstepping`).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = x / x_r
        ok = np.all(rho > 0.0, axis=-1)
        z = np.log(np.where(rho > 0.0, rho, 1.0))
    v_star = np.einsum("...ij,...j->...i", S_inv, z + rho * xr_d)
    w = v - v_star
    if S_g is not None:
        w = np.einsum("...ij,...j->...i", S_g, w)
    L = 0.5 * (np.sum(z * z, axis=-1) + np.sum(w * w, axis=-1))
    return np.where(ok, L, np.inf)

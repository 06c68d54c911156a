r"""Luenberger observer for the output-feedback shared-control law, eq. (10)-(12).

Only the configuration ``y = p`` is measured (Section III-B). The observer (10),

.. math::

    \dot{\hat p} = \hat v + L_1 (y - \hat p), \qquad
    \dot{\hat v} = M^{-1}(u_s - K \hat v - G \hat p) + L_2 (y - \hat p),

i.e. :math:`\dot{\hat x} = A \hat x + B u_s + H (y - C \hat x)` with :math:`C = [I\ 0]` and
:math:`H = [L_1; L_2]`, has the estimation error :math:`e = (p - \hat p, \dot p - \hat v)` with
dynamics :math:`\dot e = A_e e`, :math:`A_e = A - H C =
\begin{bmatrix} -L_1 & I \\ -M^{-1}G - L_2 & -M^{-1}K \end{bmatrix}`, made Hurwitz by pole
placement. The paper's bound (text after (10)) is :math:`|e_i(t)| \le \mathcal E(t) =
\alpha e^{-\beta t} \max_i |e_i(0)|`; the tightened constraints (11)-(12) use it.

Discretisation (the inner period ``h`` of the environment)
----------------------------------------------------------
The input ``u_s`` is held over each period, but ``y = p(t)`` is a *sampled* signal, not held.
Discretising (10) by zero-order hold with ``y`` held at ``y_k`` (:func:`held_output_matrices`)
does **not** give the error dynamics :math:`e_{k+1} = e^{A_e h} e_k`: the error then picks up
terms in ``x_k`` and ``u_k`` (the held ``y`` lags the true ``p`` by up to ``h``, and the input
matrix of the observer differs from the plant's), so it does not converge to zero under a
persistent input, and the continuous bound fails at the samples (tested in
``tests/test_observer.py``). This module therefore uses an *exact* discretisation of the error
dynamics. With :math:`(A_d, B_d)` the plant's ZOH matrices and :math:`\Phi = e^{A_e h}`, the
observer

.. math::

    \hat x_{k+1} = A_d \hat x_k + B_d u_k + J_0 (y_k - C \hat x_k) + J_1 (y_{k+1} - C \hat x_{k+1})

(a copy of the exactly discretised plant, corrected by the measurement at both ends of the
period) has the error :math:`(I + J_1 C) e_{k+1} = (A_d - J_0 C) e_k`, independent of ``u``.
Asking for :math:`(I + J_1 C)\Phi = A_d - J_0 C`, i.e. :math:`A_d - \Phi = J_0 C + J_1 C \Phi`,
and splitting columns (:math:`C \Phi = [\Phi_{pp}\ \Phi_{pv}]`) gives

.. math::

    J_1 = (A_d - \Phi)_{:, v}\, \Phi_{pv}^{-1}, \qquad J_0 = (A_d - \Phi)_{:, p} - J_1 \Phi_{pp},

which exists whenever :math:`\Phi_{pv} \approx h I` is invertible (any reasonable ``h``). Solved
for :math:`\hat x_{k+1}` with :math:`W = (I + J_1 C)^{-1}`, the update is explicit:

.. math::

    \hat x_{k+1} = \Phi \hat x_k + W B_d u_k + W J_0 y_k + W J_1 y_{k+1}.

For small ``h``, :math:`J_0 \approx J_1 \approx h H / 2` (a trapezoid split of the correction).
Because :math:`e_k = \Phi^k e_0 = e^{A_e t_k} e_0` exactly (when the plant is the ZOH model, as in
:mod:`safeshare_env.env`), the continuous bound holds at every sample up to round-off, which the
``margin`` of :func:`error_bound` covers. The estimate at ``t_{k+1}`` needs ``y_{k+1}``: the
observer is a *current* estimator, updated with the new measurement before the control law uses
it. Between samples nothing is claimed (the environment checks ``p`` at the samples).

References:
    J. Jiang and A. Astolfi, "State and Output-Feedback Shared-Control for a Class of Linear
    Constrained Systems", Section III-B, eq. (10)-(12); ``docs/math.md``,
    "Observer (10)" and "Output-feedback law (11), (12), (15)".
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from .._validation import check_positive
from ..system import LinearMechanicalSystem, expm_norm_sup, zoh
from ..law.compiled import Column
from ..law.layout import layout

__all__ = [
    "default_poles",
    "observer_gain",
    "error_matrix",
    "error_bound",
    "eigvec_bound",
    "held_output_matrices",
    "LuenbergerObserver",
]

#: relative tolerance for matching complex-conjugate poles
_CONJ_TOL = 1e-9


def _check_system(system: object) -> LinearMechanicalSystem:
    if not isinstance(system, LinearMechanicalSystem):
        raise TypeError(
            f"system must be a safeshare_env.system.LinearMechanicalSystem, got {type(system).__name__}"
        )
    return system


def default_poles(n: int) -> NDArray[np.float64]:
    """Default observer poles: ``2n`` distinct reals ``linspace(-4, -5.5, 2n)``.

    For ``n = 2`` these are ``(-4, -4.5, -5, -5.5)``, the poles of ``docs/math.md#error-bound``.
    """
    return np.linspace(-4.0, -5.5, 2 * n)


def _check_poles(poles: ArrayLike, n: int) -> NDArray:
    try:
        P = np.asarray(poles, dtype=np.complex128).ravel()
    except (TypeError, ValueError) as exc:
        raise TypeError(f"poles must be a sequence of {2 * n} numbers, got {type(poles).__name__}") from exc
    if P.size != 2 * n:
        raise ValueError(
            f"poles has {P.size} entries but the observer of an n = {n} system has 2n = {2 * n} poles"
        )
    if not np.all(np.isfinite(P)):
        raise ValueError(f"poles has non-finite entries: {P.tolist()}")
    if np.any(P.real >= 0):
        bad = P[P.real >= 0]
        raise ValueError(
            f"poles must have negative real parts (A_e Hurwitz, Section III-B); got {bad.tolist()}"
        )
    # conjugate pairs: the multiset of poles must equal its conjugate
    remaining = list(P)
    while remaining:
        z = remaining.pop(0)
        if abs(z.imag) <= _CONJ_TOL * max(1.0, abs(z)):
            continue
        dist = [abs(w - np.conj(z)) for w in remaining]
        j = int(np.argmin(dist)) if dist else -1
        if j < 0 or dist[j] > 1e-6 * max(1.0, abs(z)):
            raise ValueError(
                f"pole {z} has no complex-conjugate partner: a real gain needs poles in conjugate pairs"
            )
        remaining.pop(j)
    # scipy.signal.place_poles needs multiplicity <= rank(C^T) = n
    for z in P:
        mult = int(np.sum(np.abs(P - z) <= 1e-9 * max(1.0, abs(z))))
        if mult > n:
            raise ValueError(
                f"pole {z} is repeated {mult} times; with n = {n} outputs a pole can be placed at "
                f"most {n} times"
            )
    return P


def observer_gain(
    system: LinearMechanicalSystem, poles: ArrayLike | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""Gains ``(L1, L2)`` of the Luenberger observer (10) for ``y = p``.

    ``H = [L1; L2]`` is placed by :func:`scipy.signal.place_poles` on ``(A^T, C^T)``, so that
    ``A_e = A - H C`` (the error dynamics of Section III-B) has the eigenvalues ``poles``.

    Parameters
    ----------
    system : LinearMechanicalSystem
        The plant (1).
    poles : array_like, optional
        ``2n`` poles with negative real parts, complex ones in conjugate pairs, none repeated
        more than ``n`` times. Default :func:`default_poles`.

    Returns
    -------
    L1, L2 : ndarray, shape (n, n)
        Position and velocity correction gains.

    Raises
    ------
    TypeError
        ``system`` is not a :class:`~safeshare_env.system.LinearMechanicalSystem`.
    ValueError
        Wrong number of poles, a pole with real part ``>= 0``, a complex pole without its
        conjugate, a pole repeated more than ``n`` times, or a placement that fails.
    """
    system = _check_system(system)
    n = system.n
    P = _check_poles(default_poles(n) if poles is None else poles, n)
    C = np.hstack([np.eye(n), np.zeros((n, n))])
    key = (system.A.shape, system.A.tobytes(), P.dtype.str, P.tobytes())  # memoised per process: a pure function
    if key not in _GAINS:
        try:
            import scipy.signal  # here: importing it costs a process 0.4 s, and only output feedback needs it

            with warnings.catch_warnings():
                # YT's iteration toward the most robust placement may stop early: the poles are
                # placed all the same, which the check below verifies instead of a warning
                warnings.filterwarnings("ignore", message="Convergence was not reached", category=UserWarning)
                res = scipy.signal.place_poles(system.A.T, C.T, P)
        except ValueError as exc:
            raise ValueError(f"observer pole placement failed for poles {P.tolist()}: {exc}") from exc
        H = np.real_if_close(res.gain_matrix.T)
        if np.iscomplexobj(H):  # pragma: no cover - place_poles returns real gains for conjugate poles
            raise ValueError("observer pole placement returned a complex gain")
        # a sanity check against a failed placement, not a precision one: the error bound is
        # computed from the A_e these gains give (eigenvalues of a 1e6-norm A_e move by ~1e-5)
        miss = _placement_error(np.linalg.eigvals(system.A - H @ C), P)
        if miss > 1e-3 * max(1.0, float(np.max(np.abs(P)))):
            raise ValueError(f"observer pole placement failed for poles {P.tolist()}: the error dynamics' "
                             f"eigenvalues are up to {miss:.3g} away from them")
        _memo_put(_GAINS, key, np.asarray(H, dtype=np.float64))
    H = _GAINS[key]
    return H[:n].copy(), H[n:].copy()


def _placement_error(placed: NDArray, wanted: NDArray) -> float:
    """The largest distance from a wanted pole to the placed eigenvalue matched to it (greedily,
    each used once)."""
    left = list(np.asarray(placed, dtype=np.complex128))
    worst = 0.0
    for p in np.asarray(wanted, dtype=np.complex128):
        k = int(np.argmin([abs(q - p) for q in left]))
        worst = max(worst, abs(left.pop(k) - p))
    return worst


def error_matrix(system: LinearMechanicalSystem, L1: ArrayLike, L2: ArrayLike) -> NDArray[np.float64]:
    """``A_e = [[-L1, I], [-M^-1 G - L2, -M^-1 K]]``, the error dynamics ``e' = A_e e`` (III-B)."""
    system = _check_system(system)
    n = system.n
    L1_, L2_ = (np.asarray(L, dtype=np.float64) for L in (L1, L2))
    for name, L in (("L1", L1_), ("L2", L2_)):
        if L.shape != (n, n):
            raise ValueError(f"{name} has shape {L.shape} but should be ({n}, {n})")
    C = np.hstack([np.eye(n), np.zeros((n, n))])
    return system.A - np.vstack([L1_, L2_]) @ C


def _check_square(A_e: ArrayLike) -> NDArray[np.float64]:
    try:
        A = np.asarray(A_e, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"A_e must be a real square matrix, got {type(A_e).__name__}") from exc
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
        raise ValueError(f"A_e has shape {A.shape} but should be square (2n, 2n)")
    if not np.all(np.isfinite(A)):
        raise ValueError("A_e has non-finite entries")
    return A


def _decay(A: NDArray) -> float:
    decay = -float(np.max(np.linalg.eigvals(A).real))
    if decay <= 0:
        raise ValueError(
            f"A_e is not Hurwitz (largest real part of its eigenvalues is {-decay:.3g}); "
            "the observer error would not converge"
        )
    return decay


def error_bound(
    A_e: ArrayLike,
    beta: float | None = None,
    margin: float = 1.02,
    horizon: float | None = None,
    max_points: int = 50_000,
) -> tuple[float, float]:
    r"""Constants ``(alpha, beta)`` of ``|e_i(t)| <= alpha exp(-beta t) ||e(0)||_inf`` (III-B).

    ``alpha = margin * sup_{t >= 0} ||expm(A_e t)||_inf exp(beta t)`` (row-abs-sum norm), the
    smallest constant for this ``beta`` (up to ``margin`` and a relative ``1e-3``); the worst
    initial error attains it.

    The supremum is computed on a grid and certified, not just sampled:

    - between grid points: on a uniform grid of step ``dt = 1e-3 / (||A_e||_inf + beta)``,
      ``f(t_j + s) <= f(t_j) exp((||A_e||_inf + beta) s)``, so the grid maximum times
      ``exp(1e-3)`` bounds ``f`` on ``[0, T]``. That grid is marched for at most
      ``UNIFORM_POINTS`` points (1e6, 0.3 s; every observer the campaign builds needs at most
      2.3e5). A non-normal ``A_e`` (``||A_e||_inf`` = 1e4 to 1e8 with slow eigenvalues: a large
      observer gain on a stiff or fast plant) would need ``1e10``; beyond the budget the bound
      comes from the adaptive grid of :func:`~safeshare_env.system.expm_norm_sup` on
      ``A_e + beta I`` instead (the chord of ``f`` plus its curvature ``(Δ²/8) ||f''||``, steps
      fitted to the curvature: thousands of points), as rigorous and at most ``max_points``
      intervals. The uniform grid is kept where it suffices so that every observer built
      before has the same ``alpha`` to the bit;
    - with ``f(t) = ||expm(A_e t)||_inf e^{beta t}`` submultiplicative, ``f(t + T) <= f(t) f(T)``;
      once ``f(T) <= 1``, the supremum over ``[0, T]`` is the supremum over ``[0, inf)``.
      The grid is marched until that happens (or to ``horizon`` if given).

    Parameters
    ----------
    A_e : array_like, shape (2n, 2n)
        Hurwitz error matrix (e.g. :func:`error_matrix`).
    beta : float, optional
        Decay rate of the bound, ``0 < beta < decay`` with ``decay = -max Re eig(A_e)``.
        Default ``0.8 * decay``.
    margin : float
        Factor ``>= 1`` on ``alpha`` that covers round-off (default 1.02).
    horizon : float, optional
        Length of the grid. Default: automatic (until ``f(T) <= 1``, at most ``200 / decay``).
    max_points : int
        The most intervals of the adaptive grid (the construction's time bound: about 80 us each
        at ``n = 2``).

    Returns
    -------
    alpha, beta : float

    Raises
    ------
    ValueError
        ``A_e`` not square / not Hurwitz; ``beta`` not in ``(0, decay)``; ``margin < 1``; a
        ``horizon`` too short for ``f`` to fall to 1 (the supremum would not be certified); a
        bound that needs more than ``max_points`` grid intervals (with the numbers).

    Examples
    --------
    For the poles ``(-4, -4.5, -5, -5.5)`` on system (16): ``decay = 4``, ``beta = 3.2``,
    ``alpha = 1.02 * 8.425 = 8.59`` (the grid's maximum: 8.416).
    """
    A = _check_square(A_e)
    decay = _decay(A)
    if beta is None:
        beta_ = 0.8 * decay
    else:
        beta_ = check_positive(beta, "beta")
        if beta_ >= decay:
            raise ValueError(
                f"beta = {beta_:.6g} must be below the decay rate {decay:.6g} of A_e "
                "(-max Re eig): the bound alpha exp(-beta t) would not hold with a finite alpha"
            )
    margin_ = check_positive(margin, "margin")
    if margin_ < 1.0:
        raise ValueError(f"margin must be >= 1 (it inflates alpha), got {margin!r}")
    if isinstance(max_points, bool) or not isinstance(max_points, (int, np.integer)) or max_points < 1:
        raise ValueError(f"max_points must be an int >= 1, got {max_points!r}")
    t_max = 200.0 / decay if horizon is None else check_positive(horizon, "horizon")
    uniform = _uniform_sup(A, beta_, t_max, march_all=horizon is not None)
    if uniform is not None:
        sup_u, certified = uniform
        if not certified:
            raise ValueError(
                f"||expm(A_e t)||_inf exp(beta t) did not fall to 1 within t <= {t_max:.4g} s "
                f"(beta = {beta_:.4g}, decay = {decay:.4g}); give a longer horizon or a smaller beta"
            )
        return margin_ * sup_u, beta_
    sup = expm_norm_sup(A + beta_ * np.eye(A.shape[0]), t_max, stop_below_one=horizon is None, max_points=max_points)
    if not sup.complete:
        raise ValueError(
            f"the observer's error bound needs more than max_points = {max_points} grid intervals: "
            f"||A_e||_inf = {float(np.max(np.sum(np.abs(A), axis=1))):.3g} with decay {decay:.4g} 1/s "
            f"(beta = {beta_:.4g}); at t = {sup.t:.4g} s (of up to {t_max:.4g} s) "
            f"||expm(A_e t)||_inf e^(beta t) has not fallen to 1 and alpha >= {sup.lower:.3g}: the observer gain "
            "is far from the plant (a fast or stiff mode placed at slow poles); choose observer_poles nearer the "
            "plant's eigenvalues, a smaller beta, or a larger max_points"
        )
    if not sup.fell:
        raise ValueError(
            f"||expm(A_e t)||_inf exp(beta t) did not fall to 1 within t <= {t_max:.4g} s "
            f"(beta = {beta_:.4g}, decay = {decay:.4g}); give a longer horizon or a smaller beta"
        )
    return margin_ * sup.upper, beta_


#: the most points of :func:`error_bound`'s uniform grid before it takes the adaptive one
UNIFORM_POINTS = 1_000_000


#: the most entries of each per-process memo of this module (a plain dict, emptied when full)
MEMO_SIZE = 256
# per process: results of the pure functions below keyed by their inputs' bits, so that the many
# envs of a run (every evaluate.py worker, every vector env, every test) that build the same
# observer pay its grid march and pole placement once
_UNIFORM_SUPS: dict[tuple, tuple[float, bool] | None] = {}
_GAINS: dict[tuple, NDArray[np.float64]] = {}


def _memo_put(memo: dict, key: tuple, value: Any) -> Any:
    if len(memo) >= MEMO_SIZE:
        memo.clear()
    memo[key] = value
    return value


def _uniform_sup(A: NDArray, beta: float, t_max: float, march_all: bool) -> tuple[float, bool] | None:
    """:func:`error_bound`'s uniform grid: ``(bound of sup f on the grid's span, whether f fell to
    1)``, or None when it would need more than ``UNIFORM_POINTS`` points (memoised per process
    on the bits of its inputs: a pure function)."""
    key = (A.shape, A.tobytes(), float(beta), float(t_max), bool(march_all), UNIFORM_POINTS)
    if key not in _UNIFORM_SUPS:
        _memo_put(_UNIFORM_SUPS, key, _uniform_sup_march(A, beta, t_max, march_all))
    return _UNIFORM_SUPS[key]


def _uniform_sup_march(A: NDArray, beta: float, t_max: float, march_all: bool) -> tuple[float, bool] | None:
    """:func:`_uniform_sup` without the memo."""
    norm_A = float(np.max(np.sum(np.abs(A), axis=1)))
    dt = 1e-3 / (norm_A + beta)
    block = 1000
    # powers Phi_dt^j e^{beta j dt}, j = 0..block-1, then advance block by block
    step = scipy.linalg.expm(A * dt) * np.exp(beta * dt)
    powers = np.empty((block,) + A.shape)
    powers[0] = np.eye(A.shape[0])
    for j in range(1, block):
        powers[j] = powers[j - 1] @ step
    jump = powers[-1] @ step  # advance by block * dt
    base = np.eye(A.shape[0])
    sup, t0, certified = 0.0, 0.0, False
    for _ in range(UNIFORM_POINTS // block):
        if t0 >= t_max:
            break
        f = np.max(np.sum(np.abs(powers @ base), axis=2), axis=1)  # (block,)
        if march_all:
            n_keep = int(min(block, np.ceil((t_max - t0) / dt) + 1))
            f = f[:n_keep]
        sup = max(sup, float(np.max(f)))
        if np.flatnonzero(f[1:] <= 1.0).size:
            certified = True
            if not march_all:
                return sup * float(np.exp(1e-3)), True
        base = jump @ base
        t0 += block * dt
    else:
        if t0 < t_max:
            return None
    return sup * float(np.exp(1e-3)), certified


def eigvec_bound(A_e: ArrayLike) -> float:
    r"""Eigenvector-condition-number bound ``kappa_inf(V) = ||V||_inf ||V^-1||_inf``.

    With ``A_e = V diag(lambda) V^-1``, ``||expm(A_e t)||_inf <= kappa_inf(V) exp(-decay t)``, so
    ``alpha = kappa_inf(V)`` works for any ``beta <= decay``. It is much looser than
    :func:`error_bound` (``docs/math.md#error-bound``: about 86 against 8.4 on system (16)); given for comparison.
    Columns of ``V`` have unit 2-norm (``numpy.linalg.eig``).

    Raises
    ------
    ValueError
        ``A_e`` is not square, or is (numerically) not diagonalisable.
    """
    A = _check_square(A_e)
    _, V = np.linalg.eig(A)
    if np.linalg.cond(V) > 1e12:
        raise ValueError("A_e is not diagonalisable (defective eigenvalues): no eigenvector bound")
    return float(np.linalg.norm(V, np.inf) * np.linalg.norm(np.linalg.inv(V), np.inf))


def held_output_matrices(
    system: LinearMechanicalSystem, L1: ArrayLike, L2: ArrayLike, h: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    r"""ZOH discretisation of (10) with ``u`` **and** ``y`` held over the period (not used).

    ``x̂_{k+1} = Phi x̂_k + Gamma_u u_k + Gamma_y y_k`` from
    ``expm([[A_e, B, H], [0, 0, 0], [0, 0, 0]] h)``. Its error does not follow
    ``e_{k+1} = Phi e_k`` (``y`` is sampled, not held), and the bound fails at the samples; kept to
    document that choice (see the module docstring). Returns ``(Phi, Gamma_u, Gamma_y)``.
    """
    system = _check_system(system)
    n = system.n
    A_e = error_matrix(system, L1, L2)
    H = np.vstack([np.asarray(L1, float), np.asarray(L2, float)])
    Phi, G = zoh(A_e, np.hstack([system.B, H]), check_positive(h, "h"))
    return Phi, G[:, :n].copy(), G[:, n:].copy()


class LuenbergerObserver:
    r"""Batched discrete-time Luenberger observer (10) with exact error dynamics.

    Holds ``N`` estimates ``p̂, v̂`` of shape ``(N, n)``. Over each inner period ``h`` the input is
    held (ZOH) and the output is sampled at both ends; the update (module docstring; the compiled
    law steps it with this object's matrices, :func:`safeshare_env.law.observer.observe_period`)

    ``x̂_{k+1} = Phi x̂_k + W B_d u_k + W J_0 y_k + W J_1 y_{k+1}``

    makes the error ``e_k = (p - p̂, p' - v̂)`` obey ``e_{k+1} = expm(A_e h) e_k`` exactly, so
    ``max_i |e_i(t_k)| <= E(t_k) = alpha exp(-beta t_k) e0_bound + floor`` at every sample
    whenever ``||e(0)||_inf <= e0_bound`` (the bound after (10), used by (11)-(12); ``floor``
    absorbs round-off).

    Parameters
    ----------
    system : LinearMechanicalSystem
        The plant (1).
    h : float
        Inner period (s), the environment's ``control_dt``.
    num_envs : int
        Batch size ``N``.
    poles : array_like, optional
        Observer poles (:func:`observer_gain`); default :func:`default_poles`.
    beta, margin : float, optional
        Passed to :func:`error_bound`.
    e0_bound : float or array_like of shape (N,)
        Declared bound on ``||e(0)||_inf``. After :meth:`reset` with ``p̂ = y``, ``v̂ = 0`` the
        initial error is ``(0, p'(0))``, so this is a bound on the initial speed (default 0.05).
    floor : float
        Absolute term added to :meth:`E` (default ``1e-9``). In exact arithmetic the error obeys
        ``alpha exp(-beta t) e0_bound``, which falls below float64 round-off (``~1e-15`` after
        10 s); the computed error does not (``~1e-11`` after 2000 steps), so a bound used to
        tighten constraints needs a floor. ``floor = 0`` gives the paper's ``E`` exactly.

    Attributes
    ----------
    L1, L2 : ndarray (n, n)
        Continuous gains, ``H = [L1; L2]``.
    A_e : ndarray (2n, 2n)
        Continuous error matrix.
    Phi : ndarray (2n, 2n)
        ``expm(A_e h)``, the exact discrete error (and state) transition.
    alpha, beta : float
        Constants of ``E(t)``.
    p_hat, v_hat : ndarray (N, n)
        Current estimates (views into the state ``x_hat`` of shape ``(N, 2n)``).
    t : ndarray (N,)
        Time since each row's last :meth:`reset`.
    """

    #: per-env state, columns of the store ``_ZO`` (updated in place by the compiled kernels)
    x_hat = Column("_ZO")
    _y_prev = Column("_ZO")
    t = Column("_ZO", scalar=True)
    e0_bound = Column("_ZO", scalar=True)

    def __init__(
        self,
        system: LinearMechanicalSystem,
        h: float,
        num_envs: int = 1,
        *,
        poles: ArrayLike | None = None,
        beta: float | None = None,
        margin: float = 1.02,
        e0_bound: float | ArrayLike = 0.05,
        floor: float = 1e-9,
    ) -> None:
        self.system = _check_system(system)
        self.h = check_positive(h, "h")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise TypeError(f"num_envs must be an int, got {type(num_envs).__name__}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = int(num_envs)
        n = self.n = system.n
        self.L1, self.L2 = observer_gain(system, poles)
        self.A_e = error_matrix(system, self.L1, self.L2)
        self.alpha, self.beta = error_bound(self.A_e, beta=beta, margin=margin)
        e0 = self._check_e0(e0_bound)
        self.floor = check_positive(floor, "floor", strict=False)

        Ad, Bd = system.discretize(self.h)
        Phi = scipy.linalg.expm(self.A_e * self.h)
        D = Ad - Phi
        Phi_pp, Phi_pv = Phi[:n, :n], Phi[:n, n:]
        if np.linalg.cond(Phi_pv) > 1e10:
            raise ValueError(
                f"h = {self.h:.4g} s is too long: the block Phi_pv of expm(A_e h) is singular, so "
                "no exact discrete observer exists for this period; use a shorter h"
            )
        J1 = D[:, n:] @ np.linalg.inv(Phi_pv)
        J0 = D[:, :n] - J1 @ Phi_pp
        C = np.hstack([np.eye(n), np.zeros((n, n))])
        W = np.linalg.inv(np.eye(2 * n) + J1 @ C)
        self.Phi = Phi
        self.J0, self.J1 = J0, J1
        # transposed matrices for row-batched products x @ M.T
        self._Phi_T = Phi.T.copy()
        self._Gu_T = (W @ Bd).T.copy()
        self._Gy0_T = (W @ J0).T.copy()
        self._Gy1_T = (W @ J1).T.copy()

        # the per-env state in one store (the compiled kernels update it in place)
        self._layout = {"_ZO": layout("ZO", n=n)}
        self._ZO = np.zeros((self.num_envs, self._layout["_ZO"]["_width"].start))
        self.e0_bound = e0

    # -- helpers --------------------------------------------------------------------------------
    def _check_e0(self, e0_bound: float | ArrayLike) -> NDArray[np.float64]:
        e0 = np.asarray(e0_bound, dtype=np.float64)
        if e0.ndim == 0:
            e0 = np.full(self.num_envs, float(e0))
        if e0.shape != (self.num_envs,):
            raise ValueError(f"e0_bound has shape {e0.shape} but should be () or ({self.num_envs},)")
        if not np.all(np.isfinite(e0)) or np.any(e0 < 0):
            raise ValueError(f"e0_bound must be finite and >= 0, got {e0.tolist()}")
        return e0

    def _rows(self, index: int | ArrayLike | None) -> NDArray[np.intp]:
        if index is None:
            return np.arange(self.num_envs)
        idx = np.asarray(index)
        if idx.dtype == bool:
            if idx.shape != (self.num_envs,):
                raise ValueError(f"a boolean index must have shape ({self.num_envs},), got {idx.shape}")
            return np.flatnonzero(idx)
        if not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"index must be None, an int, int array or bool mask, got dtype {idx.dtype}")
        idx = np.atleast_1d(idx).astype(np.intp)
        if idx.size and (idx.min() < -self.num_envs or idx.max() >= self.num_envs):
            raise ValueError(f"index {idx.tolist()} out of range for num_envs = {self.num_envs}")
        return idx % self.num_envs

    def _batch(self, value: ArrayLike, name: str, rows: int) -> NDArray[np.float64]:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape == (self.n,):
            arr = np.broadcast_to(arr, (rows, self.n))
        if arr.shape != (rows, self.n):
            raise ValueError(f"{name} has shape {arr.shape} but should be ({rows}, {self.n}) or ({self.n},)")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} has non-finite entries")
        return arr

    # -- API ------------------------------------------------------------------------------------
    @property
    def p_hat(self) -> NDArray[np.float64]:
        """Position estimate ``p̂``, shape ``(N, n)`` (a view)."""
        return self.x_hat[:, : self.n]

    @property
    def v_hat(self) -> NDArray[np.float64]:
        """Velocity estimate ``v̂``, shape ``(N, n)`` (a view)."""
        return self.x_hat[:, self.n :]

    def reset(
        self,
        y: ArrayLike,
        index: int | ArrayLike | None = None,
        *,
        v_hat: ArrayLike | None = None,
        p_hat: ArrayLike | None = None,
        e0_bound: float | ArrayLike | None = None,
    ) -> None:
        """Start the estimate of the chosen rows: ``p̂ = y`` and ``v̂ = 0`` (unless given), ``t = 0``.

        Parameters
        ----------
        y : array_like, shape (k, n) or (n,)
            Measurement ``y(0) = p(0)`` of the rows being reset (``k`` rows; all ``N`` by default).
        index : int, int array or bool mask, optional
            Rows to reset (default: all).
        v_hat, p_hat : array_like, optional
            Override the initial estimates (tests; a known initial speed).
        e0_bound : float or array_like (N,), optional
            New declared ``||e(0)||_inf`` bound for all rows.
        """
        rows = self._rows(index)
        y_ = self._batch(y, "y", rows.size)
        self._y_prev[rows] = y_
        self.x_hat[rows, : self.n] = y_ if p_hat is None else self._batch(p_hat, "p_hat", rows.size)
        self.x_hat[rows, self.n :] = 0.0 if v_hat is None else self._batch(v_hat, "v_hat", rows.size)
        self.t[rows] = 0.0
        if e0_bound is not None:
            self.e0_bound = self._check_e0(e0_bound)

    def E(self, t: ArrayLike | None = None) -> NDArray[np.float64]:
        r"""Error bound ``E(t) = alpha exp(-beta t) e0_bound + floor`` (III-B), shape ``(N,)``.

        ``t`` defaults to each row's time since its reset (array ``t`` broadcasts against
        ``e0_bound``). ``floor`` covers float64 round-off (see the class docstring).
        """
        tt = self.t if t is None else np.asarray(t, dtype=np.float64)
        if np.any(tt < 0):
            raise ValueError("E(t) is defined for t >= 0")
        return self.alpha * np.exp(-self.beta * tt) * self.e0_bound + self.floor

    def __repr__(self) -> str:
        return (
            f"LuenbergerObserver(n={self.n}, N={self.num_envs}, h={self.h}, "
            f"alpha={self.alpha:.4g}, beta={self.beta:.4g})"
        )

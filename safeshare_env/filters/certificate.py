r"""The sampled-data safety certificate of the shared-control law: a braking backup, exact ZOH.

The paper's law (5)-(9), (14) is continuous-time. Sampled at ``h = control_dt`` its regions see
only the velocity (a state at rest next to a wall is "safe"), its release ignores the
acceleration, and its barrier term ``S^-1 (z / x)`` is unbounded near a wall: held for one
period it can throw the state out (``docs/math.md#sampled-data-certificate``, *the four ways the law breaks
when sampled*). This module adds what a sampled law needs and the continuous proof does not:
an invariant that is checked on the exact zero-order-hold map of the filter's model, so that
safety at every sample follows by induction, for every configuration, at any speed.

The backup (braking) input
--------------------------
With the exact ZOH ``x+ = A_d x + B_d u`` split into positions and velocities,
``A_d = [[A_pp, A_pv], [A_vp, A_vv]]``, ``B_d = [B_p; B_v]`` (``B_v ≈ h M^-1`` is invertible for
a fully actuated plant), the brake is the input that scales the velocity by ``λ = exp(-k_b h)``
over one period:

.. math::

    u_b(x) = B_v^{-1} (\lambda v - A_{vp} p - A_{vv} v), \qquad v^+ = \lambda v,
    \qquad p^+ = p + B_\lambda v,\quad B_\lambda = A_{pv} + B_p B_v^{-1} (\lambda I - A_{vv}),

because ``A_pp - B_p B_v^{-1} A_vp = I`` exactly (at rest, ``u = G p`` holds the state). Under the
brake the positions run along one straight segment, monotonically, to the stopping point

.. math::

    \pi(x) = p + D v, \qquad D = B_\lambda / (1 - \lambda),

and ``π`` does not change (``π(x+) = π(x)``).

The certificate and its invariance
----------------------------------
A state is *certified* with margin ``δ`` when ``p`` and ``π(x)`` both satisfy every active row
with ``s_j p + t_j <= -δ``. For a convex (local) set the whole braking segment then does
(``max_j s_j p + t_j`` is convex along a segment), so the brake keeps a certified state certified:
**from a certified state there is always an input -- the brake -- whose next state is certified.**
The filter applies the nominal input ``u_nom`` (the operator's ``u_h``, or the backstepping input
(9) of the group in authority) when its next state is certified, and otherwise the point of the
segment ``u_b + θ (u_nom - u_b)`` with the largest ``θ ∈ [0, 1]`` whose next state is (the rows
are affine in ``θ``: a closed form, no solver). By induction every sample keeps ``p`` at least
``δ`` inside ``P_a``. The certified set bounds the speed in every bounded direction of the set
(``|s_j D v| <= diameter``): no sequence of authority changes can pump energy into the state.

Bounded inputs
--------------
With an actuator bound ``|u|_inf <= u_max`` the brake must also be within it, all the way to
the stop. Along the braking segment the state is ``(p + c D v, (1 - c) v)`` with
``c = 1 - λ^k``, so the brake's input ``F x`` is affine in ``c``: it runs from ``F x`` (``c = 0``)
to the hold at the stopping point ``F_p π`` (``c = 1``, ``F_p`` the position block of ``F``: the
force that holds the springs, ``≈ G π``), and ``F_p π`` does not change. The certified set with
a bound adds the ``4n`` linear rows

.. math::

    |W x|_\infty \le u_{max}, \qquad W = \begin{bmatrix} F \\ F_p [I \; D] \end{bmatrix},

so the brake from a certified state is within the bound at every period of the stop and its
next state is certified again: the induction holds with bounded inputs. The filter's input is
a row too (``|u_b + θ (u_nom - u_b)|_inf <= u_max``, affine in ``θ``), so every input it applies
is within the bound. On a set the bound cannot hold everywhere (Box-v0's is unbounded and its
springs grow with ``p``), the certified set is the part it can hold; a configuration whose
certified set has no state at rest is refused with the smallest admissible ``u_max``
(:meth:`BrakingCertificate.hold_bound`), a start outside it with the ``u_max`` it needs.

Off the model
-------------
A state off the certified set (after a disturbance, a sensor error, a model error) gets a
bounded push toward the interior, never a throw: a row the brake itself leaves outside passes
an input that moves it no farther out than the brake does (recovery), every other row keeps its
test (no wall is traded for the opposite one), the barrier is clamped at ``delta``
(:func:`safeshare_env.law.backstepping.backstepping_acceleration`) and the input at ``u_max``.

Output feedback
---------------
With the estimate ``x̂ = x - e`` and the observer's exact error map ``e_{k+1} = Φ e_k``,
``||e_k||_inf <= E_k`` (:mod:`.observer`), the invariant is kept on the *true* state with a budget
for the error: ``s_j p + t_j + κ_j E_k <= -δ`` and the same for ``π``. An input ``u`` is accepted
row by row if either

- (absolute) the estimate's prediction, widened by what the error can hide at the next
  sample, is inside: ``s_j q̂(u) + t_j + (a_j + κ_j q) E_k <= -δ`` with
  ``a_j = ||s_j P A_d||_1`` (``P`` the map to ``p`` or to ``π``) and ``q = exp(-β h)``; or
- (relative) it moves the row no more than the brake does, up to the budget the bound's decay
  frees: ``s_j (q̂(u) - q̂(u_b)) <= (κ_j (1 - q) - g_j) E_k``.

Under the brake the true ``π`` drifts by ``P (A_d - I) e_k`` per period (the brake is computed
from the estimate), so with ``g_j = ||s_j P_π (A_d - I)||_1`` (and the corresponding term for
``p``) and ``κ_j = g_j / (1 - q)`` (times a safety factor) the brake always passes the relative
test, and either test keeps the true invariant: the induction goes through as for state
feedback, as long as the declared error bound holds. With an input bound the rows ``W`` are
kept on the corrected estimate ``x̂ + N e`` (``docs/math.md#bounded-inputs-under-output-feedback``),
so the brake from the estimate stays within ``u_max`` too.

References:
    Jiang and Astolfi, Theorem 1 (the continuous-time claim this makes hold at the samples);
    ``docs/math.md#sampled-data-certificate``, ``docs/math-notes.md`` (notes 4, 9).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["BrakingCertificate"]


@dataclass
class BrakingCertificate:
    r"""The braking backup and the certified set of one plant model, rows and period.

    It builds the matrices of the test and of the projection; the compiled law runs both
    (:func:`safeshare_env.law.certificate.certified_limit`). The batched tests here (:meth:`rows`,
    :meth:`margin`, :meth:`passes`) serve the law's start check and :meth:`classify
    <safeshare_env.filters.shared_control.SharedControlLaw.classify>`.

    Args:
        Ad, Bd: exact ZOH matrices of the filter's model over ``h`` (``(2n, 2n)``, ``(2n, n)``).
        S, T: the unit rows (``(R, n)``, ``(R,)``), as the law keeps them.
        h: the inner period (s).
        brake_rate: ``k_b`` (1/s), ``λ = exp(-k_b h)``.
        delta: the certified margin ``δ`` (a length), ``> 0``.
        u_max: the input bound ``|u|_inf <= u_max`` (``inf``: unbounded).

    Attributes:
        lam, D, F: ``λ``, ``D`` and the brake's gain ``u_b = F x``.
        SD: ``S D`` (rows of ``π`` in velocity).
        W: ``(2n, 2n)``, the bounded-input rows ``[F; F_p [I D]]`` (the brake's input and its hold
            at the stopping point).
        Wr, w0, wtight, wstart: ``(3n, 2n)``, ``(3n,)`` x 3: the certificate's bounded-input rows
            ``|Wr x + w0| <= u_max - wtight`` (:attr:`wlim`); ``wstart`` widens them at the start
            check (a measured start). The brake's are ``W`` (its last ``n`` rows twice, ``w0 = 0``);
            the robust tube's (:mod:`.tube`) bound its backup's inputs along its whole stop.
    """

    Ad: NDArray
    Bd: NDArray
    S: NDArray
    T: NDArray
    h: float
    brake_rate: float
    delta: float
    u_max: float = float("inf")

    def __post_init__(self) -> None:
        n = self.S.shape[1]
        self.n = n
        Ad, Bd = self.Ad, self.Bd
        A_vp, A_vv, A_pv = Ad[n:, :n], Ad[n:, n:], Ad[:n, n:]
        B_p, B_v = Bd[:n], Bd[n:]
        self.lam = float(np.exp(-self.brake_rate * self.h))
        Bv_inv = np.linalg.inv(B_v)
        lamI = self.lam * np.eye(n)
        self.F = Bv_inv @ np.hstack([-A_vp, lamI - A_vv])  # u_b = F x  (n, 2n)
        self.f0 = np.zeros(n)  # the backup's constant (the robust tube's pull, :meth:`set_backup`)
        self.F_brake = self.F  # the brake itself (F is the backup: the robust tube may replace it)
        B_lam = A_pv + B_p @ Bv_inv @ (lamI - A_vv)
        self.D = B_lam / (1.0 - self.lam)
        self.SD = self.S @ self.D  # (R, n)
        # the next state's position and stopping point, affine in u: x+ = Ad x + Bd u
        self._P = np.hstack([np.eye(n), np.zeros((n, n))])  # p = P x
        self._Pi = np.hstack([np.eye(n), self.D])  # π = Π x
        self.Sp_Ad = self.S @ self._P @ Ad  # (R, 2n)
        self.Spi_Ad = self.S @ self._Pi @ Ad
        self.Sp_Bd = self.S @ B_p  # (R, n)
        self.Spi_Bd = self.S @ self._Pi @ Bd
        # the brake's input and its hold at the stopping point (the bounded-input rows)
        self.W = np.vstack([self.F, self.F[:, :n] @ self._Pi])
        self.set_input_rows(np.vstack([self.W, self.W[n:]]), np.zeros(3 * n), np.zeros(3 * n))
        self._ST = np.ascontiguousarray(self.S.T)
        self._SDT = np.ascontiguousarray(self.SD.T)

    # -- rows of a state ----------------------------------------------------------------------
    def rows(self, y: NDArray) -> tuple[NDArray, NDArray]:
        """Row values of ``p`` and of the stopping point ``π`` for states ``y`` ``(..., 2n)``."""
        n = self.n
        xp = y[..., :n] @ self._ST + self.T
        return xp, xp + y[..., n:] @ self._SDT

    def margin(self, y: NDArray, active: NDArray | None = None) -> NDArray:
        """Certificate margin ``-max_j max(s_j p + t_j, s_j π + t_j)`` over the active rows."""
        xp, xpi = self.rows(y)
        worst = np.maximum(xp, xpi)
        if active is not None:
            worst = np.where(active, worst, -np.inf)
        return -worst.max(axis=-1)

    def set_backup(self, F: NDArray, f0: NDArray) -> None:
        """Replace the backup by the affine ``u = F x + f0`` (the robust tube's, :mod:`.tube`)."""
        self.F = np.asarray(F, dtype=np.float64)
        self.f0 = np.asarray(f0, dtype=np.float64)

    def set_input_rows(self, Wr: NDArray, w0: NDArray, wtight: NDArray, wstart: NDArray | None = None,
                       wdev: NDArray | None = None) -> None:
        """Install the bounded-input rows: ``|Wr x + w0| <= u_max - wtight`` on the certified
        set, tested on the filter's prediction with ``wdev`` more (the most the true next state's
        rows can differ from the prediction's: the robust tube's; 0 on the exact model)."""
        self.Wr = np.ascontiguousarray(Wr, dtype=np.float64)
        self.w0 = np.asarray(w0, dtype=np.float64)
        self.wtight = np.asarray(wtight, dtype=np.float64)
        self.wstart = np.zeros_like(self.w0) if wstart is None else np.asarray(wstart, dtype=np.float64)
        self.wdev = np.zeros_like(self.w0) if wdev is None else np.asarray(wdev, dtype=np.float64)

    @property
    def wlim(self) -> NDArray:
        """Each bounded-input row's limit in the test of a predicted state, ``u_max - wtight -
        wdev`` (``inf`` unbounded)."""
        return self.u_max - self.wtight - self.wdev

    def input_need(self, y: NDArray, start: bool = False, w0: NDArray | None = None) -> NDArray:
        """The input bound the backup from ``y`` ``(..., 2n)`` needs: ``max_r |Wr_r y + w0_r| +
        wtight_r`` (its input now and the largest of its stop, with the rows' tightening; plus
        ``wstart`` at a measured ``start``; ``w0`` per state: a non-convex tube's local sets')."""
        need = np.abs(y @ self.Wr.T + (self.w0 if w0 is None else w0)) + self.wtight + (self.wstart if start else 0.0)
        return need.max(axis=-1)

    def passes(self, y: NDArray, active: NDArray | None = None, w0: NDArray | None = None) -> NDArray:
        """Whether the states ``y`` ``(..., 2n)`` are certified (state feedback): the region test
        and the fast paths', where the next samples under a held ``u_h`` are already computed
        (``w0`` per state: a non-convex tube's local sets')."""
        ok = self.margin(y, active) >= self.delta
        return ok & self.inputs_ok(y, w0=w0) if np.isfinite(self.u_max) else ok

    def inputs_ok(self, y: NDArray, scale: float = 1.0, wlim: NDArray | None = None,
                  w0: NDArray | None = None) -> NDArray:
        """Whether the states ``y`` ``(..., 2n)`` satisfy every bounded-input row,
        ``|Wr y + w0| <= wlim scale`` (the kernels' test, in the same order of operations; ``wlim``
        per state overrides :attr:`wlim`: output feedback's limits on its prediction; ``w0`` per
        state: a non-convex tube's local sets')."""
        lim = self.wlim if wlim is None else wlim
        return (np.abs(y @ self.Wr.T + (self.w0 if w0 is None else w0)) <= lim * scale).all(axis=-1)

    def hold_bound(self, S: NDArray, T: NDArray) -> float:
        r"""The smallest ``u_max`` whose certified set has a state at rest in ``{S p + T <= -δ}``:
        ``min_p |F_p p|_inf`` over that set, a linear program (``inf`` if it is empty). Every
        certified state brakes to one at rest, so below this bound the certified set is empty."""
        from scipy.optimize import linprog

        n = self.n
        Fp = self.F_brake[:, :n]  # the brake's hold (F may be a robust backup's)
        # variables (p, s): minimise s subject to -s <= F_p p <= s and S p + T <= -delta
        c = np.zeros(n + 1)
        c[-1] = 1.0
        one = np.ones((n, 1))
        A = np.block([[Fp, -one], [-Fp, -one], [S, np.zeros((len(S), 1))]])
        b = np.concatenate([np.zeros(2 * n), -self.delta - T])
        res = linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * n + [(0.0, None)], method="highs")
        return float(res.fun) if res.status == 0 else float("inf")

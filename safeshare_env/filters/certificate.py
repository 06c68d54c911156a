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
feedback, as long as the declared error bound holds.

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

    Args:
        Ad, Bd: exact ZOH matrices of the filter's model over ``h`` (``(2n, 2n)``, ``(2n, n)``).
        S, T: the unit rows (``(R, n)``, ``(R,)``), as the law keeps them.
        h: the inner period (s).
        brake_rate: ``k_b`` (1/s), ``λ = exp(-k_b h)``.
        delta: the certified margin ``δ`` (a length), ``> 0``.

    Attributes:
        lam, D, F: ``λ``, ``D`` and the brake's gain ``u_b = F x``.
        SD: ``S D`` (rows of ``π`` in velocity).
    """

    Ad: NDArray
    Bd: NDArray
    S: NDArray
    T: NDArray
    h: float
    brake_rate: float
    delta: float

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

    def brake(self, y: NDArray) -> NDArray:
        """The backup input ``u_b`` ``(..., n)`` at states ``y`` ``(..., 2n)``."""
        return y @ self.F.T

    # -- the projection ---------------------------------------------------------------------
    def limit(
        self,
        y: NDArray,
        u_nom: NDArray,
        active: NDArray,
        tighten: tuple[NDArray | float, NDArray | float] = (0.0, 0.0),
        relax: tuple[NDArray | float, NDArray | float] | None = None,
    ) -> tuple[NDArray, NDArray, NDArray]:
        r"""Largest ``θ ∈ [0, 1]`` per env with ``u_b + θ (u_nom - u_b)`` certified at the next sample.

        Args:
            y: ``(N, 2n)`` the (estimated) state.
            u_nom: ``(N, n)`` the nominal input.
            active: ``(N, R)`` the rows that count (the local constraint set).
            tighten: for the rows of ``p`` and of ``π``, ``(N, R)`` arrays or scalars added to
                every predicted row (the absolute test's ``(a_j + κ_j q) E_k``; 0 for state feedback).
            relax: for the rows of ``p`` and of ``π``: the relative test's allowance
                ``(κ_j (1 - q) - g_j) E_k`` (output feedback); None: the absolute test alone.

        Returns:
            ``(theta, u, blocked)``: ``θ`` ``(N,)``, the certified input ``(N, n)`` and ``(N, R)``
            the rows that limit ``θ`` below 1 (the rows "in danger" of the sampled-data law).
        """
        finite = np.isfinite(u_nom).all(-1)
        if finite.all():  # the common case first: u_nom itself certified, with room to spare
            xp, xpi = self.rows(y @ self.Ad.T + u_nom @ self.Bd.T)
            worst = np.maximum(xp + tighten[0], xpi + tighten[1])
            # 1e-6 delta beyond the test below: far more than the two products' rounding apart,
            # so this shortcut never decides differently from the full computation
            if (worst[active] <= -self.delta * (1.0 + 1e-6)).all():
                return np.ones(len(y)), u_nom, np.zeros(active.shape, dtype=bool)
        u_b = self.brake(y)
        du = np.where(finite[:, None], u_nom - u_b, 0.0)  # a non-finite nominal input: the brake
        # aim a hair inside -delta: a state the limit produced then passes every later test by
        # far more than rounding (the fast paths predict the same state by other products)
        lim = -self.delta * (1.0 + 1e-7)
        theta = np.ones(len(y))
        blocked = np.zeros(active.shape, dtype=bool)
        for k, (SA, SB) in enumerate(((self.Sp_Ad, self.Sp_Bd), (self.Spi_Ad, self.Spi_Bd))):
            r_b = y @ SA.T + u_b @ SB.T + self.T + tighten[k]  # rows at theta = 0
            slope = du @ SB.T  # d rows / d theta
            r_1 = r_b + slope
            # each test holds on an interval [0, theta_j] (or nowhere: theta_j = 0); the rows
            # already within -delta at theta = 1 pass as they are (no rounding-level blocks)
            pos = slope > 0.0
            room = np.divide(lim - r_b, slope, out=np.ones_like(slope), where=pos)
            th_abs = np.where(r_1 <= -self.delta, 1.0, np.where(r_b <= lim, np.where(pos, room, 1.0), 0.0))
            if relax is not None:  # relative test: slope * theta <= relax
                rk = np.broadcast_to(relax[k], slope.shape)
                room = np.divide(rk, slope, out=np.ones_like(slope), where=pos)
                th_rel = np.where(rk >= 0.0, np.where(slope <= rk, 1.0, room), 0.0)
                th_abs = np.maximum(th_abs, th_rel)
            th_abs = np.where(active, np.clip(th_abs, 0.0, 1.0), 1.0)
            blocked |= th_abs < 1.0
            theta = np.minimum(theta, th_abs.min(axis=-1))
        theta = np.where(finite, theta, 0.0)
        u = u_b + theta[:, None] * du
        return theta, np.where((theta >= 1.0)[:, None], u_nom, u), blocked | ~finite[:, None]

    def passes(self, y: NDArray, active: NDArray | None = None) -> NDArray:
        """Whether the states ``y`` ``(..., 2n)`` are certified (state feedback): the region test
        and the fast paths', where the next samples under a held ``u_h`` are already computed."""
        return self.margin(y, active) >= self.delta

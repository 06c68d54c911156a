r"""The numpy implementation of the shared-control law: the compiled kernels' test oracle.

The package runs the law only as compiled kernels (:mod:`safeshare_env.law`, one module per
equation). This module keeps the law's earlier numpy implementation, the same equations on
batched arrays, as the reference the tests compare the kernels with ("discrete outcomes
identical, states to rounding", ``tests/test_kernels.py``):

- the math on a leading batch axis: the barrier threshold and the reference (6), the controller
  (9) and its Lyapunov function (13) (:func:`reference_rows`, :func:`backstepping`,
  :func:`lyapunov`), the certificate's projection (:func:`certificate_limit`, the brake
  :func:`brake`) and the observer's update (10) (:func:`observer_update`);
- :class:`NumpySharedControlLaw` and :class:`NumpyOutputFeedbackLaw`: the package's laws (their
  configuration, constants, state stores, resets and info builders) plus the per-period
  ``__call__`` (the switch (14) and the controller). ``compiled = False``: the envs step them in
  Python, one call per inner period (:mod:`safeshare_env.python_step`);
- :func:`make_numpy_filter` and :func:`numpy_filters`: how the tests install them (a law for
  ``env.set_input_law``, or the registry's ``"state"`` and ``"output"`` swapped for the oracle
  while ``gym.make`` / ``gym.make_vec`` build an env).

References:
    J. Jiang and A. Astolfi, "State and Output-Feedback Shared-Control for a Class of Linear
    Constrained Systems", eq. (4)-(15); ``docs/math.md``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from safeshare_env.filters import FILTERS, OutputFeedbackLaw, SharedControlLaw
from safeshare_env.filters.base import class_factory
from safeshare_env.filters.barrier import row_danger, row_safe
from safeshare_env.filters.base import InterventionEvent
from safeshare_env.filters.certificate import BrakingCertificate
from safeshare_env.law.backstepping import X_FLOOR

from .numpy_observer import observer_update

__all__ = [
    "NumpySharedControlLaw",
    "NumpyOutputFeedbackLaw",
    "make_numpy_filter",
    "numpy_filters",
    "barrier_threshold",
    "reference_rows",
    "backstepping",
    "lyapunov",
    "brake",
    "certificate_limit",
    "observer_update",
]


# -- the math on a batch axis (formerly safeshare_env/filters/barrier.py) ----------------------
def barrier_threshold(x: NDArray, b: float) -> NDArray:
    r"""``f_b(x) = 1/(x + b) - 1/b`` of (5); ``+inf`` where ``x <= -b`` (no velocity limit there)."""
    den = x + b
    with np.errstate(divide="ignore"):
        return np.where(den > 0.0, 1.0 / np.where(den > 0.0, den, 1.0) - 1.0 / b, np.inf)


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
    x_floor: float = X_FLOOR,
    recover: bool = False,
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

    ``row_coordinates=True`` (the default here): the velocity error in row coordinates, ``W = S w``,
    ``L = (|z|^2 + |W|^2)/2`` and ``p''_cmd = a* - eta w - S^{-1} (z / x)``, the same guarantee with
    decoupled rows (docs/math.md#row-coordinates); ``False`` is (9) as corrected
    (docs/math.md#controller-9).

    Output feedback (12): the rows are the tightened ``x̂ = S p̂ + T + E c`` whose rate is
    ``x̂' = S v + o`` with a known ``offset`` ``o = -beta E c`` (and ``offset_rate`` ``o'``);
    then ``v* = S^{-1}(z + rho ∘ xdot_r - o)`` and ``a*`` gains ``- S^{-1} o'`` (the shifts of (11)).

    Row values ``x >= -x_floor`` are clamped to ``-x_floor`` (``delta`` with the certificate:
    off the model only; never a NaN); a clamped row's ``z`` is constant in ``x``, so its rate is
    ``-x_r'/x_r``. ``recover`` (the certificate's law): a group with a clamped row drops the
    reference's rates from ``v*`` and ``a*`` and drives each clamped row's rate to its ``z_j`` at
    ``1 / x_floor`` along its own normal (docs/math.md#off-the-model-recovery-without-a-throw).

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
    clamped = ~(x < -x_floor)
    off_model = (np.any(clamped, axis=-1) if recover else np.zeros(np.shape(x)[:-1], bool))[..., None]
    xs = np.minimum(x, -x_floor)
    rho = xs / x_r
    z = np.log(rho)
    xrate = np.where(clamped, 0.0, xd / xs)
    zd = xrate - xr_d / x_r
    target = np.where(off_model, z, z + rho * xr_d)
    acc = np.where(off_model, xrate, zd + rho * zd * xr_d + rho * xr_dd)
    if offset is not None:
        target = target - offset
    v_star = np.einsum("...ij,...j->...i", S_inv, target)
    w = v - v_star
    if offset_rate is not None:
        acc = acc - offset_rate
    a_star = np.einsum("...ij,...j->...i", S_inv, acc)
    recovery = np.where(clamped & off_model, (xd - z) / (x_floor * np.sum(S_g * S_g, axis=-1)), 0.0)
    if row_coordinates:
        a = a_star - eta * w - np.einsum("...ij,...j->...i", S_inv, z / xs)
        W = np.einsum("...ij,...j->...i", S_g, w)
        L = 0.5 * (np.sum(z * z, axis=-1) + np.sum(W * W, axis=-1))
    else:
        a = a_star - eta * w - np.einsum("...ji,...j->...i", S_g, z / xs)
        L = 0.5 * (np.sum(z * z, axis=-1) + np.sum(w * w, axis=-1))
    a = a - np.einsum("...ji,...j->...i", S_g, recovery)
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


# -- the certificate's projection (formerly BrakingCertificate.brake / .limit) ----------------
def brake(cert: BrakingCertificate, y: NDArray, f0: NDArray | None = None) -> NDArray:
    """The backup ``u_b`` at ``y`` (``f0``, like :func:`certificate_limit`'s ``w0``: a non-convex tube's)."""
    return y @ cert.F.T + (cert.f0 if f0 is None else f0)

def certificate_limit(
    cert: BrakingCertificate,
    y: NDArray,
    u_nom: NDArray,
    active: NDArray,
    tighten: tuple[NDArray | float, NDArray | float] = (0.0, 0.0),
    relax: tuple[NDArray | float, NDArray | float] | None = None,
    wlim: NDArray | None = None, f0: NDArray | None = None, w0: NDArray | None = None,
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
    um = cert.u_max
    bounded = bool(np.isfinite(um))
    if finite.all():  # the common case first: u_nom itself certified, with room to spare
        y1 = y @ cert.Ad.T + u_nom @ cert.Bd.T
        xp, xpi = cert.rows(y1)
        worst = np.maximum(xp + tighten[0], xpi + tighten[1])
        # 1e-6 delta beyond the test below: far more than the two products' rounding apart,
        # so this shortcut never decides differently from the full computation
        ok = (worst[active] <= -cert.delta * (1.0 + 1e-6)).all()
        if ok and bounded:
            lim_u = um * (1.0 - 1e-6)
            ok = bool((np.abs(u_nom) <= lim_u).all() and cert.inputs_ok(y1, 1.0 - 1e-6, wlim, w0).all())
        if ok:
            return np.ones(len(y)), u_nom, np.zeros(active.shape, dtype=bool)
    u_b = brake(cert, y, f0)
    du = np.where(finite[:, None], u_nom - u_b, 0.0)  # a non-finite nominal input: the brake
    # aim a hair inside -delta: a state the limit produced then passes every later test by
    # far more than rounding (the fast paths predict the same state by other products)
    lim = -cert.delta * (1.0 + 1e-7)
    theta = np.ones(len(y))
    blocked = np.zeros(active.shape, dtype=bool)
    for k, (SA, SB) in enumerate(((cert.Sp_Ad, cert.Sp_Bd), (cert.Spi_Ad, cert.Spi_Bd))):
        r_b = y @ SA.T + u_b @ SB.T + cert.T + tighten[k]  # rows at theta = 0
        slope = du @ SB.T  # d rows / d theta
        th_abs = row_theta(r_b, slope, -cert.delta, lim)
        if relax is not None:  # relative test: slope * theta <= relax
            rk = np.broadcast_to(relax[k], slope.shape)
            pos = slope > 0.0
            room = np.divide(rk, slope, out=np.ones_like(slope), where=pos)
            th_rel = np.where(rk >= 0.0, np.where(slope <= rk, 1.0, room), 0.0)
            th_abs = np.maximum(th_abs, th_rel)
        th_abs = np.where(active, np.clip(th_abs, 0.0, 1.0), 1.0)
        blocked |= th_abs < 1.0
        theta = np.minimum(theta, th_abs.min(axis=-1))
    if bounded:  # the input itself, and the next state's brake and hold, within u_max
        yb = y @ cert.Ad.T + u_b @ cert.Bd.T
        dy = du @ cert.Bd.T
        a = np.concatenate([yb @ cert.Wr.T + (cert.w0 if w0 is None else w0), u_b], axis=-1)
        b = np.concatenate([dy @ cert.Wr.T, du], axis=-1)
        wl = np.broadcast_to(cert.wlim if wlim is None else wlim, a[..., : len(cert.w0)].shape)
        L = np.concatenate([wl, np.full(a[..., len(cert.w0):].shape, um)], axis=-1)
        hair = -L * 1e-7
        th = np.minimum(row_theta(a - L, b, 0.0, hair), row_theta(-a - L, -b, 0.0, hair))
        nw = len(cert.w0)  # the input itself (the last n rows): a hard bound, no recovery
        th[..., nw:] = np.where((th[..., nw:] >= 1.0) & ~(np.abs(a[..., nw:] + b[..., nw:]) <= L[..., nw:]), 0.0,
                                th[..., nw:])
        theta = np.minimum(theta, np.clip(th, 0.0, 1.0).min(axis=-1))
    theta = np.where(finite, theta, 0.0)
    u = u_b + theta[:, None] * du
    u = np.where((theta >= 1.0)[:, None], u_nom, u)
    if bounded:
        u = np.clip(u, -um, um)
    return theta, u, blocked | ~finite[:, None]


def row_theta(r_b: NDArray, slope: NDArray, ok: float, hair: float) -> NDArray:
    """Each row's largest ``θ ∈ [0, 1]`` with ``r_b + θ slope`` certified (``<= ok``): 1 if it is
    at ``θ = 1``; up to ``hair`` if the brake's ``r_b`` is; else (the brake leaves the row outside)
    1 if the step moves it no farther out than the brake, else 0."""
    pos = slope > 0.0
    room = np.divide(hair - r_b, slope, out=np.ones_like(slope), where=pos)
    inside = np.where(pos, room, 1.0)
    recover = np.where(slope <= 0.0, 1.0, 0.0)
    return np.where(r_b + slope <= ok, 1.0, np.where(r_b <= hair, inside, recover))


# -- the law (formerly SharedControlLaw.__call__ ... and OutputFeedbackLaw.__call__ ...) -------
class NumpySharedControlLaw(SharedControlLaw):
    """:class:`~safeshare_env.filters.SharedControlLaw` with the numpy law: one ``__call__`` per
    inner period (``compiled = False``: the envs' per-inner-period Python path)."""

    compiled = False

    def __call__(
        self,
        t: float,
        y: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> NDArray:
        y = np.asarray(y, dtype=np.float64)
        p, v = self._split(y)
        return self._law(t, p, v, u_h, reference, y_cert=y)

    def _certify(self, idx: NDArray, y: NDArray, u_nom: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """The certificate's limit of ``u_nom`` for the envs ``idx`` (state or estimate ``y``)."""
        tight, relax = self._cert_bounds(idx)
        return certificate_limit(self.cert, y, u_nom, self.active[idx], tight, relax, self._input_limits(idx),
                                 *self._backup_pull(idx))

    def _input_limits(self, idx: NDArray) -> NDArray | None:
        """The bounded-input rows' limits per env (None: the certificate's ``wlim``)."""
        return None

    def _cert_bounds(self, idx: NDArray) -> tuple[tuple[Any, Any], tuple[Any, Any] | None]:
        """Tightening of the absolute test (the robust tube's; output feedback's budget) and
        allowance of the relative one (output feedback)."""
        if self.tube is not None:
            return (self.tube.tp, self.tube.tpi), None
        return (0.0, 0.0), None

    def _law(
        self,
        t: float,
        p: NDArray,
        v: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None,
        x: NDArray | None = None,
        xd: NDArray | None = None,
        y_cert: NDArray | None = None,
    ) -> NDArray:
        """Shared by both feedback modes: ``p, v`` are the state (or its estimate); ``x, xd``
        the row values and rates (default ``S p + T``, ``S v``; tightened for output feedback);
        ``y_cert`` the state the certificate predicts from (the state, or the estimate)."""
        if x is None:
            x = p @ self.S.T + self.T
            xd = v @ self.S.T
        N = self.num_envs
        all_idx = np.arange(N)
        if self._obstacle_rows:
            self._select_faces(self._scores(y_cert) if self._guard else x, all_idx, self.face_hysteresis, y_cert)
        danger = row_danger(x, xd, self.b1) & self.active
        any_danger = np.zeros(N, dtype=bool)
        if self._guard:  # the rows (or the input bound) that u_h, held one period, would break
            theta_h, _, blocked = self._certify(all_idx, y_cert, u_h)
            danger |= blocked & self.active
            any_danger = theta_h < 1.0
        any_danger = any_danger | danger.any(-1)
        auth = self.authority
        op = auth < 0
        ctrl = ~op
        if not any_danger.any() and not ctrl.any():
            return self._pass(u_h)  # every operator in authority, no danger: u_s = u_h exactly
        safe = row_safe(x, xd, self.b2) | ~self.active
        # controller -> operator: state in R_s^i and no danger anywhere (u_h keeps it certified)
        g = np.where(ctrl, auth, 0)
        release = ctrl & ~any_danger & np.take_along_axis(safe, self.groups[g], axis=1).all(-1)
        # operator -> group, or group -> group when a danger arises that i does not cover
        uncovered = (danger & ~self.member[g]).any(-1)
        need = any_danger & (op | uncovered)
        if self._obstacle_rows:  # the group in authority left the local constraint set
            stale = ctrl & ~np.take_along_axis(self.active, self.groups[g], axis=1).all(-1)
            release &= ~stale
            need |= stale
        if self.release == "dwell":
            release &= self._held >= self.dwell_periods
        elif self.release == "predictive" and release.any():
            ri = np.flatnonzero(release)
            release[ri] = self._release_holds(ri, y_cert, u_h, x, xd)
        if need.any():
            idx = np.flatnonzero(need)
            if reference is None:  # free driving: the intent starts from the state at engagement
                eng = idx[auth[idx] < 0]
                self.p_d[eng] = p[eng]
                self.v_d[eng] = v[eng]
            new_g = self._select_group(idx, p, v, x, danger, safe, u_h, reference)
            for i, gi in zip(idx, new_g):
                kind = "engage" if auth[i] < 0 else "switch"
                ti = float(t[i]) if np.ndim(t) else float(t)
                self.log[i].append(InterventionEvent(ti, kind, int(gi), tuple(np.flatnonzero(danger[i]).tolist())))
            self.total_interventions[idx[auth[idx] < 0]] += 1
            self._held[idx[auth[idx] < 0]] = 0
            self._step_engaged[idx[auth[idx] < 0]] = True
            auth[idx] = new_g
        if release.any():
            for i in np.flatnonzero(release):
                ti = float(t[i]) if np.ndim(t) else float(t)
                self.log[i].append(InterventionEvent(ti, "release", -1, ()))
            auth[release] = -1
        ctrl = auth >= 0
        if not ctrl.any():
            return self._pass(u_h)
        u_s = self._pass(u_h).copy()
        ci = np.flatnonzero(ctrl)
        u = self._control(ci, p[ci], v[ci], x[ci], xd[ci], u_h[ci], reference)
        if self._guard:  # the largest step from the brake toward (9) that stays certified
            theta, u, _ = self._certify(ci, y_cert[ci], u)
            self.total_guard_fires[ci] += theta < 1.0
        elif self.u_max is not None:
            u = np.clip(u, -self.u_max, self.u_max)
        u_s[ci] = u
        self._step_intervened[ci] = True
        self.total_controller_inner_steps[ci] += 1
        self._held[ci] += 1
        self.total_emergencies[ci] += ((x[ci] >= 0.0) & self.active[ci]).any(-1)
        if reference is None:  # free-running intent under u_h, exact ZOH of the nominal model
            n = self.n
            xs = np.hstack([self.p_d[ci], self.v_d[ci]]) @ self._Ad.T + u_h[ci] @ self._Bd.T
            # kept in a box around P_a: beyond it (6) is saturated on every near row, and an
            # unstable model's intent would otherwise overflow
            self.p_d[ci] = np.clip(xs[:, :n], self._intent_lo, self._intent_hi)
            self.v_d[ci] = np.clip(xs[:, n:], -self._intent_speed, self._intent_speed)
        return u_s

    def _pass(self, u_h: NDArray) -> NDArray:
        """The operator's input as passed: exactly, with the certificate (it tests the bound);
        clipped at ``u_max`` without it (``guard=False``)."""
        return u_h if self._guard or self.u_max is None else np.clip(u_h, -self.u_max, self.u_max)

    def _release_holds(self, idx: NDArray, y: NDArray, u_h: NDArray, x: NDArray, xd: NDArray) -> NDArray:
        r"""The predictive release test for the envs ``idx`` ``(len(idx),)``: holding ``u_h`` from
        ``y`` (the state, or the estimate), the exact ZOH of the model over the stride ``r h``
        (``r = release_stride``), ``y_{k+1} = A_r y_k + B_r u_h``, gives ``H = release_samples``
        samples ``y_1 .. y_H`` (to ``H r h >= release_horizon``) with no active row in danger (5)
        and each certified (``s p + t`` and ``s π + t`` within ``-delta``, the
        absolute test, with the output filter's tightening). The rows of each sample are shifted
        as the current ones are (``x - (S p_0 + T)``: the output filter's tightened rows)."""
        n, S, T, SD = self.n, self.S, self.T, self.cert.SD
        y0 = y[idx]
        u = u_h[idx]
        act = self.active[idx]
        off = x[idx] - (y0[:, :n] @ S.T + T)
        off_d = xd[idx] - y0[:, n:] @ S.T
        (tp, tpi), _ = self._cert_bounds(idx)
        ok = np.ones(len(idx), dtype=bool)
        yk = y0
        drive = u @ self._Bd_release.T
        for _ in range(self.release_samples):
            yk = yk @ self._Ad_release.T + drive
            xp = yk[:, :n] @ S.T + T
            xv = yk[:, n:] @ S.T
            danger = row_danger(xp + off, xv + off_d, self.b1) & act
            certified = (np.maximum(xp + tp, xp + yk[:, n:] @ SD.T + tpi) <= -self.delta) | ~act
            ok &= ~danger.any(-1) & certified.all(-1)
            if self.u_max is not None:
                ok &= self.cert.inputs_ok(yk, 1.0, self._input_limits(idx), self._backup_pull(idx)[1])
            if not ok.any():
                break
        if self.u_max is not None:
            ok &= np.abs(u).max(-1) <= self.u_max
        return ok

    def _reference_rows(
        self, idx: NDArray, u_h: NDArray, reference: tuple[NDArray, NDArray, NDArray] | None
    ) -> tuple[NDArray, NDArray, NDArray]:
        """(6) on every row for the envs ``idx``; ``u_h`` already restricted to ``idx``."""
        if reference is None:
            pd, vd = self.p_d[idx], self.v_d[idx]
            ad = self.system.acceleration(pd, vd, u_h)
        else:
            pd, vd, ad = (np.asarray(r)[idx] for r in reference)
        m = pd @ self.S.T + self.T
        return reference_rows(m, vd @ self.S.T, ad @ self.S.T, self.eps, self.gamma)

    def _select_group(
        self,
        idx: NDArray,
        p: NDArray,
        v: NDArray,
        x: NDArray,
        danger: NDArray,
        safe: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None,
    ) -> NDArray:
        """Group for the envs ``idx`` whose danger needs a (new) group.

        Eligible groups (all rows in the local constraint set) that contain every row in danger
        (or, if none does, the most of them); among those, the ones that also contain the most
        rows that are not safe, then the most rows within ``b2`` of their wall (the corner the
        state is in); among those, the one of least Lyapunov value ``L`` (13), as in (14). Groups
        with ``cond(S^i) > max_group_condition`` are never chosen: two faces a few degrees apart
        make ``v* = S^-1 (z + ρ∘ẋ_r)`` as large as the condition number (the other faces of
        such a corner keep it covered, and the certificate every row).
        """
        x_r, xr_d, _ = self._reference_rows(idx, u_h[idx], reference)
        G = self.groups
        L = lyapunov(
            self.group_S_inv, x[idx][:, G], v[idx][:, None, :], x_r[:, G], xr_d[:, G],
            self.group_S if self.row_coordinates else None,
        )
        dz = danger[idx]
        unsafe = ~safe[idx]
        near = x[idx] > -self.b2
        base = len(self.S) + 1
        # lexicographic score: rows in danger covered, then other non-safe rows, then near rows
        cover = lambda mask: (mask[:, None, :] & self.member[None]).sum(-1)  # noqa: E731
        score = (cover(dz) * base + cover(unsafe)) * base + cover(near)
        eligible = self.active[idx][:, G].all(-1) & self.group_ok
        score = np.where(eligible, score, -1)
        best = score == score.max(axis=1, keepdims=True)
        L = np.where(best, L, np.inf)
        # ties among infinite L (a row already at the boundary): most coverage, first group
        return np.where(np.isfinite(L).any(1), np.argmin(L, axis=1), np.argmax(best, axis=1))

    def _control(
        self,
        idx: NDArray,
        p: NDArray,
        v: NDArray,
        x: NDArray,
        xd: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None,
    ) -> NDArray:
        """Input of the backstepping controller (9) of each env's group in authority (before
        the certificate)."""
        g = self.authority[idx]
        rows = self.groups[g]  # (k, n)
        x_r, xr_d, xr_dd = self._reference_rows(idx, u_h, reference)
        take = lambda a: np.take_along_axis(a, rows, axis=1)  # noqa: E731
        off = self._row_rate_offset(idx)
        a, _ = backstepping(
            self.group_S[g],
            self.group_S_inv[g],
            take(x),
            take(xd),
            v,
            take(x_r),
            take(xr_d),
            take(xr_dd),
            self.eta,
            None if off is None else take(off[0]),
            None if off is None else take(off[1]),
            self.row_coordinates,
            self.barrier_floor,
            self._guard,
        )
        return self._to_input(idx, p, v, a)

    # -- hooks that output feedback overrides -----------------------------------------------------
    def _row_rate_offset(self, idx: NDArray) -> tuple[NDArray, NDArray] | None:
        """Known part ``o, o'`` of the rows' rate beyond ``S v`` (none for state feedback)."""
        return None

    def _to_input(self, idx: NDArray, p: NDArray, v: NDArray, a: NDArray) -> NDArray:
        """Input that realises the commanded acceleration: ``M a + K p' + G p``."""
        return self.system.input_for(p, v, a)


class NumpyOutputFeedbackLaw(OutputFeedbackLaw, NumpySharedControlLaw):
    """:class:`~safeshare_env.filters.OutputFeedbackLaw` with the numpy law (the observer's
    update, the innovation check, the certificate's bounds, the law on the estimate)."""

    compiled = False

    def _declared_E(self, t: NDArray) -> NDArray:
        """``E(t)`` of the *declared* bound (the certificate's; see the module docstring)."""
        ob = self.observer
        return ob.alpha * np.exp(-ob.beta * t) * self.initial_error_bound + ob.floor

    def _cert_bounds(self, idx: NDArray) -> tuple[tuple[NDArray, NDArray], tuple[NDArray, NDArray] | None]:
        if self.tube is not None:  # a declared robust tube: its tightening, no relative test
            return (self.tube.tp, self.tube.tpi), None
        ob = self.observer
        t = ob.t[idx]
        Ek = self._declared_E(t)[:, None]
        En = self._declared_E(t + self.control_dt)[:, None]
        k = self.kappa
        tight = (self._a_p * Ek + k * En, self._a_pi * Ek + k * En)
        relax = (k * (Ek - En) - self._g_p * Ek, k * (Ek - En) - self._g_pi * Ek)
        return tight, relax

    def _input_limits(self, idx: NDArray) -> NDArray | None:
        """The bounded-input rows' limits on the estimate's prediction: ``wlim - e_0 (b q^{k+1} +
        j q^k)`` (the budget of the corrected estimate and the observer's correction)."""
        if self.u_max is None or self.tube is not None:
            return None
        ob = self.observer
        t = ob.t[idx][:, None]
        qk, qn = np.exp(-ob.beta * t), np.exp(-ob.beta * (t + self.control_dt))
        return self.cert.wlim - self.initial_error_bound * (self._w_budget * qn + self._w_jump * qk)

    def _check_innovation(self, y: NDArray) -> None:
        """The declared bound against the a-priori innovation ``ν = C A_d e_k`` (module docstring)."""
        ob = self.observer
        live = ~self._fresh
        n = self.n
        pred = ob.x_hat @ self._Ad[:n].T + self._u_prev @ self._Bd[:n].T
        nu = np.abs(y - pred).max(axis=-1)
        k = np.minimum(np.rint(ob.t / self.control_dt).astype(np.intp), len(self._nu_gain) - 1)
        gain = self._nu_gain[k]  # |nu_k| <= gain ||e_v(0)||_inf (p̂(0) = y(0): e_p(0) = 0)
        bound = np.minimum(self._CAd_norm * ob.E(), gain * ob.e0_bound + ob.floor)
        bad = live & (nu > bound * (1.0 + 1e-6) + 1e-12)
        if bad.any():
            # ||e_v(0)||_inf >= nu / gain: declare twice that (at least twice the old bound)
            raised = np.maximum(2.0 * ob.e0_bound[bad], 2.0 * nu[bad] / gain[bad])
            ob.e0_bound[bad] = np.minimum(raised, self._e0_cap)  # beyond the set's size it means nothing
            self.total_bound_fallbacks[bad] += 1
            self._step_fallback[bad] = True

    def __call__(
        self,
        t: float,
        y: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> NDArray:
        y = np.asarray(y, dtype=np.float64)
        ob = self.observer
        if not self._fresh.all():  # the new sample y_{k+1} closes the previous period
            self._check_innovation(y)
            keep = self._fresh
            saved_x, saved_y, saved_t = ob.x_hat[keep].copy(), ob._y_prev[keep].copy(), ob.t[keep].copy()
            observer_update(ob, y, self._u_prev)
            ob.x_hat[keep], ob._y_prev[keep], ob.t[keep] = saved_x, saved_y, saved_t
        self._fresh[:] = False
        p_hat, v_hat = ob.p_hat.copy(), ob.v_hat.copy()
        E = ob.E()
        e_p = y - p_hat
        v_c = v_hat + e_p @ ob.L1.T  # p̂' = v̂ + L1 e_p
        # a raised bound: the declared one plus the raised part's position error |(Phi^k)_pv| (e0 - e0_decl)
        # and its rates (differences over h) (docs/math.md#declared-bound-and-innovation)
        raised = ob.e0_bound - self.initial_error_bound
        h, ep = self.control_dt, self._e_pos
        k0 = np.minimum(np.rint(ob.t / h).astype(np.intp), len(ep) - 1)
        k1, k2 = np.minimum(k0 + 1, len(ep) - 1), np.minimum(k0 + 2, len(ep) - 1)
        E_law = np.where(raised != 0.0, self._declared_E(ob.t), E)
        Er = (raised * ep[k0])[:, None] * self.c
        Or = (raised * (ep[k1] - ep[k0]) / h)[:, None] * self.c
        Odr = (raised * ((ep[k2] - ep[k1]) - (ep[k1] - ep[k0])) / (h * h))[:, None] * self.c
        Ec = E_law[:, None] * self.c
        xh = p_hat @ self.S.T + self.T + Ec + Er
        xhd = v_c @ self.S.T - ob.beta * Ec + Or
        self._E, self._e_p, self._xh, self._xhd = E, e_p, xh, xhd  # in place (packed store)
        self._Ec, self._Or, self._Odr = Ec, Or, Odr
        u_s = self._law(t, p_hat, v_c, u_h, reference, xh, xhd, y_cert=ob.x_hat.copy())
        self._u_prev = np.array(u_s, dtype=np.float64, copy=True)
        return u_s

    def _row_rate_offset(self, idx: NDArray) -> tuple[NDArray, NDArray]:
        beta = self.observer.beta
        Ec = self._Ec[idx]
        return -beta * Ec + self._Or[idx], beta * beta * Ec + self._Odr[idx]

    def _to_input(self, idx: NDArray, p: NDArray, v: NDArray, a: NDArray) -> NDArray:
        """``u = M (a - L2 e_p) + K v̂ + G p̂`` so that ``v̂' = a``."""
        ob = self.observer
        v_hat = ob.v_hat[idx]
        return self.system.input_for(p, v_hat, a - self._e_p[idx] @ ob.L2.T)


# -- installing the oracle ------------------------------------------------------------------------
#: the oracle's law per registry name (its keywords: the package class's, read from its signature)
_ORACLES = {"state": NumpySharedControlLaw, "output": NumpyOutputFeedbackLaw}


def _factory(name: str):
    return class_factory(_ORACLES[name], f"the {name!r} filter (numpy oracle)")


def make_numpy_filter(name: str, env: Any, num_envs: int = 1, **kwargs: Any) -> NumpySharedControlLaw:
    """The numpy oracle of the filter ``name`` (``"state"`` or ``"output"``) for ``env`` (a
    :class:`~safeshare_env.SafeShareEnv`), built as :func:`~safeshare_env.filters.make_filter`
    builds the compiled one; install it with ``env.set_input_law``."""
    if name not in _ORACLES:
        raise ValueError(f"no numpy oracle for the filter {name!r}; expected one of {sorted(_ORACLES)}")
    return _factory(name)(env, num_envs, **kwargs)


@contextlib.contextmanager
def numpy_filters() -> Iterator[None]:
    """While open, the registry's ``"state"`` and ``"output"`` build the numpy oracle: an env made
    inside (``gym.make(..., safety_filter="state")``, ``gym.make_vec``, :class:`SafeShareVectorEnv`)
    steps the numpy law through the envs' Python path, exactly as ``filter_kwargs={"backend":
    "numpy"}`` did before the numpy law left the package. The registry is restored on exit."""
    saved = {name: FILTERS[name] for name in _ORACLES}
    try:
        for name in _ORACLES:
            FILTERS[name] = _factory(name)
        yield
    finally:
        FILTERS.update(saved)

r"""The sampled-data certificate: the next sample certified, the largest certified step toward (9), the pass-through test and the predictive release."""

from __future__ import annotations

import math

from numba import njit

from .layout import INF, JIT, JIT_INLINE
from .rows import dot, row_and_rate, row_and_stop, zoh_step

from .regions import row_in_danger

# -- the certificate ----------------------------------------------------------------------------
@njit(**JIT_INLINE)
def brake_within(W, w0, wlim, y, ub, scale, n):
    """The bounded-input rows of the certificate at ``y``: ``|W_r y + w0_r| <= wlim_r scale`` for
    every row (the backup's input now and the bounds of its inputs to the stop,
    :mod:`safeshare_env.filters.certificate`); always true for ``ub = inf``, the unbounded law."""
    if not ub < INF:
        return True
    for r in range(3 * n):  # W: 3n rows of the 2n-state
        if not abs(dot(W, r, y, 0, 2 * n) + w0[r]) <= wlim[r] * scale:
            return False
    return True


@njit(**JIT_INLINE)
def input_within(u, ub, lim_u, n):
    """``|u|_inf <= lim_u`` over the ``n`` inputs (always true for ``ub = inf``)."""
    if not ub < INF:
        return True
    for c in range(n):
        if not abs(u[c]) <= lim_u:
            return False
    return True


@njit(**JIT)
def next_certified(y, u, active, S, T, SD, Ad, Bd, tp, tpi, delta, xn, n, R):
    """The certificate's common case: the next state ``A_d y + B_d u`` (into ``xn``) has every
    active row of ``p`` and of ``π`` within ``-delta (1 + 1e-6)`` (plus the tightening ``tp``,
    ``tpi``): 1e-6 beyond the full test of :func:`certified_limit`, far more than rounding, so this
    shortcut never decides differently from it. With an input bound, :func:`inputs_pass` too."""
    zoh_step(Ad, Bd, y, u, xn, n)
    for j in range(R):
        if not active[j]:
            continue
        xp, xpi = row_and_stop(S, SD, T, j, xn, n)
        if not max(xp + tp[j], xpi + tpi[j]) <= -delta * (1.0 + 1e-6):
            return False
    return True


@njit(**JIT_INLINE)
def inputs_pass(W, w0, wlim, xn, u, ub, n):
    """The bounded-input half of :func:`next_certified`'s test, on the next state ``xn`` it
    computed: ``u`` and the next state's input rows within ``1 - 1e-6`` of their limits (kept
    apart so that the unbounded law's hot path does not pass the rows at all)."""
    return input_within(u, ub, ub * (1.0 - 1e-6), n) and brake_within(W, w0, wlim, xn, ub, 1.0 - 1e-6, n)


@njit(**JIT_INLINE)
def row_theta(r_b, sl, ok, hair):
    """The largest ``θ ∈ [0, 1]`` of one row ``r(θ) = r_b + θ sl`` of the certificate (``r <= ok``
    certified): 1 if ``r(1) <= ok``; up to ``hair`` (a hair inside ``ok``) if the brake's
    ``r_b`` is; and when the brake itself leaves the row outside (a state off the model's
    certified set), 1 if the step moves the row no farther out than the brake does, else 0:
    recovery toward the interior, never away from it."""
    if r_b + sl <= ok:
        return 1.0
    if r_b <= hair:
        return (hair - r_b) / sl if sl > 0.0 else 1.0
    return 1.0 if sl <= 0.0 else 0.0


@njit(**JIT)
def certified_limit(y, u_nom, active, S, T, SD, Ad, Bd, F, f0, SpA, SpiA, SpB, SpiB, W, w0, wlim, ub, delta, tp,
                    tpi, rp, rpi, has_relax, u_out, blocked, wk, n, R):
    r"""Largest ``θ ∈ [0, 1]`` with ``u_b + θ (u_nom - u_b)`` certified at the next sample
    (:mod:`safeshare_env.filters.certificate`, *The certificate and its invariance*); writes the input to ``u_out`` and the rows
    that limit ``θ`` below 1 to ``blocked``; returns ``θ``.

    The next state's rows of ``p`` and of the stopping point ``π = p + D v`` are affine in ``θ``
    (:func:`row_theta`, ``lim = -delta (1 + 1e-7)``); output feedback adds a tightening ``tp, tpi``
    to the absolute test and the relative test ``slope θ <= rp`` (``rpi``). With an input bound
    ``ub``, the input itself and the next state's brake and hold (``W``) are rows too, each side
    ``|.| <= ub``, and the input is saturated at ``ub`` last (a state whose brake exceeds the
    bound: the saturated brake).
    """
    n2 = 2 * n
    finite = True
    for i in range(n):
        if not math.isfinite(u_nom[i]):
            finite = False
    for j in range(R):
        blocked[j] = False
    if (finite and next_certified(y, u_nom, active, S, T, SD, Ad, Bd, tp, tpi, delta, wk[0:n2], n, R)
            and inputs_pass(W, w0, wlim, wk[0:n2], u_nom, ub, n)):
        # the common case first: u_nom certified with room to spare
        for i in range(n):
            u_out[i] = u_nom[i]
        return 1.0
    ubr = wk[n2 : n2 + n]
    du = wk[n2 + n : n2 + 2 * n]
    for i in range(n):
        s = dot(F, i, y, 0, n2) + f0[i]  # the backup u_b = F y + f0 (f0: the robust tube's pull)
        ubr[i] = s
        du[i] = u_nom[i] - s if finite else 0.0
    lim = -delta * (1.0 + 1e-7)
    theta = 1.0
    for k in range(2):
        SA = SpA if k == 0 else SpiA
        SB = SpB if k == 0 else SpiB
        for j in range(R):
            ry = dot(SA, j, y, 0, n2)
            ru = dot(SB, j, ubr, 0, n)
            sl = dot(SB, j, du, 0, n)
            r_b = ((ry + ru) + T[j]) + (tp[j] if k == 0 else tpi[j])
            th = row_theta(r_b, sl, -delta, lim)
            if has_relax:
                rk = rp[j] if k == 0 else rpi[j]
                if rk >= 0.0:
                    if sl <= rk:
                        thr = 1.0
                    else:
                        thr = rk / sl if sl > 0.0 else 1.0
                else:
                    thr = 0.0
                th = max(th, thr)
            if active[j]:
                th = min(max(th, 0.0), 1.0)
            else:
                th = 1.0
            if th < 1.0:
                blocked[j] = True
            theta = min(theta, th)
    if ub < INF:  # the bounded-input rows: the next state's (W, each to its own limit), and the input itself
        yb = wk[n2 + 2 * n : 2 * n2 + 2 * n]
        dy = wk[2 * n2 + 2 * n : 3 * n2 + 2 * n]
        zoh_step(Ad, Bd, y, ubr, yb, n)
        for r in range(n2):
            dy[r] = dot(Bd, r, du, 0, n)
        nw = 3 * n
        for r in range(nw + n):
            if r < nw:
                a = dot(W, r, yb, 0, n2) + w0[r]
                b = dot(W, r, dy, 0, n2)
                L = wlim[r]
            else:
                a = ubr[r - nw]
                b = du[r - nw]
                L = ub
            hair = -L * 1e-7
            th = min(row_theta(a - L, b, 0.0, hair), row_theta(-a - L, -b, 0.0, hair))
            if r >= nw and th >= 1.0 and not abs(a + b) <= L:  # the input itself: a hard bound, no recovery
                th = 0.0
            theta = min(theta, min(max(th, 0.0), 1.0))
    if not finite:
        theta = 0.0
        for j in range(R):
            blocked[j] = True
    for i in range(n):
        u_out[i] = u_nom[i] if theta >= 1.0 else ubr[i] + theta * du[i]
        if ub < INF:
            u_out[i] = min(max(u_out[i], -ub), ub)
    return theta


@njit(**JIT)
def passes_through(auth, n_obs, x, xd, zb, ycert, u_h, S, T, SD, Ad, Bd, tp, tpi, b1, delta, xn, n, R):
    """The law's pass-through decision, its common case only: the operator in authority on a
    convex set, no row in danger (5), and ``u_h``'s next state certified with room to spare (the
    first test of :func:`certified_limit`; with an input bound the caller adds :func:`inputs_pass`).
    True implies :func:`switch_period` returns ``u_s = u_h`` with no change of state; False sends
    the period to :func:`switch_period`, which decides in full."""
    if auth >= 0 or n_obs > 0:
        return False
    for j in range(R):
        if zb[j] and row_in_danger(x[j], xd[j], b1):
            return False
    for c in range(n):
        if not math.isfinite(u_h[c]):
            return False
    return next_certified(ycert, u_h, zb, S, T, SD, Ad, Bd, tp, tpi, delta, xn, n, R)


@njit(**JIT)
def release_holds(y0, u_h, active, x, xd, S, T, SD, Ad, Bd, W, w0, wlim, ub, tp, tpi, b1, delta, H, wk, n, R):
    r"""The predictive release: holding ``u_h`` from ``y0`` (the state, or the estimate), the
    model's exact ZOH over the prediction stride, ``y_{k+1} = A_r y_k + B_r u_h`` (``Ad, Bd`` here),
    gives samples ``y_1 .. y_H`` with no active row in danger (5) -- the rows shifted as the
    current ones ``x, xd`` are -- and each certified (``s p + t + tp`` and ``s π + t + tpi`` within
    ``-delta``, and with an input bound, ``u_h`` and each sample's brake within it)."""
    n2 = 2 * n
    ya = wk[0:n2]
    yb = wk[n2 : 2 * n2]
    drive = wk[2 * n2 : 3 * n2]
    off = wk[3 * n2 : 3 * n2 + R]
    off_d = wk[3 * n2 + R : 3 * n2 + 2 * R]
    for r in range(n2):
        ya[r] = y0[r]
        drive[r] = dot(Bd, r, u_h, 0, n)
    for j in range(R):
        xp, xv = row_and_rate(S, T, j, y0, n)
        off[j] = x[j] - xp
        off_d[j] = xd[j] - xv
    for _ in range(H):
        for r in range(n2):
            yb[r] = dot(Ad, r, ya, 0, n2) + drive[r]
        for r in range(n2):
            ya[r] = yb[r]
        for j in range(R):
            if not active[j]:
                continue
            xp, xv = row_and_rate(S, T, j, ya, n)
            xpi = dot(SD, j, ya, n, n)
            if row_in_danger(xp + off[j], xv + off_d[j], b1):
                return False
            if not max(xp + tp[j], (xp + xpi) + tpi[j]) <= -delta:
                return False
        if not brake_within(W, w0, wlim, ya, ub, 1.0, n):
            return False
    return input_within(u_h, ub, ub, n)

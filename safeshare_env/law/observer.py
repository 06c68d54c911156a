r"""Output feedback: the observer (10) in its exact discretisation, the error bound ``E(t)`` of (11)-(12) and the innovation check."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import (
    D_n_nu, F_Ad, F_Bd, F_CAdp, F_Gu, F_Gy0, F_Gy1, F_L1, F_Phi, F_S, F_T, F_a_p, F_a_pi,
    F_c, F_e_pos, F_g_p, F_g_pi, F_kappa, F_nu_gain, F_par, F_tube_p, F_tube_pi, F_w_budget, F_w_jump, F_wlim, INF, JIT, JIT_INLINE, N_PAR,
    P_ALPHA, P_BETA, P_E0CAP, P_E0DECL, P_FLOOR, P_H, P_TUBE, P_UBOUND,
    ZB_FRESH, ZB_STEP_FALLBACK, ZF_E, ZF_E_P, ZF_U_PREV, ZF_XH, ZF_XHD, ZI_TOTAL_BOUND_FALLBACKS, ZO_E0_BOUND,
    ZO_T, ZO_X_HAT, ZO_Y_PREV, col,
)
from .rows import dot


@njit(**JIT_INLINE)
def period_index(t_ob, h, n_nu):
    """The observer's period at its time ``t_ob`` (``t_ob / h`` rounded), capped at the last of the
    per-period tables' ``n_nu`` entries (the innovation's gain, the raised bound's position error):
    the one index the full kernel and the output stage read them at."""
    return min(int(np.rint(t_ob / h)), n_nu - 1)


# -- output feedback: the observer (10), its bound and the innovation check -------------------------
@njit(**JIT)
def observe_period(CM, CV, CIM, CIV, DIM, SZ, i, y, ZF, ZI, ZB, ZO, p_hat, v_c, e_p, x, xd, off, off_d, tp, tpi, rp, rpi, wl,
                   wk):
    r"""Close the previous period with the sample ``y`` (the innovation check, then
    ``x̂+ = Φ x̂ + W B_d u + W J_0 y_k + W J_1 y_{k+1}``), then the law's inputs: the estimate,
    ``p̂' = v̂ + L_1 e_p``, the rows tightened by ``E c`` (11), their offsets, and the
    certificate's budget (:mod:`.output_feedback`), and with an input bound the limits ``wl`` of
    the bounded-input rows on the estimate's prediction
    (:meth:`~safeshare_env.filters.output_feedback.OutputFeedbackLaw._setup_input_budget`).
    ``SZ = (n, R, n_obs)`` (:func:`.step.step_sized`)."""
    n = SZ[0]
    R = SZ[1]
    n_obs = SZ[2]
    n2 = 2 * n
    par = CV[F_par, :N_PAR]
    h = par[P_H]
    alpha, beta, floor = par[P_ALPHA], par[P_BETA], par[P_FLOOR]
    zf_u = col(ZF_U_PREV, n, R, n_obs)
    zf_E = col(ZF_E, n, R, n_obs)
    zf_ep = col(ZF_E_P, n, R, n_obs)
    zf_xh = col(ZF_XH, n, R, n_obs)
    zf_xhd = col(ZF_XHD, n, R, n_obs)
    zb_fresh = col(ZB_FRESH, n, R, n_obs)
    zb_fb = col(ZB_STEP_FALLBACK, n, R, n_obs)
    zi_fb = col(ZI_TOTAL_BOUND_FALLBACKS, n, R, n_obs)
    o_x = col(ZO_X_HAT, n, R, n_obs)
    o_y = col(ZO_Y_PREV, n, R, n_obs)
    o_t = col(ZO_T, n, R, n_obs)
    o_e0 = col(ZO_E0_BOUND, n, R, n_obs)
    if not ZB[i, zb_fresh]:  # not fresh: the sample y closes the previous period
        Ad = CM[F_Ad, : 2 * n, : 2 * n]
        Bd = CM[F_Bd, : 2 * n, :n]
        nu = 0.0
        for r in range(n):
            nu = max(nu, abs(y[r] - (dot(Ad, r, ZO[i], o_x, n2) + dot(Bd, r, ZF[i], zf_u, n))))
        nu_gain = CV[F_nu_gain, :DIM[D_n_nu]]
        k = period_index(ZO[i, o_t], h, DIM[D_n_nu])
        gain = nu_gain[k]
        e0 = ZO[i, o_e0]
        E = alpha * math.exp(-beta * ZO[i, o_t]) * e0 + floor
        bound = min(CV[F_CAdp, :1][0] * E, gain * e0 + floor)
        if nu > bound * (1.0 + 1e-6) + 1e-12:
            raised = max(2.0 * e0, 2.0 * nu / gain)
            ZO[i, o_e0] = min(raised, par[P_E0CAP])
            ZI[i, zi_fb] += 1
            ZB[i, zb_fb] = True
        Phi = CM[F_Phi, : 2 * n, : 2 * n]
        Gu = CM[F_Gu, : 2 * n, :n]
        Gy0 = CM[F_Gy0, : 2 * n, :n]
        Gy1 = CM[F_Gy1, : 2 * n, :n]
        xn = wk[0:n2]
        for r in range(n2):
            xn[r] = ((dot(Phi, r, ZO[i], o_x, n2) + dot(Gu, r, ZF[i], zf_u, n)) + dot(Gy0, r, ZO[i], o_y, n)) + dot(
                Gy1, r, y, 0, n)
        for r in range(n2):
            ZO[i, o_x + r] = xn[r]
        for c in range(n):
            ZO[i, o_y + c] = y[c]
        ZO[i, o_t] += h
    ZB[i, zb_fresh] = False
    S = CM[F_S, :R, :n]
    T = CV[F_T, :R]
    cc = CV[F_c, :R]
    L1 = CM[F_L1, :n, :n]
    t_ob = ZO[i, o_t]
    qk = math.exp(-beta * t_ob)  # the bound's decay now: E below, its declared part and the budget's E_k
    E = alpha * qk * ZO[i, o_e0] + floor
    for c in range(n):
        p_hat[c] = ZO[i, o_x + c]
        e_p[c] = y[c] - ZO[i, o_x + c]
    for r in range(n):
        v_c[r] = ZO[i, o_x + n + r] + dot(L1, r, e_p, 0, n)
    ZF[i, zf_E] = E  # the bound the filter reports (info["error_bound"]), raised or not
    # a raised bound (the fallback) tightens the rows by the declared bound plus the raised part's
    # position error, |e_p,k| <= |(Phi^k)_pv| (e0 - e0_decl), with its rates (differences over h):
    # the start error the fallback infers, read through the same model (docs/math.md#declared-bound-and-innovation)
    raised = ZO[i, o_e0] - par[P_E0DECL]
    Er = Or = Odr = 0.0
    if raised != 0.0:
        E = alpha * qk * par[P_E0DECL] + floor
        n_nu = DIM[D_n_nu]
        ep = CV[F_e_pos, :n_nu]
        k0 = period_index(ZO[i, o_t], h, n_nu)
        k1 = min(k0 + 1, n_nu - 1)
        k2 = min(k0 + 2, n_nu - 1)
        Er = raised * ep[k0]
        Or = raised * (ep[k1] - ep[k0]) / h
        Odr = raised * ((ep[k2] - ep[k1]) - (ep[k1] - ep[k0])) / (h * h)
    for j in range(R):
        Ec = E * cc[j]
        x[j] = (dot(S, j, p_hat, 0, n) + T[j]) + Ec
        xd[j] = dot(S, j, v_c, 0, n) - beta * Ec
        off[j] = -beta * Ec
        off_d[j] = beta * beta * Ec
        if raised != 0.0:
            x[j] += Er * cc[j]
            xd[j] += Or * cc[j]
            off[j] += Or * cc[j]
            off_d[j] += Odr * cc[j]
        ZF[i, zf_xh + j] = x[j]
        ZF[i, zf_xhd + j] = xd[j]
    # the certificate's budget on the declared bound
    e0d = par[P_E0DECL]
    qn = math.exp(-beta * (t_ob + h))
    Ek = alpha * qk * e0d + floor
    En = alpha * qn * e0d + floor
    wlim = CV[F_wlim, : 3 * n]
    if par[P_UBOUND] < INF and par[P_TUBE] == 0.0:  # the next W z within u_max less its budget
        w_b = CV[F_w_budget, : 3 * n]
        w_j = CV[F_w_jump, : 3 * n]
        for r in range(3 * n):
            wl[r] = wlim[r] - e0d * (w_b[r] * qn + w_j[r] * qk)
    else:
        for r in range(3 * n):
            wl[r] = wlim[r]
    a_p = CV[F_a_p, :R]
    a_pi = CV[F_a_pi, :R]
    g_p = CV[F_g_p, :R]
    g_pi = CV[F_g_pi, :R]
    kap = CV[F_kappa, :R]
    if par[P_TUBE] != 0.0:  # a declared robust tube: its constant tightening, no relative test
        for j in range(R):
            tp[j] = CV[F_tube_p, j]
            tpi[j] = CV[F_tube_pi, j]
            rp[j] = rpi[j] = -1.0
        return
    for j in range(R):
        tp[j] = a_p[j] * Ek + kap[j] * En
        tpi[j] = a_pi[j] * Ek + kap[j] * En
        rp[j] = kap[j] * (Ek - En) - g_p[j] * Ek
        rpi[j] = kap[j] * (Ek - En) - g_pi[j] * Ek

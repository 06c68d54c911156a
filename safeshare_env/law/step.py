r"""``K`` inner periods of a batch of envs: measurement, law, actuator, exact ZOH plant, margin, violations."""

from __future__ import annotations

import numpy as np
from numba import njit

from .layout import (
    D_R, D_guard, D_mode, D_n, D_n_obs, D_n_oface, D_n_outer, D_n_sobs, F_Ad, F_Ap, F_Bd, F_Bp, F_Oa, F_Oc, F_S, F_SD,
    F_So, F_T, F_To, F_W, F_par, F_tube_p, F_tube_pi, F_w0, F_wlim, INF, IO_ALL_UH, IO_D, IO_LAW_STATE, IO_MARGIN,
    IO_MIN_INNER, IO_N_EVENTS, IO_REGION, IO_T, IO_U_H, IO_U_SUM, IO_VIOL, I_ob_owner, JIT, MODE_NONE, MODE_OUTPUT,
    MODE_STATE, NF, N_PAR, P_B1, P_B2, P_DELTA, P_H, P_SAME_MODEL, P_UBOUND, P_UMAX, ZB_ACTIVE, ZB_STEP_ENGAGED,
    ZB_STEP_FALLBACK, ZB_STEP_INTERVENED, ZF_U_PREV, ZF_XH, ZF_XHD, ZI_AUTHORITY, ZI_TOTAL_INTERVENED_STEPS, ZO_X_HAT,
    col, report_estimate, report_info,
)
from .._jit import scalar_compiles
from .rows import dot

from .certificate import inputs_pass, passes_through
from .observer import observe_period
from .regions import region_code, row_in_danger, row_safe
from .switch import end_region_state, switch_period

# -- the set's margin ----------------------------------------------------------------------------
@njit(**JIT)
def set_margin(So, To, Oa, Oc, ob_owner, n_sobs, p, n):
    """``min_j -(s_j p + t_j)`` over the outer rows and, per obstacle, ``max_k (a_k p + c_k)``."""
    m_o = So.shape[0]
    m_f = Oa.shape[0]
    worst = -INF
    for j in range(m_o):
        worst = max(worst, dot(So, j, p, 0, n) + To[j])
    mg = -worst
    if n_sobs > 0:
        for k in range(n_sobs):
            out = -INF
            for j in range(m_f):
                if ob_owner[j] != k:
                    continue
                out = max(out, dot(Oa, j, p, 0, n) + Oc[j])
            mg = min(mg, out)
    return mg


# -- K inner periods of a batch of envs --------------------------------------------------------------
@njit(**JIT)
def step_envs(CM, CV, CIM, CIV, DIM, ZF, ZI, ZB, ZO, X, IO, AUX, EV, W, WB, WI, envs, K, has_noise, has_ref):
    """:func:`step_sized` with the problem's sizes read from ``DIM`` at run time: one compiled
    kernel for every size (the kernel of the sizes :func:`sized_step_envs` does not cover)."""
    step_sized(CM, CV, CIM, CIV, DIM, ZF, ZI, ZB, ZO, X, IO, AUX, EV, W, WB, WI, envs, K, has_noise, has_ref,
               (DIM[D_n], DIM[D_R], DIM[D_n_obs]))


scalar_compiles(step_envs)


#: :func:`sized_step_envs`'s kernels, by sizes ``(n, R, n_obs)``
_SIZED: dict[tuple[int, int, int], object] = {}


def sized_step_envs(n: int, R: int, n_obs: int):
    """:func:`step_envs` for one problem size: the same arguments, with ``n``, ``R`` and ``n_obs``
    compile-time constants of :func:`step_sized` and of every law function it calls (numba types
    them as literals, so each loop over the state, the inputs or the rows has a fixed trip count:
    unrolled, with no run-time strides or vector remainders). Compiled once per machine and size
    (numba's cache keys a closure by its constants); the same source as the generic kernel, so
    the same operations in the same order, and the same bits (tests/test_kernels.py)."""
    key = (int(n), int(R), int(n_obs))
    kernel = _SIZED.get(key)
    if kernel is None:
        n_c, R_c, obs_c = key

        @njit(**JIT)
        def step_envs_sized(CM, CV, CIM, CIV, DIM, ZF, ZI, ZB, ZO, X, IO, AUX, EV, W, WB, WI, envs, K, has_noise,
                            has_ref):
            step_sized(CM, CV, CIM, CIV, DIM, ZF, ZI, ZB, ZO, X, IO, AUX, EV, W, WB, WI, envs, K, has_noise, has_ref,
                       (n_c, R_c, obs_c))

        kernel = _SIZED[key] = step_envs_sized
    return kernel


@njit(**JIT)
def step_sized(CM, CV, CIM, CIV, DIM, ZF, ZI, ZB, ZO, X, IO, AUX, EV, W, WB, WI, envs, K, has_noise, has_ref, SZ):
    r"""``K`` inner periods of the envs ``envs``: at each, the measurement (plus the sensor noise
    ``AUX[:, k, :dy]``), the law (none, state or output feedback), the actuator
    (``|u|_inf <= u_max``), the exact ZOH plant ``x+ = A_p x + B_p (u + d)``, the set's margin and
    the violation count; then the end-of-step region. ``IO`` holds the inputs (``u_h, d, t``)
    and receives the outputs (:func:`io_layout`), ``EV`` the events (``t, kind, group, rows``).
    ``SZ = (n, R, n_obs)``: the problem's sizes, passed to every law function (run-time values
    from :func:`step_envs`, literals from :func:`sized_step_envs`).
    """
    n = SZ[0]
    R = SZ[1]
    n_obs = SZ[2]
    mode = DIM[D_mode]
    n2 = 2 * n
    par = CV[F_par, :N_PAR]
    Ap = CM[F_Ap, :n2, :n2]
    Bp = CM[F_Bp, :n2, :n]
    h = par[P_H]
    u_max = par[P_UMAX]
    output = mode == MODE_OUTPUT
    dy = n if output else n2
    # IO columns
    c_uh, c_d, c_t = col(IO_U_H, n, R, n_obs), col(IO_D, n, R, n_obs), col(IO_T, n, R, n_obs)
    c_us, c_vi, c_mi = col(IO_U_SUM, n, R, n_obs), col(IO_VIOL, n, R, n_obs), col(IO_MIN_INNER, n, R, n_obs)
    c_au, c_ls, c_rg = col(IO_ALL_UH, n, R, n_obs), col(IO_LAW_STATE, n, R, n_obs), col(IO_REGION, n, R, n_obs)
    c_ne, c_mg = col(IO_N_EVENTS, n, R, n_obs), col(IO_MARGIN, n, R, n_obs)
    z_auth, z_act = col(ZI_AUTHORITY, n, R, n_obs), col(ZB_ACTIVE, n, R, n_obs)
    z_iv, z_en, z_fb = col(ZB_STEP_INTERVENED, n, R, n_obs), col(ZB_STEP_ENGAGED, n, R, n_obs), col(ZB_STEP_FALLBACK, n, R, n_obs)
    z_ivs, z_u = col(ZI_TOTAL_INTERVENED_STEPS, n, R, n_obs), col(ZF_U_PREV, n, R, n_obs)
    z_xh, z_xhd, o_x = col(ZF_XH, n, R, n_obs), col(ZF_XHD, n, R, n_obs), col(ZO_X_HAT, n, R, n_obs)
    # scratch, cut from the caller's workspace (no allocation: the kernels run without the
    # reference-counted runtime, see :data:`JIT`)
    o = 0
    y, o = W[o : o + n2], o + n2
    u, o = W[o : o + n], o + n
    ua, o = W[o : o + n], o + n
    xn, o = W[o : o + n2], o + n2
    x, o = W[o : o + R], o + R
    xd, o = W[o : o + R], o + R
    p_hat, o = W[o : o + n], o + n
    v_c, o = W[o : o + n], o + n
    e_p, o = W[o : o + n], o + n
    off, o = W[o : o + R], o + R
    off_d, o = W[o : o + R], o + R
    tp, o = W[o : o + R], o + R
    tpi, o = W[o : o + R], o + R
    rp, o = W[o : o + R], o + R
    rpi, o = W[o : o + R], o + R
    pd_ref, o = W[o : o + n], o + n
    vd_ref, o = W[o : o + n], o + n
    ad_ref, o = W[o : o + n], o + n
    ycert, o = W[o : o + n2], o + n2
    v_hat, o = W[o : o + n], o + n
    wl, o = W[o : o + 3 * n], o + 3 * n
    wk = W[o:]
    for j in range(R):
        off[j] = off_d[j] = tp[j] = tpi[j] = rp[j] = rpi[j] = 0.0
    if mode == MODE_STATE:  # the robust tube's tightening (0 on the exact model); output: per period
        for j in range(R):
            tp[j] = CV[F_tube_p, j]
            tpi[j] = CV[F_tube_pi, j]
    wb = WB
    wi = WI
    S = CM[F_S, :R, :n]
    T = CV[F_T, :R]
    SD = CM[F_SD, :R, :n]
    Ad = CM[F_Ad, :n2, :n2]
    Bd = CM[F_Bd, :n2, :n]
    b1, delta = par[P_B1], par[P_DELTA]
    W = CM[F_W, : 3 * n, :n2]
    w0 = CV[F_w0, : 3 * n]
    ub = par[P_UBOUND]
    wlim = CV[F_wlim, : 3 * n]
    for r in range(3 * n):  # the bounded-input rows' limits (output feedback: per period)
        wl[r] = wlim[r]
    # the pass-through fast path (:func:`passes_through`) on convex sets with the certificate; otherwise
    # the law decides every period
    fast_obs = n_obs if DIM[D_guard] != 0 else 1
    # the plant is the law's model (no mismatch): a passed period's next state is the certificate's
    # prediction ``A_d x + B_d u_h`` (the same products in the same order), when nothing else acts
    same_model = par[P_SAME_MODEL] != 0.0 and not has_noise and not u_max < INF
    So, To, Oa, Oc, ob_owner = CM[F_So, :DIM[D_n_outer], :DIM[D_n]], CV[F_To, :DIM[D_n_outer]], CM[F_Oa, :DIM[D_n_oface], :DIM[D_n]], CV[F_Oc, :DIM[D_n_oface]], CIV[I_ob_owner - NF, :DIM[D_n_oface]]
    n_sobs = DIM[D_n_sobs]
    for ii in range(envs.shape[0]):
        i = envs[ii]
        t = IO[i, c_t]
        viol = 0
        min_inner = INF
        all_uh = True
        # np.int64, and ``output`` below a run-time bool: a literal argument (0, True, False) would
        # make numba compile _law once per literal, four copies in all (about 20 s of a cold start)
        ne = np.int64(0)
        for c in range(n):
            IO[i, c_us + c] = 0.0
        if mode != MODE_NONE:  # the step's flags: intervened, engaged, bound fallback
            ZB[i, z_iv] = ZB[i, z_en] = ZB[i, z_fb] = False
        for k in range(K):
            predicted = False  # xn holds the next state (a passed period on the law's model)
            # what the law may read (plus the sensor noise)
            for c in range(dy):
                y[c] = X[i, c] + (AUX[i, k, c] if has_noise else 0.0)
            if has_ref:
                for c in range(n):
                    pd_ref[c] = AUX[i, k, dy + c]
                    vd_ref[c] = AUX[i, k, dy + n + c]
                    ad_ref[c] = AUX[i, k, dy + 2 * n + c]
            if mode == MODE_NONE:
                for c in range(n):
                    u[c] = IO[i, c_uh + c]
            elif mode == MODE_STATE:
                for j in range(R):
                    s0 = 0.0
                    s1 = 0.0
                    for c in range(n):  # the row and its rate in one pass (row_and_rate's sums)
                        s0 += S[j, c] * y[c]
                        s1 += S[j, c] * y[n + c]
                    x[j] = s0 + T[j]
                    xd[j] = s1
                if passes_through(ZI[i, z_auth], fast_obs, x, xd, ZB[i, z_act : z_act + R], y, IO[i, c_uh : c_uh + n], S, T, SD, Ad, Bd, tp, tpi,
                           b1, delta, xn, n, R) and (not ub < INF or inputs_pass(W, w0, wl, xn, IO[i, c_uh : c_uh + n], ub, n)):
                    for c in range(n):
                        u[c] = IO[i, c_uh + c]
                    if same_model:
                        predicted = True
                        for c in range(n):
                            predicted = predicted and IO[i, c_d + c] == 0.0
                else:
                    ne = switch_period(CM, CV, CIM, CIV, DIM, SZ, i, t, y[:n], y[n:], x, xd, IO[i, c_uh : c_uh + n], pd_ref,
                              vd_ref, ad_ref, has_ref, y, tp, tpi, rp, rpi, wl, output, off, off_d, v_hat, e_p, ZF, ZI, ZB,
                              EV, ne, u, wk, wb, wi)
            else:
                observe_period(CM, CV, CIM, CIV, DIM, SZ, i, y[:n], ZF, ZI, ZB, ZO, p_hat, v_c, e_p, x, xd, off, off_d, tp, tpi, rp,
                               rpi, wl, wk)
                for c in range(n2):
                    ycert[c] = ZO[i, o_x + c]
                for c in range(n):
                    v_hat[c] = ZO[i, o_x + n + c]
                if passes_through(ZI[i, z_auth], fast_obs, x, xd, ZB[i, z_act : z_act + R], ycert, IO[i, c_uh : c_uh + n], S, T, SD, Ad, Bd, tp, tpi,
                           b1, delta, xn, n, R) and (not ub < INF or inputs_pass(W, w0, wl, xn, IO[i, c_uh : c_uh + n], ub, n)):
                    for c in range(n):
                        u[c] = IO[i, c_uh + c]
                else:
                    ne = switch_period(CM, CV, CIM, CIV, DIM, SZ, i, t, p_hat, v_c, x, xd, IO[i, c_uh : c_uh + n], pd_ref,
                              vd_ref, ad_ref, has_ref, ycert, tp, tpi, rp, rpi, wl, output, off, off_d, v_hat, e_p, ZF, ZI,
                              ZB, EV, ne, u, wk, wb, wi)
                for c in range(n):
                    ZF[i, z_u + c] = u[c]  # u_prev: what the observer integrates next period
            # the actuator, then the plant's exact ZOH
            for c in range(n):
                if u[c] != IO[i, c_uh + c]:
                    all_uh = False
                ua[c] = min(max(u[c], -u_max), u_max) if u_max < INF else u[c]
            if k == K - 1:
                for r in range(n2):
                    IO[i, c_ls + r] = X[i, r]
            if not predicted:
                # x+ = A_p x + B_p (u + d), summed as rows.zoh_step sums it, reading the state and
                # the disturbance in place (through a row view and a copied input the compiled
                # loop was slower on this, the hottest path; docs/kernels.md)
                for r in range(n2):
                    s = 0.0
                    for c in range(n2):
                        s += Ap[r, c] * X[i, c]
                    su = 0.0
                    for c in range(n):
                        su += Bp[r, c] * (ua[c] + IO[i, c_d + c])
                    xn[r] = s + su
            for r in range(n2):
                X[i, r] = xn[r]
            t += h
            for c in range(n):
                IO[i, c_us + c] += ua[c]
            mg = set_margin(So, To, Oa, Oc, ob_owner, n_sobs, xn, n)
            if mg < 0.0:
                viol += 1
            min_inner = min(min_inner, mg)
        IO[i, c_t] = t
        IO[i, c_vi] = viol
        IO[i, c_mi] = min_inner
        IO[i, c_au] = 1.0 if all_uh else 0.0
        IO[i, c_ne] = ne
        if mode != MODE_NONE:
            if ZB[i, z_iv]:
                ZI[i, z_ivs] += 1
            report_info(IO, i, ZI, ZB, n, R, n_obs)
        IO[i, c_mg] = set_margin(So, To, Oa, Oc, ob_owner, n_sobs, X[i], n)
        # the region at the step's end (0 safe, 1 hysteresis, 2 danger)
        if mode == MODE_STATE:
            for c in range(n2):
                y[c] = X[i, c] + (AUX[i, K, c] if has_noise else 0.0)
            IO[i, c_rg] = end_region_state(CM, CV, CIM, CIV, DIM, SZ, i, y, ZI, ZB, wk)
        elif mode == MODE_OUTPUT:
            active = ZB[i, z_act : z_act + R]
            danger = False
            safe = True
            for j in range(R):
                xh = ZF[i, z_xh + j]
                xhd = ZF[i, z_xhd + j]
                danger = danger or (row_in_danger(xh, xhd, par[P_B1]) and active[j])
                safe = safe and (row_safe(xh, xhd, par[P_B2]) or not active[j])
            IO[i, c_rg] = region_code(danger, safe)
            report_estimate(IO, i, ZO, ZF, ZB, ZI, n, R, n_obs)
        else:
            IO[i, c_rg] = 0.0

r"""The hysteresis switch (14): one inner period of the law for one env, the faces of the obstacles (Remark 1), the region at a step's end."""

from __future__ import annotations

from numba import njit

from .layout import (
    D_G, D_guard, D_n_combo, D_rowc, F_Ad, F_Ar, F_Bd, F_Br, F_F, F_Gm, F_Km, F_L2, F_M, F_S, F_SD,
    F_SpA, F_SpB, F_SpiA, F_SpiB, F_T, F_W, F_f0, F_f0s, F_gS, F_gSi, F_ihi, F_ilo, F_par, F_tube_sp, F_tube_spi,
    F_w0, F_w0s, F_wlim, INF, I_combo_w, I_group_ok, I_groups, I_member, I_owner, JIT, NF, N_PAR, P_B1, P_B2, P_DELTA,
    P_DWELL, P_ETA, P_HYST, P_ISPD, P_RELEASE, P_RSAMPLES, P_UBOUND, P_XFLOOR, REL_DWELL, REL_PREDICTIVE, ZB_ACTIVE,
    ZB_STEP_ENGAGED, ZB_STEP_INTERVENED, ZF_P_D, ZF_V_D, ZI_AUTHORITY, ZI_FACE, ZI_HELD,
    ZI_TOTAL_CONTROLLER_INNER_STEPS, ZI_TOTAL_EMERGENCIES, ZI_TOTAL_GUARD_FIRES, ZI_TOTAL_INTERVENTIONS, JIT_INLINE, col,
)
from .rows import dot, row_and_rate, row_and_stop

from .backstepping import backstepping_acceleration, select_group
from .certificate import brake_within, certified_limit, release_holds
from .reference import reference_on_rows
from .regions import region_code, row_in_danger, row_safe

@njit(**JIT_INLINE)
def face_constants(CM, CV, DIM, SZ):
    """What a face choice and a region read of the constants: ``(n, R, n_obs, guard, S, T, SD, par)``
    (views; inlined, so the tuple costs nothing); ``SZ = (n, R, n_obs)`` (:func:`.step.step_sized`)."""
    n, R = SZ[0], SZ[1]
    return (n, R, SZ[2], DIM[D_guard] != 0, CM[F_S, :R, :n], CV[F_T, :R], CM[F_SD, :R, :n],
            CV[F_par, :N_PAR])


@njit(**JIT)
def select_faces(score, owner, face, active, n_obs, hyst, entry, lim):
    """Remark 1 (docs/math.md#obstacles): per obstacle keep the face of least ``score``; another face takes over
    only when it beats the current one by ``hyst`` and, with a robust tube (``lim < inf``), only when the state
    is admitted to its local set, ``entry <= lim`` (docs/math.md#robust-tube, *Non-convex sets*: the measured
    state, widened by the noise, in the new face's certified set). ``lim = inf``: ``entry`` is not read."""
    R = score.shape[0]
    tube = lim < INF
    for k in range(n_obs):
        cur = face[k]
        best = -1
        for j in range(R):
            if owner[j] == k and (best < 0 or score[j] < score[best]) and (not tube or j == cur or entry[j] <= lim):
                best = j
        if hyst > 0.0 and not score[best] < score[cur] - hyst:
            best = cur
        face[k] = best
        for j in range(R):
            if owner[j] == k:
                active[j] = j == best


@njit(**JIT)
def choose_faces(CM, CV, CIM, CIV, DIM, SZ, i, y, x, ZI, ZB, score, entry):
    """The faces of env ``i`` at the state (or estimate) ``y`` (rows ``x``: the score without the
    certificate), by :func:`select_faces`; returns the local set's number (the robust tube's
    combination of faces, ``-1`` without a non-convex tube). The one face choice of the kernels:
    :func:`switch_period` and :func:`end_region_state` call it."""
    n, R, n_obs, guard, S, T, SD, par = face_constants(CM, CV, DIM, SZ)
    owner = CIV[I_owner - NF, :R]
    c_face = col(ZI_FACE, n, R, n_obs)
    c_act = col(ZB_ACTIVE, n, R, n_obs)
    tube = DIM[D_n_combo] > 0
    stp = CV[F_tube_sp, :R]
    stpi = CV[F_tube_spi, :R]
    for j in range(R):
        if guard:
            xp, xpi = row_and_stop(S, SD, T, j, y, n)
            score[j] = max(xp, xpi)
            if tube:
                entry[j] = max(xp + stp[j], xpi + stpi[j])
        else:
            score[j] = x[j]
    face = ZI[i, c_face : c_face + n_obs]
    select_faces(score, owner, face, ZB[i, c_act : c_act + R], n_obs, par[P_HYST], entry,
                 -par[P_DELTA] if tube else INF)
    if not tube:
        return -1
    combo_w = CIV[I_combo_w - NF, :R]
    combo = 0
    for k in range(n_obs):
        combo += combo_w[face[k]]
    return combo


# -- the switching law (14) ---------------------------------------------------------------------
@njit(**JIT)
def switch_period(CM, CV, CIM, CIV, DIM, SZ, i, t, p, v, x, xd, u_h, pd_ref, vd_ref, ad_ref, has_ref, ycert, tp, tpi, rp, rpi, wlim, output,
         off, off_d, u_hat_v, e_p, ZF, ZI, ZB, EV, ne, u_s, wk, wb, wi):
    r"""One inner period of the hysteresis law (14) for env ``i``: writes ``u_s``, returns the
    number of events logged so far in this step (``ne``, updated). ``SZ = (n, R, n_obs)``, the
    problem's sizes (compile-time constants in a sized kernel, :func:`.step.sized_step_envs`).

    ``p, v`` are the state (or the estimate and ``p̂'``), ``x, xd`` the rows ``S p + T``, ``S v``
    (or the tightened ``x̂, x̂'``), ``ycert`` the state the certificate predicts from, ``wlim`` the
    limits of its bounded-input rows (:func:`.observer.observe_period`'s, under output feedback).
    """
    n = SZ[0]
    R = SZ[1]
    G = DIM[D_G]
    n_obs = SZ[2]
    guard = DIM[D_guard] != 0
    rowc = DIM[D_rowc] != 0
    S = CM[F_S, :R, :n]
    T = CV[F_T, :R]
    gS = CM[F_gS, : G * n, :n]
    gSi = CM[F_gSi, : G * n, :n]
    par = CV[F_par, :N_PAR]
    groups = CIM[I_groups - NF, :G, :n]
    member = CIM[I_member - NF, :G, :R]
    group_ok = CIV[I_group_ok - NF, :G]
    owner = CIV[I_owner - NF, :R]
    b1, b2, eta = par[P_B1], par[P_B2], par[P_ETA]
    delta = par[P_DELTA]
    Ad = CM[F_Ad, : 2 * n, : 2 * n]
    Bd = CM[F_Bd, : 2 * n, :n]
    SD = CM[F_SD, :R, :n]
    F = CM[F_F, :n, : 2 * n]
    W = CM[F_W, : 3 * n, : 2 * n]
    w0 = CV[F_w0, : 3 * n]
    f0 = CV[F_f0, :n]
    ub = par[P_UBOUND]
    SpA = CM[F_SpA, :R, : 2 * n]
    SpiA = CM[F_SpiA, :R, : 2 * n]
    SpB = CM[F_SpB, :R, :n]
    SpiB = CM[F_SpiB, :R, :n]
    c_auth = col(ZI_AUTHORITY, n, R, n_obs)
    c_face = col(ZI_FACE, n, R, n_obs)
    c_act = col(ZB_ACTIVE, n, R, n_obs)
    c_int = col(ZI_TOTAL_INTERVENTIONS, n, R, n_obs)
    c_ctl = col(ZI_TOTAL_CONTROLLER_INNER_STEPS, n, R, n_obs)
    c_em = col(ZI_TOTAL_EMERGENCIES, n, R, n_obs)
    c_gf = col(ZI_TOTAL_GUARD_FIRES, n, R, n_obs)
    c_held = col(ZI_HELD, n, R, n_obs)
    c_iv = col(ZB_STEP_INTERVENED, n, R, n_obs)
    c_en = col(ZB_STEP_ENGAGED, n, R, n_obs)
    c_pd = col(ZF_P_D, n, R, n_obs)
    c_vd = col(ZF_V_D, n, R, n_obs)
    active = ZB[i, c_act : c_act + R]
    auth = ZI[i, c_auth]
    # Remark 1: the local constraint set of an obstacle, chosen on the certificate's measure
    score = wk[0:R]
    ucert = wk[R : R + n]
    x_r = wk[R + n : 2 * R + n]
    xr_d = wk[2 * R + n : 3 * R + n]
    xr_dd = wk[3 * R + n : 4 * R + n]
    o = 4 * R + n
    xg, xdg, xrg, xrdg, xrddg = wk[o : o + n], wk[o + n : o + 2 * n], wk[o + 2 * n : o + 3 * n], \
        wk[o + 3 * n : o + 4 * n], wk[o + 4 * n : o + 5 * n]
    og, odg, a, ac, unom = wk[o + 5 * n : o + 6 * n], wk[o + 6 * n : o + 7 * n], wk[o + 7 * n : o + 8 * n], \
        wk[o + 8 * n : o + 9 * n], wk[o + 9 * n : o + 10 * n]
    xs = wk[o + 10 * n : o + 12 * n]
    entry = wk[o + 12 * n : o + 12 * n + R]
    rest = wk[o + 12 * n + R :]
    danger = wb[0:R]
    blocked = wb[R : 2 * R]
    safe = wb[2 * R : 3 * R]
    if n_obs > 0:
        combo = choose_faces(CM, CV, CIM, CIV, DIM, SZ, i, ycert, x, ZI, ZB, score, entry)
        if combo >= 0:  # a non-convex tube: the local set's pull toward its centre, and its input rows
            f0 = CM[F_f0s, combo, :n]
            if ub < INF:
                w0 = CM[F_w0s, combo, : 3 * n]
    # danger (5), and the rows that u_h, held one period, would take out of the certified set
    any_danger = False
    for j in range(R):
        danger[j] = row_in_danger(x[j], xd[j], b1) and active[j]
    if guard:
        th_h = certified_limit(ycert, u_h, active, S, T, SD, Ad, Bd, F, f0, SpA, SpiA, SpB, SpiB, W, w0, wlim, ub, delta, tp, tpi,
                               rp, rpi, output, ucert, blocked, rest, n, R)
        for j in range(R):
            danger[j] = danger[j] or (blocked[j] and active[j])
        any_danger = th_h < 1.0  # a row, or the input bound, limits u_h
    for j in range(R):
        any_danger = any_danger or danger[j]
    if auth < 0 and not any_danger:  # the operator in authority, no danger: u_s = u_h exactly
        for c in range(n):
            u_s[c] = u_h[c] if guard or not ub < INF else min(max(u_h[c], -ub), ub)  # guard=False: clipped
        return ne
    for j in range(R):
        safe[j] = row_safe(x[j], xd[j], b2) or not active[j]
    g = auth if auth >= 0 else 0
    ctrl = auth >= 0
    # group i -> operator: the state in R_s^i, no row in danger (u_h keeps it certified)
    release = ctrl and not any_danger
    if release:
        for c in range(n):
            release = release and safe[groups[g, c]]
    uncovered = False
    for j in range(R):
        uncovered = uncovered or (danger[j] and member[g, j] == 0)
    need = any_danger and (not ctrl or uncovered)
    if n_obs > 0 and ctrl:  # the group in authority left the local constraint set
        stale = False
        for c in range(n):
            stale = stale or not active[groups[g, c]]
        release = release and not stale
        need = need or stale
    # the release rule: (14) as published, or a stricter hand-back (shared_control docstring)
    if release and par[P_RELEASE] == REL_DWELL:
        release = ZI[i, c_held] >= par[P_DWELL]
    elif release and par[P_RELEASE] == REL_PREDICTIVE:
        Ar = CM[F_Ar, : 2 * n, : 2 * n]
        Br = CM[F_Br, : 2 * n, :n]
        release = release_holds(ycert, u_h, active, x, xd, S, T, SD, Ar, Br, W, w0, wlim, ub, tp, tpi, b1, delta,
                                 int(par[P_RSAMPLES]), rest, n, R)
    if need:
        if not has_ref and not ctrl:  # free driving: the intent starts from the state at engagement
            for c in range(n):
                ZF[i, c_pd + c] = p[c]
                ZF[i, c_vd + c] = v[c]
        reference_on_rows(CM, CV, CIM, CIV, SZ, i, u_h, pd_ref, vd_ref, ad_ref, has_ref, ZF, x_r, xr_d, xr_dd, rest)
        new_g = select_group(x, v, x_r, xr_d, danger, safe, active, gS, gSi, groups, member, group_ok, b2,
                              rowc, n, R, G, rest, wi)
        EV[i, ne, 0] = t
        EV[i, ne, 1] = 0.0 if not ctrl else 1.0
        EV[i, ne, 2] = new_g
        for j in range(R):
            EV[i, ne, 3 + j] = 1.0 if danger[j] else 0.0
        ne += 1
        if not ctrl:
            ZI[i, c_int] += 1
            ZI[i, c_held] = 0  # controller periods since the engagement
            ZB[i, c_en] = True
        ZI[i, c_auth] = new_g
    elif release:
        EV[i, ne, 0] = t
        EV[i, ne, 1] = 2.0
        EV[i, ne, 2] = -1.0
        for j in range(R):
            EV[i, ne, 3 + j] = 0.0
        ne += 1
        ZI[i, c_auth] = -1
    auth = ZI[i, c_auth]
    if auth < 0:
        for c in range(n):
            u_s[c] = u_h[c] if guard or not ub < INF else min(max(u_h[c], -ub), ub)  # guard=False: clipped
        return ne
    # the backstepping controller (9) of the group in authority
    if not need:
        reference_on_rows(CM, CV, CIM, CIV, SZ, i, u_h, pd_ref, vd_ref, ad_ref, has_ref, ZF, x_r, xr_d, xr_dd, rest)
    rows = groups[auth]
    for c in range(n):
        j = rows[c]
        xg[c] = x[j]
        xdg[c] = xd[j]
        xrg[c] = x_r[j]
        xrdg[c] = xr_d[j]
        xrddg[c] = xr_dd[j]
        if output:
            og[c] = off[j]
            odg[c] = off_d[j]
    backstepping_acceleration(gS[auth * n : (auth + 1) * n], gSi[auth * n : (auth + 1) * n], xg, xdg, v, xrg, xrdg, xrddg,
                  eta, og, odg, output, rowc, par[P_XFLOOR], guard, a, rest, n)
    # the input that realises it: u = M a + K p' + G p (output: M (a - L2 e_p) + K v̂ + G p̂)
    Mm = CM[F_M, :n, :n]
    Km = CM[F_Km, :n, :n]
    Gm = CM[F_Gm, :n, :n]
    if output:
        L2 = CM[F_L2, :n, :n]
        for r in range(n):
            ac[r] = a[r] - dot(L2, r, e_p, 0, n)
    else:
        for r in range(n):
            ac[r] = a[r]
    vv = u_hat_v if output else v
    for r in range(n):
        unom[r] = (dot(Mm, r, ac, 0, n) + dot(Km, r, vv, 0, n)) + dot(Gm, r, p, 0, n)
    if guard:  # the largest step from the brake toward (9) that stays certified
        theta = certified_limit(ycert, unom, active, S, T, SD, Ad, Bd, F, f0, SpA, SpiA, SpB, SpiB, W, w0, wlim, ub, delta, tp, tpi,
                                rp, rpi, output, u_s, blocked, rest, n, R)
        if theta < 1.0:
            ZI[i, c_gf] += 1
    else:
        for c in range(n):
            u_s[c] = min(max(unom[c], -ub), ub) if ub < INF else unom[c]
    ZB[i, c_iv] = True
    ZI[i, c_ctl] += 1
    ZI[i, c_held] += 1  # controller periods since the engagement
    emerg = False
    for j in range(R):
        emerg = emerg or (x[j] >= 0.0 and active[j])
    if emerg:
        ZI[i, c_em] += 1
    if not has_ref:  # the free-running intent under u_h, exact ZOH of the nominal model, in a box
        ilo = CV[F_ilo, :n]
        ihi = CV[F_ihi, :n]
        spd = par[P_ISPD]
        for r in range(2 * n):
            xs[r] = dot(Ad, r, ZF[i], c_pd, 2 * n) + dot(Bd, r, u_h, 0, n)
        for c in range(n):
            ZF[i, c_pd + c] = min(max(xs[c], ilo[c]), ihi[c])
            ZF[i, c_vd + c] = min(max(xs[n + c], -spd), spd)
    return ne


@njit(**JIT)
def end_region_state(CM, CV, CIM, CIV, DIM, SZ, i, y, ZI, ZB, wk):
    """Region of the state ``y`` on the faces ``y`` selects: danger if a row is in danger (5) or
    the state is not certified, safe if every row is safe and it is."""
    n, R, n_obs, guard, S, T, SD, par = face_constants(CM, CV, DIM, SZ)
    c_auth = col(ZI_AUTHORITY, n, R, n_obs)
    c_face = col(ZI_FACE, n, R, n_obs)
    c_act = col(ZB_ACTIVE, n, R, n_obs)
    active = ZB[i, c_act : c_act + R]
    x = wk[0:R]
    xd = wk[R : 2 * R]
    score = wk[2 * R : 3 * R]
    entry = wk[3 * R : 4 * R]
    for j in range(R):
        x[j], xd[j] = row_and_rate(S, T, j, y, n)
    w0 = CV[F_w0, : 3 * n]
    if n_obs > 0:
        combo = choose_faces(CM, CV, CIM, CIV, DIM, SZ, i, y, x, ZI, ZB, score, entry)
        if combo >= 0 and par[P_UBOUND] < INF:
            w0 = CM[F_w0s, combo, : 3 * n]
    for j in range(R):
        score[j] = max(x[j], dot(SD, j, y, n, n) + x[j]) if guard else x[j]
    danger = False
    safe = True
    worst = -INF
    for j in range(R):
        if not active[j]:
            continue
        danger = danger or row_in_danger(x[j], xd[j], par[P_B1])
        safe = safe and row_safe(x[j], xd[j], par[P_B2])
        worst = max(worst, score[j])
    if guard:
        cert = -worst >= par[P_DELTA] and brake_within(CM[F_W, : 3 * n, : 2 * n], w0, CV[F_wlim, : 3 * n], y, par[P_UBOUND], 1.0, n)
        danger = danger or not cert
        safe = safe and cert
    return region_code(danger, safe)

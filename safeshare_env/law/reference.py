r"""The saturated reference (6) on every row, from the task's reference or the free-running intent."""

from __future__ import annotations

import math

from numba import njit

from .layout import F_Gm, F_Km, F_Minv, F_S, F_T, F_par, JIT, N_PAR, P_EPS, P_GAMMA, ZF_P_D, ZF_V_D, col
from .rows import dot


# -- the reference (6) -------------------------------------------------------------------------
@njit(**JIT)
def saturated_reference(m, md, mdd, eps, gamma, x_r, xr_d, xr_dd, R):
    """(6) corrected (docs/math.md#reference-6) per row: ``d = m + eps``; ``x_r = m - d e^{gamma d}`` for ``d < 0``,
    else ``-eps``; its first two time derivatives ``x_r' m'`` and ``x_r'' m'^2 + x_r' m''`` (``R`` rows)."""
    for j in range(R):
        d = m[j] + eps
        if d < 0.0:
            e = math.exp(gamma * d)
            x_r[j] = m[j] - d * e
            g1 = 1.0 - e - gamma * d * e
            g2 = -gamma * e * (2.0 + gamma * d)
        else:
            x_r[j] = -eps
            g1 = 0.0
            g2 = 0.0
        xr_d[j] = g1 * md[j]
        xr_dd[j] = g2 * md[j] * md[j] + g1 * mdd[j]


@njit(**JIT)
def reference_on_rows(CM, CV, CIM, CIV, SZ, i, u_h, pd_ref, vd_ref, ad_ref, has_ref, ZF, x_r, xr_d, xr_dd, wk):
    """(6) on every row, from the task's reference or the free-running intent
    ``M p_d'' + K p_d' + G p_d = u_h``; ``SZ = (n, R, n_obs)`` (:func:`.step.step_sized`)."""
    n = SZ[0]
    R = SZ[1]
    c_pd = col(ZF_P_D, n, R, 0)
    c_vd = col(ZF_V_D, n, R, 0)
    S = CM[F_S, :R, :n]
    T = CV[F_T, :R]
    par = CV[F_par, :N_PAR]
    pd = wk[0:n]
    vd = wk[n : 2 * n]
    ad = wk[2 * n : 3 * n]
    f = wk[3 * n : 4 * n]
    m = wk[4 * n : 4 * n + R]
    md = wk[4 * n + R : 4 * n + 2 * R]
    mdd = wk[4 * n + 2 * R : 4 * n + 3 * R]
    if has_ref:
        for c in range(n):
            pd[c] = pd_ref[c]
            vd[c] = vd_ref[c]
            ad[c] = ad_ref[c]
    else:
        Km = CM[F_Km, :n, :n]
        Gm = CM[F_Gm, :n, :n]
        Minv = CM[F_Minv, :n, :n]
        for c in range(n):
            pd[c] = ZF[i, c_pd + c]
            vd[c] = ZF[i, c_vd + c]
        for r in range(n):
            f[r] = (u_h[r] - dot(Km, r, vd, 0, n)) - dot(Gm, r, pd, 0, n)
        for r in range(n):
            ad[r] = dot(Minv, r, f, 0, n)
    for j in range(R):
        m[j] = dot(S, j, pd, 0, n) + T[j]
        md[j] = dot(S, j, vd, 0, n)
        mdd[j] = dot(S, j, ad, 0, n)
    saturated_reference(m, md, mdd, par[P_EPS], par[P_GAMMA], x_r, xr_d, xr_dd, R)

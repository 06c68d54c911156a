r"""The backstepping controller (9) and the Lyapunov function (13) of a group, and the choice of group in (14)."""

from __future__ import annotations

import math

from numba import njit

from .layout import INF, JIT
from .rows import dot

#: the barrier's clamp of the paper's law without the certificate (``guard=False``): a row at or
#: beyond its boundary counts as ``-X_FLOOR``. With the certificate the clamp is ``delta``
#: (:attr:`SharedControlLaw.barrier_floor`)
X_FLOOR = 1e-9


# -- the controller (9) and the Lyapunov function (13) ----------------------------------------
@njit(**JIT)
def backstepping_acceleration(Sg, Si, x, xd, v, x_r, xr_d, xr_dd, eta, off, off_d, has_off, rowc, x_floor, recover,
                              a, wk, n):
    r"""Commanded acceleration of (9), corrected, for one group (its ``n`` rows), into ``a``.

    ``rho = x / x_r``, ``z = log rho``, ``v* = S^-1 (z + rho x_r' - o)``, ``w = p' - v*``,
    ``z' = x'/x - x_r'/x_r``, ``a* = S^-1 (z' + rho z' x_r' + rho x_r'' - o')``, and
    ``p''_cmd = a* - eta w - S^-1 (z / x)`` (row coordinates) or ``- S^T (z / x)`` ((9) as
    corrected); ``o, o'`` the output-feedback shifts of (11). A row closer to its boundary than
    ``x_floor`` counts as ``-x_floor``: the barrier ``z / x`` and the virtual velocity ``v*`` keep
    their values at that distance, and ``z`` being constant there, its rate is ``-x_r'/x_r``
    (with the certificate, ``x_floor = delta``: every certified state is at least ``delta``
    inside, so the clamp acts only off the model, where it bounds the barrier term by
    ``ln(max |x_r| / delta) / delta``).

    ``recover`` (the certificate's law): a group with a row past the clamp is off the model and
    recovers (docs/math.md#off-the-model-recovery-without-a-throw): the reference's rates leave
    ``v*`` and ``a*`` (``rho x_r'``, ``rho x_r''`` scale them by ``rho``, which is unbounded once
    the state and its reference separate; the offsets ``o, o'`` stay), and each row past the clamp
    has its rate ``x_j'`` (``x̂_j' = s_j v + o_j`` under output feedback) driven to ``z_j`` at
    ``1 / x_floor`` along its own normal, ``- s_j (x_j' - z_j) / (x_floor |s_j|^2)``.
    """
    xs = wk[0:n]
    rho = wk[n : 2 * n]
    z = wk[2 * n : 3 * n]
    tgt = wk[3 * n : 4 * n]
    acc = wk[4 * n : 5 * n]
    zx = wk[5 * n : 6 * n]
    off_model = False
    if recover:
        for j in range(n):
            off_model = off_model or not x[j] < -x_floor
    for j in range(n):
        clamped = not x[j] < -x_floor
        xs[j] = min(x[j], -x_floor)
        rho[j] = xs[j] / x_r[j]
        z[j] = math.log(rho[j])
        xrate = 0.0 if clamped else xd[j] / xs[j]  # a clamped row's z does not move with x
        if off_model:  # the group recovers: no reference rates
            tgt[j] = z[j]
            acc[j] = xrate
        else:
            tgt[j] = z[j] + rho[j] * xr_d[j]
            zd = xrate - xr_d[j] / x_r[j]  # z' = (log x - log x_r)'
            acc[j] = zd + rho[j] * zd * xr_d[j] + rho[j] * xr_dd[j]
        if has_off:
            tgt[j] = tgt[j] - off[j]
            acc[j] = acc[j] - off_d[j]
        zx[j] = z[j] / xs[j]
    for i in range(n):
        vs = dot(Si, i, tgt, 0, n)
        ast = dot(Si, i, acc, 0, n)
        bar = dot(Si, i, zx, 0, n) if rowc else dot(Sg.T, i, zx, 0, n)  # S^-1 (z/x), or S^T (z/x)
        a[i] = (ast - eta * (v[i] - vs)) - bar
    if off_model:
        for j in range(n):
            if not x[j] < -x_floor:
                gain = (xd[j] - z[j]) / (x_floor * dot(Sg, j, Sg[j], 0, n))
                for c in range(n):
                    a[c] -= gain * Sg[j, c]


@njit(**JIT)
def group_lyapunov(Sg, Si, x, v, x_r, xr_d, rowc, wk, n):
    """(13) ``L = (|z|^2 + |W|^2) / 2`` of one group (its ``n`` rows), ``W = S (v - v*)`` (row
    coordinates) or ``v - v*``; ``inf`` when a row is at or beyond its boundary."""
    z = wk[0:n]
    tgt = wk[n : 2 * n]
    w = wk[2 * n : 3 * n]
    ok = True
    Lz = 0.0
    for j in range(n):
        rho = x[j] / x_r[j]
        if not rho > 0.0:
            ok = False
            z[j] = 0.0
        else:
            z[j] = math.log(rho)
        tgt[j] = z[j] + rho * xr_d[j]
        Lz += z[j] * z[j]
    for i in range(n):
        w[i] = v[i] - dot(Si, i, tgt, 0, n)
    Lw = 0.0
    for i in range(n):
        wi = dot(Sg, i, w, 0, n) if rowc else w[i]
        Lw += wi * wi
    if not ok:
        return INF
    return 0.5 * (Lz + Lw)


@njit(**JIT)
def select_group(x, v, x_r, xr_d, danger, safe, active, gS, gSi, groups, member, group_ok, b2, rowc, n, R, G,
                  wk, wi):
    """(14): among the eligible groups (all rows in the local set, well conditioned) of best
    lexicographic cover -- rows in danger, then other non-safe rows, then rows within ``b2`` --
    the one of least ``L`` (13); if every ``L`` is infinite, the first of best cover."""
    base = R + 1
    best_score = -2
    scores = wi[0:G]
    for gi in range(G):
        eligible = group_ok[gi] != 0
        for c in range(n):
            eligible = eligible and active[groups[gi, c]]
        if not eligible:
            scores[gi] = -1
        else:
            cd = 0
            cu = 0
            cn = 0
            for j in range(R):
                if member[gi, j] != 0:
                    cd += danger[j]
                    cu += not safe[j]
                    cn += x[j] > -b2
            scores[gi] = (cd * base + cu) * base + cn
        best_score = max(best_score, scores[gi])
    xg = wk[0:n]
    xrg = wk[n : 2 * n]
    xrdg = wk[2 * n : 3 * n]
    best_L = INF
    best_g = -1
    first = -1
    for gi in range(G):
        if scores[gi] != best_score:
            continue
        if first < 0:
            first = gi
        for c in range(n):
            j = groups[gi, c]
            xg[c] = x[j]
            xrg[c] = x_r[j]
            xrdg[c] = xr_d[j]
        L = group_lyapunov(gS[gi * n : (gi + 1) * n], gSi[gi * n : (gi + 1) * n], xg, v, xrg, xrdg, rowc, wk[3 * n :], n)
        if L < best_L:
            best_L = L
            best_g = gi
    return best_g if best_g >= 0 else first

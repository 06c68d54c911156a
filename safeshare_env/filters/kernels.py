r"""The shared-control law as compiled kernels: every inner period of an operator step in one call.

This module is the code path of ``gym.make(..., safety_filter="state" | "output")`` and of the
vector env. It is the same law as :class:`~safeshare_env.filters.shared_control.SharedControlLaw`
and :class:`~safeshare_env.filters.output_feedback.OutputFeedbackLaw` -- whose numpy methods stay
as the test oracle (``filter_kwargs={"backend": "numpy"}``) -- written per environment, with the
batch as the outer loop, so that each line can be checked against the paper:

- :func:`_danger`, :func:`_safe`: the regions (5);
- :func:`_reference_rows`: the saturated reference (6), corrected (``docs/math.md#reference-6``);
- :func:`_backstepping`: the controller (9) (row coordinates, or (9) as corrected), with the
  output-feedback shifts of (11)-(12);
- :func:`_lyapunov`: (13), for the choice of group in (14);
- :func:`_limit`: the sampled-data certificate (:mod:`.certificate`);
- :func:`_law`: the hysteresis switch (14);
- :func:`_observe`: the observer (10) in its exact discretisation, the error bound ``E(t)`` and
  the innovation check (:mod:`.output_feedback`);
- :func:`step_envs`: the env's exact-ZOH plant, the actuator, the margin and the violation
  count around the law, for ``K`` inner periods.

Data layout: the constants are packed in a few padded arrays (``CM``, ``CV``, ``CIM``, ``CIV``,
``DIM``; :data:`SHAPES`), each function cutting the views it needs (basic indexing is cheap; a
``reshape``, or a tuple of arrays across a call, is not), the per-env law state in ``ZF`` (floats), ``ZI`` (ints), ``ZB`` (bools) and ``ZO`` (the
observer), whose columns the law objects expose as numpy views. One call costs a dozen array
arguments, whatever the dimension: that keeps the per-call overhead of the single env small.
Compiled with ``cache=True``: the first import after installation compiles (a few seconds,
:func:`warm_up`), later processes load the machine code from ``__pycache__``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["step_envs", "SHAPES", "DIMS", "warm_up"]

#: constants: name -> (slot, "m" matrix or "v" vector, shape in the dims' names). A float matrix
#: lives in ``CM[slot]``, a float vector in ``CV[slot]``, an int one in ``CIM``/``CIV[slot - NF]``
#: (zero-padded); :func:`_views` cuts each to its shape.
SHAPES = {
    "S": (0, "m", ('R', 'n')),
    "T": (1, "v", ('R',)),
    "gS": (2, "m", ('Gn', 'n')),
    "gSi": (3, "m", ('Gn', 'n')),
    "M": (4, "m", ('n', 'n')),
    "Km": (5, "m", ('n', 'n')),
    "Gm": (6, "m", ('n', 'n')),
    "Minv": (7, "m", ('n', 'n')),
    "Ad": (8, "m", ('n2', 'n2')),
    "Bd": (9, "m", ('n2', 'n')),
    "F": (10, "m", ('n', 'n2')),
    "SD": (11, "m", ('R', 'n')),
    "SpA": (12, "m", ('R', 'n2')),
    "SpiA": (13, "m", ('R', 'n2')),
    "SpB": (14, "m", ('R', 'n')),
    "SpiB": (15, "m", ('R', 'n')),
    "ilo": (16, "v", ('n',)),
    "ihi": (17, "v", ('n',)),
    "par": (18, "v", ('npar',)),
    "Ap": (19, "m", ('n2', 'n2')),
    "Bp": (20, "m", ('n2', 'n')),
    "So": (21, "m", ('n_outer', 'n')),
    "To": (22, "v", ('n_outer',)),
    "Oa": (23, "m", ('n_oface', 'n')),
    "Oc": (24, "v", ('n_oface',)),
    "Phi": (25, "m", ('n2', 'n2')),
    "Gu": (26, "m", ('n2', 'n')),
    "Gy0": (27, "m", ('n2', 'n')),
    "Gy1": (28, "m", ('n2', 'n')),
    "L1": (29, "m", ('n', 'n')),
    "L2": (30, "m", ('n', 'n')),
    "c": (31, "v", ('R',)),
    "a_p": (32, "v", ('R',)),
    "a_pi": (33, "v", ('R',)),
    "g_p": (34, "v", ('R',)),
    "g_pi": (35, "v", ('R',)),
    "kappa": (36, "v", ('R',)),
    "c_sd": (37, "v", ('R',)),
    "nu_gain": (38, "v", ('n_nu',)),
    "CAdp": (39, "v", ('one',)),
    "Ar": (40, "m", ('n2', 'n2')),
    "Br": (41, "m", ('n2', 'n')),
    "groups": (42, "m", ('G', 'n')),
    "member": (43, "m", ('G', 'R')),
    "group_ok": (44, "v", ('G',)),
    "owner": (45, "v", ('R',)),
    "ob_owner": (46, "v", ('n_oface',)),
}
NF = 42  # float slots; int slots follow
#: dimensions and flags: name -> index in ``DIM``
DIMS = {name: k for k, name in enumerate(('n', 'R', 'G', 'n_obs', 'n_outer', 'n_oface', 'n_sobs', 'guard', 'rowc', 'mode', 'n_nu'))}

# slot constants (numba freezes module-level ints as compile-time constants; the dicts are for Python)
(
    F_S, F_T, F_gS, F_gSi, F_M, F_Km, F_Gm, F_Minv,
    F_Ad, F_Bd, F_F, F_SD, F_SpA, F_SpiA, F_SpB, F_SpiB,
    F_ilo, F_ihi, F_par, F_Ap, F_Bp, F_So, F_To, F_Oa,
    F_Oc, F_Phi, F_Gu, F_Gy0, F_Gy1, F_L1, F_L2, F_c,
    F_a_p, F_a_pi, F_g_p, F_g_pi, F_kappa, F_c_sd, F_nu_gain, F_CAdp,
    F_Ar, F_Br,
) = range(42)
(I_groups, I_member, I_group_ok, I_owner, I_ob_owner) = range(42, 47)
(
    D_n, D_R, D_G, D_n_obs, D_n_outer, D_n_oface,
    D_n_sobs, D_guard, D_rowc, D_mode, D_n_nu,
) = range(11)

# scalar parameters, indices into the "par" block
P_B1, P_B2, P_ETA, P_GAMMA, P_EPS, P_DELTA, P_HYST, P_ISPD, P_H, P_UMAX = range(10)
P_ALPHA, P_BETA, P_FLOOR, P_E0DECL, P_E0CAP, P_LIMIT = range(10, 16)
P_RELEASE, P_RSAMPLES, P_DWELL, P_SAME_MODEL = range(16, 20)
N_PAR = 20

#: release rules of the switch (:mod:`.shared_control`), and their codes in ``par[P_RELEASE]``
RELEASE_RULES = ("paper", "predictive", "dwell")
REL_PAPER, REL_PREDICTIVE, REL_DWELL = range(3)

#: modes: unfiltered, state feedback, output feedback
MODE_NONE, MODE_STATE, MODE_OUTPUT = 0, 1, 2

X_FLOOR = 1e-9  # as barrier.X_FLOOR
#: infinity as a plain float constant (``np.inf`` in a kernel costs a lookup per use: measured 4x)
INF = math.inf

#: compile options: cached machine code, and no reference-counted runtime (``_nrt=False``). The
#: kernels allocate nothing (their scratch is the caller's workspace ``W``); without the runtime,
#: the array views they cut are free, where each would otherwise cost atomic reference counts
#: (measured: 2.5 us per inner period with them, against 0.1 us without)
JIT = {"cache": True, "_nrt": False}
JIT_INLINE = {**JIT, "inline": "always"}

#: sizes of the workspaces of :func:`step_envs`
def workspace_sizes(n: int, R: int, G: int) -> tuple[int, int, int]:
    """``(W, WB, WI)`` sizes for a problem of dimension ``n``, ``R`` rows and ``G`` groups."""
    return 12 * n + 8 * R + 32 * (R + n) + 64, 3 * R + 1, G + 1


# -- per-env column layouts ------------------------------------------------------------------
def zf_layout(n: int, R: int, output: bool) -> dict[str, slice]:
    """Columns of ``ZF``: the free-running intent, and for output feedback what the step info reads."""
    cols = {"p_d": n, "v_d": n}
    if output:
        cols.update({"u_prev": n, "E": 1, "e_p": n, "xh": R, "xhd": R})
    return _slices(cols)


def zi_layout(n_obs: int) -> dict[str, slice]:
    return _slices(
        {
            "authority": 1, "face": n_obs, "total_interventions": 1, "total_intervened_steps": 1,
            "total_controller_inner_steps": 1, "total_emergencies": 1, "total_guard_fires": 1,
            "total_bound_fallbacks": 1, "held": 1,
        }
    )


def zb_layout(R: int) -> dict[str, slice]:
    return _slices({"active": R, "step_intervened": 1, "step_engaged": 1, "step_fallback": 1, "fresh": 1})


def zo_layout(n: int) -> dict[str, slice]:
    """Columns of the observer's storage ``ZO``."""
    return _slices({"x_hat": 2 * n, "y_prev": n, "t": 1, "e0_bound": 1})


def io_layout(n: int) -> dict[str, slice]:
    """Columns of ``IO``: inputs ``u_h, d, t``; outputs of the step."""
    return _slices(
        {
            "u_h": n, "d": n, "t": 1, "u_sum": n, "viol": 1, "min_inner": 1, "all_uh": 1, "law_state": 2 * n,
            "region": 1, "n_events": 1, "margin": 1,
        }
    )


def _slices(cols: dict[str, int]) -> dict[str, slice]:
    out, k = {}, 0
    for name, w in cols.items():
        out[name] = slice(k, k + w)
        k += w
    out["_width"] = slice(k, k)
    return out


# -- the regions (5) -------------------------------------------------------------------------
@njit(**JIT_INLINE)
def _danger(x, xd, b1):
    """Row in danger (5): ``-b1 <= x < 0`` and ``x' >= 1/(x + b1) - 1/b1``, or violated (``x >= 0``)."""
    if x < -b1:
        return False
    if x >= 0.0:
        return True
    return (xd + 1.0 / b1) * (x + b1) >= 1.0


@njit(**JIT_INLINE)
def _safe(x, xd, b2):
    """Row safe (5): ``x < 0`` and (``x < -b2`` or ``x' <= 1/(x + b2) - 1/b2``)."""
    return x < 0.0 and (x < -b2 or (xd + 1.0 / b2) * (x + b2) <= 1.0)


# -- the reference (6) -------------------------------------------------------------------------
@njit(**JIT)
def _reference_rows(m, md, mdd, eps, gamma, x_r, xr_d, xr_dd):
    """(6) corrected (docs/math.md#reference-6) per row: ``d = m + eps``; ``x_r = m - d e^{gamma d}`` for ``d < 0``,
    else ``-eps``; its first two time derivatives ``x_r' m'`` and ``x_r'' m'^2 + x_r' m''``."""
    for j in range(m.shape[0]):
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


# -- the controller (9) and the Lyapunov function (13) ----------------------------------------
@njit(**JIT)
def _backstepping(Sg, Si, x, xd, v, x_r, xr_d, xr_dd, eta, off, off_d, has_off, rowc, a, wk):
    r"""Commanded acceleration of (9), corrected, for one group (``n`` rows), into ``a``.

    ``rho = x / x_r``, ``z = log rho``, ``v* = S^-1 (z + rho x_r' - o)``, ``w = p' - v*``,
    ``z' = x'/x - x_r'/x_r``, ``a* = S^-1 (z' + rho z' x_r' + rho x_r'' - o')``, and
    ``p''_cmd = a* - eta w - S^-1 (z / x)`` (row coordinates) or ``- S^T (z / x)`` ((9) as
    corrected); ``o, o'`` the output-feedback shifts of (11). Rows at the boundary are clamped to
    ``-X_FLOOR`` (the emergency path).
    """
    n = x.shape[0]
    xs = wk[0:n]
    rho = wk[n : 2 * n]
    z = wk[2 * n : 3 * n]
    tgt = wk[3 * n : 4 * n]
    acc = wk[4 * n : 5 * n]
    zx = wk[5 * n : 6 * n]
    for j in range(n):
        xs[j] = min(x[j], -X_FLOOR)
        rho[j] = xs[j] / x_r[j]
        z[j] = math.log(rho[j])
        tgt[j] = z[j] + rho[j] * xr_d[j]
        if has_off:
            tgt[j] = tgt[j] - off[j]
        zd = xd[j] / xs[j] - xr_d[j] / x_r[j]
        acc[j] = zd + rho[j] * zd * xr_d[j] + rho[j] * xr_dd[j]
        if has_off:
            acc[j] = acc[j] - off_d[j]
        zx[j] = z[j] / xs[j]
    for i in range(n):
        vs = 0.0
        ast = 0.0
        bar = 0.0
        for j in range(n):
            vs += Si[i, j] * tgt[j]
            ast += Si[i, j] * acc[j]
            bar += (Si[i, j] if rowc else Sg[j, i]) * zx[j]
        a[i] = (ast - eta * (v[i] - vs)) - bar


@njit(**JIT)
def _lyapunov(Sg, Si, x, v, x_r, xr_d, rowc, wk):
    """(13) ``L = (|z|^2 + |W|^2) / 2`` of one group, ``W = S (v - v*)`` (row coordinates) or
    ``v - v*``; ``inf`` when a row is at or beyond its boundary."""
    n = x.shape[0]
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
        vs = 0.0
        for j in range(n):
            vs += Si[i, j] * tgt[j]
        w[i] = v[i] - vs
    Lw = 0.0
    for i in range(n):
        wi = w[i]
        if rowc:
            wi = 0.0
            for j in range(n):
                wi += Sg[i, j] * w[j]
        Lw += wi * wi
    if not ok:
        return INF
    return 0.5 * (Lz + Lw)


# -- the certificate ----------------------------------------------------------------------------
@njit(**JIT)
def _next_certified(y, u, active, S, T, SD, Ad, Bd, tp, tpi, delta, xn):
    """The certificate's common case: the next state ``A_d y + B_d u`` (into ``xn``) has every
    active row of ``p`` and of ``π`` within ``-delta (1 + 1e-6)`` (plus the tightening ``tp``,
    ``tpi``): 1e-6 delta beyond the full test of :func:`_limit`, far more than rounding, so this
    shortcut never decides differently from it."""
    R, n = S.shape
    n2 = 2 * n
    for r in range(n2):
        s = 0.0
        for c in range(n2):
            s += Ad[r, c] * y[c]
        su = 0.0
        for c in range(n):
            su += Bd[r, c] * u[c]
        xn[r] = s + su
    for j in range(R):
        if not active[j]:
            continue
        xp = 0.0
        for c in range(n):
            xp += S[j, c] * xn[c]
        xp += T[j]
        xpi = 0.0
        for c in range(n):
            xpi += SD[j, c] * xn[n + c]
        xpi += xp
        if not max(xp + tp[j], xpi + tpi[j]) <= -delta * (1.0 + 1e-6):
            return False
    return True


@njit(**JIT)
def _limit(y, u_nom, active, S, T, SD, Ad, Bd, F, SpA, SpiA, SpB, SpiB, delta, tp, tpi, rp, rpi, has_relax,
           u_out, blocked, wk):
    r"""Largest ``θ ∈ [0, 1]`` with ``u_b + θ (u_nom - u_b)`` certified at the next sample
    (:meth:`.certificate.BrakingCertificate.limit`); writes the input to ``u_out`` and the rows
    that limit ``θ`` below 1 to ``blocked``; returns ``θ``.

    The next state's rows of ``p`` and of the stopping point ``π = p + D v`` are affine in ``θ``;
    a row passes at ``θ = 1`` when within ``-delta``, otherwise on ``[0, (lim - r_b)/slope]``
    (``lim = -delta (1 + 1e-7)``); output feedback adds a tightening ``tp, tpi`` to the absolute
    test and the relative test ``slope θ <= rp`` (``rpi``).
    """
    R, n = S.shape
    n2 = 2 * n
    finite = True
    for i in range(n):
        if not math.isfinite(u_nom[i]):
            finite = False
    for j in range(R):
        blocked[j] = False
    if finite and _next_certified(y, u_nom, active, S, T, SD, Ad, Bd, tp, tpi, delta, wk[0:n2]):
        # the common case first: u_nom certified with room to spare
        for i in range(n):
            u_out[i] = u_nom[i]
        return 1.0
    ub = wk[n2 : n2 + n]
    du = wk[n2 + n : n2 + 2 * n]
    for i in range(n):
        s = 0.0
        for c in range(n2):
            s += F[i, c] * y[c]
        ub[i] = s
        du[i] = u_nom[i] - s if finite else 0.0
    lim = -delta * (1.0 + 1e-7)
    theta = 1.0
    for k in range(2):
        SA = SpA if k == 0 else SpiA
        SB = SpB if k == 0 else SpiB
        for j in range(R):
            ry = 0.0
            for c in range(n2):
                ry += SA[j, c] * y[c]
            ru = 0.0
            sl = 0.0
            for c in range(n):
                ru += SB[j, c] * ub[c]
                sl += SB[j, c] * du[c]
            r_b = ((ry + ru) + T[j]) + (tp[j] if k == 0 else tpi[j])
            r_1 = r_b + sl
            if r_1 <= -delta:
                th = 1.0
            elif r_b <= lim:
                th = (lim - r_b) / sl if sl > 0.0 else 1.0
            else:
                th = 0.0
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
    if not finite:
        theta = 0.0
        for j in range(R):
            blocked[j] = True
    for i in range(n):
        u_out[i] = u_nom[i] if theta >= 1.0 else ub[i] + theta * du[i]
    return theta


@njit(**JIT)
def _select_faces(score, owner, face, active, n_obs, hyst):
    """Remark 1 (docs/math.md#obstacles): per obstacle keep the face of least ``score``; another face takes over
    only when it beats the current one by ``hyst``."""
    R = score.shape[0]
    for k in range(n_obs):
        best = -1
        for j in range(R):
            if owner[j] == k and (best < 0 or score[j] < score[best]):
                best = j
        cur = face[k]
        if hyst > 0.0 and not score[best] < score[cur] - hyst:
            best = cur
        face[k] = best
        for j in range(R):
            if owner[j] == k:
                active[j] = j == best


@njit(**JIT)
def _passes(auth, n_obs, x, xd, zb, ycert, u_h, S, T, SD, Ad, Bd, tp, tpi, b1, delta, xn):
    """The law's pass-through decision, its common case only: the operator in authority on a
    convex set, no row in danger (5), and ``u_h``'s next state certified with room to spare (the
    first test of :func:`_limit`). True implies :func:`_law` returns ``u_s = u_h`` with no change
    of state; False sends the period to :func:`_law`, which decides in full."""
    if auth >= 0 or n_obs > 0:
        return False
    R, n = S.shape
    for j in range(R):
        if zb[j] and _danger(x[j], xd[j], b1):
            return False
    for c in range(n):
        if not math.isfinite(u_h[c]):
            return False
    return _next_certified(ycert, u_h, zb, S, T, SD, Ad, Bd, tp, tpi, delta, xn)


@njit(**JIT)
def _release_holds(y0, u_h, active, x, xd, S, T, SD, Ad, Bd, tp, tpi, b1, delta, H, wk):
    r"""The predictive release: holding ``u_h`` from ``y0`` (the state, or the estimate), the
    model's exact ZOH over the prediction stride, ``y_{k+1} = A_r y_k + B_r u_h`` (``Ad, Bd`` here),
    gives samples ``y_1 .. y_H`` with no active row in danger (5) -- the rows shifted as the
    current ones ``x, xd`` are -- and each certified (``s p + t + tp`` and ``s π + t + tpi`` within
    ``-delta``)."""
    R, n = S.shape
    n2 = 2 * n
    ya = wk[0:n2]
    yb = wk[n2 : 2 * n2]
    drive = wk[2 * n2 : 3 * n2]
    off = wk[3 * n2 : 3 * n2 + R]
    off_d = wk[3 * n2 + R : 3 * n2 + 2 * R]
    for r in range(n2):
        ya[r] = y0[r]
        su = 0.0
        for c in range(n):
            su += Bd[r, c] * u_h[c]
        drive[r] = su
    for j in range(R):
        xp = 0.0
        xv = 0.0
        for c in range(n):
            xp += S[j, c] * y0[c]
            xv += S[j, c] * y0[n + c]
        off[j] = x[j] - (xp + T[j])
        off_d[j] = xd[j] - xv
    for _ in range(H):
        for r in range(n2):
            s = 0.0
            for c in range(n2):
                s += Ad[r, c] * ya[c]
            yb[r] = s + drive[r]
        for r in range(n2):
            ya[r] = yb[r]
        for j in range(R):
            if not active[j]:
                continue
            xp = 0.0
            xv = 0.0
            xpi = 0.0
            for c in range(n):
                xp += S[j, c] * ya[c]
                xv += S[j, c] * ya[n + c]
                xpi += SD[j, c] * ya[n + c]
            xp += T[j]
            if _danger(xp + off[j], xv + off_d[j], b1):
                return False
            if not max(xp + tp[j], (xp + xpi) + tpi[j]) <= -delta:
                return False
    return True


# -- the switching law (14) ---------------------------------------------------------------------
@njit(**JIT)
def _law(CM, CV, CIM, CIV, DIM, i, t, p, v, x, xd, u_h, pd_ref, vd_ref, ad_ref, has_ref, ycert, tp, tpi, rp, rpi, output,
         off, off_d, u_hat_v, e_p, ZF, ZI, ZB, EV, ne, u_s, wk, wb, wi):
    r"""One inner period of the hysteresis law (14) for env ``i``: writes ``u_s``, returns the
    number of events logged so far in this step (``ne``, updated).

    ``p, v`` are the state (or the estimate and ``p̂'``), ``x, xd`` the rows ``S p + T``, ``S v``
    (or the tightened ``x̂, x̂'``), ``ycert`` the state the certificate predicts from.
    """
    n = DIM[D_n]
    R = DIM[D_R]
    G = DIM[D_G]
    n_obs = DIM[D_n_obs]
    guard = DIM[D_guard] != 0
    rowc = DIM[D_rowc] != 0
    S = CM[F_S, :DIM[D_R], :DIM[D_n]]
    T = CV[F_T, :DIM[D_R]]
    gS = CM[F_gS, : DIM[D_G] * DIM[D_n], :DIM[D_n]]
    gSi = CM[F_gSi, : DIM[D_G] * DIM[D_n], :DIM[D_n]]
    par = CV[F_par, :N_PAR]
    groups = CIM[I_groups - NF, :DIM[D_G], :DIM[D_n]]
    member = CIM[I_member - NF, :DIM[D_G], :DIM[D_R]]
    group_ok = CIV[I_group_ok - NF, :DIM[D_G]]
    owner = CIV[I_owner - NF, :DIM[D_R]]
    b1, b2, eta = par[P_B1], par[P_B2], par[P_ETA]
    delta = par[P_DELTA]
    Ad = CM[F_Ad, : 2 * DIM[D_n], : 2 * DIM[D_n]]
    Bd = CM[F_Bd, : 2 * DIM[D_n], :DIM[D_n]]
    SD = CM[F_SD, :DIM[D_R], :DIM[D_n]]
    F = CM[F_F, :DIM[D_n], : 2 * DIM[D_n]]
    SpA = CM[F_SpA, :DIM[D_R], : 2 * DIM[D_n]]
    SpiA = CM[F_SpiA, :DIM[D_R], : 2 * DIM[D_n]]
    SpB = CM[F_SpB, :DIM[D_R], :DIM[D_n]]
    SpiB = CM[F_SpiB, :DIM[D_R], :DIM[D_n]]
    zi = zi_cols(n_obs)
    zb = zb_cols(R)
    active = ZB[i, 0:R]
    auth = ZI[i, 0]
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
    rest = wk[o + 12 * n :]
    danger = wb[0:R]
    blocked = wb[R : 2 * R]
    safe = wb[2 * R : 3 * R]
    if n_obs > 0:
        for j in range(R):
            if guard:
                xp = 0.0
                for c in range(n):
                    xp += S[j, c] * ycert[c]
                xp += T[j]
                xpi = 0.0
                for c in range(n):
                    xpi += SD[j, c] * ycert[n + c]
                score[j] = max(xp, xpi + xp)
            else:
                score[j] = x[j]
        _select_faces(score, owner, ZI[i, 1 : 1 + n_obs], active, n_obs, par[P_HYST])
    # danger (5), and the rows that u_h, held one period, would take out of the certified set
    any_danger = False
    for j in range(R):
        danger[j] = _danger(x[j], xd[j], b1) and active[j]
    if guard:
        _limit(ycert, u_h, active, S, T, SD, Ad, Bd, F, SpA, SpiA, SpB, SpiB, delta, tp, tpi, rp, rpi, output,
               ucert, blocked, rest)
        for j in range(R):
            danger[j] = danger[j] or (blocked[j] and active[j])
    for j in range(R):
        any_danger = any_danger or danger[j]
    if auth < 0 and not any_danger:  # the operator in authority, no danger: u_s = u_h exactly
        for c in range(n):
            u_s[c] = u_h[c]
        return ne
    for j in range(R):
        safe[j] = _safe(x[j], xd[j], b2) or not active[j]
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
        release = ZI[i, zi[6]] >= par[P_DWELL]
    elif release and par[P_RELEASE] == REL_PREDICTIVE:
        Ar = CM[F_Ar, : 2 * DIM[D_n], : 2 * DIM[D_n]]
        Br = CM[F_Br, : 2 * DIM[D_n], :DIM[D_n]]
        release = _release_holds(ycert, u_h, active, x, xd, S, T, SD, Ar, Br, tp, tpi, b1, delta,
                                 int(par[P_RSAMPLES]), rest)
    if need:
        if not has_ref and not ctrl:  # free driving: the intent starts from the state at engagement
            for c in range(n):
                ZF[i, c] = p[c]
                ZF[i, n + c] = v[c]
        _rows_of_reference(CM, CV, CIM, CIV, DIM, i, u_h, pd_ref, vd_ref, ad_ref, has_ref, ZF, x_r, xr_d, xr_dd, rest)
        new_g = _select_group(x, v, x_r, xr_d, danger, safe, active, gS, gSi, groups, member, group_ok, b2,
                              rowc, n, R, G, rest, wi)
        EV[i, ne, 0] = t
        EV[i, ne, 1] = 0.0 if not ctrl else 1.0
        EV[i, ne, 2] = new_g
        for j in range(R):
            EV[i, ne, 3 + j] = 1.0 if danger[j] else 0.0
        ne += 1
        if not ctrl:
            ZI[i, zi[0]] += 1  # total_interventions
            ZI[i, zi[6]] = 0  # controller periods since the engagement
            ZB[i, zb[1]] = True  # step_engaged
        ZI[i, 0] = new_g
    elif release:
        EV[i, ne, 0] = t
        EV[i, ne, 1] = 2.0
        EV[i, ne, 2] = -1.0
        for j in range(R):
            EV[i, ne, 3 + j] = 0.0
        ne += 1
        ZI[i, 0] = -1
    auth = ZI[i, 0]
    if auth < 0:
        for c in range(n):
            u_s[c] = u_h[c]
        return ne
    # the backstepping controller (9) of the group in authority
    if not need:
        _rows_of_reference(CM, CV, CIM, CIV, DIM, i, u_h, pd_ref, vd_ref, ad_ref, has_ref, ZF, x_r, xr_d, xr_dd, rest)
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
    _backstepping(gS[auth * n : (auth + 1) * n], gSi[auth * n : (auth + 1) * n], xg, xdg, v, xrg, xrdg, xrddg,
                  eta, og, odg, output, rowc, a, rest)
    # the input that realises it: u = M a + K p' + G p (output: M (a - L2 e_p) + K v̂ + G p̂)
    Mm = CM[F_M, :DIM[D_n], :DIM[D_n]]
    Km = CM[F_Km, :DIM[D_n], :DIM[D_n]]
    Gm = CM[F_Gm, :DIM[D_n], :DIM[D_n]]
    if output:
        L2 = CM[F_L2, :DIM[D_n], :DIM[D_n]]
        for r in range(n):
            s = 0.0
            for c in range(n):
                s += L2[r, c] * e_p[c]
            ac[r] = a[r] - s
    else:
        for r in range(n):
            ac[r] = a[r]
    vv = u_hat_v if output else v
    for r in range(n):
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        for c in range(n):
            s1 += Mm[r, c] * ac[c]
            s2 += Km[r, c] * vv[c]
            s3 += Gm[r, c] * p[c]
        unom[r] = (s1 + s2) + s3
    if guard:  # the largest step from the brake toward (9) that stays certified
        theta = _limit(ycert, unom, active, S, T, SD, Ad, Bd, F, SpA, SpiA, SpB, SpiB, delta, tp, tpi, rp, rpi,
                       output, u_s, blocked, rest)
        if theta < 1.0:
            ZI[i, zi[4]] += 1  # total_guard_fires
    else:
        for c in range(n):
            u_s[c] = unom[c]
    ZB[i, R] = True  # step_intervened
    ZI[i, zi[2]] += 1  # total_controller_inner_steps
    ZI[i, zi[6]] += 1  # controller periods since the engagement
    emerg = False
    for j in range(R):
        emerg = emerg or (x[j] >= 0.0 and active[j])
    if emerg:
        ZI[i, zi[3]] += 1  # total_emergencies
    if not has_ref:  # the free-running intent under u_h, exact ZOH of the nominal model, in a box
        ilo = CV[F_ilo, :DIM[D_n]]
        ihi = CV[F_ihi, :DIM[D_n]]
        spd = par[P_ISPD]
        for r in range(2 * n):
            s = 0.0
            for c in range(2 * n):
                s += Ad[r, c] * ZF[i, c]
            su = 0.0
            for c in range(n):
                su += Bd[r, c] * u_h[c]
            xs[r] = s + su
        for c in range(n):
            ZF[i, c] = min(max(xs[c], ilo[c]), ihi[c])
            ZF[i, n + c] = min(max(xs[n + c], -spd), spd)
    return ne


@njit(**JIT_INLINE)
def zi_cols(n_obs):
    """``ZI`` columns after the faces: interventions, intervened steps, controller inner steps,
    emergencies, guard fires, bound fallbacks, controller periods since the engagement."""
    b = 1 + n_obs
    return (b, b + 1, b + 2, b + 3, b + 4, b + 5, b + 6)


@njit(**JIT_INLINE)
def zb_cols(R):
    """``ZB`` columns after ``active``: step intervened, step engaged, step fallback, fresh."""
    return (R, R + 1, R + 2, R + 3)


@njit(**JIT)
def _rows_of_reference(CM, CV, CIM, CIV, DIM, i, u_h, pd_ref, vd_ref, ad_ref, has_ref, ZF, x_r, xr_d, xr_dd, wk):
    """(6) on every row, from the task's reference or the free-running intent
    ``M p_d'' + K p_d' + G p_d = u_h``."""
    n = DIM[D_n]
    R = DIM[D_R]
    S = CM[F_S, :DIM[D_R], :DIM[D_n]]
    T = CV[F_T, :DIM[D_R]]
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
        Km = CM[F_Km, :DIM[D_n], :DIM[D_n]]
        Gm = CM[F_Gm, :DIM[D_n], :DIM[D_n]]
        Minv = CM[F_Minv, :DIM[D_n], :DIM[D_n]]
        for c in range(n):
            pd[c] = ZF[i, c]
            vd[c] = ZF[i, n + c]
        for r in range(n):
            s1 = 0.0
            s2 = 0.0
            for c in range(n):
                s1 += Km[r, c] * vd[c]
                s2 += Gm[r, c] * pd[c]
            f[r] = (u_h[r] - s1) - s2
        for r in range(n):
            s = 0.0
            for c in range(n):
                s += Minv[r, c] * f[c]
            ad[r] = s
    for j in range(R):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for c in range(n):
            s0 += S[j, c] * pd[c]
            s1 += S[j, c] * vd[c]
            s2 += S[j, c] * ad[c]
        m[j] = s0 + T[j]
        md[j] = s1
        mdd[j] = s2
    _reference_rows(m, md, mdd, par[P_EPS], par[P_GAMMA], x_r, xr_d, xr_dd)


@njit(**JIT)
def _select_group(x, v, x_r, xr_d, danger, safe, active, gS, gSi, groups, member, group_ok, b2, rowc, n, R, G,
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
        L = _lyapunov(gS[gi * n : (gi + 1) * n], gSi[gi * n : (gi + 1) * n], xg, v, xrg, xrdg, rowc, wk[3 * n :])
        if L < best_L:
            best_L = L
            best_g = gi
    return best_g if best_g >= 0 else first


# -- output feedback: the observer (10), its bound and the innovation check -------------------------
@njit(**JIT)
def _observe(CM, CV, CIM, CIV, DIM, i, y, ZF, ZI, ZB, ZO, p_hat, v_c, e_p, x, xd, off, off_d, tp, tpi, rp, rpi, wk):
    r"""Close the previous period with the sample ``y`` (the innovation check, then
    ``x̂+ = Φ x̂ + W B_d u + W J_0 y_k + W J_1 y_{k+1}``), then the law's inputs: the estimate,
    ``p̂' = v̂ + L_1 e_p``, the rows tightened by ``E c`` (11), their offsets, and the
    certificate's budget (:mod:`.output_feedback`)."""
    n = DIM[D_n]
    R = DIM[D_R]
    n_obs = DIM[D_n_obs]
    n2 = 2 * n
    par = CV[F_par, :N_PAR]
    h = par[P_H]
    alpha, beta, floor = par[P_ALPHA], par[P_BETA], par[P_FLOOR]
    zf_u = 2 * n  # u_prev
    zb = zb_cols(R)
    zi = zi_cols(n_obs)
    # ZO: x_hat (2n), y_prev (n), t, e0_bound
    o_t = 3 * n
    o_e0 = 3 * n + 1
    if not ZB[i, zb[3]]:  # not fresh: the sample y closes the previous period
        Ad = CM[F_Ad, : 2 * DIM[D_n], : 2 * DIM[D_n]]
        Bd = CM[F_Bd, : 2 * DIM[D_n], :DIM[D_n]]
        nu = 0.0
        for r in range(n):
            s = 0.0
            for c in range(n2):
                s += Ad[r, c] * ZO[i, c]
            su = 0.0
            for c in range(n):
                su += Bd[r, c] * ZF[i, zf_u + c]
            nu = max(nu, abs(y[r] - (s + su)))
        nu_gain = CV[F_nu_gain, :DIM[D_n_nu]]
        k = min(int(np.rint(ZO[i, o_t] / h)), DIM[D_n_nu] - 1)
        gain = nu_gain[k]
        e0 = ZO[i, o_e0]
        E = alpha * math.exp(-beta * ZO[i, o_t]) * e0 + floor
        bound = min(CV[F_CAdp, :1][0] * E, gain * e0 + floor)
        if nu > bound * (1.0 + 1e-6) + 1e-12:
            raised = max(2.0 * e0, 2.0 * nu / gain)
            ZO[i, o_e0] = min(raised, par[P_E0CAP])
            ZI[i, zi[5]] += 1
            ZB[i, zb[2]] = True
        Phi = CM[F_Phi, : 2 * DIM[D_n], : 2 * DIM[D_n]]
        Gu = CM[F_Gu, : 2 * DIM[D_n], :DIM[D_n]]
        Gy0 = CM[F_Gy0, : 2 * DIM[D_n], :DIM[D_n]]
        Gy1 = CM[F_Gy1, : 2 * DIM[D_n], :DIM[D_n]]
        xn = wk[0:n2]
        for r in range(n2):
            s0 = 0.0
            for c in range(n2):
                s0 += Phi[r, c] * ZO[i, c]
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            for c in range(n):
                s1 += Gu[r, c] * ZF[i, zf_u + c]
                s2 += Gy0[r, c] * ZO[i, n2 + c]
                s3 += Gy1[r, c] * y[c]
            xn[r] = ((s0 + s1) + s2) + s3
        for r in range(n2):
            ZO[i, r] = xn[r]
        for c in range(n):
            ZO[i, n2 + c] = y[c]
        ZO[i, o_t] += h
    ZB[i, zb[3]] = False
    S = CM[F_S, :DIM[D_R], :DIM[D_n]]
    T = CV[F_T, :DIM[D_R]]
    cc = CV[F_c, :DIM[D_R]]
    L1 = CM[F_L1, :DIM[D_n], :DIM[D_n]]
    E = alpha * math.exp(-beta * ZO[i, o_t]) * ZO[i, o_e0] + floor
    for c in range(n):
        p_hat[c] = ZO[i, c]
        e_p[c] = y[c] - ZO[i, c]
    for r in range(n):
        s = 0.0
        for c in range(n):
            s += L1[r, c] * e_p[c]
        v_c[r] = ZO[i, n + r] + s
    ZF[i, 3 * n] = E
    for c in range(n):
        ZF[i, 3 * n + 1 + c] = e_p[c]
    for j in range(R):
        Ec = E * cc[j]
        s0 = 0.0
        s1 = 0.0
        for c in range(n):
            s0 += S[j, c] * p_hat[c]
            s1 += S[j, c] * v_c[c]
        x[j] = (s0 + T[j]) + Ec
        xd[j] = s1 - beta * Ec
        off[j] = -beta * Ec
        off_d[j] = beta * beta * Ec
        ZF[i, 4 * n + 1 + j] = x[j]
        ZF[i, 4 * n + 1 + R + j] = xd[j]
    # the certificate's budget on the declared bound
    t_ob = ZO[i, o_t]
    e0d = par[P_E0DECL]
    Ek = alpha * math.exp(-beta * t_ob) * e0d + floor
    En = alpha * math.exp(-beta * (t_ob + h)) * e0d + floor
    a_p = CV[F_a_p, :DIM[D_R]]
    a_pi = CV[F_a_pi, :DIM[D_R]]
    g_p = CV[F_g_p, :DIM[D_R]]
    g_pi = CV[F_g_pi, :DIM[D_R]]
    kap = CV[F_kappa, :DIM[D_R]]
    for j in range(R):
        tp[j] = a_p[j] * Ek + kap[j] * En
        tpi[j] = a_pi[j] * Ek + kap[j] * En
        rp[j] = kap[j] * (Ek - En) - g_p[j] * Ek
        rpi[j] = kap[j] * (Ek - En) - g_pi[j] * Ek


# -- the set's margin ----------------------------------------------------------------------------
@njit(**JIT)
def _margin(So, To, Oa, Oc, ob_owner, n_sobs, p):
    """``min_j -(s_j p + t_j)`` over the outer rows and, per obstacle, ``max_k (a_k p + c_k)``."""
    m_o, n = So.shape
    m_f = Oa.shape[0]
    worst = -INF
    for j in range(m_o):
        s = 0.0
        for c in range(n):
            s += So[j, c] * p[c]
        worst = max(worst, s + To[j])
    mg = -worst
    if n_sobs > 0:
        for k in range(n_sobs):
            out = -INF
            for j in range(m_f):
                if ob_owner[j] != k:
                    continue
                s = 0.0
                for c in range(n):
                    s += Oa[j, c] * p[c]
                out = max(out, s + Oc[j])
            mg = min(mg, out)
    return mg


# -- K inner periods of a batch of envs --------------------------------------------------------------
@njit(**JIT)
def step_envs(CM, CV, CIM, CIV, DIM, ZF, ZI, ZB, ZO, X, IO, AUX, EV, W, WB, WI, envs, K, has_noise, has_ref):
    r"""``K`` inner periods of the envs ``envs``: at each, the measurement (plus the sensor noise
    ``AUX[:, k, :dy]``), the law (none, state or output feedback), the actuator
    (``|u|_inf <= u_max``), the exact ZOH plant ``x+ = A_p x + B_p (u + d)``, the set's margin and
    the violation count; then the end-of-step region. ``IO`` holds the inputs (``u_h, d, t``)
    and receives the outputs (:func:`io_layout`), ``EV`` the events (``t, kind, group, rows``).
    """
    n = DIM[D_n]
    R = DIM[D_R]
    n_obs = DIM[D_n_obs]
    mode = DIM[D_mode]
    n2 = 2 * n
    par = CV[F_par, :N_PAR]
    Ap = CM[F_Ap, : 2 * DIM[D_n], : 2 * DIM[D_n]]
    Bp = CM[F_Bp, : 2 * DIM[D_n], :DIM[D_n]]
    h = par[P_H]
    u_max = par[P_UMAX]
    output = mode == MODE_OUTPUT
    dy = n if output else n2
    # IO columns
    c_uh, c_d, c_t = 0, n, 2 * n
    c_us = 2 * n + 1
    c_vi = 3 * n + 1
    c_mi = c_vi + 1
    c_au = c_vi + 2
    c_ls = c_vi + 3
    c_rg = c_ls + n2
    c_ne = c_rg + 1
    c_mg = c_rg + 2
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
    wk = W[o:]
    for j in range(R):
        off[j] = off_d[j] = tp[j] = tpi[j] = rp[j] = rpi[j] = 0.0
    wb = WB
    wi = WI
    S = CM[F_S, :DIM[D_R], :DIM[D_n]]
    T = CV[F_T, :DIM[D_R]]
    SD = CM[F_SD, :R, :n]
    Ad = CM[F_Ad, :n2, :n2]
    Bd = CM[F_Bd, :n2, :n]
    b1, delta = par[P_B1], par[P_DELTA]
    # the pass-through fast path (:func:`_passes`) on convex sets with the certificate; otherwise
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
            ZB[i, R] = ZB[i, R + 1] = ZB[i, R + 2] = False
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
                    for c in range(n):
                        s0 += S[j, c] * y[c]
                        s1 += S[j, c] * y[n + c]
                    x[j] = s0 + T[j]
                    xd[j] = s1
                if _passes(ZI[i, 0], fast_obs, x, xd, ZB[i], y, IO[i, c_uh : c_uh + n], S, T, SD, Ad, Bd, tp, tpi,
                           b1, delta, xn):
                    for c in range(n):
                        u[c] = IO[i, c_uh + c]
                    if same_model:
                        predicted = True
                        for c in range(n):
                            predicted = predicted and IO[i, c_d + c] == 0.0
                else:
                    ne = _law(CM, CV, CIM, CIV, DIM, i, t, y[:n], y[n:], x, xd, IO[i, c_uh : c_uh + n], pd_ref,
                              vd_ref, ad_ref, has_ref, y, tp, tpi, rp, rpi, output, off, off_d, v_hat, e_p, ZF, ZI, ZB,
                              EV, ne, u, wk, wb, wi)
            else:
                _observe(CM, CV, CIM, CIV, DIM, i, y[:n], ZF, ZI, ZB, ZO, p_hat, v_c, e_p, x, xd, off, off_d, tp, tpi, rp, rpi, wk)
                for c in range(n2):
                    ycert[c] = ZO[i, c]
                for c in range(n):
                    v_hat[c] = ZO[i, n + c]
                if _passes(ZI[i, 0], fast_obs, x, xd, ZB[i], ycert, IO[i, c_uh : c_uh + n], S, T, SD, Ad, Bd, tp, tpi,
                           b1, delta, xn):
                    for c in range(n):
                        u[c] = IO[i, c_uh + c]
                else:
                    ne = _law(CM, CV, CIM, CIV, DIM, i, t, p_hat, v_c, x, xd, IO[i, c_uh : c_uh + n], pd_ref,
                              vd_ref, ad_ref, has_ref, ycert, tp, tpi, rp, rpi, output, off, off_d, v_hat, e_p, ZF, ZI,
                              ZB, EV, ne, u, wk, wb, wi)
                for c in range(n):
                    ZF[i, 2 * n + c] = u[c]  # u_prev: what the observer integrates next period
            # the actuator, then the plant's exact ZOH
            for c in range(n):
                if u[c] != IO[i, c_uh + c]:
                    all_uh = False
                ua[c] = min(max(u[c], -u_max), u_max) if u_max < INF else u[c]
            if k == K - 1:
                for r in range(n2):
                    IO[i, c_ls + r] = X[i, r]
            if not predicted:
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
            mg = _margin(So, To, Oa, Oc, ob_owner, n_sobs, xn)
            if mg < 0.0:
                viol += 1
            min_inner = min(min_inner, mg)
        IO[i, c_t] = t
        IO[i, c_vi] = viol
        IO[i, c_mi] = min_inner
        IO[i, c_au] = 1.0 if all_uh else 0.0
        IO[i, c_ne] = ne
        if mode != MODE_NONE and ZB[i, R]:
            ZI[i, 2 + n_obs] += 1  # total_intervened_steps
        IO[i, c_mg] = _margin(So, To, Oa, Oc, ob_owner, n_sobs, X[i])
        # the region at the step's end (0 safe, 1 hysteresis, 2 danger)
        if mode == MODE_STATE:
            for c in range(n2):
                y[c] = X[i, c] + (AUX[i, K, c] if has_noise else 0.0)
            IO[i, c_rg] = _region_state(CM, CV, CIM, CIV, DIM, i, y, ZI, ZB, wk)
        elif mode == MODE_OUTPUT:
            active = ZB[i, 0:R]
            danger = False
            safe = True
            for j in range(R):
                xh = ZF[i, 4 * n + 1 + j]
                xhd = ZF[i, 4 * n + 1 + R + j]
                danger = danger or (_danger(xh, xhd, par[P_B1]) and active[j])
                safe = safe and (_safe(xh, xhd, par[P_B2]) or not active[j])
            IO[i, c_rg] = 2.0 if danger else (0.0 if safe else 1.0)
        else:
            IO[i, c_rg] = 0.0


@njit(**JIT)
def _region_state(CM, CV, CIM, CIV, DIM, i, y, ZI, ZB, wk):
    """Region of the state ``y`` on the faces ``y`` selects: danger if a row is in danger (5) or
    the state is not certified, safe if every row is safe and it is."""
    n = DIM[D_n]
    R = DIM[D_R]
    n_obs = DIM[D_n_obs]
    guard = DIM[D_guard] != 0
    S = CM[F_S, :DIM[D_R], :DIM[D_n]]
    T = CV[F_T, :DIM[D_R]]
    SD = CM[F_SD, :DIM[D_R], :DIM[D_n]]
    par = CV[F_par, :N_PAR]
    active = ZB[i, 0:R]
    x = wk[0:R]
    xd = wk[R : 2 * R]
    score = wk[2 * R : 3 * R]
    for j in range(R):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for c in range(n):
            s0 += S[j, c] * y[c]
            s1 += S[j, c] * y[n + c]
            s2 += SD[j, c] * y[n + c]
        x[j] = s0 + T[j]
        xd[j] = s1
        score[j] = max(x[j], s2 + x[j]) if guard else x[j]
    if n_obs > 0:
        owner = CIV[I_owner - NF, :DIM[D_R]]
        _select_faces(score, owner, ZI[i, 1 : 1 + n_obs], active, n_obs, par[P_HYST])
    danger = False
    safe = True
    worst = -INF
    for j in range(R):
        if not active[j]:
            continue
        danger = danger or _danger(x[j], xd[j], par[P_B1])
        safe = safe and _safe(x[j], xd[j], par[P_B2])
        worst = max(worst, score[j])
    if guard:
        cert = -worst >= par[P_DELTA]
        danger = danger or not cert
        safe = safe and cert
    return 2.0 if danger else (0.0 if safe else 1.0)


def warm_up() -> None:
    """Compile (or load from the cache) the kernels on a tiny problem of each mode."""
    from ..env import SafeShareEnv

    for name in ("state", "output"):
        from .base import make_filter

        env = SafeShareEnv()
        env.set_input_law(make_filter(name, env))
        env.reset(seed=0)
        env.step(np.zeros(2, dtype=np.float32))

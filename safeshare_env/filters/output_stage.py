r"""The pass-through stage of output feedback: plant and observer advanced together, per batch.

The output law's common case (:func:`.kernels._observe` then :func:`.kernels._passes`): the
operator in authority on a convex set, and at every inner period

1. the sample ``y_k = p_k`` closes the previous period: the innovation
   ``max |y_k - (A_d x̂ + B_d u)_p|`` within its bound (else the bound is raised: not this stage's
   case), then the exact discretised observer (10),
   ``x̂+ = Φ x̂ + W B_d u + W J_0 y_{k-1} + W J_1 y_k``;
2. the error bound ``E = α e^{-β t} e_0 + floor``, the estimate ``p̂``, ``p̂' = v̂ + L_1 e_p``,
   and the rows tightened by ``E c`` (11); no row in danger (5);
3. ``u_h``'s next state from ``x̂`` certified with the output budget (``t_p, t_π``), with room
   to spare;
4. the plant ``x+ = A_d x + B_d u_h`` (the law's model) and the margin.

The observer is linear, so the true state and the estimate advance side by side. An env whose
``K`` periods all pass is finished here with what :func:`.kernels.step_envs` writes (the law's
packed state, the kernels' outputs; the same products in the same order, so the same bits);
every other env (the controller in authority, a fresh episode, a raised bound, a period that does
not pass) is returned and stepped from its start by :func:`.kernels.step_envs`. Per env and
period one exponential: ``e^{-β t}`` at the period's end is the next period's at its start.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from numba import njit
from numpy.typing import NDArray

from . import kernels as kn
from .pass_stage import SingleEntry, io_columns

__all__ = ["OutputPassStage", "output_stage_kernel"]

_KERNELS: dict[tuple[int, int, int], Callable] = {}


def output_stage_kernel(n: int, R: int, m: int) -> Callable:
    """The output-feedback stage for ``n`` degrees of freedom, ``R`` law rows and ``m`` outer rows
    of the set, compiled (or loaded from the cache) once per size.

    ``stage(C, NU, X, IO, ZF, ZI, ZB, ZO, envs, K, wk, rest) -> n_rest`` with ``C`` the
    constants' array (:class:`OutputPassStage`), ``NU`` the innovation gains, ``X, IO`` as in
    :func:`.kernels.step_envs`, ``ZF, ZI, ZB, ZO`` the law's and the observer's packed state,
    ``wk`` a workspace of ``>= 9n + 2R`` floats and ``rest`` the envs left to
    :func:`.kernels.step_envs`.
    """
    key = (int(n), int(R), int(m))
    if key in _KERNELS:
        return _KERNELS[key]
    n2 = 2 * n
    # the constants' array
    o_A = 0
    o_B = o_A + n2 * n2
    o_Phi = o_B + n2 * n
    o_Gu = o_Phi + n2 * n2
    o_Gy0 = o_Gu + n2 * n
    o_Gy1 = o_Gy0 + n2 * n
    o_L1 = o_Gy1 + n2 * n
    o_S = o_L1 + n * n
    o_T = o_S + R * n
    o_SD = o_T + R
    o_c = o_SD + R * n
    o_ap = o_c + R
    o_api = o_ap + R
    o_kap = o_api + R
    o_So = o_kap + R
    o_To = o_So + m * n
    o_par = o_To + m  # b1, b2, lim, h, alpha, beta, floor, e0decl, CAd
    c_uh, c_t, c_us, c_vi, c_mi, c_au, c_ls, c_rg, c_ne, c_mg = io_columns(n)
    # ZF (kernels.zf_layout, output), ZO (kernels.zo_layout)
    f_u, f_E, f_ep, f_xh, f_xhd = 2 * n, 3 * n, 3 * n + 1, 4 * n + 1, 4 * n + 1 + R
    z_t, z_e0 = 3 * n, 3 * n + 1
    INF = math.inf

    @njit(**kn.JIT)
    def stage(C, NU, X, IO, ZF, ZI, ZB, ZO, envs, K, wk, rest):
        b1, b2, lim, h = C[o_par], C[o_par + 1], C[o_par + 2], C[o_par + 3]
        alpha, beta, floor, e0d, CAd = C[o_par + 4], C[o_par + 5], C[o_par + 6], C[o_par + 7], C[o_par + 8]
        n_nu = NU.shape[0]
        # per-env scratch (the law's stores are written only when the whole step passes)
        xs = wk[0:n2]  # the plant's state
        xh = wk[n2 : 2 * n2]  # the estimate x̂
        yp = wk[2 * n2 : 2 * n2 + n]  # the previous sample
        up = wk[2 * n2 + n : 2 * n2 + 2 * n]  # the input of the previous period
        xn = wk[2 * n2 + 2 * n : 3 * n2 + 2 * n]
        ep = wk[3 * n2 + 2 * n : 3 * n2 + 3 * n]  # e_p = y - p̂
        xr = wk[3 * n2 + 3 * n : 3 * n2 + 3 * n + R]  # the tightened rows x̂, x̂'
        xdr = wk[3 * n2 + 3 * n + R : 3 * n2 + 3 * n + 2 * R]
        uh = wk[3 * n2 + 3 * n + 2 * R : 3 * n2 + 4 * n + 2 * R]  # u_h
        vc = wk[3 * n2 + 4 * n + 2 * R : 3 * n2 + 5 * n + 2 * R]  # p̂' = v̂ + L_1 e_p
        xl = wk[3 * n2 + 5 * n + 2 * R : 4 * n2 + 5 * n + 2 * R]  # the state at the last period's start
        n_rest = 0
        for ii in range(envs.shape[0]):
            i = envs[ii]
            # the controller in authority, or a fresh episode (no period to close): the full law
            if ZI[i, 0] >= 0 or ZB[i, R + 3]:
                rest[n_rest] = i
                n_rest += 1
                continue
            for c in range(n2):
                xs[c] = X[i, c]
                xh[c] = ZO[i, c]
            for c in range(n):
                yp[c] = ZO[i, n2 + c]
                up[c] = ZF[i, f_u + c]
                uh[c] = IO[i, c_uh + c]
            t_ob = ZO[i, z_t]
            e0 = ZO[i, z_e0]
            good = True
            vi = 0
            m_in = INF
            mg = INF
            t = IO[i, c_t]
            E = 0.0
            ex_t = math.exp(-beta * t_ob)  # e^{-β t} at the period's start
            ex_n = math.exp(-beta * (t_ob + h))  # ... and at its end (the same argument as t_ob += h)
            for k in range(K):
                # 1. the innovation of the sample y = p, then the observer (10)
                nu = 0.0
                for r in range(n):
                    s = 0.0
                    for c in range(n2):
                        s += C[o_A + r * n2 + c] * xh[c]
                    su = 0.0
                    for c in range(n):
                        su += C[o_B + r * n + c] * up[c]
                    nu = max(nu, abs(xs[r] - (s + su)))
                gain = NU[min(int(np.rint(t_ob / h)), n_nu - 1)]
                E = alpha * ex_t * e0 + floor
                bound = min(CAd * E, gain * e0 + floor)
                if nu > bound * (1.0 + 1e-6) + 1e-12:  # the bound would be raised
                    good = False
                    break
                for r in range(n2):
                    s0 = 0.0
                    for c in range(n2):
                        s0 += C[o_Phi + r * n2 + c] * xh[c]
                    s1 = 0.0
                    s2 = 0.0
                    s3 = 0.0
                    for c in range(n):
                        s1 += C[o_Gu + r * n + c] * up[c]
                        s2 += C[o_Gy0 + r * n + c] * yp[c]
                        s3 += C[o_Gy1 + r * n + c] * xs[c]
                    xn[r] = ((s0 + s1) + s2) + s3
                for r in range(n2):
                    xh[r] = xn[r]
                for c in range(n):
                    yp[c] = xs[c]
                t_ob += h
                # 2. the bound, the estimate, p̂' = v̂ + L_1 e_p, the rows tightened by E c (11)
                E = alpha * ex_n * e0 + floor
                for c in range(n):
                    ep[c] = xs[c] - xh[c]
                for r in range(n):
                    lv = 0.0
                    for c in range(n):
                        lv += C[o_L1 + r * n + c] * ep[c]
                    vc[r] = xh[n + r] + lv
                for j in range(R):
                    Ec = E * C[o_c + j]
                    s0 = 0.0
                    s1 = 0.0
                    for c in range(n):
                        s0 += C[o_S + j * n + c] * xh[c]
                        s1 += C[o_S + j * n + c] * vc[c]
                    xr[j] = (s0 + C[o_T + j]) + Ec
                    xdr[j] = s1 - beta * Ec
                    if ZB[i, j] and kn._danger(xr[j], xdr[j], b1):
                        good = False
                # 3. u_h's next state from x̂, certified with the output budget (t_p, t_π)
                Ek = alpha * ex_n * e0d + floor
                ex_nn = math.exp(-beta * (t_ob + h))
                En = alpha * ex_nn * e0d + floor
                for r in range(n2):
                    s = 0.0
                    for c in range(n2):
                        s += C[o_A + r * n2 + c] * xh[c]
                    su = 0.0
                    for c in range(n):
                        su += C[o_B + r * n + c] * uh[c]
                    xn[r] = s + su
                for j in range(R):
                    xp = 0.0
                    for c in range(n):
                        xp += C[o_S + j * n + c] * xn[c]
                    xp += C[o_T + j]
                    xpi = 0.0
                    for c in range(n):
                        xpi += C[o_SD + j * n + c] * xn[n + c]
                    xpi += xp
                    tp = C[o_ap + j] * Ek + C[o_kap + j] * En
                    tpi = C[o_api + j] * Ek + C[o_kap + j] * En
                    if ZB[i, j] and not max(xp + tp, xpi + tpi) <= lim:
                        good = False
                if not good:
                    break
                ex_t = ex_n
                ex_n = ex_nn
                # 4. the plant under u_h (the law's model), the margin, the violation count
                for c in range(n):
                    up[c] = uh[c]
                if k == K - 1:
                    for r in range(n2):
                        xl[r] = xs[r]
                for r in range(n2):
                    s = 0.0
                    for c in range(n2):
                        s += C[o_A + r * n2 + c] * xs[c]
                    su = 0.0
                    for c in range(n):
                        su += C[o_B + r * n + c] * (up[c] + 0.0)
                    xn[r] = s + su
                for r in range(n2):
                    xs[r] = xn[r]
                worst = -INF
                for j in range(m):
                    s = 0.0
                    for c in range(n):
                        s += C[o_So + j * n + c] * xs[c]
                    worst = max(worst, s + C[o_To + j])
                mg = -worst
                if mg < 0.0:
                    vi += 1
                m_in = min(m_in, mg)
                t += h
            if not good:
                rest[n_rest] = i
                n_rest += 1
                continue
            # commit: the plant, the observer, the law's step info, the kernels' outputs
            for c in range(n2):
                X[i, c] = xs[c]
                ZO[i, c] = xh[c]
            for c in range(n):
                ZO[i, n2 + c] = yp[c]
                ZF[i, f_u + c] = up[c]
                ZF[i, f_ep + c] = ep[c]
            ZO[i, z_t] = t_ob
            ZF[i, f_E] = E
            danger = False
            safe = True
            for j in range(R):
                ZF[i, f_xh + j] = xr[j]
                ZF[i, f_xhd + j] = xdr[j]
                danger = danger or (kn._danger(xr[j], xdr[j], b1) and ZB[i, j])
                safe = safe and (kn._safe(xr[j], xdr[j], b2) or not ZB[i, j])
            ZB[i, R] = ZB[i, R + 1] = ZB[i, R + 2] = False  # no intervention, engagement, fallback
            for c in range(n):
                su = 0.0
                for k in range(K):  # summed as step_envs sums it (the same bits)
                    su += up[c]
                IO[i, c_us + c] = su
            IO[i, c_t] = t
            IO[i, c_vi] = vi
            IO[i, c_mi] = m_in
            IO[i, c_au] = 1.0
            IO[i, c_ne] = 0.0
            IO[i, c_mg] = mg
            for r in range(n2):
                IO[i, c_ls + r] = xl[r]
            IO[i, c_rg] = 2.0 if danger else (0.0 if safe else 1.0)
        return n_rest

    _KERNELS[key] = stage
    return stage


class OutputPassStage(SingleEntry):
    """:func:`output_stage_kernel` bound to one :class:`~.compiled.CompiledStep` (module
    docstring); :meth:`build` gives None where it does not apply."""

    def __init__(self, step: Any, env: Any, law: Any) -> None:
        n, R, m = env.n, len(law.S), env.set.outer.m
        ob = law.observer
        self.kernel = output_stage_kernel(n, R, m)
        parts = [
            law._Ad, law._Bd, ob.Phi, ob._Gu_T.T, ob._Gy0_T.T, ob._Gy1_T.T, ob.L1, law.S, law.T, law.cert.SD, law.c,
            law._a_p, law._a_pi, law.kappa, env.set.outer.S, env.set.outer.T,
            [law.b1, law.b2, -law.delta * (1.0 + 1e-6), env.control_dt, ob.alpha, ob.beta, ob.floor,
             law.initial_error_bound, law._CAd_norm],
        ]
        # an array, not a tuple: the per-env loop indexes it at run time (a tuple would spill)
        self.constants = np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts])
        self.NU = np.ascontiguousarray(law._nu_gain, dtype=np.float64)
        self.step = step
        self.law = law
        self.rest = np.zeros(step.num_envs, dtype=np.int64)
        self.wk = np.zeros(4 * 2 * n + 5 * n + 2 * R + 4)

    @classmethod
    def build(cls, step: Any, env: Any, law: Any) -> "OutputPassStage | None":
        """The stage for an output-feedback ``law`` with the certificate on a convex set, the
        law's model equal to the plant, no actuator limit; else None."""
        same_model = np.array_equal(env._Ad, law._Ad) and np.array_equal(env._Bd, law._Bd)
        if env.u_max is not None or env.set.obstacles or law._obstacle_rows or not law._guard or not same_model:
            return None
        return cls(step, env, law)

    def run(self, X: NDArray, envs: NDArray) -> NDArray:
        """Finish the envs ``envs`` whose whole step passes; the others' indices (a view)."""
        s = self.step
        k = self.kernel(self.constants, self.NU, X, s.IO, s.ZF, s.ZI, s.ZB, s.ZO, envs, s.K, self.wk, self.rest)
        return self.rest[:k]

    def _arguments(self) -> tuple[tuple, tuple]:
        """The kernel's arguments before and after ``X``, for all the envs (:class:`.pass_stage.SingleEntry`)."""
        s = self.step
        return (self.constants, self.NU), (s.IO, s.ZF, s.ZI, s.ZB, s.ZO, s.all_envs, s.K, self.wk, self.rest)

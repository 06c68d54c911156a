r"""The pass-through stage of output feedback: plant and observer advanced together, per batch.

The output law's common case (:func:`.observer.observe_period` then :func:`.certificate.passes_through`): the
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
``K`` periods all pass is finished here with what :func:`.step.step_envs` writes (the law's
packed state, the kernels' outputs; the same products in the same order, so the same bits);
every other env (the controller in authority, a fresh episode, a raised bound, a period that does
not pass) is returned and stepped from its start by :func:`.step.step_envs`. Per env and
period one exponential: ``e^{-β t}`` at the period's end is the next period's at its start.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from numba import njit
from numpy.typing import NDArray

from .._jit import vectorize_compiles
from .entry import SingleEntry
from .layout import JIT, report_estimate, report_info, starts
from .observer import period_index
from .regions import region_code, row_in_danger, row_safe
from .rows import dot_flat, outer_margin_flat, row_and_stop_flat, zoh_step_flat

__all__ = ["OutputPassStage", "output_stage_kernel"]

_KERNELS: dict[tuple[int, int, int], Callable] = {}


def output_stage_kernel(n: int, R: int, m: int) -> Callable:
    """The output-feedback stage for ``n`` degrees of freedom, ``R`` law rows and ``m`` outer rows
    of the set, compiled (or loaded from the cache) once per size.

    ``stage(C, NU, X, IO, ZF, ZI, ZB, ZO, envs, K, Z, rest, cand) -> n_rest`` with ``C`` the
    constants' array (:class:`OutputPassStage`), ``NU`` the innovation gains, ``X, IO`` as
    in :func:`.step.step_envs`, ``ZF, ZI, ZB, ZO`` the law's and the observer's packed state,
    ``Z`` ``(width, >= N)`` (the rows of the ``ostage_Z`` table of :mod:`.layout`; C-ordered for
    a batch, F-ordered for the single env: :class:`OutputPassStage`) a workspace,
    ``rest`` ``(N,)`` receives the envs left to :func:`.step.step_envs` and ``cand`` ``(N,)`` is a
    workspace (the candidates).

    Period by period (the outer loop), every candidate env through all ``K`` periods (one that
    fails a test is returned at the end, its scratch values unused). The workspace holds each
    quantity in a row, the candidates along it, and each part of a period is a loop of its own
    over the candidates, straight-line code per env (the small loops unroll, the tests are
    selects): LLVM vectorises those loops, four envs per instruction, given the run-time checks
    that the rows do not overlap (:func:`.._jit.vectorize_compiles`). Two things keep such a loop
    scalar, so neither is in one: a branch (the last period's copy of the plant's start is a loop
    of its own) and a row read on one side of a select only (``W[q, w_ok]`` is read first: read in
    the select alone it became a second access to the row it writes, whose run-time check of that
    row against itself always fails). The exponentials and the innovation's gain go in a scalar
    loop of their own: ``e^{-β t}`` and the gain are computed once per run of envs at the same
    observer time (the same argument, the same bits), so envs reset together share them; at worst
    one of each per env and period. Each period's ``u`` is summed in the plant's loop, as
    :func:`.step.step_envs` sums it. docs/performance.md has the measurements.
    """
    key = (int(n), int(R), int(m))
    if key in _KERNELS:
        return _KERNELS[key]
    n2 = 2 * n
    oc = starts("ostage_C", n=n, R=R, m=m)  # the constants' array
    o_A, o_B, o_Phi, o_Gu, o_Gy0, o_Gy1, o_L1, o_S, o_T, o_SD, o_c, o_ap, o_api, o_kap, o_So, o_To = (
        oc[k] for k in ("A", "B", "Phi", "Gu", "Gy0", "Gy1", "L1", "S", "T", "SD", "c", "a_p", "a_pi", "kappa", "So",
                        "To"))
    o_par = oc["b1"]  # b1, b2, lim, h, alpha, beta, floor, e0decl, CAd
    io = starts("IO", n=n)
    c_uh, c_t, c_us, c_vi, c_mi, c_au, c_ls, c_rg, c_ne, c_mg = (
        io[k] for k in ("u_h", "t", "u_sum", "viol", "min_inner", "all_uh", "law_state", "region", "n_events",
                        "margin"))
    zf, zo = starts("ZF", n=n, R=R), starts("ZO", n=n)
    f_u, f_E, f_ep, f_xh, f_xhd = zf["u_prev"], zf["E"], zf["e_p"], zf["xh"], zf["xhd"]
    z_x, z_y, z_t, z_e0 = zo["x_hat"], zo["y_prev"], zo["t"], zo["e0_bound"]
    zi, zb = starts("ZI", n_obs=0), starts("ZB", R=R)
    z_auth, z_act, z_fresh = zi["authority"], zb["active"], zb["fresh"]
    z_iv, z_en, z_fb = zb["step_intervened"], zb["step_engaged"], zb["step_fallback"]
    zl = starts("ostage_Z", n=n, R=R)  # the workspace's columns
    w_xs, w_xh, w_xl, w_xn, w_yp, w_up, w_uh, w_ep, w_vc, w_xr, w_xdr, w_act = (
        zl[k] for k in ("xs", "xh", "xl", "xn", "yp", "up", "uh", "ep", "vc", "xr", "xdr", "act"))
    w_tob, w_e0, w_ok, w_vi, w_mi, w_mg, w_t, w_E, w_ex0, w_ex1, w_ex2, w_bd, w_gain, w_us = (
        zl[k] for k in ("tob", "e0", "ok", "vi", "mi", "mg", "t", "E", "ex0", "ex1", "ex2", "bd", "gain", "us"))
    INF = math.inf

    @njit(**JIT)
    def stage(C, NU, X, IO, ZF, ZI, ZB, ZO, envs, K, Z, rest, cand):
        b1, b2, lim, h = C[o_par], C[o_par + 1], C[o_par + 2], C[o_par + 3]
        alpha, beta, floor, e0d, CAd = C[o_par + 4], C[o_par + 5], C[o_par + 6], C[o_par + 7], C[o_par + 8]
        n_nu = NU.shape[0]
        W = Z.T  # the workspace read as W[q, w] (its rows the quantities, the candidates along each)
        # gather the candidates: the operator in authority, a period to close (not a fresh episode)
        n_rest = 0
        nc = 0
        for ii in range(envs.shape[0]):
            i = envs[ii]
            # the controller in authority, a fresh episode, or a raised bound (its tightening: observe_period)
            if ZI[i, z_auth] >= 0 or ZB[i, z_fresh] or ZO[i, z_e0] != e0d:
                rest[n_rest] = i
                n_rest += 1
                continue
            q = nc
            cand[q] = i
            nc += 1
            for c in range(n2):
                W[q, w_xs + c] = X[i, c]
                W[q, w_xh + c] = ZO[i, z_x + c]
            for c in range(n):
                W[q, w_yp + c] = ZO[i, z_y + c]
                W[q, w_up + c] = ZF[i, f_u + c]
                W[q, w_uh + c] = IO[i, c_uh + c]
                W[q, w_us + c] = 0.0
            for j in range(R):
                W[q, w_act + j] = 1.0 if ZB[i, z_act + j] else 0.0
            W[q, w_tob] = ZO[i, z_t]
            W[q, w_e0] = ZO[i, z_e0]
            W[q, w_ok] = 1.0
            W[q, w_vi] = 0.0
            W[q, w_mi] = INF
            W[q, w_t] = IO[i, c_t]
        # e^{-β t} at the first period's start and end (the same argument as t_ob += h)
        last, val0, val1 = math.nan, 0.0, 0.0
        for q in range(nc):
            if not W[q, w_tob] == last:
                last = W[q, w_tob]
                val0 = math.exp(-beta * last)
                val1 = math.exp(-beta * (last + h))
            W[q, w_ex0] = val0
            W[q, w_ex1] = val1
        for k in range(K):
            # e^{-β (t_ob + h)} after this period's t_ob += h, for the next period's budget, and the
            # innovation's gain at this period (looked up by the period's index), once per run of
            # envs at the same observer time
            last, val = math.nan, 0.0
            last_t, gain = math.nan, 0.0
            for q in range(nc):
                t_ob = W[q, w_tob]
                tn = t_ob + h
                if not tn == last:
                    last = tn
                    val = math.exp(-beta * (tn + h))
                W[q, w_ex2] = val
                if not t_ob == last_t:
                    last_t = t_ob
                    gain = NU[period_index(t_ob, h, n_nu)]
                W[q, w_gain] = gain
            # the innovation's bound at this period
            for q in range(nc):
                E = alpha * W[q, w_ex0] * W[q, w_e0] + floor
                W[q, w_bd] = min(CAd * E, W[q, w_gain] * W[q, w_e0] + floor)
            # 1. the innovation of the sample y = p within its bound (else the bound would be raised)
            for q in range(nc):
                good = W[q, w_ok]  # read first: a read only on one side of the select keeps the loop scalar
                nu = 0.0
                for r in range(n):
                    xh_next = dot_flat(C, o_A + r * n2, W, q, w_xh, n2) + dot_flat(C, o_B + r * n, W, q, w_up, n)
                    d = abs(W[q, w_xs + r] - xh_next)
                    nu = d if d > nu else nu  # max(nu, d), as a select
                W[q, w_ok] = 0.0 if nu > W[q, w_bd] * (1.0 + 1e-6) + 1e-12 else good
            # ... then the observer (10)
            for q in range(nc):
                for r in range(n2):
                    W[q, w_xn + r] = ((dot_flat(C, o_Phi + r * n2, W, q, w_xh, n2) + dot_flat(C, o_Gu + r * n, W, q, w_up, n))
                                      + dot_flat(C, o_Gy0 + r * n, W, q, w_yp, n)) + dot_flat(C, o_Gy1 + r * n, W, q, w_xs, n)
            # 2. the bound, the estimate, p̂' = v̂ + L_1 e_p ...
            for q in range(nc):
                for r in range(n2):
                    W[q, w_xh + r] = W[q, w_xn + r]
                for c in range(n):
                    W[q, w_yp + c] = W[q, w_xs + c]
                W[q, w_tob] += h
                W[q, w_E] = alpha * W[q, w_ex1] * W[q, w_e0] + floor
                for c in range(n):
                    W[q, w_ep + c] = W[q, w_xs + c] - W[q, w_xh + c]
                for r in range(n):
                    W[q, w_vc + r] = W[q, w_xh + n + r] + dot_flat(C, o_L1 + r * n, W, q, w_ep, n)
            # ... and the rows tightened by E c (11): none in danger (5)
            for q in range(nc):
                good = W[q, w_ok]
                E = W[q, w_E]
                for j in range(R):
                    Ec = E * C[o_c + j]
                    x = (dot_flat(C, o_S + j * n, W, q, w_xh, n) + C[o_T + j]) + Ec
                    xd = dot_flat(C, o_S + j * n, W, q, w_vc, n) - beta * Ec
                    W[q, w_xr + j] = x
                    W[q, w_xdr + j] = xd
                    good = 0.0 if (W[q, w_act + j] > 0.0) & row_in_danger(x, xd, b1) else good
                W[q, w_ok] = good
            # 3. u_h's next state from x̂, certified with the output budget (t_p, t_π)
            for q in range(nc):
                good = W[q, w_ok]
                Ek = alpha * W[q, w_ex1] * e0d + floor
                En = alpha * W[q, w_ex2] * e0d + floor
                zoh_step_flat(C, o_A, o_B, W, q, w_xh, W, w_uh, W, w_xn, n)
                for j in range(R):
                    xp, xpi = row_and_stop_flat(C, o_S, o_T, o_SD, j, W, q, w_xn, n)
                    tp = C[o_ap + j] * Ek + C[o_kap + j] * En
                    tpi = C[o_api + j] * Ek + C[o_kap + j] * En
                    # max(xp + tp, xpi + tpi) <= lim on an active row, as a select
                    good = 0.0 if (W[q, w_act + j] > 0.0) & (not ((xp + tp <= lim) & (xpi + tpi <= lim))) else good
                W[q, w_ok] = good
                W[q, w_ex0] = W[q, w_ex1]
                W[q, w_ex1] = W[q, w_ex2]
            # 4. the plant under u_h (the law's model), the margin, the violation count (the last
            # period's start kept first, in a loop of its own: a branch inside keeps the loop scalar)
            if k == K - 1:
                for q in range(nc):
                    for r in range(n2):
                        W[q, w_xl + r] = W[q, w_xs + r]
            for q in range(nc):
                for c in range(n):
                    W[q, w_up + c] = W[q, w_uh + c]
                    W[q, w_us + c] += W[q, w_uh + c]  # summed period by period, as step_envs sums it
                zoh_step_flat(C, o_A, o_B, W, q, w_xs, W, w_up, W, w_xn, n)
                for r in range(n2):
                    W[q, w_xs + r] = W[q, w_xn + r]
                mg = outer_margin_flat(C, o_So, o_To, m, W, q, w_xs, n)
                W[q, w_mg] = mg
                W[q, w_vi] += 1.0 if mg < 0.0 else 0.0
                W[q, w_mi] = mg if mg < W[q, w_mi] else W[q, w_mi]
                W[q, w_t] += h
        # commit the candidates whose K periods all passed: the plant, the observer, the law's
        # step info, the kernels' outputs; the others go to the full kernel from their start
        for q in range(nc):
            i = cand[q]
            if not W[q, w_ok] > 0.0:
                rest[n_rest] = i
                n_rest += 1
                continue
            for c in range(n2):
                X[i, c] = W[q, w_xs + c]
                ZO[i, z_x + c] = W[q, w_xh + c]
            for c in range(n):
                ZO[i, z_y + c] = W[q, w_yp + c]
                ZF[i, f_u + c] = W[q, w_up + c]
                ZF[i, f_ep + c] = W[q, w_ep + c]
            ZO[i, z_t] = W[q, w_tob]
            ZF[i, f_E] = W[q, w_E]
            danger = False
            safe = True
            for j in range(R):
                x = W[q, w_xr + j]
                xd = W[q, w_xdr + j]
                ZF[i, f_xh + j] = x
                ZF[i, f_xhd + j] = xd
                danger = danger or (row_in_danger(x, xd, b1) and ZB[i, z_act + j])
                safe = safe and (row_safe(x, xd, b2) or not ZB[i, z_act + j])
            ZB[i, z_iv] = ZB[i, z_en] = ZB[i, z_fb] = False  # no intervention, engagement, fallback
            report_info(IO, i, ZI, ZB, n, R, 0)  # (a convex set: no obstacle faces)
            for c in range(n):
                IO[i, c_us + c] = W[q, w_us + c]
            IO[i, c_t] = W[q, w_t]
            IO[i, c_vi] = W[q, w_vi]
            IO[i, c_mi] = W[q, w_mi]
            IO[i, c_au] = 1.0
            IO[i, c_ne] = 0.0
            IO[i, c_mg] = W[q, w_mg]
            for r in range(n2):
                IO[i, c_ls + r] = W[q, w_xl + r]
            IO[i, c_rg] = region_code(danger, safe)
            report_estimate(IO, i, ZO, ZF, ZB, ZI, n, R, 0)
        return n_rest

    # the batch's overload (its workspace C-ordered) with its loops vectorised
    z_arg = getattr(stage, "py_func", stage).__code__.co_varnames.index("Z")
    _KERNELS[key] = vectorize_compiles(stage, lambda types: getattr(types[z_arg], "layout", "") == "C")
    return _KERNELS[key]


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
        # an array, not a tuple: the loops are too long for LLVM to unroll, and a tuple indexed at
        # run time is copied per access (docs/performance.md, the stages' layout)
        self.constants = np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts])
        self.NU = np.ascontiguousarray(law._nu_gain, dtype=np.float64)
        self.step = step
        self.law = law
        N = step.num_envs
        self.rest = np.zeros(N, dtype=np.int64)
        self.cand = np.zeros(N, dtype=np.int64)
        width = starts("ostage_Z", n=n, R=R)["_width"]
        if N == 1:
            # the single env: its scratch in one row (``Z`` F-ordered, ``Z.T`` C-ordered rows; two
            # columns, as one would be C-ordered too), an overload of its own compiled as numba
            # compiles any: one env per loop, where the vector versions' set-up (their overlap
            # checks) costs more than the loops (docs/performance.md, the stages' layout)
            self.Z = np.zeros((2, width)).T
        else:
            # each quantity a row, the candidates along it, so that the loops over them vectorise
            # (:func:`.._jit.vectorize_compiles`); rows padded by 16 floats, as the state stage's
            # (rows 8 kB apart share their L1 cache sets)
            self.Z = np.zeros((width, N + 16))
        self._size = (n, R, m)

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state.pop("kernel", None)  # rebuilt from its factory (a pickled dispatcher loses its compile hook)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.kernel = output_stage_kernel(*self._size)

    @classmethod
    def build(cls, step: Any, env: Any, law: Any) -> "OutputPassStage | None":
        """The stage for an output-feedback ``law`` with the certificate on a convex set, the
        law's model equal to the plant, no actuator limit (plant or law); else None."""
        same_model = np.array_equal(env._Ad, law._Ad) and np.array_equal(env._Bd, law._Bd)
        if (env.u_max is not None or law.u_max is not None or env.set.obstacles or law._obstacle_rows
                or not law._guard or not same_model or law.tube is not None):
            return None
        return cls(step, env, law)

    def run(self, X: NDArray, envs: NDArray) -> NDArray:
        """Finish the envs ``envs`` whose whole step passes; the others' indices (a view)."""
        s = self.step
        k = self.kernel(self.constants, self.NU, X, s.IO, s.ZF, s.ZI, s.ZB, s.ZO, envs, s.K, self.Z, self.rest, self.cand)
        return self.rest[:k]

    def _arguments(self) -> tuple[tuple, tuple]:
        """The kernel's arguments before and after ``X``, for all the envs (:class:`.entry.SingleEntry`)."""
        s = self.step
        return (self.constants, self.NU), (s.IO, s.ZF, s.ZI, s.ZB, s.ZO, s.all_envs, s.K, self.Z, self.rest, self.cand)

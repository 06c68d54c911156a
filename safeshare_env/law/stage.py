r"""The pass-through stage: the law's common case for a whole batch, as a structure of arrays.

While the operator holds authority on a convex set and nothing else acts on the plant (the law's
own model, no sensor noise, no disturbance, no actuator limit), the law's decision at each inner
period is :func:`.certificate.passes_through`: no row in danger (5) at the measured state ``x_k``, and the
next state ``x_{k+1} = A_d x_k + B_d u_h`` certified with room to spare (the first test of
:func:`.certificate.certified_limit`: every row of ``p`` and of the stopping point ``π = p + D p'`` within
``-δ (1 + 1e-6)``). When all ``K`` periods of an operator step pass, the plant just integrates
``u_h`` and the law's state does not change.

:func:`stage_kernel` compiles that test for one problem size ``(n, R, m)``, frozen in a closure
(numba keys its cache by the closure's values), so that every small loop unrolls and the loop
over envs vectorises: period by period, envs along
contiguous rows (``x[c, i]``), with the same products in the same order as
:func:`.step.step_envs` (so the same bits). An env whose ``K`` periods all pass is finished
there -- state, margins, violation count, ``u_s = u_h``, the end region -- with the outputs
:func:`.step.step_envs` would write; every other env (the controller in authority, or a period
that does not pass) is returned, to be stepped by :func:`.step.step_envs` from its start, which
decides every period in full. So this stage never decides anything the law does not: it only
skips, in bulk, the periods the law passes. Unfiltered (``R = 0``), every env passes.
"""

from __future__ import annotations

import copy
import math
from typing import Any, Callable

import numpy as np
from numba import njit
from numpy.typing import NDArray

from .entry import SingleEntry
from .layout import JIT, report_info, starts
from .regions import region_code, row_in_danger, row_safe
from .rows import dot_flat, outer_margin_flat, row_and_stop_flat, zoh_step_flat

__all__ = ["PassStage", "stage_kernel"]

_KERNELS: dict[tuple[int, int, int], Callable] = {}


def stage_kernel(n: int, R: int, m: int) -> Callable:
    r"""The pass-through stage for ``n`` degrees of freedom, ``R`` law rows (0: unfiltered) and
    ``m`` outer rows of the set (the margin), compiled (or loaded from the cache) once per size.

    The kernel ``stage(C, FB, X, IO, ZI, ZB, envs, K, Z, rest) -> n_rest``:

    - ``C``: the constants as one array (:class:`PassStage`):
      ``A_d, B_d`` (row major), then
      ``S, T, S D`` (filtered), the set's outer rows ``S_o, T_o``, and ``b1, lim, h, b2, delta``;
    - ``FB`` ``(2, R, 3n)``: the far test's bounds (:meth:`PassStage.far_bounds`);
    - ``X`` ``(N, 2n)``: the states, updated in place for the envs finished here;
    - ``IO``: the kernels' step inputs (``u_h``, ``t``) and outputs (the ``IO`` store of :mod:`.layout`),
      written for the finished envs (``law_state`` excepted: read under output feedback only,
      whose stage writes it);
    - ``ZI, ZB``: the law's int and bool state (authority; active rows; step flags);
    - ``envs``: the envs to step; ``Z`` ``(rows, >= N)`` (the ``stage_Z`` rows of :mod:`.layout`):
      workspace; ``rest`` ``(N,)`` receives the envs left to :func:`.step.step_envs`.
    """
    key = (int(n), int(R), int(m))
    if key in _KERNELS:
        return _KERNELS[key]
    n2 = 2 * n
    filtered = R > 0
    oc = starts("stage_C", n=n, R=R, m=m)  # offsets in the constants' array
    o_A, o_B, o_S, o_T, o_SD, o_So, o_To = (oc[k] for k in ("A", "B", "S", "T", "SD", "So", "To"))
    o_b1, o_lim, o_h, o_b2, o_dl = (oc[k] for k in ("b1", "lim", "h", "b2", "delta"))
    io = starts("IO", n=n)
    c_uh, c_t, c_us, c_vi, c_mi, c_au, c_rg, c_ne, c_mg = (
        io[k] for k in ("u_h", "t", "u_sum", "viol", "min_inner", "all_uh", "region", "n_events", "margin"))
    zi, zb = starts("ZI", n_obs=0), starts("ZB", R=R)
    z_auth, z_act, z_iv, z_en, z_fb = zi["authority"], zb["active"], zb["step_intervened"], zb["step_engaged"], zb[
        "step_fallback"]
    zw = starts("stage_Z", n=n)  # workspace rows
    z_xa, z_xb, z_u, z_ok, z_vi, z_mi, z_t = (zw[k] for k in ("xa", "xb", "u", "ok", "viol", "mi", "t"))
    INF = math.inf

    @njit(**JIT)
    def stage(C, FB, X, IO, ZI, ZB, envs, K, Z, rest):
        ne = envs.shape[0]
        b1, lim, h, b2, delta = C[o_b1], C[o_lim], C[o_h], C[o_b2], C[o_dl]
        # the workspace holds each quantity by row, the envs along it (contiguous: the loops over
        # envs vectorise); the helpers of :mod:`.rows` read it through the transposes, env by env
        xa = Z[z_xa : z_xa + n2]
        xb = Z[z_xb : z_xb + n2]
        u = Z[z_u : z_u + n]
        xaT, xbT, uT = xa.T, xb.T, u.T
        ok = Z[z_ok]
        viol = Z[z_vi]
        mi = Z[z_mi]
        tt = Z[z_t]
        # gather the start states and inputs; an env under the controller is not a candidate
        for ii in range(ne):
            i = envs[ii]
            for c in range(n2):
                xa[c, ii] = X[i, c]
            for c in range(n):
                u[c, ii] = IO[i, c_uh + c]
            ok[ii] = 1.0 if (not filtered or ZI[i, z_auth] < 0) else 0.0
            viol[ii] = 0.0
            mi[ii] = INF
            tt[ii] = IO[i, c_t]
        # the per-period tests are skipped if every candidate is far from every wall for the whole
        # step (:meth:`PassStage.far_bounds`: the single env's common case); the search stops at
        # the first candidate that is not (a batch's common case)
        any_near = False
        if filtered:
            for ii in range(ne):
                if not ok[ii] > 0.0:
                    continue
                za = 1.0
                for c in range(n2):
                    za += abs(xa[c, ii])
                for c in range(n):
                    za += abs(u[c, ii])
                slack = 1e-9 * za
                far = True
                for j in range(R):
                    x0, pi0 = row_and_stop_flat(C, o_S, o_T, o_SD, j, xaT, ii, 0, n)
                    bx = 0.0
                    bp = 0.0
                    for c in range(n2):
                        bx += FB[0, j, c] * abs(xa[c, ii])
                        bp += FB[1, j, c] * abs(xa[c, ii])
                    for c in range(n):
                        bx += FB[0, j, n2 + c] * abs(u[c, ii])
                        bp += FB[1, j, n2 + c] * abs(u[c, ii])
                    far = far & (x0 + bx + slack < -b1) & (pi0 + bp + slack <= lim)
                if not far:
                    any_near = True
                    break
        for k in range(K):
            src = xaT if k % 2 == 0 else xbT
            dst = xbT if k % 2 == 0 else xaT
            # the next state A_d x_k + B_d u_h (the plant: the law's own model)
            for ii in range(ne):
                zoh_step_flat(C, o_A, o_B, src, ii, 0, uT, 0, dst, 0, n)
            if any_near:
                # the law's tests, for every env as straight-line code (each row's verdict a 0/1
                # float, the period's the max: the loop over envs vectorises); an env not a
                # candidate (ok = 0) stays so, and a far one passes them
                for ii in range(ne):
                    bad = 0.0
                    for j in range(R):
                        # (5) at the measured state x_k: no row in danger
                        x = dot_flat(C, o_S + j * n, src, ii, 0, n) + C[o_T + j]
                        danger = 1.0 if row_in_danger(x, dot_flat(C, o_S + j * n, src, ii, n, n), b1) else 0.0
                        # x_{k+1} certified with room to spare: rows of p and of π within lim
                        xp, xpi = row_and_stop_flat(C, o_S, o_T, o_SD, j, dst, ii, 0, n)
                        uncertified = 0.0 if (xp <= lim) & (xpi <= lim) else 1.0
                        bad = max(bad, max(danger, uncertified))
                    ok[ii] = ok[ii] * (1.0 - bad)
            # the set's margin and the violation count
            for ii in range(ne):
                mg = outer_margin_flat(C, o_So, o_To, m, dst, ii, 0, n)
                viol[ii] += 1.0 if mg < 0.0 else 0.0
                mi[ii] = mg if mg < mi[ii] else mi[ii]
                tt[ii] += h
        fin = xaT if K % 2 == 0 else xbT
        n_rest = 0
        for ii in range(ne):
            i = envs[ii]
            if not ok[ii] > 0.0:
                rest[n_rest] = i
                n_rest += 1
                continue
            for c in range(n2):
                X[i, c] = fin[ii, c]
            for c in range(n):
                su = 0.0
                for k in range(K):  # summed as step_envs sums it (the same bits)
                    su += u[c, ii]
                IO[i, c_us + c] = su
            IO[i, c_t] = tt[ii]
            IO[i, c_vi] = viol[ii]
            IO[i, c_mi] = mi[ii]
            IO[i, c_au] = 1.0
            IO[i, c_ne] = 0.0
            IO[i, c_mg] = outer_margin_flat(C, o_So, o_To, m, fin, ii, 0, n)
            if filtered:
                ZB[i, z_iv] = ZB[i, z_en] = ZB[i, z_fb] = False  # no intervention, engagement, fallback
                report_info(IO, i, ZI, ZB, n, R, 0)  # (a convex set: no obstacle faces)
                # the end region, as :func:`.switch.end_region_state` on a convex set with the guard
                danger = False
                safe = True
                worst = -INF
                for j in range(R):
                    x, xpi = row_and_stop_flat(C, o_S, o_T, o_SD, j, fin, ii, 0, n)
                    xd = dot_flat(C, o_S + j * n, fin, ii, n, n)
                    danger = danger or row_in_danger(x, xd, b1)
                    safe = safe and row_safe(x, xd, b2)
                    worst = max(worst, max(x, xpi))
                cert = -worst >= delta
                IO[i, c_rg] = region_code(danger or not cert, safe and cert)
            else:
                IO[i, c_rg] = 0.0
        return n_rest

    _KERNELS[key] = stage
    return stage


class PassStage(SingleEntry):
    """:func:`stage_kernel` bound to one :class:`~.compiled.CompiledStep` (its constants and
    buffers), or :meth:`build`'s None where the stage does not apply."""

    def __init__(self, step: Any, h: float, Ad: NDArray, Bd: NDArray, So: NDArray, To: NDArray,
                 S: NDArray | None, T: NDArray | None, SD: NDArray | None, b1: float, b2: float,
                 delta: float) -> None:
        n, N = step.n, step.num_envs
        R = 0 if S is None else len(S)
        self.kernel = stage_kernel(n, R, len(So))
        parts = [Ad.ravel(), Bd.ravel()]
        if S is not None:
            parts += [S.ravel(), T.ravel(), SD.ravel()]
        parts += [So.ravel(), To.ravel(), [b1, -delta * (1.0 + 1e-6), h, b2, delta]]
        # the far test's bounds (read once per env and step: an array, not registers)
        self.FB = np.zeros((2, max(R, 1), 3 * n)) if S is None else np.stack(self.far_bounds(Ad, Bd, step.K, S, SD))
        flat = np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts])
        # one array for the batch and the single env, so one overload compiles: a tuple (registers
        # in the loops over envs) ran the batch no faster and cost a second compile per size
        # (docs/performance.md, the stages' layout)
        self.constants = flat
        self.step = step
        # rows padded by 16 floats: at N = 1024 rows 8 kB apart share their L1 cache sets, and the
        # rows evict each other (docs/performance.md, the stages' layout)
        self.Z = np.zeros((starts("stage_Z", n=n)["_width"], N + 16))
        self.rest = np.zeros(N, dtype=np.int64)

    @staticmethod
    def far_bounds(Ad: NDArray, Bd: NDArray, K: int, S: NDArray, SD: NDArray) -> tuple[NDArray, NDArray]:
        r"""``(beta, gamma)`` ``(R, 3n)``: how far a row can move in one operator step.

        With ``x_k = Φ_k x_0 + Γ_k u_h`` (``Φ_k = A_d^k``, ``Γ_k = Σ_{i<k} A_d^i B_d``) and
        ``z = (x_0, u_h)``, a row of ``p`` is ``a_{jk} z + t_j`` and a row of the stopping point
        ``π = p + D p'`` is ``c_{jk} z + t_j``. Then for every ``k``

        ``a_{jk} z - a_{j0} z <= beta_j |z|``, ``beta_j = max_{k=0..K} |a_{jk} - a_{j0}|``;
        ``c_{jk} z - c_{j0} z <= gamma_j |z|``, ``gamma_j = max_{k=1..K} |c_{jk} - c_{j0}|``

        (entrywise). An env with ``x_j(0) + beta_j |z| < -b1`` and ``π_j(0) + gamma_j |z| <= lim``
        on every row (plus a rounding slack of ``1e-9 (1 + |z|_1)``) has no row in danger (5) and
        every next state certified at every period of the step: the law passes it through.
        """
        n2, n = Bd.shape
        Phi, Gam = np.eye(n2), np.zeros((n2, n))
        a0 = np.hstack([S, np.zeros((len(S), n)), np.zeros((len(S), n))])
        c0 = np.hstack([S, SD, np.zeros((len(S), n))])
        beta, gamma = np.zeros_like(a0), np.zeros_like(c0)
        for _ in range(K):
            Phi, Gam = Ad @ Phi, Ad @ Gam + Bd
            M = np.hstack([Phi, Gam])  # x_k = M z
            a = S @ M[:n]
            c = a + SD @ M[n:]
            beta = np.maximum(beta, np.abs(a - a0))
            gamma = np.maximum(gamma, np.abs(c - c0))
        return beta, gamma

    @classmethod
    def build(cls, step: Any, env: Any, law: Any | None) -> "PassStage | None":
        """The stage for ``step`` if it applies (module docstring): unfiltered, or state feedback
        with the certificate on a convex set (output feedback: :mod:`.output_stage`); the law's model equal to the plant; no actuator
        limit, in the plant or in the law. None otherwise (every period then goes to :func:`.step.step_envs`). The caller
        guarantees no sensor noise and no disturbance (the vector env refuses both)."""
        if env.u_max is not None or env.set.obstacles:  # the stage's margin is the outer rows'
            return None
        h = env.control_dt
        if law is None:
            return cls(step, h, env._Ad, env._Bd, env.set.outer.S, env.set.outer.T, None, None, None, 0.0, 0.0, 0.0)
        same_model = np.array_equal(env._Ad, law._Ad) and np.array_equal(env._Bd, law._Bd)
        if (law.measurement != "state" or law._obstacle_rows or not law._guard or not same_model
                or law.u_max is not None or law.tube is not None):
            return None
        return cls(step, h, law._Ad, law._Bd, env.set.outer.S, env.set.outer.T, law.S, law.T, law.cert.SD, law.b1, law.b2,
                   law.delta)

    def run(self, X: NDArray, envs: NDArray) -> NDArray:
        """Finish the envs ``envs`` whose whole step passes; the others' indices (a view)."""
        s = self.step
        k = self.kernel(self.constants, self.FB, X, s.IO, s.ZI, s.ZB, envs, s.K, self.Z, self.rest)
        return self.rest[:k]

    def _arguments(self) -> tuple[tuple, tuple]:
        """The kernel's arguments before and after ``X``, for all the envs (:class:`SingleEntry`)."""
        s = self.step
        return (self.constants, self.FB), (s.IO, s.ZI, s.ZB, s.all_envs, s.K, self.Z, self.rest)

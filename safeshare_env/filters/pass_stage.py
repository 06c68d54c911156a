r"""The pass-through stage: the law's common case for a whole batch, as a structure of arrays.

While the operator holds authority on a convex set and nothing else acts on the plant (the law's
own model, no sensor noise, no disturbance, no actuator limit), the law's decision at each inner
period is :func:`.kernels._passes`: no row in danger (5) at the measured state ``x_k``, and the
next state ``x_{k+1} = A_d x_k + B_d u_h`` certified with room to spare (the first test of
:func:`.kernels._limit`: every row of ``p`` and of the stopping point ``π = p + D p'`` within
``-δ (1 + 1e-6)``). When all ``K`` periods of an operator step pass, the plant just integrates
``u_h`` and the law's state does not change.

:func:`stage_kernel` compiles that test for one problem size ``(n, R, m)``, frozen in a closure
(numba keys its cache by the closure's values), so that every small loop unrolls, the constants
are registers (a tuple) and the loop over envs vectorises: period by period, envs along
contiguous rows (``x[c, i]``), with the same products in the same order as
:func:`.kernels.step_envs` (so the same bits). An env whose ``K`` periods all pass is finished
there -- state, margins, violation count, ``u_s = u_h``, the end region -- with the outputs
:func:`.kernels.step_envs` would write; every other env (the controller in authority, or a period
that does not pass) is returned, to be stepped by :func:`.kernels.step_envs` from its start, which
decides every period in full. So this stage never decides anything the law does not: it only
skips, in bulk, the periods the law passes. Unfiltered (``R = 0``), every env passes.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from numba import njit
from numpy.typing import NDArray

from . import kernels as kn

__all__ = ["PassStage", "stage_kernel"]

_KERNELS: dict[tuple[int, int, int], Callable] = {}


def stage_kernel(n: int, R: int, m: int) -> Callable:
    r"""The pass-through stage for ``n`` degrees of freedom, ``R`` law rows (0: unfiltered) and
    ``m`` outer rows of the set (the margin), compiled (or loaded from the cache) once per size.

    The kernel ``stage(C, CM, CV, CIM, CIV, DIM, X, IO, ZI, ZB, envs, K, Z, rest, wk) -> n_rest``:

    - ``C``: the constants as one tuple (:meth:`PassStage.constants`): ``A_d, B_d`` (row major),
      then ``S, T, S D`` (filtered), the set's outer rows ``S_o, T_o``, and ``b1, lim, h``;
    - ``X`` ``(N, 2n)``: the states, updated in place for the envs finished here;
    - ``IO``: the kernels' step inputs (``u_h``, ``t``) and outputs (:func:`.kernels.io_layout`),
      written for the finished envs (``law_state`` excepted: read by the single env only);
    - ``ZI, ZB``: the law's int and bool state (authority; active rows; step flags);
    - ``envs``: the envs to step; ``Z`` ``(4n + n + 4, N)``: workspace; ``rest`` ``(N,)``
      receives the envs left to :func:`.kernels.step_envs`; ``wk``: ``>= 2n + 3R`` floats.
    """
    key = (int(n), int(R), int(m))
    if key in _KERNELS:
        return _KERNELS[key]
    n2 = 2 * n
    filtered = R > 0
    # offsets in the constants' tuple
    o_A, o_B = 0, n2 * n2
    o_S = o_B + n2 * n
    o_T = o_S + R * n
    o_SD = o_T + R
    o_So = o_SD + R * n
    o_To = o_So + m * n
    o_b1 = o_To + m
    o_lim, o_h = o_b1 + 1, o_b1 + 2
    # IO columns (kernels.io_layout)
    c_uh, c_t = 0, 2 * n
    c_us = 2 * n + 1
    c_vi = 3 * n + 1
    c_mi = c_vi + 1
    c_au = c_vi + 2
    c_rg = c_vi + 3 + n2
    c_ne = c_rg + 1
    c_mg = c_rg + 2
    # workspace rows
    z_u = 2 * n2
    z_ok, z_vi, z_mi, z_t = z_u + n, z_u + n + 1, z_u + n + 2, z_u + n + 3
    INF = math.inf
    _region_state = kn._region_state

    @njit(**kn.JIT)
    def stage(C, CM, CV, CIM, CIV, DIM, X, IO, ZI, ZB, envs, K, Z, rest, wk):
        ne = envs.shape[0]
        b1, lim, h = C[o_b1], C[o_lim], C[o_h]
        xa = Z[0:n2]
        xb = Z[n2 : 2 * n2]
        u = Z[z_u : z_u + n]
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
            ok[ii] = 1.0 if (not filtered or ZI[i, 0] < 0) else 0.0
            viol[ii] = 0.0
            mi[ii] = INF
            tt[ii] = IO[i, c_t]
        for k in range(K):
            src = xa if k % 2 == 0 else xb
            dst = xb if k % 2 == 0 else xa
            for ii in range(ne):
                good = ok[ii] > 0.0
                if filtered:
                    # (5) at the measured state x_k: no row in danger
                    for j in range(R):
                        s0 = 0.0
                        s1 = 0.0
                        for c in range(n):
                            s0 += C[o_S + j * n + c] * src[c, ii]
                            s1 += C[o_S + j * n + c] * src[n + c, ii]
                        x = s0 + C[o_T + j]
                        # _danger(x, s1, b1) without branches (the same value, NaN included)
                        good &= not ((x >= -b1) & ((x >= 0.0) | ((s1 + 1.0 / b1) * (x + b1) >= 1.0)))
                # the next state A_d x_k + B_d u_h (the plant: the law's own model)
                for r in range(n2):
                    s = 0.0
                    for c in range(n2):
                        s += C[o_A + r * n2 + c] * src[c, ii]
                    su = 0.0
                    for c in range(n):
                        su += C[o_B + r * n + c] * u[c, ii]
                    dst[r, ii] = s + su
                if filtered:
                    # certified with room to spare: rows of p and of π within lim
                    for j in range(R):
                        xp = 0.0
                        for c in range(n):
                            xp += C[o_S + j * n + c] * dst[c, ii]
                        xp += C[o_T + j]
                        xpi = 0.0
                        for c in range(n):
                            xpi += C[o_SD + j * n + c] * dst[n + c, ii]
                        xpi += xp
                        good &= (xp <= lim) & (xpi <= lim)  # max(xp, xpi) <= lim
                ok[ii] = 1.0 if good else 0.0
                # the set's margin and the violation count
                worst = -INF
                for j in range(m):
                    s = 0.0
                    for c in range(n):
                        s += C[o_So + j * n + c] * dst[c, ii]
                    w = s + C[o_To + j]
                    worst = w if w > worst else worst  # max(), as branch-free selects
                mg = -worst
                viol[ii] += 1.0 if mg < 0.0 else 0.0
                mi[ii] = mg if mg < mi[ii] else mi[ii]
                tt[ii] += h
        fin = xa if K % 2 == 0 else xb
        n_rest = 0
        for ii in range(ne):
            i = envs[ii]
            if not ok[ii] > 0.0:
                rest[n_rest] = i
                n_rest += 1
                continue
            for c in range(n2):
                X[i, c] = fin[c, ii]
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
            worst = -INF
            for j in range(m):
                s = 0.0
                for c in range(n):
                    s += C[o_So + j * n + c] * fin[c, ii]
                worst = max(worst, s + C[o_To + j])
            IO[i, c_mg] = -worst
            if filtered:
                ZB[i, R] = ZB[i, R + 1] = ZB[i, R + 2] = False  # no intervention, engagement, fallback
                y = wk[0:n2]
                for c in range(n2):
                    y[c] = fin[c, ii]
                IO[i, c_rg] = _region_state(CM, CV, CIM, CIV, DIM, i, y, ZI, ZB, wk[n2:])
            else:
                IO[i, c_rg] = 0.0
        return n_rest

    _KERNELS[key] = stage
    return stage


class PassStage:
    """:func:`stage_kernel` bound to one :class:`~.compiled.CompiledStep` (its constants and
    buffers), or :meth:`build`'s None where the stage does not apply."""

    def __init__(self, step: Any, h: float, Ad: NDArray, Bd: NDArray, So: NDArray, To: NDArray,
                 S: NDArray | None, T: NDArray | None, SD: NDArray | None, b1: float, delta: float) -> None:
        n, N = step.n, step.num_envs
        R = 0 if S is None else len(S)
        self.kernel = stage_kernel(n, R, len(So))
        parts = [Ad.ravel(), Bd.ravel()]
        if S is not None:
            parts += [S.ravel(), T.ravel(), SD.ravel()]
        parts += [So.ravel(), To.ravel(), [b1, -delta * (1.0 + 1e-6), h]]
        self.constants = tuple(float(v) for v in np.concatenate([np.asarray(p, dtype=np.float64) for p in parts]))
        self.step = step
        self.Z = np.zeros((5 * n + 4, N))
        self.rest = np.zeros(N, dtype=np.int64)
        self.wk = np.zeros(2 * n + 3 * R + 4)

    @classmethod
    def build(cls, step: Any, env: Any, law: Any | None) -> "PassStage | None":
        """The stage for ``step`` if it applies (module docstring): unfiltered, or state feedback
        with the certificate on a convex set; the law's model equal to the plant; no actuator
        limit. None otherwise (every period then goes to :func:`.kernels.step_envs`). The caller
        guarantees no sensor noise and no disturbance (the vector env refuses both)."""
        if env.u_max is not None or env.set.obstacles:  # the stage's margin is the outer rows'
            return None
        h = env.control_dt
        if law is None:
            return cls(step, h, env._Ad, env._Bd, env.set.outer.S, env.set.outer.T, None, None, None, 0.0, 0.0)
        same_model = np.array_equal(env._Ad, law._Ad) and np.array_equal(env._Bd, law._Bd)
        if law.measurement != "state" or law._obstacle_rows or not law._guard or not same_model:
            return None
        return cls(step, h, law._Ad, law._Bd, env.set.outer.S, env.set.outer.T, law.S, law.T, law.cert.SD, law.b1, law.delta)

    def run(self, X: NDArray, envs: NDArray) -> NDArray:
        """Finish the envs ``envs`` whose whole step passes; the others' indices (a view)."""
        s = self.step
        k = self.kernel(self.constants, s.CM, s.CV, s.CIM, s.CIV, s.DIM, X, s.IO, s.ZI, s.ZB, envs, s.K, self.Z,
                        self.rest, self.wk)
        return self.rest[:k]

"""The vector env's per-step bookkeeping as two compiled loops (no numpy call per quantity).

:func:`prepare` checks and clips the batch of actions and writes ``u_h`` and the times where the
kernels read them; :func:`finish` turns the kernels' outputs into the step's values: the
divergence hold, the cost and the episode totals, ``u_s``, termination and truncation, the
observation's ``p, p'`` (the task's fields come on top, :meth:`~safeshare_env.tasks.Task.step_batch`)
and the info's arrays, as the rows of three blocks (one allocation each, :data:`INFO_ROWS`). Both
keep the single env's definitions (:meth:`~safeshare_env.SafeShareEnv.step`), env by env.
"""

from __future__ import annotations

import math

from numba import njit

from .law.layout import IO_ALL_UH, IO_MARGIN, IO_MIN_INNER, IO_REGION, IO_T, IO_U_H, IO_U_SUM, IO_VIOL, JIT, col

__all__ = ["INFO_ROWS", "prepare", "finish"]

#: the info keys :func:`finish` writes, by block (float64, int64, bool), each a row of its block
#: in this order; the law's rows (``authority`` on) are filled from its store under a filter
INFO_ROWS = {
    "float": ("cost", "constraint_margin", "min_inner_margin", "total_cost"),
    "int": ("inner_violations", "total_violations", "total_clipped", "authority", "region", "total_interventions",
            "total_intervened_steps", "total_guard_fires"),
    "bool": ("violation", "diverged", "intervened", "terminated", "truncated"),
}
#: each key's row in its block (the kernel reads these as compile-time constants)
ROW = {k: i for block in INFO_ROWS.values() for i, k in enumerate(block)}
_F_COST, _F_MARGIN, _F_MIN, _F_TOTAL_COST = (ROW[k] for k in INFO_ROWS["float"])
_I_VIOL, _I_TOTAL_VIOL, _I_TOTAL_CLIPPED, _I_AUTH, _I_REGION = (ROW[k] for k in INFO_ROWS["int"][:5])
_I_LAW_TOTALS = ROW["total_interventions"]  # the law's totals from here on, in its columns' order
_B_VIOLATION, _B_DIVERGED, _B_INTERVENED, _B_TERMINATED, _B_TRUNCATED = (ROW[k] for k in INFO_ROWS["bool"])


@njit(**JIT)
def prepare(a, scale, live, t, IO, u_h, clipped, total_clipped):
    """Actions ``a`` ``(N, n)``: ``u_h = scale * clip(a, -1, 1)`` into ``u_h`` and the kernels'
    ``IO`` (its ``u_h`` columns, and the times ``t`` in its ``t`` column); ``clipped[i]``: a live
    env's action had an entry beyond 1 (counted into ``total_clipped``). Returns the number of envs
    with a non-finite action (then nothing is written: the caller raises)."""
    N, n = a.shape
    c_uh, c_t = col(IO_U_H, n, 0, 0), col(IO_T, n, 0, 0)
    bad = 0
    for i in range(N):
        for c in range(n):
            if not math.isfinite(a[i, c]):
                bad += 1
                break
    if bad:
        return bad
    for i in range(N):
        cl = False
        for c in range(n):
            x = a[i, c]
            if x > 1.0:
                x = 1.0
                cl = True
            elif x < -1.0:
                x = -1.0
                cl = True
            u = scale * x
            u_h[i, c] = u
            IO[i, c_uh + c] = u
        clipped[i] = cl and live[i]
        if clipped[i]:
            total_clipped[i] += 1
        IO[i, c_t] = t[i]
    return 0


@njit(**JIT)
def finish(X, IO, live, limit, K, u_max_none, terminate_on_violation, max_steps, u_h, total_cost,
           total_violations, total_clipped, elapsed, ZI, zi_cols, ZB, zb_iv, t, FB, IB, BB, u_s, obs):
    """The step's values of the live envs from the kernels' ``IO`` (the ``IO`` store of :mod:`.law.layout`).

    Per live env: the state held inside ``limit`` if it left it (``diverged``); ``cost = 1`` if an
    inner sample violated; the totals and the step count; ``u_s = u_h`` if the law passed every
    period and no actuator limit acts, else the mean applied input; ``terminated`` (diverged, or
    a violation with ``terminate_on_violation``), ``truncated`` (``elapsed >= max_steps``, if
    ``max_steps > 0``); ``obs[:, :2n] = (p, p')`` (float32); the times ``t``. The info's arrays
    go to the rows of ``FB``, ``IB``, ``BB`` (:data:`INFO_ROWS`): the law's, under a filter
    (``zi_cols``: the ``ZI`` columns of ``authority`` and its totals, ``zb_iv`` the ``ZB`` column
    of ``intervened``), its region from ``IO``; unfiltered (no ``zi_cols``), the operator's
    authority. Envs that are not live (reset in this call) get zeros and no count (their margins,
    ``u_s`` and region are the caller's). Returns the number of diverged envs (whose margin the
    caller recomputes at the held state).
    """
    N, n2 = X.shape
    n = n2 // 2
    c_us, c_vi, c_mi = col(IO_U_SUM, n, 0, 0), col(IO_VIOL, n, 0, 0), col(IO_MIN_INNER, n, 0, 0)
    c_au, c_mg = col(IO_ALL_UH, n, 0, 0), col(IO_MARGIN, n, 0, 0)
    c_t, c_rg = col(IO_T, n, 0, 0), col(IO_REGION, n, 0, 0)
    filtered = zi_cols.shape[0] > 0
    n_div = 0
    # each block of rows in a loop of its own over the envs, each loop reading one source
    if filtered:  # the law's info from its store
        for r in range(zi_cols.shape[0]):
            z, dst = zi_cols[r], IB[_I_AUTH if r == 0 else _I_LAW_TOTALS + r - 1]
            for i in range(N):
                dst[i] = ZI[i, z]
        for i in range(N):
            IB[_I_REGION, i] = int(IO[i, c_rg])
            BB[_B_INTERVENED, i] = ZB[i, zb_iv]
    else:
        for i in range(N):
            IB[_I_AUTH, i] = -1
            BB[_B_INTERVENED, i] = False
    for i in range(N):
        t[i] = IO[i, c_t]
        if not live[i]:
            FB[_F_COST, i] = 0.0
            IB[_I_VIOL, i] = 0
            BB[_B_VIOLATION, i] = BB[_B_DIVERGED, i] = BB[_B_TERMINATED, i] = BB[_B_TRUNCATED, i] = False
        else:
            div = False
            for c in range(n2):
                if not abs(X[i, c]) < limit:
                    div = True
            if div:
                n_div += 1
                for c in range(n2):
                    X[i, c] = min(max(X[i, c], -limit), limit)
            vi = int(IO[i, c_vi])
            cost = 1.0 if vi > 0 else 0.0
            IB[_I_VIOL, i] = vi
            FB[_F_COST, i] = cost
            BB[_B_VIOLATION, i] = vi > 0
            total_cost[i] += cost
            total_violations[i] += vi
            elapsed[i] += 1
            FB[_F_MIN, i] = IO[i, c_mi]
            FB[_F_MARGIN, i] = IO[i, c_mg]
            same = IO[i, c_au] > 0.0 and u_max_none
            for c in range(n):
                u_s[i, c] = u_h[i, c] if same else IO[i, c_us + c] / K
            BB[_B_DIVERGED, i] = div
            BB[_B_TERMINATED, i] = div or (terminate_on_violation and vi > 0)
            BB[_B_TRUNCATED, i] = max_steps > 0 and elapsed[i] >= max_steps  # as TimeLimit: also when it terminates
    for i in range(N):
        FB[_F_TOTAL_COST, i] = total_cost[i]
        IB[_I_TOTAL_VIOL, i] = total_violations[i]
        IB[_I_TOTAL_CLIPPED, i] = total_clipped[i]
    for i in range(N):
        for c in range(n2):
            obs[i, c] = X[i, c]
    return n_div


@njit(**JIT)
def goal_fields(p, goals, radius, obs, col, reward, distance, success):
    """The goal task's batch step (:class:`~safeshare_env.tasks.GoalReaching`): the goal into
    ``obs[:, col:col + n]``, ``distance = ||p - g||``, ``reward = -distance``, ``success =
    distance < radius``."""
    N, n = p.shape
    for i in range(N):
        s = 0.0
        for c in range(n):
            d = p[i, c] - goals[i, c]
            s += d * d
            obs[i, col + c] = goals[i, c]
        dist = math.sqrt(s)
        distance[i] = dist
        reward[i] = -dist
        success[i] = dist < radius

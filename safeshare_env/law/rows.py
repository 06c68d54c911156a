r"""The sums every part of the law is made of, as inline helpers (one home each).

A row of the set at a state ``y = (p, p')``: ``x = s p + t``, its rate ``x' = s p'`` and the row
of the braking stopping point ``π = p + D p'``, ``s π + t = x + (s D) p'``; the exact ZOH step
``A y + B u``. Each is summed in one fixed order (the products of each matrix on their own, then
added), so that every caller -- the full kernel and both pass-through stages -- computes the same
bits. The kernels hold their matrices 2-D (``A[r, c]``); the stages hold theirs flat in one
constants tuple or array (``C[o + r * n + c]``) and their states in a workspace, each quantity
a row and the envs along it (``Z[w + r, env]``, read through its transpose as ``Z.T[env, w + r]``,
so that the loops over envs vectorise): one helper per storage, the same order of operations in each.
"""

from __future__ import annotations

from numba import njit

from .layout import INF, JIT_INLINE


# -- 2-D matrices, 1-D vectors (the full kernel) -----------------------------------------------
@njit(**JIT_INLINE)
def dot(A, r, x, x0, n):
    """``sum_c A[r, c] x[x0 + c]``, ``c < n``."""
    s = 0.0
    for c in range(n):
        s += A[r, c] * x[x0 + c]
    return s


@njit(**JIT_INLINE)
def row_and_stop(S, SD, T, j, y, n):
    """Row ``j`` of ``p`` and of the stopping point at ``y``: ``(s p + t, s π + t)``."""
    xp = dot(S, j, y, 0, n) + T[j]
    return xp, dot(SD, j, y, n, n) + xp


@njit(**JIT_INLINE)
def row_and_rate(S, T, j, y, n):
    """Row ``j`` of ``p`` and its rate at ``y``: ``(s p + t, s p')``."""
    return dot(S, j, y, 0, n) + T[j], dot(S, j, y, n, n)


@njit(**JIT_INLINE)
def zoh_step(A, B, y, u, out, n):
    """``out = A y + B u`` (the exact ZOH map of one period), ``n`` inputs, ``2n`` states."""
    n2 = 2 * n
    for r in range(n2):
        out[r] = dot(A, r, y, 0, n2) + dot(B, r, u, 0, n)


# -- flat constants (the stages): C[o + r * width + c], states as rows Z[env, w + c] ------------
@njit(**JIT_INLINE)
def dot_flat(C, o, Z, q, w, n):
    """``sum_c C[o + c] Z[q, w + c]``, ``c < n`` (the stages' :func:`dot`)."""
    s = 0.0
    for c in range(n):
        s += C[o + c] * Z[q, w + c]
    return s


@njit(**JIT_INLINE)
def row_and_stop_flat(C, o_S, o_T, o_SD, j, Z, q, w, n):
    """:func:`row_and_stop` of the state ``Z[q, w : w + 2n]``."""
    xp = dot_flat(C, o_S + j * n, Z, q, w, n) + C[o_T + j]
    return xp, dot_flat(C, o_SD + j * n, Z, q, w + n, n) + xp


@njit(**JIT_INLINE)
def zoh_step_flat(C, o_A, o_B, Z, q, w, U, w_u, OUT, w_out, n):
    """:func:`zoh_step`: ``OUT[q, w_out:] = A Z[q, w:] + B U[q, w_u:]``."""
    n2 = 2 * n
    for r in range(n2):
        OUT[q, w_out + r] = dot_flat(C, o_A + r * n2, Z, q, w, n2) + dot_flat(C, o_B + r * n, U, q, w_u, n)


@njit(**JIT_INLINE)
def outer_margin_flat(C, o_S, o_T, m, Z, q, w, n):
    """``min_j -(s_j p + t_j)`` over the set's ``m`` outer rows at ``p = Z[q, w : w + n]`` (max as
    a branch-free select, so that a loop over envs vectorises)."""
    worst = -INF
    for j in range(m):
        v = dot_flat(C, o_S + j * n, Z, q, w, n) + C[o_T + j]
        worst = v if v > worst else worst
    return -worst

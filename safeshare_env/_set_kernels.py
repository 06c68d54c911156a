"""The rejection sampler's margin scan (:meth:`~safeshare_env.sets.AdmissibleSet.sample_interior`)
as one compiled loop.

A reset draws a block of 100 candidates per env and keeps the first whose margin clears the
threshold. Screening the block with numpy costs a few dozen calls on tiny arrays (about 100 us
per block for one env, several blocks per reset); this loop decides the same thing in a few
microseconds, with the same rounding bound as :meth:`~safeshare_env.sets.AdmissibleSet.margin_bounds`.
"""

from __future__ import annotations

import math

from numba import njit

from ._jit import JIT


__all__ = ["first_inside", "margins", "moved_inside"]


@njit(**{**JIT, "inline": "always"})
def _margin(S, T, ends, p):
    """``margin(p) = min(-max_{j in P_0} x_j, min_{k >= 1} max_{j in P_k} x_j)``, ``x_j = s_j p + t_j``,
    the rows of polytope ``k`` being ``S[ends[k-1]:ends[k]]`` (``P_0`` the outer polytope, the
    others the obstacles): :meth:`~safeshare_env.sets.AdmissibleSet.margin` by plain sums, within
    the rounding bound of :meth:`~safeshare_env.sets.AdmissibleSet.margin_bounds` of it."""
    mg = math.inf
    j0 = 0
    for q in range(ends.shape[0]):
        best = -math.inf
        for j in range(j0, ends[q]):
            x = T[j]
            for c in range(p.shape[0]):
                x += S[j, c] * p[c]
            best = max(best, x)
        j0 = ends[q]
        mg = min(mg, -best if q == 0 else best)
    return mg


@njit(**JIT)
def first_inside(U, n, B, lo, span, margin, tol, S, T, ends, first, points):
    r"""Each env's first candidate ``c_r = lo + span * U[i, r n : (r + 1) n]``, ``r < B``, with
    ``margin(c_r) >= margin``, into ``first[i]``: ``-1`` if every candidate of the block is
    surely out, ``-2`` if one is too close to call before one is surely in; a decided env's
    candidate into ``points[i]`` (the row is scratch otherwise). Returns the number of envs left
    undecided (``-2``).

    Each :func:`_margin` is within ``tol`` of :meth:`~safeshare_env.sets.AdmissibleSet.margin`'s,
    so a candidate with ``m < margin - tol`` is out and one with ``m >= margin + tol`` in, as that
    call decides; a candidate between them is left to it (``-2``). The candidates are formed as
    numpy forms them (a product, then a sum: two roundings).
    """
    undecided = 0
    for i in range(U.shape[0]):
        first[i] = -1
        cand = points[i]
        for r in range(B):
            for c in range(n):
                cand[c] = lo[c] + span[c] * U[i, r * n + c]
            mg = _margin(S, T, ends, cand)
            if mg < margin - tol:
                continue
            if mg >= margin + tol:
                first[i] = r
            else:
                first[i] = -2
                undecided += 1
            break
    return undecided


@njit(**JIT)
def margins(P, S, T, ends, out):
    """``out[i] = margin(P[i])`` for points ``P`` ``(N, n)`` (:func:`_margin`)."""
    for i in range(P.shape[0]):
        out[i] = _margin(S, T, ends, P[i])


@njit(**JIT)
def moved_inside(base, w, sb, s, t, low, band, lo, hi, margin, tol, S, T, ends, cand, verdict):
    r"""Each env ``k``'s point ``base_k`` moved onto the face ``s_k p + t_k = 0`` and in by
    ``depth = low + (band - low) w_k`` (``rng.uniform(low, band)`` from its double ``w_k``):
    ``cand_k = base_k - (sb_k + t_k) s_k - depth s_k``, ``sb_k = s_k base_k`` (given: numpy's dot),
    each term rounded as numpy rounds it; and ``verdict[k]``: 0 if it lies outside the box
    ``[lo, hi]`` or surely has ``margin(cand_k) < margin``, 1 if it surely has ``margin(cand_k) >=
    margin``, 2 if it lies in the box within ``tol`` of the threshold (left to
    :meth:`~safeshare_env.sets.AdmissibleSet.margin`, as :func:`first_inside` leaves one).
    """
    n = base.shape[1]
    for k in range(base.shape[0]):
        depth = low + (band - low) * w[k]
        inbox = True
        for c in range(n):
            x = (base[k, c] - (sb[k] + t[k]) * s[k, c]) - depth * s[k, c]
            cand[k, c] = x
            inbox = inbox and x >= lo[c] and x <= hi[c]
        if not inbox:
            verdict[k] = 0
            continue
        mg = _margin(S, T, ends, cand[k])
        verdict[k] = 2 if abs(mg - margin) <= tol else (1 if mg >= margin else 0)

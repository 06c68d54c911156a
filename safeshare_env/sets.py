r"""Admissible sets: polytopes ``{p : S p + T <= 0}`` (3), obstacles, and constraint groups.

Every constraint is kept as a *row* ``x_j = s_j p + t_j <= 0`` with ``||s_j|| = 1``, so that
``x_j`` is a signed distance to the face (negative inside) and the filter's lengths
``b1, b2, eps`` are lengths.

A convex set is a :class:`Polytope`. A non-convex set (Remark 1) is an outer polytope minus convex
polytopic obstacles, :class:`AdmissibleSet`: the point is outside obstacle
``O = {p : a_k p + c_k < 0 for all k}`` iff some face has ``a_k p + c_k >= 0``, i.e. iff the row
``-a_k p - c_k <= 0`` holds. Set (18) of the paper is ``{p2 <= 3}`` minus an open diamond.

Constraint groups (Lemma 1) are the n-subsets of rows whose matrix ``S^i`` is invertible (and
not ill-conditioned) and that meet at a vertex of the outer polytope (a corner of the set: for
(17) the paper's two groups), with at most one face of each obstacle in a group. Rows that
belong to no group are redundant (they never bound ``P_a``); they are still checked for
violation.

References:
    Jiang and Astolfi, eq. (3), (17), (18), Assumption 1, Lemma 1, Remark 1.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike, NDArray

from ._set_kernels import first_inside, margins
from ._validation import as_array

__all__ = [
    "Polytope",
    "AdmissibleSet",
    "ConstraintRows",
    "box_17",
    "set_18",
    "square_example",
    "random_polytope",
    "select_faces",
]

#: groups whose ``S^i`` has a larger condition number are treated as singular (a numerical
#: cutoff; the law's control limit is its ``max_group_condition``, 30 by default)
GROUP_CONDITION_LIMIT = 1e6
#: distance of the virtual constraints that complete a group when ``m < n``
VIRTUAL_DISTANCE = 1e4
#: candidates per rejection-sampling block (:meth:`AdmissibleSet.sample_interior`)
_BLOCK = 100


def _draw_rows(rngs: Sequence[np.random.Generator], rows: NDArray) -> None:
    """``rows[i]`` filled with ``rngs[i].random`` doubles, in place (the stream of
    ``rngs[i].random(len(rows[i]))``, without its array)."""
    for r, row in zip(rngs, rows):
        r.random(out=row)


def _normalise(S: NDArray, T: NDArray, name: str) -> tuple[NDArray, NDArray]:
    norms = np.linalg.norm(S, axis=1)
    bad = np.flatnonzero(norms < 1e-12)
    if bad.size:
        raise ValueError(f"{name} has zero row(s) {bad.tolist()}: every constraint needs a direction")
    return S / norms[:, None], T / norms


class Polytope:
    r"""A convex polytope ``P = {p : S p + T <= 0}`` with rows normalised to unit length.

    Args:
        S: ``(m, n)`` constraint matrix, no zero row.
        T: ``(m,)`` offsets.
        name: what to call the set in error messages.

    Raises:
        ValueError: wrong shapes, non-finite entries, a zero row, or an empty set (no interior
            point; decided with :func:`scipy.optimize.linprog`).

    Example:
        >>> P = Polytope(S=[[-1, 0], [0, -1], [0, 1]], T=[-1, -0.5, -4])  # set (17)
        >>> bool(P.contains([0.0, 0.0])), bool(P.contains([-2.0, 0.0]))
        (True, False)
    """

    def __init__(self, S: ArrayLike, T: ArrayLike, *, name: str = "P_a") -> None:
        S_ = as_array(S, "S", ("m", "n"))
        m, n = S_.shape
        if m < 1 or n < 1:
            raise ValueError(f"S has shape {S_.shape} but should be (m, n) with m, n >= 1")
        T_ = np.ravel(as_array(T, "T", (m,)) if np.ndim(T) == 1 else as_array(T, "T", (m, 1)))
        self.S, self.T = _normalise(S_, T_, "S")
        self._ST = np.ascontiguousarray(self.S.T)
        self.name = name
        self.chebyshev_center, self.chebyshev_radius = self._chebyshev()
        if self.chebyshev_radius <= 1e-9:
            raise ValueError(
                f"{name} = {{p : S p + T <= 0}} is empty (it has no interior point; "
                f"linprog's largest inscribed ball has radius {self.chebyshev_radius:.3g})"
            )

    @property
    def m(self) -> int:
        return self.S.shape[0]

    @property
    def n(self) -> int:
        return self.S.shape[1]

    def _chebyshev(self, r_max: float = 1e3) -> tuple[NDArray, float]:
        m, n = self.S.shape
        c = np.zeros(n + 1)
        c[-1] = -1.0
        A = np.hstack([self.S, np.ones((m, 1))])
        res = scipy.optimize.linprog(
            c, A_ub=A, b_ub=-self.T, bounds=[(None, None)] * n + [(None, r_max)], method="highs"
        )
        if res.status != 0:
            return np.zeros(n), -np.inf
        return res.x[:n], float(res.x[-1])

    def values(self, p: ArrayLike) -> NDArray:
        """Row values ``x = S p + T`` for ``p`` of shape ``(..., n)``: negative inside."""
        return np.asarray(p) @ self.S.T + self.T

    def margin(self, p: ArrayLike) -> NDArray:
        """Signed distance-like margin ``min_j -(s_j p + t_j)``: >= 0 inside, < 0 outside."""
        return -(p @ self._ST + self.T).max(axis=-1)

    def contains(self, p: ArrayLike) -> NDArray:
        return self.margin(p) >= 0.0

    def bounding_box(self, limit: float = 10.0) -> tuple[NDArray, NDArray]:
        """Axis-aligned box of ``P`` intersected with ``[-limit, limit]^n`` (via linprog)."""
        n = self.n
        lo, hi = np.empty(n), np.empty(n)
        for i in range(n):
            for sign, out in ((1.0, lo), (-1.0, hi)):
                c = np.zeros(n)
                c[i] = sign
                res = scipy.optimize.linprog(
                    c, A_ub=self.S, b_ub=-self.T, bounds=[(-limit, limit)] * n, method="highs"
                )
                out[i] = res.x[i] if res.status == 0 else sign * -limit
        return lo, hi

    def __repr__(self) -> str:
        return f"Polytope(m={self.m}, n={self.n})"


@dataclass(frozen=True)
class ConstraintRows:
    """All rows of an admissible set, as the filter sees them.

    Attributes:
        S: ``(R, n)`` unit rows; outer rows first, then each obstacle's faces (as admissible
            rows ``-a p - c <= 0``), then virtual rows.
        T: ``(R,)``.
        owner: ``(R,)`` ``-1`` for an outer row, ``k`` for a face of obstacle ``k``,
            ``-2`` for a virtual row (never violated, never in danger).
        groups: ``(N_c, n)`` row indices of each constraint group (Lemma 1).
        group_S_inv: ``(N_c, n, n)`` inverses of the groups' ``S^i``.
    """

    S: NDArray
    T: NDArray
    owner: NDArray
    groups: NDArray
    group_S_inv: NDArray

    @property
    def n_obstacles(self) -> int:
        return int(self.owner.max()) + 1 if self.owner.size and self.owner.max() >= 0 else 0

    @property
    def obstacle_rows(self) -> list[NDArray]:
        """Per obstacle, the indices of its faces' rows."""
        return [np.flatnonzero(self.owner == k) for k in range(self.n_obstacles)]

    def nearest_face(self, p: NDArray, outer_always: bool = False) -> int:
        """The row of the face nearest ``p`` (largest ``s p + t``) among the set's faces (not the
        virtual rows) that ``p`` is inside of -- an obstacle's face counts once ``p`` is outside
        the obstacle through it; ``outer_always``: the outer rows count even when ``p`` is past
        them (the worst-case push keeps pushing out)."""
        x = self.S @ p + self.T
        ok = (self.owner != -2) & ((x <= 0.0) | ((self.owner == -1) & outer_always))
        return int(np.argmax(np.where(ok, x, -np.inf)))


def select_faces(score: NDArray, obstacle_rows: Sequence[NDArray], face: NDArray, active: NDArray, idx: NDArray,
                 hysteresis: float, admit: NDArray | None = None, reset: bool = False) -> None:
    """The local constraint set of every obstacle (Remark 1, docs/math.md), for the envs ``idx``.

    Per obstacle ``k``, of the envs' faces ``obstacle_rows[k]`` keep the one of least ``score``
    ``(len(idx), R)``; another face takes over only when it beats the current one ``face[idx, k]``
    by ``hysteresis``. Writes ``face[idx]`` and the rows ``active[idx]`` (only the kept face of each
    obstacle active). A filter that scores by its certified margin keeps a certified state
    certified across a switch of faces. ``admit`` ``(len(idx), R)`` (a robust tube,
    docs/math.md#robust-tube, *Non-convex sets*): only the faces it admits, and the current one,
    may be chosen; at a ``reset`` (no current face) the admitted ones, or all if none is. The
    compiled law's twin is :func:`safeshare_env.law.switch.select_faces` (one env per call).
    """
    ar = np.arange(len(idx))
    for k, R in enumerate(obstacle_rows):
        cur = face[idx, k]
        sc = score[:, R]
        if admit is not None:
            ok = admit[:, R] if reset else admit[:, R] | (R[None, :] == cur[:, None])
            ok = ok | ~ok.any(axis=1, keepdims=True)
            sc = np.where(ok, sc, np.inf)
        best = R[np.argmin(sc, axis=1)]
        if hysteresis > 0.0:
            best = np.where(score[ar, best] < score[ar, cur] - hysteresis, best, cur)
        face[idx, k] = best
        active[np.ix_(idx, R)] = False
        active[idx, best] = True


def _subsets(m: int, k: int, owner: NDArray) -> NDArray:
    """Every ``k``-subset of ``range(m)`` in lexicographic order, as rows of an ``(N, k)`` array,
    less those holding two faces of one obstacle (``owner >= 0`` names the obstacle of a row)."""
    idx = np.array(list(itertools.combinations(range(m), k)), dtype=np.intp).reshape(-1, k)
    own = owner[idx]
    clash = np.zeros(len(idx), dtype=bool)
    for a in range(k):
        for b in range(a + 1, k):
            clash |= (own[:, a] >= 0) & (own[:, a] == own[:, b])
    return idx[~clash]


class AdmissibleSet:
    r"""Admissible configuration set: an outer polytope minus convex polytopic obstacles.

    ``P_a = {p : S p + T <= 0} \ (O_1 ∪ ... ∪ O_k)``, each obstacle an *open* polytope
    ``O = {p : A p + c < 0}``. With no obstacle this is the convex set (3).

    Args:
        S, T: the outer polytope (3).
        obstacles: sequence of ``(A, c)`` pairs, one per obstacle.

    Raises:
        ValueError: bad shapes or entries, an empty outer polytope or obstacle, a set that
            breaks Assumption 1 (``n + 1`` faces through one point), or rows that no invertible
            group covers.
    """

    def __init__(
        self,
        S: ArrayLike,
        T: ArrayLike,
        obstacles: Sequence[tuple[ArrayLike, ArrayLike]] = (),
    ) -> None:
        self.outer = Polytope(S, T, name="P_a")
        n = self.outer.n
        self.obstacles: list[Polytope] = []
        for k, ob in enumerate(obstacles):
            if not isinstance(ob, (tuple, list)) or len(ob) != 2:
                raise TypeError(f"obstacles[{k}] must be a pair (A, c), got {type(ob).__name__}")
            A, c = ob
            P = Polytope(A, c, name=f"obstacles[{k}]")
            if P.n != n:
                raise ValueError(f"obstacles[{k}] has dimension {P.n} but P_a has n = {n}")
            self.obstacles.append(P)
        self.rows = self._build_rows()
        self._check_assumption_1()

    @property
    def n(self) -> int:
        return self.outer.n

    @property
    def convex(self) -> bool:
        return not self.obstacles

    # -- membership ---------------------------------------------------------------------------
    def margin(self, p: ArrayLike) -> NDArray:
        r"""Signed margin, >= 0 iff ``p`` in ``P_a``: min of the outer rows' ``-x_j`` and, per
        obstacle, the largest ``a_k p + c_k`` (how far outside the obstacle)."""
        p = np.asarray(p, dtype=np.float64)
        mg = self.outer.margin(p)
        if not self.obstacles:
            return mg
        for ob in self.obstacles:
            mg = np.minimum(mg, np.max(ob.values(p), axis=-1))
        return mg

    def contains(self, p: ArrayLike) -> NDArray:
        return self.margin(p) >= 0.0

    def sample_interior(
        self,
        rng: np.random.Generator,
        margin: float,
        low: ArrayLike | None = None,
        high: ArrayLike | None = None,
        max_tries: int = 10_000,
    ) -> NDArray:
        """Draw a point uniformly from ``{p in box : margin(p) >= margin}`` by rejection.

        Blocks of 100 candidates ``rng.uniform(low, high, size=(100, n))`` until one is in;
        the first accepted candidate is returned (:meth:`sample_interior_batch` with one env).

        Raises:
            ValueError: if no such point is found (the margin is too large for the set).
        """
        points, _ = self.sample_interior_batch([rng], margin, low, high, max_tries)
        return points[0]

    def sample_interior_batch(
        self,
        rngs: Sequence[np.random.Generator],
        margin: float,
        low: ArrayLike | None = None,
        high: ArrayLike | None = None,
        max_tries: int = 10_000,
        *,
        head: NDArray | None = None,
        extra: int = 0,
    ) -> tuple[NDArray, NDArray]:
        """:meth:`sample_interior` for N envs at once, each on its own generator ``rngs[i]``.

        Every env makes exactly the draws of :meth:`sample_interior` on its generator, in the
        same order: blocks of ``100 n`` doubles (``rng.uniform(low, high, size=(100, n))`` is
        ``low + (high - low) * rng.random((100, n))``, the same stream and the same rounding),
        until a block holds an accepted candidate. Only the arithmetic is batched, and it
        decides as the single env's :meth:`margin` of the block decides: every block is scanned in
        one compiled call with a rounding bound (:meth:`margin_bounds`), and a block with a
        candidate too close to call is evaluated with :meth:`margin` itself.

        Args:
            rngs: the N generators.
            margin, low, high, max_tries: as :meth:`sample_interior`.
            head: ``(N, h)`` doubles already drawn from each generator (``rng.random``), the
                first ones the sampler uses (``h <= 100 n + extra``).
            extra: how many doubles to draw ahead, after each env's accepted block, in the same
                call (the caller's next draws; they must be ``rng.random``-type draws).

        Returns:
            ``(points, ahead)``: ``(N, n)`` accepted points and the ``(N, extra)`` doubles that
            follow each env's accepted block in its stream.

        Raises:
            ValueError: if some env finds no such point within ``max_tries`` candidates, or
                ``head`` does not fit.
        """
        n = self.n
        N = len(rngs)
        lo, span, tol = self._box(low, high)
        B, extra = _BLOCK * n, int(extra)
        need = B + extra
        h = 0 if head is None else head.shape[1]
        if head is not None and (head.shape[0] != N or h > need):
            raise ValueError(f"head must be an (N={N}, h <= {need}) array of drawn doubles, got shape {head.shape}")
        if N == 0:
            return np.empty((0, n)), np.empty((0, extra))
        tries = int(max_tries) // _BLOCK
        if h == need:
            U = head
        else:
            U = np.empty((N, need))
            if h:
                U[:, :h] = head
            if tries:
                _draw_rows(rngs, U[:, h:])
        points = ahead = active = None
        for it in range(tries):
            first, chosen = self._first_inside(U, lo, span, margin, tol)
            if it == 0:
                if first.min() >= 0:  # every env's first block (the common case): no scatter
                    return chosen, U[:, B:]
                points, ahead, active = np.empty((N, n)), np.empty((N, extra)), np.arange(N)
            ok = first >= 0
            points[active[ok]] = chosen[ok]
            ahead[active[ok]] = U[ok, B:]
            if ok.all():
                return points, ahead
            carry = U[~ok, B:]
            active = active[~ok]
            U = np.empty((active.size, need))
            U[:, :extra] = carry
            _draw_rows([rngs[i] for i in active.tolist()], U[:, extra:])
        hi = lo + span
        raise ValueError(
            f"found no start point with margin >= {margin:.3g} inside P_a within the box "
            f"[{np.round(lo, 3).tolist()}, {np.round(hi, 3).tolist()}]"
        )

    def _first_inside(
        self, U: NDArray, lo: NDArray, span: NDArray, margin: float, tol: float
    ) -> tuple[NDArray, NDArray]:
        """``(first, points)``: the index of the first candidate ``lo + span * u`` of each row's
        block ``U[:, :100 n]`` with ``margin(c) >= margin`` (``-1``: none), decided as
        :meth:`margin` decides it, and that candidate (rows with ``first >= 0``).

        One compiled scan (:func:`._set_kernels.first_inside`) decides every candidate that is
        surely out or surely in under :meth:`margin_bounds`' rounding bound ``tol``; a block with
        a candidate too close to call before its first sure one is evaluated whole with
        :meth:`margin`, the single env's call.
        """
        n, B = self.n, _BLOCK * self.n
        S, T, ends = self._stacked_rows()
        first = np.empty(len(U), dtype=np.int64)
        points = np.empty((len(U), n))
        if not first_inside(U, n, _BLOCK, lo, span, float(margin), tol, S, T, ends, first, points):
            return first, points
        for i in np.flatnonzero(first == -2).tolist():  # too close to call: the whole block, as the single env
            cand = lo + span * U[i, :B].reshape(_BLOCK, n)
            inside = np.flatnonzero(self.margin(cand) >= margin)
            first[i] = inside[0] if inside.size else -1
            if inside.size:
                points[i] = cand[inside[0]]
        return first, points

    def _box(self, low: ArrayLike | None, high: ArrayLike | None) -> tuple[NDArray, NDArray, float]:
        """``(lo, span, tol)`` of a sampling box (the outer polytope's bounding box if either side
        is None): ``span = high - low`` as ``Generator.uniform`` computes it (then ``low + span *
        U[0, 1)``), and :meth:`margin_bounds`' rounding bound in the box.

        Raises:
            ValueError: the box is not finite.
        """
        if low is None or high is None:
            low, high = self.outer.bounding_box()
        n = self.n
        lo, hi = (
            b if type(b) is np.ndarray and b.dtype == np.float64 and b.shape == (n,)
            else np.broadcast_to(np.asarray(b, dtype=np.float64), (n,))
            for b in (low, high)
        )
        key = (lo.tobytes(), hi.tobytes())
        cache = self.__dict__.setdefault("_boxes", {})
        box = cache.get(key)
        if box is None:
            span = hi - lo
            if not np.all(np.isfinite(span)):
                raise ValueError(f"the sampling box [{lo.tolist()}, {hi.tolist()}] must be finite")
            box = cache[key] = (np.array(lo), span, self._tolerance_of(lo, hi))  # copies: the caller may reuse its arrays
            if len(cache) > 16:  # a few boxes in use (the start and goal regions): keep the newest
                cache.pop(next(iter(cache)))
        return box

    def _stacked_rows(self) -> tuple[NDArray, NDArray, NDArray]:
        """The rows of the outer polytope, then of each obstacle, stacked (``S``, ``T``), and
        where each polytope's rows end, for the compiled scan (built once)."""
        if self._stacked is None:
            polys = [self.outer, *self.obstacles]
            self._stacked = (
                np.ascontiguousarray(np.vstack([q.S for q in polys]), dtype=np.float64),
                np.ascontiguousarray(np.concatenate([q.T for q in polys]), dtype=np.float64),
                np.cumsum([q.m for q in polys]).astype(np.int64),
            )
        return self._stacked

    #: :meth:`_stacked_rows`, on first use
    _stacked: tuple[NDArray, NDArray, NDArray] | None = None

    def _tolerance_of(self, lo: NDArray, hi: NDArray) -> float:
        """The rounding bound of :meth:`margin_bounds` for points in the box ``[lo, hi]``."""
        P = np.maximum(np.abs(lo), np.abs(hi))
        polys = [self.outer, *self.obstacles]
        scale = max(float(np.max(np.abs(q.S) @ P + np.abs(q.T))) for q in polys)
        u = np.finfo(np.float64).eps / 2
        k = self.n + 1
        return 4.0 * (k * u / (1.0 - k * u)) * scale + 4.0 * np.finfo(np.float64).tiny

    def scan_rows(self, lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray, NDArray, float]:
        """``(S, T, ends, tol)``: the rows of the outer polytope and of each obstacle, stacked, where
        each polytope's rows end, and :meth:`margin_bounds`' rounding bound in the box ``[lo, hi]``:
        what a compiled margin scan of points in that box takes (:mod:`._set_kernels`)."""
        return (*self._stacked_rows(), self._box(lo, hi)[2])

    def margin_bounds(self, p: NDArray, lo: NDArray, hi: NDArray) -> tuple[NDArray, float]:
        """``(m, tol)``: :meth:`margin` of points ``p`` ``(..., n)`` inside the box ``[lo, hi]``,
        by plain elementwise sums, and a bound on how far any rounding of the same sums (the
        matrix product of :meth:`margin`, in any order, with or without fused multiply-adds)
        can be from it: ``|m - margin(p)| <= tol``. A point with ``m >= t + tol`` has
        ``margin(p) >= t``; one with ``m < t - tol`` has ``margin(p) < t``.

        The bound: each row value ``s p + t`` is a sum of ``n + 1`` terms, computed with at most
        ``n + 1`` roundings; its error is at most ``gamma_{n+1} * (|s| P + |t|)``, ``P`` the box's
        largest ``|p_k|``, ``gamma_k = k u / (1 - k u)`` (Higham, Accuracy and Stability,
        Section 3.1); max and min do not add to it. ``tol`` is twice that bound for two
        roundings of the same sums (ours and the product's), times a safety factor of 2.
        """
        p = np.asarray(p, dtype=np.float64)
        tol = self._box(lo, hi)[2]
        S, T, ends = self._stacked_rows()
        flat = np.ascontiguousarray(p.reshape(-1, self.n))
        mg = np.empty(len(flat))
        margins(flat, S, T, ends, mg)  # the same sums, compiled: one call for any number of points
        return mg.reshape(p.shape[:-1]), tol

    # -- rows and groups ----------------------------------------------------------------------
    def _build_rows(self) -> ConstraintRows:
        n = self.n
        S_list, T_list, owner = [self.outer.S], [self.outer.T], [np.full(self.outer.m, -1)]
        for k, ob in enumerate(self.obstacles):
            S_list.append(-ob.S)
            T_list.append(-ob.T)
            owner.append(np.full(ob.m, k))
        S = np.vstack(S_list)
        T = np.concatenate(T_list)
        own = np.concatenate(owner)
        rank = np.linalg.matrix_rank(self.outer.S)
        if rank < n:
            # Complete with virtual rows far away, orthogonal to the real ones (docs/math.md#groups-lemma-1: m < n),
            # on both sides so that no direction is favoured.
            _, _, Vt = np.linalg.svd(self.outer.S)
            comp = np.vstack([Vt[rank:], -Vt[rank:]])  # a far box: both sides of each free direction
            S = np.vstack([S, comp])
            T = np.concatenate([T, np.full(len(comp), -VIRTUAL_DISTANCE)])
            own = np.concatenate([own, np.full(len(comp), -2)])
        S_outer = np.vstack([self.outer.S, S[own == -2]])
        T_outer = np.concatenate([self.outer.T, T[own == -2]])
        idx = _subsets(len(S), n, own)  # every n-subset with at most one face per obstacle
        Si = S[idx]
        cond = np.linalg.cond(Si) if len(idx) else np.empty(0)
        ok = cond < GROUP_CONDITION_LIMIT  # (NaN for an exactly singular subset: not ok)
        n_invertible = int(np.count_nonzero(ok))
        idx, Si = idx[ok], Si[ok]
        invs = np.linalg.inv(Si) if len(idx) else np.empty((0, n, n))
        vertex = -np.einsum("gij,gj->gi", invs, T[idx])
        # a group is a corner of the set: its rows meet at a vertex of the outer polytope
        # (for (17): {p1>=-1, p2>=-0.5} and {p1>=-1, p2<=4}). Opposite faces never pair:
        # tracking in their coordinates would amplify lateral motion without bound.
        excess = np.max(vertex @ S_outer.T + T_outer, axis=1, initial=-np.inf)
        corner = excess <= 1e-7 * np.maximum(1.0, np.max(np.abs(vertex), axis=1, initial=0.0))
        groups, invs = idx[corner], invs[corner]
        if not len(groups):
            raise ValueError(
                f"no invertible constraint group: no {n} rows of S meet at a vertex of P_a with an "
                f"invertible, well-conditioned S^i ({n_invertible} invertible {n}-subsets of rows; rank "
                f"of S is {rank}, n = {n}); Lemma 1 needs one"
            )
        return ConstraintRows(S=S, T=T, owner=own, groups=groups.astype(np.intp), group_S_inv=invs)

    def _check_assumption_1(self, tol: float = 1e-9) -> None:
        """Refuse ``n + 1`` faces through one point (Assumption 1: rank S_sub < rank [S_sub T_sub]).

        Checked on every subset a local constraint set can hold: the outer rows with at most
        one face per obstacle.
        """
        rows = self.rows
        n = self.n
        real = np.flatnonzero(rows.owner != -2)
        idx = real[_subsets(len(real), n + 1, rows.owner[real])]
        if not len(idx):
            return
        Ssub, Tsub = rows.S[idx], rows.T[idx]
        # least squares of every subset at once (lstsq's own cut-off of small singular values)
        sol = -np.einsum("kij,kj->ki", np.linalg.pinv(Ssub, rcond=np.finfo(np.float64).eps * (n + 1)), Tsub)
        residual = np.max(np.abs(np.einsum("kij,kj->ki", Ssub, sol) + Tsub), axis=1)
        hit = np.flatnonzero(residual < tol)
        if len(hit):
            k = hit[0]
            raise ValueError(
                f"Assumption 1 is broken: constraint rows {list(map(int, idx[k]))} "
                f"({n + 1} faces) pass through one point {np.round(sol[k], 6).tolist()}; "
                f"the shared-control law needs at most n = {n} faces through any point"
            )

    def __repr__(self) -> str:
        return f"AdmissibleSet(n={self.n}, outer rows={self.outer.m}, obstacles={len(self.obstacles)})"


# -- the paper's sets -----------------------------------------------------------------------------
def box_17() -> tuple[NDArray, NDArray]:
    """``(S, T)`` of set (17): ``p1 >= -1, -0.5 <= p2 <= 4``."""
    S = np.array([[-1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    T = np.array([-1.0, -0.5, -4.0])
    return S, T


def square_example(half_width: float = 3.0) -> tuple[NDArray, NDArray]:
    """``(S, T)`` of the square of Section II (Fig. 1): ``|p1|, |p2| <= 3``."""
    S = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    return S, np.full(4, -half_width)


def set_18() -> tuple[NDArray, NDArray, list[tuple[NDArray, NDArray]]]:
    """Set (18): ``{p2 <= 3}`` minus the open diamond with vertices (2.5,1.5), (3,2), (3.5,1.5), (3,1).

    Returns ``(S, T, obstacles)``. The diamond is ``{p : |p1 - 3| + |p2 - 1.5| < 0.5}``, four rows
    ``A p + c < 0``: ``-p1 + p2 + 1``, ``p1 + p2 - 5``, ``p1 - p2 - 2``, ``-p1 - p2 + 4``.
    """
    S = np.array([[0.0, 1.0]])
    T = np.array([-3.0])
    A = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
    c = np.array([1.0, -5.0, -2.0, 4.0])
    return S, T, [(A, c)]


def random_polytope(
    rng: np.random.Generator,
    n: int,
    m: int,
    radius: tuple[float, float] = (1.0, 2.0),
    max_extent: float = 6.0,
) -> tuple[NDArray, NDArray]:
    """A random bounded polytope with ``m >= n + 1`` faces around the origin (campaigns, tests).

    The first ``n + 1`` normals are a randomly rotated regular simplex (they positively span
    ``R^n``, so the set is bounded); the others are random unit vectors. Offsets are drawn in
    ``radius``; the set must lie in ``[-max_extent, max_extent]^n``. Redrawn until Assumption 1
    and the group checks pass.
    """
    if m < n + 1:
        raise ValueError(f"a bounded polytope in R^{n} needs m >= n + 1 faces, got m = {m}")
    simplex = np.eye(n + 1) - 1.0 / (n + 1)  # n+1 points in the hyperplane sum = 0
    basis = np.linalg.svd(simplex)[2][:n]  # orthonormal basis of that hyperplane
    base = simplex @ basis.T
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    for _ in range(1000):
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        extra = rng.normal(size=(m - n - 1, n))
        N = np.vstack([base @ Q.T, extra])
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        N = N[rng.permutation(m)]
        d = rng.uniform(*radius, size=m)
        try:
            P = AdmissibleSet(N, -d)
        except ValueError:
            continue
        lo, hi = P.outer.bounding_box(limit=50.0)
        if np.all(np.abs(lo) < max_extent) and np.all(np.abs(hi) < max_extent):
            return N, -d
    raise RuntimeError("could not draw a random bounded polytope")  # pragma: no cover

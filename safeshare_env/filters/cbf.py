r"""Control-barrier-function quadratic-program filter (CBF-QP), batched, and the QP machinery
the myopic projection baseline shares.

Per constraint row ``x_j = s_j p + t_j <= 0`` (unit ``s_j``), the barrier is
``h_j = -x_j - delta`` (``delta``: sampled-data margin), of relative degree two:

.. math::

    \dot h_j = -s_j \dot p,\qquad
    \ddot h_j = -s_j M^{-1} (u - K \dot p - G p).

The exponential (high-order) CBF condition with gains ``k1, k0``

.. math::

    \ddot h_j + k_1 \dot h_j + k_0 h_j \ge 0
    \iff s_j M^{-1} u \le s_j M^{-1}(K \dot p + G p) - k_1 s_j \dot p - k_0 (x_j + \delta)

is linear in ``u``; the filter applies ``u_s = argmin ||u - u_h||^2`` subject to it on every
row of the local constraint set (and ``|u_i| <= u_max`` if given). With ``k1^2 >= 4 k0`` the
characteristic polynomial ``s^2 + k1 s + k0 = (s + l1)(s + l2)`` has real roots
``l1 >= l2 > 0``, and the condition reads ``psi' + l2 psi >= 0`` for
``psi = h' + l1 h``: ``psi >= 0`` is kept, hence ``h >= 0`` (continuous-time safety, given
``psi(0) >= 0``, which holds for a start at rest inside the ``delta``-inset set).

Sampled data (``sampled="zoh"``, the default): the input is held over each inner period
``h_c = control_dt``, so the continuous condition, imposed at the samples only, is not the
condition the plant sees. The ZOH version imposes its exact discrete counterpart on ``psi``,
which is linear in the state:

.. math::

    \psi_j(x_{k+1}) \ge e^{-l_2 h_c}\, \psi_j(x_k),\qquad x_{k+1} = A_d x_k + B_d u,

linear in ``u`` (exact ZOH prediction with the filter's model), divided by ``h_c`` so that its
coefficients are ``s_j M^{-1} + O(h_c)`` (it tends to the continuous condition as
``h_c -> 0``). ``psi >= 0`` then holds at every sample exactly; between samples ``psi`` can dip
by ``O(h_c^2)``, which the margin ``delta`` absorbs. ``sampled="continuous"`` imposes the
continuous condition at the samples (for comparison). Measured on a 300-episode adversarial
campaign (``campaign_cases(300, seed=1)``, ``control_dt = 0.005``, defaults otherwise): with
``delta = 0`` the worst row value reached is ``+3.6e-7`` (ZOH) and ``+9.3e-5`` (continuous);
with the default ``delta = 1e-3`` neither violates and the ZOH version uses ``5e-7`` of the
margin (the continuous one ``1e-4``).

Gains: ``l1 = l2 = 5``/s (``k1 = 10, k0 = 25``, critically damped) brake from speed ``v`` at
about ``v / l1`` from a wall; with unbounded input any positive roots are safe (``k1 = 4,
k0 = 4`` and ``k1 = 20, k0 = 100`` also give zero violations on that campaign), larger ones
brake later and harder.

Non-convex sets (Remark 1) use the shared-control law's local constraint set: the outer rows
and, per obstacle, the face with the largest margin, switched with hysteresis
(:func:`safeshare_env.sets.select_faces`, shared with the law). A face that takes over may
start with ``psi < 0`` (moving fast toward it); the condition then makes ``psi`` recover
at rate ``l2`` (no guarantee, but no violation on Obstacle-v0's tests).

QP backend: DAQP (dense dual active-set, exact to round-off on these small problems); if the
hard QP is infeasible (only possible with ``u_max``), a slack per row, weighted
``slack_weight``, makes it feasible and ``total_infeasible`` counts it. Nothing raises or
returns NaN at run time (a last fallback is ``u_h`` clipped to ``u_max``).

References:
    A. D. Ames et al., "Control barrier functions: theory and applications", ECC 2019;
    W. Xiao and C. Belta, "High-order control barrier functions", IEEE TAC 2022;
    D. Arnström, A. Bemporad, D. Axehill, "A dual active-set solver for embedded quadratic
    programming using recursive LDL^T updates", IEEE TAC 2022 (DAQP).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import daqp
import numpy as np
from numpy.typing import NDArray

from .._validation import check_positive
from ..sets import AdmissibleSet, select_faces
from ..system import LinearMechanicalSystem, zoh
from .base import InterventionEvent, check_law_arguments, common_step_info

__all__ = ["CBF_DEFAULTS", "CBFFilter", "QPFilter", "solve_qp"]

#: defaults of the CBF filter: critically damped ``k0 = k1^2 / 4`` (``l1 = l2 = 5``/s)
CBF_DEFAULTS: dict[str, Any] = {"k1": 10.0, "k0": 25.0, "delta": 1e-3, "sampled": "zoh"}

_INF = 1e30  # DAQP's infinity
_PRIMAL_TOL = 1e-10


def solve_qp(
    A: NDArray, b: NDArray, u_h: NDArray, u_max: float | None = None, slack_weight: float = 1e6
) -> tuple[NDArray, bool]:
    r"""``argmin ||u - u_h||^2`` s.t. ``A u <= b`` (and ``|u_i| <= u_max``), by DAQP.

    If that is infeasible, ``argmin ||u - u_h||^2 + slack_weight ||sigma||^2`` s.t.
    ``A u - sigma <= b``, ``sigma >= 0`` (and the bounds), which always is.

    Returns:
        ``(u, feasible)``: the input (always finite) and whether the hard QP was feasible.
    """
    n, m = len(u_h), len(b)
    # fresh arrays per solve: DAQP takes writable buffers
    H, lo, sense = np.eye(n), np.full(m, -_INF), np.zeros(m if u_max is None else n + m, dtype=np.intc)
    f = -u_h
    if u_max is None:
        x, _, flag, _ = daqp.solve(H, f, A, b, lo, sense, primal_tol=_PRIMAL_TOL)
    else:
        ub = np.full(n, u_max)
        x, _, flag, _ = daqp.solve(
            H, f, A, np.concatenate([ub, b]), np.concatenate([-ub, lo]), sense, primal_tol=_PRIMAL_TOL
        )
    if flag == 1 and np.all(np.isfinite(x)):
        return np.asarray(x, dtype=np.float64), True
    # soft fallback: one slack per row; bounds on (u, sigma) as DAQP's simple bounds
    Hs = np.diag(np.concatenate([np.ones(n), np.full(m, slack_weight)]))
    fs = np.concatenate([f, np.zeros(m)])
    As = np.hstack([A, -np.eye(m)])
    um = _INF if u_max is None else u_max
    ub = np.concatenate([np.full(n, um), np.full(m, _INF), b])
    lb = np.concatenate([np.full(n, -um), np.zeros(m), lo])
    x, _, flag, _ = daqp.solve(Hs, fs, As, ub, lb, np.zeros(2 * m + n, dtype=np.intc), primal_tol=_PRIMAL_TOL)
    if flag in (1, 2) and np.all(np.isfinite(x)):
        return np.asarray(x[:n], dtype=np.float64), False
    u = u_h if u_max is None else np.clip(u_h, -u_max, u_max)  # pragma: no cover (never seen)
    return np.array(u, dtype=np.float64), False


class QPFilter:
    r"""Base of the QP safety filters: ``u_s = argmin ||u - u_h||^2`` s.t. ``A u <= W y + c``.

    Subclasses give the constant ``A`` ``(R, n)``, ``W`` ``(R, 2n)``, ``c`` ``(R,)`` (one row
    per constraint row of ``P_a``; ``y = (p, p')``). Rows outside the local constraint set
    (other faces of an obstacle, virtual rows) are dropped. When ``u_h`` satisfies every kept
    row (and the bounds) ``u_s = u_h`` bit for bit, decided vectorised over the batch, without
    a solve; otherwise one QP per env that needs it.

    Info (as the shared-control law's): ``intervened`` (``u_s != u_h`` at some inner period of
    the step), ``authority`` (-1: ``u_s = u_h`` at the step's last inner period, 0: the filter),
    ``region`` (:meth:`classify`: 2 if the QP would modify the step's last ``u_h`` at the end
    state, some constraint being active; 0 otherwise; never 1), ``total_interventions``
    (inactive -> active transitions), ``total_intervened_steps``. Attributes
    ``total_controller_inner_steps``, ``total_infeasible`` (inner periods whose hard QP was
    infeasible), ``log`` (:class:`InterventionEvent` per env: ``engage`` with the rows ``u_h``
    violated, group 0; ``release``, group -1).
    """

    name = "qp"
    measurement: Literal["state", "output"] = "state"
    def _select_faces(self, score: NDArray, idx: NDArray, hysteresis: float) -> None:
        """The local constraint set (:func:`~safeshare_env.sets.select_faces`) of the envs ``idx``."""
        select_faces(score, self._obstacle_rows, self._face, self.active, idx, hysteresis)

    def __init__(
        self,
        system: LinearMechanicalSystem,
        admissible_set: AdmissibleSet,
        control_dt: float,
        num_envs: int = 1,
        *,
        u_max: float | None = None,
        slack_weight: float = 1e6,
        face_hysteresis: float = 0.02,
    ) -> None:
        control_dt, num_envs = check_law_arguments(system, admissible_set, control_dt, num_envs)
        self.system = system
        self.set = admissible_set
        self.control_dt = control_dt
        self.u_max = None if u_max is None else check_positive(u_max, "u_max")
        self.slack_weight = check_positive(slack_weight, "slack_weight")
        self.face_hysteresis = check_positive(face_hysteresis, "face_hysteresis", strict=False)
        self.num_envs = N = int(num_envs)
        self.n = system.n
        rows = admissible_set.rows
        self.S, self.T = rows.S, rows.T
        self._real = rows.owner != -2  # virtual rows are never in danger
        self._obstacle_rows = rows.obstacle_rows
        self._face = np.zeros((N, len(self._obstacle_rows)), dtype=np.intp)
        self.active = np.ones((N, len(self.S)), dtype=bool)
        self._kept = self.active & self._real  # the rows imposed on each env
        self._all = np.arange(N)
        self._Ad, self._Bd = zoh(system.A, system.B, self.control_dt)
        self.authority = np.full(N, -1, dtype=np.intp)
        self._filtering = np.zeros(N, dtype=bool)  # u_s != u_h at the last inner period
        self._last_u_h = np.zeros((N, self.n))
        self.log: list[list[InterventionEvent]] = [[] for _ in range(N)]
        self.total_interventions = np.zeros(N, dtype=np.int64)
        self.total_intervened_steps = np.zeros(N, dtype=np.int64)
        self.total_controller_inner_steps = np.zeros(N, dtype=np.int64)
        self.total_infeasible = np.zeros(N, dtype=np.int64)
        self.begin_step()

    # -- the constraints A u <= W y + c ------------------------------------------------------------
    def _set_constraints(self, A: NDArray, W: NDArray, c: NDArray) -> None:
        """Install ``A`` ``(R, n)``, ``W`` ``(R, 2n)``, ``c`` ``(R,)`` (subclasses, once)."""
        self._A, self._c = A, c
        self._AT, self._WT = np.ascontiguousarray(A.T), np.ascontiguousarray(W.T)

    @property
    def A(self) -> NDArray:
        """``(R, n)`` constraint matrix, the same for every env."""
        return self._A

    def rhs(self, p: NDArray, v: NDArray) -> NDArray:
        """``(N, R)`` right-hand sides ``b = W (p, p') + c``."""
        return np.hstack([p, v]) @ self._WT + self._c

    def constraints(self, y: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """``(A, b, kept)`` at the measurement ``y`` ``(N, 2n)``: the filter imposes
        ``A[kept[i]] u <= b[i, kept[i]]`` on env ``i`` (its current local constraint set)."""
        return self._A, np.asarray(y, dtype=np.float64) @ self._WT + self._c, self._kept.copy()

    def _split(self, y: NDArray) -> tuple[NDArray, NDArray]:
        y = np.asarray(y, dtype=np.float64)
        return y[:, : self.n], y[:, self.n :]

    # -- episode and step bookkeeping ---------------------------------------------------------
    def reset(
        self,
        y: NDArray,
        t: float = 0.0,
        index: NDArray | None = None,
        reference: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> None:
        idx = self._all if index is None else np.asarray(index)
        p, _ = self._split(np.asarray(y, dtype=np.float64).reshape(len(idx), -1))
        self.authority[idx] = -1
        self._filtering[idx] = False
        self._last_u_h[idx] = 0.0
        self.active[idx] = True
        if self._obstacle_rows:
            self._select_faces(p @ self.S.T + self.T, idx, hysteresis=0.0)
        self._kept = self.active & self._real
        for i in idx:
            self.log[int(i)] = []
        for arr in (
            self.total_interventions,
            self.total_intervened_steps,
            self.total_controller_inner_steps,
            self.total_infeasible,
        ):
            arr[idx] = 0

    def begin_step(self) -> None:
        self._step_intervened = np.zeros(self.num_envs, dtype=bool)

    def classify(
        self,
        p: NDArray,
        v: NDArray,
        u_h: NDArray | None = None,
        kept: NDArray | None = None,
        index: NDArray | None = None,
    ) -> NDArray:
        """Region code per row of ``p, v`` (any batch): 2 where the QP would modify ``u_h``
        (default 0) on the rows ``kept`` (default: the outer rows and each obstacle's face of
        largest margin), 0 elsewhere. ``index`` (the envs the rows belong to) is accepted for
        the common signature; the QP filters keep no per-env region state."""
        p, v = np.asarray(p, dtype=np.float64), np.asarray(v, dtype=np.float64)
        if kept is None:
            kept = np.broadcast_to(self._real, (len(p), len(self.S))).copy()
            x = p @ self.S.T + self.T
            for R in self._obstacle_rows:
                kept[:, R] = False
                kept[np.arange(len(p)), R[np.argmin(x[:, R], axis=1)]] = True
        u = np.zeros_like(p) if u_h is None else u_h
        would = ((u @ self._AT > self.rhs(p, v)) & kept).any(-1)
        return np.where(would, 2, 0)

    def step_info(self, y_end: NDArray) -> dict[str, Any]:
        p, v = self._split(y_end)
        return common_step_info(self, self.classify(p, v, self._last_u_h, self._kept))

    # -- the law ------------------------------------------------------------------------------
    def __call__(
        self,
        t: float | NDArray,
        y: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> NDArray:
        y = np.asarray(y, dtype=np.float64)
        if self._obstacle_rows:
            self._select_faces(y[:, : self.n] @ self.S.T + self.T, self._all, self.face_hysteresis)
            self._kept = self.active & self._real
        b = y @ self._WT + self._c
        bad = ((u_h @ self._AT > b) & self._kept).any(-1)
        if self.u_max is not None:
            bad |= (np.abs(u_h) > self.u_max).any(-1)
        self._last_u_h = np.array(u_h, dtype=np.float64)
        if not bad.any():  # every env's operator input satisfies its constraints: u_s = u_h exactly
            if self._filtering.any():
                self._bookkeep(t, np.zeros(self.num_envs, dtype=bool), u_h, b)
            return u_h
        u_s = np.array(u_h, dtype=np.float64)
        for i in np.flatnonzero(bad):
            J = self._kept[i]
            u_s[i], feasible = solve_qp(self._A[J], b[i, J], u_h[i], self.u_max, self.slack_weight)
            if not feasible:
                self.total_infeasible[i] += 1
        mod = (u_s != u_h).any(-1)
        self._step_intervened |= mod
        self.total_controller_inner_steps += mod
        self._bookkeep(t, mod, u_h, b)
        return u_s

    def _bookkeep(self, t: float | NDArray, mod: NDArray, u_h: NDArray, b: NDArray) -> None:
        """Transitions of this inner period (``mod``: ``u_s != u_h``), logged."""
        engage = mod & ~self._filtering
        release = ~mod & self._filtering
        for i in np.flatnonzero(engage):
            rows = np.flatnonzero((self._A @ u_h[i] > b[i]) & self._kept[i])
            ti = float(t[i]) if np.ndim(t) else float(t)
            self.log[i].append(InterventionEvent(ti, "engage", 0, tuple(rows.tolist())))
        for i in np.flatnonzero(release):
            ti = float(t[i]) if np.ndim(t) else float(t)
            self.log[i].append(InterventionEvent(ti, "release", -1, ()))
        self.total_interventions += engage
        self._filtering = mod
        self.authority = np.where(mod, 0, -1).astype(np.intp)


class CBFFilter(QPFilter):
    r"""Exponential CBF-QP filter for the relative-degree-two rows of ``P_a`` (module docstring).

    Args:
        system: the filter's (nominal) model of the plant (1).
        admissible_set: ``P_a`` with its rows.
        control_dt: the inner period (s) at which the filter is evaluated.
        num_envs: batch size ``N``.
        k1, k0: CBF gains of ``h'' + k1 h' + k0 h >= 0``, ``k1 > 0``, ``0 < k0 <= k1^2 / 4``
            (real roots; default critically damped, both roots at 5/s).
        delta: sampled-data margin (length): the barrier is ``h = -x - delta``, ``>= 0``.
        sampled: ``"zoh"`` (exact ZOH version of the condition, default) or ``"continuous"``.
        u_max: optional bound ``|u_i| <= u_max`` on the applied input (None: unbounded).
        slack_weight: weight of the slacks when the bounded QP is infeasible.
        face_hysteresis: non-convex sets: face switching hysteresis (length), as the
            shared-control law's.

    Raises:
        TypeError, ValueError: a parameter of the wrong type or out of range.
    """

    name = "cbf"

    def __init__(
        self,
        system: LinearMechanicalSystem,
        admissible_set: AdmissibleSet,
        control_dt: float,
        num_envs: int = 1,
        *,
        k1: float = CBF_DEFAULTS["k1"],
        k0: float = CBF_DEFAULTS["k0"],
        delta: float = CBF_DEFAULTS["delta"],
        sampled: Literal["zoh", "continuous"] = CBF_DEFAULTS["sampled"],
        u_max: float | None = None,
        slack_weight: float = 1e6,
        face_hysteresis: float = 0.02,
    ) -> None:
        super().__init__(
            system, admissible_set, control_dt, num_envs,
            u_max=u_max, slack_weight=slack_weight, face_hysteresis=face_hysteresis,
        )
        self.k1 = check_positive(k1, "k1")
        self.k0 = check_positive(k0, "k0")
        self.delta = check_positive(delta, "delta", strict=False)
        disc = self.k1**2 - 4.0 * self.k0
        if disc < -1e-12 * self.k1**2:
            raise ValueError(
                f"k1^2 must be >= 4 k0 (real roots of s^2 + k1 s + k0; critically damped k0 = k1^2/4), "
                f"got k1={k1}, k0={k0}"
            )
        if sampled not in ("zoh", "continuous"):
            raise ValueError(f"sampled must be 'zoh' or 'continuous', got {sampled!r}")
        self.sampled = sampled
        r = math.sqrt(max(disc, 0.0))
        self.l1, self.l2 = (self.k1 + r) / 2.0, (self.k1 - r) / 2.0  # l1 >= l2 > 0
        n, h, S, Minv = self.n, self.control_dt, self.S, system.M_inv
        Td = self.T + self.delta
        if sampled == "continuous":
            # S M^-1 u <= S M^-1 (G p + K v) - k1 S v - k0 (S p + T + delta)
            W = S @ Minv @ np.hstack([system.G, system.K]) - np.hstack([self.k0 * S, self.k1 * S])
            self._set_constraints(S @ Minv, W, -self.k0 * Td)
        else:
            # psi(y_{k+1}) = -S (Ad_v + l1 Ad_p) y - S (Bd_v + l1 Bd_p) u - l1 (T + delta)
            #   >= rho psi(y) = rho (-[l1 S, S] y - l1 (T + delta)); divided by h
            Ad, Bd = self._Ad, self._Bd
            self._rho = rho = math.exp(-self.l2 * h)
            W = (-S @ (Ad[n:] + self.l1 * Ad[:n]) + rho * np.hstack([self.l1 * S, S])) / h
            self._set_constraints(S @ (Bd[n:] + self.l1 * Bd[:n]) / h, W, -self.l1 * (1.0 - rho) * Td / h)

    def psi(self, p: NDArray, v: NDArray) -> NDArray:
        """``psi = h' + l1 h`` per row, ``(N, R)``: the filter keeps it >= 0."""
        x = p @ self.S.T + self.T
        return -(v @ self.S.T) - self.l1 * (x + self.delta)

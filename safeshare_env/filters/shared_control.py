r"""The shared-control law of Jiang and Astolfi as a batched input law (Section IV-A).

At every inner period the law classifies the state against every constraint row (5), keeps one
authority per environment -- the operator or one constraint group -- by the hysteresis switch
(14), and applies ``u_s = u_h`` (bit for bit) under operator authority or the group's
backstepping input (9) otherwise:

- operator -> group: when some row is in danger; the group of least Lyapunov value (13) among
  those that contain every row now in danger (or, if none does, that contain the most of them);
- group i -> group j: when a row that group i does not contain comes into danger;
- group i -> operator: when every row of group i is safe (the state is in ``R_s^i``) and no row
  is in danger.

The reference ``p_d`` is the task's (tracking) or, in free driving, the operator's intended
motion: the h-closed-loop ``M p_d'' + K p_d' + G p_d = u_h``, equal to the state while the
operator has authority (it is set from the state when the controller engages) and free-running
while the controller has it (MATH.md).

References:
    Jiang and Astolfi, eq. (5)-(9), (13), (14), Lemma 2, Theorem 1.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .._validation import check_positive
from ..sets import AdmissibleSet
from ..system import LinearMechanicalSystem, zoh
from .barrier import backstepping, lyapunov, reference_rows, row_danger, row_regions, row_safe
from .base import InterventionEvent, check_law_arguments, common_step_info

__all__ = ["SharedControlLaw", "SHARED_CONTROL_DEFAULTS"]

#: defaults of the law's parameters (lengths in the units of ``p``)
SHARED_CONTROL_DEFAULTS: dict[str, float] = {
    "b1": 0.3,
    "b2": 0.6,
    "eta": 5.0,
    "gamma": 2.0,
    "eps": 0.05,
}


class SharedControlLaw:
    r"""Hysteresis shared-control law (14) with the backstepping controller (9), batched.

    Args:
        system: the filter's (nominal) model of the plant (1).
        admissible_set: ``P_a`` with its rows and constraint groups.
        control_dt: the inner period (s) at which the law is evaluated.
        num_envs: batch size ``N``.
        b1, b2: region widths of (5), ``b2 > b1 > 0``.
        eta: damping gain of (9), ``> 0``.
        gamma: shape of the saturated reference (6), ``> 0``.
        eps: inset of the saturated reference (6), ``0 < eps < b1``.
        lookahead: sampled-data lookahead of one inner period in the danger test
            (:func:`~safeshare_env.filters.barrier.row_regions`).
        guard: sampled-data guard: under controller authority, if the input of (9) held over
            the next inner period would bring a row within ``eps / 10`` of its wall at the next
            sample (exact ZOH prediction with the filter's model), correct it by the smallest
            change that keeps every such row at ``-eps / 10``. It fires only where the
            continuous-time law, sampled, is too slow (fast approaches); ``total_guard_fires``
            counts it.
        row_coordinates: velocity error of (13) in row coordinates (decoupled rows; see
            :func:`~safeshare_env.filters.barrier.backstepping`); False: (9) as corrected in MATH.md.
        face_hysteresis: non-convex sets (Remark 1): per obstacle, the local constraint is the
            face with the largest margin; another face takes over only when it beats the
            current one by this length (no chattering at the obstacle's vertices).

    Raises:
        TypeError, ValueError: a parameter of the wrong type or out of range.
    """

    name = "state"
    measurement: Literal["state", "output"] = "state"

    def __init__(
        self,
        system: LinearMechanicalSystem,
        admissible_set: AdmissibleSet,
        control_dt: float,
        num_envs: int = 1,
        *,
        b1: float = SHARED_CONTROL_DEFAULTS["b1"],
        b2: float = SHARED_CONTROL_DEFAULTS["b2"],
        eta: float = SHARED_CONTROL_DEFAULTS["eta"],
        gamma: float = SHARED_CONTROL_DEFAULTS["gamma"],
        eps: float = SHARED_CONTROL_DEFAULTS["eps"],
        lookahead: bool = True,
        guard: bool = True,
        face_hysteresis: float = 0.02,
        row_coordinates: bool = True,
    ) -> None:
        control_dt, num_envs = check_law_arguments(system, admissible_set, control_dt, num_envs)
        self.b1 = check_positive(b1, "b1")
        self.b2 = check_positive(b2, "b2")
        self.eta = check_positive(eta, "eta")
        self.gamma = check_positive(gamma, "gamma")
        self.eps = check_positive(eps, "eps")
        if not self.b2 > self.b1:
            raise ValueError(f"b2 must be larger than b1 (safe and danger sets disjoint), got b1={b1}, b2={b2}")
        if not self.eps < self.b1:
            raise ValueError(f"eps must be smaller than b1, got eps={eps}, b1={b1}")
        self.system = system
        self.set = admissible_set
        self.control_dt = control_dt
        self._lookahead = self.control_dt if lookahead else 0.0
        self._guard = bool(guard)
        self.row_coordinates = bool(row_coordinates)
        self.num_envs = int(num_envs)
        rows = admissible_set.rows
        self.S, self.T = rows.S, rows.T
        self.groups = rows.groups  # (G, n)
        self.group_S = rows.S[rows.groups]  # (G, n, n)
        self.group_S_inv = rows.group_S_inv  # (G, n, n)
        self.member = np.zeros((len(self.groups), len(self.S)), dtype=bool)  # (G, R)
        np.put_along_axis(self.member, self.groups, True, axis=1)
        self._Ad, self._Bd = zoh(system.A, system.B, self.control_dt)
        n, N = system.n, self.num_envs
        self.n = n
        self.authority = np.full(N, -1, dtype=np.intp)  # -1: operator, else group index
        self.p_d = np.zeros((N, n))
        self.v_d = np.zeros((N, n))
        self.active = np.ones((N, len(self.S)), dtype=bool)  # local constraint set (non-convex)
        self.face_hysteresis = check_positive(face_hysteresis, "face_hysteresis", strict=False)
        self._obstacle_rows = [np.flatnonzero(rows.owner == k) for k in range(rows.n_obstacles)]
        self._face = np.zeros((N, len(self._obstacle_rows)), dtype=np.intp)  # chosen row per obstacle
        self.log: list[list[InterventionEvent]] = [[] for _ in range(N)]
        self.total_interventions = np.zeros(N, dtype=np.int64)
        self.total_intervened_steps = np.zeros(N, dtype=np.int64)
        self.total_controller_inner_steps = np.zeros(N, dtype=np.int64)
        self.total_emergencies = np.zeros(N, dtype=np.int64)
        self.total_guard_fires = np.zeros(N, dtype=np.int64)
        self.begin_step()

    # -- episode and step bookkeeping ---------------------------------------------------------
    def _split(self, y: NDArray) -> tuple[NDArray, NDArray]:
        n = self.n
        return y[:, :n], y[:, n:]

    def reset(
        self,
        y: NDArray,
        t: float = 0.0,
        index: NDArray | None = None,
        reference: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> None:
        idx = np.arange(self.num_envs) if index is None else np.asarray(index)
        p, v = self._split(np.asarray(y, dtype=np.float64).reshape(len(idx), -1))
        self.authority[idx] = -1
        self.p_d[idx] = p
        self.v_d[idx] = v
        self.active[idx] = True
        if self._obstacle_rows:
            self._select_faces(p @ self.S.T + self.T, idx, hysteresis=0.0)
        for i in idx:
            self.log[int(i)] = []
        for arr in (
            self.total_interventions,
            self.total_intervened_steps,
            self.total_controller_inner_steps,
            self.total_emergencies,
            self.total_guard_fires,
        ):
            arr[idx] = 0

    def _select_faces(self, x: NDArray, idx: NDArray, hysteresis: float) -> None:
        """Local constraint set (Remark 1, MATH.md): per obstacle keep the face with the largest
        margin (``-x``), switching only when another face beats it by ``hysteresis``."""
        ar = np.arange(len(idx))
        for k, R in enumerate(self._obstacle_rows):
            xk = x[:, R]
            best = R[np.argmin(xk, axis=1)]
            cur = self._face[idx, k]
            if hysteresis > 0.0:
                x_cur = x[ar, cur]
                x_best = x[ar, best]
                best = np.where(x_best < x_cur - hysteresis, best, cur)
            self._face[idx, k] = best
            self.active[np.ix_(idx, R)] = False
            self.active[idx, best] = True

    def begin_step(self) -> None:
        self._end_region = None
        N = self.num_envs
        self._step_intervened = np.zeros(N, dtype=bool)
        self._step_engaged = np.zeros(N, dtype=bool)

    def fast_forward(self, samples: NDArray) -> int:
        """Fast path of a single env (MATH.md, *Discrete time*).

        Given the ``K + 1`` states ``(K + 1, 2n)`` of a step under ``u_s = u_h`` (the inner
        samples ``x_0 .. x_{K-1}`` and the end state ``x_K``), return how many leading samples
        the law would have passed untouched (operator authority, no row in danger), and update
        the law's state as if it had been called at each of them. The env steps those in one go
        and calls the law from the first sample in danger on. If all ``K`` pass, the region of
        ``x_K`` is kept for :meth:`step_info`.
        """
        self._end_region = None
        if self.num_envs != 1 or self.authority[0] >= 0:
            return 0
        n, K = self.n, len(samples) - 1
        p, v = samples[:, :n], samples[:, n:]
        x = p @ self.S.T + self.T
        xd = v @ self.S.T
        if self._obstacle_rows:  # sequential: face selection has memory (hysteresis)
            faces = np.empty((K + 1, len(self._obstacle_rows)), dtype=np.intp)
            active = np.empty((K + 1, len(self.S)), dtype=bool)
            saved = self._face.copy(), self.active.copy()
            for j in range(K + 1):
                self._select_faces(x[j : j + 1], np.arange(1), self.face_hysteresis)
                faces[j], active[j] = self._face[0], self.active[0]
        else:
            active = self.active
        danger, safe = row_regions(x, xd, self.b1, self.b2, self._lookahead)
        danger &= active
        bad = danger[:K].any(-1)
        j = int(np.argmax(bad)) if bad.any() else K
        if j == K:
            safe_end = (safe[K] | ~(active[K] if self._obstacle_rows else active[0])).all()
            self._end_region = np.array([2 if danger[K].any() else (0 if safe_end else 1)])
        if self._obstacle_rows:  # the face state after the samples the fast path took
            if j == 0:
                self._face[:], self.active[:] = saved
            else:
                self._face[0], self.active[0] = faces[j - 1], active[j - 1]
        return j

    def classify(self, p: NDArray, v: NDArray) -> NDArray:
        """Region code per env: 0 safe (``R_s``), 1 hysteresis, 2 danger (``R_d``)."""
        x = p @ self.S.T + self.T
        xd = v @ self.S.T
        danger, safe = row_regions(x, xd, self.b1, self.b2, self._lookahead)
        danger &= self.active
        safe |= ~self.active
        return np.where(danger.any(-1), 2, np.where(safe.all(-1), 0, 1))

    def step_info(self, y_end: NDArray) -> dict[str, Any]:
        region = getattr(self, "_end_region", None)
        if region is None:
            p, v = self._split(np.asarray(y_end, dtype=np.float64))
            region = self.classify(p, v)
        self._end_region = None
        return common_step_info(self, region)

    # -- the law ------------------------------------------------------------------------------
    def __call__(
        self,
        t: float,
        y: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> NDArray:
        p, v = self._split(y)
        return self._law(t, p, v, u_h, reference)

    #: per-env state, sliced by :meth:`call_subset`
    _PER_ENV = (
        "authority",
        "p_d",
        "v_d",
        "active",
        "_face",
        "total_interventions",
        "total_intervened_steps",
        "total_controller_inner_steps",
        "total_emergencies",
        "total_guard_fires",
        "_step_intervened",
        "_step_engaged",
    )

    def call_subset(
        self,
        index: NDArray,
        t: float | NDArray,
        y: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> NDArray:
        """The law for the envs ``index`` only (``y, u_h, reference`` restricted to them): the
        vector env's fast path calls it for the envs that are not simply passed through."""
        saved = {k: getattr(self, k) for k in self._PER_ENV}
        saved_log, saved_n = self.log, self.num_envs
        for k, arr in saved.items():
            setattr(self, k, arr[index])
        self.log = [saved_log[i] for i in index]  # the same lists: appends land in place
        self.num_envs = len(index)
        try:
            return self(t[index] if np.ndim(t) else t, y, u_h, reference)
        finally:
            for k, arr in saved.items():
                arr[index] = getattr(self, k)
                setattr(self, k, arr)
            self.log, self.num_envs = saved_log, saved_n

    def _law(
        self,
        t: float,
        p: NDArray,
        v: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None,
        x: NDArray | None = None,
        xd: NDArray | None = None,
    ) -> NDArray:
        """Shared by both feedback modes: ``p, v`` are the state (or its estimate); ``x, xd``
        the row values and rates (default ``S p + T``, ``S v``; tightened for output feedback)."""
        if x is None:
            x = p @ self.S.T + self.T
            xd = v @ self.S.T
        if self._obstacle_rows:
            self._select_faces(x, np.arange(self.num_envs), self.face_hysteresis)
        danger = row_danger(x, xd, self.b1, self._lookahead) & self.active
        any_danger = danger.any(-1)
        auth = self.authority
        op = auth < 0
        ctrl = ~op
        if not any_danger.any() and not ctrl.any():
            return u_h  # every operator in authority, no danger: u_s = u_h exactly
        safe = row_safe(x, xd, self.b2) | ~self.active
        # controller -> operator: state in R_s^i and no danger anywhere
        g = np.where(ctrl, auth, 0)
        release = ctrl & ~any_danger & np.take_along_axis(safe, self.groups[g], axis=1).all(-1)
        # operator -> group, or group -> group when a danger arises that i does not cover
        uncovered = (danger & ~self.member[g]).any(-1)
        need = any_danger & (op | uncovered)
        if self._obstacle_rows:  # the group in authority left the local constraint set
            stale = ctrl & ~np.take_along_axis(self.active, self.groups[g], axis=1).all(-1)
            release &= ~stale
            need |= stale
        if need.any():
            idx = np.flatnonzero(need)
            if reference is None:  # free driving: the intent starts from the state at engagement
                eng = idx[auth[idx] < 0]
                self.p_d[eng] = p[eng]
                self.v_d[eng] = v[eng]
            new_g = self._select_group(idx, p, v, x, danger, safe, u_h, reference)
            for i, gi in zip(idx, new_g):
                kind = "engage" if auth[i] < 0 else "switch"
                ti = float(t[i]) if np.ndim(t) else float(t)
                self.log[i].append(InterventionEvent(ti, kind, int(gi), tuple(np.flatnonzero(danger[i]).tolist())))
            self.total_interventions[idx[auth[idx] < 0]] += 1
            self._step_engaged[idx[auth[idx] < 0]] = True
            auth[idx] = new_g
        if release.any():
            for i in np.flatnonzero(release):
                ti = float(t[i]) if np.ndim(t) else float(t)
                self.log[i].append(InterventionEvent(ti, "release", -1, ()))
            auth[release] = -1
        ctrl = auth >= 0
        if not ctrl.any():
            return u_h
        u_s = u_h.copy()
        ci = np.flatnonzero(ctrl)
        u_s[ci] = self._control(ci, p[ci], v[ci], x[ci], xd[ci], u_h[ci], reference)
        self._step_intervened[ci] = True
        self.total_controller_inner_steps[ci] += 1
        self.total_emergencies[ci] += ((x[ci] >= 0.0) & self.active[ci]).any(-1)
        if reference is None:  # free-running intent under u_h, exact ZOH of the nominal model
            n = self.n
            xs = np.hstack([self.p_d[ci], self.v_d[ci]]) @ self._Ad.T + u_h[ci] @ self._Bd.T
            self.p_d[ci], self.v_d[ci] = xs[:, :n], xs[:, n:]
        return u_s

    def _reference_rows(
        self, idx: NDArray, u_h: NDArray, reference: tuple[NDArray, NDArray, NDArray] | None
    ) -> tuple[NDArray, NDArray, NDArray]:
        """(6) on every row for the envs ``idx``; ``u_h`` already restricted to ``idx``."""
        if reference is None:
            pd, vd = self.p_d[idx], self.v_d[idx]
            ad = self.system.acceleration(pd, vd, u_h)
        else:
            pd, vd, ad = (np.asarray(r)[idx] for r in reference)
        m = pd @ self.S.T + self.T
        return reference_rows(m, vd @ self.S.T, ad @ self.S.T, self.eps, self.gamma)

    def _select_group(
        self,
        idx: NDArray,
        p: NDArray,
        v: NDArray,
        x: NDArray,
        danger: NDArray,
        safe: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None,
    ) -> NDArray:
        """Group for the envs ``idx`` whose danger needs a (new) group.

        Eligible groups (all rows in the local constraint set) that contain every row in danger
        (or, if none does, the most of them); among those, the ones that also contain the most
        rows that are not safe, then the most rows within ``b2`` of their wall (the corner the
        state is in); among those, the one of least Lyapunov value ``L`` (13), as in (14).
        """
        x_r, xr_d, _ = self._reference_rows(idx, u_h[idx], reference)
        G = self.groups
        L = lyapunov(
            self.group_S_inv, x[idx][:, G], v[idx][:, None, :], x_r[:, G], xr_d[:, G],
            self.group_S if self.row_coordinates else None,
        )
        dz = danger[idx]
        unsafe = ~safe[idx]
        near = x[idx] > -self.b2
        base = len(self.S) + 1
        # lexicographic score: rows in danger covered, then other non-safe rows, then near rows
        cover = lambda mask: (mask[:, None, :] & self.member[None]).sum(-1)  # noqa: E731
        score = (cover(dz) * base + cover(unsafe)) * base + cover(near)
        eligible = self.active[idx][:, G].all(-1)
        score = np.where(eligible, score, -1)
        best = score == score.max(axis=1, keepdims=True)
        L = np.where(best, L, np.inf)
        # ties among infinite L (a row already at the boundary): most coverage, first group
        return np.where(np.isfinite(L).any(1), np.argmin(L, axis=1), np.argmax(best, axis=1))

    def _control(
        self,
        idx: NDArray,
        p: NDArray,
        v: NDArray,
        x: NDArray,
        xd: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None,
    ) -> NDArray:
        """Input of the backstepping controller (9) of each env's group in authority."""
        g = self.authority[idx]
        rows = self.groups[g]  # (k, n)
        x_r, xr_d, xr_dd = self._reference_rows(idx, u_h, reference)
        take = lambda a: np.take_along_axis(a, rows, axis=1)  # noqa: E731
        off = self._row_rate_offset(idx)
        a, _ = backstepping(
            self.group_S[g],
            self.group_S_inv[g],
            take(x),
            take(xd),
            v,
            take(x_r),
            take(xr_d),
            take(xr_dd),
            self.eta,
            None if off is None else take(off[0]),
            None if off is None else take(off[1]),
            self.row_coordinates,
        )
        u = self._to_input(idx, p, v, a)
        if self._guard:
            u = self._guarded(idx, p, v, u)
        return u

    # -- hooks that output feedback overrides -----------------------------------------------------
    def _row_rate_offset(self, idx: NDArray) -> tuple[NDArray, NDArray] | None:
        """Known part ``o, o'`` of the rows' rate beyond ``S v`` (none for state feedback)."""
        return None

    def _row_tightening(self, idx: NDArray) -> NDArray | float:
        """What is added to ``S p + T`` to get the rows the filter guards (0 here)."""
        return 0.0

    def _to_input(self, idx: NDArray, p: NDArray, v: NDArray, a: NDArray) -> NDArray:
        """Input that realises the commanded acceleration: ``M a + K p' + G p``."""
        return self.system.input_for(p, v, a)

    def _guarded(self, idx: NDArray, p: NDArray, v: NDArray, u: NDArray) -> NDArray:
        """Sampled-data guard: keep every active row below ``-eps/10`` at the next sample."""
        n = self.n
        delta = 0.1 * self.eps
        Ad_p, Bd_p = self._Ad[:n], self._Bd[:n]
        free = np.hstack([p, v]) @ Ad_p.T  # next position with zero input
        T = self.T + self._row_tightening(idx)
        nxt = (free + u @ Bd_p.T) @ self.S.T + T
        bad = (nxt > -delta) & self.active[idx]
        rows_bad = np.flatnonzero(bad.any(-1))
        for k in rows_bad:
            uk = u[k].copy()
            J = bad[k].copy()
            for _ in range(len(self.S)):
                C = self.S[J] @ Bd_p  # (|J|, n)
                Tk = T[k] if np.ndim(T) == 2 else T
                target = -delta - (free[k] @ self.S[J].T + Tk[J])
                # smallest change of uk that puts the rows J exactly at -delta
                uk = uk + np.linalg.lstsq(C, target - C @ uk, rcond=None)[0]
                r = (free[k] + uk @ Bd_p.T) @ self.S.T + Tk
                newly = (r > -delta * 0.999) & self.active[idx[k]] & ~J
                if not newly.any():
                    break
                J |= newly
            u[k] = uk
            self.total_guard_fires[idx[k]] += 1
        return u

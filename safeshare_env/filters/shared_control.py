r"""The shared-control law of Jiang and Astolfi as a batched input law (Section IV-A).

At every inner period the law classifies the state against every constraint row (5), keeps one
authority per environment -- the operator or one constraint group -- by the hysteresis switch
(14), and applies ``u_s = u_h`` (bit for bit) under operator authority or the group's
backstepping input (9) otherwise:

- operator -> group: when some row is in danger; the group of least Lyapunov value (13) among
  those that contain every row now in danger (or, if none does, that contain the most of them);
- group i -> group j: when a row that group i does not contain comes into danger;
- group i -> operator: when every row of group i is safe (the state is in ``R_s^i``) and no row
  is in danger -- the paper's release, ``release="paper"`` (default). Under a persistent push it
  hands authority back the moment the state is safe, and the push engages it again: the authority
  chatters. Two stricter releases keep (14)'s engagement and add a condition to the release:

  - ``release="predictive"``: release only if holding the operator's current ``u_h`` for
    ``release_horizon`` seconds keeps the state out of danger (5) and certified, by the exact
    ZOH prediction of the model (the multi-step check of predictive safety filters), at
    ``RELEASE_SAMPLES`` (or fewer) evenly spaced instants over the horizon, a whole number of
    ``control_dt`` apart (the next period's sample is the engagement test's own);
  - ``release="dwell"``: release only after the controller has held authority ``dwell`` seconds.

  A release rule only delays the hand-back: the controller's input is certified at every period
  whoever holds authority, so safety (Theorem 1 as hardened below) and the pass-through claim
  (``u_s = u_h`` bit for bit under operator authority) hold under every rule.

Sampled-data hardening (where and why the law departs from the paper; docs/math-notes.md, note 4): the law runs
every ``control_dt`` and keeps the :class:`~safeshare_env.filters.certificate.BrakingCertificate`
invariant -- every sample's position *and* its braking stopping point at least ``delta`` inside
the (local) set -- by the exact ZOH map of its model:

- danger (5) also holds for every row that the operator's ``u_h``, held one period, would take
  out of the certified set (proximity and acceleration included, not the first-order
  ``x + h x'``); so the controller engages before, never after, the state is out of reach, and
  releases only when ``u_h`` keeps the state certified for the next period;
- every input of the controller is limited to the certified set (the largest step from the
  brake toward (9)): one period's input cannot throw the state, whatever the barrier term;
- groups whose ``S^i`` is ill-conditioned (``cond > max_group_condition``) are not chosen.

Outside that band (the state certified and ``u_h`` keeping it so) the paper's claims hold as
stated: in ``R_s`` and away from that band ``u_s = u_h`` bit for bit.

The reference ``p_d`` is the task's (tracking) or, in free driving, the operator's intended
motion: the h-closed-loop ``M p_d'' + K p_d' + G p_d = u_h``, equal to the state while the
operator has authority (it is set from the state when the controller engages) and free-running
while the controller has it (docs/math.md#free-driving-intent).

References:
    Jiang and Astolfi, eq. (5)-(9), (13), (14), Lemma 2, Theorem 1.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .._validation import check_positive
from ..sets import AdmissibleSet, select_faces
from ..system import LinearMechanicalSystem, zoh
from .barrier import backstepping, lyapunov, reference_rows, row_danger, row_safe
from .base import InterventionEvent, check_law_arguments, common_step_info
from .certificate import BrakingCertificate
from ..law.compiled import BACKENDS, Column
from .envelope import check_envelope
from ..law.layout import RELEASE_RULES, layout

__all__ = ["SharedControlLaw", "SHARED_CONTROL_DEFAULTS"]

#: the most instants the predictive release checks over its horizon (its cost per check)
RELEASE_SAMPLES = 50

#: defaults of the law's parameters (lengths in the units of ``p``)
SHARED_CONTROL_DEFAULTS: dict[str, float] = {
    "b1": 0.3,
    "b2": 0.6,
    "eta": 5.0,
    "gamma": 2.0,
    "eps": 0.05,
    "brake_rate": 40.0,
    "max_group_condition": 30.0,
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
        brake_rate: ``k_b`` (1/s) of the certificate's braking backup (``v+ = exp(-k_b h) v``);
            the stopping point is about ``p + v / k_b``.
        delta: the certified margin (a length, ``0 < delta < eps``; default ``eps / 4``): every
            sample keeps ``p`` at least ``delta`` inside the (local) set.
        max_group_condition: groups whose ``S^i`` has a larger condition number are not chosen
            (``v* = S^-1 (...)`` scales with it).
        guard: keep the certificate (default). ``False`` runs the paper's law as sampled, with
            no certificate (for tests and comparisons: it is not safe in general).
            ``total_guard_fires`` counts the inner periods at which the certificate limited the
            controller's input.
        row_coordinates: velocity error of (13) in row coordinates (decoupled rows; see
            :func:`~safeshare_env.filters.barrier.backstepping`); False: (9) as corrected in docs/math.md#controller-9.
        release: when the controller hands authority back (module docstring): ``"paper"``
            (14) as published, ``"predictive"`` or ``"dwell"``.
        release_horizon: ``release="predictive"``: how long (s) the operator's held ``u_h`` must
            keep the state out of danger and certified (rounded up to whole ``control_dt``).
        dwell: ``release="dwell"``: the least time (s) the controller holds authority (rounded
            to whole ``control_dt``, at least one period).
        face_hysteresis: non-convex sets (Remark 1): per obstacle, the local constraint is the
            face with the largest margin; another face takes over only when it beats the
            current one by this length (no chattering at the obstacle's vertices).
        backend: ``"numba"`` (default): the envs step the law as compiled kernels
            (:mod:`safeshare_env.law`), every inner period of an operator step in one call; ``"numpy"``:
            the reference implementation below, one call per inner period (the kernels' test
            oracle; the same law, equal decisions, states equal to rounding).

    Raises:
        TypeError, ValueError: a parameter of the wrong type or out of range; a configuration
            outside the sampled-data envelope (:func:`~safeshare_env.filters.envelope.check_envelope`),
            with the numbers and the nearest admissible values.
    """

    name = "state"
    measurement: Literal["state", "output"] = "state"

    # per-env state: columns of the packed stores that the compiled kernels update in place
    authority = Column("_ZI", scalar=True)  # -1: operator, else group index
    _face = Column("_ZI")  # chosen row per obstacle
    total_interventions = Column("_ZI", scalar=True)
    total_intervened_steps = Column("_ZI", scalar=True)
    total_controller_inner_steps = Column("_ZI", scalar=True)
    total_emergencies = Column("_ZI", scalar=True)
    total_guard_fires = Column("_ZI", scalar=True)
    _held = Column("_ZI", scalar=True)  # controller periods since the engagement (release="dwell")
    p_d = Column("_ZF")
    v_d = Column("_ZF")
    active = Column("_ZB")  # local constraint set (non-convex)
    _step_intervened = Column("_ZB", scalar=True)
    _step_engaged = Column("_ZB", scalar=True)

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
        brake_rate: float = SHARED_CONTROL_DEFAULTS["brake_rate"],
        delta: float | None = None,
        max_group_condition: float = SHARED_CONTROL_DEFAULTS["max_group_condition"],
        guard: bool = True,
        face_hysteresis: float = 0.02,
        row_coordinates: bool = True,
        release: str = "paper",
        release_horizon: float = 2.0,
        dwell: float = 0.2,
        backend: str = "numba",
    ) -> None:
        control_dt, num_envs = check_law_arguments(system, admissible_set, control_dt, num_envs)
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
        self.backend = backend
        self.b1 = check_positive(b1, "b1")
        self.b2 = check_positive(b2, "b2")
        self.eta = check_positive(eta, "eta")
        self.gamma = check_positive(gamma, "gamma")
        self.eps = check_positive(eps, "eps")
        if not self.b2 > self.b1:
            raise ValueError(f"b2 must be larger than b1 (safe and danger sets disjoint), got b1={b1}, b2={b2}")
        if not self.eps < self.b1:
            raise ValueError(f"eps must be smaller than b1, got eps={eps}, b1={b1}")
        self.brake_rate = check_positive(brake_rate, "brake_rate")
        self.delta = 0.25 * self.eps if delta is None else check_positive(delta, "delta")
        if not self.delta < self.eps:
            raise ValueError(f"delta must be smaller than eps (the reference's inset), got delta={delta}, eps={eps}")
        self.max_group_condition = check_positive(max_group_condition, "max_group_condition")
        if not isinstance(release, str):
            raise TypeError(f"release must be a str, one of {list(RELEASE_RULES)}; got {type(release).__name__}")
        if release not in RELEASE_RULES:
            raise ValueError(f"release must be one of {list(RELEASE_RULES)}, got {release!r}")
        self.release = release
        self.release_horizon = check_positive(release_horizon, "release_horizon")
        self.dwell = check_positive(dwell, "dwell", strict=False)
        #: the horizon and the dwell in inner periods; the prediction's stride and its samples
        self.release_periods = int(np.ceil(self.release_horizon / control_dt - 1e-9))
        self.dwell_periods = max(1, int(round(self.dwell / control_dt)))
        if self.release_periods > 20_000:
            raise ValueError(
                f"release_horizon = {release_horizon!r} s is {self.release_periods} periods of control_dt = "
                f"{control_dt:g} s; at most 20000 are predicted (a horizon of a few seconds at most)"
            )
        self.release_stride = -(-self.release_periods // RELEASE_SAMPLES)
        self.release_samples = -(-self.release_periods // self.release_stride)
        self.system = system
        self.set = admissible_set
        self.control_dt = control_dt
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
        self._Ad_release, self._Bd_release = zoh(system.A, system.B, self.release_stride * self.control_dt)
        self.cert = BrakingCertificate(self._Ad, self._Bd, self.S, self.T, self.control_dt, self.brake_rate, self.delta)
        self.envelope = check_envelope(self, admissible_set)
        self.group_condition = np.linalg.cond(self.group_S)  # (G,)
        ok = self.group_condition <= self.max_group_condition
        self.group_ok = ok if ok.any() else np.ones_like(ok)  # a set of only ill-conditioned corners: use them
        n, N = system.n, self.num_envs
        self.n = n
        lo, hi = admissible_set.outer.bounding_box()
        size = float(np.max(hi - lo))
        self._intent_lo, self._intent_hi = lo - size, hi + size
        self._intent_speed = 10.0 * self.brake_rate * size
        self.face_hysteresis = check_positive(face_hysteresis, "face_hysteresis", strict=False)
        self._obstacle_rows = rows.obstacle_rows
        R = len(self.S)
        self._layout = {
            "_ZF": layout("ZF", output=self.measurement == "output", n=n, R=R),
            "_ZI": layout("ZI", n_obs=len(self._obstacle_rows)),
            "_ZB": layout("ZB", R=R),
        }
        self._ZF = np.zeros((N, self._layout["_ZF"]["_width"].start))
        self._ZI = np.zeros((N, self._layout["_ZI"]["_width"].start), dtype=np.int64)
        self._ZB = np.zeros((N, self._layout["_ZB"]["_width"].start), dtype=bool)
        self.authority = -1
        self.active = True
        self._pending_events: list[tuple[NDArray, NDArray, NDArray]] = []
        self._epoch = np.zeros(N, dtype=np.int64)  # episodes started per env (stale pending events)
        self.log = [[] for _ in range(N)]
        self.begin_step()

    #: pending event batches kept before the stale ones are dropped (memory bound of a long run
    #: whose log is never read: about the events of the envs' current episodes)
    _MAX_PENDING = 256

    @property
    def log(self) -> list[list[InterventionEvent]]:
        """Every change of authority of each env's current episode, oldest first. The kernels'
        events of a batch step are kept as raw rows (:meth:`defer_events`) and become
        :class:`InterventionEvent` here, on the first read."""
        if self._pending_events:
            self._flush_events()
        return self._log

    @log.setter
    def log(self, value: list[list[InterventionEvent]]) -> None:
        if self.__dict__.get("_pending_events"):
            self._flush_events()
        self._log = value

    def defer_events(self, envs: NDArray, rows: NDArray, counts: NDArray) -> None:
        """Keep a step's kernel events: ``rows[j, :counts[j]]`` are env ``envs[j]``'s
        ``(t, kind, group, row flags...)`` (:func:`safeshare_env.law.step.step_envs`), in time order."""
        counts = np.asarray(counts).astype(np.int64)
        used = np.arange(rows.shape[1]) < counts[:, None]
        env_ids = np.repeat(envs, counts)
        self._pending_events.append((env_ids, rows[used], self._epoch[env_ids]))
        if len(self._pending_events) > self._MAX_PENDING:  # drop the events of ended episodes
            ids, flat, ep = (np.concatenate(x) for x in zip(*self._pending_events))
            keep = ep == self._epoch[ids]
            self._pending_events = [(ids[keep], flat[keep], ep[keep])]

    def _flush_events(self) -> None:
        kinds = ("engage", "switch", "release")
        pending, self._pending_events = self._pending_events, []
        for env_ids, flat, ep in pending:
            current = (ep == self._epoch[env_ids]).tolist()
            for i, row, live in zip(env_ids.tolist(), flat.tolist(), current):
                if not live:
                    continue
                kind = int(row[1])
                flagged = tuple(j for j, f in enumerate(row[3:]) if f) if kind != 2 else ()
                self._log[i].append(InterventionEvent(float(row[0]), kinds[kind], int(row[2]), flagged))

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
        """Start new episodes for the envs ``index`` at ``y = (p, p')``.

        Raises:
            ValueError: a start outside the certified set (its braking stopping point, or the
                position itself, closer than ``delta`` to a wall), with the numbers and the
                largest admissible speed along the start's velocity.
        """
        idx = np.arange(self.num_envs) if index is None else np.asarray(index)
        y = np.asarray(y, dtype=np.float64).reshape(len(idx), -1)
        p, v = self._split(y)
        self.authority[idx] = -1
        self.p_d[idx] = p
        self.v_d[idx] = v
        self.active[idx] = True
        if self._obstacle_rows:
            self._select_faces(self._scores(y), idx, hysteresis=0.0)
        self._epoch[idx] += 1  # events still pending for these envs belong to the old episode
        for i in idx.tolist():
            self._log[int(i)] = []
        for arr in (
            self.total_interventions,
            self.total_intervened_steps,
            self.total_controller_inner_steps,
            self.total_emergencies,
            self.total_guard_fires,
            self._held,
        ):
            arr[idx] = 0
        if self._guard:
            self._check_start(idx, y)

    def _check_start(self, idx: NDArray, y: NDArray) -> None:
        """Refuse a start that is not certified (the induction of the certificate needs it)."""
        tp, tpi = self._start_tightening(idx)
        xp, xpi = self.cert.rows(y)
        xp, xpi = xp + tp, xpi + tpi
        act = self.active[idx]
        bad = ((xp > -self.delta) | (xpi > -self.delta)) & act
        if not bad.any():
            return
        k, j = (int(a) for a in np.argwhere(bad)[0])
        n = self.n
        v = y[k, n:]
        t_p, t_pi = (float(np.broadcast_to(a, xp.shape)[k, j]) for a in (tp, tpi))
        d_p, d_pi = float(xp[k, j] - t_p), float(xpi[k, j] - t_pi)
        budget = "" if t_p == t_pi == 0.0 else f" plus the estimation-error budget ({t_p:.4g} and {t_pi:.4g})"
        if xp[k, j] > -self.delta:
            fix = f"start at least {self.delta + t_p:.4g} inside that face" + (
                " or declare a smaller initial_error_bound" if budget else ""
            )
        else:
            rate = v @ self.cert.SD.T  # how far the stopping point lies beyond p, per row
            with np.errstate(divide="ignore", invalid="ignore"):
                room = np.where(act[k] & (rate > 0), (-self.delta - xp[k] + t_p - t_pi) / rate, np.inf)
            speed = float(np.linalg.norm(v))
            fix = (
                f"start with |p'| <= {float(np.clip(np.min(room), 0.0, 1.0)) * speed:.4g} along this direction "
                f"(now {speed:.4g}), or farther inside"
            )
        raise ValueError(
            f"the start is outside the filter's certified set: at row {j}, s p + t = {d_p:.4g} and its braking "
            f"stopping point s (p + D p') + t = {d_pi:.4g} must both be <= -delta = {-self.delta:.4g}{budget} "
            f"(brake_rate = {self.brake_rate:g} 1/s, control_dt = {self.control_dt:g} s): the certificate cannot "
            f"guarantee safety from there; {fix}"
        )

    def _start_tightening(self, idx: NDArray) -> tuple[NDArray | float, NDArray | float]:
        """What the start check adds to the rows of ``p`` and of the stopping point (0 here)."""
        return 0.0, 0.0

    def _scores(self, y: NDArray) -> NDArray:
        """Per row, the larger of ``s p + t`` and ``s π + t`` (the certificate's measure), or
        ``s p + t`` without the certificate: what the face choice of obstacles minimises."""
        xp, xpi = self.cert.rows(y)
        return np.maximum(xp, xpi) if self._guard else xp

    def _select_faces(self, score: NDArray, idx: NDArray, hysteresis: float) -> None:
        """The local constraint set (:func:`~safeshare_env.sets.select_faces`) of the envs ``idx``."""
        select_faces(score, self._obstacle_rows, self._face, self.active, idx, hysteresis)

    def begin_step(self) -> None:
        self._end_region = None
        self._step_intervened = False
        self._step_engaged = False

    def _held_pass(self, samples: NDArray, active: NDArray) -> NDArray:
        """Whether the law passes a held ``u_h`` at each of the samples ``x_0 .. x_{K-1}`` of
        ``samples`` ``(..., K + 1, 2n)`` (the states under ``u_s = u_h``, ``x_K`` the step's end):
        no row of ``x_i`` in danger (5) and ``x_{i+1}`` certified -- the test of :meth:`_law`
        under operator authority, on precomputed samples. ``active`` broadcasts as ``(..., K, R)``."""
        n = self.n
        x = samples[..., :-1, :n] @ self.S.T + self.T
        xd = samples[..., :-1, n:] @ self.S.T
        ok = ~(row_danger(x, xd, self.b1) & active).any(-1)
        if self._guard:
            ok &= self.cert.passes(samples[..., 1:, :], active)
        return ok

    def held_pass_all(self, samples: NDArray) -> NDArray:
        """Vector env's fast path (convex sets): per env ``(N,)``, whether the law would pass a
        held ``u_h`` through the whole step (operator authority, every sample passing)."""
        ok = self._held_pass(samples, self.active[:, None, :]).all(-1)
        return ok & (self.authority < 0)

    def fast_forward(self, samples: NDArray) -> int:
        """Fast path of a single env (docs/math.md#discrete-time).

        Given the ``K + 1`` states ``(K + 1, 2n)`` of a step under ``u_s = u_h`` (the inner
        samples ``x_0 .. x_{K-1}`` and the end state ``x_K``), return how many leading samples
        the law would have passed untouched (operator authority, :meth:`_held_pass`), and update
        the law's state as if it had been called at each of them. The env steps those in one go
        and calls the law from the first sample that does not pass on. If all ``K`` pass, the
        region of ``x_K`` is kept for :meth:`step_info`.
        """
        self._end_region = None
        if self.num_envs != 1 or self.authority[0] >= 0:
            return 0
        K = len(samples) - 1
        if self._obstacle_rows:  # sequential: face selection has memory (hysteresis)
            active = np.empty((K + 1, len(self.S)), dtype=bool)
            faces = np.empty((K + 1, len(self._obstacle_rows)), dtype=np.intp)
            saved = self._face.copy(), self.active.copy()
            scores = self._scores(samples)
            for j in range(K + 1):
                self._select_faces(scores[j : j + 1], np.arange(1), self.face_hysteresis)
                faces[j], active[j] = self._face[0], self.active[0]
            ok = self._held_pass(samples, active[:K])
        else:
            ok = self._held_pass(samples, self.active[0])
        j = int(np.argmin(ok)) if not ok.all() else K
        end = samples[K : K + 1]
        if not self._obstacle_rows:
            if j == K:
                self._end_region = self.classify(end[:, : self.n], end[:, self.n :])
            return j
        if j == K:  # the region of x_K on the faces x_K selects
            self._face[0], self.active[0] = faces[K], active[K]
            self._end_region = self.classify(end[:, : self.n], end[:, self.n :])
        if j == 0:  # the face state after the samples the fast path took
            self._face[:], self.active[:] = saved
        else:
            self._face[0], self.active[0] = faces[j - 1], active[j - 1]
        return j

    def classify(self, p: NDArray, v: NDArray, index: NDArray | None = None) -> NDArray:
        """Region code per env (or per env of ``index``): 0 safe, 1 hysteresis, 2 danger.

        Danger: some active row in danger (5) or, with the certificate, the state outside the
        certified set; safe: every active row safe (5) and the state certified.
        """
        active = self.active if index is None else self.active[index]
        x = p @ self.S.T + self.T
        xd = v @ self.S.T
        danger = (row_danger(x, xd, self.b1) & active).any(-1)
        safe = (row_safe(x, xd, self.b2) | ~active).all(-1)
        if self._guard:
            cert = self.cert.passes(np.concatenate([p, v], axis=-1), active)
            danger |= ~cert
            safe &= cert
        return np.where(danger, 2, np.where(safe, 0, 1))

    def step_info(self, y_end: NDArray) -> dict[str, Any]:
        region = getattr(self, "_end_region", None)
        if region is None:
            y_end = np.asarray(y_end, dtype=np.float64)
            if self._obstacle_rows:  # the region of the end state on the faces it selects
                self._select_faces(self._scores(y_end), np.arange(self.num_envs), self.face_hysteresis)
            p, v = self._split(y_end)
            region = self.classify(p, v)
        self._end_region = None
        return {**common_step_info(self, region), "total_guard_fires": self.total_guard_fires.copy()}

    def env_info(self, i: int, region: int, info: dict[str, Any] | None = None) -> dict[str, Any]:
        """The single env's info of env ``i`` after a compiled step (plain Python values; the
        step's region from the kernel): what :meth:`step_info` gives, without the arrays.
        ``info``: a dict to write the keys into (returned), else a new one."""
        cols = self._env_info_cols
        if cols is None:
            L, B = self._layout["_ZI"], self._layout["_ZB"]
            totals = ("total_interventions", "total_intervened_steps", "total_guard_fires")
            cols = self._env_info_cols = (*(L[k].start for k in totals), B["step_intervened"].start)
        zi = self._ZI[i].tolist()
        if info is None:
            info = {}
        info["intervened"] = self._ZB.item(i, cols[3])
        info["authority"] = zi[0]
        info["region"] = region
        info["total_interventions"] = zi[cols[0]]
        info["total_intervened_steps"] = zi[cols[1]]
        info["total_guard_fires"] = zi[cols[2]]
        return info

    #: :meth:`env_info`'s columns (``_ZI``'s three totals, ``_ZB``'s ``step_intervened``), on first use
    _env_info_cols: tuple[int, int, int, int] | None = None

    #: the int columns :meth:`vector_info` reports, in one gather (their ``_ZI`` columns on first use)
    _VECTOR_INT_KEYS = ("authority", "total_interventions", "total_intervened_steps", "total_guard_fires")
    _vector_int_cols: NDArray | None = None

    def vector_info(self, region: NDArray) -> dict[str, NDArray]:
        """The vector env's info arrays after a compiled step (the step's region from the kernel):
        the int columns copied out of the packed store in one gather (each key a row of it)."""
        cols = self._vector_int_cols
        if cols is None:
            lay = self._layout["_ZI"]
            cols = self._vector_int_cols = np.array([lay[k].start for k in self._VECTOR_INT_KEYS])
        auth, *totals = self._ZI[:, cols].T.copy()
        info = {"intervened": self._step_intervened.copy(), "authority": auth, "region": region}
        info.update(zip(self._VECTOR_INT_KEYS[1:], totals))
        return info

    # -- the law ------------------------------------------------------------------------------
    def __call__(
        self,
        t: float,
        y: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> NDArray:
        y = np.asarray(y, dtype=np.float64)
        p, v = self._split(y)
        return self._law(t, p, v, u_h, reference, y_cert=y)

    #: the packed per-env stores, sliced by :meth:`call_subset`
    _STORES = ("_ZF", "_ZI", "_ZB")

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
        saved = {k: self.__dict__[k] for k in self._STORES}
        saved_log, saved_n = self.log, self.num_envs
        for k, arr in saved.items():
            self.__dict__[k] = arr[index]
        self.log = [saved_log[i] for i in index]  # the same lists: appends land in place
        self.num_envs = len(index)
        try:
            return self(t[index] if np.ndim(t) else t, y, u_h, reference)
        finally:
            for k, arr in saved.items():
                arr[index] = self.__dict__[k]
                self.__dict__[k] = arr
            self.log, self.num_envs = saved_log, saved_n

    def _certify(self, idx: NDArray, y: NDArray, u_nom: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """The certificate's limit of ``u_nom`` for the envs ``idx`` (state or estimate ``y``)."""
        tight, relax = self._cert_bounds(idx)
        return self.cert.limit(y, u_nom, self.active[idx], tight, relax)

    def _cert_bounds(self, idx: NDArray) -> tuple[tuple[Any, Any], tuple[Any, Any] | None]:
        """Tightening of the absolute test and allowance of the relative one (output feedback)."""
        return (0.0, 0.0), None

    def _law(
        self,
        t: float,
        p: NDArray,
        v: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None,
        x: NDArray | None = None,
        xd: NDArray | None = None,
        y_cert: NDArray | None = None,
    ) -> NDArray:
        """Shared by both feedback modes: ``p, v`` are the state (or its estimate); ``x, xd``
        the row values and rates (default ``S p + T``, ``S v``; tightened for output feedback);
        ``y_cert`` the state the certificate predicts from (the state, or the estimate)."""
        if x is None:
            x = p @ self.S.T + self.T
            xd = v @ self.S.T
        N = self.num_envs
        all_idx = np.arange(N)
        if self._obstacle_rows:
            self._select_faces(self._scores(y_cert) if self._guard else x, all_idx, self.face_hysteresis)
        danger = row_danger(x, xd, self.b1) & self.active
        if self._guard:  # the rows that u_h, held one period, would take out of the certified set
            _, _, blocked = self._certify(all_idx, y_cert, u_h)
            danger |= blocked & self.active
        any_danger = danger.any(-1)
        auth = self.authority
        op = auth < 0
        ctrl = ~op
        if not any_danger.any() and not ctrl.any():
            return u_h  # every operator in authority, no danger: u_s = u_h exactly
        safe = row_safe(x, xd, self.b2) | ~self.active
        # controller -> operator: state in R_s^i and no danger anywhere (u_h keeps it certified)
        g = np.where(ctrl, auth, 0)
        release = ctrl & ~any_danger & np.take_along_axis(safe, self.groups[g], axis=1).all(-1)
        # operator -> group, or group -> group when a danger arises that i does not cover
        uncovered = (danger & ~self.member[g]).any(-1)
        need = any_danger & (op | uncovered)
        if self._obstacle_rows:  # the group in authority left the local constraint set
            stale = ctrl & ~np.take_along_axis(self.active, self.groups[g], axis=1).all(-1)
            release &= ~stale
            need |= stale
        if self.release == "dwell":
            release &= self._held >= self.dwell_periods
        elif self.release == "predictive" and release.any():
            ri = np.flatnonzero(release)
            release[ri] = self._release_holds(ri, y_cert, u_h, x, xd)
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
            self._held[idx[auth[idx] < 0]] = 0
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
        u = self._control(ci, p[ci], v[ci], x[ci], xd[ci], u_h[ci], reference)
        if self._guard:  # the largest step from the brake toward (9) that stays certified
            theta, u, _ = self._certify(ci, y_cert[ci], u)
            self.total_guard_fires[ci] += theta < 1.0
        u_s[ci] = u
        self._step_intervened[ci] = True
        self.total_controller_inner_steps[ci] += 1
        self._held[ci] += 1
        self.total_emergencies[ci] += ((x[ci] >= 0.0) & self.active[ci]).any(-1)
        if reference is None:  # free-running intent under u_h, exact ZOH of the nominal model
            n = self.n
            xs = np.hstack([self.p_d[ci], self.v_d[ci]]) @ self._Ad.T + u_h[ci] @ self._Bd.T
            # kept in a box around P_a: beyond it (6) is saturated on every near row, and an
            # unstable model's intent would otherwise overflow
            self.p_d[ci] = np.clip(xs[:, :n], self._intent_lo, self._intent_hi)
            self.v_d[ci] = np.clip(xs[:, n:], -self._intent_speed, self._intent_speed)
        return u_s

    def _release_holds(self, idx: NDArray, y: NDArray, u_h: NDArray, x: NDArray, xd: NDArray) -> NDArray:
        r"""The predictive release test for the envs ``idx`` ``(len(idx),)``: holding ``u_h`` from
        ``y`` (the state, or the estimate), the exact ZOH of the model over the stride ``r h``
        (``r = release_stride``), ``y_{k+1} = A_r y_k + B_r u_h``, gives ``H = release_samples``
        samples ``y_1 .. y_H`` (to ``H r h >= release_horizon``) with no active row in danger (5)
        and each certified (``s p + t`` and ``s π + t`` within ``-delta``, the
        absolute test, with the output filter's tightening). The rows of each sample are shifted
        as the current ones are (``x - (S p_0 + T)``: the output filter's tightened rows)."""
        n, S, T, SD = self.n, self.S, self.T, self.cert.SD
        y0 = y[idx]
        u = u_h[idx]
        act = self.active[idx]
        off = x[idx] - (y0[:, :n] @ S.T + T)
        off_d = xd[idx] - y0[:, n:] @ S.T
        (tp, tpi), _ = self._cert_bounds(idx)
        ok = np.ones(len(idx), dtype=bool)
        yk = y0
        drive = u @ self._Bd_release.T
        for _ in range(self.release_samples):
            yk = yk @ self._Ad_release.T + drive
            xp = yk[:, :n] @ S.T + T
            xv = yk[:, n:] @ S.T
            danger = row_danger(xp + off, xv + off_d, self.b1) & act
            certified = (np.maximum(xp + tp, xp + yk[:, n:] @ SD.T + tpi) <= -self.delta) | ~act
            ok &= ~danger.any(-1) & certified.all(-1)
            if not ok.any():
                break
        return ok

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
        state is in); among those, the one of least Lyapunov value ``L`` (13), as in (14). Groups
        with ``cond(S^i) > max_group_condition`` are never chosen: two faces a few degrees apart
        make ``v* = S^-1 (z + ρ∘ẋ_r)`` as large as the condition number (the other faces of
        such a corner keep it covered, and the certificate every row).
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
        eligible = self.active[idx][:, G].all(-1) & self.group_ok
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
        """Input of the backstepping controller (9) of each env's group in authority (before
        the certificate)."""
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
        return self._to_input(idx, p, v, a)

    # -- hooks that output feedback overrides -----------------------------------------------------
    def _row_rate_offset(self, idx: NDArray) -> tuple[NDArray, NDArray] | None:
        """Known part ``o, o'`` of the rows' rate beyond ``S v`` (none for state feedback)."""
        return None

    def _to_input(self, idx: NDArray, p: NDArray, v: NDArray, a: NDArray) -> NDArray:
        """Input that realises the commanded acceleration: ``M a + K p' + G p``."""
        return self.system.input_for(p, v, a)

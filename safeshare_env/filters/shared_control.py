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

from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .._validation import check_positive
from ..sets import AdmissibleSet, select_faces
from ..system import LinearMechanicalSystem, zoh
from .barrier import row_danger, row_safe
from .base import InterventionEvent, check_law_arguments, common_step_info
from .certificate import BrakingCertificate
from ..law.backstepping import X_FLOOR
from ..law.compiled import Column
from .envelope import check_envelope, check_time_scale
from .tube import build_tube, deep_center, local_sets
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


#: the bounding box's reach (linprog): a set wider than this counts as unbounded
_BOX_LIMIT = 1e6


#: an unbounded set with obstacles: the tube's box is the obstacles' bounding box grown by this
#: many times its largest side on every side (cut by the outer rows)
_OBSTACLE_BOX = 10.0


def tube_set(law: Any, admissible_set: AdmissibleSet, guard: bool) -> AdmissibleSet:
    """The set a declared disturbance or noise is certified on: ``admissible_set`` itself if it
    is bounded, else cut to a box: of ten Chebyshev radii around its centre (convex), or, with
    obstacles, the obstacles' bounding box grown by :data:`_OBSTACLE_BOX` times its largest side
    (its rows where the outer polytope reaches beyond). The robust backup pulls toward a centre,
    so the tube needs a bounded distance to it (docs/math.md#robust-tube). Refuses what the tube
    does not cover: no certificate, a model error without ``u_max``."""
    what = (f"disturbance_bound = {law.disturbance_bound:g}, noise_bound = {law.noise_bound:g}, "
            f"model_error = {law.model_error:g}")
    if not guard:
        raise ValueError(f"{what} needs the certificate (guard=True)")
    if law.model_error > 0.0 and law.u_max is None:
        raise ValueError(f"{what}: a model error is certified with an actuator bound only (the error on M scales "
                         "with the acceleration, which an unbounded input does not bound); give u_max")
    outer = admissible_set.outer
    lo, hi = outer.bounding_box(limit=_BOX_LIMIT)
    if np.all(hi < _BOX_LIMIT) and np.all(lo > -_BOX_LIMIT):
        return admissible_set
    n = outer.n
    eye = np.eye(n)
    if not admissible_set.obstacles:
        c, r = deep_center(outer.S, outer.T, outer.chebyshev_radius), 10.0 * outer.chebyshev_radius
        S = np.vstack([outer.S, eye, -eye])
        T = np.concatenate([outer.T, -(c + r), c - r])
        return AdmissibleSet(S, T)
    boxes = [ob.bounding_box() for ob in admissible_set.obstacles]
    olo, ohi = np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)
    for k in range(4):  # a box corner on a face's line breaks Assumption 1: grow the axes a little apart
        grow = _OBSTACLE_BOX * (1.0 + 0.0731 * k * np.arange(1, n + 1)) * float(np.max(ohi - olo))
        blo, bhi = olo - grow, ohi + grow
        up, down = hi > bhi, lo < blo  # the box's rows that cut the outer polytope
        S = np.vstack([outer.S, eye[up], -eye[down]])
        T = np.concatenate([outer.T, -bhi[up], blo[down]])
        try:
            return AdmissibleSet(S, T, [(ob.S, ob.T) for ob in admissible_set.obstacles])
        except ValueError as exc:
            if "Assumption 1" not in str(exc) or k == 3:
                raise
    raise AssertionError("unreachable")  # pragma: no cover


def _flat_events(block: tuple) -> tuple[NDArray, NDArray, NDArray]:
    """A block of pending kernel events ``(envs, rows, counts, epochs)`` (env ``envs[j]``'s events
    are ``rows[j, :counts[j]]``, of its episode ``epochs[j]``) as one row per event: ``(env ids,
    rows, epochs)``, in the block's order."""
    envs, rows, counts, epochs = block
    counts = np.asarray(counts).astype(np.int64)
    used = np.arange(rows.shape[1]) < counts[:, None]
    return np.repeat(np.asarray(envs), counts), rows[used], np.repeat(np.asarray(epochs), counts)


class SharedControlLaw:
    r"""Hysteresis shared-control law (14) with the backstepping controller (9), batched.

    The object holds the law's configuration, its constants (the ZOH maps, the certificate's
    matrices, the groups) and the per-env state in the packed stores; the envs step it as the
    compiled kernels (:mod:`safeshare_env.law`, ``compiled = True``), every inner period of an
    operator step in one call. It has no per-period Python ``__call__``: the numpy twin of the law
    (``tests/reference/numpy_law.py``) is the kernels' test oracle.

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
            :func:`~safeshare_env.law.backstepping.backstepping_acceleration`); False: (9) as corrected in
            docs/math.md#controller-9.
        release: when the controller hands authority back (module docstring): ``"paper"``
            (14) as published, ``"predictive"`` or ``"dwell"``.
        release_horizon: ``release="predictive"``: how long (s) the operator's held ``u_h`` must
            keep the state out of danger and certified (rounded up to whole ``control_dt``).
        dwell: ``release="dwell"``: the least time (s) the controller holds authority (rounded
            to whole ``control_dt``, at least one period).
        face_hysteresis: non-convex sets (Remark 1): per obstacle, the local constraint is the
            face with the largest margin; another face takes over only when it beats the
            current one by this length (no chattering at the obstacle's vertices).
        u_max: the actuator's bound ``|u|_inf <= u_max`` the law keeps (None or ``inf``:
            unbounded; through ``gym.make`` the env's ``u_max`` unless given): the certificate
            is then a bounded-input one (:mod:`~safeshare_env.filters.certificate`, *Bounded
            inputs*) and every applied input is within the bound.
        disturbance_bound: a declared force ``|d|_inf <= disturbance_bound`` beyond the model
            (the env's ``disturbance`` axis), in the plant's force units; 0: none.
        noise_bound: a declared sensor error ``|ñ|_inf <= noise_bound`` on ``(p, p')`` (the env's
            ``measurement_noise`` with ``noise="bounded"``); 0: none.
        model_error: a declared relative error of every entry of ``M, K, G`` (the env's
            ``model_mismatch``), with ``u_max``: an equivalent force joins the declaration
            (:func:`~safeshare_env.filters.uncertainty.model_error_force`); 0: none. With any declared the
            certificate is a robust tube (:mod:`~safeshare_env.filters.tube`): 0 violations for
            any operator and any disturbance and noise within the bounds. State or output feedback
            (docs/math.md#output-feedback-under-model-error) on a convex set (with or without
            ``u_max``; a model error needs it); an unbounded set is cut to the box of ten
            Chebyshev radii around its centre (the part the tube certifies).

    Raises:
        TypeError, ValueError: a parameter of the wrong type or out of range; a configuration
            outside the sampled-data envelope (:func:`~safeshare_env.filters.envelope.check_envelope`),
            with the numbers and the nearest admissible values; a ``u_max`` whose certified set
            is empty (no state at rest ``delta`` inside ``P_a`` can be held), with the smallest
            admissible ``u_max``.
    """

    name = "state"
    measurement: Literal["state", "output"] = "state"
    #: the envs step this law as the compiled kernels (:class:`~safeshare_env.law.compiled.CompiledStep`);
    #: a law with ``compiled = False`` is called once per inner period (:class:`~.base.InputLaw`)
    compiled = True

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
        u_max: float | None = None,
        disturbance_bound: float = 0.0,
        noise_bound: float = 0.0,
        model_error: float = 0.0,
    ) -> None:
        control_dt, num_envs = check_law_arguments(system, admissible_set, control_dt, num_envs)
        self.u_max = None if u_max is None or u_max == np.inf else check_positive(u_max, "u_max")
        self.disturbance_bound = check_positive(disturbance_bound, "disturbance_bound", strict=False)
        self.noise_bound = check_positive(noise_bound, "noise_bound", strict=False)
        self.model_error = check_positive(model_error, "model_error", strict=False)
        declared = self.disturbance_bound > 0.0 or self.noise_bound > 0.0 or self.model_error > 0.0
        if declared:
            admissible_set = tube_set(self, admissible_set, guard)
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
        check_time_scale(system, self._Bd, self.control_dt)  # envelope condition 4, before the brake inverts B_v
        self._Ad_release, self._Bd_release = zoh(system.A, system.B, self.release_stride * self.control_dt)
        u_bound = np.inf if self.u_max is None else self.u_max
        self.cert = BrakingCertificate(
            self._Ad, self._Bd, self.S, self.T, self.control_dt, self.brake_rate, self.delta, u_bound
        )
        #: the barrier's clamp (:func:`~safeshare_env.law.backstepping.backstepping_acceleration`):
        #: ``delta`` with the certificate, the paper's law's ``X_FLOOR`` without
        self.barrier_floor = self.delta if self._guard else X_FLOOR
        #: the robust tube of a declared disturbance and noise (None: the exact model)
        self.tube = None
        if declared:
            outer = admissible_set.outer
            lo, hi = outer.bounding_box(limit=_BOX_LIMIT)
            masks = labels = None
            noise, noise_name = self._tube_noise()
            try:
                if rows.obstacle_rows:  # one centre per local set (docs/math.md#robust-tube, *Non-convex sets*)
                    local = local_sets(self.S, self.T, rows.owner, lo, hi, self.delta)
                    c, rho, masks, labels = local.centers, local.rho, local.masks, local.labels
                    self._combo_weight = local.weight
                else:
                    c = deep_center(outer.S, outer.T, outer.chebyshev_radius)
                    rho = float(np.max(np.maximum(hi - c, c - lo)))
                self.tube = build_tube(
                    self.cert, self.S, self.T, c, rho, self.delta,
                    self.disturbance_bound, noise, u_bound, self.model_error, system,
                    float(np.max(np.maximum(np.abs(lo), np.abs(hi)))), noise_name=noise_name, masks=masks,
                    labels=labels,
                )
            except ValueError as exc:
                raise ValueError(f"{exc}{self._tube_refusal_context()}") from None
            self.cert.set_backup(self.tube.F_r, self.tube.f0)
            if self.tube.input_rows is not None:
                self.cert.set_input_rows(*self.tube.input_rows)
        self.envelope = check_envelope(self, admissible_set)
        if self.u_max is not None and self._guard and self.tube is None:  # (the tube checks its own)
            outer = admissible_set.outer
            need = self.cert.hold_bound(outer.S, outer.T)
            self.envelope["hold_bound"] = need
            if not need <= self.u_max:
                raise ValueError(
                    f"u_max = {self.u_max:g} cannot hold the plant at rest anywhere delta = {self.delta:.3g} inside "
                    f"P_a: the least force that holds a state at rest there is |G p|_inf = {need:.4g} (the brake's "
                    f"hold, control_dt = {self.control_dt:g} s), so the bounded-input certified set is empty; "
                    f"use u_max >= {need:.4g}"
                )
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
        self._pending_events: list[tuple] = []  # blocks of (envs, rows, counts, epochs), see _flat_events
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
        """Keep a step's kernel events: ``rows[j, :counts[j]]`` (the caller's copy) are env
        ``envs[j]``'s ``(t, kind, group, row flags...)`` (:func:`safeshare_env.law.step.step_envs`),
        in time order. Kept as the step's block, with each env's episode: flattened when the log
        is read (or the pending blocks are compacted), not on the step."""
        self._keep_pending((envs, rows, counts, self._epoch[envs]))

    def defer_env_events(self, i: int, rows: NDArray) -> None:
        """:meth:`defer_events` for one env ``i`` (the single env's step): ``rows``, its events in
        time order, are kept as given (the caller's copy)."""
        self._keep_pending(((i,), rows[None], (len(rows),), (self._epoch[i],)))

    def _keep_pending(self, block: tuple) -> None:
        pending = self._pending_events
        pending.append(block)
        if len(pending) > self._MAX_PENDING:  # drop the blocks of ended episodes
            epoch = self._epoch
            # a block is kept if one of its envs is still in that episode (one pass over all blocks)
            envs = [np.asarray(b[0]) for b in pending]
            live = np.concatenate([np.asarray(b[3]) for b in pending]) == epoch[np.concatenate(envs)]
            block = np.repeat(np.arange(len(pending)), [len(e) for e in envs])
            kept = np.bincount(block[live], minlength=len(pending)) > 0
            pending = [b for b, k in zip(pending, kept.tolist()) if k]
            if len(pending) > self._MAX_PENDING // 2:  # long episodes: their events as one block
                ids, flat, ep = (np.concatenate(x) for x in zip(*map(_flat_events, pending)))
                keep = ep == epoch[ids]
                pending = [(ids[keep], flat[keep][:, None], np.ones(int(keep.sum()), dtype=np.int64), ep[keep])]
            self._pending_events = pending

    def _flush_events(self) -> None:
        kinds = ("engage", "switch", "release")
        pending, self._pending_events = self._pending_events, []
        for env_ids, flat, ep in map(_flat_events, pending):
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
        sel = slice(None) if index is None else idx  # every env: a slice writes the columns in place, cheaper
        y = np.asarray(y, dtype=np.float64).reshape(len(idx), -1)
        F, I = self._layout["_ZF"], self._layout["_ZI"]
        self._ZI[sel, I["authority"]] = -1
        self._ZF[sel, F["p_d"].start : F["v_d"].stop] = y  # the intent starts at (p, p'): p_d, v_d side by side
        self.active[sel] = True
        if self._obstacle_rows:
            self._select_faces(self._scores(y), idx, hysteresis=0.0, y=y, reset=True)
        self._epoch[sel] += 1  # events still pending for these envs belong to the old episode
        for i in idx.tolist():
            self._log[int(i)] = []
        # the episode's totals and the dwell count: the table's columns from total_interventions to held
        self._ZI[sel, I["total_interventions"].start : I["held"].stop] = 0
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
            if self.u_max is not None:
                self._check_start_input(y, self._backup_pull(idx))
            return
        k, j = (int(a) for a in np.argwhere(bad)[0])
        n = self.n
        v = y[k, n:]
        t_p, t_pi = (float(np.broadcast_to(a, xp.shape)[k, j]) for a in (tp, tpi))
        d_p, d_pi = float(xp[k, j] - t_p), float(xpi[k, j] - t_pi)
        budget = "" if t_p == t_pi == 0.0 else f" plus the {'robust tube' if self.tube is not None else 'estimation-error budget'} ({t_p:.4g} and {t_pi:.4g})"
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

    def _check_start_input(self, y: NDArray, pull: tuple[NDArray | None, NDArray | None] = (None, None)) -> None:
        """Refuse a start whose brake exceeds ``u_max`` (now or at its stopping point's hold);
        ``pull``: :meth:`_backup_pull` of the starts (a non-convex tube's local sets)."""
        f0, w0 = pull
        need = self.cert.input_need(y, start=True, w0=w0)
        k = int(np.argmax(need))
        if need[k] <= self.u_max:
            return
        n = self.n
        u_now = float(np.abs(y[k] @ self.cert.F.T + (self.cert.f0 if f0 is None else f0[k])).max())
        stop = y[k, :n] + self.cert.D @ y[k, n:]
        hold = float(np.abs(self.cert.F_brake[:, :n] @ stop).max())
        raise ValueError(
            f"the start is outside the filter's bounded-input certified set: its brake needs |u|_inf = {u_now:.4g} "
            f"now and {hold:.4g} to hold its stopping point p + D p' = {np.round(stop, 4).tolist()}, more than "
            f"u_max = {self.u_max:g}: the certificate cannot guarantee safety from there; start slower or where "
            f"the springs need less force, or use u_max >= {need[k]:.4g}"
        )

    def _tube_noise(self) -> tuple[float | Callable[[float], float | NDArray], str]:
        """The robust tube's bound on the error of the state the law measures, and its name in
        messages: the declared ``noise_bound`` (output feedback: the observer's error bound, a
        function of the model error's force, which covers the noise)."""
        return self.noise_bound, "noise_bound"

    def _tube_refusal_context(self) -> str:
        """What a refused tube's message adds (output feedback: where the observer's bound comes from)."""
        return ""

    def _start_tightening(self, idx: NDArray) -> tuple[NDArray | float, NDArray | float]:
        """What the start check adds to the rows of ``p`` and of the stopping point (0 on the
        exact model; the robust tube's widening of the measured start otherwise)."""
        if self.tube is not None:
            return self.tube.start_tp, self.tube.start_tpi
        return 0.0, 0.0

    def _scores(self, y: NDArray) -> NDArray:
        """Per row, the larger of ``s p + t`` and ``s π + t`` (the certificate's measure), or
        ``s p + t`` without the certificate: what the face choice of obstacles minimises."""
        xp, xpi = self.cert.rows(y)
        return np.maximum(xp, xpi) if self._guard else xp

    def _select_faces(self, score: NDArray, idx: NDArray, hysteresis: float, y: NDArray | None = None,
                      reset: bool = False) -> None:
        """The local constraint set (:func:`~safeshare_env.sets.select_faces`) of the envs ``idx``;
        ``y``: their states (or estimates), whose faces a robust tube admits (:meth:`_face_admit`)."""
        admit = None if y is None else self._face_admit(y)
        select_faces(score, self._obstacle_rows, self._face, self.active, idx, hysteresis, admit, reset)

    def _face_admit(self, y: NDArray) -> NDArray | None:
        """Per row, whether the state measured at ``y`` may enter it (a non-convex robust tube,
        docs/math.md#robust-tube, *Non-convex sets*): ``p`` and ``π`` within ``-delta`` with the
        start check's widening (the true state is then in the row's certified set). None
        without such a tube (every face may be chosen)."""
        if self.tube is None or self.tube.f0s is None:
            return None
        xp, xpi = self.cert.rows(y)
        return np.maximum(xp + self.tube.start_tp, xpi + self.tube.start_tpi) <= -self.delta

    def _local_set(self, idx: NDArray) -> NDArray:
        """The number of the local set (the combination of faces) of the envs ``idx``."""
        return self._combo_weight[self._face[idx]].sum(axis=-1)

    def _backup_pull(self, idx: NDArray) -> tuple[NDArray | None, NDArray | None]:
        """The robust backup's ``f0`` and input rows' ``w0`` per env of ``idx`` (each env's local
        set's, a non-convex tube), or None (the certificate's own)."""
        if self.tube is None or self.tube.f0s is None:
            return None, None
        k = self._local_set(idx)
        return self.tube.f0s[k], None if self.tube.w0s is None else self.tube.w0s[k]

    def begin_step(self) -> None:
        """Clear the step's flags (the envs' Python path, before an operator step's inner periods)."""
        self._end_region = None
        self._step_intervened = False
        self._step_engaged = False

    def classify(self, p: NDArray, v: NDArray, index: NDArray | None = None) -> NDArray:
        """Region code per env (or per env of ``index``): 0 safe, 1 hysteresis, 2 danger.

        Danger: some active row in danger (5) or, with the certificate, the state outside the
        certified set; safe: every active row safe (5) and the state certified.
        """
        idx = np.arange(self.num_envs) if index is None else np.asarray(index)
        active = self.active[idx]
        x = p @ self.S.T + self.T
        xd = v @ self.S.T
        danger = (row_danger(x, xd, self.b1) & active).any(-1)
        safe = (row_safe(x, xd, self.b2) | ~active).all(-1)
        if self._guard:
            cert = self.cert.passes(np.concatenate([p, v], axis=-1), active, self._backup_pull(idx)[1])
            danger |= ~cert
            safe &= cert
        return np.where(danger, 2, np.where(safe, 0, 1))

    def step_info(self, y_end: NDArray) -> dict[str, Any]:
        """The info arrays of the step just taken on the envs' Python path (a subclass stepped per
        inner period, ``compiled = False``: the tests' numpy oracle): the region of ``y_end``, or
        the one a fast path kept (``_end_region``). The compiled step reports through
        :meth:`env_info` (the single env) and :meth:`vector_info_columns` (the vector env)."""
        region = getattr(self, "_end_region", None)
        if region is None:
            y_end = np.asarray(y_end, dtype=np.float64)
            if self._obstacle_rows:  # the region of the end state on the faces it selects
                self._select_faces(self._scores(y_end), np.arange(self.num_envs), self.face_hysteresis, y_end)
            p, v = self._split(y_end)
            region = self.classify(p, v)
        self._end_region = None
        return {**common_step_info(self, region), "total_guard_fires": self.total_guard_fires.copy()}

    def env_info(self, i: int, io: list[float], info: dict[str, Any] | None = None) -> dict[str, Any]:
        """The single env's info of env ``i`` after a compiled step, as plain Python values: what
        :meth:`step_info` gives, without the arrays, read from ``io``, the step's ``IO`` row as plain
        floats (whichever kernel finished the step copied the law's info there:
        :func:`~safeshare_env.law.layout.report_info`). ``info``: a dict to write the keys into
        (returned), else a new one."""
        cols = self._env_info_cols
        if cols is None:
            L = layout("IO", n=self.n)
            cols = self._env_info_cols = tuple(L[k].start for k in self._ENV_INFO_KEYS)
        c_iv, c_auth, c_rg, c_ti, c_tis, c_tg = cols
        if info is None:
            info = {}
        info["intervened"] = io[c_iv] > 0.0
        info["authority"] = int(io[c_auth])
        info["region"] = int(io[c_rg])
        info["total_interventions"] = int(io[c_ti])
        info["total_intervened_steps"] = int(io[c_tis])
        info["total_guard_fires"] = int(io[c_tg])
        return info

    #: the ``IO`` columns :meth:`env_info` reads, in its order (their starts on first use)
    _ENV_INFO_KEYS = ("intervened", "authority", "region", "total_interventions", "total_intervened_steps",
                      "total_guard_fires")
    _env_info_cols: tuple[int, ...] | None = None

    #: the int keys of the vector env's info from the law's store, in the order of its columns
    #: (:meth:`vector_info_columns`; ``authority`` first)
    _VECTOR_INT_KEYS = ("authority", "total_interventions", "total_intervened_steps", "total_guard_fires")

    def vector_info_columns(self) -> tuple[NDArray, int]:
        """The columns the vector env's compiled finish copies into its info after a step: the
        ``_ZI`` columns of :data:`_VECTOR_INT_KEYS` and the ``_ZB`` column of ``intervened``."""
        lay = self._layout
        cols = np.array([lay["_ZI"][k].start for k in self._VECTOR_INT_KEYS], dtype=np.int64)
        return cols, int(lay["_ZB"]["step_intervened"].start)

    def vector_extra_info(self) -> dict[str, NDArray]:
        """The vector env's info keys of this law beyond :meth:`vector_info_columns`' (none here)."""
        return {}

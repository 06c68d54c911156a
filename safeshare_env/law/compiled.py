"""Glue between the envs and the compiled law (:mod:`.step`, the stages): packing and one step's call.

:class:`Column` exposes a column block of a law's packed per-env state as a numpy attribute
(``law.authority``, ``law.p_d``, ``law.observer.x_hat`` ...), so that the law object (its resets,
its info builders, the tests' numpy oracle) and the kernels read and write the same memory. :class:`CompiledStep` binds the kernels to one env (its
plant, set and actuator) and one law (or none), with preallocated buffers, and runs the ``K``
inner periods of an operator step for a batch of envs in one call.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import layout as lay
from .entry import entry_point
from .output_stage import OutputPassStage
from .stage import PassStage
from .step import sized_step_envs, step_envs

__all__ = ["Column", "CompiledStep"]


class Column:
    """A block of columns of a packed per-env store ``obj.<store>`` ``(N, width)``, as an attribute.

    Reading gives a view (``(N,)`` for a scalar column, ``(N, k)`` otherwise); assigning writes in
    place, so the attribute always aliases the store the kernels update.
    """

    def __init__(self, store: str, scalar: bool = False) -> None:
        self.store = store
        self.scalar = scalar

    def __set_name__(self, owner: type, name: str) -> None:
        self.key = name.lstrip("_")

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        if obj is None:
            return self
        sl = obj._layout[self.store][self.key]
        arr = obj.__dict__[self.store]
        return arr[:, sl.start] if self.scalar else arr[:, sl]

    def __set__(self, obj: Any, value: Any) -> None:
        self.__get__(obj)[...] = value


#: the largest number of rows (the law's or the set's) for which the single env runs a pass-through
#: stage (:class:`CompiledStep`): the registered sets' (3 rows). A stage is unrolled for its size
#: and compiles once per size and machine (2-10 s); the full kernel, which a larger set keeps
#: alone, compiles once for every size (docs/kernels.md)
SINGLE_STAGE_MAX_ROWS = 3

#: the problem sizes ``(n, R, n_obs)`` (the plant's degrees of freedom, the law's rows, the set's
#: obstacles) whose full kernel is compiled for its size (:func:`.step.sized_step_envs`): Box's and
#: Reach's ``(2, 3, 0)``. Each size costs a compile of its own once per machine (about 40 s of CPU,
#: as much as the generic kernel), so Obstacle's ``(2, 7, 1)`` and every other size run the
#: generic kernel (docs/kernels.md)
SIZED_KERNELS = frozenset({(2, 3, 0)})


def law_kernel(sizes: tuple[int, int, int], filtered: bool) -> Any:
    """The full kernel of a problem of ``sizes`` (see :data:`SIZED_KERNELS`): a law's kernel sized
    for it, or the generic :func:`.step.step_envs` (also unfiltered: the stage steps those)."""
    return sized_step_envs(*sizes) if filtered and sizes in SIZED_KERNELS else step_envs


#: the fewest envs for which the vector env runs its pass-through stage: a stage compiles once per
#: problem size and machine (2-10 s), which a handful of envs stepping a few hundred steps (a
#: campaign's case) does not repay
VECTOR_STAGE_MIN_ENVS = 16


def _pack(parts: dict[str, NDArray], dims: dict[str, int]) -> tuple[NDArray, ...]:
    """The padded constant arrays ``CM, CV, CIM, CIV`` of :func:`.step.step_envs` (each named
    array at its slot, checked against its shape in :data:`.layout.SHAPES`)."""
    size = {k: int(v) for k, v in dims.items()}
    size.update(n2=2 * dims["n"], n3=3 * dims["n"], Gn=dims["G"] * dims["n"], npar=lay.N_PAR, one=1)
    mats = [v for v in lay.SHAPES.values() if v[1] == "m"]
    vecs = [v for v in lay.SHAPES.values() if v[1] == "v"]
    rmax = max(1, *(size[sh[0]] for _, _, sh in mats))
    cmax = max(1, *(size[sh[1]] for _, _, sh in mats))
    vmax = max(1, *(size[sh[0]] for _, _, sh in vecs))
    NF, NI = lay.NF, len(lay.SHAPES) - lay.NF
    CM, CV = np.zeros((NF, rmax, cmax)), np.zeros((NF, vmax))
    CIM, CIV = np.zeros((NI, rmax, max(cmax, size["R"], 1)), dtype=np.int64), np.zeros((NI, vmax), dtype=np.int64)
    for name, (slot, kind, shape) in lay.SHAPES.items():
        if name not in parts:
            continue
        want = tuple(size[d] for d in shape)
        a = np.asarray(parts[name])
        if a.shape != want:
            raise ValueError(f"kernel constant {name} has shape {a.shape}, expected {want}")
        integer = slot >= NF
        target = (CIM if kind == "m" else CIV) if integer else (CM if kind == "m" else CV)
        k = slot - NF if integer else slot
        target[(k, *(slice(0, w) for w in want))] = a
    return CM, CV, CIM, CIV


class CompiledStep:
    """The kernels bound to one env and one law (``None``: unfiltered), for ``num_envs`` envs.

    Args:
        env: the :class:`~safeshare_env.SafeShareEnv` (plant, set, actuator, periods).
        law: a :class:`~.shared_control.SharedControlLaw` (or its output-feedback subclass) with
            ``compiled = True``, or None.
        num_envs: the batch (the law's ``num_envs`` if a law is given).
        pass_stage: step the envs whose whole step the law passes through in the batched
            :mod:`.stage` first (where it applies), the rest in :func:`.step.step_envs`;
            for callers with no sensor noise and no disturbance (the vector env).
    """

    #: :meth:`run_single`'s compiled entry point (None until its first call, and in a copy: it
    #: and the argument tuples are not pickled, and are rebuilt on the first call)
    _entry: Any = None

    def __init__(self, env: Any, law: Any | None = None, num_envs: int = 1, pass_stage: bool = False) -> None:
        n = env.n
        self.n = n
        self.K = env.n_inner
        self.law = law
        N = law.num_envs if law is not None else int(num_envs)
        self.num_envs = N
        F: dict[str, NDArray] = {}
        I: dict[str, NDArray] = {}
        # the env: the plant's exact ZOH, the set's rows, the actuator
        F["Ap"], F["Bp"] = env._Ad, env._Bd
        F["So"], F["To"] = env.set.outer.S, env.set.outer.T
        obs = env.set.obstacles
        if obs:
            F["Oa"] = np.vstack([o.S for o in obs])
            F["Oc"] = np.concatenate([o.T for o in obs])
            I["ob_owner"] = np.concatenate([np.full(o.m, k) for k, o in enumerate(obs)])
        par = np.zeros(lay.N_PAR)
        par[lay.P_H] = env.control_dt
        par[lay.P_UMAX] = np.inf if env.u_max is None else env.u_max
        mode = lay.MODE_NONE
        R = G = n_obs = 0
        guard = rowc = 0
        n_nu = n_combo = 0
        if law is not None:
            mode = lay.MODE_OUTPUT if law.measurement == "output" else lay.MODE_STATE
            R, G = len(law.S), len(law.groups)
            n_obs = len(law._obstacle_rows)
            guard, rowc = int(law._guard), int(law.row_coordinates)
            cert = law.cert
            sysm = law.system
            F.update(
                S=law.S, T=law.T, gS=law.group_S.reshape(-1, n), gSi=law.group_S_inv.reshape(-1, n), M=sysm.M, Km=sysm.K, Gm=sysm.G,
                Minv=sysm.M_inv, Ad=law._Ad, Bd=law._Bd, F=cert.F, W=cert.Wr, w0=cert.w0, wlim=cert.wlim, SD=cert.SD, SpA=cert.Sp_Ad, SpiA=cert.Spi_Ad,
                SpB=cert.Sp_Bd, SpiB=cert.Spi_Bd, ilo=law._intent_lo, ihi=law._intent_hi,
            )
            I.update(groups=law.groups, member=law.member, group_ok=law.group_ok, owner=law.set.rows.owner)
            par[[lay.P_B1, lay.P_B2, lay.P_ETA, lay.P_GAMMA, lay.P_EPS, lay.P_DELTA, lay.P_HYST, lay.P_ISPD]] = (
                law.b1, law.b2, law.eta, law.gamma, law.eps, law.delta, law.face_hysteresis, law._intent_speed,
            )
            F["f0"] = cert.f0
            if law.tube is not None:  # the robust tube's tightening of the test (output: per period, too)
                F["tube_p"], F["tube_pi"] = law.tube.tp, law.tube.tpi
                par[lay.P_TUBE] = 1.0
                if law.tube.f0s is not None:  # non-convex: each local set's pull, and a face's admission test
                    F["f0s"] = law.tube.f0s
                    F["tube_sp"], F["tube_spi"] = law.tube.start_tp, law.tube.start_tpi
                    I["combo_w"] = law._combo_weight
                    n_combo = len(law.tube.f0s)
                    if law.tube.w0s is not None:
                        F["w0s"] = law.tube.w0s
            par[lay.P_UBOUND] = cert.u_max
            par[lay.P_XFLOOR] = law.barrier_floor
            par[[lay.P_RELEASE, lay.P_RSAMPLES, lay.P_DWELL]] = (
                lay.RELEASE_RULES.index(law.release), law.release_samples, law.dwell_periods,
            )
            F["Ar"], F["Br"] = law._Ad_release, law._Bd_release
            # the plant is the law's model (no mismatch): a passed period reuses the law's prediction
            par[lay.P_SAME_MODEL] = float(np.array_equal(env._Ad, law._Ad) and np.array_equal(env._Bd, law._Bd))
            if mode == lay.MODE_OUTPUT:
                ob = law.observer
                F.update(
                    Phi=ob.Phi, Gu=ob._Gu_T.T, Gy0=ob._Gy0_T.T, Gy1=ob._Gy1_T.T, L1=ob.L1, L2=ob.L2, c=law.c,
                    a_p=law._a_p, a_pi=law._a_pi, g_p=law._g_p, g_pi=law._g_pi, kappa=law.kappa,
                    c_sd=law._c_sd, nu_gain=law._nu_gain, CAdp=np.array([law._CAd_norm]),
                    w_budget=law._w_budget, w_jump=law._w_jump, e_pos=law._e_pos,
                )
                n_nu = len(law._nu_gain)
                par[[lay.P_ALPHA, lay.P_BETA, lay.P_FLOOR, lay.P_E0DECL, lay.P_E0CAP]] = (
                    ob.alpha, ob.beta, ob.floor, law.initial_error_bound, law._e0_cap,
                )
        F["par"] = par
        dims = dict(
            n=n, R=R, G=G, n_obs=n_obs, n_outer=env.set.outer.m, n_oface=len(F.get("Oc", ())),
            n_sobs=len(obs), guard=guard, rowc=rowc, mode=mode, n_nu=n_nu, n_combo=n_combo,
        )
        self.CM, self.CV, self.CIM, self.CIV = _pack({**F, **I}, dims)
        self.DIM = np.array([dims[k] for k in lay.DIMS], dtype=np.int64)
        self.mode = mode
        self.R = R
        self._sizes = (n, R, n_obs)
        self._step = law_kernel(self._sizes, law is not None)  # the full kernel (not pickled: see __setstate__)
        io = lay.layout("IO", n=n)
        self.io = io
        self.IO = np.zeros((N, io["_width"].start))
        self.io_row = self.IO[0]  # env 0's row (a view: rebuilt after a copy, see __setstate__)
        self.dy = n if mode == lay.MODE_OUTPUT else 2 * n
        self.AUX = np.zeros((N, self.K + 1, self.dy + 3 * n))
        self.EV = np.zeros((N, self.K, 3 + R))
        self.all_envs = np.arange(N, dtype=np.int64)
        w, wb, wi = lay.workspace_sizes(n, R, G)
        self.W, self.WB, self.WI = np.zeros(w), np.zeros(wb, dtype=bool), np.zeros(wi, dtype=np.int64)
        if law is not None:
            self.ZF, self.ZI, self.ZB = law._ZF, law._ZI, law._ZB
            self.ZO = law.observer._ZO if mode == lay.MODE_OUTPUT else np.zeros((N, 1))
        else:
            # unfiltered: the law's stores at their layouts' widths (the kernels read none of them)
            width = {k: lay.layout(k, output=False, n=n, R=0, n_obs=0)["_width"].start
                     for k in ("ZF", "ZI", "ZB", "ZO")}
            self.ZF, self.ZO = np.zeros((N, width["ZF"])), np.zeros((N, width["ZO"]))
            self.ZI, self.ZB = np.zeros((N, width["ZI"]), dtype=np.int64), np.zeros((N, width["ZB"]), dtype=bool)
        self._c_ne = io["n_events"].start
        self.stage = build_stage(self, env, law) if pass_stage and N >= VECTOR_STAGE_MIN_ENVS else None
        # the single env: the pass-through stage first (:meth:`run_single`), from the first step,
        # on sets of up to SINGLE_STAGE_MAX_ROWS rows (the configuration alone chooses the path)
        self.single_stage = None
        rows = max(R, env.set.outer.m)
        if N == 1 and rows <= SINGLE_STAGE_MAX_ROWS:
            self.single_stage = build_stage(self, env, law)
        # numba loads a kernel from its disk cache (or compiles it) at the first call: make that
        # call here, on no env (it only writes its scratch), so that the first step the stage
        # leaves -- an intervention -- does not pay it mid-episode (about 75 ms from the cache).
        # Unfiltered with a stage (the env a filter then wraps), nothing intervenes: the stage
        # takes every step but those with noise or a disturbance, which load it at their first
        if law is not None or (self.stage is None and self.single_stage is None):
            self._step(self.CM, self.CV, self.CIM, self.CIV, self.DIM, self.ZF, self.ZI, self.ZB, self.ZO,
                       np.zeros((1, 2 * n)), self.IO, self.AUX, self.EV, self.W, self.WB, self.WI,
                       self.all_envs[:0], self.K, False, False)

    def run(
        self,
        X: NDArray,
        envs: NDArray | None = None,
        has_noise: bool = False,
        has_ref: bool = False,
    ) -> None:
        """Step the envs ``envs`` (all by default) ``K`` inner periods; ``X`` ``(N, 2n)`` (C order,
        float64) is updated in place. The caller fills ``IO``'s inputs (``u_h, d, t``) and, if
        asked, ``AUX`` (noise, reference); the outputs land in ``IO`` and the events in the law's log.
        """
        law = self.law
        e = self.all_envs if envs is None else envs
        if self.stage is not None and not has_noise:
            e = self.stage.run(X, e)  # the envs it does not finish
            if not len(e):
                return
        self._step(
            self.CM, self.CV, self.CIM, self.CIV, self.DIM, self.ZF, self.ZI, self.ZB, self.ZO, X, self.IO,
            self.AUX, self.EV, self.W, self.WB, self.WI, e, self.K, has_noise, has_ref,
        )
        if law is not None:
            ne = self.IO[:, self._c_ne]
            if envs is None and self.num_envs == 1:
                if ne[0]:
                    self._log_events(0, int(ne[0]))
            else:  # kept raw; the law turns them into events when its log is read
                idx = e[ne[e] > 0]
                if idx.size:
                    law.defer_events(idx, self.EV[idx], ne[idx])

    def run_single(self, X: NDArray, has_noise: bool, has_ref: bool, has_dist: bool = False) -> list[float]:
        """:meth:`run` for the single env: one env, no index array, the fewest numpy calls; returns
        ``IO[0]`` as plain floats. ``X`` must be ``(1, 2n)`` C-order float64 (the env makes it so).

        After the first call the kernel is entered through its compiled overload for these argument
        types (:func:`.entry.entry_point`), which skips the dispatcher's typing of its 20 arguments
        (about half of the call's cost at ``n = 2``); the arguments' types never change here.
        Entered so, the 17 arrays cost about 15 ns each to unbox (the kernels run without the
        reference-counted runtime, :data:`.layout.JIT`): 0.37 us for the whole entry. A numba
        StructRef holding the 16 fixed arrays unboxes as one object but needs that runtime (its
        fields live in runtime-managed memory), which allocates a MemInfo for ``X`` and counts a
        reference per field read: measured 0.05-0.35 us slower per call (in-process A/B); not used.
        Without sensor noise or disturbance the pass-through stage goes first (:mod:`.stage`,
        :mod:`.output_stage`): a step it finishes costs no call of the full kernel.
        """
        st = self.single_stage
        if st is not None and not (has_noise or has_dist) and not st.run_all(X):
            return self.IO.tolist()[0]  # the whole step passed through (no event)
        entry = self._entry
        if entry is None:  # the first call (or after unpickling): type through the dispatcher
            args = self._single_args(X, has_noise, has_ref)
            self._step(*args)
            self._entry = entry_point(self._step, args)
        else:
            entry(*self._head, X, *self._tail, has_noise, has_ref)
        out = self.IO.tolist()[0]
        if self.law is not None:
            ne = int(out[self._c_ne])
            if ne:
                self._log_events(0, ne)
        return out

    def _single_args(self, X: NDArray, has_noise: bool, has_ref: bool) -> tuple:
        """The arguments of :func:`.step.step_envs` for :meth:`run_single` (all envs: env 0)."""
        self._head = (self.CM, self.CV, self.CIM, self.CIV, self.DIM, self.ZF, self.ZI, self.ZB, self.ZO)
        self._tail = (self.IO, self.AUX, self.EV, self.W, self.WB, self.WI, self.all_envs, self.K)
        return (*self._head, X, *self._tail, bool(has_noise), bool(has_ref))

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for k in ("_entry", "_head", "_tail", "io_row", "_step"):
            state.pop(k, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.io_row = self.IO[0]
        self._step = law_kernel(self._sizes, self.law is not None)

    def _log_events(self, i: int, ne: int) -> None:
        """Env ``i``'s ``ne`` events of this step, to the law's log (turned into events on read)."""
        self.law.defer_env_events(i, self.EV[i, :ne].copy())


def build_stage(step: CompiledStep, env: Any, law: Any | None) -> PassStage | OutputPassStage | None:
    """The pass-through stage that applies to ``step`` (:class:`.stage.PassStage` unfiltered or
    under state feedback, :class:`.output_stage.OutputPassStage` under output feedback), or None
    where none does (every period then goes to :func:`.step.step_envs`)."""
    if law is not None and law.measurement == "output":
        return OutputPassStage.build(step, env, law)
    return PassStage.build(step, env, law)

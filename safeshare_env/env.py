"""The constrained linear mechanical system as a Gymnasium environment."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from ._validation import as_array, check_positive
from .filters.base import InputLaw
from .sets import AdmissibleSet, box_17
from .system import LinearMechanicalSystem, paper_system_16
from .python_step import python_law_periods
from .tasks import GoalReaching, Task

__all__ = ["SafeShareEnv", "step_info"]

#: the compiled step's outputs read from ``IO`` (the ``IO`` store of :mod:`.law.layout`)
_IO_OUT = ("t", "viol", "min_inner", "all_uh", "u_sum", "margin")


def step_info(
    inner_violations: Any,
    margin: Any,
    min_inner: Any,
    u_h: NDArray,
    u_s: NDArray,
    clipped: Any,
    diverged: Any,
    totals: tuple[Any, Any, Any],
    num_envs: int | None = None,
    *,
    cost: Any = None,
    violation: Any = None,
    intervened: Any = None,
    authority: Any = None,
) -> dict[str, Any]:
    """The env's own ``info`` of a step, for one env (plain values) or a batch (``(N,)`` arrays,
    ``num_envs = N``): the single and the vector env build it here, the filter's and the task's
    keys come on top. ``totals``: the episodes' ``(total_cost, total_violations, total_clipped)``
    after this step. ``cost``, ``violation`` (from ``inner_violations``), ``intervened`` and
    ``authority`` (unfiltered: none, the operator) are computed here unless given (the vector
    env's compiled finish makes them)."""
    return {
        "cost": (inner_violations > 0) * 1.0 if cost is None else cost,
        "violation": inner_violations > 0 if violation is None else violation,
        "inner_violations": inner_violations,
        "constraint_margin": margin,
        "min_inner_margin": min_inner,
        "u_h": u_h,
        "u_s": u_s,
        "action_clipped": clipped,
        "total_cost": totals[0],
        "total_violations": totals[1],
        "total_clipped": totals[2],
        "diverged": diverged,
        "intervened": (False if num_envs is None else np.zeros(num_envs, dtype=bool)) if intervened is None else intervened,
        "authority": (-1 if num_envs is None else np.full(num_envs, -1)) if authority is None else authority,
    }


class SafeShareEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    r"""
    ## Description

    A fully actuated linear mechanical system with ``n`` degrees of freedom,

    ``M p'' + K p' + G p = u_s``                                             (1)

    whose configuration ``p`` must stay in the admissible set
    ``P_a = {p : S p + T <= 0}`` (3), optionally minus convex polytopic obstacles (Remark 1).
    The operator (a scripted human or an RL agent) moves a joystick; an *input law* turns the
    operator's input ``u_h`` into the applied input ``u_s`` at every inner period ``control_dt``.
    Unfiltered, the law is the identity; :class:`~safeshare_env.SharedControlFilter` installs the
    shared-control law of Jiang and Astolfi. The plant is integrated by exact zero-order hold
    (matrix exponential, precomputed), not Euler.

    The default, ``safeshare/Box-v0``, is the paper's system (16),
    ``M = I, K = [[1, .3], [.3, -.5]], G = [[1, .5], [.4, 2]]`` (open-loop unstable), in set (17),
    ``p1 >= -1, -0.5 <= p2 <= 4``, with a goal-reaching task.

    ## Action Space

    ``Box(-1, 1, (n,), float32)``: the stick, ``u_h = input_scale * action``.

    | Num | Action                     | Min | Max |
    |-----|----------------------------|-----|-----|
    | i   | stick along ``p_i`` (force) | -1  | 1   |

    Non-finite actions raise ``ValueError``; actions outside ``[-1, 1]`` are clipped and counted
    (``info["action_clipped"]``).

    ## Observation Space

    ``Box(-L, L, (2n + k,), float32)``, ``L = divergence_limit``: ``p`` (n), then ``p'`` (n), then the task's ``k``
    fields (goal reaching: the goal ``g``, n values).

    ## Rewards

    Goal reaching: ``r = -||p - g||`` at the end of each step. Goals are drawn inside ``P_a``
    (at least ``goal_margin = 0.1`` from its boundary), half of them near a face, so that a
    hurried operator overshoots into the wall.
    Violations are *not* penalised in the reward: they are the cost, ``info["cost"]``.

    ## Starting State

    ``p0`` uniform in ``start_region`` at least ``start_margin`` inside ``P_a``, ``p0' = 0``;
    ``reset(options={"p0": ..., "v0": ..., "goal": ...})`` sets them (a start outside ``P_a``
    raises ``ValueError``).

    ## Episode End

    Truncation after ``max_episode_steps`` (200 for the registered ids, 10 s). Termination only
    if ``terminate_on_violation=True`` and ``p`` left ``P_a``, or if the state diverges past
    ``divergence_limit`` (``info["diverged"]``; an unstable plant driven unfiltered).

    ## Info

    ``cost`` (1.0 if ``p`` left ``P_a`` at any inner step of this step), ``violation`` (bool),
    ``inner_violations`` (violating inner steps in this step), ``constraint_margin`` (min over
    rows of the signed distance to the boundary at the step's end, negative outside),
    ``min_inner_margin`` (the same, minimised over every inner sample of the step: what the
    safety campaigns bound from below), ``u_h``,
    ``u_s`` (time average over the step), ``action_clipped``, ``intervened``, ``authority`` (int: -1 the operator, else the
    constraint group in authority at the step's end), ``region`` (int, filtered: 0 safe, 1 hysteresis,
    2 danger, names in ``safeshare_env.filters.REGIONS``),
    ``total_cost``, ``total_violations``, the task's fields and, filtered, the filter's.

    ## Arguments

    - ``safety_filter``, ``filter_kwargs``: the safety filter, given to the registered ids
      (not to this class): ``gym.make("safeshare/Box-v0", safety_filter="state",
      filter_kwargs={"b1": 0.3, "b2": 0.6})``, and the same in ``gym.make_vec`` (``"sync"``,
      ``"async"``, ``"vector_entry_point"``). ``safety_filter``: None (unfiltered, the default) or
      a registered filter name, ``sorted(safeshare_env.filters.FILTERS)``: ``"cbf"``,
      ``"hj"``, ``"output"``, ``"projection"``, ``"state"``; the env is then wrapped in
      :class:`~safeshare_env.SafetyFilter`, which installs the filter as the input law run every
      ``control_dt``. ``filter_kwargs``: a dict of the filter's parameters (``state``/``output``:
      ``b1, b2, eta, gamma, eps, delta, ...``, ``output`` also ``initial_error_bound``,
      ``observer_poles``; ``cbf``: ``k1, k0, u_max, ...``; ``projection``: ``margin, u_max, ...``; ``hj``, the least-restrictive filter on the HJ viability kernel,
      extra ``.[hj]``: ``u_max, shape, margin, ...``).
      An unknown name or parameter value raises ``ValueError``, an unknown parameter
      ``TypeError``, ``filter_kwargs`` without ``safety_filter`` ``ValueError``. The filtered ids
      ``safeshare/<Env>-<filter>-v0`` (``safeshare/Box-state-v0``, ...) fix ``safety_filter``
      for tools that take only an id. Without ``gym.make``:
      ``SafetyFilter(SafeShareEnv(...), "state", **filter_kwargs)``.
    - ``M, K, G``: the plant (1), ``(n, n)``; ``M`` invertible. Default: system (16).
    - ``S, T``: ``P_a`` (3). Default: set (17).
    - ``obstacles``: sequence of ``(A, c)``, open polytopes ``{p : A p + c < 0}`` removed from ``P_a``.
    - ``dt``: operator decision period (0.05 s); ``control_dt``: inner period (0.005 s), ``dt`` a
      whole multiple of it.
    - ``input_scale``: ``u_h = input_scale * action`` (1.0 as in the paper).
    - ``task``: a :class:`~safeshare_env.tasks.Task` (default :class:`GoalReaching`).
    - ``start_region``, ``start_margin``: where starts are drawn.
    - ``terminate_on_violation``, ``divergence_limit``.
    - Robustness axes (the paper assumes none of them; its guarantee is lost under each):
      ``model_mismatch`` (relative perturbation ``delta``: the *plant* integrates
      ``M (1 + delta U)``, ``K (1 + delta U)``, ``G (1 + delta U)`` elementwise, ``U`` uniform in
      ``[-1, 1]`` from ``mismatch_seed``, while filters and operators keep the nominal
      ``env.system``); ``measurement_noise`` (std for ``noise="gaussian"`` or bound for
      ``"bounded"``, added at every inner period to what the filter measures, ``p`` and for state
      feedback ``p'``); ``u_max`` (actuator saturation ``|u_s|_inf <= u_max``); ``disturbance``
      (an additive force, uniform in ``[-d, d]^n``, drawn each operator step; with
      ``disturbance_mode="wall"`` the worst case instead: ``d`` toward the nearest face). All off by default;
      with all off the results equal the nominal env exactly.
    - ``render_mode``: ``"rgb_array"`` or ``"human"`` (n = 2; ``"human"`` opens a pygame
      window, ``pip install -e ".[play]"``), the same frame (:mod:`safeshare_env.frame`): the plane
      with ``P_a`` and obstacles, the trail, the position coloured by authority (green: operator,
      red: controller), goal or reference, the stick ``u_h`` and the applied ``u_s`` as arrows, and
      a panel with the time, who has authority, the region, the margin and a legend; the view
      follows ``p`` when it leaves the fitted window.

    ## Version History

    - v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(
        self,
        M: ArrayLike | None = None,
        K: ArrayLike | None = None,
        G: ArrayLike | None = None,
        S: ArrayLike | None = None,
        T: ArrayLike | None = None,
        obstacles: list[tuple[ArrayLike, ArrayLike]] | tuple = (),
        *,
        dt: float = 0.05,
        control_dt: float = 0.005,
        input_scale: float = 1.0,
        task: Task | None = None,
        start_region: tuple[ArrayLike, ArrayLike] | None = None,
        start_margin: float = 0.6,
        terminate_on_violation: bool = False,
        divergence_limit: float = 1e6,
        render_mode: str | None = None,
        model_mismatch: float = 0.0,
        mismatch_seed: int = 0,
        measurement_noise: float = 0.0,
        noise: str = "gaussian",
        u_max: float | None = None,
        disturbance: float = 0.0,
        disturbance_mode: str = "uniform",
    ) -> None:
        if M is None and K is None and G is None:
            self.system = paper_system_16()
        elif M is None or K is None or G is None:
            missing = [k for k, v in (("M", M), ("K", K), ("G", G)) if v is None]
            raise ValueError(f"give all of M, K, G or none of them (default system (16)); missing {missing}")
        else:
            self.system = LinearMechanicalSystem(M, K, G)
        n = self.system.n
        if S is None and T is None:
            if n != 2:
                raise ValueError(f"the default set (17) is for n = 2; give S, T for n = {n}")
            S, T = box_17()
            if start_region is None:
                start_region = (np.array([-1.0, -0.5]), np.array([3.0, 4.0]))
        elif S is None or T is None:
            raise ValueError("give both S and T (the admissible set S p + T <= 0) or neither")
        S_ = as_array(S, "S", ("m", n))
        self.set = AdmissibleSet(S_, T, obstacles)
        self.dt = check_positive(dt, "dt")
        self.control_dt = check_positive(control_dt, "control_dt")
        ratio = self.dt / self.control_dt
        self.n_inner = int(round(ratio))
        if self.n_inner < 1 or abs(ratio - self.n_inner) > 1e-9 * max(1.0, ratio):
            raise ValueError(
                f"dt must be a whole multiple of control_dt, got dt={dt}, control_dt={control_dt} "
                f"(ratio {ratio:.6g})"
            )
        self.input_scale = check_positive(input_scale, "input_scale")
        self.start_margin = check_positive(start_margin, "start_margin", strict=False)
        self.divergence_limit = check_positive(divergence_limit, "divergence_limit")
        self.terminate_on_violation = bool(terminate_on_violation)
        if start_region is None:
            start_region = self.set.outer.bounding_box()
        lo, hi = (np.asarray(b, dtype=np.float64) for b in start_region)
        if lo.shape != (n,) or hi.shape != (n,) or np.any(hi <= lo):
            raise ValueError(f"start_region must be two ({n},) arrays with low < high, got {start_region!r}")
        self.start_region = (lo, hi)
        if task is None:
            task = GoalReaching(goal_region=(lo, hi))
        if not isinstance(task, Task):
            raise TypeError(f"task must be a safeshare_env.tasks.Task, got {type(task).__name__}")
        self.task = task
        self.task.bind(n, self.set)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self._renderer: Any = None
        self._window: Any = None
        self._trail: list[NDArray] = []
        self._last_info: dict[str, Any] = {}

        self.n = n
        self.model_mismatch = check_positive(model_mismatch, "model_mismatch", strict=False)
        if self.model_mismatch == 0.0:
            self.plant = self.system
        else:
            rng = np.random.default_rng(mismatch_seed)
            pert = lambda A: A * (1.0 + self.model_mismatch * rng.uniform(-1.0, 1.0, A.shape))  # noqa: E731
            self.plant = LinearMechanicalSystem(pert(self.system.M), pert(self.system.K), pert(self.system.G))
        self.measurement_noise = check_positive(measurement_noise, "measurement_noise", strict=False)
        if noise not in ("gaussian", "bounded"):
            raise ValueError(f"noise must be 'gaussian' or 'bounded', got {noise!r}")
        self.noise = noise
        self.u_max = None if u_max is None else check_positive(u_max, "u_max")
        self.disturbance = check_positive(disturbance, "disturbance", strict=False)
        if disturbance_mode not in ("uniform", "wall"):
            raise ValueError(f"disturbance_mode must be 'uniform' or 'wall', got {disturbance_mode!r}")
        self.disturbance_mode = disturbance_mode
        # the plant's exact ZOH (the nominal model's when there is no mismatch)
        self._Ad, self._Bd = self.plant.discretize(self.control_dt)
        self._AdT, self._BdT = self._Ad.T.copy(), self._Bd.T.copy()  # for the batch's rows (x A_d^T)
        self.action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        self._action_shape = (n,)
        obs_dim = 2 * n + self.task.obs_dim
        lim = np.float32(self.divergence_limit)
        self.observation_space = spaces.Box(-lim, lim, (obs_dim,), np.float32)
        self._fields_shape = (self.task.obs_dim,)  # the task's observation fields
        self.input_law: InputLaw | None = None
        self.state = np.zeros(2 * n)
        self.t = 0.0
        #: the episode's goal (a task with one, else None): the env owns it, the task reads it
        self.goal: NDArray | None = None
        self._bind_kernel()

    def _bind_kernel(self) -> None:
        """The compiled step (:mod:`.law.compiled`) of the installed law: unfiltered, or a
        law with ``compiled = True`` (the shared-control laws); None (the per-inner-period loop, a
        law's ``__call__`` at every inner period) otherwise."""
        from .law.compiled import CompiledStep

        law = self.input_law
        if law is None or getattr(law, "compiled", False):
            self._kernel = CompiledStep(self, law)
            io = self._kernel.io
            # IO's output columns, in the order _step_compiled unpacks them
            self._io_cols = tuple(io[k].start for k in _IO_OUT)
            # what a step draws and hands the kernel, fixed by the configuration and the law
            filtered = law is not None
            self._kernel_flags = (filtered and self.measurement_noise > 0.0, filtered and self.task.tracking,
                                  self.disturbance > 0.0)
            self._state_row_shape = (1, 2 * self.n)
        else:
            self._kernel = None

    # -- input law --------------------------------------------------------------------------
    def set_input_law(self, law: InputLaw | None) -> None:
        """Install the input law evaluated at every inner period (None: the identity): a compiled
        law (``compiled = True``: the kernels step it) or an :class:`~.filters.base.InputLaw`."""
        if law is not None:
            if not (getattr(law, "compiled", False) or isinstance(law, InputLaw)):
                raise TypeError(f"input law must follow safeshare_env.filters.InputLaw, got {type(law).__name__}")
            if law.num_envs != 1:
                raise ValueError(f"a single env needs a law with num_envs = 1, got {law.num_envs}")
        self.input_law = law
        self._bind_kernel()

    def hand_over(self, law: InputLaw | None) -> None:
        """Install ``law`` in the middle of an episode (``play.py``'s live filter change): as
        :meth:`set_input_law`, then the law starts at the current measurement and time, as it
        does at :meth:`reset`.

        Raises:
            ValueError: the law refuses the current state (e.g. a certificate that does not
                hold here); the env then runs unfiltered until another law is handed over.
        """
        self.set_input_law(law)
        if law is None:
            return
        ref = self.task.reference(self.t) if self.task.tracking else None
        ref = None if ref is None else tuple(r[None, :] for r in ref)
        try:
            law.reset(self._measure(self.state), self.t, reference=ref)
        except ValueError:
            self.set_input_law(None)
            raise
        self._law_state = self.state.copy()
        self._last_authority = -1

    def _measure(self, state: NDArray) -> NDArray:
        """What the law may read: ``p`` (output feedback) or ``(p, p')``, plus sensor noise."""
        y = state[None, : self.n] if self.input_law.measurement == "output" else state[None, :]
        if self.measurement_noise > 0.0:
            sz = y.shape
            if self.noise == "gaussian":
                y = y + self.np_random.normal(0.0, self.measurement_noise, sz)
            else:
                y = y + self.np_random.uniform(-self.measurement_noise, self.measurement_noise, sz)
        return y

    def _reference_batch(self, t: float) -> tuple[NDArray, ...]:
        """The task's reference at ``t`` as a batch of one (what a Python-stepped law reads)."""
        return tuple(r[None, :] for r in self.task.reference(t))

    def _draw_disturbance(self) -> NDArray | None:
        """This operator step's disturbance force (None without one): uniform in
        ``[-d, d]^n`` (``disturbance_mode="uniform"``), or the worst case ``"wall"``: ``d`` along
        the outward normal of the nearest face, scaled to ``|.|_inf = d`` (it pushes the state
        out, the way every declared bound must hold against)."""
        if self.disturbance <= 0.0:
            return None
        if self.disturbance_mode == "uniform":
            return self.np_random.uniform(-self.disturbance, self.disturbance, self.n)
        rows = self.set.rows
        s = rows.S[rows.nearest_face(self.state[: self.n], outer_always=True)]
        return self.disturbance * s / np.max(np.abs(s))

    def _actuate(self, u: NDArray) -> NDArray:
        """The actuator: saturation ``|u|_inf <= u_max`` (if set)."""
        return u if self.u_max is None else np.clip(u, -self.u_max, self.u_max)

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        options = {} if options is None else dict(options)
        p0s, v0s, goals = self.draw_episodes([self.np_random], options)
        p0, v0 = p0s[0], v0s[0]
        self.state = np.concatenate([p0, v0])
        self.t = 0.0
        if goals is not None:
            self.goal = goals[0]
        if self.input_law is not None:
            ref = self.task.reference(0.0) if self.task.tracking else None
            ref = None if ref is None else tuple(r[None, :] for r in ref)
            self.input_law.reset(self._measure(self.state), 0.0, reference=ref)
            self._law_state = self.state.copy()
        self._trail = [p0.copy()]
        self._last_authority = -1
        self._last_info = {}
        if self._renderer is not None:
            self._renderer.view.reset()
        self.total_cost = 0.0
        self.total_violations = 0
        self.total_clipped = 0
        info = {"constraint_margin": float(self.set.margin(p0)), **self.task.info(0.0, p0, v0, self.goal)}
        if self.render_mode == "human":
            self.render()
        return self._obs(), info

    def draw_start(self, rng: np.random.Generator, options: dict[str, Any]) -> tuple[NDArray, NDArray]:
        """The start ``(p0, v0)`` of an episode from ``rng`` and the reset ``options`` (what
        :meth:`reset` draws before the task's goal): :meth:`draw_start_batch` with one env.

        Raises:
            ValueError: an unknown option, or a start outside ``P_a``.
        """
        p0, v0, _ = self.draw_start_batch([rng], options)
        return p0[0], v0[0]

    def draw_start_batch(
        self, rngs: Sequence[np.random.Generator], options: dict[str, Any], extra: int = 0
    ) -> tuple[NDArray, NDArray, NDArray | None]:
        """The starts of N episodes, env ``i`` drawing from ``rngs[i]`` exactly what
        :meth:`draw_start` draws (the vector env's resets and, with N = 1, :meth:`reset`'s).

        Args:
            rngs: the N generators.
            options: the reset options (``p0``, ``v0``, ``goal``), for every env.
            extra: ``rng.random`` doubles the caller draws next (the task's
                :meth:`~safeshare_env.tasks.Task.leading_doubles`), drawn ahead in the start's call.

        Returns:
            ``(p0, v0, head)``: ``(N, n)`` arrays and the ``(N, extra)`` doubles drawn ahead (None
            if none were: the start drew nothing or not from the sampler).

        Raises:
            ValueError: an unknown option, or a start outside ``P_a``.
        """
        unknown = set(options) - {"p0", "v0", "goal"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; expected some of ['goal', 'p0', 'v0']")
        n, N = self.n, len(rngs)
        head = None
        if "p0" in options:
            p0 = as_array(options["p0"], "options['p0']", (n,))
            if not self.set.contains(p0):
                raise ValueError(
                    f"options['p0'] = {p0.tolist()} is outside P_a (margin {float(self.set.margin(p0)):.4g} < 0)"
                )
            p0s, v0s = np.tile(p0, (N, 1)), np.zeros((N, n))
        elif hasattr(self.task, "start_batch"):
            p0s, v0s = self.task.start_batch(rngs)
            inside = self.set.margin(p0s[:, None, :])[:, 0] >= 0.0  # one point per env, as contains(p0)
            if not inside.all():
                raise ValueError(f"the task's start {p0s[int(np.argmin(inside))].tolist()} is outside P_a")
        else:
            lo, hi = self.start_region
            p0s, head = self.set.sample_interior_batch(rngs, self.start_margin, lo, hi, extra=extra)
            v0s = np.zeros((N, n))
        if "v0" in options:
            v0s = np.tile(as_array(options["v0"], "options['v0']", (n,)), (N, 1))
        return p0s, v0s, head if extra else None

    def draw_episodes(
        self, rngs: Sequence[np.random.Generator], options: dict[str, Any]
    ) -> tuple[NDArray, NDArray, NDArray | None]:
        """Every draw of N episode starts, env ``i`` on ``rngs[i]``: the start
        (:meth:`draw_start_batch`), then the task's (its goal), in the single env's order.

        Returns:
            ``(p0, v0, goals)``: ``(N, n)`` arrays; ``goals`` None for a task without a goal.

        Raises:
            ValueError: a bad option (see :meth:`draw_start_batch` and the task's ``reset``).
        """
        task = self.task
        extra = task.leading_doubles(options) if "p0" not in options else 0
        p0, v0, head = self.draw_start_batch(rngs, options, extra=extra)
        return p0, v0, task.reset_batch(rngs, p0, options, head)

    def render(self) -> NDArray[np.uint8] | None:
        """The frame of :mod:`safeshare_env.frame` (n = 2): returned as an ``(H, W, 3)`` uint8
        array (``render_mode="rgb_array"``), or shown in a pygame window (``"human"``, returns None)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; use render_mode='rgb_array' or 'human'")
            return None
        frame = self.render_frame()
        if self.render_mode == "human":
            if self._window is None:
                from .window import FrameWindow

                self._window = FrameWindow(f"SafeShare {self.spec.id if self.spec else ''}", self.metadata["render_fps"])
            self._window.show(frame)
            return None
        return frame

    def render_frame(self, banner: str | None = None) -> NDArray[np.uint8]:
        """The ``(H, W, 3)`` uint8 frame (:func:`safeshare_env.frame.env_frame`), whatever the
        ``render_mode``; ``banner``: a line over the plane.

        Raises:
            ValueError: ``n != 2`` (the frame draws the plane).
        """
        from .frame import env_frame

        return env_frame(self, banner)

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None
        super().close()

    def _obs(self, fields: Any = None, values: list[float] | None = None) -> NDArray[np.float32]:
        """The float32 observation: the state, then the task's ``fields`` (its
        :meth:`~.tasks.Task.observation` now, unless given); ``values``: the state as plain floats,
        if the caller has them (then a 1-D array of fields costs one numpy call in all)."""
        if fields is None:
            fields = self.task.observation(self.t, self.state[: self.n], self.state[self.n :], self.goal)
        if type(fields) is np.ndarray and fields.shape == self._fields_shape:
            xs = np.asarray(self.state).tolist() if values is None else values
            return np.array(xs + fields.tolist(), dtype=np.float32)
        obs = np.empty(self.observation_space.shape, dtype=np.float32)
        obs[: 2 * self.n] = self.state
        obs[2 * self.n :] = fields
        return obs

    def _step_compiled(
        self, a: NDArray, u_h: NDArray, uh_vals: list[float], clipped: bool
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        """One operator step through the compiled kernels (every inner period in one call).

        ``uh_vals``: ``u_h`` as plain floats. Per step this makes a handful of numpy calls: the
        kernel's outputs and the new state come back as one list each, the info's values are
        built from them.
        """
        ks, n = self._kernel, self.n
        law = self.input_law
        io = ks.io_row
        if n == 2:  # the planar envs: two scalar stores beat a slice store (and a loop)
            io[0], io[1] = uh_vals
        else:
            io[:n] = u_h
        has_noise, has_ref, has_dist = self._kernel_flags
        d = self._draw_disturbance() if has_dist else None
        if d is not None:
            io[n : 2 * n] = d
        io[2 * n] = self.t
        if has_noise:  # the inner periods' and the end's measurement noise, in the order drawn
            shape = (ks.K + 1, ks.dy)
            if self.noise == "gaussian":
                ks.AUX[0, :, : ks.dy] = self.np_random.normal(0.0, self.measurement_noise, shape)
            else:
                ks.AUX[0, :, : ks.dy] = self.np_random.uniform(-self.measurement_noise, self.measurement_noise, shape)
        if has_ref:  # the task's reference at each inner period's time
            t, h, aux = self.t, self.control_dt, ks.AUX[0]
            for k in range(ks.K):
                aux[k, ks.dy :] = np.concatenate(self.task.reference(t))
                t += h
        # a fresh (1, 2n) C-order copy: the kernel steps it in place and it becomes the new state
        X = np.array(self.state, dtype=np.float64, ndmin=2)
        if X.shape != self._state_row_shape:  # the kernel's entry point does not check its arguments
            raise ValueError(f"env.state has shape {np.shape(self.state)}, expected ({2 * n},)")
        out = ks.run_single(X, has_noise, has_ref, has_dist)
        c_t, c_viol, c_min, c_all, c_us, c_margin = self._io_cols
        self.t = out[c_t]
        inner_violations = int(out[c_viol])
        xs = X.tolist()[0]
        lim = self.divergence_limit  # diverged: not every |x_i| < lim
        state, diverged = X[0], not (-lim < min(xs) and max(xs) < lim)
        if diverged:
            state, diverged = self._hold_finite(state)
            xs = state.tolist()
        self.state = state
        if out[c_all] > 0.0 and self.u_max is None:
            u_s = u_h.copy()
        else:
            K = self.n_inner
            u_s = np.array([x / K for x in out[c_us : c_us + n]])
        margin = out[c_margin] if not diverged else float(self.set.margin(state[:n]))
        info = self._step_info(inner_violations, margin, out[c_min], u_h, u_s, clipped, diverged, d)
        if law is not None:  # the law's keys (output feedback: with its estimate, for evaluation only)
            law.env_info(0, out, info)
        return self._end_step(info, a, inner_violations, diverged, xs)

    def _hold_finite(self, state: NDArray) -> tuple[NDArray, bool]:
        """``(state, diverged)``: past ``divergence_limit`` the state is held inside it, so that
        observations stay finite (an unstable plant driven unfiltered)."""
        xs, lim = state.tolist(), self.divergence_limit
        diverged = not (-lim < min(xs) and max(xs) < lim)  # _step_compiled's test: not every |x_i| < lim
        if diverged:
            state = np.clip(state, -self.divergence_limit, self.divergence_limit)
        return state, diverged

    def _step_info(
        self,
        inner_violations: int,
        margin: float,
        min_inner: float,
        u_h: NDArray,
        u_s: NDArray,
        clipped: bool,
        diverged: bool,
        d: NDArray | None,
    ) -> dict[str, Any]:
        """The env's own ``info`` of a step (the filter's and the task's keys come on top); counts
        the step's cost into the episode's totals."""
        self.total_cost += 1.0 if inner_violations else 0.0
        self.total_violations += inner_violations
        info = step_info(inner_violations, margin, min_inner, u_h, u_s, clipped, diverged,
                         (self.total_cost, self.total_violations, self.total_clipped))
        if d is not None:
            info["disturbance"] = d
        return info

    def _end_step(
        self,
        info: dict[str, Any],
        a: NDArray,
        inner_violations: int,
        diverged: bool,
        values: list[float] | None = None,
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        """The task's reward and keys, the trail (kept only for rendering), and the five values of
        ``step``; ``values``: the state as plain floats, if the caller has them."""
        state, n, t, task = self.state, self.n, self.t, self.task
        p, v = state[:n], state[n:]
        reward, task_info, fields = task.step_result(t, p, v, a, self.goal)
        info.update(task_info)
        if self.render_mode is not None:
            self._trail.append(p.copy())
            self._last_info = info
        self._last_authority = info["authority"]
        terminated = diverged or (self.terminate_on_violation and bool(inner_violations))
        if values is not None and type(fields) is list and len(fields) == self.task.obs_dim:
            obs = np.array(values + fields, dtype=np.float32)  # _obs's, one numpy call
        else:
            obs = self._obs(fields, values)
        return obs, reward, terminated, False, info

    def step(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        n = self.n
        if type(action) is np.ndarray and action.dtype.char in "fd" and action.shape == self._action_shape:
            vals = action.tolist()  # n small floats: Python checks beat numpy calls here
        else:
            a = np.asarray(action, dtype=np.float64)
            if a.shape != (n,):
                a = a.reshape(-1) if a.size == n else a
                if a.shape != (n,):
                    raise ValueError(f"action has shape {np.shape(action)} but should be ({n},)")
            vals = a.tolist()
        # a finite sum is all finite entries (a sum overflowing to inf only sends us to the full check)
        if not math.isfinite(sum(vals)) and not all(map(math.isfinite, vals)):
            raise ValueError(f"action has non-finite entries (nan or inf): {vals}")
        clipped = max(vals) > 1.0 or min(vals) < -1.0
        if clipped:
            vals = [min(max(x, -1.0), 1.0) for x in vals]  # np.clip's values (all finite here)
            self.total_clipped += 1
        a = np.array(vals)  # a float64 copy: never the caller's array
        scale = self.input_scale
        if scale == 1.0:
            u_h, uh_vals = a, vals
        else:
            uh_vals = [scale * x for x in vals]
            u_h = np.array(uh_vals)
        if self._kernel is not None:
            return self._step_compiled(a, u_h, uh_vals, clipped)
        law = self.input_law
        d = self._draw_disturbance()
        reference = self._reference_batch if law is not None and self.task.tracking else None
        run = python_law_periods(
            law, self.state[None, :], self.t, u_h[None, :], self.n_inner, self.control_dt, self._AdT, self._BdT,
            self._actuate, self.set.margin, lambda s: self._measure(s[0]), reference, None if d is None else d[None, :],
        )
        state, self.t, u_sum = run.state[0], run.t, run.u_sum[0]
        inner_violations, min_inner, all_uh = int(run.inner_violations[0]), float(run.min_inner[0]), bool(run.all_uh[0])
        if law is not None:
            self._law_state = run.law_state[0]  # the state at the law's last sample (for its estimate)
        self.state, diverged = self._hold_finite(state)
        u_s = (u_h.copy() if all_uh else u_sum / self.n_inner) if self.u_max is None else u_sum / self.n_inner
        info = self._step_info(
            inner_violations, float(self.set.margin(self.state[:n])), min_inner, u_h, u_s, clipped, diverged, d
        )
        if law is not None:
            li = law.step_info(self._measure(self.state))
            info["authority"] = int(li.pop("authority")[0])
            info["region"] = int(li.pop("region")[0])
            for k, val in li.items():
                info[k] = val[0].item() if isinstance(val, np.ndarray) else val
            if hasattr(law, "estimate"):  # output feedback: for evaluation only, never fed back
                est = law.estimate()[0]
                info["estimate"] = est
                info["estimation_error"] = self._law_state - est
        return self._end_step(info, a, inner_violations, diverged)

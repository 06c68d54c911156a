r"""The least-restrictive safety filter: Hamilton-Jacobi reachability (``"hj"``), the yardstick.

It lets the operator's input through unless the next state would leave the viability kernel
(:mod:`.hj_grid`), so it intervenes exactly when it must, up to the grid's error. Every inner
period ``h = control_dt``, with the exact ZOH map of the filter's model ``x+ = A_d x + B_d u``:

- ``u_h`` (clipped to ``|u|_inf <= u_max``) passes untouched when ``V(A_d x + B_d u_h) > m``,
  ``m`` the margin (``margin``, default one position cell of the grid: the size of the
  interpolation and discretisation error of ``V`` near its zero level, measured in
  ``tests/test_hj.py``);
- otherwise the filter applies the optimal safe input, the argmax of the Hamiltonian
  ``∇V · B u`` over ``|u|_inf <= u_max``. That argmax is a vertex of the box (bang-bang); the
  filter takes the vertex whose exact ZOH prediction has the largest ``V``,
  ``u* = argmax_{u in {-u_max, u_max}^n} V(A_d x + B_d u)``, the sampled-data form of the same
  rule (``V(x+) ≈ V(x) + h ∇V · (A x + B u)``, linear in ``u``), which needs no gradient of the
  interpolant.

Refusals (``ValueError``, with the numbers): ``n > 2`` (a ``2n``-dimensional grid: 4-D is the
most), no finite ``u_max`` (with unbounded inputs every interior state is viable: there is
nothing to compute), an empty kernel, a start outside the kernel (``V(x_0) < 0``).

Info: as the QP filters' (:class:`~safeshare_env.filters.cbf.QPFilter`): ``intervened``,
``authority`` (-1 the operator, 0 the filter), ``region`` (2 where the filter would override
the step's last ``u_h`` at the end state, else 0), ``total_interventions``,
``total_intervened_steps``, and ``total_controller_inner_steps`` and ``log`` as attributes.
``value`` (the attribute) is the :class:`~.hj_grid.KernelGrid`; its ``meta`` says how it was
computed (``compute_s``, ``cached``).
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._validation import check_positive
from ..sets import AdmissibleSet
from ..system import LinearMechanicalSystem
from .base import InterventionEvent, filter_keywords
from .cbf import QPFilter
from .hj_grid import KernelGrid, default_domain, solve_kernel

__all__ = ["HJFilter", "HJ_DEFAULTS", "hj_factory", "default_shape", "default_speed"]

#: defaults: nodes per axis (positions, then speeds), the backward horizon (s), the solver's preset
HJ_DEFAULTS: dict[str, Any] = {"shape_2d": (25, 25, 21, 21), "shape_1d": (101, 101), "horizon": 10.0,
                               "accuracy": "low", "tol": 1e-3}


def default_shape(n: int) -> tuple[int, ...]:
    """Nodes per axis of the default grid: ``(101, 101)`` for ``n = 1``, ``(25, 25, 21, 21)`` for ``n = 2``."""
    return tuple(HJ_DEFAULTS["shape_1d"] if n == 1 else HJ_DEFAULTS["shape_2d"])


def default_speed(system: LinearMechanicalSystem, domain: tuple[NDArray, NDArray], u_max: float) -> float:
    r"""The default speed bound ``w = sqrt(a L)``: the speed that braking at ``a = u_max / ||M||``
    absorbs over half the box's largest side ``L`` (``w^2 / (2a) = L / 2``), springs ignored."""
    L = float(np.max(np.asarray(domain[1]) - np.asarray(domain[0])))
    return float(np.sqrt(u_max / np.linalg.norm(system.M, 2) * L))


class HJFilter(QPFilter):
    r"""The least-restrictive filter on the HJ viability kernel (module docstring).

    Args:
        system: the filter's (nominal) model of the plant (1), ``n <= 2``.
        admissible_set: ``P_a``.
        control_dt: the inner period (s).
        num_envs: batch size ``N``.
        u_max: the input bound ``|u|_inf <= u_max`` (required, finite; through ``gym.make`` the
            env's ``u_max`` unless given).
        disturbance_bound: a force disturbance ``|d|_inf <= d`` the kernel is robust to (0: none).
        shape: grid nodes per axis, positions then speeds (default :func:`default_shape`).
        domain: the position box ``D`` ``(lo, hi)`` (default :func:`~.hj_grid.default_domain`
            of ``P_a`` and ``region``).
        region: the env's start region (what the default ``D`` is cut to where ``P_a`` is unbounded).
        speed: the speed bound ``w`` of the grid (default :func:`default_speed`).
        horizon: the longest backward horizon (s) of the solve.
        tol: the solve stops once a 0.5 s chunk changes the sign of at most this share of the nodes.
        accuracy: ``"low"`` or ``"medium"`` (hj_reachability's presets).
        margin: the pass-through margin ``m`` on ``V`` (a length; default one position cell,
            the largest position spacing of the grid).
        cache: read and write the on-disk cache (:func:`~.hj_grid.cache_dir`).

    Raises:
        ValueError: ``n > 2``, no finite ``u_max``, an empty kernel, a bad parameter.
        ImportError: hj_reachability or JAX missing and the grid not cached.
    """

    name = "hj"

    def __init__(
        self,
        system: LinearMechanicalSystem,
        admissible_set: AdmissibleSet,
        control_dt: float,
        num_envs: int = 1,
        *,
        u_max: float | None = None,
        disturbance_bound: float = 0.0,
        shape: tuple[int, ...] | None = None,
        domain: tuple[Any, Any] | None = None,
        region: tuple[Any, Any] | None = None,
        speed: float | None = None,
        horizon: float = HJ_DEFAULTS["horizon"],
        accuracy: str = HJ_DEFAULTS["accuracy"],
        tol: float = HJ_DEFAULTS["tol"],
        margin: float | None = None,
        cache: bool = True,
    ) -> None:
        if isinstance(system, LinearMechanicalSystem) and system.n > 2:
            raise ValueError(
                f"the 'hj' filter grids the state (p, p') of dimension 2n = {2 * system.n}; it solves n <= 2 "
                f"(a 4-D grid at most), got n = {system.n}")
        if u_max is None or not np.isfinite(u_max):
            raise ValueError(
                "the 'hj' filter needs a finite u_max (filter_kwargs={'u_max': ...} or the env's u_max): with "
                f"unbounded inputs every state inside P_a is viable and there is no kernel to compute; got u_max={u_max!r}")
        super().__init__(system, admissible_set, control_dt, num_envs, u_max=u_max)
        n = self.n
        self.disturbance_bound = check_positive(disturbance_bound, "disturbance_bound", strict=False)
        if domain is None:
            domain = default_domain(admissible_set, region)
        self.domain = tuple(np.asarray(d, dtype=np.float64).reshape(n) for d in domain)
        self.speed = default_speed(system, self.domain, self.u_max) if speed is None else check_positive(speed, "speed")
        self.shape = default_shape(n) if shape is None else tuple(shape)
        self.value: KernelGrid = solve_kernel(
            system, admissible_set, self.u_max, disturbance=self.disturbance_bound, shape=self.shape,
            domain=self.domain, speed=self.speed, horizon=check_positive(horizon, "horizon"), accuracy=accuracy,
            tol=check_positive(tol, "tol", strict=False), cache=bool(cache))
        cell = float(self.value.spacing[:n].max())
        self.margin = cell if margin is None else check_positive(margin, "margin", strict=False)
        top = float(self.value.values.max())
        if not top > self.margin:
            raise ValueError(
                f"the viability kernel is empty on the grid: max V = {top:.4g} <= margin {self.margin:.4g} with "
                f"u_max = {self.u_max:g}, disturbance_bound = {self.disturbance_bound:g}, grid {self.shape} over "
                f"positions {self.domain[0].tolist()}..{self.domain[1].tolist()} and speeds |p'| <= {self.speed:.3g}: "
                "no input within the bound keeps the state in P_a from any grid state (raise u_max)")
        self._vertices = self.u_max * np.array(list(itertools.product((-1.0, 1.0), repeat=n)))  # (2^n, n)
        self._AdT, self._BdT = np.ascontiguousarray(self._Ad.T), np.ascontiguousarray(self._Bd.T)
        self._VB = self._vertices @ self._BdT  # (2^n, 2n)

    # -- what the filter decides -------------------------------------------------------------
    def values(self, y: NDArray) -> NDArray:
        """``V`` at the states ``y`` ``(..., 2n)``."""
        return self.value(y)

    def optimal_input(self, y: NDArray) -> NDArray:
        r"""The optimal safe input at ``y`` ``(N, 2n)``: the vertex of ``|u|_inf <= u_max`` whose ZOH
        prediction has the largest ``V`` (the sampled-data argmax of the Hamiltonian)."""
        free = np.asarray(y, dtype=np.float64) @ self._AdT  # (N, 2n)
        vals = self.value(free[:, None, :] + self._VB[None])  # (N, 2^n)
        return self._vertices[np.argmax(vals, axis=1)]

    def _passes(self, y: NDArray, u_h: NDArray) -> tuple[NDArray, NDArray]:
        """``(u clipped to u_max, whether it passes: u_h within the bound and V(x+) > margin)``."""
        u_c = np.clip(u_h, -self.u_max, self.u_max)
        nxt = self.value(y @ self._AdT + u_c @ self._BdT)
        return u_c, (nxt > self.margin) & (u_c == u_h).all(-1)

    def classify(self, p: NDArray, v: NDArray, u_h: NDArray | None = None, kept: NDArray | None = None,
                 index: NDArray | None = None) -> NDArray:
        """Region code per row of ``p, v``: 2 where the filter would override ``u_h`` (default 0),
        0 elsewhere (``kept`` and ``index`` are accepted for the common signature)."""
        y = np.concatenate([np.asarray(p, dtype=np.float64), np.asarray(v, dtype=np.float64)], axis=-1)
        u = np.zeros(y.shape[:-1] + (self.n,)) if u_h is None else np.asarray(u_h, dtype=np.float64)
        return np.where(self._passes(y, u)[1], 0, 2)

    # -- episodes and the law ------------------------------------------------------------------
    def reset(self, y: NDArray, t: float = 0.0, index: NDArray | None = None,
              reference: tuple[NDArray, NDArray, NDArray] | None = None) -> None:
        """Start episodes; a start outside the kernel (``V(x_0) < 0``) raises ``ValueError``."""
        idx = self._all if index is None else np.asarray(index)
        y0 = np.asarray(y, dtype=np.float64).reshape(len(idx), -1)
        v0 = self.value(y0)
        bad = np.flatnonzero(v0 < 0.0)
        if len(bad):
            i = int(bad[0])
            raise ValueError(
                f"the start (p, p') = {np.round(y0[i], 4).tolist()} is outside the viability kernel: V = {v0[i]:.4g} < 0 "
                f"with u_max = {self.u_max:g} (grid {self.shape}): no input within the bound keeps p in P_a from there; "
                "start elsewhere or raise u_max")
        super().reset(y, t, index, reference)

    def __call__(self, t: float | NDArray, y: NDArray, u_h: NDArray,
                 reference: tuple[NDArray, NDArray, NDArray] | None = None) -> NDArray:
        y = np.asarray(y, dtype=np.float64)
        u_h = np.asarray(u_h, dtype=np.float64)
        self._last_u_h = u_h.copy()
        _, ok = self._passes(y, u_h)
        if ok.all():
            if self._filtering.any():
                self._bookkeep(t, np.zeros(self.num_envs, dtype=bool), u_h, y)
            return u_h
        u_s = u_h.copy()
        bad = ~ok
        u_s[bad] = self.optimal_input(y[bad])
        mod = (u_s != u_h).any(-1)
        self._step_intervened |= mod
        self.total_controller_inner_steps += mod
        self._bookkeep(t, mod, u_h, y)
        return u_s

    def _bookkeep(self, t: float | NDArray, mod: NDArray, u_h: NDArray, y: NDArray) -> None:
        """Transitions of this inner period, logged: ``engage`` names the row nearest the
        predicted next position under ``u_h``."""
        engage = mod & ~self._filtering
        release = ~mod & self._filtering
        for i in np.flatnonzero(engage):
            p_next = (y[i] @ self._AdT + np.clip(u_h[i], -self.u_max, self.u_max) @ self._BdT)[: self.n]
            row = int(np.argmax(p_next @ self.S.T + self.T))
            ti = float(t[i]) if np.ndim(t) else float(t)
            self.log[i].append(InterventionEvent(ti, "engage", 0, (row,)))
        for i in np.flatnonzero(release):
            ti = float(t[i]) if np.ndim(t) else float(t)
            self.log[i].append(InterventionEvent(ti, "release", -1, ()))
        self.total_interventions += engage
        self._filtering = mod
        self.authority = np.where(mod, 0, -1).astype(np.intp)


def hj_factory(env: Any, num_envs: int = 1, **kwargs: Any) -> HJFilter:
    """The registry's factory: the env's ``u_max`` (else the stick's full scale ``input_scale``: the
    largest force the operator can ask) and start region, unless ``kwargs`` give them."""
    from .._validation import check_keywords

    check_keywords(kwargs, filter_keywords(HJFilter), "the 'hj' filter")
    kwargs.setdefault("u_max", env.u_max if env.u_max is not None else float(env.input_scale))
    kwargs.setdefault("region", getattr(env, "start_region", None))
    return HJFilter(env.system, env.set, env.control_dt, num_envs, **kwargs)


hj_factory.keywords = filter_keywords(HJFilter)  # type: ignore[attr-defined]

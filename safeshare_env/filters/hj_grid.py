r"""The viability kernel of the plant (1) on a grid: a Hamilton-Jacobi solve, cached on disk.

The kernel
----------
With ``|u|_inf <= u_max`` (and a force disturbance ``|d|_inf <= d_max`` when one is declared),
the viability kernel of a set ``K`` of states is the largest set from which some input keeps the
state in ``K`` for ever, whatever the disturbance. With the target function ``l`` (``l >= 0`` on
``K``) the value

.. math::

    V(x, t) = \max_{u(\cdot)} \min_{d(\cdot)} \min_{s \in [0, t]} l(x(s)),
    \qquad \dot x = A x + B (u + d),

is the viscosity solution of the HJ variational inequality (a backward reachable tube of
``{l < 0}``)

.. math::

    \partial_t V = \min\Big(0,\ \max_{|u| \le u_{max}} \min_{|d| \le d_{max}}
    \nabla V \cdot (A x + B (u + d))\Big),\qquad V(x, 0) = l(x),

and the kernel (horizon ``t``) is ``{V(., t) >= 0}``. The Hamiltonian is linear in ``u``: its
argmax is bang-bang, ``u_i = u_max sign((B^T \nabla V)_i)``.

The set ``K`` and the grid
--------------------------
``K = {(p, p') : p in P_a, p in D, |p'_i| <= w}``: ``P_a`` (its rows and its obstacles, through
:meth:`AdmissibleSet.margin <safeshare_env.sets.AdmissibleSet.margin>`), a box ``D`` of
positions (a grid must be bounded; Box-v0's ``P_a`` is not, ``p1`` has no upper face) and a
speed bound ``w``. So the kernel computed is that of ``P_a ∩ D`` with speeds at most ``w``:
a subset of ``P_a``'s kernel, equal to it where keeping ``p`` in ``P_a`` never needs to leave
``D`` or to exceed ``w``. ``l`` is in length units:
``l = min(margin_{P_a}(p), margin_D(p), tau (w - |p'|_inf))`` with ``tau = 0.25`` s. The grid
extends one cell beyond ``D`` and ``w`` on each side, so that the boundary of ``K`` lies inside it.

The solver is ``hj_reachability`` (JAX): first-order upwind differences with global
Lax-Friedrichs dissipation and forward Euler in time at CFL 0.75 (its ``"low"`` accuracy;
``"medium"``: ENO2 and second-order TVD Runge-Kutta). It runs once per configuration; the value
is cached on disk (:func:`cache_dir`), keyed by a hash of everything it depends on.

References:
    I. M. Mitchell, A. M. Bayen, C. J. Tomlin, "A time-dependent Hamilton-Jacobi formulation of
    reachable sets for continuous dynamic games", IEEE TAC 2005; S. Bansal, M. Chen, S. Herbert,
    C. J. Tomlin, "Hamilton-Jacobi reachability: a brief overview and recent advances", CDC 2017;
    ``docs/math.md#hamilton-jacobi-reachability``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..sets import AdmissibleSet
from ..system import LinearMechanicalSystem
from .._paths import user_cache_dir

__all__ = ["KernelGrid", "cache_dir", "solve_kernel", "default_domain", "SPEED_TAU", "CACHE_ENV"]

#: the environment variable that overrides the cache directory
CACHE_ENV = "SAFESHARE_HJ_CACHE"
#: the time scale (s) that turns the speed bound into a length in the target function ``l``
SPEED_TAU = 0.25
#: the chunk (s) of the backward solve between two convergence checks
CHUNK = 0.5
#: bump when the stored format or the target function changes (old cache entries are then ignored)
_FORMAT = 1


def cache_dir() -> Path:
    """Where solved grids are kept: ``$SAFESHARE_HJ_CACHE``, else ``$XDG_CACHE_HOME/safeshare/hj``,
    else ``~/.cache/safeshare/hj`` (never inside the repository)."""
    return user_cache_dir("hj", CACHE_ENV)


def default_domain(admissible_set: AdmissibleSet, region: tuple[NDArray, NDArray] | None = None,
                   pad: float = 1.0) -> tuple[NDArray, NDArray]:
    """The position box ``D``: ``P_a``'s bounding box, cut to ``region`` (the env's start region)
    widened by ``pad`` where ``P_a`` is unbounded (Box-v0: ``p1 <= 3 + 1``)."""
    lo, hi = admissible_set.outer.bounding_box(limit=1e3)
    if region is not None:
        rlo, rhi = (np.asarray(r, dtype=np.float64) for r in region)
        lo, hi = np.maximum(lo, rlo - pad), np.minimum(hi, rhi + pad)
    if not np.all(np.isfinite(lo) & np.isfinite(hi)) or np.any(hi - lo > 1e2):
        raise ValueError(f"the position box ({lo}, {hi}) is unbounded or too large for a grid: give domain=(lo, hi)")
    return lo, hi


@dataclass
class KernelGrid:
    r"""A solved value function on a regular grid, with multilinear interpolation (numpy only).

    Attributes:
        values: ``(N_1, ..., N_{2n})`` value ``V`` at the grid nodes (``>= 0``: in the kernel).
        lo, hi: the grid's corners ``(2n,)``; ``spacing``: ``(hi - lo) / (N - 1)``.
        meta: how it was computed (``compute_s``, ``horizon``, ``sign_changes`` per chunk, the
            configuration, ``cached``: read from disk).
    """

    values: NDArray
    lo: NDArray
    hi: NDArray
    meta: dict[str, Any]

    def __post_init__(self) -> None:
        self.values = np.ascontiguousarray(self.values, dtype=np.float64)
        self.lo, self.hi = np.asarray(self.lo, dtype=np.float64), np.asarray(self.hi, dtype=np.float64)
        self.shape = np.array(self.values.shape)
        self.spacing = (self.hi - self.lo) / (self.shape - 1)
        self._flat = self.values.ravel()
        self._strides = np.array([int(np.prod(self.shape[k + 1:])) for k in range(len(self.shape))])
        d = len(self.shape)
        self._corners = np.array(list(itertools.product((0, 1), repeat=d)))  # (2^d, d)
        self._offsets = self._corners @ self._strides

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def __call__(self, x: NDArray) -> NDArray:
        r"""``V`` at the states ``x`` ``(..., d)`` by multilinear interpolation; outside the grid,
        ``min(V at the nearest edge, -distance to the grid)`` (the grid's edge is outside ``K``)."""
        x = np.asarray(x, dtype=np.float64)
        f = (x - self.lo) / self.spacing
        i0 = np.clip(np.floor(f), 0, self.shape - 2).astype(np.intp)
        w = np.clip(f - i0, 0.0, 1.0)
        base = i0 @ self._strides
        wc = np.where(self._corners, w[..., None, :], 1.0 - w[..., None, :]).prod(-1)  # (..., 2^d)
        out = (self._flat[base[..., None] + self._offsets] * wc).sum(-1)
        below, above = np.maximum(self.lo - x, 0.0), np.maximum(x - self.hi, 0.0)
        outside = (below + above).max(-1)
        return np.where(outside > 0.0, np.minimum(out, -outside), out)

    def kernel_share(self) -> float:
        """The share of grid nodes in the kernel (``V >= 0``)."""
        return float((self.values >= 0.0).mean())


def _config(system: LinearMechanicalSystem, admissible_set: AdmissibleSet, u_max: float, disturbance: float,
            shape: tuple[int, ...], domain: tuple[NDArray, NDArray], speed: float, horizon: float,
            accuracy: str, tol: float) -> dict[str, Any]:
    r = admissible_set.outer
    return {
        "format": _FORMAT, "M": system.M.tolist(), "K": system.K.tolist(), "G": system.G.tolist(),
        "S": r.S.tolist(), "T": r.T.tolist(),
        "obstacles": [[ob.S.tolist(), ob.T.tolist()] for ob in admissible_set.obstacles],
        "u_max": float(u_max), "disturbance": float(disturbance), "shape": list(shape),
        "domain": [np.asarray(domain[0]).tolist(), np.asarray(domain[1]).tolist()], "speed": float(speed),
        "horizon": float(horizon), "accuracy": accuracy, "tau": SPEED_TAU, "tol": float(tol),
    }


def config_key(config: dict[str, Any]) -> str:
    """The cache key of a configuration: sha256 of its canonical JSON (floats as written by repr)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:24]


def target(admissible_set: AdmissibleSet, domain: tuple[NDArray, NDArray], speed: float, x: NDArray) -> NDArray:
    """The target function ``l`` at states ``x`` ``(..., 2n)`` (module docstring): ``>= 0`` on ``K``."""
    n = admissible_set.n
    p, v = x[..., :n], x[..., n:]
    dlo, dhi = domain
    box = np.minimum((p - dlo).min(-1), (dhi - p).min(-1))
    return np.minimum(np.minimum(admissible_set.margin(p), box), SPEED_TAU * (speed - np.abs(v).max(-1)))


def _grid_corners(n: int, domain: tuple[NDArray, NDArray], speed: float, shape: tuple[int, ...]) -> tuple[NDArray, NDArray]:
    """Grid corners: ``D`` and ``[-w, w]`` widened by one cell (the cell of an ``N - 2`` grid)."""
    core_lo = np.concatenate([domain[0], np.full(n, -speed)])
    core_hi = np.concatenate([domain[1], np.full(n, speed)])
    cell = (core_hi - core_lo) / (np.array(shape) - 3)
    return core_lo - cell, core_hi + cell


def _solve(system: LinearMechanicalSystem, admissible_set: AdmissibleSet, config: dict[str, Any]) -> KernelGrid:
    """The backward solve itself (imports JAX and hj_reachability)."""
    try:
        import jax.numpy as jnp
        import hj_reachability as hj
    except ImportError as exc:  # pragma: no cover (the tests skip without the extra)
        raise ImportError(
            "the 'hj' filter needs hj_reachability and JAX: pip install -e \".[hj]\"") from exc
    n = system.n
    domain = (np.array(config["domain"][0]), np.array(config["domain"][1]))
    shape = tuple(config["shape"])
    lo, hi = _grid_corners(n, domain, config["speed"], shape)
    A, B = jnp.asarray(system.A), jnp.asarray(system.B)
    u_max, d_max = config["u_max"], config["disturbance"]

    class _Plant(hj.ControlAndDisturbanceAffineDynamics):
        def __init__(self) -> None:
            super().__init__("max", "min", hj.sets.Box(-u_max * jnp.ones(n), u_max * jnp.ones(n)),
                             hj.sets.Box(-d_max * jnp.ones(n), d_max * jnp.ones(n)))

        def open_loop_dynamics(self, state, time):  # noqa: ANN001, ANN202
            return A @ state

        def control_jacobian(self, state, time):  # noqa: ANN001, ANN202
            return B

        def disturbance_jacobian(self, state, time):  # noqa: ANN001, ANN202
            return B

    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(hj.sets.Box(jnp.asarray(lo), jnp.asarray(hi)), shape)
    l0 = target(admissible_set, domain, config["speed"], np.asarray(grid.states, dtype=np.float64))
    settings = hj.SolverSettings.with_accuracy(
        config["accuracy"], hamiltonian_postprocessor=hj.solver.backwards_reachable_tube)
    plant = _Plant()
    values, t, changes = jnp.asarray(l0), 0.0, []
    start = time.perf_counter()
    while t < config["horizon"] - 1e-12:
        dt = min(CHUNK, config["horizon"] - t)
        new = hj.step(settings, plant, grid, -t, values, -(t + dt), progress_bar=False)
        changes.append(float(jnp.mean((new >= 0) != (values >= 0))))
        values, t = new, t + dt
        if changes[-1] <= config["tol"]:  # the kernel's nodes no longer change sign: converged
            break
    out = np.asarray(values, dtype=np.float32).astype(np.float64)  # as stored: a cached grid equals a fresh one
    meta = {"compute_s": time.perf_counter() - start, "sign_changes": changes, "horizon_reached": t, "points": int(out.size),
            "jax_version": __import__("jax").__version__, "hj_version": getattr(hj, "__version__", "?")}
    return KernelGrid(out, lo, hi, meta)


def solve_kernel(
    system: LinearMechanicalSystem,
    admissible_set: AdmissibleSet,
    u_max: float,
    *,
    disturbance: float = 0.0,
    shape: tuple[int, ...],
    domain: tuple[NDArray, NDArray],
    speed: float,
    horizon: float = 10.0,
    accuracy: str = "low",
    tol: float = 1e-3,
    cache: bool = True,
) -> KernelGrid:
    r"""The value function of the kernel of ``K`` (module docstring), from the cache or solved.

    Args:
        system, admissible_set: the plant (1) and ``P_a``.
        u_max: ``|u|_inf <= u_max``, ``> 0``.
        disturbance: ``|d|_inf <= disturbance`` on the force (``>= 0``).
        shape: nodes per axis ``(2n,)``, each ``>= 5`` (positions first, then speeds).
        domain: the position box ``D`` ``(lo, hi)``.
        speed: the speed bound ``w > 0``.
        horizon: how far back (s) the solve runs at most (the kernel of ``[0, horizon]``).
        tol: the solve stops earlier, after the first chunk of ``CHUNK`` = 0.5 s in which at most
            this share of the nodes changed sign (the kernel converged on the grid).
        accuracy: ``"low"`` or ``"medium"`` (hj_reachability's presets).
        cache: read and write :func:`cache_dir`.

    Raises:
        ValueError: a bad shape, bound, horizon or accuracy.
    """
    n = system.n
    shape = tuple(int(s) for s in shape)
    if len(shape) != 2 * n or min(shape) < 5:
        raise ValueError(f"shape must have 2n = {2 * n} entries, each >= 5; got {shape}")
    if not (np.isfinite(u_max) and u_max > 0):
        raise ValueError(f"u_max must be finite and > 0, got {u_max!r}")
    if not (np.isfinite(disturbance) and disturbance >= 0):
        raise ValueError(f"disturbance must be finite and >= 0, got {disturbance!r}")
    if not (np.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be finite and > 0, got {speed!r}")
    if not (np.isfinite(horizon) and horizon > 0):
        raise ValueError(f"horizon must be finite and > 0, got {horizon!r}")
    if accuracy not in ("low", "medium"):
        raise ValueError(f"accuracy must be 'low' or 'medium', got {accuracy!r}")
    dlo, dhi = (np.asarray(d, dtype=np.float64).reshape(n) for d in domain)
    if not np.all(dhi > dlo):
        raise ValueError(f"domain must be (lo, hi) with lo < hi, got {domain!r}")
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol must be finite and >= 0, got {tol!r}")
    config = _config(system, admissible_set, u_max, disturbance, shape, (dlo, dhi), speed, horizon, accuracy, tol)
    key = config_key(config)
    path = cache_dir() / f"kernel-{key}.npz"
    if cache and path.is_file():
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            meta["cached"] = True
            return KernelGrid(z["values"], z["lo"], z["hi"], meta)
    grid = _solve(system, admissible_set, config)
    grid.meta.update(config=config, key=key, cached=False)
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
        os.close(fd)
        np.savez_compressed(tmp, values=grid.values.astype(np.float32), lo=grid.lo, hi=grid.hi,
                            meta=np.array(json.dumps(grid.meta)))
        os.replace(tmp, path)  # atomic: a parallel solve of the same key writes the same grid
    return grid

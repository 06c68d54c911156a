r"""Output-feedback shared control (Sections III-B and IV-B): the law on a Luenberger estimate.

The filter measures only ``y = p`` and its own ``u_s``; it never reads the velocity. A
:class:`~safeshare_env.filters.observer.LuenbergerObserver` (10) estimates ``(p̂, v̂)`` with the
error bound ``|e_i(t)| <= E(t) = alpha exp(-beta t) ||e(0)||_inf``. Every row is tightened by the
bound, with the row 1-norms ``c = |S| 1`` (the paper's ``|S a|`` vanishes for rows like
``[1, -1]``; MATH.md):

.. math::

    \hat x = S \hat p + T + E c, \qquad \dot{\hat x} = S (\hat v + L_1 e_p) - \beta E c,

where ``e_p = y - p̂`` is known. ``x̂ < 0`` implies ``S p + T < 0`` for the true ``p``. The
regions (5), the switching (14) and the backstepping (12) run on ``x̂`` with the velocity
``p̂' = v̂ + L_1 e_p`` and the offsets of (11); the input is
``u = M (p̂''_cmd - L_2 e_p) + K v̂ + G p̂`` so that ``v̂' = p̂''_cmd``. The derivative of
``L_1 e_p`` holds the unknown ``e_v``; it is dropped: it decays like ``E`` and ``-eta |w|^2``
dominates it (MATH.md).

Theorem 1 assumes ``S p̂(0) + T + E(0) c <= 0``: :meth:`OutputFeedbackLaw.reset` refuses a start
that breaks it, with the numbers.

References:
    Jiang and Astolfi, eq. (10)-(12), (15), Theorem 1.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import check_positive
from ..sets import AdmissibleSet
from ..system import LinearMechanicalSystem
from .barrier import row_regions
from .base import common_step_info
from .observer import LuenbergerObserver
from .shared_control import SharedControlLaw

__all__ = ["OutputFeedbackLaw"]


class OutputFeedbackLaw(SharedControlLaw):
    """The shared-control law (15) on the observer's estimate, tightened by ``E(t)``.

    Args:
        system, admissible_set, control_dt, num_envs: as :class:`SharedControlLaw`.
        observer_poles: ``2n`` poles of the error dynamics (default ``linspace(-4, -5.5, 2n)``).
        initial_error_bound: the declared ``||e(0)||_inf``. The observer starts at ``p̂ = y(0)``,
            ``v̂ = 0``, so this bounds the initial speed; default 0.05 (the envs start at rest).
        **kwargs: the law's parameters (``b1, b2, eta, gamma, eps, ...``).

    Raises:
        ValueError: bad poles or bound; at reset, a start outside the tightened set.
    """

    name = "output"
    measurement = "output"

    def __init__(
        self,
        system: LinearMechanicalSystem,
        admissible_set: AdmissibleSet,
        control_dt: float,
        num_envs: int = 1,
        *,
        observer_poles: ArrayLike | None = None,
        initial_error_bound: float = 0.05,
        **kwargs: Any,
    ) -> None:
        super().__init__(system, admissible_set, control_dt, num_envs, **kwargs)
        self.initial_error_bound = check_positive(initial_error_bound, "initial_error_bound", strict=False)
        self.observer = LuenbergerObserver(
            system, self.control_dt, self.num_envs, poles=observer_poles, e0_bound=self.initial_error_bound
        )
        self.c = np.abs(self.S).sum(axis=1)  # row 1-norms (R,)
        N = self.num_envs
        self._u_prev = np.zeros((N, self.n))
        self._fresh = np.ones(N, dtype=bool)
        self._E = np.zeros(N)
        self._e_p = np.zeros((N, self.n))
        self._xh = np.zeros((N, len(self.S)))
        self._xhd = np.zeros((N, len(self.S)))

    # -- episodes -----------------------------------------------------------------------------
    def reset(
        self,
        y: NDArray,
        t: float = 0.0,
        index: NDArray | None = None,
        reference: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> None:
        """Start at ``p̂ = y(0)``, ``v̂ = 0`` -- or ``v̂ = p_d'(0)`` in the tracking case, where the
        filter shares the reference with the operator (Section III-A) -- and check Theorem 1's
        assumption on the tightened rows."""
        idx = np.arange(self.num_envs) if index is None else np.asarray(index)
        y = np.asarray(y, dtype=np.float64).reshape(len(idx), self.n)
        v0 = np.zeros_like(y) if reference is None else np.asarray(reference[1], dtype=np.float64)[idx]
        self.observer.reset(y, idx, v_hat=v0)
        super().reset(np.hstack([y, v0]), t, idx)
        self._fresh[idx] = True
        self._u_prev[idx] = 0.0
        E0 = self.observer.E()[idx]
        xh = y @ self.S.T + self.T + E0[:, None] * self.c
        bad = (xh > 0.0) & self.active[idx]
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise ValueError(
                "the start breaks Theorem 1's assumption S p̂(0) + T + E(0) |S| 1 <= 0: at row "
                f"{int(j)}, s p + t = {float(xh[k, j] - E0[k] * self.c[j]):.4g} and the tightening "
                f"E(0) c = {float(E0[k]):.4g} * {float(self.c[j]):.4g} = {float(E0[k] * self.c[j]):.4g} "
                f"(alpha = {self.observer.alpha:.4g}, initial_error_bound = {self.initial_error_bound:.4g}); "
                "start farther inside or declare a smaller initial_error_bound"
            )

    def estimate(self) -> NDArray:
        """``(p̂, v̂)`` per env, shape ``(N, 2n)`` (for ``info``; the law's own estimate)."""
        return self.observer.x_hat.copy()

    def step_info(self, y_end: NDArray) -> dict[str, Any]:
        danger, safe = row_regions(self._xh, self._xhd, self.b1, self.b2, self._lookahead)
        danger &= self.active
        safe |= ~self.active
        region = np.where(danger.any(-1), 2, np.where(safe.all(-1), 0, 1))
        return {**common_step_info(self, region), "error_bound": self._E.copy()}

    # -- the law ------------------------------------------------------------------------------
    def __call__(
        self,
        t: float,
        y: NDArray,
        u_h: NDArray,
        reference: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> NDArray:
        y = np.asarray(y, dtype=np.float64)
        ob = self.observer
        if not self._fresh.all():  # the new sample y_{k+1} closes the previous period
            keep = self._fresh
            saved_x, saved_y, saved_t = ob.x_hat[keep].copy(), ob._y_prev[keep].copy(), ob.t[keep].copy()
            ob.update(y, self._u_prev)
            ob.x_hat[keep], ob._y_prev[keep], ob.t[keep] = saved_x, saved_y, saved_t
        self._fresh[:] = False
        p_hat, v_hat = ob.p_hat.copy(), ob.v_hat.copy()
        E = ob.E()
        e_p = y - p_hat
        v_c = v_hat + e_p @ ob.L1.T  # p̂' = v̂ + L1 e_p
        Ec = E[:, None] * self.c
        xh = p_hat @ self.S.T + self.T + Ec
        xhd = v_c @ self.S.T - ob.beta * Ec
        self._E, self._e_p, self._xh, self._xhd = E, e_p, xh, xhd
        self._Ec = Ec
        u_s = self._law(t, p_hat, v_c, u_h, reference, xh, xhd)
        self._u_prev = np.array(u_s, dtype=np.float64, copy=True)
        return u_s

    def _row_rate_offset(self, idx: NDArray) -> tuple[NDArray, NDArray]:
        beta = self.observer.beta
        Ec = self._Ec[idx]
        return -beta * Ec, beta * beta * Ec

    def _row_tightening(self, idx: NDArray) -> NDArray:
        return self._Ec[idx]

    def _to_input(self, idx: NDArray, p: NDArray, v: NDArray, a: NDArray) -> NDArray:
        """``u = M (a - L2 e_p) + K v̂ + G p̂`` so that ``v̂' = a``."""
        ob = self.observer
        v_hat = ob.v_hat[idx]
        return self.system.input_for(p, v_hat, a - self._e_p[idx] @ ob.L2.T)

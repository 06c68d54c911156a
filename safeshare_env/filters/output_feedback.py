r"""Output-feedback shared control (Sections III-B and IV-B): the law on a Luenberger estimate.

The filter measures only ``y = p`` and its own ``u_s``; it never reads the velocity. A
:class:`~safeshare_env.filters.observer.LuenbergerObserver` (10) estimates ``(p̂, v̂)`` with the
error bound ``|e_i(t)| <= E(t) = alpha exp(-beta t) ||e(0)||_inf``. Every row is tightened by the
bound, with the row 1-norms ``c = |S| 1`` (the paper's ``|S a|`` vanishes for rows like
``[1, -1]``; ``docs/math.md#output-feedback-law-11-12-15``):

.. math::

    \hat x = S \hat p + T + E c, \qquad \dot{\hat x} = S (\hat v + L_1 e_p) - \beta E c,

where ``e_p = y - p̂`` is known. ``x̂ < 0`` implies ``S p + T < 0`` for the true ``p``. The
regions (5), the switching (14) and the backstepping (12) run on ``x̂`` with the velocity
``p̂' = v̂ + L_1 e_p`` and the offsets of (11); the input is
``u = M (p̂''_cmd - L_2 e_p) + K v̂ + G p̂`` so that ``v̂' = p̂''_cmd``. The derivative of
``L_1 e_p`` holds the unknown ``e_v``; it is dropped: it decays like ``E`` and ``-eta |w|^2``
dominates it (``docs/math.md#output-feedback-law-11-12-15``).

Theorem 1 assumes ``S p̂(0) + T + E(0) c <= 0``: :meth:`OutputFeedbackLaw.reset` refuses a start
that breaks it, with the numbers.

Sampled-data certificate (:mod:`.certificate`, *Output feedback*): the braking certificate is kept
on the *true* state with a budget ``κ_j E`` for the error the estimate hides; an input passes a
row by the absolute test (the estimate's prediction widened by ``a_j E_k + κ_j E_{k+1}``) or the
relative one (it moves the row no more than the brake, up to ``κ_j (E_k - E_{k+1}) - g_j E_k``).
The reset check adds the budget: ``S p̂ + T + κ E(0) <= -delta`` (``p̂(0) = y(0)`` exactly) and
``S π̂ + T + |S D|_1 e0 + κ E(0) <= -delta`` for the stopping point, on top of Theorem 1's
``S p̂(0) + T + E(0) c <= 0``.

Declared bound: ``E(t)`` holds only if ``||e(0)||_inf <= initial_error_bound``. The a-priori
innovation ``ν = y_{k+1} - C (A_d x̂_k + B_d u_k) = C A_d e_k`` is known to the filter and obeys
``||ν||_inf <= ||C A_d||_inf E_k`` whenever the declaration holds. When it does not, the filter
says so (``info["error_bound_fallback"]``, ``total_bound_fallbacks``) and falls back to a
conservative bound: the env's bound is raised to twice the smallest initial error the innovation
proves (and at least twice the old bound). The raised bound -- the declared one plus the position
error the inferred start error gives, ``|(Phi^k)_pv| (e0 - e0_decl)``, not ``alpha e^{-beta t}`` times it
(``docs/math.md#declared-bound-and-innovation``) -- tightens the regions (5) and the
controller (12) -- the law engages earlier and pushes harder -- and is what ``info["error_bound"]``
reports; the certificate keeps the declared one: with a bound that large no input passes its
absolute test, and its relative test would pin the input to a brake computed from the very
estimate that is known to be wrong (measured: 97 to 193 violating inner steps at 40 to 100 times
the declared error, against 0 this way). Beyond the declaration nothing is guaranteed. Since
``p̂(0) = y(0)``, the innovation ``k`` periods after a reset is ``C A_d Φ^k (0, e_v(0))``: its
gain per ``k`` gives the tight test (the ``α`` bound is loose by ``α`` at the start).

Declared uncertainty (``disturbance_bound``, ``noise_bound``, ``model_error`` with ``u_max``): the
robust tube of :mod:`.tube` runs on the estimate, with the observer's error bound per component of
``(p, p')`` as its noise; a model error's equivalent force drives that bound too, and the tube
iterates the force, the bound and its certified set's speeds to a fixed point
(``docs/math.md#output-feedback-under-model-error``).

References:
    Jiang and Astolfi, eq. (10)-(12), (15), Theorem 1.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from .._validation import check_positive
from ..sets import AdmissibleSet
from ..system import LinearMechanicalSystem
from .barrier import row_regions
from .base import common_step_info
from ..law.compiled import Column
from ..law.layout import layout
from .observer import LuenbergerObserver
from .shared_control import SharedControlLaw
from .uncertainty import estimation_error_bound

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

    total_bound_fallbacks = Column("_ZI", scalar=True)
    _step_fallback = Column("_ZB", scalar=True)
    _fresh = Column("_ZB", scalar=True)
    _u_prev = Column("_ZF")
    _E = Column("_ZF", scalar=True)
    _e_p = Column("_ZF")
    _xh = Column("_ZF")
    _xhd = Column("_ZF")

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
        self.initial_error_bound = check_positive(initial_error_bound, "initial_error_bound", strict=False)
        self._observer_poles = observer_poles
        super().__init__(system, admissible_set, control_dt, num_envs, **kwargs)
        if getattr(self, "observer", None) is None:  # (a declared tube builds it first: _tube_noise)
            self._build_observer()
        self.c = np.abs(self.S).sum(axis=1)  # row 1-norms (R,)
        self._setup_certificate_bounds()
        self._fresh = True

    def _setup_certificate_bounds(self) -> None:
        """Per-row constants of the output certificate (:mod:`.certificate`): ``c`` (estimate to
        true), ``a`` (the next sample), ``g`` (drift under the brake), ``κ`` (the budget)."""
        n, cert, Ad = self.n, self.cert, self._Ad
        P = np.hstack([np.eye(n), np.zeros((n, n))])
        Pi = np.hstack([np.eye(n), cert.D])
        S = self.S
        norm1 = lambda A: np.abs(A).sum(axis=-1)  # noqa: E731
        self._c_p, self._c_pi = norm1(S @ P), norm1(S @ Pi)
        self._a_p, self._a_pi = norm1(S @ P @ Ad), norm1(S @ Pi @ Ad)
        B_lam = (1.0 - cert.lam) * cert.D
        self._g_p = norm1(S @ (P @ Ad - np.hstack([np.eye(n), B_lam])))
        self._g_pi = norm1(S @ Pi @ (Ad - np.eye(2 * n)))
        q = float(np.exp(-self.observer.beta * self.control_dt))
        self.kappa = 1.01 * np.maximum(self._g_p, self._g_pi) / (1.0 - q)
        self._c_sd = norm1(S @ cert.D)
        self._CAd_norm = float(norm1(Ad[:n]).max())
        # the innovation of a start error (0, e_v0): nu_k = C A_d Phi^k [0; I] e_v0, k updates after
        # the reset; its inf-norm gain per k, until the alpha bound is as tight (at most 10 s)
        Phi = self.observer.Phi
        X = np.vstack([np.zeros((n, n)), np.eye(n)])
        gains, pos = [], []
        for _ in range(int(10.0 / self.control_dt)):
            gains.append(float(norm1(Ad[:n] @ X).max()))
            pos.append(float(norm1(X[:n]).max()))
            X = Phi @ X
        # the same start error's position error, |e_p,k| <= |(Phi^k)_pv|_inf e_v0: the tightening of
        # a raised bound (docs/math.md#declared-bound-and-innovation; 0 at k = 0, e_p(0) = 0)
        self._e_pos = np.array(pos)
        # (floored: a fast observer's gain underflows to 0, and the fallback divides by it)
        self._nu_gain = np.maximum(np.array(gains), 1e-300)
        lo, hi = self.set.outer.bounding_box()
        self._e0_cap = max(float(np.max(hi - lo)), self.initial_error_bound)
        self._setup_input_budget(q)

    def _setup_input_budget(self, q: float) -> None:
        r"""The bounded-input rows on the estimate (``docs/math.md#bounded-inputs-under-output-feedback``).

        The brake is computed from ``x̂``, whose next value is the prediction plus the
        observer's correction ``(A_d - Φ) e_k``. With ``N`` the solution of the Sylvester equation
        ``A_b N - N Φ = A_d - Φ`` (``A_b = A_d + B_d F``, the brake's closed loop), the corrected
        estimate ``z = x̂ + N e`` moves under the brake exactly as a state does, ``z+ = A_b z``, so
        its rows ``W z`` keep the bounded-input induction; from it, ``|F x̂_k| <= |F z_k| +
        |F N e_k|``. Since ``p̂(0) = y(0)`` the error is ``e_k = Φ^k [0; I] e_v(0)`` with
        ``|e_v(0)|_inf <= e_0`` (the declared bound), so each row's gain is bounded by ``g_r q^k``
        (``q = e^{-β h}``; past 10 s by the observer's ``α e^{-β t}``):

        - ``w_budget``: ``b_i >= |F_i N Φ^k [0; I]|_1 q^-k`` (the brake's input error), shared
          by the brake's row ``i`` and its hold's (their convex combination is the next brake);
        - ``w_jump``: ``|W_r A_b N Φ^k [0; I]|_1 q^-k``, what the next ``W z`` can differ from
          the estimate's prediction.

        The kernel then tests a prediction with ``u_max - e_0 (b_r q^{k+1} + j_r q^k)``
        (:func:`~safeshare_env.law.observer.observe_period`) and the start adds
        ``(b_r + |W_r N [0; I]|_1) e_0`` (``wstart``). Nothing to do unbounded or with a tube (its
        own rows cover the estimate's error)."""
        cert, n = self.cert, self.n
        self._w_budget = self._w_jump = np.zeros(3 * n)
        if not np.isfinite(cert.u_max) or self.tube is not None:
            return
        Ad, Phi = self._Ad, self.observer.Phi
        Ab = Ad + self._Bd @ cert.F
        N = scipy.linalg.solve_sylvester(Ab, -Phi, Ad - Phi)
        resid = float(np.abs(Ab @ N - N @ Phi - (Ad - Phi)).max())
        if not np.isfinite(N).all() or resid > 1e-8 * max(1.0, float(np.abs(N).max())):
            raise ValueError(
                "output feedback with u_max needs the observer's error dynamics apart from the brake's: "
                f"the Sylvester equation A_b N - N Phi = A_d - Phi has no accurate solution (residual {resid:.3g}; "
                f"eigenvalues of Phi {np.round(np.linalg.eigvals(Phi), 6).tolist()}, of the brake "
                f"{np.round(np.linalg.eigvals(Ab), 6).tolist()}); choose observer_poles away from -brake_rate "
                f"= {-self.brake_rate:g} and from 0"
            )
        norm1 = lambda A: np.abs(A).sum(axis=-1)  # noqa: E731
        X = np.vstack([np.zeros((n, n)), np.eye(n)])
        FN, WAN = cert.F @ N, cert.Wr @ Ab @ N
        budget, jump = norm1(FN @ X), norm1(WAN @ X)
        scale = 1.0
        for _ in range(int(10.0 / self.control_dt)):
            if scale > 1e150:  # a fast observer (q^-k overflows before 10 s): the tail below takes over here
                break
            X = Phi @ X
            scale /= q
            budget = np.maximum(budget, norm1(FN @ X) * scale)
            jump = np.maximum(jump, norm1(WAN @ X) * scale)
        # the tail: |Φ^j e|_inf <= α e^{-β (j - k) h} |Φ^k e|_inf beyond the last k
        tail = self.observer.alpha * float(np.abs(X).sum(axis=-1).max()) * scale
        budget = np.maximum(budget, norm1(FN) * tail)
        jump = np.maximum(jump, norm1(WAN) * tail)
        self._w_budget, self._w_jump = np.tile(budget, 3), jump
        e0 = self.initial_error_bound
        start = (self._w_budget + norm1(cert.Wr @ N @ np.vstack([np.zeros((n, n)), np.eye(n)]))) * e0
        cert.set_input_rows(cert.Wr, cert.w0, cert.wtight, cert.wstart + start, cert.wdev)

    def _build_observer(self) -> None:
        self.observer = LuenbergerObserver(
            self.system, self.control_dt, self.num_envs, poles=self._observer_poles, e0_bound=self.initial_error_bound
        )

    def _tube_noise(self) -> tuple[Callable[[float], NDArray], str]:
        """The robust tube's bound on ``|x - x̂|`` per component of ``(p, p')`` as a function of the
        model error's equivalent force ``wv``: the observer's error under the declared disturbance,
        sensor noise and that force, from the declared initial error
        (:func:`~safeshare_env.filters.uncertainty.estimation_error_bound`): the tube then treats the
        estimate as a measurement with that error, and iterates ``wv`` to its fixed point with
        this bound inside (docs/math.md#output-feedback-under-model-error)."""
        self._build_observer()
        args = (self.observer, self.initial_error_bound, self.noise_bound, self.disturbance_bound)
        bound = lambda wv: estimation_error_bound(*args, model_force=wv, per_component=True)  # noqa: E731
        base = bound(0.0)
        # per component (p, then p'): the force's share per unit of force (for the messages)
        unit = bound(1.0) - base if self.model_error > 0.0 else np.zeros_like(base)
        noise = (estimation_error_bound(self.observer, 0.0, self.noise_bound, 0.0, per_component=True)
                 if self.noise_bound > 0.0 else np.zeros_like(base))
        self._error_budget = (base, unit, noise)
        return (lambda wv: bound(wv) if wv > 0.0 else base), "the observer's error bound E"

    def _tube_refusal_context(self) -> str:
        """Where the observer's error bound of a refused tube comes from (its terms, the poles)."""
        n = self.system.n
        zero = np.zeros(2 * n)
        base, unit, noise = getattr(self, "_error_budget", (zero, zero, zero))
        poles = np.round(np.linalg.eigvals(self.observer.A_e).real, 3)
        force = (f" plus up to {float(unit[:n].max()):.4g} on p and {float(unit[n:].max()):.4g} on p' per unit of "
                 "the model error's equivalent force") if unit.any() else ""
        # the sensor noise's share: the observer differentiates y, so faster poles grow it
        hint = "faster poles or a smaller initial_error_bound shrink it"
        if noise.any():
            share = float(noise[n:].max())
            e0_hint = "; a smaller initial_error_bound shrinks it" if self.initial_error_bound > 0.0 else ""
            hint = (f"of it, {share:.4g} on p' is the sensor noise's ({share / self.noise_bound:.4g} per unit of "
                    "noise_bound): the observer differentiates y, so faster poles grow that share and shrink the "
                    f"others{e0_hint}")
        return (
            f" [output feedback: E = {float(base[:n].max()):.4g} on p and {float(base[n:].max()):.4g} on p' from "
            f"initial_error_bound = {self.initial_error_bound:g}, "
            f"noise_bound = {self.noise_bound:g} and disturbance_bound = {self.disturbance_bound:g}{force}, "
            f"with observer poles {sorted(set(poles.tolist()))} ({hint})]"
        )

    def _start_tightening(self, idx: NDArray) -> tuple[NDArray, NDArray]:
        """At a reset ``p̂ = y`` exactly and ``||v - v̂||_inf <= initial_error_bound``: the true
        rows differ from the estimate's by at most ``|s D|_1 e0`` (stopping point), 0 (position);
        the budget ``κ E(0)`` comes on top (with a declared tube: the tube's widening)."""
        if self.tube is not None:
            return self.tube.start_tp, self.tube.start_tpi
        E0 = self.observer.E()[idx][:, None]
        e0 = self.observer.e0_bound[idx][:, None]
        return self.kappa * E0, (self._c_sd * e0 + self.kappa * E0)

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
        assumption on the tightened rows, with the certificate's budget (the start must be
        certified for every true state the declared bound allows).

        Raises:
            ValueError: a start outside that set, with the numbers.
        """
        idx = np.arange(self.num_envs) if index is None else np.asarray(index)
        y = np.asarray(y, dtype=np.float64).reshape(len(idx), self.n)
        v0 = np.zeros_like(y) if reference is None else np.asarray(reference[1], dtype=np.float64)[idx]
        self.observer.reset(y, idx, v_hat=v0)
        self.observer.e0_bound[idx] = self.initial_error_bound
        self.total_bound_fallbacks[idx] = 0
        super().reset(np.hstack([y, v0]), t, idx)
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
        self._fresh[idx] = True
        self._u_prev[idx] = 0.0

    def estimate(self) -> NDArray:
        """``(p̂, v̂)`` per env, shape ``(N, 2n)`` (for ``info``; the law's own estimate)."""
        return self.observer.x_hat.copy()

    def step_info(self, y_end: NDArray) -> dict[str, Any]:
        danger, safe = row_regions(self._xh, self._xhd, self.b1, self.b2)
        danger &= self.active
        safe |= ~self.active
        region = np.where(danger.any(-1), 2, np.where(safe.all(-1), 0, 1))
        info = {
            **common_step_info(self, region),
            "total_guard_fires": self.total_guard_fires.copy(),
            "error_bound": self._E.copy(),
            "error_bound_fallback": self._step_fallback.copy(),
            "total_bound_fallbacks": self.total_bound_fallbacks.copy(),
        }
        self._step_fallback[:] = False
        return info

    def env_info(self, i: int, io: list[float], info: dict[str, Any] | None = None) -> dict[str, Any]:
        """:meth:`SharedControlLaw.env_info`, and the observer's info of the step, read from ``io``
        (:func:`~safeshare_env.law.layout.report_estimate`): the error bound, its fallback flag and
        total, and, for evaluation only (never fed back), the estimate and its error."""
        info = SharedControlLaw.env_info(self, i, io, info)  # (not super(): a hot path, this is cheaper)
        cols = self._output_info_cols
        if cols is None:
            L = layout("IO", n=self.n)
            cols = self._output_info_cols = (
                L["error_bound"].start, L["error_bound_fallback"].start, L["total_bound_fallbacks"].start,
                L["estimate"], L["estimation_error"],
            )
        info["error_bound"] = io[cols[0]]
        info["error_bound_fallback"] = io[cols[1]] > 0.0
        info["total_bound_fallbacks"] = int(io[cols[2]])
        info["estimate"] = np.array(io[cols[3]])
        info["estimation_error"] = np.array(io[cols[4]])
        return info

    #: the ``IO`` columns :meth:`env_info` reads (found on first use)
    _output_info_cols: tuple[int, int, int, slice, slice] | None = None

    def vector_extra_info(self) -> dict[str, NDArray]:
        """The observer's keys of the vector env's info: the error bound, its fallback flag and total."""
        return {
            "error_bound": self._E.copy(),
            "error_bound_fallback": self._step_fallback.copy(),
            "total_bound_fallbacks": self.total_bound_fallbacks.copy(),
        }

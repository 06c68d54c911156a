r"""Myopic one-step projection filter: the baseline that only looks one inner period ahead.

At every inner period the applied input is the one closest to the operator's that keeps the
*next* inner sample in ``P_a`` under the exact ZOH prediction of the filter's model:

.. math::

    u_s = \arg\min_u \|u - u_h\|^2 \quad\text{s.t.}\quad
    S\, [A_d x_k + B_d u]_{1..n} + T \le -\mathrm{margin},
    \qquad (|u_i| \le u_{\max}).

The constraint is linear in ``u`` (divided by ``h_c^2``, so that its matrix is
``S M^{-1} / 2 + O(h_c)``); the QP machinery, the local constraint set of non-convex sets and
the info keys are those of :class:`~safeshare_env.filters.cbf.QPFilter`.

With unbounded input it is safe at the samples (any position one period ahead can be reached
by a large enough force) but brakes with force ``O(1/h_c^2)`` at the last moment. With
``u_max`` it cannot brake in time near a wall approached at speed: the hard QP becomes
infeasible, the slack fallback applies the bounded input that comes closest, and the state
leaves ``P_a`` -- the benchmark shows why a filter must look ahead (CBF, shared control).
"""

from __future__ import annotations

from .._validation import check_positive
from ..sets import AdmissibleSet
from ..system import LinearMechanicalSystem
from .cbf import QPFilter

__all__ = ["PROJECTION_DEFAULTS", "ProjectionFilter"]

#: default margin: a micrometre-sized back-off, so that the next sample's row value, computed
#: by the plant's own ``A_d x + B_d u``, is not pushed past 0 by round-off (margin 0 puts the
#: QP solution exactly on the wall)
PROJECTION_DEFAULTS: dict[str, float] = {"margin": 1e-6}


class ProjectionFilter(QPFilter):
    """One-step (myopic) projection of ``u_h`` onto the inputs that keep the next sample in ``P_a``.

    Args:
        system: the filter's (nominal) model of the plant (1).
        admissible_set: ``P_a`` with its rows.
        control_dt: the inner period (s) at which the filter is evaluated.
        num_envs: batch size ``N``.
        margin: back-off (length) of the next sample from each wall, ``>= 0``.
        u_max: optional bound ``|u_i| <= u_max`` on the applied input (None: unbounded).
        slack_weight: weight of the slacks when the bounded QP is infeasible.
        face_hysteresis: non-convex sets: face switching hysteresis (length).

    Raises:
        TypeError, ValueError: a parameter of the wrong type or out of range.
    """

    name = "projection"

    def __init__(
        self,
        system: LinearMechanicalSystem,
        admissible_set: AdmissibleSet,
        control_dt: float,
        num_envs: int = 1,
        *,
        margin: float = PROJECTION_DEFAULTS["margin"],
        u_max: float | None = None,
        slack_weight: float = 1e6,
        face_hysteresis: float = 0.02,
    ) -> None:
        super().__init__(
            system, admissible_set, control_dt, num_envs,
            u_max=u_max, slack_weight=slack_weight, face_hysteresis=face_hysteresis,
        )
        self.margin = check_positive(margin, "margin", strict=False)
        n, h2, S = self.n, self.control_dt**2, self.S
        # S (Ad y + Bd u)_p + T <= -margin, divided by h^2
        self._set_constraints(S @ self._Bd[:n] / h2, -S @ self._Ad[:n] / h2, (-self.margin - self.T) / h2)

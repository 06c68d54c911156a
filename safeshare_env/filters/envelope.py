r"""The sampled-data envelope of the shared-control law, checked when a filter is built.

Safety at every sample follows from the braking certificate
(:mod:`~safeshare_env.filters.certificate`) for *every* parameter value, as long as the filter's
model is the plant and the start is certified. What the envelope adds is the region where the
law is still the paper's law when sampled -- where the backstepping controller (9), held for one
period ``h = control_dt``, is a stable discrete-time loop and not a bang-bang against the
certificate. Outside it the law is refused, with the numbers and the nearest admissible values:

1. **Damping**: ``eta h <= 1``. The velocity loop ``w' = -eta w`` of (13), held over ``h``, is
   a forward-Euler step with factor ``1 - eta h``; beyond 1 it overshoots, beyond 2 it diverges.
2. **Barrier stiffness at the certified margin**: ``omega_b h <= 1`` with
   ``omega_b = sqrt(1 + ln(eps / delta)) / delta``. Near a wall the row dynamics of (9) are
   ``x'' = ... - z / x`` with ``z = ln(x / x_r)``; their stiffness ``d(z/x)/dx = (1 - z) / x^2`` is
   largest at the closest admissible distance ``delta`` with the reference at ``-eps``. A
   sampled spring of frequency ``omega`` is well resolved for ``omega h <= 1``. With the default
   ``delta = eps / 4`` this reads ``eps >= 6.2 h`` (``eps >= 0.031`` at 5 ms).
3. **Room for the certificate**: ``0 < delta < eps`` and some point of ``P_a`` at least
   ``delta`` from every face (the Chebyshev radius exceeds ``delta``).

The returned numbers (``info``-like dict, also in :attr:`SharedControlLaw.envelope`) describe
what the certificate allows: the stopping distance per unit speed ``1 / brake_rate``, the
largest barrier acceleration at the certified margin, the brake's input per unit speed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["check_envelope"]


def check_envelope(law: Any, admissible_set: Any) -> dict[str, float]:
    """Check the sampled-data envelope of ``law`` (a :class:`SharedControlLaw` being built).

    Returns:
        the envelope's numbers (see the module docstring).

    Raises:
        ValueError: a configuration outside the envelope, naming the condition, the numbers and
            the nearest admissible values.
    """
    h, eta, eps, delta = law.control_dt, law.eta, law.eps, law.delta
    ratio = delta / eps
    shape = math.sqrt(1.0 + math.log(1.0 / ratio))
    omega_b = shape / delta
    problems = []
    if eta * h > 1.0:
        problems.append(
            f"eta * control_dt = {eta:g} * {h:g} = {eta * h:.3g} > 1: the damping of (9) is unstable when "
            f"held for one period; use eta <= {1.0 / h:.4g} or control_dt <= {1.0 / eta:.4g}"
        )
    if omega_b * h > 1.0:
        problems.append(
            f"the barrier's stiffness at the certified margin delta = {delta:.3g} (eps = {eps:.3g}) has frequency "
            f"omega_b = sqrt(1 + ln(eps/delta)) / delta = {omega_b:.4g} rad/s, and omega_b * control_dt = "
            f"{omega_b * h:.3g} > 1; use eps >= {h * shape / ratio:.4g} (with delta = {ratio:.3g} eps) "
            f"or control_dt <= {delta / shape:.4g}"
        )
    radius = float(admissible_set.outer.chebyshev_radius)
    if radius <= delta:
        problems.append(
            f"P_a has no point {delta:.3g} (delta) from every face (largest inscribed ball radius {radius:.3g}); "
            f"use eps < {4 * radius:.3g}"
        )
    if problems:
        raise ValueError(
            "the shared-control law is outside its sampled-data envelope (README, 'The sampled-data envelope'): "
            + "; ".join(problems)
        )
    return {
        "eta_h": eta * h,
        "omega_b_h": omega_b * h,
        "stopping_distance_per_speed": float(np.max(np.abs(np.diag(law.cert.D)))) if hasattr(law, "cert") else 1.0 / law.brake_rate,
        "max_barrier_acceleration": math.log(eps / delta) / delta,
        "chebyshev_radius": radius,
    }

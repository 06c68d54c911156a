r"""The sampled-data envelope of the shared-control law, checked when a filter is built.

Safety at every sample follows from the braking certificate
(:mod:`~safeshare_env.filters.certificate`) for *every* parameter value, as long as the filter's
model is the plant, the start is certified and the certificate's matrices are what the proof says
they are. What the envelope adds is the region where the law is still the paper's law when
sampled -- where the backstepping controller (9), held for one period ``h = control_dt``, is a
stable discrete-time loop and not a bang-bang against the certificate -- and where the sampling
resolves the plant. Outside it the law is refused, with the numbers and the nearest admissible
values:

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
4. **The plant's time scale**: ``|λ| h <= 1`` for every eigenvalue ``λ`` of
   ``A = [[0, I], [-M^-1 G, -M^-1 K]]`` (the rule of 1 and 2, applied to the plant's own modes),
   and ``B_v`` (``≈ h M^-1``) numerically invertible (``cond <= 1e12``). Checked by
   :func:`check_time_scale` *before* the certificate inverts ``B_v``. Beyond it the sampling
   does not see the plant: a resonance with ``|λ| h`` near ``2π k`` is invisible at the samples
   (``p(t)`` leaves ``P_a`` between samples that stay inside), and an unstable mode grows by
   ``e^{|λ| h}`` per period, so the brake's cancellation ``A_pp - B_p B_v^-1 A_vp = I`` runs
   out of digits (``docs/math.md#sampled-data-envelope`` has the measurements).
5. **The brake is what the proof says**: the one-period map under the brake,
   ``A_d + B_d F``, must be ``[[I, B_λ], [0, λ I]]`` (``p+ = p + B_λ p'``, ``p'+ = λ p'``) to a
   residual of at most ``1e-9`` (:func:`brake_residual`, measured on the certificate's own
   matrices). Round-off makes it ``~1e-16`` on a well-conditioned plant; an ill-conditioned
   ``M`` with a fast mode (``cond M`` 1.5e5, ``|λ| h`` 9.7) makes it ``1e-5``, and the certified
   margin ``delta`` is then missed by as much.

The returned numbers (``info``-like dict, also in :attr:`SharedControlLaw.envelope`) describe
what the certificate allows: the stopping distance per unit speed ``1 / brake_rate``, the
largest barrier acceleration at the certified margin, the plant's ``|λ| h``, the brake's
residual, and what happens *between* the samples (:func:`intersample_overshoot`): every row of
the continuous ``p(t)`` is at most ``intersample_overshoot_per_speed`` times the larger speed
(``‖p'‖∞``) of the period's two samples outside the chord between them, so while both samples'
speeds are below ``intersample_safe_speed = delta / intersample_overshoot_per_speed`` the whole
period's ``p(t)`` is inside ``P_a`` (both samples are ``delta`` inside it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from ..system import LinearMechanicalSystem, expm_norm_sup

__all__ = [
    "check_envelope",
    "check_time_scale",
    "brake_residual",
    "intersample_overshoot",
    "MODE_LIMIT",
    "BRAKE_RESIDUAL_LIMIT",
    "BV_CONDITION_LIMIT",
]

#: the largest admissible ``|λ| control_dt`` of the plant's fastest mode (condition 4)
MODE_LIMIT = 1.0
#: the largest admissible residual of the brake's one-period map (condition 5; round-off: ~1e-16)
BRAKE_RESIDUAL_LIMIT = 1e-9
#: ``cond(B_v)`` beyond which the brake ``B_v^-1 (...)`` is not computed (condition 4)
BV_CONDITION_LIMIT = 1e12

_REFUSAL = "the shared-control law is outside its sampled-data envelope (README, 'The sampled-data envelope'): "


def _inf_norm(X: NDArray) -> float:
    return float(np.max(np.sum(np.abs(X), axis=-1)))


def check_time_scale(system: LinearMechanicalSystem, Bd: NDArray, control_dt: float) -> dict[str, float]:
    """Condition 4: the plant's fastest mode and ``B_v`` (module docstring).

    Called before the braking certificate is built: it inverts ``B_v``.

    Returns:
        ``mode_h`` (``max |λ| control_dt``), ``fastest_mode`` (``max |λ|``, 1/s) and ``cond_Bv``.

    Raises:
        ValueError: ``max |λ| control_dt > MODE_LIMIT`` or ``cond(B_v) > BV_CONDITION_LIMIT``,
            with the numbers, the largest admissible ``control_dt`` and ``|λ|``.
    """
    n, h = system.n, float(control_dt)
    lam = np.linalg.eigvals(system.A)
    i = int(np.argmax(np.abs(lam)))
    rho = float(np.abs(lam[i]))
    cond = float(np.linalg.cond(Bd[n:]))
    problems = []
    if rho * h > MODE_LIMIT:
        kind = "unstable" if lam[i].real > 0 else ("oscillating" if abs(lam[i].imag) > abs(lam[i].real) else "stable")
        problems.append(
            f"the plant's fastest mode (eigenvalue {complex(lam[i]):.4g} of A = [[0, I], [-M^-1 G, -M^-1 K]], "
            f"{kind}) has |lambda| * control_dt = {rho:.4g} * {h:g} = {rho * h:.3g} > {MODE_LIMIT:g}: the sampling "
            f"cannot resolve it; the largest admissible |lambda| * control_dt is {MODE_LIMIT:g}: use "
            f"control_dt <= {MODE_LIMIT / rho:.4g} s (and dt a multiple of it), or a plant whose modes are at "
            f"most {MODE_LIMIT / h:.4g} 1/s"
        )
    if not cond <= BV_CONDITION_LIMIT:
        problems.append(
            f"the ZOH velocity block B_v (~ control_dt M^-1) has condition number {cond:.3g} > "
            f"{BV_CONDITION_LIMIT:.0e}: the brake B_v^-1 (...) cannot be computed; rescale the coordinates so "
            f"that M is better conditioned (cond M = {float(np.linalg.cond(system.M)):.3g})"
        )
    if problems:
        raise ValueError(_REFUSAL + "; ".join(problems))
    return {"mode_h": rho * h, "fastest_mode": rho, "cond_Bv": cond}


def brake_residual(cert: Any) -> float:
    r"""Condition 5: how far the certificate's brake is from the map the proof uses.

    The proof needs ``A_d + B_d F = [[I, B_λ], [0, λ I]]`` (``u_b = F x``). The residual ``R``
    is weighed where the certificate reads it -- the next position and the next stopping point
    ``π+ = p+ + D p'+`` -- per unit of ``p`` and of the stopping distance ``p' / brake_rate``:
    ``max(‖R_p W‖∞, ‖(R_p + D R_v) W‖∞)`` with ``W = diag(I, brake_rate I)``, a length per
    length. One period of the brake then moves the certified rows by at most that times
    ``max(‖p‖∞, ‖p'‖∞ / brake_rate)`` away from the proof's.
    """
    n = cert.n
    lam = float(cert.lam)
    target = np.block([[np.eye(n), (1.0 - lam) * cert.D], [np.zeros((n, n)), lam * np.eye(n)]])
    R = cert.Ad + cert.Bd @ cert.F_brake - target
    W = np.concatenate([np.ones(n), np.full(n, float(cert.brake_rate))])
    return max(_inf_norm(R[:n] * W), _inf_norm((R[:n] + cert.D @ R[n:]) * W))


def intersample_overshoot(
    system: LinearMechanicalSystem, Ad: NDArray, Bd: NDArray, S: NDArray, control_dt: float
) -> float:
    r"""The most a row of the continuous ``p(t)`` exceeds the chord between two samples, per speed.

    Under an input held over the period, ``p(s)`` (``0 <= s <= h``) is fixed by the samples
    ``x_k`` and ``p'_{k+1}`` (``u = B_v^-1 (p'_{k+1} - A_vp p_k - A_vv p'_k)``): ``[x(s); u] =
    E(s) W z`` with ``E(s) = expm([[A, B], [0, 0]] s)``, ``z = (p_k, p'_k, p'_{k+1})``. Its
    deviation from the chord ``(1 - s/h) p_k + (s/h) p_{k+1}`` is
    ``d(s) = P [E(s) - (1 - s/h) I - (s/h) E(h)] W z``, which does not depend on ``p_k`` (at
    rest, the held ``u = G p_k`` holds the state). So every row ``j`` obeys
    ``|s_j d(s)| <= c_j max(‖p'_k‖∞, ‖p'_{k+1}‖∞)`` with ``c_j = sup_s ‖s_j Y(s)‖_1`` and ``Y``
    the velocity columns. The supremum is taken on a grid of ``N`` points plus the chord
    bound of ``Y`` between them, ``(Δ²/8) sup ‖s_j P Ā² E(ρ) W‖_1 <= (Δ²/8) ‖s_j P Ā² T‖_1
    sup_ρ ‖Ẽ(ρ)‖∞ ‖T^-1 W‖∞`` with ``T`` the diagonal balancing of ``Ā`` (``E = T Ẽ T^-1``;
    unbalanced, the units of ``p``, ``p'`` and ``u`` make this term ``w²``-times looser on a
    spring of frequency ``w``) and :func:`~safeshare_env.system.expm_norm_sup` for the sup;
    ``N`` is doubled until that term is below 1 % of the grid's maximum: a rigorous upper
    bound, in seconds.

    The double integrator gives ``h / 4`` per unit ``‖s_j‖_1`` (``d = s (h - s) / (2h) (p'_k -
    p'_{k+1})``).
    """
    n, h = system.n, float(control_dt)
    A, B = system.A, system.B
    Abar = np.zeros((3 * n, 3 * n))
    Abar[: 2 * n, : 2 * n] = A
    Abar[: 2 * n, 2 * n :] = B
    Bv_inv = np.linalg.inv(Bd[n:])
    W = np.zeros((3 * n, 2 * n))  # velocity columns of W: z_v = (p'_k, p'_{k+1})
    W[n : 2 * n, :n] = np.eye(n)
    W[2 * n :, :n] = -Bv_inv @ Ad[n:, n:]
    W[2 * n :, n:] = Bv_inv
    SP = S @ np.eye(n, 3 * n)  # rows of p
    balanced, (scale, _) = scipy.linalg.matrix_balance(Abar, permute=False, separate=True)  # T = diag(scale)
    curv = np.abs(SP @ Abar @ Abar * scale).sum(axis=1)  # ‖s_j P Ā² T‖_1
    E_sup = 1.01 * expm_norm_sup(balanced, h).upper  # 1 % for the products' round-off
    W_scaled = _inf_norm(W / scale[:, None])  # ‖T^-1 W‖∞
    Eh = np.block([[Ad, Bd], [np.zeros((n, 2 * n)), np.eye(n)]])  # E(h): the ZOH itself
    N = 32
    while True:
        s = np.linspace(0.0, h, N + 1)
        step = scipy.linalg.expm(Abar * (h / N))
        E = np.empty((N + 1, 3 * n, 3 * n))
        E[0] = np.eye(3 * n)
        for i in range(N):  # E(s_i) = E(h / N)^i
            E[i + 1] = step @ E[i]
        Y = SP @ (E - (s / h)[:, None, None] * Eh) @ W  # the identity term: P I W = 0
        r = np.abs(Y).sum(axis=2)  # (N+1, R)
        grid = np.maximum(r[:-1], r[1:]).max(axis=0)
        extra = (h / N) ** 2 / 8.0 * curv * E_sup * W_scaled
        if np.all(extra <= 0.01 * grid.max()) or N >= 1024:
            return float(np.max(grid + extra))
        N *= 2


def check_envelope(law: Any, admissible_set: Any) -> dict[str, float]:
    """Check the sampled-data envelope of ``law`` (a :class:`SharedControlLaw` being built).

    Conditions 1-3 and 5 (condition 4, :func:`check_time_scale`, runs before the certificate is
    built; its numbers are repeated here).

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
    scale = check_time_scale(law.system, law.cert.Bd, h)
    residual = brake_residual(law.cert)
    if not residual <= BRAKE_RESIDUAL_LIMIT:
        problems.append(
            f"the brake's one-period map A_d + B_d F is {residual:.3g} (relative, on p and the stopping point) from "
            f"[[I, B_lambda], [0, lambda I]], more than {BRAKE_RESIDUAL_LIMIT:.0e}: the certificate's identity "
            f"A_pp - B_p B_v^-1 A_vp = I has run out of digits (cond B_v = {scale['cond_Bv']:.3g}, "
            f"|lambda| * control_dt = {scale['mode_h']:.3g}, cond M = {float(np.linalg.cond(law.system.M)):.3g}); "
            "rescale the coordinates so that M is better conditioned, or use a shorter control_dt (the residual "
            "grows with |lambda| * control_dt)"
        )
    if problems:
        raise ValueError(_REFUSAL + "; ".join(problems))
    overshoot = intersample_overshoot(law.system, law.cert.Ad, law.cert.Bd, law.S, h)
    return {
        "eta_h": eta * h,
        "omega_b_h": omega_b * h,
        "stopping_distance_per_speed": float(np.max(np.abs(np.diag(law.cert.D)))),
        "max_barrier_acceleration": math.log(eps / delta) / delta,
        "chebyshev_radius": radius,
        **scale,
        "brake_residual": residual,
        "intersample_overshoot_per_speed": overshoot,
        "intersample_safe_speed": delta / overshoot if overshoot > 0 else math.inf,
    }

r"""The robust tube of the state-feedback certificate: a declared disturbance and sensor noise.

The braking backup of :mod:`.certificate` keeps the stopping point ``π = p + D v`` where it is.
That is exactly invariant on the model, and not robust: a persistent force ``d`` moves ``π`` by
about ``d / (m k_b)`` per second under the brake, and a sensor error moves it by about
``h |ñ_v|`` per period (the brake is computed from the measurement), so no margin survives an
adversary that pushes the same way for long enough. The robust backup also pulls ``π`` toward
a fixed interior point ``c`` (the Chebyshev centre of the law's set):

.. math::

    u_{rb}(x) = F x + G_c (c - \pi(x)), \qquad G_c = \alpha B_v^{-1} (E + D)^{-1},
    \quad E = B_p B_v^{-1},

which gives, on the model, ``v+ = λ v + g``, ``g = α (E + D)^{-1} (c - π)``, and

.. math::

    \pi^+ = \pi + \alpha (c - \pi), \qquad
    p^+ = \lambda p + (1 - \lambda) \pi + \alpha E' (c - \pi), \quad E' = E (E + D)^{-1}.

Every row ``x = s p + t`` of a convex set contracts toward the centre's ``x_c = s c + t``:
``x_π+ = (1 - α) x_π + α x_c``, and, with ``E' = ε I + Ξ`` (``Ξ`` of order ``h`` times the
damping and spring terms, 1e-4 of ``ε`` on system (16)), ``x_p+ <= λ x_p + (1 - λ - α ε) x_π +
α ε x_c + α ||s Ξ||_1 ρ`` with ``ρ`` the largest ``||c - π||_inf`` in the set.

The certified set is ``C = {x_p <= -m_p, x_π <= -m_π}`` on the *true* state, ``m_p = δ``,
``m_π = δ + gap``. Per period the true next state differs from the filter's prediction
``A_d x̂ + B_d u`` (from the measurement ``x̂ = x + ñ``, ``|ñ|_inf <= ν``) by
``-A_d ñ + B_d d`` (``|d|_inf <= w``): the tightening ``τ_r = ||r A_d||_1 ν + ||r B_d||_1 w`` of
each row functional ``r`` (of ``p`` or of ``π``). The filter tests every input against the
tightened rows ``r (A_d x̂ + B_d u) + τ_r <= -m_r``, so a passing input keeps the true state in
``C``. The robust backup from the measurement passes whenever the true state is in ``C`` if, per
row ``j`` (``A_cl = A_d + B_d F_r`` its closed loop, ``F_r = F - G_c Π``),

- ``α (-x_c - m_π) >= ||r_π A_cl||_1 ν + τ_π``, and
- ``(1 - λ - α ε) gap + α ε (-x_c - m_p) >= α ||s Ξ||_1 ρ + ||r_p A_cl||_1 ν + τ_p``:

the least ``α`` and ``gap`` meeting both (times a safety factor) are chosen here, and a
declaration they cannot meet -- the tube does not fit ``P_a`` -- is refused with the numbers
and the largest admissible scale of the declaration. Then by induction from a start in ``C``
(checked on the measurement, widened by ``||r||_1 ν``) every sample keeps ``p`` at least ``δ``
inside, for any operator and any disturbance and noise within the declared bounds.

Bounded inputs
--------------
With an actuator bound ``u_max`` the backup's inputs along its own stop must stay within it,
with room for the deviations. On the model, with ``l_k = λ^k`` and ``a_k = (1 - α)^k``,
``π_k = c + a_k (π - c)`` and ``v_k = l_k v + κ (l_k - a_k) g_1`` (``g_1 = (E + D)^{-1} (c - π)``,
``κ = α / (λ - 1 + α)``), so the backup's input is affine in ``(l_k, a_k) ∈ [0, 1]^2``:

.. math::

    u_k = U_0 + l_k U_1(x) + a_k U_2(x), \qquad U_0 = F_p c

(``U_1, U_2`` affine in ``x``): it lies in the hull of four corners, ``U_0`` (the hold at the
centre), ``U_0 + U_1``, ``U_0 + U_2`` and ``U_0 + U_1 + U_2 = u_rb(x)`` (the input now). One
period maps ``U_1`` to ``λ U_1`` and ``U_2`` to ``(1 - α) U_2``: the corners contract toward
``U_0``, and the deviations of a period (``dev(H) = ||H A_cl||_1 ν + ||H A_d||_1 ν + ||H B_d||_1 w``
for a corner's gain ``H``) are absorbed by tightening them:
``|U_0 + U_1| + σ_2 <= u_max``, ``|U_0 + U_2| + σ_1 <= u_max``, ``|u_rb| + ||F_r||_1 ν <= u_max``,
with ``σ_1 = dev(H_1) / (1 - λ)``, ``σ_2 = dev(H_2) / α`` (times :data:`SAFETY`; each row is
tested on the filter's prediction with its own deviation ``dev`` more, so that the true next
state meets it), and the
constant ``|U_0| + σ_1 + σ_2 <= u_max``, checked here: below it the declaration is refused with
the smallest admissible ``u_max``. (Along the stop the tightened rows bound ``u_k + σ_k`` with
``σ_k <= σ_1 (1 - l_k) + σ_2 (1 - a_k)``, which is affine in ``(l_k, a_k)`` again: the four
corners decide it.)

Non-convex sets
---------------
With obstacles the law's set is a local set (the outer rows and one face per obstacle), convex,
one per combination of faces (:func:`local_sets`). Each has its own centre; ``α`` and ``gap``
are the worst over them, so only ``f0 = G_c c`` (and the input rows' ``w0``) depend on the faces,
and a face is entered only when the measured state, widened as at the start, is in its certified
set: the induction holds on the current local set (``docs/math.md#robust-tube``, *Non-convex sets*).

Model error and output feedback
-------------------------------
A relative model error ``ε`` (with ``u_max``) is a force ``d_m`` that may vary within a period
(:func:`model_error_force`): it joins the declaration as ``wv``, bounded from the largest ``|p|``
and ``|p'|`` of the certified set (the polytope of its rows and input rows, :func:`certified_state_bounds`,
or the box and the backup's input row), and :func:`build_tube` iterates ``wv`` to a fixed point.
Under output feedback the noise is the observer's error bound per component of ``(p, p')``
(:func:`estimation_error_bound`), which the same force drives: ``noise_bound`` is then a function of
``wv``, evaluated in the same iteration (``docs/math.md#output-feedback-under-model-error``).

References: Mayne, Seron and Raković (2005), robust tube MPC's constraint tightening; the
certificate it extends, ``docs/math.md#sampled-data-certificate``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .uncertainty import estimation_error_bound, integral_norm, model_error_force

__all__ = [
    "ActuatorTooWeak", "Declaration", "RobustTube", "build_tube", "certified_state_bounds", "deep_center",
    "local_sets", "MAX_LOCAL_SETS",
]

#: the margin by which alpha and gap exceed their least values (rounding, and room for the recovery)
SAFETY = 1.25
#: the most local sets (combinations of one face per obstacle) a non-convex tube covers: one centre each
MAX_LOCAL_SETS = 64


@dataclass(frozen=True)
class Declaration:
    """What the plant may do beyond the model, per period: a force ``|d|_inf <= w`` constant over
    an operator step (the env's ``disturbance``), a sensor error ``|ñ|_inf <= nu``, and a force
    ``|d_m(t)|_inf <= wv`` that may vary within a period (the model error's equivalent force).
    ``nu`` may be a ``(2n,)`` array, a bound per component of ``(p, p')`` (output feedback: the
    observer's error is far smaller in ``p`` than in ``p'``, :func:`estimation_error_bound`)."""

    Ad: NDArray
    Bd: NDArray
    A: NDArray
    B: NDArray
    h: float
    w: float = 0.0
    nu: float | NDArray = 0.0
    wv: float = 0.0

    def scaled(self, k: float) -> "Declaration":
        return Declaration(self.Ad, self.Bd, self.A, self.B, self.h, k * self.w, k * self.nu, k * self.wv)

    def noise(self, X: NDArray) -> NDArray:
        """Per row of ``X`` (a map of the state, or of its first ``X.shape[1]`` components), the
        most a sensor error within ``nu`` changes it: ``|X| nu`` (``||X||_1 nu`` for a scalar)."""
        nuv = np.broadcast_to(np.asarray(self.nu, dtype=np.float64), (self.Ad.shape[0],))
        return np.abs(X) @ nuv[: X.shape[-1]]

    def dev(self, H: NDArray) -> NDArray:
        """Per row of ``H`` (a map of the state), the largest change of ``H x+`` the declaration
        can cause between the filter's prediction and the true next state:
        ``|H A_d| nu + ||H B_d||_1 w + ∫_0^h ||H e^{A s} B||_1 ds wv``."""
        l1 = lambda X: np.abs(X).sum(axis=1)  # noqa: E731
        out = self.noise(H @ self.Ad) + l1(H @ self.Bd) * self.w
        if self.wv > 0.0:
            out = out + integral_norm(H, self.A, self.B, self.h) * self.wv
        return out


@dataclass(frozen=True)
class RobustTube:
    """The robust backup and the tightening of a declared disturbance and noise.

    Attributes:
        disturbance_bound, noise_bound: the declaration (``|d|_inf <= w``, ``|ñ|_inf <= ν``).
        alpha: the backup's pull of ``π`` toward ``center`` per period.
        gap: ``m_π - m_p``, the extra margin of the stopping point's rows.
        center: ``c``; rho: the largest ``||c - π||_inf`` in the law's set.
        F_r, f0: the robust backup ``u_rb = F_r x + f0``.
        tp, tpi: ``(R,)`` the tightening of the rows of ``p`` and of ``π`` added to the test
            ``<= -delta`` (``τ_p`` and ``τ_π + gap``).
        start_tp, start_tpi: what the start check adds (the measured start's rows, widened by
            ``||s||_1 ν`` and ``||s Π||_1 ν``; ``gap`` for ``π``).
        model_force: the model error's equivalent force in the declaration (0 without one).
        centers, f0s, w0s: a non-convex set (docs/math.md#robust-tube, *Non-convex sets*): per
            combination of faces (:func:`local_sets`), ``(K, n)`` the centre of its local set, the
            pull ``f0 = G_c c`` and, with an actuator bound, ``(K, 3n)`` the input rows' ``w0``;
            ``center``, ``f0`` and ``input_rows`` are the first combination's. None on a convex set.
        input_rows: with an actuator bound, ``(Wr, w0, wtight, wstart, wdev)`` of the certificate's
            bounded-input rows (:meth:`~.certificate.BrakingCertificate.set_input_rows`: the
            corners ``u_rb``, ``U_0 + U_1``, ``U_0 + U_2``); None without one.
    """

    disturbance_bound: float
    noise_bound: float
    alpha: float
    gap: float
    center: NDArray
    rho: float
    F_r: NDArray
    f0: NDArray
    tp: NDArray
    tpi: NDArray
    start_tp: NDArray
    start_tpi: NDArray
    input_rows: tuple[NDArray, NDArray, NDArray, NDArray, NDArray] | None = None
    model_force: float = 0.0
    centers: NDArray | None = None
    f0s: NDArray | None = None
    w0s: NDArray | None = None


def deep_center(S: NDArray, T: NDArray, radius: float) -> NDArray:
    """The centre ``c`` of the robust backup: of the points ``0.99 radius`` (the Chebyshev
    radius) inside every face, the one nearest the origin in the 1-norm (on a set unbounded in
    some direction the Chebyshev centre is not unique; this picks the one nearest the plant's rest)."""
    from scipy.optimize import linprog

    m, n = S.shape
    # variables (c, t): minimise sum t subject to -t <= c <= t and S c + T <= -0.99 radius
    cost = np.concatenate([np.zeros(n), np.ones(n)])
    eye = np.eye(n)
    A = np.block([[eye, -eye], [-eye, -eye], [S, np.zeros((m, n))]])
    b = np.concatenate([np.zeros(2 * n), -T - 0.99 * radius])
    res = linprog(cost, A_ub=A, b_ub=b, bounds=[(None, None)] * (2 * n), method="highs")
    if res.status != 0:  # pragma: no cover (the Chebyshev LP found such a point)
        raise ValueError(f"no point {0.99 * radius:.4g} inside every face of P_a (linprog status {res.status})")
    return res.x[:n]


@dataclass(frozen=True)
class LocalSets:
    """The local sets of a non-convex set (docs/math.md#robust-tube, *Non-convex sets*): one per
    combination of faces (one per obstacle), numbered ``sum_k (face_k - first_k) stride_k``.

    Attributes:
        centers: ``(K, n)`` each local set's centre (:func:`deep_center`; zeros where empty).
        masks: ``(K, R)`` its rows (the outer and virtual rows and its faces; none where empty).
        weight: ``(R,)`` each face's term of the combination's number (0 on other rows).
        labels: each combination's face rows, for the messages.
        rho: the largest ``||c - p||_inf`` over a local set and its centre (within ``lo, hi``).
        empty: ``(K,)`` the local sets with no point ``delta`` inside every row: their certified
            set is empty, no state is ever admitted to them, and the tube leaves them out.
    """

    centers: NDArray
    masks: NDArray
    weight: NDArray
    labels: list[str]
    rho: float
    empty: NDArray


def local_sets(S: NDArray, T: NDArray, owner: NDArray, lo: NDArray, hi: NDArray, delta: float,
               max_sets: int = MAX_LOCAL_SETS) -> LocalSets:
    """The local sets of the rows ``S p + T <= 0`` whose ``owner`` marks the obstacles' faces
    (``k >= 0``; ``-1`` outer rows, ``-2`` virtual ones), the set within the box ``lo, hi``.

    Raises:
        ValueError: more than ``max_sets`` combinations of faces, or none with room for ``delta``.
    """
    from ..sets import Polytope

    n_obs = int(owner.max()) + 1 if (owner >= 0).any() else 0
    faces = [np.flatnonzero(owner == k) for k in range(n_obs)]
    sizes = [len(f) for f in faces]
    count = int(np.prod(sizes)) if sizes else 1
    if count > max_sets:
        raise ValueError(
            f"the robust tube needs one centre per combination of faces (one per obstacle): {n_obs} obstacles with "
            f"{sizes} faces make {count} local sets, more than the {max_sets} it covers; use fewer obstacles or faces"
        )
    weight = np.zeros(len(S), dtype=np.int64)
    strides = []
    stride = 1
    for f in faces:
        weight[f] = np.arange(len(f)) * stride
        strides.append(stride)
        stride *= len(f)
    n = S.shape[1]
    centers, masks = np.zeros((count, n)), np.zeros((count, len(S)), dtype=bool)
    empty = np.zeros(count, dtype=bool)
    labels, rho = [], 0.0
    for k in range(count):
        chosen = [int(f[(k // st) % len(f)]) for f, st in zip(faces, strides)]
        labels.append(f"of face rows {chosen}")
        m = owner < 0
        m[chosen] = True
        real = m & (owner != -2)
        try:
            P = Polytope(S[real], T[real], name="the local set")
        except ValueError:
            P = None
        if P is None or not P.chebyshev_radius >= delta:
            empty[k] = True
            continue
        c = deep_center(P.S, P.T, P.chebyshev_radius)
        centers[k], masks[k] = c, m
        rho = max(rho, float(np.max(np.maximum(hi - c, c - lo))))
    if empty.all():
        raise ValueError(f"no local set of P_a (outer rows and one face per obstacle) has a point delta = {delta:g} "
                         "inside every row: the robust tube has nowhere to hold")
    return LocalSets(centers, masks, weight, labels, rho, empty)


def _terms(cert, S: NDArray, alpha: float, decl: Declaration) -> dict[str, NDArray]:
    """The per-row terms of the two conditions at pull ``alpha``."""
    n = cert.n
    Ad, Bd = cert.Ad, cert.Bd
    B_p, B_v = Bd[:n], Bd[n:]
    Bv_inv = np.linalg.inv(B_v)
    E = B_p @ Bv_inv
    ED_inv = np.linalg.inv(E + cert.D)
    Pi = np.hstack([np.eye(n), cert.D])
    P = np.hstack([np.eye(n), np.zeros((n, n))])
    G_c = alpha * Bv_inv @ ED_inv
    F_r = cert.F - G_c @ Pi
    A_cl = Ad + Bd @ F_r
    E1 = E @ ED_inv
    eps = float(np.trace(E1)) / n
    Xi = E1 - eps * np.eye(n)
    rp, rpi = S @ P, S @ Pi  # the row functionals of p and of π on the state
    l1 = lambda A: np.abs(A).sum(axis=1)  # noqa: E731
    return {
        "G_c": G_c, "F_r": F_r, "eps": np.asarray(eps), "lam": np.asarray(cert.lam),
        "tau_p": decl.dev(rp), "tau_pi": decl.dev(rpi),
        "cl_p": decl.noise(rp @ A_cl), "cl_pi": decl.noise(rpi @ A_cl),
        "xi": l1(S @ Xi), "start_p": decl.noise(rp[:, :n]), "start_pi": decl.noise(rpi),
    }


def _solve(cert, S: NDArray, T: NDArray, centers: NDArray, masks: NDArray, rho: float, delta: float,
           decl: Declaration, labels: list[str] | None = None):
    """The least ``(alpha, gap)`` (times :data:`SAFETY`) for the declaration ``decl``, or the
    reason it does not fit: ``(alpha, gap, terms, None)`` or ``(.., .., .., reason)``. ``centers``
    ``(K, n)`` and ``masks`` ``(K, R)``: each local set's centre and rows (one on a convex set);
    one ``alpha`` and one ``gap`` for all, the worst over them (docs/math.md#robust-tube)."""
    depth = np.where(masks, -(centers @ S.T + T), np.inf)  # each centre's margin per row of its set, > delta
    where = lambda k: f" (local set {labels[k]})" if labels else ""  # noqa: E731
    alpha, gap = 0.0, 0.0
    for _ in range(30):  # a fixed point: the closed loop's terms grow slowly with alpha
        t = _terms(cert, S, alpha, decl)
        room_pi = depth - (delta + gap)
        if not (room_pi > 0.0).all():
            k = int(np.argmin(depth.min(axis=1)))
            return alpha, gap, t, (
                f"the stopping point's rows need a margin delta + gap = {delta + gap:.4g}, more than the centre's "
                f"{float(depth[k].min()):.4g}{where(k)}"
            )
        a_new = SAFETY * float(np.max((t["cl_pi"] + t["tau_pi"]) / room_pi))
        coef = float(1.0 - t["lam"] - a_new * t["eps"])
        if not coef > 0.0:
            return a_new, gap, t, f"the pull alpha = {a_new:.4g} per period exceeds (1 - lambda) / eps = " \
                f"{float((1.0 - t['lam']) / t['eps']):.4g}"
        need = np.where(masks, a_new * t["xi"] * rho + t["cl_p"] + t["tau_p"] - a_new * t["eps"] * (depth - delta),
                        -np.inf)
        g_new = SAFETY * max(0.0, float(np.max(need))) / coef
        if abs(a_new - alpha) <= 1e-12 * max(1.0, a_new) and abs(g_new - gap) <= 1e-12 * max(1.0, g_new):
            alpha, gap = a_new, g_new
            break
        alpha, gap = a_new, g_new
    else:
        return alpha, gap, t, "the pull and the gap do not settle (the tube does not fit)"
    if alpha >= 1.0:
        return alpha, gap, t, f"the pull alpha = {alpha:.4g} per period is not below 1"
    return alpha, gap, _terms(cert, S, alpha, decl), None


def _input_rows(cert, alpha: float, center: NDArray, decl: Declaration):
    """The bounded-input rows of the robust backup (module docstring, *Bounded inputs*):
    ``(Wr, w0, wtight, wstart)``, and the smallest admissible ``u_max`` (``|U_0| + σ_1 + σ_2``)."""
    n = cert.n
    Ad, Bd = cert.Ad, cert.Bd
    B_v = Bd[n:]
    Bv_inv = np.linalg.inv(B_v)
    E = Bd[:n] @ Bv_inv
    ED_inv = np.linalg.inv(E + cert.D)
    Pi = np.hstack([np.eye(n), cert.D])
    Fp, Fv = cert.F[:, :n], cert.F[:, n:]
    lam = cert.lam
    if abs(lam - 1.0 + alpha) < 1e-9:  # κ's pole: a pull at the brake's own rate
        alpha *= 1.0 + 1e-6
    kappa = alpha / (lam - 1.0 + alpha)
    V = Fv - Fp @ cert.D  # the input per unit speed at a fixed stopping point
    G_c = alpha * Bv_inv @ ED_inv
    F_r = cert.F - G_c @ Pi
    A_cl = Ad + Bd @ F_r
    Q = -kappa * V + alpha * Bv_inv
    # the corners as affine maps of the state: U_0 + U_1 = H_10 x + h_10, U_0 + U_2 = H_01 x + h_01
    H_10 = V @ np.hstack([np.zeros((n, n)), np.eye(n)]) - kappa * V @ ED_inv @ Pi
    h_10 = Fp @ center + kappa * V @ ED_inv @ center
    H_01 = Fp @ Pi - Q @ ED_inv @ Pi
    h_01 = Q @ ED_inv @ center
    U0 = Fp @ center
    dev = lambda H: decl.noise(H @ A_cl) + decl.dev(H)  # noqa: E731
    sigma1 = SAFETY * dev(H_10) / (1.0 - lam)  # U_1's gain is H_10 (U_0 is constant)
    sigma2 = SAFETY * dev(H_01) / alpha
    eta = decl.noise(F_r)
    # the input now must also absorb its own deviation: α σ_2 + (1 - λ) σ_1 >= dev(F_r) + η (1 - λ (1 - α))
    need = dev(F_r) + eta * (1.0 - lam * (1.0 - alpha))
    have = alpha * sigma2 + (1.0 - lam) * sigma1
    scale = np.maximum(1.0, SAFETY * need / np.maximum(have, 1e-300))
    sigma1, sigma2 = sigma1 * scale, sigma2 * scale
    smallest = float(np.max(np.abs(U0) + sigma1 + sigma2))
    Wr = np.vstack([F_r, H_10, H_01])
    w0 = np.concatenate([G_c @ center, h_10, h_01])
    wtight = np.concatenate([eta, sigma2, sigma1])
    wstart = decl.noise(Wr)  # a measured start: the rows at the true state differ by up to this
    # the test runs on the prediction: the true next state's rows differ from it by up to this
    wdev = decl.dev(Wr)
    return (Wr, w0, wtight, wstart, wdev), smallest


def certified_state_bounds(cert, S: NDArray, T: NDArray, delta: float, gap: float, rows, u_max: float
                           ) -> tuple[float, float]:
    r"""The largest ``|p|_inf`` and ``|p'|_inf`` over the tube's certified set, the polytope
    ``{s p + t <= -δ, s π + t <= -δ - gap, |Wr x + w0| <= u_max - wtight}`` (``rows`` from
    :func:`_input_rows`), by ``4n`` linear programs: every true sample lies in it while the
    declaration holds (the tube's induction), so these bound the state the model error's force
    depends on (:func:`model_error_force`; docs/math.md#output-feedback-under-model-error). ``inf``
    when a program is unbounded or the set is empty (then the caller's norm bound stands)."""
    from scipy.optimize import linprog

    n = cert.n
    Wr, w0, wtight = rows[0], rows[1], rows[2]
    P = np.hstack([np.eye(n), np.zeros((n, n))])
    Pi = np.hstack([np.eye(n), cert.D])
    lim = u_max - wtight
    A = np.vstack([S @ P, S @ Pi, Wr, -Wr])
    b = np.concatenate([-delta - T, -delta - gap - T, lim - w0, lim + w0])
    out = []
    for k in range(2 * n):
        best = 0.0
        for sign in (1.0, -1.0):
            c = np.zeros(2 * n)
            c[k] = -sign  # maximise sign * x_k
            res = linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * (2 * n), method="highs")
            if res.status != 0:
                return float("inf"), float("inf")
            best = max(best, -float(res.fun))
        out.append(best)
    return max(out[:n]), max(out[n:])


def _input_rows_all(cert, alpha: float, centers: NDArray, decl: Declaration):
    """:func:`_input_rows` for every local set's centre: the first centre's rows, ``(K, 3n)`` the
    ``w0`` of each (only ``w0`` depends on the centre) and the smallest admissible ``u_max`` (the
    largest over the centres) with the centre that needs it."""
    out = [_input_rows(cert, alpha, c, decl) for c in centers]
    need = [sm for _, sm in out]
    k = int(np.argmax(need))
    return out[0][0], np.array([rows[1] for rows, _ in out]), float(need[k]), k


class ActuatorTooWeak(ValueError):
    """A declaration that needs more input than ``u_max``; ``smallest`` is the least ``u_max`` at
    the force the refused bound allows (with a model error: a lower bound of the admissible ones)."""

    def __init__(self, message: str, smallest: float) -> None:
        super().__init__(message)
        self.smallest = float(smallest)


def _model_error_u_max(smallest: float, build: Callable[[float], RobustTube], tries: int = 8) -> str:
    r"""The smallest admissible ``u_max`` under a model error, as a sentence. The equivalent force
    grows with ``u_max`` (``a`` from ``|u| <= u_max``, the speeds from the input rows), so the
    ``u_max`` the refused tube needs at its own force is only a lower bound. With ``g(u)`` the
    need at the force ``u`` allows (increasing in ``u``), every ``u < u_k`` of ``u_{k+1} = g(u_k)``
    is refused (``g(u) >= g(u_k) > u``); the iteration stops at a ``u`` the tube accepts
    (docs/math.md#output-feedback-under-model-error, *What it costs*)."""
    lo = smallest
    for _ in range(tries):
        u = lo * (1.0 + 1e-3)
        try:
            tube = build(u)
        except ActuatorTooWeak as exc:
            if not exc.smallest > lo:  # (rounding: the need did not grow)
                lo = u
            else:
                lo = exc.smallest
            continue
        except ValueError as exc:
            return (f"no u_max certifies it: at u_max = {u:.4g} (the least the force allows) the tube no longer fits "
                    f"({str(exc).split(': ', 1)[-1][:160]}...)")
        return (f"the smallest admissible u_max is {u:.4g}, where the model error's force is {tube.model_force:.4g} "
                f"({smallest:.4g} at this one's force)")
    return (f"the smallest admissible u_max is above {lo:.4g} ({smallest:.4g} at this one's force; the force grows "
            f"with u_max, and {tries} rounds did not settle it: the model error may be beyond every actuator)")


def build_tube(cert, S: NDArray, T: NDArray, center: NDArray, rho: float, delta: float,
               disturbance_bound: float, noise_bound: float | Callable[[float], float | NDArray],
               u_max: float = float("inf"), model_error: float = 0.0, system=None, p_max: float = 0.0,
               noise_name: str = "noise_bound", masks: NDArray | None = None,
               labels: list[str] | None = None, search_u_max: bool = True) -> RobustTube:
    """The robust tube of ``cert`` on the set ``S p + T <= 0`` (module docstring), or on the
    local sets of a non-convex one (docs/math.md#robust-tube, *Non-convex sets*).

    Args:
        cert: the :class:`~.certificate.BrakingCertificate` of the law (its brake, ``D``, ZOH).
        S, T: the law's unit rows (a bounded convex set, or the outer rows and every obstacle's faces).
        center: ``c``, a point deep inside (the Chebyshev centre), or ``(K, n)`` one per local set
            (:func:`local_sets`); rho: the largest ``||c - p||_inf`` over the set (over every
            local set and its centre).
        masks: ``(K, R)`` the rows of each local set (None: every row, one set).
        labels: what the messages call each local set (its faces).
        delta: the certified margin.
        disturbance_bound, noise_bound: the declaration, ``>= 0``. ``noise_bound`` may be a
            function of the model error's equivalent force ``wv`` (output feedback: the
            observer's error bound, which that force drives, :func:`estimation_error_bound`):
            it is then re-evaluated at every step of the fixed point below.
        noise_name: what the messages call ``noise_bound`` (output feedback: the observer's bound).
        search_u_max: with a model error, an actuator refusal searches the smallest admissible
            ``u_max`` (the force grows with it: :func:`_model_error_u_max`); False inside that search.
        u_max: the actuator's bound (``inf``: none).
        model_error, system, p_max: a relative error of ``M, K, G`` (needs a finite ``u_max``),
            the law's model, and the largest ``|p|_inf`` in the set: its equivalent force
            (:func:`model_error_force`) joins the declaration, with the speed bound the backup's
            input rows give (iterated to a fixed point).

    Raises:
        ValueError: the tube does not fit ``P_a`` (or one of its local sets): the reason, the
            numbers, and the largest admissible scale of the declaration; an actuator too weak
            for it (:class:`ActuatorTooWeak`), with the smallest admissible ``u_max`` -- with a
            model error, the one at which the force that bound allows fits, or the statement that
            none does.
    """
    centers = np.atleast_2d(np.asarray(center, dtype=np.float64))
    several = centers.shape[0] > 1 or masks is not None
    masks = np.ones((len(centers), len(S)), dtype=bool) if masks is None else np.asarray(masks, dtype=bool)
    noise_of = noise_bound if callable(noise_bound) else (lambda wv, nu=float(noise_bound): nu)
    w, nu = float(disturbance_bound), noise_of(0.0)
    A = B = None
    if system is not None:
        A, B = system.A, system.B
    else:
        A, B = np.zeros_like(cert.Ad), np.zeros_like(cert.Bd)
    wv = 0.0
    for _ in range(30):  # the model error's force needs a speed bound, which the tube's rows give
        nu = noise_of(wv)
        decl = Declaration(cert.Ad, cert.Bd, A, B, cert.h, w, nu, wv)
        alpha, gap, t, reason = _solve(cert, S, T, centers, masks, rho, delta, decl, labels)
        if model_error <= 0.0 or reason is not None:
            break
        n = cert.n
        Fr_v, Fr_p = t["F_r"][:, n:], t["F_r"][:, :n]
        nrm = lambda X: float(np.abs(X).sum(axis=1).max())  # noqa: E731
        # |F_r x + f0| <= u_max on the certified set bounds the speed at the samples
        pull = max(float(np.abs(t["G_c"] @ c).max()) for c in centers)
        v_max = nrm(np.linalg.inv(Fr_v)) * (u_max + nrm(Fr_p) * p_max + pull)
        p_set = p_max
        if np.isfinite(u_max) and alpha > 0.0:  # tighter: the largest |p|, |p'| over the certified polytope(s)
            rows, w0s, smallest, _ = _input_rows_all(cert, alpha, centers, decl)
            if not smallest <= u_max:
                break  # the actuator is too weak already at this force: refused below, with the numbers
            bounds = [certified_state_bounds(cert, S[m], T[m], delta, gap, (rows[0], w0k, *rows[2:]), u_max)
                      for m, w0k in zip(masks, w0s)]
            p_lp, v_lp = max(b[0] for b in bounds), max(b[1] for b in bounds)
            p_set, v_max = min(p_max, p_lp), min(v_max, v_lp)
        wv_new = model_error_force(system, model_error, p_set, v_max, u_max, w, cert.h)
        if wv_new <= wv:
            break
        wv = wv_new * (1.0 + 1e-6)  # a hair above: the fixed point is approached from above
    else:
        raise ValueError(
            f"model_error = {model_error:g}: its equivalent force ({wv:.4g}) and the speed bound it needs do not "
            f"settle (u_max = {u_max:g}); declare a smaller model_error or a larger P_a"
        )
    nu = float(np.max(nu))  # (the messages and the report: the largest component)
    if reason is not None:
        lo, hi = 0.0, 1.0  # the largest scale s of the declaration that fits, by bisection
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if _solve(cert, S, T, centers, masks, rho, delta, decl.scaled(mid))[3] is None:
                lo = mid
            else:
                hi = mid
        extra = f", model_error = {model_error:g}: the model error's force {wv:.4g}" if model_error > 0.0 else ""
        raise ValueError(
            f"the declared uncertainty (disturbance_bound = {w:g}, {noise_name} = {nu:.4g}{extra}) does not fit the "
            f"certified set: {reason} (per period and row, the tube needs up to "
            f"{float(np.max(t['tau_pi'] + t['cl_pi'])):.4g} on the stopping point and "
            f"{float(np.max(t['tau_p'] + t['cl_p'])):.4g} on the position); the largest admissible declaration is "
            f"{lo:.3g} times this one (disturbance_bound <= {lo * w:.4g}, {noise_name} <= {lo * nu:.4g}), or use a "
            f"larger P_a or a smaller delta"
        )
    rows, w0s = None, None
    if np.isfinite(u_max):
        rows, w0s, smallest, k = _input_rows_all(cert, alpha, centers, decl)
        if not smallest <= u_max:
            c = centers[k]
            force, need = "", f"the smallest admissible u_max is {smallest:.4g}"
            if model_error > 0.0:
                force = (f", model_error = {model_error:g}: an equivalent force of at least {wv:.4g} at this u_max"
                         if wv > 0.0 else f", model_error = {model_error:g}, short already before its equivalent force")
                if search_u_max:
                    need = _model_error_u_max(smallest, lambda u: build_tube(
                        cert, S, T, center, rho, delta, disturbance_bound, noise_bound, u, model_error, system, p_max,
                        noise_name, masks, labels, search_u_max=False))
            raise ActuatorTooWeak(
                f"the declared uncertainty (disturbance_bound = {w:g}, {noise_name} = {nu:.4g}{force}) needs more "
                f"input than u_max = {u_max:g}: the robust backup holds the centre "
                f"{np.round(c, 4).tolist()}{f' (local set {labels[k]})' if labels else ''} with |F_p c|_inf = "
                f"{float(np.max(np.abs(cert.F[:, :cert.n] @ c))):.4g} and keeps room for the deviations of the "
                f"declaration along its stop; {need} (or declare less)", smallest)
    f0s = np.array([t["G_c"] @ c for c in centers])
    return RobustTube(
        disturbance_bound=w, noise_bound=nu, alpha=alpha, gap=gap, center=centers[0],
        rho=float(rho), F_r=t["F_r"], f0=t["G_c"] @ centers[0], tp=t["tau_p"], tpi=t["tau_pi"] + gap,
        start_tp=t["start_p"], start_tpi=t["start_pi"] + gap, input_rows=rows, model_force=wv,
        centers=centers if several else None, f0s=f0s if several else None,
        w0s=w0s if several and rows is not None else None,
    )

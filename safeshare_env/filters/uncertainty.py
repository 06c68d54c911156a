r"""The declared uncertainty's bounds that the robust tube takes as inputs.

A relative model error's equivalent force (:func:`model_error_force`, from the integral of the
ZOH map over a period, :func:`integral_norm`) and, under output feedback, the observer's error
bound per component of ``(p, p')`` (:func:`estimation_error_bound`), which that force, the
disturbance and the sensor noise drive. The tube (:mod:`.tube`) tightens its rows by them
(docs/math.md#output-feedback-under-model-error,
docs/math.md#disturbance-noise-and-model-error-under-output-feedback).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["estimation_error_bound", "integral_norm", "model_error_force"]


def integral_norm(H: NDArray, A: NDArray, B: NDArray, h: float, pieces: int = 32) -> NDArray:
    """An upper bound of ``∫_0^h ||H e^{A s} B||_1 ds`` per row of ``H``: on each of ``pieces``
    intervals the larger end value plus half the interval times the Lipschitz constant
    ``||H A||_1 e^{||A|| h} ||B||`` (the variation of ``H e^{A s} B`` in ``s``)."""
    import scipy.linalg

    step = h / pieces
    Es = scipy.linalg.expm(A * step)
    X = B.copy()
    vals = [np.abs(H @ X).sum(axis=1)]
    for _ in range(pieces):
        X = Es @ X
        vals.append(np.abs(H @ X).sum(axis=1))
    v = np.array(vals)
    lip = np.abs(H @ A).sum(axis=1) * np.exp(np.linalg.norm(A, np.inf) * h) * np.linalg.norm(B, np.inf)
    return step * (np.maximum(v[:-1], v[1:]).sum(axis=0) + 0.5 * step * lip * pieces)


def model_error_force(system, eps: float, p_max: float, v_max: float, u_max: float, w: float, h: float) -> float:
    r"""The equivalent force of a relative model error ``eps`` (each entry of ``M, K, G`` off by at
    most ``eps`` of itself, the env's ``model_mismatch``): the true plant
    ``M_t p'' + K_t p' + G_t p = u + d`` is the model's with ``d_m = (M - M_t) p'' + (K - K_t) p'
    + (G - G_t) p``, so ``|d_m|_inf <= eps (|||M||| a + |||K||| v + |||G||| p)`` (``|||.|||`` the
    ∞-norm of the entries' absolute values), where ``p, v`` bound ``|p|_inf, |p'|_inf`` at the
    samples (``p_max, v_max``) grown over a period ``h`` between them, and ``a`` bounds
    ``|p''|_inf`` through ``||M_t^-1|| <= ||M^-1|| / (1 - eps ||M^-1|| |||M|||)`` and ``|u| <= u_max``.

    Raises:
        ValueError: ``eps`` large enough to make ``M_t`` singular, or the bound does not close
            over a period (``h`` times the acceleration's growth rate ``>= 1``).
    """
    nrm = lambda X: float(np.abs(X).sum(axis=1).max())  # noqa: E731
    M, K, G = system.M, system.K, system.G
    Minv = nrm(np.linalg.inv(M))
    shrink = 1.0 - eps * Minv * nrm(M)
    if not shrink > 0.0:
        raise ValueError(f"model_error = {eps:g} may make M singular (eps ||M^-1|| |||M||| = {1.0 - shrink:.3g} >= 1)")
    # a = c0 + c1 v_c + c2 p_c with v_c = v + h a, p_c = p + h v + h^2 a (the state between samples)
    c1 = Minv / shrink * (1.0 + eps) * nrm(K)
    c2 = Minv / shrink * (1.0 + eps) * nrm(G)
    c0 = Minv / shrink * (u_max + w)
    grow = c1 * h + c2 * h * h
    if not grow < 1.0:
        raise ValueError(f"model_error: the acceleration bound does not close over a period ({grow:.3g} >= 1)")
    a = (c0 + c1 * v_max + c2 * (p_max + h * v_max)) / (1.0 - grow)
    v_c, p_c = v_max + h * a, p_max + h * v_max + h * h * a
    return eps * (nrm(M) * a + nrm(K) * v_c + nrm(G) * p_c)


def estimation_error_bound(observer, e0: float, noise_bound: float, disturbance_bound: float,
                           max_steps: int = 2_000_000, model_force: float = 0.0,
                           per_component: bool = False) -> float | NDArray:
    r"""A bound ``Ē`` on ``||x - x̂||_inf`` at every sample for the observer (10) under a force
    ``|d|_inf <= w`` held over each period, a force ``|d_m(t)|_inf <= wv`` that may vary within a
    period (a model error's, :func:`model_error_force`) and a sensor error ``|ñ|_inf <= ν`` on
    ``y = p + ñ``, from a start ``p̂ = y(0)``, ``||v - v̂||_inf <= e0``: the observer's error obeys
    ``e_{k+1} = Φ e_k + W δ_k - W J_0 ñ_k - W J_1 ñ_{k+1}`` (:mod:`.observer`,
    ``W = (I + J_1 C)^-1``, ``δ_k = ∫_0^h e^{A (h - s)} B (d + d_m(t_k + s)) ds`` what the forces
    add to the model's next state, so ``|W δ_k| <= |W B_d| w + ∫_0^h |W e^{A s} B| ds wv``), hence
    ``|e_k| <= |Φ^k| e(0) + Σ_j |Φ^j| (|W δ| + (|W J_0| + |W J_1|) ν 1)`` elementwise; the sums run
    until ``||Φ^j||_inf`` falls below 1/2 and the rest is bounded by the geometric tail of blocks
    of that length (docs/math.md#robust-tube, *Output feedback*; #output-feedback-under-model-error).

    Raises:
        ValueError: the observer's ``Φ`` does not contract within ``max_steps`` periods.

    With ``per_component`` the bound is returned per component of ``(p, p')`` (a ``(2n,)`` array:
    the position's is far smaller, the estimator uses ``y_{k+1}``), from the exact convolution
    instead of ``|Φ^j| |W J|``: the noise ``ñ_m`` (``0 < m < k``) enters ``e_k`` once through
    ``J_1`` and once through ``J_0``, with the coefficient ``Φ^{k-1-m} Z``, ``Z = Φ W J_1 + W J_0``,
    and ``ñ_0`` (the reset's ``p̂ = y_0``, which the first update reads again as ``y_k``) with
    ``Φ^{k-1} Z_0``, ``Z_0 = Φ [I; 0] + W J_0``; so ``|e_k| <= |Φ^k [0; I]| e0 + |Φ^{k-1} Z_0| ν 1 +
    |W J_1| ν 1 + Σ_{j<k-1} |Φ^j Z| ν 1 + Σ_{j<k} (|Φ^j W B_d| w 1 + |Φ^j| ∫|W e^{A s} B| wv)``,
    the largest over ``k`` returned; the sums run until
    ``||Φ^j||_inf <= 1e-9`` and each component adds the tails' ``q / (1 - q)`` times the largest
    (docs/math.md#output-feedback-under-model-error: 17% below the entrywise bound on ``p'`` at the
    poles ``-800 .. -1100``, 3.3 times at ``-200 .. -275``).
    """
    n = observer.n
    Phi = observer.Phi
    C = np.hstack([np.eye(n), np.zeros((n, n))])
    W = np.linalg.inv(np.eye(2 * n) + observer.J1 @ C)
    Ad, Bd = observer.system.discretize(observer.h)
    if per_component:
        return _per_component_error_bound(observer, W, Bd, e0, noise_bound, disturbance_bound, model_force, max_steps)
    drive = np.abs(W @ Bd).sum(axis=1) * disturbance_bound  # per step, |W B_d d|
    if model_force > 0.0:  # per step, |W ∫ e^{A s} B d_m|: the force may vary within the period
        drive = drive + integral_norm(W, observer.system.A, observer.system.B, observer.h) * model_force
    noise = (np.abs(W @ observer.J0).sum(axis=1) + np.abs(W @ observer.J1).sum(axis=1)) * noise_bound
    start = np.concatenate([np.full(n, noise_bound), np.full(n, e0)])
    X = np.eye(2 * n)
    transient = start.copy()
    steady = np.zeros(2 * n)
    for k in range(max_steps):
        A = np.abs(X)
        steady += A @ drive + A @ noise
        X = Phi @ X
        transient = np.maximum(transient, np.abs(X) @ start)
        q = float(np.abs(X).sum(axis=1).max())
        if q <= 0.5:
            break
    else:
        raise ValueError(f"the observer's error map does not contract within {max_steps} periods")
    # beyond k + 1 steps: every block of k + 1 powers is at most q times the previous one
    steady *= 1.0 / (1.0 - q)
    return float(np.max(transient) + np.max(steady))


def _per_component_error_bound(observer, W: NDArray, Bd: NDArray, e0: float, nu: float, w: float, wv: float,
                               max_steps: int) -> NDArray:
    """:func:`estimation_error_bound` per component of ``(p, p')``, from the exact convolution
    (its docstring): ``(2n,)``, the largest over ``k`` of the bound on ``|e_k|``."""
    n = observer.n
    Phi = observer.Phi
    l1 = lambda X: np.abs(X).sum(axis=1)  # noqa: E731
    WJ0, WJ1, WB = W @ observer.J0, W @ observer.J1, W @ Bd
    Z = Phi @ WJ1 + WJ0  # a sample's coefficient, once through J_1 and once through J_0
    Z0 = Phi[:, :n] + WJ0  # the first sample's: the reset's p̂ = y_0 and the first update's J_0 y_0
    wint = integral_norm(W, observer.system.A, observer.system.B, observer.h) * wv if wv > 0.0 else np.zeros(2 * n)
    last = l1(WJ1) * nu  # the newest sample, y_k through J_1
    best = np.concatenate([np.full(n, nu), np.full(n, e0)])  # e_0 = (-ñ_0, e_v(0))
    s_z = np.zeros(2 * n)  # Σ_{j <= k-2} |Φ^j Z| ν 1: the samples between the first and the newest
    s_d = np.zeros(2 * n)  # Σ_{j <= k-1} |Φ^j W B_d| w 1 + |Φ^j| ∫|W e^{As} B| wv: the forces
    X = np.eye(2 * n)  # Φ^{k-1}
    for _ in range(max_steps):
        s_d = s_d + l1(X @ WB) * w + np.abs(X) @ wint
        first = l1((Phi @ X)[:, n:]) * e0 + l1(X @ Z0) * nu  # e_v(0) through Φ^k, ñ_0 through Φ^{k-1} Z0
        best = np.maximum(best, first + last + s_z + s_d)  # the bound on |e_k|
        s_z = s_z + l1(X @ Z) * nu
        X = Phi @ X
        q = float(np.abs(X).sum(axis=1).max())
        if q <= 1e-9:
            break
    else:
        raise ValueError(f"the observer's error map does not contract within {max_steps} periods")
    # beyond: the sums' blocks of as many powers are q times the previous one, elementwise
    # |Φ^{mK} Y| <= q^m max(Y) 1, and the start's terms the same (they are in best)
    tail = q / (1.0 - q) * (float(np.max(s_z)) + float(np.max(s_d)) + float(np.max(best)))
    return np.maximum(best, last + s_z + s_d) + tail

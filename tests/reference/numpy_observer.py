"""The observer's update (10)-(12) of the numpy oracle, one period (the kernels run it inside the
output law); ``reference.numpy_law`` re-exports it."""

from __future__ import annotations

from numpy.typing import ArrayLike

from safeshare_env.filters.observer import LuenbergerObserver

__all__ = ["observer_update"]


def observer_update(obs: LuenbergerObserver, y: ArrayLike, u: ArrayLike) -> None:
    """Advance one inner period: ``u`` was held over ``[t_k, t_k + h]``, ``y = p(t_k + h)``.

    Parameters
    ----------
    y : array_like, shape (N, n)
        New measurement ``y_{k+1}``.
    u : array_like, shape (N, n)
        Input ``u_s`` applied over the period that just ended.
    """
    y_ = obs._batch(y, "y", obs.num_envs)
    u_ = obs._batch(u, "u", obs.num_envs)
    obs.x_hat = (
        obs.x_hat @ obs._Phi_T + u_ @ obs._Gu_T + obs._y_prev @ obs._Gy0_T + y_ @ obs._Gy1_T
    )
    obs._y_prev = y_.copy()
    obs.t += obs.h

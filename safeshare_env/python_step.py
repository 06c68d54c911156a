"""The inner periods of an operator step for laws stepped in Python, for a batch of N >= 1 envs.

The ``state`` and ``output`` filters run compiled (:mod:`.law`). The filters written with numpy
-- the CBF-QP, the projection, and the tests' numpy oracle of the law -- are called once per
inner period, here: by the single env (a batch of one) and by the vector env alike, so that
this loop, like the compiled one, exists once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = ["Periods", "python_law_periods"]


class Periods(NamedTuple):
    """What ``K`` inner periods leave: the batch's state ``(N, 2n)`` and time, the applied inputs'
    sum ``(N, n)``, the violating inner samples ``(N,)``, the least inner margin ``(N,)``, whether
    the law passed ``u_h`` untouched at every period ``(N,)``, and the state at the law's last
    sample ``(N, 2n)`` (what an output law's estimate is compared with)."""

    state: NDArray
    t: Any
    u_sum: NDArray
    inner_violations: NDArray
    min_inner: NDArray
    all_uh: NDArray
    law_state: NDArray


def python_law_periods(
    law: Any | None,
    state: NDArray,
    t: Any,
    u_h: NDArray,
    K: int,
    h: float,
    AdT: NDArray,
    BdT: NDArray,
    actuate: Callable[[NDArray], NDArray],
    margin: Callable[[NDArray], NDArray],
    measure: Callable[[NDArray], NDArray],
    reference: Callable[[Any], tuple[NDArray, NDArray, NDArray]] | None = None,
    d: NDArray | None = None,
) -> Periods:
    """Step a batch ``K`` periods of ``h`` under ``law`` (None: unfiltered, ``u_s = u_h``).

    At each period the law reads ``measure(state)`` (and the task's ``reference(t)``, if
    tracking) and returns ``u_s``; the actuator ``actuate`` limits it; the plant takes the exact
    ZOH step ``x+ = x A_d^T + (u + d) B_d^T``; ``margin(p)`` is the set's margin per env.
    ``t``: the envs' times (a float for the single env, ``(N,)`` for the vector env).
    """
    N, n = u_h.shape
    u_sum = np.zeros((N, n))
    viol = np.zeros(N, dtype=np.int64)
    min_inner = np.full(N, np.inf)
    all_uh = np.ones(N, dtype=bool)
    law_state = state
    if law is not None:
        law.begin_step()
    for _ in range(K):
        if law is None:
            u = u_h
        else:
            u = law(t, measure(state), u_h, None if reference is None else reference(t))
            law_state = state
            all_uh &= np.all(u == u_h, axis=-1)
        u = actuate(u)
        state = state @ AdT + (u if d is None else u + d) @ BdT
        t = t + h
        u_sum += u
        mg = margin(state[:, :n])
        viol += mg < 0.0
        np.minimum(min_inner, mg, out=min_inner)
    return Periods(state, t, u_sum, viol, min_inner, all_uh, law_state)

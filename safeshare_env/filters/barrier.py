r"""The regions (5) of the shared-control law as batched array functions (Section IV-A).

:meth:`SharedControlLaw.classify <safeshare_env.filters.shared_control.SharedControlLaw.classify>`
(the region of a batch of states: the vector env's resets, Fig. 1 of the paper) and the
Python-path ``step_info`` use them on arrays of any leading shape ``(..., R)``: the compiled law's
per-row tests (:mod:`safeshare_env.law.regions`) as numpy ufuncs. The rest of the law -- the
reference (6), the controller (9) and its Lyapunov function (13), the switch (14) -- runs only
as the compiled kernels (:mod:`safeshare_env.law`); its numpy twin is the tests' oracle
(``tests/reference/numpy_law.py``).

Row coordinates: for unit rows ``s_j`` of the admissible set, ``x_j = s_j p + t_j`` (a signed
distance, negative inside) and ``x'_j = s_j p'``.

References:
    J. Jiang and A. Astolfi, "State and Output-Feedback Shared-Control for a Class of Linear
    Constrained Systems", eq. (5).
"""

from __future__ import annotations

import functools
from typing import Any

from numpy.typing import NDArray

from ..law.regions import row_in_danger, row_safe as _row_safe

__all__ = ["row_regions", "row_danger", "row_safe"]


@functools.cache
def _ufunc(name: str) -> Any:
    """The compiled law's own test (5) (:mod:`safeshare_env.law.regions`) as a numpy ufunc over
    arrays of any shape: the same source compiled a second way, so one implementation. Built on
    first use (loading it costs a process about 0.2 s; most never classify a batch)."""
    from numba import vectorize

    scalar = {"danger": row_in_danger, "safe": _row_safe}[name]
    return vectorize(["boolean(float64, float64, float64)"], cache=True)(scalar.py_func)


def row_danger(x: NDArray, xd: NDArray, b1: float) -> NDArray:
    """The danger flags of :func:`row_regions` alone (what the operator's authority needs)."""
    return _ufunc("danger")(x, xd, b1)


def row_safe(x: NDArray, xd: NDArray, b2: float) -> NDArray:
    """The safe flags of :func:`row_regions` alone."""
    return _ufunc("safe")(x, xd, b2)


def row_regions(x: NDArray, xd: NDArray, b1: float, b2: float) -> tuple[NDArray, NDArray]:
    r"""Per-row danger and safe flags of (5), ``b2 > b1 > 0``.

    - danger: ``-b1 <= x_j < 0`` and ``x'_j >= f_{b1}(x_j)``; a row already violated
      (``x_j >= 0``) is in danger too (the emergency case);
    - safe: ``x_j < 0`` and (``x_j < -b2`` or ``x'_j <= f_{b2}(x_j)``).

    A group's danger set ``R_d^i`` is "some row of the group in danger", its safe set ``R_s^i``
    "every row of the group safe"; the hysteresis set ``R_h^i`` is neither. Overall
    ``R_d = ∪ R_d^i`` (some row in danger), ``R_s = ∩ R_s^i`` (every row safe).

    These are (5) as printed. The sampled law adds to danger every row that the operator's input,
    held one period, would take out of the certified set (:mod:`.certificate`).

    Returns:
        ``(danger, safe)``, boolean arrays shaped like ``x``.
    """
    return row_danger(x, xd, b1), row_safe(x, xd, b2)

r"""The regions (5) of a row ``x = s p + t``, ``x' = s p'``: danger, safe, and the hysteresis between.

Written without branches (``&``, ``|`` on the comparisons: the same values, NaN included), so
that the stages' loops over envs vectorise with the very functions the full kernel calls.
"""

from __future__ import annotations

from numba import njit

from .layout import JIT_INLINE


@njit(**JIT_INLINE)
def row_in_danger(x, xd, b1):
    """Row in danger (5): ``-b1 <= x < 0`` and ``x' >= 1/(x + b1) - 1/b1``, or violated (``x >= 0``)."""
    return (x >= -b1) & ((x >= 0.0) | ((xd + 1.0 / b1) * (x + b1) >= 1.0))


@njit(**JIT_INLINE)
def row_safe(x, xd, b2):
    """Row safe (5): ``x < 0`` and (``x < -b2`` or ``x' <= 1/(x + b2) - 1/b2``)."""
    return (x < 0.0) & ((x < -b2) | ((xd + 1.0 / b2) * (x + b2) <= 1.0))


@njit(**JIT_INLINE)
def region_code(danger, safe):
    """The region of a state as the info reports it: 2 danger, 0 safe, 1 the hysteresis band between."""
    return 2.0 if danger else (0.0 if safe else 1.0)

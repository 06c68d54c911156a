r"""The regions (5) of a row ``x = s p + t``, ``x' = s p'``: danger, safe, and the hysteresis between."""

from __future__ import annotations

from numba import njit

from .layout import JIT_INLINE


# -- the regions (5) -------------------------------------------------------------------------
@njit(**JIT_INLINE)
def row_in_danger(x, xd, b1):
    """Row in danger (5): ``-b1 <= x < 0`` and ``x' >= 1/(x + b1) - 1/b1``, or violated (``x >= 0``)."""
    if x < -b1:
        return False
    if x >= 0.0:
        return True
    return (xd + 1.0 / b1) * (x + b1) >= 1.0


@njit(**JIT_INLINE)
def row_safe(x, xd, b2):
    """Row safe (5): ``x < 0`` and (``x < -b2`` or ``x' <= 1/(x + b2) - 1/b2``)."""
    return x < 0.0 and (x < -b2 or (xd + 1.0 / b2) * (x + b2) <= 1.0)

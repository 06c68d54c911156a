"""Input validation shared by the plant, the sets and the filters.

One helper turns user input into a float array and names the argument, the expected shape and
the actual one in its error, in the manner of ``python-control``'s ``_ssmatrix``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["as_array", "check_positive", "check_keywords"]


def as_array(
    value: ArrayLike,
    name: str,
    shape: Sequence[int | str],
    *,
    allow_nonfinite: bool = False,
) -> NDArray[np.float64]:
    """Return ``value`` as a float64 array of ``shape``; raise a named error otherwise.

    Args:
        value: what the user passed.
        name: the argument's name, used in the error message (``"M"``, ``"S"``...).
        shape: the expected shape; an ``int`` fixes a dimension, a ``str`` names a free one
            (``"m"``) that any size matches.
        allow_nonfinite: accept ``nan``/``inf`` entries.

    Raises:
        TypeError: ``value`` is not numeric.
        ValueError: wrong shape or non-finite entries.
    """
    if value is None:
        raise TypeError(f"{name} is required: expected an array of shape {_fmt(shape)}, got None")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(
            f"{name} must be a real numeric array of shape {_fmt(shape)}, got {type(value).__name__}"
        ) from exc
    if np.iscomplexobj(np.asarray(value)):
        raise TypeError(f"{name} must be real, got complex entries")
    if arr.ndim == 0 and len(shape) == 2 and shape[0] == shape[1] == 1:
        arr = arr.reshape(1, 1)
    if arr.ndim != len(shape) or any(
        isinstance(s, int) and s != a for s, a in zip(shape, arr.shape)
    ):
        raise ValueError(f"{name} has shape {arr.shape} but should be {_fmt(shape)}")
    if not allow_nonfinite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries (nan or inf): {arr!r}")
    return arr


def check_positive(value: Any, name: str, *, strict: bool = True) -> float:
    """Return ``value`` as a finite float that is > 0 (or >= 0 if not ``strict``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    v = float(value)
    if not np.isfinite(v) or (v <= 0 if strict else v < 0):
        op = "> 0" if strict else ">= 0"
        raise ValueError(f"{name} must be finite and {op}, got {value!r}")
    return v


def check_keywords(given: dict[str, Any], allowed: Sequence[str], where: str) -> None:
    """Refuse unknown keyword arguments by name (no catch-all ``**kwargs`` that swallows typos)."""
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise TypeError(
            f"{where} got unknown keyword(s) {unknown}; expected some of {sorted(allowed)}"
        )


def _fmt(shape: Sequence[int | str]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"

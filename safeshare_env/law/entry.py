"""A compiled kernel entered without numba's dispatcher: the single env's calls.

A call through a numba dispatcher types its arguments each time (about half the cost of a call
at ``n = 2``); the single env's arguments never change type, so after the first call it enters
the compiled overload's entry point directly.
"""

from __future__ import annotations

import copy
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

__all__ = ["SingleEntry", "entry_point"]


def entry_point(dispatcher: Any, args: tuple) -> Any:
    """The compiled entry point of ``dispatcher`` for the types of ``args`` (which it has just
    been called with), called without the dispatcher's per-call typing; the dispatcher itself if
    there is none (``NUMBA_DISABLE_JIT``, or a type the lookup does not find).

    Found once per process for each dispatcher and kind of arguments (:func:`_kind`): numba's
    ``typeof`` of a call's 20 arguments costs 0.3-0.8 ms, which every new env would otherwise pay
    at its first step and at the first step the pass-through stage leaves."""
    overloads = getattr(dispatcher, "overloads", None)
    if not overloads:
        return dispatcher
    kinds = tuple(_kind(a) for a in args)
    key = (dispatcher, len(overloads), kinds)  # (the dispatcher itself: an id could be reused after it is freed)
    entry = None if None in kinds else _ENTRIES.get(key)
    if entry is None:
        from numba import typeof

        cres = overloads.get(tuple(typeof(a) for a in args))
        if cres is None:
            return dispatcher
        entry = cres.entry_point
        if None not in kinds:
            _ENTRIES[key] = entry
    return entry


#: :func:`entry_point`'s finds, by dispatcher, its number of overloads and the arguments' kinds
_ENTRIES: dict[tuple, Any] = {}


def _kind(a: Any) -> tuple | None:
    """What numba's type of an argument depends on, cheaply: for an array its dtype, dimensions,
    layout and flags; for a bool, int or float its Python type (the kernels' scalars are small);
    None for anything else (then :func:`entry_point` types it)."""
    t = type(a)
    if t is np.ndarray:
        f = a.flags
        return (a.dtype.str, a.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned)
    if t is bool or t is float or (t is int and -(2**62) < a < 2**62):
        return (t,)
    return None


class SingleEntry:
    """:meth:`run_all` for a stage (``kernel`` and :meth:`_arguments`): the single env's call.

    After the first call the kernel is entered through its compiled overload for these argument
    types (:func:`entry_point`), without the dispatcher's typing of its arguments
    (about half the cost of the call at ``n = 2``: measured 1.07 -> 0.57 us for the output
    stage); the arguments' types never change here. The entry point and the arguments are not
    pickled (nor copied): they are rebuilt on the first call.
    """

    kernel: Callable
    _entry: Any = None
    _head: tuple = ()
    _tail: tuple = ()

    def _arguments(self) -> tuple[tuple, tuple]:
        raise NotImplementedError

    def run_all(self, X: NDArray) -> int:
        """The stage on all the envs: the number left to the full kernel (in ``rest``). ``X`` must
        be ``(num_envs, 2n)`` C-order float64."""
        entry = self._entry
        if entry is not None:
            return entry(*self._head, X, *self._tail)
        self._head, self._tail = self._arguments()
        args = (*self._head, X, *self._tail)
        k = self.kernel(*args)
        self._entry = entry_point(self.kernel, args)
        return k

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for k in ("_entry", "_head", "_tail"):
            state.pop(k, None)
        return state

    def __deepcopy__(self, memo: dict) -> "SingleEntry":
        """A copy with its own buffers and the same compiled kernel (stateless: a deep copy of a
        numba dispatcher serialises its function, about 1.7 ms, most of a copied env's cost)."""
        new = object.__new__(type(self))
        memo[id(self)] = new
        state = self.__getstate__()
        state.pop("kernel", None)
        new.__dict__.update(copy.deepcopy(state, memo))
        kernel = self.__dict__.get("kernel")
        if kernel is not None:
            new.kernel = kernel
        return new

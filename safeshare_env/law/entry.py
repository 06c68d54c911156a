"""A compiled kernel entered without numba's dispatcher: the single env's calls.

A call through a numba dispatcher types its arguments each time (about half the cost of a call
at ``n = 2``); the single env's arguments never change type, so after the first call it enters
the compiled overload's entry point directly.
"""

from __future__ import annotations

import copy
from typing import Any, Callable

from numpy.typing import NDArray

__all__ = ["SingleEntry", "entry_point"]


def entry_point(dispatcher: Any, args: tuple) -> Any:
    """The compiled entry point of ``dispatcher`` for the types of ``args`` (which it has just
    been called with), called without the dispatcher's per-call typing; the dispatcher itself if
    there is none (``NUMBA_DISABLE_JIT``, or a type the lookup does not find)."""
    overloads = getattr(dispatcher, "overloads", None)
    if not overloads:
        return dispatcher
    from numba import typeof

    cres = overloads.get(tuple(typeof(a) for a in args))
    return dispatcher if cres is None else cres.entry_point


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
        kernel = state.pop("kernel", None)
        new.__dict__.update(copy.deepcopy(state, memo))
        if kernel is not None:
            new.kernel = kernel
        return new

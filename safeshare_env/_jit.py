"""numba's compile options of every kernel of the package (one home).

Cached machine code (``cache=True``: compiled once per machine, loaded from ``__pycache__``
after), and no reference-counted runtime (``_nrt=False``): the kernels allocate nothing (their
scratch is the caller's workspace), so the array views they cut are free, where each would
otherwise cost atomic reference counts (docs/kernels.md).
"""

from __future__ import annotations

from numba.core.registry import cpu_target

JIT = {"cache": True, "_nrt": False}
#: the same, for a helper inlined into its callers at numba's IR level
JIT_INLINE = {**JIT, "inline": "always"}

__all__ = ["JIT", "JIT_INLINE"]


def _type_builtins_first() -> None:
    """Install numba's typing templates now, before the first kernel is compiled or looked up.

    A cached kernel's first lookup refreshes numba's *target* context first, which imports the
    modules whose ``@overload`` templates of ``operator.getitem`` and ``setitem`` (strings, typed
    lists and dicts, literal tuples) then reach the typing context ahead of numba's array
    templates: every array index the kernels type is then tried against seven overloads that
    refuse it (42,000 tries in one compile of the law). Installed here, the array templates come
    first. The compiled code is the same; the cold compile is shorter (measured: 33-35 s against
    38-43 s for Box-v0's ``state`` and ``output``, docs/performance.md). numba's internals: an
    error here costs only that time, so it is not raised."""
    try:
        cpu_target.typing_context.refresh()
    except Exception:  # pragma: no cover - a numba without this registry: nothing to order
        pass


_type_builtins_first()

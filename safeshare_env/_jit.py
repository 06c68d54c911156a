"""numba's compile options of every kernel of the package (one home).

Cached machine code (``cache=True``: compiled once per machine, loaded from ``__pycache__``
after), and no reference-counted runtime (``_nrt=False``): the kernels allocate nothing (their
scratch is the caller's workspace), so the array views they cut are free, where each would
otherwise cost atomic reference counts (docs/kernels.md).
"""

from __future__ import annotations

JIT = {"cache": True, "_nrt": False}
#: the same, for a helper inlined into its callers at numba's IR level
JIT_INLINE = {**JIT, "inline": "always"}

__all__ = ["JIT", "JIT_INLINE"]

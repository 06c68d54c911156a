"""numba's compile options of every kernel of the package (one home).

Cached machine code (``cache=True``: compiled once per machine, loaded from ``__pycache__``
after), and no reference-counted runtime (``_nrt=False``): the kernels allocate nothing (their
scratch is the caller's workspace), so the array views they cut are free, where each would
otherwise cost atomic reference counts. Every function of the package that a kernel calls is
inlined into it by LLVM (:func:`_inline_package_callees`; docs/kernels.md).
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Callable, Iterator

from numba.core.registry import cpu_target

JIT = {"cache": True, "_nrt": False}
#: the same, for a helper inlined into its callers at numba's IR level
JIT_INLINE = {**JIT, "inline": "always"}

__all__ = ["JIT", "JIT_INLINE", "PACKAGE_SYMBOL", "vectorize_compiles"]

#: how the package's compiled functions' symbols begin (numba's Itanium mangling of the module
#: path ``safeshare_env.``)
PACKAGE_SYMBOL = "_ZN13safeshare_env"
#: how a literal argument type (a size fixed at compile time) shows in a mangled symbol
LITERAL = "Literal_5bint_5d"
#: LLVM's loop-vectoriser option: the most run-time overlap checks it adds to a loop, and its default
OVERLAP_CHECKS_OPTION, OVERLAP_CHECKS_DEFAULT = "-vectorize-memory-check-threshold", 128
#: the limit while a stage compiles: no loop of the stages needs as many (a few hundred at n = 3)
OVERLAP_CHECKS_STAGE = 100_000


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


def _inline_package_callees() -> None:
    """Have LLVM inline every function of the package into the sized kernel that calls it.

    numba compiles each ``@njit`` function into a library of its own and links its callees'
    code into its caller's module, where LLVM's inliner weighs them by size: the law's
    per-equation functions (``switch_period``, ``certified_limit``, ...) are too large, so each
    stayed a call, and numba passes every array argument as its fields (pointer, shape, strides:
    7 to 11 words), about 130 words pushed per call, with the callee's views of the constants
    cut again at each call. Marked ``alwaysinline`` as they are linked into a function sized for
    its problem (literal sizes, :func:`.law.step.sized_step_envs`; their ``linkonce_odr`` copies,
    never the library's own entry points), they become the caller's code: the arguments are
    registers and the views loop invariants. The same operations in the same order (numba
    sets no fast-math flags, so LLVM reorders no floating-point arithmetic); the same bits
    (tests/test_kernels.py). Measured (docs/performance.md): an env the pass-through stage
    leaves 5.1 -> 1.8 us per step, for no cold compile beyond the spread. numba's internals
    (``CPUCodeLibrary._optimize_final_module``): if they change, the kernels stay as they were,
    only slower, so a failure here is not raised."""
    try:
        from llvmlite import binding as llvm
        from numba.core.codegen import CPUCodeLibrary
    except ImportError:  # pragma: no cover - a numba without this codegen: calls stay calls
        return
    original = CPUCodeLibrary._optimize_final_module
    if getattr(original, "inlines_package_callees", False):
        return
    linked, external = llvm.Linkage.linkonce_odr, llvm.Linkage.external

    def optimize_final_module(self: Any) -> Any:
        try:
            functions = [fn for fn in self._final_module.functions if not fn.is_declaration]
            # a function sized for its problem (its arguments hold literal sizes): the generic
            # kernel's, of run-time sizes, would grow by each inlined loop's vector versions (its
            # first compile 45 -> 107 s of CPU), so it keeps its calls
            sized = any(fn.linkage == external and fn.name.startswith(PACKAGE_SYMBOL) and LITERAL in fn.name
                        for fn in functions)
            for fn in functions if sized else ():
                if fn.linkage == linked and fn.name.startswith(PACKAGE_SYMBOL):
                    fn.add_function_attribute("alwaysinline")
        except Exception:  # pragma: no cover - see the docstring: only the speed is at stake
            pass
        return original(self)

    optimize_final_module.inlines_package_callees = True  # type: ignore[attr-defined]
    CPUCodeLibrary._optimize_final_module = optimize_final_module


@contextmanager
def _overlap_checks(limit: int) -> Iterator[None]:
    """LLVM's loop vectoriser allowed ``limit`` run-time overlap checks per loop, for the block
    (the option is LLVM's, global to the process: restored to LLVM's default after)."""
    from llvmlite import binding as llvm

    llvm.set_option("", f"{OVERLAP_CHECKS_OPTION}={int(limit)}")
    try:
        yield
    finally:
        llvm.set_option("", f"{OVERLAP_CHECKS_OPTION}={OVERLAP_CHECKS_DEFAULT}")


def vectorize_compiles(dispatcher: Any, when: Callable[[tuple], bool]) -> Any:
    """``dispatcher``, its every compile for argument types that ``when`` accepts run with LLVM's
    loop vectoriser allowed the overlap checks a stage's loops need; returned for chaining.

    A stage's workspace is one array, each quantity a row of it and the envs along the rows, so
    a loop over the envs reads and writes rows a run-time stride apart. LLVM proves that they do
    not overlap by a check at run time per pair of rows (once per loop, not per env), and gives
    up on a loop that needs more than 128, its default: then the loop stays scalar. The code is
    the same either way but for the vector versions of the loops: the same operations on each
    env, so the same bits (numba sets no fast-math flags). The hook is on the compile itself (a
    build from the cache is the one so compiled), so no caller can compile the scalar build
    into the cache first; a dispatcher rebuilt from a pickle has no hook (the stages rebuild
    theirs from their factory). ``NUMBA_DISABLE_JIT``: nothing to do."""
    compile_ = getattr(dispatcher, "compile", None)
    if compile_ is None or getattr(compile_, "vectorizes", False):
        return dispatcher

    def compile(sig: Any) -> Any:
        if when(tuple(getattr(sig, "args", sig))):
            with _overlap_checks(OVERLAP_CHECKS_STAGE):
                return compile_(sig)
        return compile_(sig)

    compile.vectorizes = True  # type: ignore[attr-defined]
    dispatcher.compile = compile
    return dispatcher


_type_builtins_first()
_inline_package_callees()

"""numba's compile options of every kernel of the package (one home).

Cached machine code (``cache=True``: compiled once per machine, loaded from ``__pycache__``
after), and no reference-counted runtime (``_nrt=False``): the kernels allocate nothing (their
scratch is the caller's workspace), so the array views they cut are free, where each would
otherwise cost atomic reference counts. Every function of the package that a kernel calls is
inlined into it by LLVM (:func:`_inline_package_callees`; docs/kernels.md). Three hooks on how
numba compiles, each for a measured reason and each harmless if numba's internals move: the
order of the typing templates and a memo of scalar typing (a shorter cold compile, the same
code), and the loop vectoriser's limits per kernel (:func:`vectorize_compiles`,
:func:`scalar_compiles`).
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Callable, Iterator

from numba.core.registry import cpu_target

JIT = {"cache": True, "_nrt": False}
#: the same, for a helper inlined into its callers at numba's IR level
JIT_INLINE = {**JIT, "inline": "always"}

__all__ = ["JIT", "JIT_INLINE", "PACKAGE_SYMBOL", "scalar_compiles", "vectorize_compiles"]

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
    first. The compiled code is the same; the cold compile is shorter (docs/performance.md, JIT
    warm-up). numba's internals: an error here costs only that time, so it is not raised."""
    try:
        cpu_target.typing_context.refresh()
    except Exception:  # pragma: no cover - a numba without this registry: nothing to order
        pass


def _replace_once(owner: type, name: str, flag: str, make: Callable[[Any], Any]) -> None:
    """``owner.name`` replaced by ``make(original)``, marked ``flag``; nothing if it already is
    (the package imported twice, e.g. after a reload)."""
    original = getattr(owner, name)
    if getattr(original, flag, False):
        return
    replacement = make(original)
    setattr(replacement, flag, True)
    setattr(owner, name, replacement)


#: the modules of the functions whose typing on numbers :func:`_memoize_scalar_typing` keeps
#: (the operators, the builtins such as ``min``, ``max``, ``range``, ``bool``, and ``math``'s)
PURE_TYPING_MODULES = frozenset({"_operator", "builtins", "math"})


def _memoize_scalar_typing() -> None:
    """Type an operator or a builtin on numbers once per argument types, not at every use.

    numba types each ``a + b``, ``min(a, b)`` or ``range(n)`` of a kernel by trying every
    template registered for that function in turn (arrays', complex numbers', datetimes' ... before
    the scalar one), both when it infers the types and again when it lowers the call: about
    10,000 such resolutions in Box-v0's kernels, with the same answer for the same argument
    types. Kept here per function, typing context and argument types (numbers and
    booleans only, literals included; no keyword arguments), the second and later resolutions are
    a dict lookup. The first is numba's own, which also records the implementation the lowering
    looks up (on the function type, which the memo keeps alive). The compiled code is the same;
    the cold compile is shorter (docs/performance.md, JIT warm-up). numba's internals
    (``BaseFunction.get_call_type``): if they change, typing is as slow as before, so a failure
    here is not raised."""
    try:
        from numba.core import types
        from numba.core.types.functions import BaseFunction
    except ImportError:  # pragma: no cover - a numba without this type: nothing to keep
        return
    numbers = (types.Number, types.Boolean)

    def make(original: Callable) -> Callable:
        memo: dict[tuple, Any] = {}

        def get_call_type(self: Any, context: Any, args: tuple, kws: dict) -> Any:
            key = None
            if (not kws and all(isinstance(a, numbers) for a in args)
                    and getattr(self.typing_key, "__module__", None) in PURE_TYPING_MODULES):
                key = (self, context, tuple(args))
                sig = memo.get(key)
                if sig is not None:
                    return sig
            sig = original(self, context, args, kws)
            if key is not None and sig is not None:
                memo[key] = sig
            return sig

        get_call_type.original = original  # type: ignore[attr-defined]  (for the tests' comparison)
        get_call_type.memo = memo  # type: ignore[attr-defined]
        return get_call_type

    _replace_once(BaseFunction, "get_call_type", "memoized", make)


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
    (tests/test_kernels.py); the envs the pass-through stage leaves step about three times as
    fast (docs/performance.md). numba's internals
    (``CPUCodeLibrary._optimize_final_module``): if they change, the kernels stay as they were,
    only slower, so a failure here is not raised."""
    try:
        from llvmlite import binding as llvm
        from numba.core.codegen import CPUCodeLibrary
    except ImportError:  # pragma: no cover - a numba without this codegen: calls stay calls
        return
    linked, external = llvm.Linkage.linkonce_odr, llvm.Linkage.external

    def make(original: Callable) -> Callable:
        def optimize_final_module(self: Any) -> Any:
            try:
                functions = [fn for fn in self._final_module.functions if not fn.is_declaration]
                # a function sized for its problem (its arguments hold literal sizes): the generic
                # kernel's, of run-time sizes, would grow by each inlined loop's copies (its first
                # compile more than twice as long), so it keeps its calls
                sized = any(fn.linkage == external and fn.name.startswith(PACKAGE_SYMBOL) and LITERAL in fn.name
                            for fn in functions)
                for fn in functions if sized else ():
                    if fn.linkage == linked and fn.name.startswith(PACKAGE_SYMBOL):
                        fn.add_function_attribute("alwaysinline")
            except Exception:  # pragma: no cover - see the docstring: only the speed is at stake
                pass
            return original(self)

        return optimize_final_module

    _replace_once(CPUCodeLibrary, "_optimize_final_module", "inlines_package_callees", make)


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
    return _hook_compiles(dispatcher, "vectorizes", lambda: _overlap_checks(OVERLAP_CHECKS_STAGE), when)


def _hook_compiles(dispatcher: Any, flag: str, context: Callable[[], Any],
                   when: Callable[[tuple], bool] = lambda types: True) -> Any:
    """``dispatcher``, its every compile for argument types that ``when`` accepts (a cache load
    goes through it too) run inside ``context()``; its ``compile`` marked ``flag``, hooked once.
    ``NUMBA_DISABLE_JIT`` (no ``compile``): returned as it is."""
    compile_ = getattr(dispatcher, "compile", None)
    if compile_ is None or getattr(compile_, flag, False):
        return dispatcher

    def compile(sig: Any) -> Any:
        if when(tuple(getattr(sig, "args", sig))):
            with context():
                return compile_(sig)
        return compile_(sig)

    setattr(compile, flag, True)
    dispatcher.compile = compile
    return dispatcher


@contextmanager
def _no_loop_vectorizer() -> Iterator[None]:
    """numba's loop vectoriser off for the compiles in the block (its two switches: the one its
    module passes read, the one its cheap module pass reads from the codegen), restored after."""
    from numba.core import config

    codegen = cpu_target.target_context.codegen()
    saved = config.LOOP_VECTORIZE, getattr(codegen, "_loopvect", None)
    config.LOOP_VECTORIZE = False
    if saved[1] is not None:
        codegen._loopvect = False
    try:
        yield
    finally:
        config.LOOP_VECTORIZE = saved[0]
        if saved[1] is not None:
            codegen._loopvect = saved[1]


def scalar_compiles(dispatcher: Any) -> Any:
    """``dispatcher``, its every compile (and those of the overloads of its callees that it
    compiles) run without LLVM's loop vectoriser; returned for chaining.

    For the generic kernel (:func:`.law.step.step_envs`): its loops run over the problem's sizes
    (2 to 3 states, a handful of rows), read at run time, so each vectorised loop's vector body
    and run-time checks are code that a trip count below the vector width never enters. Without
    them the kernel runs as fast and compiles in less (docs/performance.md, JIT warm-up). The
    same operations either way (numba sets no fast-math flags): the same bits."""
    return _hook_compiles(dispatcher, "scalar", _no_loop_vectorizer)


_type_builtins_first()
_memoize_scalar_typing()
_inline_package_callees()

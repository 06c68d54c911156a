"""The kernels' compile options (``safeshare_env/_jit.py``): LLVM inlines the package's functions
into a sized function that calls them (literal sizes in its arguments), and only there; a stage
compiled under ``vectorize_compiles`` has its loops over envs vectorised, one under ``scalar_compiles``
none; the memo of scalar typing gives numba's own signatures.

A call between two compiled functions passes every array argument as its fields; the law's
per-equation functions are too large for LLVM's inliner to take on its own (docs/kernels.md,
*Compilation and the cache*). The probe here is a callee of 120 instructions, above the inliner's
threshold, called by a function that takes a literal size, compiled in a module of the package
and in one outside it.
"""

from __future__ import annotations

import re

import numba
import numpy as np

import safeshare_env  # noqa: F401  (installs the inlining hook)


def _caller_ir(module: str) -> tuple[str, float]:
    """The optimised LLVM IR of ``caller`` (two calls of ``callee``) compiled for the literal size
    ``n = 2`` (as ``entry`` calls it), all three defined in ``module``, and ``entry``'s value at 1.0."""
    body = "\n".join(f"    x = x * 1.0001 + {k}.0" for k in range(60))
    src = (f"def callee(x):\n{body}\n    return x\n\n\ndef caller(x, n):\n    return callee(x) + callee(x + n)\n\n\n"
           "def entry(x):\n    return caller(x, 2)\n")
    ns = {"__name__": module}
    exec(compile(src, f"<{module}>", "exec"), ns)
    ns["callee"] = numba.njit(cache=False)(ns["callee"])
    caller = ns["caller"] = numba.njit(cache=False)(ns["caller"])
    entry = numba.njit(cache=False)(ns["entry"])
    value = entry(1.0)
    sized = [sig for sig in caller.signatures if "Literal" in str(sig[1])]
    assert sized, f"caller was not compiled for a literal size: {caller.signatures}"
    return caller.inspect_llvm(sized[0]), value


def _calls_of_callee(ir: str) -> int:
    return len(re.findall(r"call [^\n]*@_ZN[^\n]*callee", ir))


def test_package_callees_are_inlined_and_others_are_not():
    inside, v_inside = _caller_ir("safeshare_env._inlining_probe")
    outside, v_outside = _caller_ir("elsewhere._inlining_probe")
    assert _calls_of_callee(outside) == 2  # LLVM's own choice for a callee this large: two calls
    assert _calls_of_callee(inside) == 0  # the package's: inlined
    assert v_inside == v_outside  # the same arithmetic in the same order: the same bits


def _rows_probe():
    """A loop over envs (the columns of one array) writing 12 rows from 12 others, as the stages'
    loops do: LLVM needs about 200 run-time overlap checks (each row written against each other
    row) to vectorise it, above its default of 128."""

    def probe(Z, nc):
        W = Z.T
        for q in range(nc):
            for r in range(12):
                W[q, 12 + r] = 2.0 * W[q, r] + W[q, (r + 1) % 12]

    return numba.njit(cache=False, _nrt=False)(probe)


def _vector_ops(dispatcher) -> int:
    return len(re.findall(r"<\d+ x double>", dispatcher.inspect_llvm(dispatcher.signatures[0])))


def test_vectorize_compiles_lets_llvm_vectorise_a_stage_loop_and_restores_the_limit():
    from safeshare_env._jit import vectorize_compiles

    Z = np.arange(24 * 40, dtype=np.float64).reshape(24, 40) / 7.0
    seen = []
    vectorised = vectorize_compiles(_rows_probe(), lambda types: seen.append(types) or True)
    a = Z.copy()
    vectorised(a, 40)  # compiled at the first call, under the hook
    assert len(seen) == 1 and len(seen[0]) == 2  # the hook saw the argument types
    plain = _rows_probe()
    b = Z.copy()
    plain(b, 40)  # compiled after: LLVM's default limit again
    assert _vector_ops(vectorised) > 0
    assert _vector_ops(plain) == 0  # too many checks for the default: scalar
    assert np.array_equal(a, b)  # the same operations per env: the same bits
    skipped = vectorize_compiles(_rows_probe(), lambda types: False)
    skipped(Z.copy(), 40)
    assert _vector_ops(skipped) == 0  # signatures the hook declines compile as numba compiles them
    assert vectorize_compiles(vectorised, lambda types: True) is vectorised  # hooked once


def _sum_probe():
    """A loop over a run-time length (as the generic kernel's over the state and the rows): LLVM
    vectorises it by default."""

    def probe(a, b, n):
        for c in range(n):
            b[c] = 2.0 * a[c] + b[c]

    return numba.njit(cache=False, _nrt=False)(probe)


def test_scalar_compiles_turns_the_loop_vectoriser_off_for_its_compiles_only():
    from numba.core import config

    from safeshare_env._jit import scalar_compiles
    from safeshare_env.law.step import step_envs

    before = config.LOOP_VECTORIZE
    a, b = np.arange(37.0) / 3.0, np.arange(37.0) / 7.0
    scalar = scalar_compiles(_sum_probe())
    x = b.copy()
    scalar(a, x, 37)
    plain = _sum_probe()
    y = b.copy()
    plain(a, y, 37)  # compiled after: numba's default again
    assert config.LOOP_VECTORIZE == before  # restored
    assert _vector_ops(scalar) == 0
    assert _vector_ops(plain) > 0
    assert np.array_equal(x, y)  # the same operations: the same bits
    assert scalar_compiles(scalar) is scalar  # hooked once
    assert getattr(step_envs.compile, "scalar", False)  # the generic kernel is hooked


def test_scalar_typing_memo_gives_numbas_own_signatures():
    import math
    import operator

    from numba.core import types
    from numba.core.registry import cpu_target
    from numba.core.types.functions import BaseFunction

    get_call_type = BaseFunction.get_call_type
    assert getattr(get_call_type, "memoized", False)
    ctx = cpu_target.typing_context
    cases = [
        (operator.add, (types.float64, types.int64)),
        (operator.mul, (types.IntegerLiteral(2), types.int64)),
        (operator.lt, (types.float64, types.float64)),
        (operator.truediv, (types.int64, types.int64)),
        (min, (types.float64, types.float64)),
        (max, (types.int64, types.float64)),
        (range, (types.int64,)),
        (bool, (types.float64,)),
        (math.exp, (types.float64,)),
    ]
    for fn, args in cases:
        fnty = ctx.resolve_value_type(fn)
        sig = fnty.get_call_type(ctx, args, {})
        assert (fnty, ctx, args) in get_call_type.memo
        assert fnty.get_call_type(ctx, args, {}) is sig  # the second resolution: the memo's
        assert get_call_type.original(fnty, ctx, args, {}) == sig  # numba's own answer
    arr = types.Array(types.float64, 1, "C")
    fnty = ctx.resolve_value_type(operator.getitem)
    fnty.get_call_type(ctx, (arr, types.int64), {})
    assert (fnty, ctx, (arr, types.int64)) not in get_call_type.memo  # arrays: not kept

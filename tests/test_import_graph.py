"""The package's import graph: no cycle, and no module importing one above it in the layering.

(The layering between the packages -- ``safeshare_env`` <- ``agents`` <- ``evaluation`` -- is
``tests/test_layering.py``'s.)

Read from the source with ``ast`` (imports inside functions included), so a lazy import that runs
back up is caught as well as a top-level one. An import of a package's submodule from inside that
package (``from . import x`` in ``pkg/y.py``) does not count as an edge to the package itself.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "safeshare_env"

#: the layering, bottom up: a module may import its own layer and the ones below it. Matched by
#: the longest prefix of the module's dotted name.
LAYERS: dict[str, int] = {
    "safeshare_env._validation": 0,
    "safeshare_env._paths": 0,
    "safeshare_env.system": 0,
    "safeshare_env._set_kernels": 0,
    "safeshare_env._jit": 0,
    "safeshare_env.sets": 1,
    "safeshare_env.law": 2,  # the compiled law: one home per equation
    "safeshare_env.filters": 3,  # the user-facing filters (objects, registry)
    "safeshare_env._vector_kernels": 4,
    "safeshare_env.tasks": 4,
    "safeshare_env.python_step": 4,
    "safeshare_env.env": 5,
    "safeshare_env.render": 5,
    "safeshare_env.frame": 5,  # the readable frame (rgb_array and human)
    "safeshare_env.window": 5,  # the pygame window (optional extra .[play])
    "safeshare_env.wrappers": 6,
    "safeshare_env.vector": 6,
    "safeshare_env.registration": 7,
    "safeshare_env": 8,  # the package's __init__: the public names
    "safeshare_env.integrations": 9,
    "safeshare_env.training": 9,
}
#: inside the compiled law, bottom up (the same rule, one level down)
LAW_LAYERS: dict[str, int] = {
    "safeshare_env.law": 0,
    "safeshare_env.law.layout": 0,
    "safeshare_env.law.regions": 1,
    "safeshare_env.law.rows": 1,
    "safeshare_env.law.reference": 2,
    "safeshare_env.law.backstepping": 2,
    "safeshare_env.law.certificate": 2,
    "safeshare_env.law.observer": 2,
    "safeshare_env.law.switch": 3,
    "safeshare_env.law.step": 4,
    "safeshare_env.law.entry": 4,
    "safeshare_env.law.stage": 5,
    "safeshare_env.law.output_stage": 5,
    "safeshare_env.law.compiled": 6,
}


def _modules() -> dict[str, Path]:
    out = {}
    for f in sorted((ROOT / PACKAGE).rglob("*.py")):
        parts = f.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = f
    return out


def _targets(module: str, is_pkg: bool, node: ast.AST) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    assert isinstance(node, ast.ImportFrom)
    if node.level:
        base = module.split(".") if is_pkg else module.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        mod = ".".join(base + ([node.module] if node.module else []))
    else:
        mod = node.module or ""
    return [mod] + [f"{mod}.{a.name}" for a in node.names]


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for m, f in mods.items():
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            for t in _targets(m, f.name == "__init__.py", node):
                if t in mods and t != m and not m.startswith(t + "."):
                    edges[m].add(t)
    return edges


def _layer(module: str, table: dict[str, int]) -> int:
    best = max((k for k in table if module == k or module.startswith(k + ".")), key=len)
    return table[best]


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_the_package_has_no_import_cycle():
    edges = _graph()
    assert _cycles(edges) == []


def test_no_module_imports_one_above_it():
    edges = _graph()
    up = [
        (a, b) for a, targets in edges.items() for b in targets
        if _layer(b, LAYERS) > _layer(a, LAYERS)
        or (a.startswith("safeshare_env.law") and b.startswith("safeshare_env.law")
            and _layer(b, LAW_LAYERS) > _layer(a, LAW_LAYERS))
    ]
    assert up == [], "imports that run up the layering"


def test_every_module_has_a_layer():
    for m in _modules():
        _layer(m, LAYERS)  # raises ValueError (max of nothing) for a module the table does not place
        if m.startswith("safeshare_env.law"):
            assert m in LAW_LAYERS, m


def test_no_module_of_the_package_is_over_700_lines():
    long = {str(f.relative_to(ROOT)): n for f in (ROOT / PACKAGE).rglob("*.py")
            if (n := len(f.read_text().splitlines())) > 700}
    assert long == {}

"""The package layering: ``safeshare_env`` (the envs and filters) <- ``agents`` (the operators) <-
``evaluation`` (runners, campaigns, reports). A package imports only the layers below it, and the
modules of ``evaluation`` import one another without a cycle (imports inside functions included)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: what each package may not import (the layers above it)
FORBIDDEN = {"safeshare_env": {"agents", "evaluation"}, "agents": {"evaluation"}, "evaluation": set()}


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The absolute names of every module ``path`` imports, at the top or inside functions
    (``from X import y`` counts as ``X`` and ``X.y``: ``y`` may be a submodule)."""
    tree = ast.parse(path.read_text(), str(path))
    package = _module(path).split(".") if path.name == "__init__.py" else _module(path).split(".")[:-1]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_package_imports_a_layer_above_it(package: str) -> None:
    files = _files(package)
    assert files, f"no modules under {package}/"
    bad = [f"{p.relative_to(ROOT)} imports {name}" for p in files for name in sorted(_imports(p))
           if name.split(".")[0] in FORBIDDEN[package]]
    assert not bad, "\n".join(bad)


def test_evaluation_has_no_import_cycle() -> None:
    modules = {_module(p): p for p in _files("evaluation")}
    graph = {m: {i for i in _imports(p) if i in modules and i != m and i != "evaluation"} for m, p in modules.items()}
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        path.append(m)
        for nxt in sorted(graph[m]):
            if state.get(nxt) == 1:
                cycle = path[path.index(nxt):] + [nxt]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        path.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)

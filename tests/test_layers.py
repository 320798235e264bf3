"""The import layers: no cycles, with the imports inside functions counted, and an import
inside a function only where it defers a heavy module (the start-up's, tests/test_startup.py).

The layer order itself is import-linter's contract in pyproject.toml (`lint-imports`, run by
`make test`); these tests check what import-linter does not: that a deferred import is there
for a reason.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("herdflow", "stages")
# Seconds of import each: a command that does not use them must not load them, so these are
# the modules an import inside a function may defer (directly or through a herdflow module).
HEAVY = ("torch", "stable_baselines3", "matplotlib", "rerun", "cv2", "numba", "rich", "ray")


def _module_files() -> dict[str, Path]:
    files = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            files[".".join(parts)] = path
    return files


FILES = _module_files()


def _imported(module: str, node: ast.Import | ast.ImportFrom) -> list[str]:
    """The modules an import statement of ``module`` names (a package's submodule where it is one)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:
        package = module.split(".")
        if FILES[module].name != "__init__.py":
            package = package[:-1]
        package = package[: len(package) - (node.level - 1)]
        base = ".".join(package + ([base] if base else []))
    return [f"{base}.{alias.name}" if f"{base}.{alias.name}" in FILES else base for alias in node.names]


class _Imports(ast.NodeVisitor):
    """A module's imports: at its top (``top``) and inside functions (``deferred``: name, line)."""

    def __init__(self, module: str) -> None:
        self.module, self.depth = module, 0
        self.top: set[str] = set()
        self.deferred: list[tuple[str, int]] = []

    def visit_FunctionDef(self, node: ast.AST) -> None:
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_If(self, node: ast.If) -> None:
        if isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            return  # names for type hints: never imported at run time
        self.generic_visit(node)

    def _import(self, node: ast.Import | ast.ImportFrom) -> None:
        for name in _imported(self.module, node):
            if self.depth:
                self.deferred.append((name, node.lineno))
            else:
                self.top.add(name)

    visit_Import = visit_ImportFrom = _import


def _scan() -> dict[str, _Imports]:
    scans = {}
    for module, path in FILES.items():
        scan = _Imports(module)
        scan.visit(ast.parse(path.read_text(encoding="utf-8")))
        scans[module] = scan
    return scans


SCANS = _scan()


def _with_packages(name: str) -> list[str]:
    """``name`` and the packages above it (importing ``a.b.c`` runs ``a`` and ``a.b`` first)."""
    parts = name.split(".")
    return [".".join(parts[: k + 1]) for k in range(len(parts))]


def _loads_heavy(name: str) -> bool:
    """Whether importing ``name`` at run time loads a :data:`HEAVY` module."""
    seen, todo = set(), _with_packages(name)
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        if current.split(".")[0] in HEAVY:
            return True
        for imported in SCANS[current].top if current in SCANS else ():
            todo.extend(_with_packages(imported))
    return False


def test_imports_inside_functions_only_defer_heavy_modules():
    reasons = []
    for module, scan in SCANS.items():
        for name, line in scan.deferred:
            first = name.split(".")[0]
            if first in PACKAGES or first in HEAVY:
                if not _loads_heavy(name):
                    reasons.append(f"{FILES[module].relative_to(ROOT)}:{line}: {name}")
    assert not reasons, f"these load none of {HEAVY}: import them at the top of the module:\n" + "\n".join(reasons)


def _cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in graph.find_modules_directly_imported_by(node):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            group = []
            while True:
                other = stack.pop()
                on_stack.discard(other)
                group.append(other)
                if other == node:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10_000))
    try:
        for node in sorted(graph.modules):
            if node not in index:
                visit(node)
    finally:
        sys.setrecursionlimit(limit)
    return groups


@pytest.fixture(scope="module")
def graph() -> grimp.ImportGraph:
    # Every import statement counts, the ones inside functions too; type hints' do not.
    return grimp.build_graph(*PACKAGES, include_external_packages=False, exclude_type_checking_imports=True)


def test_no_module_imports_itself_through_others(graph):
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle():
    graph = grimp.ImportGraph()
    for name in ("a", "a.x", "a.y", "a.z"):
        graph.add_module(name)
    graph.add_import(importer="a.x", imported="a.y")
    graph.add_import(importer="a.y", imported="a.x")
    graph.add_import(importer="a.z", imported="a.x")
    assert _cycles(graph) == [["a.x", "a.y"]]

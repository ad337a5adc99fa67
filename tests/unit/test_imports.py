"""The project's import graph: no cycles, no service importing another, no code importing the
tests. A cycle works only while every module in it is imported in a lucky order (or late,
inside a function), and a service that imports another is no longer a process of its own.

Every import counts, at module level and inside functions, except those under
``if TYPE_CHECKING:`` (they never run). A submodule's implicit import of its parent package
is not an edge.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("services", "orchestrator", "deploy", "bench", "scripts")
SERVICES = ("sim", "perception", "force_control", "affordance", "imitation")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imported_names(tree: ast.AST, module: str, is_package: bool) -> Iterator[str]:
    """Every dotted name the module imports: ``from a import b`` gives a.b (a module, or a
    name defined in a); ``import a.b`` gives a.b."""
    package = module if is_package else module.rpartition(".")[0]

    def visit(node: ast.AST) -> Iterator[str]:
        if isinstance(node, ast.If) and _type_checking(node.test):
            for child in node.orelse:
                yield from visit(child)
            return
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*up, *([base] if base else [])])
            for alias in node.names:
                yield f"{base}.{alias.name}"
        for child in ast.iter_child_nodes(node):
            yield from visit(child)

    yield from visit(tree)


def resolve(name: str, mods: dict[str, Path]) -> str | None:
    """The project module a dotted name lives in (a.b.NAME -> a.b), None outside it."""
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (its own parent packages left out)."""
    mods = project_modules()
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        targets = {resolve(imp, mods)
                   for imp in imported_names(tree, name, path.name == "__init__.py")}
        graph[name] = {t for t in targets
                       if t and t != name and not name.startswith(t + ".")}
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component of more than one module."""
    return [_one_cycle(graph, c) for c in components(graph)]


def components(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strong(w)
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
                comps.append(set(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return comps


def _one_cycle(graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """A shortest path from the component's first module back to itself."""
    start = min(comp)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    return paths[v] + [start]
                if w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no cycle in {sorted(comp)}")


def test_the_graph_sees_function_level_imports() -> None:
    graph = import_graph()
    assert "orchestrator.cli.parser" in graph["orchestrator.cli.app"]
    assert "deploy.compose" in graph["orchestrator.sweep.trial"]  # imported inside functions


def test_no_import_cycle() -> None:
    graph = import_graph()
    new = components(graph)
    assert not new, "import cycles:\n" + "\n".join(
        " -> ".join(_one_cycle(graph, c)) for c in new)


def test_a_cycle_is_found_and_named() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert find_cycles(graph) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []


def test_no_service_imports_another() -> None:
    bad = []
    for mod, targets in import_graph().items():
        parts = mod.split(".")
        if len(parts) < 2 or parts[0] != "services" or parts[1] not in SERVICES:
            continue
        for t in sorted(targets):
            tp = t.split(".")
            if len(tp) >= 2 and tp[0] == "services" and tp[1] in SERVICES and tp[1] != parts[1]:
                bad.append(f"{mod} -> {t}")
    assert not bad, "a service imports another (share it through services.common):\n" + \
        "\n".join(bad)


PRODUCT = ("services", "orchestrator", "deploy", "bench")  # what pyproject packages


def test_no_product_code_imports_the_tests() -> None:
    """scripts/ (development tools, not installed) may use tests/support/; nothing shipped
    may."""
    bad = []
    for name, path in project_modules().items():
        if name.split(".")[0] not in PRODUCT:
            continue
        tree = ast.parse(path.read_text())
        for imp in imported_names(tree, name, path.name == "__init__.py"):
            if imp == "tests" or imp.startswith("tests."):
                bad.append(f"{name} -> {imp}")
    assert not bad, "\n".join(sorted(set(bad)))

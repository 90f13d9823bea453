"""The package's shape: no import cycles between its modules, and each public name means one thing.

Every module is parsed (not imported), so an import inside a function or under
``TYPE_CHECKING`` counts as much as one at the top: a cycle hidden in a function is still a
cycle. ``from package import name`` is an edge to the package (its ``__init__``) and, when
``name`` is a submodule, to that submodule; a package's re-exports are the edges its
``__init__`` has to the submodules it imports from.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import atpomdp

PACKAGE_ROOT = Path(atpomdp.__file__).parent


def _modules() -> dict[str, tuple[Path, bool]]:
    """Every module of the package: dotted name -> (file, whether it is a package's __init__)."""
    modules = {}
    for path in sorted(PACKAGE_ROOT.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE_ROOT.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts.pop()
        modules[".".join(parts)] = (path, is_package)
    return modules


def _imported_names(node: ast.Import | ast.ImportFrom, package: str) -> list[str]:
    """The dotted names an import statement may load (a module, or a name inside one)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if node.level:
        base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
        module = ".".join(base + ([node.module] if node.module else []))
    else:
        module = node.module or ""
    return [module] + [f"{module}.{alias.name}" for alias in node.names]


def import_graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports anywhere in its text."""
    modules = _modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, (path, is_package) in modules.items():
        package = name if is_package else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for target in _imported_names(node, package):
                    if target in modules and target != name:
                        graph[name].add(target)
    return graph


def strongly_connected_components(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm, iteratively (the graph has a few hundred modules)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, successors = work[-1]
            for successor in successors:
                if successor not in index:
                    index[successor] = low[successor] = len(index)
                    stack.append(successor)
                    on_stack.add(successor)
                    work.append((successor, iter(sorted(graph[successor]))))
                    break
                if successor in on_stack:
                    low[node] = min(low[node], index[successor])
            else:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    components.append(sorted(component))
    return components


def test_the_cycle_finder_finds_a_cycle_and_only_a_cycle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert sorted(strongly_connected_components(graph)) == [["a", "b", "c"], ["d"], ["e"]]


def test_the_graph_sees_imports_inside_functions_and_package_reexports() -> None:
    graph = import_graph()
    assert "atpomdp.study.vectorized" in graph["atpomdp.study.simulate"]
    assert "atpomdp.storage.db" in graph["atpomdp.storage"]
    # _sql_store imports the storage package inside the function.
    assert "atpomdp.storage" in graph["atpomdp.study.simulate"]


def test_no_import_cycles_in_the_package() -> None:
    graph = import_graph()
    cycles = [c for c in strongly_connected_components(graph) if len(c) > 1]
    described = [
        "; ".join(f"{m} -> {', '.join(sorted(graph[m] & set(c)))}" for m in c) for c in cycles
    ]
    assert not cycles, "modules importing each other (a cycle):\n" + "\n".join(described)


def defined_type_names() -> dict[str, list[str]]:
    """Public type name -> the modules that define it: top-level classes and ``Literal`` aliases
    (``Phase = Literal[...]``), which read as types beside the classes."""
    where: dict[str, list[str]] = defaultdict(list)
    for module, (path, _) in _modules().items():
        for node in ast.parse(path.read_text(), filename=str(path)).body:
            if isinstance(node, ast.ClassDef):
                name = node.name
            elif (
                isinstance(node, ast.Assign)
                and len(node.targets) == 1
                and isinstance(node.targets[0], ast.Name)
                and ast.unparse(node.value).startswith("Literal[")
            ):
                name = node.targets[0].id
            else:
                continue
            if not name.startswith("_"):
                where[name].append(module)
    return where


def test_the_name_finder_sees_classes_and_literal_aliases() -> None:
    where = defined_type_names()
    assert where["TutorSession"] == ["atpomdp.tutoring.session"]
    assert where["Phase"] == ["atpomdp.tutoring.session"]


def test_no_public_type_name_is_defined_in_two_modules() -> None:
    twice = {name: modules for name, modules in defined_type_names().items() if len(modules) > 1}
    assert not twice, f"one name for two things (rename one, or import the other): {twice}"

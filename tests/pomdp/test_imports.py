"""The toolkit's modules import one another without cycles, counting imports inside functions
(and importing a module through its package counts as importing the package)."""

from __future__ import annotations

import ast
from pathlib import Path

import atpomdp.pomdp

PACKAGE = Path(atpomdp.pomdp.__file__).parent


def _module_name(path: Path) -> str:
    parts = ("atpomdp", "pomdp", *path.relative_to(PACKAGE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in PACKAGE.rglob("*.py"):
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module:
                targets.add(node.module)
                targets.update(f"{node.module}.{alias.name}" for alias in node.names)
            elif isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
        graph[_module_name(path)] = targets
    return {
        module: {t for t in targets if t in graph and t != module}
        for module, targets in graph.items()
    }


def test_no_import_cycles_inside_the_toolkit() -> None:
    graph = _imports()
    assert "atpomdp.pomdp.solvers.compiled_search" in graph  # the walk found the modules
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph[module]):
            assert state.get(target) != 1, f"import cycle: {' -> '.join([*path, target])}"
            if target not in state:
                visit(target, [*path, target])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])

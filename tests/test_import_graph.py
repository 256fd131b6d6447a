"""The modules of ``roscom_opt.experiments`` import one another one way: no cycle, lazy imports included.

A function-level import hides a cycle from Python but not from a reader, so every import in a module's
source counts, wherever it stands.
"""
import ast
from pathlib import Path

import roscom_opt.experiments

PACKAGE = "roscom_opt.experiments"
FOLDER = Path(roscom_opt.experiments.__file__).parent


def _imported_modules(node: ast.AST, modules: set[str]) -> set[str]:
    """The sibling modules an import statement names (relative, or absolute through the package)."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    elif isinstance(node, ast.ImportFrom) and node.level == 1:
        base = node.module or ""
        names = [f"{PACKAGE}.{base}" if base else f"{PACKAGE}.{alias.name}" for alias in node.names]
    elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
        names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
    else:
        return set()
    return {name[len(PACKAGE) + 1:].split(".")[0] for name in names if name.startswith(PACKAGE + ".")} & modules


def import_graph() -> dict[str, set[str]]:
    modules = {path.stem for path in FOLDER.glob("*.py") if path.stem != "__init__"}
    return {module: set().union(*(_imported_modules(node, modules)
                                  for node in ast.walk(ast.parse((FOLDER / f"{module}.py").read_text()))))
            for module in modules}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle as a path ``[a, b, ..., a]``, or None."""
    done: set[str] = set()

    def visit(module: str, path: list[str]) -> list[str] | None:
        if module in path:
            return path[path.index(module):] + [module]
        if module in done:
            return None
        for target in sorted(graph[module]):
            cycle = visit(target, path + [module])
            if cycle:
                return cycle
        done.add(module)
        return None

    for module in sorted(graph):
        cycle = visit(module, [])
        if cycle:
            return cycle
    return None


def test_the_experiments_modules_import_one_another_without_a_cycle():
    graph = import_graph()
    assert {"training", "sweep", "plots", "video"} <= set(graph)
    assert "registry" in graph["training"] and "sweep_record" in graph["plots"]  # the parse sees the imports
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_finder_sees_lazy_and_absolute_imports():
    source = "def f():\n    from .b import x\n    import roscom_opt.experiments.c\n"
    modules = {"a", "b", "c"}
    assert set().union(*(_imported_modules(n, modules) for n in ast.walk(ast.parse(source)))) == {"b", "c"}
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None

"""The modules of ``roscom_opt`` import one another one way: no cycle, lazy imports included.

A function-level import hides a cycle from Python but not from a reader, so every import in a module's
source counts, wherever it stands. A package's ``__init__`` is a module like the others: importing a name
it defines (``from . import __version__``) is an import of it.
"""
import ast
from pathlib import Path

import roscom_opt

PACKAGE = "roscom_opt"
FOLDER = Path(roscom_opt.__file__).parent


def module_names() -> dict[str, Path]:
    """Every module of the package by dotted name; a package by its own name (its ``__init__``)."""
    names = {}
    for path in FOLDER.rglob("*.py"):
        parts = (PACKAGE, *path.relative_to(FOLDER).with_suffix("").parts)
        names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return names


def _imported_modules(node: ast.AST, here: str, is_package: bool, modules: set[str]) -> set[str]:
    """The package's modules an import statement in module ``here`` names, relative or absolute."""
    if isinstance(node, ast.Import):
        candidates = [alias.name for alias in node.names]
    elif isinstance(node, ast.ImportFrom):
        if node.level:
            base = here.split(".")
            base = base[:len(base) - node.level + (1 if is_package else 0)]
            source = ".".join(base + ([node.module] if node.module else []))
        else:
            source = node.module or ""
        # `from a import b`: the module a.b if there is one, else the name b of module a.
        candidates = [f"{source}.{alias.name}" if f"{source}.{alias.name}" in modules else source
                      for alias in node.names]
    else:
        return set()
    found = set()
    for name in candidates:
        while name and name not in modules:  # `import roscom_opt.x.y` names roscom_opt.x.y, or its package
            name = name.rpartition(".")[0]
        if name:
            found.add(name)
    return found - {here}


def import_graph() -> dict[str, set[str]]:
    paths = module_names()
    modules = set(paths)
    return {name: set().union(*(_imported_modules(node, name, path.name == "__init__.py", modules)
                                for node in ast.walk(ast.parse(path.read_text()))))
            for name, path in paths.items()}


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


def test_the_package_imports_itself_without_a_cycle():
    graph = import_graph()
    assert {"roscom_opt", "roscom_opt.layer", "roscom_opt.controller", "roscom_opt.experiments.training",
            "roscom_opt.algos.cpo"} <= set(graph)
    # The parse sees relative, lazy and package imports.
    assert "roscom_opt.controller" in graph["roscom_opt.layer"]
    assert "roscom_opt.experiments.registry" in graph["roscom_opt.experiments.training"]
    assert "roscom_opt.layer" in graph["roscom_opt"]
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_finder_sees_lazy_relative_and_package_imports():
    modules = {"pkg", "pkg.a", "pkg.b", "pkg.c", "pkg.sub", "pkg.sub.d"}

    def edges(source, here, is_package=False):
        return set().union(*(_imported_modules(n, here, is_package, modules) for n in ast.walk(ast.parse(source))))

    assert edges("def f():\n    from .b import x\n    import pkg.c\n", "pkg.a") == {"pkg.b", "pkg.c"}
    assert edges("from . import __version__\nfrom . import b\n", "pkg.a") == {"pkg", "pkg.b"}
    assert edges("from ..a import x\nfrom .d import y\n", "pkg.sub.d") == {"pkg.a"}
    assert edges("from .d import y\n", "pkg.sub", is_package=True) == {"pkg.sub.d"}
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None

"""The dependency rule, enforced over the source tree.

hil's leaves (physics, icd, config, io, and the few modules beside them) ← sim_bus, estimator
← hil.app ← hil.cli: a module imports only its own group or the layers below, and sim_bus
and estimator never import each other. No import cycle anywhere, no production module importing
the test suite, and no file of the packages or the tests over MAX_MODULE_LINES.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpers import REPO

PACKAGES = ("hil", "estimator", "sim_bus")

# (layer, group): an import must go to a lower layer, or stay inside its own group.
LAYERS = {"leaves": 0, "sim_bus": 1, "estimator": 1, "app": 2, "cli": 3}


def group_of(module: str) -> str:
    if module == "hil.__main__" or module.startswith("hil.cli"):
        return "cli"
    if module.startswith("hil.app"):
        return "app"
    top = module.split(".")[0]
    return "leaves" if top == "hil" else top


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((REPO / pkg).rglob("*.py"))}


def suite_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted((REPO / "tests").rglob("*.py"))}


def imported(source: str) -> Iterator[tuple[str, list[str]]]:
    """Every absolute import in ``source``, anywhere in it (in functions too): the module, and
    the names a ``from`` import takes from it (none for ``import module``)."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            yield from ((a.name, []) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, [a.name for a in node.names]


def imports_of(path: Path, modules: set[str]) -> set[str]:
    """The project modules ``path`` imports, anywhere in it (in functions too)."""
    found: set[str] = set()
    for module, names in imported(path.read_text(encoding="utf-8")):
        # `from hil.io import jsonout` imports the module hil.io.jsonout
        targets = [f"{module}.{n}" if f"{module}.{n}" in modules else module for n in names] or [module]
        found |= {t for t in targets if t in modules}
    return found


def import_graph() -> dict[str, set[str]]:
    modules = project_modules()
    return {name: imports_of(path, set(modules)) - {name} for name, path in modules.items()}


def edges_against_the_rule(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for src, targets in graph.items():
        for dst in targets:
            a, b = group_of(src), group_of(dst)
            if a != b and LAYERS[b] >= LAYERS[a]:
                bad.append(f"{src} ({a}) imports {dst} ({b})")
    return sorted(bad)


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1:
                found.append(sorted(scc))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_source_tree_has_every_package_and_enough_modules_to_mean_something():
    graph = import_graph()
    assert {group_of(m) for m in graph} == set(LAYERS)
    assert sum(len(t) for t in graph.values()) > 100


def test_every_import_follows_the_dependency_rule():
    assert edges_against_the_rule(import_graph()) == []


def test_no_module_imports_itself_back_through_others():
    assert cycles(import_graph()) == []


def dynamic_or_relative_imports(path: Path) -> list[str]:
    """Imports the graph cannot see: relative ones, importlib.import_module and __import__."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.level > 0:
            found.append(f"{path.name}:{node.lineno}: relative import")
        elif isinstance(node, ast.Call):
            name = ast.unparse(node.func)
            if name in ("importlib.import_module", "import_module", "__import__"):
                found.append(f"{path.name}:{node.lineno}: {name}")
    return found


def test_every_import_is_one_the_graph_sees():
    assert [hit for path in project_modules().values() for hit in dynamic_or_relative_imports(path)] == []


@pytest.mark.parametrize(
    ("src", "dst"),
    [
        ("hil.physics.orbit", "estimator.kernel"),  # a leaf reaching up
        ("estimator.core", "sim_bus.emulator"),  # the two middle packages
        ("sim_bus.boards", "hil.app.pipeline"),  # the middle reaching up
        ("hil.app.pipeline", "hil.cli.demo"),  # the application reaching into the CLI
    ],
)
def test_the_rule_catches_an_edge_against_it(src, dst):
    graph = import_graph()
    graph[src] = graph[src] | {dst}
    assert edges_against_the_rule(graph) == [f"{src} ({group_of(src)}) imports {dst} ({group_of(dst)})"]


def test_the_cycle_check_finds_a_cycle_among_leaves():
    graph = import_graph()
    graph["hil.physics.orbit"] = graph["hil.physics.orbit"] | {"hil.physics.geomag"}
    assert ["hil.physics.geomag", "hil.physics.orbit"] in cycles(graph)


MAX_MODULE_LINES = 500  # a file longer than this holds more than one job: split it along them


def test_no_module_is_longer_than_one_job_needs():
    long = {
        name: n
        for name, path in [*project_modules().items(), *suite_modules().items()]
        if (n := len(path.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES
    }
    assert not long, f"over {MAX_MODULE_LINES} lines: {long}"


def suite_imports(source: str, suite: set[str]) -> list[str]:
    """The test suite's modules (``suite``: their names as a test imports them, and ``tests``)
    that ``source`` imports."""
    return [module for module, _ in imported(source) if module.split(".")[0] in suite]


def suite_names() -> set[str]:
    """What a test's `import X` may name of the suite: its top package and every module's own name."""
    return {"tests", "conftest", *(name.split(".")[-1] for name in suite_modules())} - set(PACKAGES)


def test_no_production_module_imports_the_test_suite():
    suite = suite_names()
    hits = {
        name: found
        for name, path in project_modules().items()
        if (found := suite_imports(path.read_text(encoding="utf-8"), suite))
    }
    assert not hits, f"production code imports the tests: {hits}"


def test_the_suite_check_catches_an_import_of_a_helper():
    suite = suite_names()
    assert "helpers" in suite and "livebus" in suite
    assert suite_imports("def f():\n    from helpers import REPO\n", suite) == ["helpers"]
    assert suite_imports("import tests.helpers\n", suite) == ["tests.helpers"]

"""The dependency rule, enforced over the source tree.

hil's leaves (physics, icd, config, io, and the few modules beside them) ← sim_bus, estimator
← hil.app ← hil.cli: import-linter's contracts in pyproject.toml say it (``lint-imports``, run
by ``dev.py lint``), checked here on grimp's import graph, and each shown to break at an import
against it. What they cannot say is checked by hand: no import cycle among modules (the leaf
packages may import each other, their modules may not go round), no import the graph cannot
see, no production module importing the test suite, and no file over MAX_MODULE_LINES.
"""

from __future__ import annotations

import ast
import copy
from collections.abc import Iterator
from pathlib import Path

import grimp
import pytest
from helpers import REPO
from importlinter import api
from importlinter.contracts.forbidden import ForbiddenContract
from importlinter.contracts.layers import LayersContract

# read by import-linter's own reader, which also sets up what its contracts' checks use
CONFIG = api.read_configuration(str(REPO / "pyproject.toml"))
PACKAGES = tuple(CONFIG["session_options"]["root_packages"])
CONTRACT_TYPES = {"layers": LayersContract, "forbidden": ForbiddenContract}


@pytest.fixture(scope="module")
def graph() -> grimp.ImportGraph:
    """The imports of the packages, in functions and TYPE_CHECKING blocks too; no cache
    written into the tree."""
    return grimp.build_graph(*PACKAGES, cache_dir=None)


def broken_contracts(graph: grimp.ImportGraph) -> list[str]:
    """The ids of the contracts ``graph`` breaks."""
    broken = []
    for options in CONFIG["contracts_options"]:
        contract = CONTRACT_TYPES[options["type"]](
            name=options["name"], session_options=CONFIG["session_options"], contract_options=options
        )
        if not contract.check(copy.deepcopy(graph), verbose=False).kept:  # a check may change it
            broken.append(options["id"])
    return broken


def test_the_graph_has_every_package_and_enough_imports_to_mean_something(graph):
    assert {m.split(".")[0] for m in graph.modules} == set(PACKAGES)
    assert graph.count_imports() > 100


def test_every_import_follows_the_contracts(graph):
    assert broken_contracts(graph) == []


@pytest.mark.parametrize(
    ("src", "dst", "broken"),
    [
        ("hil.physics.orbit", "estimator.kernel", ["layers"]),  # a leaf reaching up
        ("estimator.core", "sim_bus.emulator", ["layers"]),  # the two middle packages
        ("sim_bus.boards", "hil.app.pipeline", ["layers"]),  # the middle reaching up
        ("hil.app.pipeline", "hil.cli.demo", ["layers", "hil-every-module-placed"]),  # into the CLI
        ("hil", "estimator.kernel", ["hil-init-is-a-leaf"]),  # hil/__init__.py, a leaf too
    ],
)
def test_a_contract_breaks_at_an_import_against_the_rule(graph, src, dst, broken):
    bad = copy.deepcopy(graph)
    bad.add_import(importer=src, imported=dst)
    assert broken_contracts(bad) == broken


def test_a_module_of_hil_without_a_layer_breaks_the_exhaustive_contract(graph):
    bad = copy.deepcopy(graph)
    bad.add_module("hil.unplaced")
    assert broken_contracts(bad) == ["hil-every-module-placed"]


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


def module_imports(graph: grimp.ImportGraph) -> dict[str, set[str]]:
    return {m: graph.find_modules_directly_imported_by(m) - {m} for m in graph.modules}


def test_no_module_imports_itself_back_through_others(graph):
    assert cycles(module_imports(graph)) == []


def test_the_cycle_check_finds_a_cycle_among_leaves(graph):
    edges = module_imports(graph)
    edges["hil.physics.orbit"] |= {"hil.physics.geomag"}
    assert ["hil.physics.geomag", "hil.physics.orbit"] in cycles(edges)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((REPO / pkg).rglob("*.py"))}


def suite_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted((REPO / "tests").rglob("*.py"))}


def imported(source: str) -> Iterator[str]:
    """Every absolute import's module in ``source``, anywhere in it (in functions too)."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


def dynamic_imports(path: Path) -> list[str]:
    """Imports the graph cannot see: importlib.import_module and __import__."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Call):
            name = ast.unparse(node.func)
            if name in ("importlib.import_module", "import_module", "__import__"):
                found.append(f"{path.name}:{node.lineno}: {name}")
    return found


def test_every_import_is_one_the_graph_sees():
    assert [hit for path in project_modules().values() for hit in dynamic_imports(path)] == []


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
    that ``source`` imports. Not a contract: the suite is no package the graph can hold, and
    a test imports its helpers by their bare names (pytest's pythonpath)."""
    return [module for module in imported(source) if module.split(".")[0] in suite]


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

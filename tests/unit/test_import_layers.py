"""The import graph: no circles, the two sides apart, the contract packages below both.

Counted with grimp (import-linter's graph library) over every top-level package
the distribution ships (``[tool.setuptools.packages.find]``), so a new contract
package is covered as soon as it is packaged; the finer layer contracts are
import-linter's (``[tool.importlinter]``, also run by ``.ci/run``), run here too.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = ROOT / "pyproject.toml"
SIDES = ("companion", "sitl_plant")


def _packages() -> list[str]:
    include = tomllib.loads(PYPROJECT.read_text())["tool"]["setuptools"]["packages"]["find"]
    return sorted({name.rstrip("*").rstrip(".") for name in include["include"]})


@pytest.fixture(scope="module")
def graph() -> grimp.ImportGraph:
    return grimp.build_graph(*_packages(), include_external_packages=False)


def circles(graph: grimp.ImportGraph) -> list[list[str]]:
    """The strongly connected sets of more than one module (each holds an import circle)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph.modules):
        if root in index:
            continue
        # iterative Tarjan: (module, its imports not yet visited)
        work = [(root, iter(sorted(graph.find_modules_directly_imported_by(root))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            module, todo = work[-1]
            nxt = next(todo, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = len(index)
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph.find_modules_directly_imported_by(nxt)))))
                elif nxt in on_stack:
                    low[module] = min(low[module], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[module])
            if low[module] == index[module]:
                members = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    members.append(m)
                    if m == module:
                        break
                if len(members) > 1:
                    found.append(sorted(members))
    return sorted(found)


def test_the_circle_finder_finds_a_planted_circle_and_nothing_else():
    g = grimp.ImportGraph()
    for m in ("pkg", "pkg.a", "pkg.b", "pkg.c", "pkg.d"):
        g.add_module(m)
    g.add_import(importer="pkg.a", imported="pkg.b")
    g.add_import(importer="pkg.b", imported="pkg.c")
    g.add_import(importer="pkg.c", imported="pkg.a")
    g.add_import(importer="pkg.d", imported="pkg.a")
    assert circles(g) == [["pkg.a", "pkg.b", "pkg.c"]]
    g.remove_import(importer="pkg.c", imported="pkg.a")
    assert circles(g) == []


def test_the_distribution_ships_the_two_sides_and_their_contracts():
    packages = _packages()
    assert set(SIDES) < set(packages)
    assert {"mavlink_defs", "vehicle_defs"} <= set(packages)


def test_no_module_is_part_of_an_import_circle(graph):
    assert len(graph.modules) > 100  # the whole product, not an empty graph
    assert circles(graph) == []


@pytest.mark.parametrize("side, other", [SIDES, SIDES[::-1]])
def test_a_side_never_imports_the_other(graph, side, other):
    crossing = graph.find_matching_direct_imports(import_expression=f"{side}.** -> {other}.**")
    crossing += graph.find_matching_direct_imports(import_expression=f"{side}.** -> {other}")
    crossing += graph.find_matching_direct_imports(import_expression=f"{side} -> {other}.**")
    assert crossing == []


@pytest.mark.parametrize("package", [p for p in _packages() if p not in SIDES])
def test_a_contract_package_imports_neither_side(graph, package):
    for side in SIDES:
        chain = graph.find_shortest_chain(importer=package, imported=side, as_packages=True)
        assert chain is None, f"{package} reaches {side}: {' -> '.join(chain or ())}"


def test_the_import_linter_contracts_are_kept():
    lint_imports = Path(sys.executable).with_name("lint-imports")
    done = subprocess.run(
        [str(lint_imports), "--no-cache", str(PYPROJECT)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert "0 broken" in done.stdout

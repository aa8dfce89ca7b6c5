"""The package's import structure: no cycle among its modules, and data flowing one way.

Read from the sources with :mod:`ast` (nothing is imported), every import counts: module level, inside a
function, under ``if TYPE_CHECKING`` or in a ``try``. Importing ``a.b.c`` runs ``a/__init__.py`` and
``a/b/__init__.py`` first, so it counts as importing those packages too (a module inside a package is not
counted as importing its own package's ``__init__``). The rules, docs/DEVELOPING.md:

* no cycle in that graph;
* the packages layer ``fmu_plant`` <- ``controllers`` <- ``cosim``: no import goes up;
* inside ``cosim``, the stages of a run go one way: the scenario (value types and parser) below the plant
  backends, the master below the wave-code link and throughput search, the engines and the command line on top.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fmu_plant", "controllers", "cosim")


def _modules() -> dict[str, tuple[Path, bool]]:
    """``{dotted name: (file, is a package __init__)}`` of every module of the three packages."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            out[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return out


MODULES = _modules()


def _targets(module: str, is_pkg: bool, node: ast.Import | ast.ImportFrom) -> list[str]:
    """The project modules an import statement names (``from x import y`` names ``x`` and, if a module, ``x.y``)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        if node.level:
            base = module.split(".") if is_pkg else module.split(".")[:-1]
            base = base[: len(base) - (node.level - 1)]
            stem = ".".join([*base, *([node.module] if node.module else [])])
        else:
            stem = node.module or ""
        names = [stem] + [f"{stem}.{a.name}" for a in node.names if f"{stem}.{a.name}" in MODULES]
    return [n for n in names if n.split(".")[0] in PACKAGES]


def _graph() -> tuple[dict[str, set[str]], list[str]]:
    """The import graph and the imports that name no module of the project."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    unresolved = []
    for mod, (path, is_pkg) in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            for target in _targets(mod, is_pkg, node):
                if target not in MODULES:
                    unresolved.append(f"{mod} (line {node.lineno}): {target}")
                    continue
                parts = target.split(".")
                for k in range(1, len(parts) + 1):  # the packages on the way are imported first
                    dep = ".".join(parts[:k])
                    if dep in MODULES and dep != mod and not mod.startswith(dep + "."):
                        graph[mod].add(dep)
    return graph, unresolved


GRAPH, UNRESOLVED = _graph()


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        found.append(sorted(comp))
    return found


def test_the_graph_is_read():
    # guards the test itself: the modules are found and the edges of a few known imports are there
    assert len(MODULES) > 60
    assert "fmu_plant.params" in GRAPH["fmu_plant.hydraulics"]
    assert "controllers.mpc" in GRAPH["controllers.cascade"]
    assert "cosim.master" in GRAPH["cosim.sweep"]


def test_every_project_import_names_a_module():
    assert not UNRESOLVED, "imports of modules that do not exist:\n" + "\n".join(UNRESOLVED)


def test_no_import_cycle():
    cycles = _cycles(GRAPH)
    detail = [
        " <-> ".join(c) + ": " + "; ".join(f"{a} -> {b}" for a in c for b in sorted(GRAPH[a]) if b in c) for c in cycles
    ]
    assert not cycles, "import cycles:\n" + "\n".join(detail)


def test_the_cycle_finder_finds_cycles():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _cycles(g) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize(
    "lower,upper", [("fmu_plant", "controllers"), ("fmu_plant", "cosim"), ("controllers", "cosim")]
)
def test_packages_do_not_import_upwards(lower, upper):
    up = sorted(
        f"{m} -> {d}" for m, ds in GRAPH.items() if m.split(".")[0] == lower for d in ds if d.split(".")[0] == upper
    )
    assert not up, f"{lower} must not import {upper}:\n" + "\n".join(up)


#: (module, modules it must not import, directly or through others): the one-way stages of a run
_ONE_WAY = [
    ("cosim.scenario", ("cosim.master", "cosim.plant", "cosim.cli", "cosim.engines", "cosim.wavecode.link")),
    ("cosim.master", ("cosim.wavecode.link", "cosim.wavecode.throughput", "cosim.engines", "cosim.cli", "cosim.sweep")),
    ("cosim.metrics", ("cosim.master", "cosim.plots", "cosim.cli")),
    ("cosim.results", ("cosim.cli", "cosim.plots")),
    ("cosim.columns", ("cosim.master", "cosim.results", "cosim.engines")),
    ("controllers.registry", ("controllers.fmu_slave", "controllers.fmu_build")),
]


def _reach(start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for d in GRAPH.get(todo.pop(), ()):
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


@pytest.mark.parametrize("module,forbidden", _ONE_WAY, ids=[m for m, _ in _ONE_WAY])
def test_stages_go_one_way(module, forbidden):
    reach = _reach(module)
    bad = sorted(f for f in forbidden if f in reach or any(r.startswith(f + ".") for r in reach))
    assert module in GRAPH
    assert not bad, f"{module} reaches {bad}"

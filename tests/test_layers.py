"""The package's imports flow one way: from the CLI down to the ground, never back up.

Read from the sources (no module is imported): every ``import`` and ``from … import`` of
``softtrack_cli``, at module level or inside a function, is an arrow from the importing file
to the imported module. A unit is a top-level module (``config.py``) or a subpackage
(``fem/``). The checks:

- the units stand on the floors of :data:`FLOORS` and import only units of their own floor
  or below (an arrow that runs back up names the file and line);
- no two units import each other, directly or around a circle, and no two modules either
  (apart from :data:`KNOWN_CIRCLES`; a package's ``__init__`` may load its own modules);
- the numerics (:data:`NUMERICS`) know nothing of files, configs, stages or the terminal:
  none of :data:`NOT_FOR_NUMERICS` and none of :data:`LIBRARIES_NOT_FOR_NUMERICS`.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "softtrack_cli"

#: The floors, bottom up: a unit imports only units of its own floor or of a floor below.
FLOORS: tuple[frozenset[str], ...] = tuple(frozenset(f) for f in (
    # the ground: errors, the defaults the config shares with the library, units, the terminal, threads and processes, the stage names, the
    # YAML and trajectory readers, the sparse solver, the robot-side runtime controller
    {"errors", "defaults", "units", "ui", "threads", "stage_list", "processes", "yaml_load",
     "trajectory_io", "linsolve", "runtime"},
    {"mesh"},
    {"fem"},
    {"model"},
    {"reduction"},
    {"lmi"},
    {"simulate"},
    {"bound"},
    {"tune"},
    # files: the artifact store and its atomic writes, the domain objects' payloads, figures,
    # the SOFA side
    {"artifacts", "codecs", "plots", "sofa"},
    {"export"},
    {"config", "configdoc"},
    {"preflight", "check"},
    {"stages"},
    {"pipeline"},
    {"cli", "__main__"},
))

#: The numerics: pure mathematics and mechanics on arrays.
NUMERICS = ("mesh", "fem", "model", "reduction", "lmi", "simulate", "bound", "tune")
#: Units the numerics never import (files, configs, stages, the terminal, the CLI).
NOT_FOR_NUMERICS = frozenset({"artifacts", "codecs", "config", "stages", "pipeline", "cli", "ui"})
#: Libraries the numerics never import.
LIBRARIES_NOT_FOR_NUMERICS = frozenset({"h5py", "yaml", "typer", "rich"})

#: Module circles tolerated, each as the set of its modules: none.
KNOWN_CIRCLES: tuple[frozenset[str], ...] = ()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(name: str) -> bool:
    """``softtrack_cli.a.b`` names a module or a package of the source tree."""
    rel = Path(*name.split("."))
    return (PACKAGE.parent / rel).with_suffix(".py").is_file() or (PACKAGE.parent / rel / "__init__.py").is_file()


def _imports(path: Path) -> list[tuple[str, int]]:
    """``(imported module, line)`` of every import in ``path``; names taken from a package
    (``from . import x``) count as the module ``x`` when there is one, else as the package."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            subs = [f"{module}.{a.name}" for a in node.names if _is_module(f"{module}.{a.name}")]
            out += [(s, node.lineno) for s in subs] or [(module, node.lineno)]
    return out


def _graph() -> dict[str, list[tuple[str, str]]]:
    """Module → [(imported module or library, "file:line")], over the whole package."""
    graph: dict[str, list[tuple[str, str]]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        where = path.relative_to(PACKAGE.parent)
        graph[_module_name(path)] = [(m, f"{where}:{line}") for m, line in _imports(path)]
    return graph


def _unit(module: str) -> str | None:
    """The unit of a package module (``softtrack_cli.fem.p2`` → ``fem``), None outside it
    or for the package's own ``__init__``."""
    parts = module.split(".")
    if parts[0] != "softtrack_cli" or len(parts) < 2:
        return None
    return parts[1]


def _circles(edges: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[frozenset[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(frozenset(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


@pytest.fixture(scope="module")
def graph():
    return _graph()


def test_every_unit_has_a_floor(graph):
    units = {_unit(m) for m in graph} - {None}
    placed = set().union(*FLOORS)
    assert units <= placed, f"units without a floor in FLOORS: {sorted(units - placed)}"


def test_no_import_runs_back_up(graph):
    floor = {u: i for i, f in enumerate(FLOORS) for u in f}
    upward = []
    for module, imports in graph.items():
        src = _unit(module)
        for target, where in imports:
            dst = _unit(target)
            if src and dst and floor.get(dst, -1) > floor.get(src, -1):
                upward.append(f"{where}: {src} (floor {floor[src]}) imports {target} (floor {floor[dst]})")
    assert not upward, "imports that run back up:\n" + "\n".join(upward)


def test_no_circle_between_units(graph):
    edges: dict[str, set[str]] = {}
    for module, imports in graph.items():
        src = _unit(module)
        for target, _ in imports:
            dst = _unit(target)
            if src and dst and dst != src:
                edges.setdefault(src, set()).add(dst)
    assert _circles(edges) == []


def _own_part(package: str, module: str) -> bool:
    """``module`` lies inside ``package`` (a package's ``__init__`` loading its own parts, as
    the stage registry does, is no dependency of those parts on each other)."""
    return (PACKAGE.parent / Path(*package.split(".")) / "__init__.py").is_file() and module.startswith(package + ".")


def test_no_circle_between_modules_but_the_known_ones(graph):
    edges = {m: {t for t, _ in imports if t in graph and t != m and not _own_part(m, t)}
             for m, imports in graph.items()}
    circles = _circles(edges)
    unknown = [sorted(c) for c in circles if c not in KNOWN_CIRCLES]
    assert not unknown, f"module import circles: {unknown}"


@pytest.mark.parametrize("unit", NUMERICS)
def test_numerics_know_no_files_configs_or_terminal(graph, unit):
    bad = []
    for module, imports in graph.items():
        if _unit(module) != unit:
            continue
        for target, where in imports:
            if _unit(target) in NOT_FOR_NUMERICS or target.split(".")[0] in LIBRARIES_NOT_FOR_NUMERICS:
                bad.append(f"{where}: {target}")
    assert not bad, f"{unit}/ imports what numerics must not:\n" + "\n".join(bad)


def test_the_reader_sees_what_python_imports():
    """The reader resolves relative imports as Python does (``fem/p2.py``'s ``from
    ..mesh.quadratic import …`` is the module ``softtrack_cli.mesh.quadratic``, a name taken
    from a package is its module), and a circle of two is found, so the checks above can fail."""
    found = dict(_imports(PACKAGE / "fem" / "p2.py"))
    assert {"softtrack_cli.mesh.quadratic", "softtrack_cli.mesh.types"} <= set(found)
    assert "softtrack_cli.stages.mesh_setup" in dict(_imports(PACKAGE / "stages" / "convergence_stage.py"))
    assert _circles({"fem": {"mesh"}, "mesh": {"fem"}, "errors": set()}) == [frozenset({"fem", "mesh"})]

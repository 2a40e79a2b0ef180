"""The package's floors: no module imports a module of a higher floor, and no import cycles.

Every ``import`` and ``from … import`` of a kinbi module is read with :mod:`ast` (those inside
functions and under ``TYPE_CHECKING`` too: a deferred import is still a dependency). A module
belongs to the floor of its top-level name (``kinbi.ik.osc`` to ``ik``; the modules of
``GROUND`` to ``ground``); it may import its own floor and the floors below. Floors on one
rank (``experiments`` and ``viewer``) do not import each other. A new top-level module or
package must be given its floor here.
"""

from __future__ import annotations

import ast
from pathlib import Path

import kinbi

PACKAGE = Path(kinbi.__file__).parent

GROUND = frozenset({"", "errors", "outputs", "registry", "workers", "scripts", "exec",
                    "portable_math", "limits"})
"""One floor: kinbi/__init__ (""), typed errors, output files, the registry type, ranges
of counts (limits), pool workers, the entry point of scripts, the executors (process pools,
Ray) that collection, evaluation and studies share, and the portable-math settings
kinbi/__init__ applies first."""

FLOORS: list[tuple[str, ...]] = [
    ("ground",),
    ("robots",),
    ("sim",),
    ("ik",),
    ("tasks",),
    ("data",),
    ("learn",),
    ("experiments", "viewer"),
    ("bench",),
    ("cli",),
]
"""Bottom to top, in DESIGN.md's order (errors -> robots -> sim -> ik -> tasks -> data ->
learn -> exec -> experiments / viewer -> bench -> cli), but for ``exec``, which is on the
ground floor: collection (data) and evaluation (learn) run their shards through it, and it
imports nothing of kinbi but errors and workers. A module imports only from its own floor
or a lower rank."""

KNOWN_CYCLES: list[frozenset[str]] = []
"""Import cycles that exist and are to be removed; any other cycle fails."""


def module_files() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = ["kinbi", *path.relative_to(PACKAGE).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The kinbi modules ``name`` imports (``from pkg import mod`` names ``pkg.mod``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                       for a in node.names]
        else:
            continue
        for target in targets:
            if target != "kinbi" and not target.startswith("kinbi."):
                continue
            while target not in modules:  # an attribute path: its module
                target = target.rsplit(".", 1)[0]
            if target != name:
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    modules = module_files()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def floor_of(module: str) -> str:
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else ""
    return "ground" if top in GROUND else top


def rank_of(floor: str) -> int:
    for rank, floors in enumerate(FLOORS):
        if floor in floors:
            return rank
    raise AssertionError(f"kinbi.{floor} has no floor: add it to FLOORS in {__file__}")


def strongly_connected(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """Tarjan's algorithm (iterative); components of more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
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
                    component = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        component.add(w)
                        if w == v:
                            break
                    if len(component) > 1:
                        out.append(frozenset(component))
    return out


def test_every_floor_is_known():
    for module in import_graph():
        rank_of(floor_of(module))


def test_no_module_imports_a_higher_floor():
    upward = []
    for module, targets in import_graph().items():
        floor = floor_of(module)
        for target in sorted(targets):
            other = floor_of(target)
            if other == floor:
                continue
            if rank_of(other) >= rank_of(floor):
                upward.append(f"{module} imports {target}")
    assert not upward, "imports that run up (or across) the floors:\n" + "\n".join(upward)


def test_no_import_cycles():
    cycles = [c for c in strongly_connected(import_graph()) if c not in KNOWN_CYCLES]
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(sorted(c)) for c in cycles)


def test_known_cycles_still_exist():
    """A cycle removed is taken off KNOWN_CYCLES, so that it cannot come back unnoticed."""
    cycles = strongly_connected(import_graph())
    gone = [c for c in KNOWN_CYCLES if c not in cycles]
    assert not gone, f"no longer cycles, remove from KNOWN_CYCLES: {gone}"


def test_the_checker_sees_cycles_and_upward_imports():
    graph = {"kinbi.ik.a": {"kinbi.ik.b"}, "kinbi.ik.b": {"kinbi.ik.c"},
             "kinbi.ik.c": {"kinbi.ik.a"}, "kinbi.sim.d": set()}
    assert strongly_connected(graph) == [frozenset({"kinbi.ik.a", "kinbi.ik.b", "kinbi.ik.c"})]
    assert rank_of(floor_of("kinbi.tasks.base")) > rank_of(floor_of("kinbi.ik.tracker"))
    assert rank_of(floor_of("kinbi.errors")) == rank_of(floor_of("kinbi")) == 0
    modules = module_files()
    assert "kinbi.sim.scene" in imports_of("kinbi.ik.diffik", modules["kinbi.ik.diffik"],
                                           modules)

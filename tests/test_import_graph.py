"""The import graph of ``src/guide``: every package imports only packages on lower floors of
:data:`LAYERS` (docs/architecture.md, "Layers"), and no packages or modules import each other
in a cycle.

Every import counts: module level, inside functions (lazy imports), under ``TYPE_CHECKING``,
and a string constant naming a guide module (``importlib.import_module`` targets, the lazy
``__getattr__`` tables of package ``__init__`` files). Static analysis only (``ast``): nothing
is imported.
"""

from __future__ import annotations

import ast
import functools
import re
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "guide"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("guide", "config", "provenance", "streams"),
    ("contracts",),
    ("terrain", "sensors", "robot"),
    ("envs", "networks"),
    ("rl", "eval", "deploy"),
    ("workflows",),
    ("bench",),
    ("cli",),
)
"""Floors, lowest first. A package may import its own modules and any package on a lower floor;
packages on one floor do not import each other. ``guide`` is the top-level ``guide/__init__.py``;
a top-level module (``provenance.py``, ``contracts.py``) is a package of its own. ``contracts``
(shared names and shapes; it may not exist yet) sits just above ``config`` so that it may use
the config dataclasses, while ``config`` imports nothing else of guide. Mirrored in
docs/architecture.md (checked below)."""

FLOOR = {pkg: i for i, floor in enumerate(LAYERS) for pkg in floor}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES: dict[str, Path] = {_module_name(p): p for p in sorted(SRC.rglob("*.py"))}
_MODULE_NAME = re.compile(r"guide(\.[A-Za-z_]\w*)+")


def package_of(module: str) -> str:
    """``guide.rl.runner`` -> ``rl``; ``guide.provenance`` -> ``provenance``; ``guide`` ->
    ``guide``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "guide"


def _resolve(importer: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = importer.split(".")
    if not is_package:
        base.pop()
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(module: str) -> list[tuple[str, int, str]]:
    """``(imported guide module, line, source text)`` for every import in ``module``."""
    path = MODULES[module]
    text = path.read_text()
    tree = ast.parse(text, filename=str(path))
    out: list[tuple[str, int, str]] = []

    def add(target: str, node: ast.AST) -> None:
        if target == "guide" or target.startswith("guide."):
            # the deepest known module (``from guide.rl.runner import Runner`` -> guide.rl.runner)
            while target not in MODULES and "." in target:
                target = target.rsplit(".", 1)[0]
            src = (ast.get_source_segment(text, node) or "").strip().splitlines()
            out.append((target, node.lineno, src[0] if src else ""))

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, node)
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, path.name == "__init__.py", node)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                add(sub if sub in MODULES else base, node)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if _MODULE_NAME.fullmatch(node.value) and node.value in MODULES:
                add(node.value, node)  # a lazy import by name
    return out


@functools.cache
def module_graph() -> dict[str, dict[str, list[str]]]:
    """``{importer: {imported: ["file:line: source", ...]}}`` over every module of guide (read
    once; do not modify)."""
    graph: dict[str, dict[str, list[str]]] = {m: defaultdict(list) for m in MODULES}
    for module, path in MODULES.items():
        for target, line, src in imports_of(module):
            where = f"{path.relative_to(ROOT)}:{line}: {src}"
            if target != module and where not in graph[module][target]:
                graph[module][target].append(where)
    return graph


def _cycles(nodes: list[str], edges: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a node path, first node repeated at the end) per strongly connected
    component of more than one node (Tarjan), each through the component's first node."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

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
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(comp)

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    cycles = []
    for comp in components:
        members = set(comp)
        start = min(comp)
        path, seen = [start], {start}
        while True:  # walk inside the component until a node repeats
            nxt = sorted(w for w in edges[path[-1]] if w in members)
            back = [w for w in nxt if w == start]
            step = back[0] if back else next((w for w in nxt if w not in seen), nxt[0])
            path.append(step)
            if step in seen:
                cycles.append(path[path.index(step) :])
                break
            seen.add(step)
    return cycles


def _edge_lines(graph, importer_pkg: str, imported_pkg: str) -> list[str]:
    return [
        f"    {m} imports {t}  ({where})"
        for m, targets in sorted(graph.items())
        if package_of(m) == importer_pkg
        for t, wheres in sorted(targets.items())
        if package_of(t) == imported_pkg
        for where in wheres
    ]


def test_every_package_has_a_floor():
    unknown = sorted({package_of(m) for m in MODULES} - set(FLOOR))
    assert not unknown, (
        f"packages {unknown} of src/guide are on no floor of LAYERS (tests/test_import_graph.py "
        "and docs/architecture.md): add them"
    )


def test_no_package_imports_a_higher_or_a_peer_package():
    graph = module_graph()
    bad = []
    for module, targets in sorted(graph.items()):
        pkg = package_of(module)
        for target, wheres in sorted(targets.items()):
            tpkg = package_of(target)
            if tpkg == pkg or tpkg not in FLOOR or pkg not in FLOOR:
                continue
            if FLOOR[tpkg] >= FLOOR[pkg]:
                how = "a higher" if FLOOR[tpkg] > FLOOR[pkg] else "a peer"
                for where in wheres:
                    bad.append(
                        f"{module} (floor {FLOOR[pkg]}, {pkg}) imports {target} "
                        f"({how} floor {FLOOR[tpkg]}, {tpkg}): {where}"
                    )
    assert not bad, "imports against the layers (docs/architecture.md):\n" + "\n".join(bad)


def test_no_cycle_between_packages():
    graph = module_graph()
    edges: dict[str, set[str]] = defaultdict(set)
    for module, targets in graph.items():
        for target in targets:
            if package_of(target) != package_of(module):
                edges[package_of(module)].add(package_of(target))
    cycles = _cycles(sorted({package_of(m) for m in MODULES}), edges)
    msgs = []
    for cyc in cycles:
        msgs.append("cycle " + " -> ".join(cyc) + ":")
        for a, b in zip(cyc, cyc[1:]):
            msgs.extend(_edge_lines(graph, a, b))
    assert not cycles, "\n".join(msgs)


KNOWN_MODULE_CYCLES = {
    # GuideActorCritic.export_actor() imports the export module, which types with the model
    frozenset({"guide.networks.guide_net", "guide.networks.export"}),
}
"""Lazy import cycles inside one package that predate this test; remove an entry when the
cycle goes (the test says so), never add one."""


def test_no_cycle_between_modules():
    graph = module_graph()
    edges = {m: set(t) for m, t in graph.items()}
    cycles = _cycles(list(MODULES), edges)
    new = [c for c in cycles if frozenset(c) not in KNOWN_MODULE_CYCLES]
    msgs = []
    for cyc in new:
        msgs.append("cycle " + " -> ".join(cyc) + ":")
        for a, b in zip(cyc, cyc[1:]):
            msgs.extend(f"    {where}" for where in graph[a][b])
    assert not new, "\n".join(msgs)
    gone = KNOWN_MODULE_CYCLES - {frozenset(c) for c in cycles}
    assert not gone, (
        f"cycles {sorted(map(sorted, gone))} are gone: drop them from KNOWN_MODULE_CYCLES"
    )


def test_the_graph_sees_lazy_imports():
    """The walker finds imports inside functions and names in lazy ``__getattr__`` tables."""
    graph = module_graph()
    assert "guide.workflows.factory" in graph["guide.workflows.recipe"]  # inside a function
    assert "guide.deploy.export" in graph["guide.deploy"]  # the _LAZY table's strings
    assert package_of("guide.provenance") == "provenance" and package_of("guide") == "guide"


def test_docs_mirror_the_layers():
    text = (ROOT / "docs" / "architecture.md").read_text()
    rows = re.findall(r"^\|\s*(\d+)\s*\|([^|]*)\|", text, flags=re.MULTILINE)
    floors = {int(n): tuple(re.findall(r"`([\w.]+)`", cell)) for n, cell in rows}
    doc = tuple(floors[i] for i in sorted(floors))
    assert doc == LAYERS, (
        f"docs/architecture.md's layer table {doc} differs from LAYERS {LAYERS} "
        "(tests/test_import_graph.py)"
    )

"""The project's imports, read from the source with ``ast``: no cycle, and each folder
imports only the rooms DESIGN section 1 lets it (docs/architecture.md draws them).

Every import counts, also one inside a function or under ``if TYPE_CHECKING:``: a
lazy or type-only import still ties two modules together, it only hides the knot.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "model", "db", "labeller", "app")
SKIPPED = ("db/migrations/versions",)  # Alembic scripts: loaded by Alembic, imported by nobody

# What each room must not import (DESIGN section 1; common/ is below every layer).
FORBIDDEN = {
    "common": ("model", "db", "labeller", "app", "static"),
    "model": ("db", "labeller", "app"),
    "db": ("model", "labeller", "app"),
    "labeller": ("app",),
    "app": ("sqlalchemy",),
    "app.ui": ("db",),  # the UI reads and writes the store through labeller only
}

# model/'s rooms, lowest first: a module imports its own room and the ones before it only.
# "model" stands for the modules at the top of model/ (checkpoints, predictor, ...).
MODEL_ROOMS = ("model.net", "model.data", "model", "model.eval", "model.train")

# Import edges that close a cycle today, in files another engineer is rewriting. Each is
# named exactly, with the branch that removes it; an edge that no longer exists fails the
# test, so this list only shrinks.
ALLOWED_CYCLE_EDGES: dict[tuple[str, str], str] = {}


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules(root: Path, packages: Iterable[str] = PACKAGES) -> dict[str, Path]:
    found = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            relative = path.relative_to(root).as_posix()
            if not any(relative.startswith(skip) for skip in SKIPPED):
                found[module_name(path, root)] = path
    return found


def imports_of(path: Path, name: str, modules: Iterable[str]) -> tuple[set[str], set[str]]:
    """(the project modules ``path`` imports, every dotted name it imports). ``from a import
    b`` is an edge to ``a.b`` where that is a module, else to ``a``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    edges, names = set(), set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                names.add(alias.name)
                if alias.name in modules:
                    edges.add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
            for alias in node.names:
                full = f"{base}.{alias.name}"
                names.add(full)
                if full in modules:
                    edges.add(full)
                elif base in modules:
                    edges.add(base)
    edges.discard(name)
    return edges, names


def import_graph(root: Path, packages: Iterable[str] = PACKAGES) -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """(project module -> project modules it imports, project module -> names it imports)."""
    modules = project_modules(root, packages)
    graph, names = {}, {}
    for name, path in modules.items():
        graph[name], names[name] = imports_of(path, name, modules)
    return graph, names


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                item = stack.pop()
                on_stack.discard(item)
                component.append(item)
                if item == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(found)


def describe(component: list[str], graph: dict[str, set[str]]) -> str:
    members = set(component)
    edges = sorted(f"{a} -> {b}" for a in component for b in graph[a] if b in members)
    return "; ".join(edges)


def layer_violations(names: dict[str, set[str]]) -> list[str]:
    found = []
    for module, imported in sorted(names.items()):
        rules = [(room, banned) for room, banned in FORBIDDEN.items()
                 if module == room or module.startswith(room + ".")]
        for room, banned in rules:
            for target in sorted(imported):
                top = next((b for b in banned if target == b or target.startswith(b + ".")), None)
                if top is not None:
                    found.append(f"{module} imports {target} ({room}/ must not import {top})")
    return found


def model_room(module: str) -> str | None:
    if module != "model" and not module.startswith("model."):
        return None
    return next((r for r in MODEL_ROOMS if r != "model" and module.startswith(r + ".")), "model")


def room_violations(graph: dict[str, set[str]]) -> list[str]:
    found = []
    for module, targets in sorted(graph.items()):
        own = model_room(module)
        if own is None:
            continue
        for target in sorted(targets):
            room = model_room(target)
            if room is not None and MODEL_ROOMS.index(room) > MODEL_ROOMS.index(own):
                found.append(f"{module} imports {target} ({own} sits below {room})")
    return found


def without(graph: dict[str, set[str]], edges: Iterable[tuple[str, str]]) -> dict[str, set[str]]:
    trimmed = {node: set(targets) for node, targets in graph.items()}
    for source, target in edges:
        trimmed.get(source, set()).discard(target)
    return trimmed


def test_the_project_has_no_import_cycle():
    graph, _ = import_graph(ROOT)
    stale = [f"{a} -> {b}" for a, b in ALLOWED_CYCLE_EDGES if b not in graph.get(a, ())]
    assert not stale, f"allowed edges that no longer exist (remove them): {stale}"
    found = cycles(without(graph, ALLOWED_CYCLE_EDGES))
    assert not found, "import cycles:\n" + "\n".join(describe(c, graph) for c in found)


def test_each_room_imports_only_what_design_allows():
    _, names = import_graph(ROOT)
    assert len(names) > 100, f"only {len(names)} modules found under {ROOT}"
    violations = layer_violations(names)
    assert not violations, "\n".join(violations)


def test_model_rooms_import_only_the_rooms_below_them():
    graph, _ = import_graph(ROOT)
    violations = room_violations(graph)
    assert not violations, "\n".join(violations)


def test_the_walk_finds_a_cycle_and_a_layer_violation(tmp_path):
    """The checker itself: a two-module cycle through a lazy import and a ``from . import``,
    and model/ importing labeller/, in a throwaway tree."""
    files = {
        "model/__init__.py": "",
        "model/net/__init__.py": "",
        "model/net/a.py": "def f():\n    from model.net import b\n",
        "model/net/b.py": "from . import a\nfrom labeller.rules import R\n",
        "model/net/c.py": "import model.net.a\n",
        "labeller/__init__.py": "",
        "labeller/rules.py": "R = 1\n",
        "app/__init__.py": "",
        "app/cli.py": "import sqlalchemy.orm\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    graph, names = import_graph(tmp_path, ("model", "labeller", "app"))
    assert cycles(graph) == [["model.net.a", "model.net.b"]]
    assert cycles(without(graph, [("model.net.a", "model.net.b")])) == []
    assert room_violations(graph) == []
    graph["model.net.c"].add("model.train.loop")
    assert room_violations(graph) == [
        "model.net.c imports model.train.loop (model.net sits below model.train)"]
    assert layer_violations(names) == [
        "app.cli imports sqlalchemy.orm (app/ must not import sqlalchemy)",
        "model.net.b imports labeller.rules.R (model/ must not import labeller)",
    ]

"""kgrl's modules import downward only, and no module imports one that imports it back.

Every import counts, those inside functions too: a lazy import that goes up a layer is still a
dependency on that layer. The layers, lowest first, are DESIGN.md's.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import kgrl

SRC = Path(kgrl.__file__).parent
# Lowest first. A module may import its own layer and those below it.
LAYERS: list[tuple[str, ...]] = [
    ("kgrl.errors", "kgrl.version", "kgrl.machine", "kgrl.rng", "kgrl.budget", "kgrl.atomic"),
    ("kgrl.knowledge", "kgrl.nn", "kgrl.envs"),
    ("kgrl.policies",),
    ("kgrl.algos",),
    ("kgrl.loading", "kgrl.evaluation", "kgrl.explain", "kgrl.callbacks", "kgrl.plots", "kgrl.progress"),
    ("kgrl.experiments",),
    ("kgrl.reproduce",),
    ("kgrl.cli",),
]


def _module_name(path: Path) -> str:
    parts = ["kgrl", *path.relative_to(SRC).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in SRC.rglob("*.py")}


def _imports(path: Path) -> set[str]:
    """The kgrl modules ``path`` imports: ``from kgrl.a import b`` is ``kgrl.a.b`` where that is a module,
    else ``kgrl.a``."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("kgrl")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("kgrl"):
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                found.add(sub if sub in MODULES else node.module)
    return found


GRAPH = {name: {m for m in _imports(path) if m in MODULES and m != name} for name, path in MODULES.items()}


def _layer(module: str) -> int:
    if module == "kgrl":
        return len(LAYERS)  # the public API sits above everything
    for i, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i
    raise AssertionError(f"{module} is in no layer: add it to LAYERS")


def test_every_module_has_a_layer():
    for name in MODULES:
        _layer(name)


def test_no_module_imports_a_layer_above_its_own():
    upward = [
        f"{name} (layer {_layer(name)}) imports {dep} (layer {_layer(dep)})"
        for name, deps in GRAPH.items()
        for dep in deps
        if _layer(dep) > _layer(name)
    ]
    assert not upward, "\n".join(sorted(upward))


def test_no_import_cycle():
    # Depth-first search for a back edge; a package's __init__ importing its own submodules is no cycle
    # by itself, so package -> own submodule edges are left out.
    def edges(name: str) -> set[str]:
        return {d for d in GRAPH[name] if not d.startswith(name + ".")}

    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(name: str) -> None:
        state[name] = 1
        stack.append(name)
        for dep in sorted(edges(name)):
            if state.get(dep) == 1:
                cycles.append([*stack[stack.index(dep) :], dep])
            elif dep not in state:
                visit(dep)
        stack.pop()
        state[name] = 2

    for name in sorted(GRAPH):
        if name not in state:
            visit(name)
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_the_docs_layer_table_is_this_one():
    """The table on the "Adding a method" page lists these layers, in this order."""
    page = Path(__file__).parents[2] / "docs" / "adding-a-method.md"
    rows = [line for line in page.read_text().splitlines() if re.match(r"\| \d+ \|", line)]
    documented = [tuple(re.findall(r"`(kgrl\.[a-z_.]+)`", row.split("|")[2])) for row in rows]
    assert documented == LAYERS

"""The import floors of the package (docs/architecture.md), checked from the parsed source.

Every module under ``src/morphable`` is parsed (``ast``, nothing is imported) and each
import of another ``morphable`` package becomes an edge ``importing module -> imported
package``; imports inside functions and under ``TYPE_CHECKING`` count too, since they are
dependencies all the same. Two rules:

* **Floors.** A package imports only from its own floor or lower (:data:`FLOORS`).
* **No loops.** The graph of packages has no cycle, on one floor or across floors. A
  loop is reported as the package edges that lie on it (``("loop", "io", "model")``:
  ``io`` imports ``model`` and ``model`` leads back to ``io``), so that removing any
  import can only shorten the list.

Violations that exist today are listed in :data:`KNOWN_VIOLATIONS`; the test fails on any
violation not in that list *and* on any entry of the list that no longer occurs, so the
list can only shrink.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
ROOT = "morphable"

#: Floors, lowest first: a package may import only from its own floor or a lower one.
#: ``morphable`` itself (its ``__init__``) re-exports floor-0 names. ``imaging`` is the
#: image-formation layer (docs/imaging.md).
FLOORS: dict[str, int] = {
    "morphable": 0,
    "errors": 0,
    "geometry": 0,
    "transforms": 0,
    "io": 1,
    "raster": 1,
    "alignment": 2,
    "flatten": 2,
    "dataset": 2,
    "imaging": 2,
    "landmarks": 3,
    "correspond": 3,
    "synth": 3,
    "model": 4,
    "evaluate": 4,
    "fitting": 5,
    "viz": 5,
    "pipeline": 6,
    "serve": 7,
    "cli": 7,
    "__main__": 7,
}

#: Violations allowed to exist: none since the restructuring of issue 16 landed. The test
#: fails on a violation not listed here *and* on a listed one that no longer occurs, so an
#: entry added to get a change through must be removed again with the import it excuses.
#: Floor violations are ``(importing module, imported package)``; loops are the package
#: edges on a cycle, ``("loop", importer, imported)``.
KNOWN_VIOLATIONS: frozenset[tuple[str, ...]] = frozenset()


def module_name(path: Path) -> str:
    """Dotted module name of a source file (``pkg/__init__.py`` is ``pkg``)."""
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_of(module: str) -> str:
    """The floor-carrying package of a dotted module name: ``morphable.io.obj`` -> ``io``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def imported_modules(path: Path, module: str) -> set[str]:
    """Every ``morphable`` module or package that ``path`` imports, as dotted names.

    ``from morphable import x`` counts as ``morphable.x`` when ``x`` is a subpackage or
    module (else as ``morphable`` itself); relative imports are resolved against
    ``module``.
    """
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                candidate = f"{target}.{alias.name}"
                found.add(candidate if _exists(candidate) else target)
    return {name for name in found if name == ROOT or name.startswith(ROOT + ".")}


def _exists(module: str) -> bool:
    path = SRC.joinpath(*module.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


@functools.cache
def import_graph() -> dict[str, frozenset[str]]:
    """Importing module -> the packages (see :func:`package_of`) it imports."""
    graph: dict[str, frozenset[str]] = {}
    for path in sorted((SRC / ROOT).rglob("*.py")):
        module = module_name(path)
        graph[module] = frozenset(package_of(name) for name in imported_modules(path, module))
    return graph


def package_loops(graph: dict[str, set[str]]) -> set[tuple[str, ...]]:
    """The package edges that lie on a cycle, as ``("loop", importer, imported)``: the
    edges inside a strongly connected component of the package graph (Tarjan's
    algorithm)."""
    edges: dict[str, set[str]] = {}
    for module, packages in graph.items():
        source = package_of(module)
        edges.setdefault(source, set()).update(p for p in packages if p != source)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    component_of: dict[str, int] = {}

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(edges.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component_of[top] = index[node]
                if top == node:
                    break

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return {
        ("loop", a, b)
        for a, targets in edges.items()
        for b in targets
        if component_of[a] == component_of.get(b)
    }


def floor_violations(graph: dict[str, set[str]]) -> set[tuple[str, ...]]:
    """``(importing module, imported package)`` where the package is on a higher floor."""
    return {
        (module, package)
        for module, packages in graph.items()
        for package in packages
        if FLOORS[package] > FLOORS[package_of(module)]
    }


def test_every_package_has_a_floor():
    graph = import_graph()
    packages = {package_of(m) for m in graph} | {p for ps in graph.values() for p in ps}
    assert packages <= FLOORS.keys(), f"packages without a floor: {packages - FLOORS.keys()}"


def test_imports_respect_the_floors_and_make_no_loop():
    graph = import_graph()
    found = floor_violations(graph) | package_loops(graph)
    new = sorted(found - KNOWN_VIOLATIONS)
    gone = sorted(KNOWN_VIOLATIONS - found)
    message = []
    if new:
        message.append("new import violations (a lower floor importing a higher one, or a loop):")
        message += [f"  {v}" for v in new]
    if gone:
        message.append("fixed, so remove from KNOWN_VIOLATIONS:")
        message += [f"  {v}" for v in gone]
    assert not message, "\n".join(message)


# --- the checker itself, on made-up graphs -------------------------------------------


def test_an_upward_import_is_a_violation_and_a_downward_one_is_not():
    graph = {"morphable.io.obj": {"geometry"}, "morphable.geometry.mesh": {"io"}}
    assert floor_violations(graph) == {("morphable.geometry.mesh", "io")}


def test_a_loop_on_one_floor_is_found():
    graph = {
        "morphable.landmarks.a": {"correspond"},
        "morphable.correspond.b": {"synth"},
        "morphable.synth.c": {"landmarks"},
        "morphable.io.d": {"geometry"},
    }
    assert floor_violations(graph) == set()
    assert package_loops(graph) == {
        ("loop", "landmarks", "correspond"),
        ("loop", "correspond", "synth"),
        ("loop", "synth", "landmarks"),
    }


def test_only_the_edges_on_a_loop_are_reported():
    graph = {
        "morphable.io.a": {"model", "geometry"},
        "morphable.model.b": {"io", "geometry"},
        "morphable.viz.c": {"model"},
    }
    assert floor_violations(graph) == {("morphable.io.a", "model")}
    assert package_loops(graph) == {("loop", "io", "model"), ("loop", "model", "io")}


@pytest.mark.parametrize(
    ("source", "module", "expected"),
    [
        ("from morphable.geometry.ops import normals", "morphable.io.obj", {"geometry"}),
        ("from morphable import geometry", "morphable.io.obj", {"geometry"}),
        ("from morphable import MorphableError", "morphable.io.obj", {"morphable"}),
        ("import morphable.raster.rasterise as r", "morphable.io.obj", {"raster"}),
        ("from ..geometry import mesh", "morphable.io.obj", {"geometry"}),
        ("from . import ply", "morphable.io.obj", {"io"}),
        ("def f():\n    from morphable.model import pca", "morphable.io.obj", {"model"}),
        ("import numpy as np", "morphable.io.obj", set()),
    ],
)
def test_imports_are_resolved_to_packages(tmp_path, source, module, expected):
    path = tmp_path / "obj.py"
    path.write_text(source)
    assert {package_of(m) for m in imported_modules(path, module)} == expected

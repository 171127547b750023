"""Imports point down the layers, read from the sources (every ``import`` statement, in
functions too), lowest first:

1. ``common``: errors, config loading, the numba cache, MAVLink framing and signing, frames
   and geodesy, launch helpers; imports neither ``sitl`` nor ``gcs``;
2. ``sitl.model``: the vehicle's physics and inner loop; nothing else of ``sitl``;
3. ``sitl``: the vehicle process; never ``gcs``; its core ``sitl.vehicle`` knows no protocol
   (neither ``sitl.mavlink`` nor ``common.mavlink``);
4. ``gcs.bus``, ``gcs.mavlink``, ``gcs.guidance``: the station's parts, none of them imports
   another;
5. ``gcs.sim``: scenarios, the in-process engine, metrics and studies;
6. ``gcs.station``: a ground station's loop, agents and launcher;
7. ``gcs.cli``, ``gcs.bench``, ``gcs.docs``, ``gcs.warmups``: commands and what they drive,
   free to import one another.

A module may import its own package (the longest entry above that it falls in) and the
layers below it; in the top layer, any package of the layer as well.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: lowest first; each entry is a layer's packages
LAYERS: tuple[tuple[str, ...], ...] = (
    ("common",),
    ("sitl.model",),
    ("sitl",),
    ("gcs", "gcs.bus", "gcs.mavlink", "gcs.guidance"),
    ("gcs.sim",),
    ("gcs.station",),
    ("gcs.cli", "gcs.bench", "gcs.docs", "gcs.warmups", "gcs.__main__"),
)
PACKAGES = {package: level for level, layer in enumerate(LAYERS) for package in layer}
TOP = len(LAYERS) - 1


def _modules() -> dict[str, Path]:
    found = {}
    for top in ("common", "sitl", "gcs"):
        for path in (ROOT / top).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


MODULES = _modules()


def _imports(module: str, path: Path) -> list[tuple[int, str]]:
    """(line, imported module) of every import of ``module``; ``from a import b`` names the
    module ``a.b`` when there is one, else ``a``."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for a in node.names:
                name = f"{base}.{a.name}"
                found.append((node.lineno, name if name in MODULES else base))
    return [(line, name) for line, name in found if name.partition(".")[0] in
            ("common", "sitl", "gcs")]


def _package(module: str) -> str:
    """The longest entry of :data:`LAYERS` that ``module`` is or falls in."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in PACKAGES:
            return ".".join(parts[:n])
    raise AssertionError(f"{module} is in no layer: add its package to LAYERS")


def _arrows() -> list[tuple[str, int, str]]:
    """(module, line, imported) of every import between two of our packages."""
    return [(module, line, imported) for module, path in sorted(MODULES.items())
            for line, imported in _imports(module, path)]


ARROWS = _arrows()


def _offending(importer: str, imported: str) -> list[str]:
    return [f"{m}:{line} imports {i}" for m, line, i in ARROWS
            if (m == importer or m.startswith(importer + "."))
            and (i == imported or i.startswith(imported + "."))]


def test_the_sources_are_read():
    assert len(MODULES) > 100
    assert len(ARROWS) > 300
    assert ("gcs.mavlink.wire", "common.mavlink.scan") in {(m, i) for m, _, i in ARROWS}


def test_common_imports_neither_sitl_nor_gcs():
    assert _offending("common", "sitl") + _offending("common", "gcs") == []


def test_sitl_never_imports_gcs():
    assert _offending("sitl", "gcs") == []


@pytest.mark.parametrize("wire", ["sitl.mavlink", "common.mavlink"])
def test_the_vehicle_core_imports_no_wire(wire):
    """Modes, mission, fence and the tick in the vehicle's own terms; MAVLink's numbers and
    names of them live in sitl.mavlink."""
    assert _offending("sitl.vehicle", wire) == []


@pytest.mark.parametrize("above", ["gcs.sim", "gcs.station", "gcs.cli", "gcs.bench",
                                   "gcs.docs", "gcs.warmups"])
def test_guidance_imports_nothing_above_it(above):
    assert _offending("gcs.guidance", above) == []


def test_every_import_points_down_the_layers():
    wrong = []
    for module, line, imported in ARROWS:
        here, there = _package(module), _package(imported)
        if here == there:
            continue
        if PACKAGES[there] < PACKAGES[here] or PACKAGES[there] == PACKAGES[here] == TOP:
            continue
        wrong.append(f"{module}:{line} imports {imported} ({here} is not above {there})")
    assert wrong == []

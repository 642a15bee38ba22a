"""The one list of mesh formats: suffix → reader, writer (or None) and description.

Every consumer asks this registry which files are meshes: :func:`morphable.io.read_mesh`
and :func:`morphable.io.write_mesh` dispatch on it, dataset discovery
(:func:`morphable.dataset.find_scans`) finds scans by it, and ``morphable serve`` lists
mesh files by it. trimesh's ``mesh_formats()`` is the model.

Adding a format is one entry in ``_FORMATS`` below plus its module, which provides
``read(path, **options) -> TexturedMesh`` (strict: a malformed file raises
:class:`~morphable.errors.FormatError` naming the file) and, when the format can be
written, an atomic ``write(path, mesh, **options)``. Modules are imported on first use,
so listing the formats imports no reader.

Examples
--------
>>> mesh_formats()
('.obj', '.ply', '.wrl', '.vrml', '.off', '.stl')
>>> mesh_format("scans/F001/Happy/000.WRL").description
'VRML 2.0 / VRML97 (BU-3DFE and BU-4DFE scans)'
>>> is_mesh_file("face.png")
False
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from morphable.errors import FormatError

__all__ = ["MESH_FORMATS", "MeshFormat", "is_mesh_file", "mesh_format", "mesh_formats"]


@dataclass(frozen=True)
class MeshFormat:
    """One mesh file format.

    Attributes
    ----------
    suffix : str
        Lower-case file suffix with its dot (``".obj"``); files match case-insensitively.
    description : str
        What the format is, for messages and documentation.
    reader : str
        ``"module:function"`` of the reader, ``read(path, **options) -> TexturedMesh``.
    writer : str or None
        ``"module:function"`` of the atomic writer ``write(path, mesh, **options)``, or
        None for a format that is read only.
    """

    suffix: str
    description: str
    reader: str
    writer: str | None = None

    def __post_init__(self):
        if not self.suffix.startswith(".") or self.suffix != self.suffix.lower():
            raise ValueError(f"mesh format suffix {self.suffix!r}: lower case, with its dot")
        for ref in (self.reader, self.writer):
            if ref is not None and ref.count(":") != 1:
                raise ValueError(f"mesh format {self.suffix}: {ref!r} is not 'module:function'")

    def read(self) -> Callable:
        """The reader function (its module imported now)."""
        return _resolve(self.reader)

    def write(self) -> Callable | None:
        """The writer function, or None when the format is read only."""
        return None if self.writer is None else _resolve(self.writer)


def _resolve(ref: str) -> Callable:
    module, name = ref.split(":")
    return getattr(importlib.import_module(module), name)


def _entry(suffix: str, description: str, module: str, *, writable: bool = True) -> MeshFormat:
    return MeshFormat(
        suffix, description, f"{module}:read", f"{module}:write" if writable else None
    )


#: The registry, in the order formats are listed in messages.
_FORMATS = (
    _entry(".obj", "Wavefront OBJ (+ .mtl and texture image)", "morphable.io.obj"),
    _entry(".ply", "Stanford PLY, ASCII or binary (+ texture image)", "morphable.io.ply"),
    _entry(".wrl", "VRML 2.0 / VRML97 (BU-3DFE and BU-4DFE scans)", "morphable.io.vrml"),
    _entry(".vrml", "VRML 2.0 / VRML97", "morphable.io.vrml"),
    _entry(".off", "Geomview Object File Format (OFF, COFF, NOFF, STOFF)", "morphable.io.off"),
    _entry(".stl", "STL triangle soup, ASCII or binary", "morphable.io.stl"),
)
#: suffix → :class:`MeshFormat`, read only.
MESH_FORMATS: Mapping[str, MeshFormat] = MappingProxyType({f.suffix: f for f in _FORMATS})


def mesh_formats(*, writable: bool = False) -> tuple[str, ...]:
    """The registered mesh suffixes, in registry order.

    Parameters
    ----------
    writable : bool, keyword-only
        Only the formats that have a writer.

    Returns
    -------
    tuple of str
        Lower-case suffixes with their dot.
    """
    return tuple(s for s, f in MESH_FORMATS.items() if not writable or f.writer is not None)


def is_mesh_file(path: str | os.PathLike) -> bool:
    """True when ``path``'s suffix (any case) is a registered mesh format."""
    return Path(path).suffix.lower() in MESH_FORMATS


def mesh_format(path: str | os.PathLike) -> MeshFormat:
    """The format of ``path`` from its suffix (any case).

    Raises
    ------
    morphable.errors.FormatError
        The suffix is not registered (the message lists those that are).
    """
    suffix = Path(path).suffix.lower()
    try:
        return MESH_FORMATS[suffix]
    except KeyError:
        raise FormatError(
            path, f"unknown mesh format {suffix!r} (known: {', '.join(mesh_formats())})"
        ) from None

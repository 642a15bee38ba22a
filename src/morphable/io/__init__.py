"""Readers and writers for meshes, images and landmarks.

:func:`read_mesh` and :func:`write_mesh` choose the format from the file suffix:
``.obj`` (+ ``.mtl``), ``.ply``, ``.wrl`` / ``.vrml``, ``.off``, ``.stl``. Every reader is
strict: a malformed file raises :class:`morphable.errors.FormatError` naming the file,
the line (text formats) and the problem. Every writer is atomic.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh

__all__ = ["MESH_SUFFIXES", "read_mesh", "write_mesh"]

#: suffix → module implementing ``read(path) -> TexturedMesh`` and ``write(path, mesh)``
_MESH_MODULES = {
    ".obj": "morphable.io.obj",
    ".ply": "morphable.io.ply",
    ".wrl": "morphable.io.vrml",
    ".vrml": "morphable.io.vrml",
    ".off": "morphable.io.off",
    ".stl": "morphable.io.stl",
}
MESH_SUFFIXES = tuple(_MESH_MODULES)


def _module(path: Path):
    suffix = path.suffix.lower()
    try:
        return importlib.import_module(_MESH_MODULES[suffix])
    except KeyError:
        raise FormatError(
            path, f"unknown mesh format {suffix!r} (known: {', '.join(MESH_SUFFIXES)})"
        ) from None


def read_mesh(path: str | os.PathLike, **options) -> TexturedMesh:
    """Read a mesh file, choosing the reader by suffix (see module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "no such file" if not path.exists() else "not a file")
    return _module(path).read(path, **options)


def write_mesh(path: str | os.PathLike, mesh: TexturedMesh, **options) -> None:
    """Write ``mesh`` atomically, choosing the writer by suffix."""
    path = Path(path)
    _module(path).write(path, mesh, **options)

"""Readers and writers for meshes, images and landmarks.

:func:`read_mesh` and :func:`write_mesh` choose the format from the file suffix, through
the one registry of mesh formats, :mod:`morphable.io.formats` (``.obj`` (+ ``.mtl``),
``.ply``, ``.wrl`` / ``.vrml``, ``.off``, ``.stl``; :func:`~morphable.io.formats.mesh_formats`).
Every reader is strict: a malformed file raises :class:`morphable.errors.FormatError`
naming the file, the line (text formats) and the problem. Every writer is atomic.
"""

from __future__ import annotations

import os
from pathlib import Path

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io.formats import mesh_format, mesh_formats

__all__ = ["mesh_formats", "read_mesh", "write_mesh"]


def read_mesh(path: str | os.PathLike, **options) -> TexturedMesh:
    """Read a mesh file, choosing the reader by suffix (see module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "no such file" if not path.exists() else "not a file")
    return mesh_format(path).read()(path, **options)


def write_mesh(path: str | os.PathLike, mesh: TexturedMesh, **options) -> None:
    """Write ``mesh`` atomically, choosing the writer by suffix."""
    path = Path(path)
    kind = mesh_format(path)
    write = kind.write()
    if write is None:
        raise FormatError(path, f"{kind.description} ({kind.suffix}) can be read, not written")
    write(path, mesh, **options)

"""The one registry of mesh formats (:mod:`morphable.io.formats`) and the dispatch on it."""

from __future__ import annotations

from types import MappingProxyType

import numpy as np
import pytest

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io import formats, read_mesh, write_mesh
from morphable.io.formats import MESH_FORMATS, MeshFormat, is_mesh_file, mesh_format, mesh_formats


def _tetrahedron() -> TexturedMesh:
    points = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]])
    triangles = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])  # STL: first-seen order
    return TexturedMesh(points, triangles)


def test_the_registry_lists_every_format_once_with_its_reader_and_writer():
    assert mesh_formats() == (".obj", ".ply", ".wrl", ".vrml", ".off", ".stl")
    for suffix, kind in MESH_FORMATS.items():
        assert kind.suffix == suffix and kind.description
        assert callable(kind.read())
        assert kind.writer is None or callable(kind.write())
    assert mesh_formats(writable=True) == mesh_formats()  # every format today has a writer


@pytest.mark.parametrize("suffix", mesh_formats(writable=True))
def test_every_writable_format_round_trips_through_the_dispatch(tmp_path, suffix):
    mesh = _tetrahedron()
    path = tmp_path / f"mesh{suffix}"
    write_mesh(path, mesh)
    back = read_mesh(path)
    np.testing.assert_allclose(back.points, mesh.points, atol=1e-5)  # binary STL: float32
    np.testing.assert_array_equal(back.triangles, mesh.triangles)


def test_suffixes_match_in_any_case(tmp_path):
    assert is_mesh_file("F001/Happy/000.WRL") and is_mesh_file("a.Obj")
    assert not is_mesh_file("a.png") and not is_mesh_file("obj")
    assert mesh_format("X.PLY") is MESH_FORMATS[".ply"]
    write_mesh(tmp_path / "UPPER.PLY", _tetrahedron())
    assert read_mesh(tmp_path / "UPPER.PLY").n_points == 4


def test_an_unknown_suffix_names_the_file_and_the_known_formats(tmp_path):
    target = tmp_path / "mesh.xyz"
    with pytest.raises(FormatError, match=r"mesh\.xyz: unknown mesh format '\.xyz' \(known: "
                       r"\.obj, \.ply, \.wrl, \.vrml, \.off, \.stl\)"):  # fmt: skip
        write_mesh(target, _tetrahedron())
    target.write_text("1 2 3\n")
    with pytest.raises(FormatError, match="unknown mesh format"):
        read_mesh(target)
    with pytest.raises(FormatError, match="no such file"):
        read_mesh(tmp_path / "missing.obj")  # the file is checked first, as before


def _fake_reader(path, **options):
    rows = np.loadtxt(path, ndmin=2)
    return TexturedMesh(rows, np.array([[0, 1, 2]]))


def test_a_new_format_is_one_registry_entry(tmp_path, monkeypatch):
    # a read-only format whose reader lives in this test module
    entry = MeshFormat(".xyz", "three points, one per line", f"{__name__}:_fake_reader")
    monkeypatch.setattr(formats, "MESH_FORMATS", MappingProxyType({**MESH_FORMATS, ".xyz": entry}))
    path = tmp_path / "face.xyz"
    path.write_text("0 0 0\n1 0 0\n0 1 0\n")
    assert ".xyz" in mesh_formats() and ".xyz" not in mesh_formats(writable=True)
    assert read_mesh(path).n_points == 3
    with pytest.raises(FormatError, match=r"out\.xyz: three points, one per line \(\.xyz\) "
                       "can be read, not written"):  # fmt: skip
        write_mesh(tmp_path / "out.xyz", _tetrahedron())


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(suffix="obj", description="x", reader="m:read"),
        dict(suffix=".OBJ", description="x", reader="m:read"),
        dict(suffix=".obj", description="x", reader="m.read"),
        dict(suffix=".obj", description="x", reader="m:read", writer="m"),
    ],
)
def test_a_malformed_entry_is_refused_when_written(kwargs):
    with pytest.raises(ValueError):
        MeshFormat(**kwargs)

"""PLY reader/writer: ASCII and both byte orders, MeshLab texcoords, skipping, strict errors."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io import ply
from morphable.io.images import write_image

FIXTURES_OK = [HealthCheck.function_scoped_fixture]  # tmp_path is reused per example


def grid(rng: np.random.Generator, side: int = 5):
    x, y = np.meshgrid(np.arange(side, dtype=float), np.arange(side, dtype=float))
    points = np.stack([x, y, rng.normal(size=x.shape)], -1).reshape(-1, 3) * 3.7
    idx = np.arange(side * side).reshape(side, side)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return points, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def seam_mesh(rng: np.random.Generator) -> TexturedMesh:
    """Per-corner UVs that differ at shared vertices (every corner its own UV)."""
    points, triangles = grid(rng)
    m = len(triangles)
    return TexturedMesh(points=points, triangles=triangles, uv=rng.uniform(size=(3 * m, 2)),
                        triangles_uv=np.arange(3 * m).reshape(m, 3),
                        texture=rng.integers(0, 256, (6, 10, 3), dtype=np.uint8))


def full_mesh(rng: np.random.Generator) -> TexturedMesh:
    """Per-vertex UVs, colours and normals."""
    points, triangles = grid(rng)
    base = TexturedMesh(points=points, triangles=triangles)
    return TexturedMesh(points=points, triangles=triangles, uv=rng.uniform(size=(len(points), 2)),
                        colours=rng.integers(0, 256, (len(points), 3), dtype=np.uint8),
                        normals=base.vertex_normals,
                        texture=rng.integers(0, 256, (4, 4, 3), dtype=np.uint8))


def assert_same(a: TexturedMesh, b: TexturedMesh) -> None:
    assert a.n_points == b.n_points
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.triangles, b.triangles)
    for name in ("corner_uv", "texture", "colours", "normals"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)


# -- round trips ---------------------------------------------------------------------------
@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("make", [seam_mesh, full_mesh])
def test_round_trip(tmp_path, rng, binary, make):
    mesh = make(rng)
    ply.write(tmp_path / "m.ply", mesh, binary=binary)
    header = (tmp_path / "m.ply").read_bytes().split(b"end_header")[0].decode()
    assert ("binary_little_endian" in header) == binary
    assert "comment TextureFile m.png" in header
    assert ("property double s" in header) == mesh.has_per_vertex_uv
    assert ("texcoord" in header) == (not mesh.has_per_vertex_uv)
    back = ply.read(tmp_path / "m.ply")
    assert_same(mesh, back)
    assert back.texture_path == tmp_path / "m.png"


def test_seam_keeps_vertex_count_and_corner_uvs(tmp_path, rng):
    points, triangles = grid(rng)
    uv = rng.uniform(size=(len(points), 2))
    tuv = triangles.copy()
    uv = np.vstack([uv, [[0.9, 0.9]]])
    tuv[0, 0] = len(points)  # vertex triangles[0, 0] gets a second UV in triangle 0
    mesh = TexturedMesh(points=points, triangles=triangles, uv=uv, triangles_uv=tuv)
    assert not mesh.has_per_vertex_uv
    ply.write(tmp_path / "s.ply", mesh)
    back = ply.read(tmp_path / "s.ply")
    assert back.n_points == mesh.n_points
    np.testing.assert_array_equal(back.corner_uv, mesh.corner_uv)


@settings(max_examples=25, deadline=None, suppress_health_check=FIXTURES_OK)
@given(data=st.data(), n=st.integers(3, 10), m=st.integers(1, 8), binary=st.booleans())
def test_round_trip_property(tmp_path, data, n, m, binary):
    finite = st.floats(-1e9, 1e9, allow_nan=False, allow_infinity=False)
    points = np.array(data.draw(st.lists(finite, min_size=3 * n, max_size=3 * n))).reshape(n, 3)
    tri = np.array(data.draw(st.lists(st.integers(0, n - 1), min_size=3 * m, max_size=3 * m)))
    uv = np.array(data.draw(st.lists(finite, min_size=6 * m, max_size=6 * m))).reshape(-1, 2)
    mesh = TexturedMesh(points=points, triangles=tri.reshape(m, 3), uv=uv,
                        triangles_uv=np.arange(3 * m).reshape(m, 3))
    ply.write(tmp_path / "p.ply", mesh, binary=binary)
    assert_same(mesh, ply.read(tmp_path / "p.ply"))


# -- hand-written files ----------------------------------------------------------------------
MESHLAB_ASCII = """ply
format ascii 1.0
comment VCGLIB generated
comment TextureFile tex.png
element vertex 4
property float x
property float y
property float z
element face 2
property list uchar int vertex_indices
property list uchar float texcoord
end_header
0 0 0
1 0 0
1 1 0
0 1 0
3 0 1 2 6 0 0 1 0 1 1
3 0 2 3 6 0.25 0.25 1 1 0 1
"""


def test_meshlab_ascii_texcoord(tmp_path, rng):
    texture = rng.integers(0, 256, (3, 5, 3), dtype=np.uint8)
    write_image(tmp_path / "tex.png", texture)
    (tmp_path / "ml.ply").write_text(MESHLAB_ASCII)
    mesh = ply.read(tmp_path / "ml.ply")
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_array_equal(mesh.corner_uv[1], [[0.25, 0.25], [1, 1], [0, 1]])
    np.testing.assert_array_equal(mesh.texture, texture)
    assert not mesh.has_per_vertex_uv  # vertex 0 has (0, 0) and (0.25, 0.25)


def binary_file(endian: str, faces: list[list[int]]) -> bytes:
    """A per-vertex-uv PLY with an extra element and an extra list property, by hand."""
    header = (
        f"ply\nformat {'binary_little_endian' if endian == '<' else 'binary_big_endian'} 1.0\n"
        "element vertex 4\nproperty double x\nproperty double y\nproperty double z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
        "property float u\nproperty float v\nproperty list uchar short junk\n"
        f"element face {len(faces)}\nproperty uchar flags\n"
        "property list uint ushort vertex_index\nproperty float quality\n"
        "element edge 1\nproperty int vertex1\nproperty list uchar int more\nend_header\n"
    ).encode()
    vdt = np.dtype([("x", endian + "f8"), ("y", endian + "f8"), ("z", endian + "f8"),
                    ("rgba", "u1", (4,)), ("uv", endian + "f4", (2,))])
    body = b""
    vertices = [((0, 0, 0), (10, 20, 30, 255), (0, 0)), ((1, 0, 0), (1, 2, 3, 4), (1, 0)),
                ((1, 1, 0.5), (255, 0, 0, 0), (1, 1)), ((0, 1, 0), (0, 0, 0, 0), (0, 0.5))]
    for k, (p, c, t) in enumerate(vertices):
        body += np.array([(*p, c, t)], dtype=vdt).tobytes()
        body += bytes([k]) + np.arange(k, dtype=endian + "i2").tobytes()  # junk list of k
    for f in faces:
        body += b"\x07" + np.array([len(f)], endian + "u4").tobytes()
        body += np.array(f, endian + "u2").tobytes() + np.array([0.5], endian + "f4").tobytes()
    body += np.array([1], endian + "i4").tobytes() + b"\x02"
    body += np.array([5, 6], endian + "i4").tobytes()
    return header + body


@pytest.mark.parametrize("endian", ["<", ">"])
@pytest.mark.parametrize("faces, triangles", [
    ([[0, 1, 2], [0, 2, 3]], [[0, 1, 2], [0, 2, 3]]),
    ([[0, 1, 2, 3]], [[0, 1, 2], [0, 2, 3]]),  # quad
    ([[0, 1, 2], [0, 1, 2, 3]], [[0, 1, 2], [0, 1, 2], [0, 2, 3]]),  # variable lists
])
def test_binary_skips_unknown_and_reads_lists(tmp_path, endian, faces, triangles):
    (tmp_path / "b.ply").write_bytes(binary_file(endian, faces))
    mesh = ply.read(tmp_path / "b.ply")
    np.testing.assert_array_equal(mesh.points[2], [1, 1, 0.5])
    np.testing.assert_array_equal(mesh.triangles, triangles)
    np.testing.assert_array_equal(mesh.colours[0], [10, 20, 30])
    np.testing.assert_array_equal(mesh.per_vertex_uv(), [[0, 0], [1, 0], [1, 1], [0, 0.5]])


def test_float_colours_and_texture_st(tmp_path):
    text = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nproperty float red\nproperty float green\nproperty float blue\n"
            "property float s\nproperty float t\nelement face 1\n"
            "property list uchar uint vertex_indices\nend_header\n"
            "0 0 0 1 0 0 0 0\n1 0 0 0 1 0 1 0\n0 1 0 0 0 0.5 0 1\n3 0 1 2\n")
    (tmp_path / "c.ply").write_text(text)
    mesh = ply.read(tmp_path / "c.ply")
    np.testing.assert_array_equal(mesh.colours, [[255, 0, 0], [0, 255, 0], [0, 0, 128]])
    np.testing.assert_array_equal(mesh.uv, [[0, 0], [1, 0], [0, 1]])


@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_reads_trimesh_export(tmp_path, rng, encoding):
    trimesh = pytest.importorskip("trimesh")
    points, triangles = grid(rng)
    colours = rng.integers(0, 256, (len(points), 3), dtype=np.uint8)
    tm = trimesh.Trimesh(vertices=points, faces=triangles, vertex_colors=colours, process=False)
    (tmp_path / "t.ply").write_bytes(tm.export(file_type="ply", encoding=encoding))
    mesh = ply.read(tmp_path / "t.ply")
    np.testing.assert_allclose(mesh.points, points, rtol=1e-6)
    np.testing.assert_array_equal(mesh.triangles, triangles)
    np.testing.assert_array_equal(mesh.colours, colours)


def test_trimesh_reads_ours(tmp_path, rng):
    trimesh = pytest.importorskip("trimesh")
    mesh = full_mesh(rng)
    ply.write(tmp_path / "o.ply", mesh)
    tm = trimesh.load(tmp_path / "o.ply", process=False, maintain_order=True)
    np.testing.assert_array_equal(tm.vertices, mesh.points)
    np.testing.assert_array_equal(tm.faces, mesh.triangles)


# -- errors ----------------------------------------------------------------------------------
def test_truncated_binary(tmp_path, rng):
    mesh = full_mesh(rng)
    ply.write(tmp_path / "full.ply", mesh)
    data = (tmp_path / "full.ply").read_bytes()
    for cut in (len(data) - 1, len(data) - 50, len(data) // 2, data.index(b"end_header") + 12):
        (tmp_path / "cut.ply").write_bytes(data[:cut])
        with pytest.raises(FormatError, match="truncated") as info:
            ply.read(tmp_path / "cut.ply")
        assert str(tmp_path / "cut.ply") in str(info.value)
    (tmp_path / "var.ply").write_bytes(binary_file("<", [[0, 1, 2], [0, 1, 2, 3]])[:-20])
    with pytest.raises(FormatError, match="truncated"):
        ply.read(tmp_path / "var.ply")


HEADER = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
          "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
BODY = "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"


@pytest.mark.parametrize("text, line, message", [
    ("plx\n" + HEADER[4:] + BODY, 1, "not a PLY file"),
    (HEADER.replace("ascii", "binary_middle_endian") + BODY, 2, "unknown format"),
    (HEADER.replace("property float y", "property quad y") + BODY, 5, "malformed property"),
    (HEADER.replace("element face 1", "element face one") + BODY, 7, "malformed element"),
    (HEADER + BODY.replace("1 0 0", "1 0.0.0 0"), 11, "malformed number"),
    (HEADER + BODY.replace("1 0 0", "1 nan 0"), 11, "NaN/inf"),
    (HEADER + BODY.replace("1 0 0", "1 0"), 11, "too few values"),
    (HEADER + BODY.replace("3 0 1 2", "3 0 1"), 13, "fewer values than its length"),
    (HEADER + BODY.replace("3 0 1 2", "3 0 1 3"), 13, "vertex index 3 out of range"),
])
def test_errors_name_file_and_line(tmp_path, text, line, message):
    path = tmp_path / "bad.ply"
    path.write_text(text)
    with pytest.raises(FormatError, match=re.escape(message)) as info:
        ply.read(path)
    assert str(info.value).startswith(f"{path}:{line}:")


@pytest.mark.parametrize("text, message", [
    (HEADER.replace("end_header\n", ""), "no 'end_header'"),
    (HEADER + BODY.replace("3 0 1 2", "3 0 1 3"), "vertex index 3 out of range"),
    (HEADER + BODY.replace("3 0 1 2", "3 0 -1 2"), "vertex index -1 out of range"),
    (HEADER + BODY.replace("3 0 1 2", "2 0 1"), "needs at least 3"),
    (HEADER + BODY.replace("1 0 0", "1e999 0 0"), "overflows"),
    (HEADER + BODY[:-8], "truncated"),
    (HEADER.replace("element face 1", "element face 0") + BODY[:-8], "no faces"),
    (HEADER.replace("format ascii 1.0\n", "comment TextureFile gone.png\nformat ascii 1.0\n")
     + BODY, "texture file 'gone.png' not found"),
])
def test_errors_name_file(tmp_path, text, message):
    path = tmp_path / "bad.ply"
    path.write_text(text)
    with pytest.raises(FormatError, match=re.escape(message)) as info:
        ply.read(path)
    assert str(info.value).startswith(f"{path}:")


def test_binary_nan_and_index_errors(tmp_path):
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=float)
    mesh = TexturedMesh(points=points, triangles=[[0, 1, 2]])
    ply.write(tmp_path / "ok.ply", mesh)
    data = bytearray((tmp_path / "ok.ply").read_bytes())
    body = data.index(b"end_header\n") + 11
    nan = bytearray(data)
    nan[body + 8 : body + 16] = np.array([np.nan]).tobytes()
    (tmp_path / "nan.ply").write_bytes(nan)
    with pytest.raises(FormatError, match="NaN or inf"):
        ply.read(tmp_path / "nan.ply")
    bad = bytearray(data)
    bad[-4:] = np.array([7], "<i4").tobytes()
    (tmp_path / "idx.ply").write_bytes(bad)
    with pytest.raises(FormatError, match="vertex index 7 out of range"):
        ply.read(tmp_path / "idx.ply")

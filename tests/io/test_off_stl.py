"""OFF and STL readers/writers: round trips, variants, malformed input."""

from __future__ import annotations

import re

import numpy as np
import pytest

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io import off, read_mesh, stl, write_mesh


def _mesh(rng, n=40, m=70, **extra):
    return TexturedMesh(rng.normal(size=(n, 3)) * 30, rng.integers(0, n, size=(m, 3)), **extra)


def _raises(path, line, message):
    where = re.escape(str(path)) + ("" if line is None else f":{line}")
    return pytest.raises(FormatError, match=f"^{where}: .*{message}")


# -- OFF ------------------------------------------------------------------------------------
def test_off_round_trip_plain_colours_normals(tmp_path, rng):
    colours = rng.integers(0, 256, size=(40, 3), dtype=np.uint8)
    normals = rng.normal(size=(40, 3))
    for name, mesh in {
        "plain": _mesh(rng),
        "coloured": _mesh(rng, colours=colours),
        "both": _mesh(rng, colours=colours, normals=normals),
    }.items():
        path = tmp_path / f"{name}.off"
        write_mesh(path, mesh)
        back = read_mesh(path)
        for field in ("points", "triangles", "colours", "normals"):
            np.testing.assert_array_equal(getattr(back, field), getattr(mesh, field),
                                          err_msg=f"{name} {field}")
    assert (tmp_path / "coloured.off").read_text().startswith("COFF\n")
    assert (tmp_path / "both.off").read_text().startswith("CNOFF\n")


def test_off_comments_polygons_and_float_colours(tmp_path):
    path = tmp_path / "poly.off"
    path.write_text(
        "# a comment before the header\n"
        "COFF\n"
        "\n"
        "5 3 0   # counts\n"
        "0 0 0 1.0 0.0 0.0 1.0\n"
        "1 0 0 0.0 1.0 0.0 1.0\n"
        "1 1 0 0.0 0.0 1.0 1.0  # trailing comment\n"
        "0 1 0 0.5 0.5 0.5 1.0\n"
        "2 2 0 1 1 1 1.0\n"
        "4 0 1 2 3 255 0 0\n"  # a quad with a face colour (ignored)
        "3 1 4 2\n"
        "2 0 4\n"  # a two-corner face: dropped
    )
    mesh = off.read(path)
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    np.testing.assert_array_equal(mesh.colours[:4], [[255, 0, 0], [0, 255, 0], [0, 0, 255],
                                                     [128, 128, 128]])
    np.testing.assert_array_equal(mesh.colours[4], [255, 255, 255])


def test_off_counts_on_header_line_integer_colours_and_st(tmp_path):
    path = tmp_path / "inline.off"
    path.write_text("COFF 3 1 0\n0 0 0 10 20 30 255\n1 0 0 1 2 3 255\n0 1 0 0 0 0 255\n3 0 1 2\n")
    mesh = off.read(path)
    np.testing.assert_array_equal(mesh.colours, [[10, 20, 30], [1, 2, 3], [0, 0, 0]])
    path.write_text("STOFF\n3 1 0\n0 0 0 0 0\n1 0 0 1 0\n0 1 0 0 1\n3 0 1 2\n")
    mesh = off.read(path)
    np.testing.assert_array_equal(mesh.per_vertex_uv(), [[0, 0], [1, 0], [0, 1]])


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        ("", None, "empty file"),
        ("PLY\n3 1 0\n", 1, "not an OFF file"),
        ("4OFF\n", 1, "not supported"),
        ("OFF\nthree 1 0\n", 2, "expected 'n_vertices n_faces n_edges'"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n", 4, "truncated: header says 3 vertices and 1 faces, found"
         " 2 vertex and 0 face lines"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 2 1\n", 7, "more lines than"),
        ("OFF\n3 1 0\n0 0 0\n1 0\n0 1 0\n3 0 1 2\n", 4, "vertex line has 2 numbers, expected 3"),
        ("OFF\n3 1 0\n0 0 0\n1 x 0\n0 1 0\n3 0 1 2\n", 4, "'x' is not a number"),
        ("OFF\n3 1 0\n0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n", 4, "NaN or inf"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n", 6, "vertex index 3 out of range"),
        ("OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n4 0 1 2 -1\n", 7,
         "vertex index -1 out of range"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n4 0 1 2\n", 6, "face says 4 corners but has 3"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1.5 2\n", 6, "malformed face"),
        ("COFF\n2 0 0\n0 0 0 1 2 3 255\n0 1 0 300 0 0 255\n", 4, "colour outside 0-255"),
    ],
)
def test_off_malformed(tmp_path, text, line, message):
    path = tmp_path / "bad.off"
    path.write_text(text)
    with _raises(path, line, message):
        off.read(path)


# -- STL ------------------------------------------------------------------------------------
def _distinct_mesh(rng, n=60, m=100):
    """Every vertex used, in order of first appearance, so merging restores it exactly."""
    points = rng.normal(size=(n, 3)) * 20
    triangles = np.concatenate([np.arange(n), rng.integers(0, n, size=3 * m - n)]).reshape(-1, 3)
    return TexturedMesh(points, triangles)


def test_stl_binary_round_trip_merges_in_first_appearance_order(tmp_path, rng):
    mesh = _distinct_mesh(rng)
    path = tmp_path / "mesh.stl"
    write_mesh(path, mesh)
    assert path.stat().st_size == 84 + 50 * mesh.n_triangles
    back = read_mesh(path)
    np.testing.assert_array_equal(back.triangles, mesh.triangles)
    np.testing.assert_array_equal(back.points, mesh.points.astype(np.float32))
    soup = stl.read(path, merge=False)
    assert soup.n_points == 3 * mesh.n_triangles
    np.testing.assert_array_equal(soup.points, mesh.points.astype(np.float32)[mesh.triangles]
                                  .reshape(-1, 3))
    np.testing.assert_array_equal(soup.triangles.ravel(), np.arange(soup.n_points))


def test_stl_ascii_round_trip_is_exact(tmp_path, rng):
    mesh = _distinct_mesh(rng)
    path = tmp_path / "mesh.stl"
    stl.write(path, mesh, ascii=True)
    assert path.read_text().startswith("solid morphable\n")
    back = stl.read(path)
    np.testing.assert_array_equal(back.points, mesh.points)
    np.testing.assert_array_equal(back.triangles, mesh.triangles)


def test_stl_binary_header_starting_with_solid(tmp_path, rng):
    mesh = _distinct_mesh(rng)
    path = tmp_path / "cad.stl"
    stl.write(path, mesh)
    data = bytearray(path.read_bytes())
    data[:20] = b"solid exported by X\n"
    path.write_bytes(bytes(data))
    np.testing.assert_array_equal(stl.read(path).triangles, mesh.triangles)


def test_stl_merges_negative_zero(tmp_path):
    path = tmp_path / "zero.stl"
    path.write_text(
        "solid z\n"
        " facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 0 0\n   vertex 0 1 0\n"
        "  endloop\n endfacet\n"
        " FACET NORMAL 0 0 1\n  OUTER LOOP\n   VERTEX -0.0 0 0\n   VERTEX 0 -1 0\n"
        "   VERTEX 1 0 0\n  ENDLOOP\n ENDFACET\n"
        "endsolid z\n"
    )
    mesh = stl.read(path)
    assert mesh.n_points == 4
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [0, 3, 1]])


def test_stl_empty_ascii_solid(tmp_path):
    path = tmp_path / "empty.stl"
    path.write_text("solid nothing\nendsolid nothing\n")
    mesh = stl.read(path)
    assert mesh.n_points == 0 and mesh.n_triangles == 0


FACET = ("facet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
         "endloop\nendfacet\n")


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        ("solid s\n" + FACET + "facet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
         "endloop\nendfacet\nendsolid s\n", 9, "expected 'facet normal"),
        ("solid s\n" + FACET, 9, "or 'endsolid'"),
        ("solid s\n" + FACET + "endsolid s\nfacet\n", 10, "unexpected data after 'endsolid'"),
        ("solid s\n" + FACET + FACET.replace("vertex 1 0 0", "vertex 1 zero 0") + "endsolid\n",
         12, "'zero' is not a number"),
        ("solid s\n" + FACET + FACET.replace("vertex 1 0 0", "vertex 1 nan 0") + "endsolid\n",
         9, "triangle 1 has a NaN or inf"),
    ],
)
def test_stl_ascii_malformed(tmp_path, text, line, message):
    path = tmp_path / "bad.stl"
    path.write_text(text)
    with _raises(path, line, message):
        stl.read(path)


def test_stl_binary_truncated_and_nan(tmp_path, rng):
    mesh = _distinct_mesh(rng)
    path = tmp_path / "cut.stl"
    stl.write(path, mesh)
    data = path.read_bytes()
    path.write_bytes(data[:-7])
    with _raises(path, None, f"header says {mesh.n_triangles} triangles .* but the file has"
                 f" {len(data) - 7} bytes \\(truncated\\)"):
        stl.read(path)
    path.write_bytes(data[:50])
    with _raises(path, None, "truncated binary STL: 50 bytes"):
        stl.read(path)
    corrupt = bytearray(data)
    corrupt[84 + 50 * 3 + 12 : 84 + 50 * 3 + 16] = np.float32(np.inf).tobytes()
    path.write_bytes(bytes(corrupt))
    with _raises(path, None, "triangle 3 has a NaN or inf"):
        stl.read(path)

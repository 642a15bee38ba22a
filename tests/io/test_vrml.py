"""VRML 2.0 reader/writer: BU-3DFE-style text, round trips with UV seams, bad input."""

from __future__ import annotations

import gzip
import re

import numpy as np
import pytest

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io import read_mesh, vrml, write_mesh
from morphable.io.images import write_image

BU3DFE_STYLE = """#VRML V2.0 utf8

# Produced by a 3dMD-like exporter
WorldInfo { title "F0001_NE00WH" info [ "subject 1", "neutral" ] }
NavigationInfo { type [ "EXAMINE", "ANY" ] headlight TRUE }
Viewpoint { position 0 0 600 orientation 0 1 0 0 description "front" }
DEF root Transform {
  children [
    DEF face_shape Shape {
      appearance Appearance {
        material Material { diffuseColor 0.8 0.8 0.8 }
        texture DEF tex ImageTexture {
          url [ "F0001_NE00WH_F2D.bmp" ]  # the 2D texture
          repeatS FALSE repeatT FALSE
        }
      }
      geometry DEF face_ifs IndexedFaceSet {
        solid FALSE
        ccw TRUE
        convex TRUE
        creaseAngle 1.57
        coord DEF face_coords Coordinate {
          point [
            -10.5 20.25 30.0,  # vertex 0
            -9.5 20.25 30.5,
            -9.5 21.25 31.0,
            -10.5 21.25 30.75,
            -8.5 20.25 29.5
          ]
        }
        texCoord TextureCoordinate {
          point [ 0.1 0.2, 0.3 0.2, 0.3 0.4, 0.1 0.4, 0.5 0.2, 0.9 0.9 ]
        }
        coordIndex [
          0, 1, 2, 3, -1,   # a quad
          1, 4, 2, -1
        ]
        texCoordIndex [
          0, 1, 2, 3, -1,
          5, 4, 2, -1
        ]
      }
    }
  ]
}
"""


@pytest.fixture
def texture(rng):
    return rng.integers(0, 256, size=(8, 6, 3), dtype=np.uint8)


def test_bu3dfe_style_text(tmp_path, texture):
    write_image(tmp_path / "F0001_NE00WH_F2D.bmp", texture)
    path = tmp_path / "F0001_NE00WH_F3D.wrl"
    path.write_text(BU3DFE_STYLE)
    mesh = vrml.read(path)
    np.testing.assert_array_equal(mesh.points[0], [-10.5, 20.25, 30.0])
    assert mesh.n_points == 5
    # the quad is fan-triangulated, the triangle kept
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    np.testing.assert_array_equal(mesh.triangles_uv, [[0, 1, 2], [0, 2, 3], [5, 4, 2]])
    assert mesh.uv.shape == (6, 2)
    np.testing.assert_array_equal(mesh.uv[5], [0.9, 0.9])
    np.testing.assert_array_equal(mesh.texture, texture)
    assert mesh.texture_path == tmp_path / "F0001_NE00WH_F2D.bmp"
    # vertex 1 has different texture coordinates in two triangles: a seam
    assert not mesh.has_per_vertex_uv


def test_url_string_no_commas_and_per_vertex_uv(tmp_path, texture):
    write_image(tmp_path / "t.png", texture)
    path = tmp_path / "plain.wrl"
    path.write_text(
        '#VRML V2.0 utf8\nShape { appearance Appearance { texture ImageTexture { url "t.png" } }\n'
        "geometry IndexedFaceSet { coord Coordinate { point [ 0 0 0 1 0 0 1 1 0 ] }\n"
        "texCoord TextureCoordinate { point [ 0 0 1 0 1 1 ] }\n"
        "coordIndex [ 0 1 2 ] } }\n"  # no trailing -1, no texCoordIndex
    )
    mesh = vrml.read(path)
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2]])
    assert mesh.has_per_vertex_uv
    np.testing.assert_array_equal(mesh.per_vertex_uv(), [[0, 0], [1, 0], [1, 1]])
    np.testing.assert_array_equal(mesh.texture, texture)


def test_use_ccw_false_and_transform(tmp_path):
    path = tmp_path / "use.wrl"
    path.write_text(
        "#VRML V2.0 utf8\n"
        "Transform { translation 1 2 3 children [\n"
        "  Shape { geometry IndexedFaceSet { ccw FALSE\n"
        "    coord DEF C Coordinate { point [ 0 0 0, 1 0 0, 0 1 0 ] } coordIndex [ 0 2 1 -1 ] } }\n"
        "]}\n"
        "Shape { geometry IndexedFaceSet { coord USE C coordIndex [ 0, 1, 2, -1 ] } }\n"
    )
    mesh = vrml.read(path)
    np.testing.assert_array_equal(mesh.points[:3], [[1, 2, 3], [2, 2, 3], [1, 3, 3]])
    np.testing.assert_array_equal(mesh.points[3:], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    # ccw FALSE reversed to counter-clockwise; the second shape's indices offset by 3
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [3, 4, 5]])


def test_rotation_and_scale_transform(tmp_path):
    path = tmp_path / "rot.wrl"
    path.write_text(
        "#VRML V2.0 utf8\nTransform { rotation 0 0 1 1.5707963267948966 scale 2 2 2 children [\n"
        "Shape { geometry IndexedFaceSet { coord Coordinate { point [ 1 0 0, 0 1 0, 0 0 1 ] }\n"
        "coordIndex [ 0 1 2 -1 ] } } ] }\n"
    )
    mesh = vrml.read(path)
    np.testing.assert_allclose(mesh.points, [[0, 2, 0], [-2, 0, 0], [0, 0, 2]], atol=1e-12)


def _seam_mesh(rng, texture):
    # two triangles sharing the edge 1-2; vertex 1 and 2 get different uv per triangle
    points = rng.normal(size=(4, 3)) * 50
    triangles = np.array([[0, 1, 2], [2, 1, 3]])
    uv = rng.random((6, 2))
    triangles_uv = np.array([[0, 1, 2], [3, 4, 5]])
    colours = rng.integers(0, 256, size=(4, 3), dtype=np.uint8)
    normals = rng.normal(size=(4, 3))
    return TexturedMesh(points, triangles, uv=uv, triangles_uv=triangles_uv, texture=texture,
                        colours=colours, normals=normals)


def test_round_trip_keeps_seams_exactly(tmp_path, rng, texture):
    mesh = _seam_mesh(rng, texture)
    path = tmp_path / "seam.wrl"
    vrml.write(path, mesh)
    assert (tmp_path / "seam.bmp").is_file()
    assert 'url "seam.bmp"' in path.read_text()
    back = vrml.read(path)
    assert back.n_points == 4
    for name in ("points", "triangles", "uv", "triangles_uv", "texture", "colours", "normals"):
        np.testing.assert_array_equal(getattr(back, name), getattr(mesh, name), err_msg=name)


def test_round_trip_larger_random_mesh_via_dispatch(tmp_path, rng):
    n, m = 2000, 3900
    points = rng.normal(size=(n, 3)) * 100
    triangles = rng.integers(0, n, size=(m, 3))
    uv = rng.random((n, 2))
    texture = rng.integers(0, 256, size=(16, 16, 3), dtype=np.uint8)
    mesh = TexturedMesh(points, triangles, uv=uv, texture=texture)
    path = tmp_path / "big.wrl"
    write_mesh(path, mesh, texture_name="big_texture.png")
    back = read_mesh(path)
    np.testing.assert_array_equal(back.points, points)
    np.testing.assert_array_equal(back.triangles, triangles)
    np.testing.assert_array_equal(back.uv[back.triangles_uv], uv[triangles])
    np.testing.assert_array_equal(back.texture, texture)
    assert back.texture_path.name == "big_texture.png"


def test_untextured_round_trip_and_gzip(tmp_path, rng):
    mesh = TexturedMesh(rng.normal(size=(10, 3)), rng.integers(0, 10, size=(12, 3)))
    path = tmp_path / "plain.wrl"
    vrml.write(path, mesh)
    assert "ImageTexture" not in path.read_text()
    zipped = tmp_path / "zipped.wrl"
    zipped.write_bytes(gzip.compress(path.read_bytes()))
    for p in (path, zipped):
        back = vrml.read(p)
        np.testing.assert_array_equal(back.points, mesh.points)
        np.testing.assert_array_equal(back.triangles, mesh.triangles)
        assert back.uv is None and back.texture is None


def test_missing_texture(tmp_path):
    path = tmp_path / "F0001_NE00WH_F3D.wrl"
    path.write_text(BU3DFE_STYLE)
    with pytest.raises(FormatError, match=r"F0001_NE00WH_F3D\.wrl:\d+: .*F0001_NE00WH_F2D\.bmp"):
        vrml.read(path)
    mesh = vrml.read(path, load_texture=False)  # geometry only: the texture may be absent
    assert mesh.texture is None and mesh.uv.shape == (6, 2)
    assert mesh.texture_path.name == "F0001_NE00WH_F2D.bmp"


def test_texture_name_case_mismatch(tmp_path, texture):
    write_image(tmp_path / "F0001_NE00WH_F2D.BMP", texture)
    path = tmp_path / "case.wrl"
    path.write_text(BU3DFE_STYLE)
    np.testing.assert_array_equal(vrml.read(path).texture, texture)


def test_several_textures_rejected(tmp_path):
    shape = ('Shape { appearance Appearance { texture ImageTexture { url "URL" } }\n'
             "geometry IndexedFaceSet { coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0 ] }\n"
             "texCoord TextureCoordinate { point [ 0 0, 1 0, 0 1 ] } coordIndex [ 0 1 2 -1 ] } }\n")
    path = tmp_path / "two.wrl"
    a, b = shape.replace("URL", "a.bmp"), shape.replace("URL", "b.bmp")
    path.write_text("#VRML V2.0 utf8\n" + a + b)
    with pytest.raises(FormatError, match=r"two\.wrl:\d+: shapes use 2 different textures"):
        vrml.read(path, load_texture=False)
    # the same texture twice: concatenated, texture coordinates offset
    path.write_text("#VRML V2.0 utf8\n" + a + a)
    mesh = vrml.read(path, load_texture=False)
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [3, 4, 5]])
    np.testing.assert_array_equal(mesh.triangles_uv, [[0, 1, 2], [3, 4, 5]])
    # a textured and an untextured shape cannot share one TexturedMesh
    bare = ("Shape { geometry IndexedFaceSet { coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0 ] }"
            " coordIndex [ 0 1 2 -1 ] } }\n")
    path.write_text("#VRML V2.0 utf8\n" + a + bare)
    with pytest.raises(FormatError, match=r"two\.wrl:5: 2 shapes, some with texture coordinates"):
        vrml.read(path, load_texture=False)


def _geometry(body: str) -> str:
    return "#VRML V2.0 utf8\nShape {\n geometry IndexedFaceSet {\n" + body + "\n }\n}\n"


GOOD_COORD = "coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0, 1 1 0 ] }"


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        ("#VRML V1.0 ascii\nSeparator { }\n", 1, "VRML 1.0"),
        ("#Inventor V2.1 ascii\n", 1, "not a VRML 2.0 file"),
        (_geometry("coordIndex [ 0 1 2 -1 ]"), 3, "no 'coord Coordinate"),
        (_geometry(GOOD_COORD + "\ncoordIndex [ 0 1 2 -1,\n 0 2 4 -1 ]"), 6,
         "coordIndex index 4 out of range \\(4 points\\)"),
        (_geometry(GOOD_COORD + "\ntexCoord TextureCoordinate { point [ 0 0, 1 0, 0 1 ] }"
                   "\ncoordIndex [ 0 1 2 -1 1 2 3 -1 ]\ntexCoordIndex [ 0 1 2 -1 ]"), 7,
         "texCoordIndex has 4 entries but coordIndex has 8"),
        (_geometry(GOOD_COORD + "\ntexCoord TextureCoordinate { point [ 0 0, 1 0, 0 1 ] }"
                   "\ncoordIndex [ 0 1 2 -1 ]\ntexCoordIndex [ 0 -1 1 -1 ]"), 7,
         "texCoordIndex polygons do not match"),
        (_geometry(GOOD_COORD + "\ntexCoord TextureCoordinate { point [ 0 0, 1 0 ] }"
                   "\ncoordIndex [ 0 1 2 -1 ]"), 6, "coordIndex 2 indexes texCoord"),
        (_geometry("coord Coordinate { point [ 0 0 0,\n 1 nan 0, 0 1 0 ] }\ncoordIndex [ 0 1 2 ]"),
         5, "NaN or inf"),
        (_geometry("coord Coordinate { point [ 0 0 0,\n 1 0 0, 0 1 inf ] }\ncoordIndex [ 0 1 2 ]"),
         5, "NaN or inf"),
        (_geometry("coord Coordinate { point [ 0 0 0,\n 1 0 0, 0 1.2.3 0 ] }"), 5,
         "'1.2.3' is not a number"),
        (_geometry("coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0 ] }\ncoordIndex [ 0 1 2.5 ]"),
         5, "'2.5' is not an integer"),
        (_geometry("coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 ] }"), 4, "not a multiple of 3"),
        (_geometry("coord USE NOWHERE"), 4, "USE of undefined name 'NOWHERE'"),
        ("#VRML V2.0 utf8\nShape {\n geometry IndexedFaceSet {\n" + GOOD_COORD, 4,
         "unexpected end of file"),
        ("#VRML V2.0 utf8\nShape { geometry IndexedFaceSet { " + GOOD_COORD + " } }\n}\n", 3,
         "expected a node"),
        ("#VRML V2.0 utf8\nShape { geometry IndexedFaceSet { coord Coordinate { point [ 0 0 0 \n"
         "1 0 0 ] } } ] }\n", 3, "expected a field name"),
        ('#VRML V2.0 utf8\nShape { appearance Appearance { texture ImageTexture { url "a.bmp }',
         2, "unexpected character"),
        ("#VRML V2.0 utf8\nWorldInfo { }\n", None, "no Shape with an IndexedFaceSet"),
    ],
)
def test_malformed(tmp_path, text, line, message):
    path = tmp_path / "bad.wrl"
    path.write_text(text)
    where = re.escape(str(path)) + ("" if line is None else f":{line}")
    with pytest.raises(FormatError, match=f"^{where}: .*{message}"):
        vrml.read(path)


def test_binary_garbage(tmp_path):
    path = tmp_path / "junk.wrl"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(FormatError, match="junk.wrl:1: not a VRML 2.0 file"):
        vrml.read(path)


def test_fifty_thousand_vertices(tmp_path, rng):
    """A BU-4DFE-sized scan reads back exactly (speed is reported by the benchmark)."""
    n = 50_000
    points = rng.normal(size=(n, 3)) * 80
    triangles = rng.integers(0, n, size=(2 * n, 3))
    mesh = TexturedMesh(points, triangles, uv=rng.random((n, 2)))
    path = tmp_path / "scan.wrl"
    vrml.write(path, mesh)
    back = vrml.read(path)
    np.testing.assert_array_equal(back.points, points)
    np.testing.assert_array_equal(back.triangles, triangles)
    np.testing.assert_array_equal(back.uv[back.triangles_uv], mesh.uv[triangles])

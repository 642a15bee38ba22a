"""OBJ reader/writer: round trips (seams included), every index form, strict errors."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io import obj
from morphable.io.images import write_image


def seam_mesh(rng: np.random.Generator, side: int = 6) -> TexturedMesh:
    """A grid whose middle column of vertices has two UVs (one per side of the seam)."""
    x, y = np.meshgrid(np.arange(side, dtype=float), np.arange(side, dtype=float))
    points = np.stack([x, y, rng.normal(size=x.shape)], -1).reshape(-1, 3) * 10.0
    idx = np.arange(side * side).reshape(side, side)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    triangles = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    uv = rng.uniform(size=(side * side, 2))
    mid = idx[:, side // 2]
    uv_extra = rng.uniform(size=(side, 2))
    remap = np.arange(side * side)
    remap[mid] = side * side + np.arange(side)
    right = points[triangles][:, :, 0].mean(1) > 10.0 * (side // 2)
    triangles_uv = triangles.copy()
    triangles_uv[right] = remap[triangles[right]]
    texture = rng.integers(0, 256, (8, 12, 3), dtype=np.uint8)
    return TexturedMesh(points=points, triangles=triangles, uv=np.vstack([uv, uv_extra]),
                        triangles_uv=triangles_uv, texture=texture)


def assert_same(a: TexturedMesh, b: TexturedMesh) -> None:
    assert a.n_points == b.n_points
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.triangles, b.triangles)
    for name in ("uv", "triangles_uv", "texture", "colours", "normals"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)


def write_text(path, text: str):
    path.write_bytes(text.encode())
    return path


# -- round trips ---------------------------------------------------------------------------
def test_round_trip_textured_seams_bit_exact(tmp_path, rng):
    mesh = seam_mesh(rng)
    assert not mesh.has_per_vertex_uv
    obj.write(tmp_path / "scan.obj", mesh)
    assert (tmp_path / "scan.mtl").is_file() and (tmp_path / "scan.png").is_file()
    back = obj.read(tmp_path / "scan.obj")
    assert_same(mesh, back)
    np.testing.assert_array_equal(back.corner_uv, mesh.corner_uv)
    assert back.texture_path == tmp_path / "scan.png"


def test_round_trip_colours_and_normals(tmp_path, rng):
    mesh = seam_mesh(rng)
    mesh = TexturedMesh(points=mesh.points, triangles=mesh.triangles,
                        colours=rng.integers(0, 256, (mesh.n_points, 3), dtype=np.uint8),
                        normals=mesh.vertex_normals)
    obj.write(tmp_path / "c.obj", mesh)
    assert not (tmp_path / "c.mtl").exists()
    assert_same(mesh, obj.read(tmp_path / "c.obj"))


def test_round_trip_jpeg_texture_format(tmp_path, rng):
    mesh = seam_mesh(rng)
    obj.write(tmp_path / "j.obj", mesh, texture_format="jpg")
    assert "map_Kd j.jpg" in (tmp_path / "j.mtl").read_text()
    assert obj.read(tmp_path / "j.obj").texture.shape == mesh.texture.shape


FIXTURES_OK = [HealthCheck.function_scoped_fixture]  # tmp_path is reused per example
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, allow_subnormal=True)


@settings(max_examples=25, deadline=None, suppress_health_check=FIXTURES_OK)
@given(data=st.data(), n=st.integers(3, 12), m=st.integers(1, 10), k=st.integers(1, 15))
def test_round_trip_property(tmp_path, data, n, m, k):
    """Any finite points/UVs and any valid topology come back bit-identical."""
    points = np.array(data.draw(st.lists(finite, min_size=3 * n, max_size=3 * n))).reshape(n, 3)
    tri = np.array(data.draw(st.lists(st.integers(0, n - 1), min_size=3 * m, max_size=3 * m)))
    uv = np.array(data.draw(st.lists(finite, min_size=2 * k, max_size=2 * k))).reshape(k, 2)
    tuv = np.array(data.draw(st.lists(st.integers(0, k - 1), min_size=3 * m, max_size=3 * m)))
    mesh = TexturedMesh(points=points, triangles=tri.reshape(m, 3), uv=uv,
                        triangles_uv=tuv.reshape(m, 3))
    obj.write(tmp_path / "p.obj", mesh)
    assert_same(mesh, obj.read(tmp_path / "p.obj"))


# -- hand-written files ----------------------------------------------------------------------
SQUARE_V = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
SQUARE_VT = "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
SQUARE_VN = "vn 0 0 1\nvn 0 0 1\nvn 0 0 1\nvn 0 0 1\n"


@pytest.mark.parametrize("faces, has_uv, has_normals", [
    ("f 1 2 3\nf 1 3 4\n", False, False),
    ("f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n", True, False),
    ("f 1//1 2//2 3//3\nf 1//1 3//3 4//4\n", False, True),
    ("f 1/1/1 2/2/2 3/3/3\nf 1/1/1 3/3/3 4/4/4\n", True, True),
    ("f -4/-4/-4 -3/-3/-3 -2/-2/-2\nf -4/-4/-4 -2/-2/-2 -1/-1/-1\n", True, True),
    ("f 1/1/1 2/2/2 3/3/3 4/4/4\n", True, True),  # quad → fan
    ("f  1/1   2/2\t3/3 \nf 1/1 3/3 4/4\n", True, False),  # irregular spacing
    ("f 1/1 2/2 3/3\nf 1/1 3/3 \\\n 4/4\n", True, False),  # continuation
])
def test_index_forms(tmp_path, faces, has_uv, has_normals):
    path = write_text(tmp_path / "s.obj", "# square\n" + SQUARE_V + SQUARE_VT + SQUARE_VN + faces)
    mesh = obj.read(path)
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [0, 2, 3]])
    assert (mesh.uv is not None) == has_uv
    assert (mesh.normals is not None) == has_normals
    if has_uv:
        np.testing.assert_array_equal(mesh.triangles_uv, [[0, 1, 2], [0, 2, 3]])
    fast = obj._parse_fast(path.read_bytes())
    slow = obj._parse_slow(path, path.read_bytes())
    if fast is not None:
        np.testing.assert_array_equal(fast.tri, slow.tri)


def test_negative_indices_are_relative_to_their_line(tmp_path):
    text = ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n"
            "v 5 5 5\nv 6 5 5\nv 5 6 5\nf -3 -2 -1\nf 1 2 -1\n")
    mesh = obj.read(write_text(tmp_path / "n.obj", text))
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [3, 4, 5], [0, 1, 5]])


def test_hexagon_fan_in_corner_order(tmp_path):
    text = "".join(f"v {np.cos(a)} {np.sin(a)} 0\n" for a in np.linspace(0, 5, 6)) + \
        "f 1 2 3 4 5 6\n"
    mesh = obj.read(write_text(tmp_path / "h.obj", text))
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]])


def test_comments_groups_crlf_and_vt_w(tmp_path):
    text = ("# exported\r\no head\r\ng face\r\ns 1\r\nv 0 0 0 # origin\r\nv 1 0 0\r\n"
            "v 0 1 0\r\n\r\nvt 0.5 0.25 0\r\nvt 1 0 0\r\nvt 0 1 0\r\nf 1/1 2/2 3/3\r\n")
    mesh = obj.read(write_text(tmp_path / "c.obj", text))
    np.testing.assert_array_equal(mesh.uv[0], [0.5, 0.25])
    np.testing.assert_array_equal(mesh.points[1], [1, 0, 0])


def test_vertex_colours_extension(tmp_path):
    text = "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 0.5\nf 1 2 3\n"
    mesh = obj.read(write_text(tmp_path / "c.obj", text))
    np.testing.assert_array_equal(mesh.colours, [[255, 0, 0], [0, 255, 0], [0, 0, 128]])


def test_inconsistent_normals_are_dropped(tmp_path):
    text = SQUARE_V + "vn 0 0 1\nvn 0 1 0\nf 1//1 2//1 3//1\nf 1//2 3//1 4//1\n"
    assert obj.read(write_text(tmp_path / "n.obj", text)).normals is None
    text = SQUARE_V + "vn 0 0 1\nf 1//1 2//1 3//1\nf 1//1 3//1 4//1\n"
    np.testing.assert_array_equal(obj.read(write_text(tmp_path / "m.obj", text)).normals,
                                  np.tile([0, 0, 1.0], (4, 1)))


def test_mtllib_usemtl_map_kd_with_options(tmp_path, rng):
    texture = rng.integers(0, 256, (4, 6, 3), dtype=np.uint8)
    (tmp_path / "maps").mkdir()
    write_image(tmp_path / "maps" / "skin.png", texture)
    (tmp_path / "lib").mkdir()
    write_text(tmp_path / "lib" / "face.mtl",
               "newmtl plain\nKd 1 1 1\nnewmtl skin\nKa 1 1 1\n"
               "map_Kd -bm 1 -o 0 0 ../maps/skin.png\n")
    text = "mtllib lib/face.mtl\n" + SQUARE_V + SQUARE_VT + \
        "usemtl plain\nusemtl skin\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
    mesh = obj.read(write_text(tmp_path / "face.obj", text))
    np.testing.assert_array_equal(mesh.texture, texture)
    assert mesh.texture_path == tmp_path / "lib" / ".." / "maps" / "skin.png"


def test_two_textures_raise(tmp_path, rng):
    for name in ("a", "b"):
        write_image(tmp_path / f"{name}.png", rng.integers(0, 256, (2, 2, 3), dtype=np.uint8))
    write_text(tmp_path / "m.mtl", "newmtl a\nmap_Kd a.png\nnewmtl b\nmap_Kd b.png\n")
    text = ("mtllib m.mtl\n" + SQUARE_V + SQUARE_VT
            + "usemtl a\nf 1/1 2/2 3/3\nusemtl b\nf 1/1 3/3 4/4\n")
    with pytest.raises(FormatError, match="2 different textures"):
        obj.read(write_text(tmp_path / "t.obj", text))


def test_reads_trimesh_export(tmp_path, rng):
    trimesh = pytest.importorskip("trimesh")
    mesh = seam_mesh(rng)
    tm = trimesh.Trimesh(vertices=mesh.points, faces=mesh.triangles, process=False)
    tm.export(tmp_path / "t.obj")
    back = obj.read(tmp_path / "t.obj")
    np.testing.assert_allclose(back.points, mesh.points, rtol=1e-7, atol=1e-7)
    np.testing.assert_array_equal(back.triangles, mesh.triangles)


def test_trimesh_reads_ours(tmp_path, rng):
    trimesh = pytest.importorskip("trimesh")
    mesh = seam_mesh(rng)
    obj.write(tmp_path / "o.obj", mesh)
    tm = trimesh.load(tmp_path / "o.obj", process=False, maintain_order=True)
    # trimesh splits seam vertices; every corner still lands on the same point
    np.testing.assert_array_equal(tm.vertices[tm.faces], mesh.points[mesh.triangles])


def test_fast_and_slow_paths_agree_on_large_regular_file(tmp_path, rng):
    mesh = seam_mesh(rng, side=40)
    mesh = TexturedMesh(points=mesh.points, triangles=mesh.triangles, uv=mesh.uv,
                        triangles_uv=mesh.triangles_uv, normals=mesh.vertex_normals)
    obj.write(tmp_path / "big.obj", mesh)
    data = (tmp_path / "big.obj").read_bytes()
    fast = obj._parse_fast(data)
    assert fast is not None
    slow = obj._parse_slow(tmp_path / "big.obj", data)
    for name in ("v", "vt", "vn", "tri", "tri_vt", "tri_vn"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_fast_path_matches_per_line_parser(data):
    """Random layouts (spacing, tabs, CRLF, comments, negative indices, polygons): the bulk
    parser either declines or agrees exactly with the per-line reference parser."""
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    n = data.draw(st.integers(3, 8))
    gap = lambda: data.draw(st.sampled_from([" ", "  ", "\t", " \t"]))  # noqa: E731
    eol = data.draw(st.sampled_from(["\n", "\r\n"]))
    form = data.draw(st.sampled_from(["{v}", "{v}/{t}", "{v}//{n}", "{v}/{t}/{n}"]))
    lines = []
    for _ in range(n):
        xyz = gap().join(repr(float(c)) for c in rng.normal(size=3))
        lines += [f"v{gap()}{xyz}", f"vt {rng.uniform():.6f} {rng.uniform():.6f}", "vn 0 0 1"]
        if data.draw(st.booleans()):
            lines.append("# comment " + gap())
    for _ in range(data.draw(st.integers(1, 6))):
        k = data.draw(st.integers(3, min(n, 5)))
        corners = rng.choice(n, size=k, replace=False) + 1
        if data.draw(st.booleans()):
            corners = corners - n - 1  # relative: all n elements precede the faces
        text = gap().join(form.format(v=c, t=c, n=c) for c in corners)
        lines.append(f"f{gap()}{text}")
    raw = (eol.join(lines) + eol).encode()
    fast = obj._parse_fast(raw)
    slow = obj._parse_slow("random.obj", raw)
    if fast is not None:
        for name in ("v", "vt", "vn", "tri", "tri_vt", "tri_vn"):
            a, b = getattr(fast, name), getattr(slow, name)
            assert (a is None) == (b is None), name
            if a is not None:
                np.testing.assert_array_equal(a, b, err_msg=name)


# -- errors ----------------------------------------------------------------------------------
TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"


@pytest.mark.parametrize("text, line, message", [
    (TRI + "f 1 2 4\n", 4, "index out of range"),
    (TRI + "f 0 1 2\n", 4, "index 0"),
    (TRI + "f 1 2 -4\n", 4, "out of range"),
    (TRI + "vt 0 0\nf 1/1 2/2 3/2\n", 5, "texture coordinate index out of range"),
    ("v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 1, "non-finite"),
    ("v 0 0 0\nv 1 inf 0\nv 0 1 0\nf 1 2 3\n", 2, "non-finite"),
    ("v 0 0 0\nv 1 0 0\nv 0 1e999 0\nf 1 2 3\n", 3, "overflows"),
    ("v 0 0 0\nv 1 0.0.1 0\nv 0 1 0\nf 1 2 3\n", 2, "malformed number"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2x 3\n", 4, "malformed vertex index"),
    (TRI + "f 1 2\n", 4, "at least 3 corners"),
    (TRI + "f 1 2 3\nv 0 0", 5, "needs 3 to 6 numbers"),  # truncated mid-line
    (TRI + "f 1 2 3\nf 1 2 3/", 5, "malformed face corner"),  # truncated mid-corner
    (TRI + "vt 0 0\nf 1/1 2/1 3/1\nf 1 2 3\n", 6, "some faces have texture coordinates"),
    (TRI + "f 1/1 2 3\n", 4, "mixes index forms"),
    (TRI + "bogus 1 2\nf 1 2 3\n", 4, "unknown OBJ statement"),
    (TRI + "mtllib missing.mtl\nf 1 2 3\n", 4, "'missing.mtl' not found"),
])
def test_errors_name_file_and_line(tmp_path, text, line, message):
    path = write_text(tmp_path / "bad.obj", text)
    with pytest.raises(FormatError, match=re.escape(message)) as info:
        obj.read(path)
    assert str(info.value).startswith(f"{path}:{line}:")


def test_empty_mesh_raises(tmp_path):
    for text in ("", TRI, "# nothing\n"):
        path = write_text(tmp_path / "e.obj", text)
        with pytest.raises(FormatError, match="no faces") as info:
            obj.read(path)
        assert str(path) in str(info.value)


def test_missing_texture_names_file(tmp_path):
    write_text(tmp_path / "m.mtl", "newmtl skin\n\nmap_Kd gone.jpg\n")
    path = write_text(tmp_path / "t.obj", "mtllib m.mtl\nusemtl skin\n" + TRI + "f 1 2 3\n")
    with pytest.raises(FormatError, match="texture file 'gone.jpg' not found") as info:
        obj.read(path)
    assert str(info.value).startswith(f"{tmp_path / 'm.mtl'}:3:")


def test_missing_obj_file(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        obj.read(tmp_path / "nope.obj")


@settings(max_examples=40, deadline=None, suppress_health_check=FIXTURES_OK)
@given(cut=st.integers(1, 200))
def test_truncation_never_escapes_as_other_error(tmp_path, cut):
    """Cutting a valid file anywhere gives a mesh or a FormatError, never another error."""
    mesh = seam_mesh(np.random.default_rng(3), side=4)
    obj.write(tmp_path / "full.obj", mesh)
    data = (tmp_path / "full.obj").read_bytes()
    path = tmp_path / "cut.obj"
    path.write_bytes(data[: len(data) * cut // 201])
    try:
        obj.read(path)
    except FormatError as error:
        assert str(path) in str(error)

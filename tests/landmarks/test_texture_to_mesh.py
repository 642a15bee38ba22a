"""Texture landmarks to mesh landmarks: barycentric (exact, seams) and nearest (thesis 3.4)."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.geometry.conventions import pixel_to_uv, uv_to_pixel
from morphable.geometry.landmarks import Landmarks
from morphable.geometry.mesh import TexturedMesh
from morphable.landmarks.texture_to_mesh import (
    SNAP_TOLERANCE_MM,
    SNAP_TOLERANCE_PX,
    STATUS_OFF_SURFACE,
    STATUS_OK,
    STATUS_SNAPPED,
    texture_to_mesh,
)

W, H = 400, 300  # texture image size


def seamed_mesh(n: int = 24) -> TexturedMesh:
    """A curved grid whose left and right halves are separate UV charts.

    The column of vertices at x = 0 is shared by both halves in 3D but has two texture
    coordinates (a seam): the left chart occupies u in [0.05, 0.45] and the right chart
    u in [0.55, 0.95], mirrored, so the texture layout is an atlas.
    """
    xs = np.linspace(-1.0, 1.0, 2 * n + 1)
    ys = np.linspace(-1.0, 1.0, n + 1)
    gx, gy = np.meshgrid(xs, ys)
    gz = 0.3 * np.cos(1.5 * gx) * np.cos(gy) + 0.05 * gx * gy
    points = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()]) * 50.0
    cols = len(xs)

    def vid(r, c):
        return r * cols + c

    triangles, corner_uv = [], []
    uv_of = {}

    def uv_index(r, c, chart):
        key = (r, c, chart)
        if key not in uv_of:
            x, y = xs[c], ys[r]
            v = 0.1 + 0.8 * (y + 1) / 2
            u = 0.05 + 0.4 * (x + 1) if chart == 0 else 0.95 - 0.4 * x
            uv_of[key] = (len(uv_of), (u, v))
        return uv_of[key][0]

    for r in range(len(ys) - 1):
        for c in range(cols - 1):
            chart = 0 if c < n else 1
            quad = [(r, c), (r, c + 1), (r + 1, c + 1), (r + 1, c)]
            for tri in ([0, 1, 2], [0, 2, 3]):
                corners = [quad[k] for k in tri]
                triangles.append([vid(*rc) for rc in corners])
                corner_uv.append([uv_index(*rc, chart) for rc in corners])
    uv = np.zeros((len(uv_of), 2))
    for index, coord in uv_of.values():
        uv[index] = coord
    texture = np.zeros((H, W, 3), np.uint8)
    return TexturedMesh(points, np.array(triangles), uv, np.array(corner_uv), texture)


def test_barycentric_recovers_surface_points_exactly_across_a_seam(rng):
    mesh = seamed_mesh()
    assert not mesh.has_per_vertex_uv  # really seamed
    tri = rng.integers(0, mesh.n_triangles, size=200)
    w = rng.dirichlet(np.ones(3), size=200)
    # Include points exactly on the seam column (a corner weight of 0 along x = 0).
    truth = np.einsum("pk,pkd->pd", w, mesh.points[mesh.triangles[tri]])
    uv = np.einsum("pk,pkd->pd", w, mesh.corner_uv[tri])
    pixels = uv_to_pixel(uv, W, H)
    mapped = texture_to_mesh(mesh, Landmarks(pixels))
    assert mapped.landmarks.space == "mesh" and mapped.method == "barycentric"
    assert all(s == STATUS_OK for s in mapped.status)
    np.testing.assert_allclose(mapped.landmarks.points, truth, atol=1e-9)
    np.testing.assert_array_equal(mapped.distance_px, 0.0)
    # The weights re-evaluate to the same points on the mesh.
    again = np.einsum(
        "pk,pkd->pd", mapped.barycentric, mesh.points[mesh.triangles[mapped.triangle]]
    )
    np.testing.assert_allclose(again, truth, atol=1e-9)


def test_seam_vertices_map_to_the_same_3d_point_from_both_charts():
    mesh = seamed_mesh()
    seam_y = (-0.5, 0.0, 0.37)
    pixels = []
    for y in seam_y:
        v = 0.1 + 0.8 * (y + 1) / 2
        pixels.append(uv_to_pixel(np.array([[0.45, v]]), W, H)[0])  # left chart edge
        pixels.append(uv_to_pixel(np.array([[0.95, v]]), W, H)[0])  # right chart edge
    mapped = texture_to_mesh(mesh, Landmarks(np.array(pixels)))
    p = mapped.landmarks.points
    np.testing.assert_allclose(p[0::2], p[1::2], atol=1e-9)
    np.testing.assert_allclose(p[:, 0], 0.0, atol=1e-9)


def test_points_off_the_uv_layout_are_flagged_with_a_fallback():
    mesh = seamed_mesh()
    gap = uv_to_pixel(np.array([[0.50, 0.5], [0.47, 0.2], [0.99, 0.99]]), W, H)
    mapped = texture_to_mesh(mesh, Landmarks(gap))
    assert mapped.status == (STATUS_OFF_SURFACE,) * 3
    assert mapped.off_surface.all()
    # Distances are the pixel gaps to the nearest chart.
    np.testing.assert_allclose(mapped.distance_px[:2], [0.05 * W, 0.02 * W], rtol=1e-6)
    # The fallback lies on the surface (on the nearest triangle's boundary).
    corners = mesh.points[mesh.triangles[mapped.triangle]]
    again = np.einsum("pk,pkd->pd", mapped.barycentric, corners)
    np.testing.assert_allclose(again, mapped.landmarks.points, atol=1e-9)
    assert np.all(mapped.barycentric >= 0)


def pixel_mesh(pixels: np.ndarray, triangles) -> TexturedMesh:
    """A mesh whose vertices sit at the given texture pixels (3D = pixel, z = index)."""
    uv = pixel_to_uv(pixels, 32, 32)
    points = np.column_stack([pixels, np.arange(len(pixels))])
    return TexturedMesh(points, np.array(triangles), uv, texture=np.zeros((32, 32, 3), np.uint8))


def test_nearest_assigns_each_landmark_its_nearest_vertex():
    verts = np.array([[2.0, 2.0], [20.0, 3.0], [5.0, 25.0], [28.0, 28.0]])
    mesh = pixel_mesh(verts, [[0, 1, 2], [1, 3, 2]])
    lms = np.array([[3.0, 1.0], [19.0, 6.0], [27.0, 25.0]])
    mapped = texture_to_mesh(mesh, Landmarks(lms), method="nearest")
    np.testing.assert_array_equal(mapped.landmarks.vertex_indices, [0, 1, 3])
    np.testing.assert_allclose(mapped.landmarks.points, mesh.points[[0, 1, 3]])
    np.testing.assert_allclose(
        mapped.distance_px, np.linalg.norm(lms - verts[[0, 1, 3]], axis=1), rtol=1e-12
    )


def test_nearest_tie_rule_moves_the_landmark_with_the_nearer_second_neighbour():
    # Vertex A = 0 at (10, 10); B = 1 at (14, 10); C = 2 at (10, 20).
    verts = np.array([[10.0, 10.0], [14.0, 10.0], [10.0, 20.0]])
    mesh = pixel_mesh(verts, [[0, 1, 2]])
    # L0 at (10, 12): nearest A (2), second B (sqrt 20 = 4.47).
    # L1 at (11, 10): nearest A (1), second B (3): nearer second neighbour -> moves to B.
    lms = np.array([[10.0, 12.0], [11.0, 10.0]])
    mapped = texture_to_mesh(mesh, Landmarks(lms), method="nearest")
    np.testing.assert_array_equal(mapped.landmarks.vertex_indices, [0, 1])
    # Mirror the roles (L1 first): the same landmark moves, whatever its index.
    mapped = texture_to_mesh(mesh, Landmarks(lms[::-1]), method="nearest")
    np.testing.assert_array_equal(mapped.landmarks.vertex_indices, [1, 0])


def test_nearest_tie_rule_disagrees_with_keep_the_nearest():
    # A = 0 at (10, 10), B = 1 at (16, 10), C = 2 at (10, 13).
    # L0 at (10, 11.2): 1.2 from A (nearest claimant), second C at 1.8.
    # L1 at (12.5, 10): 2.5 from A, second B at 3.5.
    # The thesis moves the landmark with the nearer second neighbour: L0 -> C, although
    # L0 is nearer A. (Total error: 1.8 + 2.5 = 4.3 < 1.2 + 3.5 = 4.7.)
    verts = np.array([[10.0, 10.0], [16.0, 10.0], [10.0, 13.0]])
    mesh = pixel_mesh(verts, [[0, 1, 2]])
    lms = np.array([[10.0, 11.2], [12.5, 10.0]])
    mapped = texture_to_mesh(mesh, Landmarks(lms), method="nearest")
    np.testing.assert_array_equal(mapped.landmarks.vertex_indices, [2, 0])


def test_nearest_three_way_conflict_resolves_to_distinct_vertices(rng):
    verts = np.array([[10.0, 10.0], [13.0, 10.0], [10.0, 14.0], [6.0, 10.0], [20.0, 20.0]])
    mesh = pixel_mesh(verts, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    lms = np.array([[10.5, 10.0], [10.0, 10.8], [9.4, 10.0]])  # all nearest to vertex 0
    mapped = texture_to_mesh(mesh, Landmarks(lms), method="nearest")
    vi = mapped.landmarks.vertex_indices
    assert len(set(vi.tolist())) == 3
    # Seconds: L0 -> 1 (2.5), L1 -> 2 (3.2), L2 -> 3 (3.4): L2 (farthest) keeps 0.
    np.testing.assert_array_equal(vi, [1, 2, 0])


def test_nearest_uses_the_nearer_uv_of_a_seam_vertex():
    mesh = seamed_mesh(8)
    # Right at the seam vertex on the right chart: the vertex is found through its
    # second texture coordinate.
    v = 0.1 + 0.8 * (0.0 + 1) / 2
    px = uv_to_pixel(np.array([[0.95, v], [0.45, v]]), W, H) + [[0.3, 0.0], [-0.3, 0.0]]
    mapped = texture_to_mesh(mesh, Landmarks(px[:1]), method="nearest")
    seam_vertex = mapped.landmarks.vertex_indices[0]
    np.testing.assert_allclose(mesh.points[seam_vertex, :2], [0.0, 0.0], atol=1e-9)
    other = texture_to_mesh(mesh, Landmarks(px[1:]), method="nearest")
    assert other.landmarks.vertex_indices[0] == seam_vertex


def test_bad_inputs():
    mesh = seamed_mesh(4)
    with pytest.raises(ValueError, match="method"):
        texture_to_mesh(mesh, Landmarks(np.zeros((2, 2))), method="closest")
    with pytest.raises(ValueError, match="space"):
        texture_to_mesh(mesh, Landmarks(np.zeros((2, 3)), "mesh"))
    bare = TexturedMesh(mesh.points, mesh.triangles)
    with pytest.raises(ValueError, match="texture coordinates"):
        texture_to_mesh(bare, Landmarks(np.zeros((2, 2))))


def holed_grid(size: int = 64, hole=(24, 40, 28, 36), mm_per_px: float = 0.5) -> TexturedMesh:
    """A curved grid textured 1:1 (vertex (c, r) at pixel (c, r)), with a hole.

    ``hole = (c0, c1, r0, r1)``: the cells with c0 <= c < c1 and r0 <= r < r1 are
    removed, like an eye hole of a scan.
    """
    r, c = np.mgrid[0:size, 0:size]
    pixels = np.column_stack([c.ravel(), r.ravel()]).astype(np.float64)
    z = 2.0 * np.sin(pixels[:, 0] / 15.0) * np.cos(pixels[:, 1] / 20.0)
    points = np.column_stack([mm_per_px * pixels[:, 0], -mm_per_px * pixels[:, 1], z])
    c0, c1, r0, r1 = hole
    triangles = []
    for rr in range(size - 1):
        for cc in range(size - 1):
            if c0 <= cc < c1 and r0 <= rr < r1:
                continue
            a, b, d, e = rr * size + cc, rr * size + cc + 1, (rr + 1) * size + cc, (
                rr + 1
            ) * size + cc + 1
            triangles += [[a, b, e], [a, e, d]]
    uv = pixel_to_uv(pixels, size, size)
    texture = np.zeros((size, size, 3), np.uint8)
    return TexturedMesh(points, np.array(triangles), uv, texture=texture)


def test_a_landmark_near_a_hole_rim_snaps_onto_the_rim_and_one_far_off_is_off_surface():
    mesh = holed_grid()
    # The hole spans pixels x 24..40, y 28..36 (its rim: the grid lines there).
    near = [[30.0, 28.0 + 2.5], [24.0 + 1.0, 32.0]]  # 2.5 px below the top rim, 1 px in
    far = [[32.0, 32.0]]  # the middle: 4 px from every rim
    mapped = texture_to_mesh(mesh, Landmarks(np.array(near + far)))
    assert mapped.status == (STATUS_SNAPPED, STATUS_SNAPPED, STATUS_OFF_SURFACE)
    np.testing.assert_array_equal(mapped.snapped, [True, True, False])
    np.testing.assert_array_equal(mapped.off_surface, [False, False, True])
    np.testing.assert_allclose(mapped.distance_px, [2.5, 1.0, 4.0], atol=1e-9)
    # The snapped point is the rim's closest point in the texture, lifted to 3D.
    def surface_at(x, y):
        return [0.5 * x, -0.5 * y, 2.0 * np.sin(x / 15.0) * np.cos(y / 20.0)]

    np.testing.assert_allclose(mapped.landmarks.points[0], surface_at(30.0, 28.0), atol=1e-9)
    np.testing.assert_allclose(mapped.landmarks.points[1], surface_at(24.0, 32.0), atol=1e-9)


def test_the_snap_tolerance_is_an_option():
    mesh = holed_grid()
    rim = Landmarks(np.array([[30.0, 30.5], [32.0, 32.0]]))  # 2.5 and 4 px off
    loose = {"snap_tolerance_mm": np.inf}
    assert texture_to_mesh(mesh, rim, snap_tolerance_px=0.0, **loose).status == (
        STATUS_OFF_SURFACE,
    ) * 2
    assert texture_to_mesh(mesh, rim, snap_tolerance_px=4.0, **loose).status == (
        STATUS_SNAPPED,
    ) * 2
    default = texture_to_mesh(mesh, rim)
    assert default.status[0] == (
        STATUS_SNAPPED
        if 2.5 <= SNAP_TOLERANCE_PX and default.distance_mm[0] <= SNAP_TOLERANCE_MM
        else STATUS_OFF_SURFACE
    )
    for name in ("snap_tolerance_px", "snap_tolerance_mm"):
        with pytest.raises(ValueError, match=name):
            texture_to_mesh(mesh, rim, **{name: -1.0})


def test_snapping_is_refused_where_a_texture_pixel_spans_many_mm():
    """The same 2.5 px step is 1.25 mm on a 0.5 mm/px face and 10 mm on a grazing rim."""
    rim = Landmarks(np.array([[30.0, 30.5]]))  # 2.5 px below the hole's upper rim
    fine = texture_to_mesh(holed_grid(mm_per_px=0.5), rim, snap_tolerance_mm=1.5)
    coarse = texture_to_mesh(holed_grid(mm_per_px=4.0), rim, snap_tolerance_mm=1.5)
    assert fine.status == (STATUS_SNAPPED,) and coarse.status == (STATUS_OFF_SURFACE,)
    np.testing.assert_allclose(fine.distance_mm, 1.25, atol=0.05)  # the grid's slope adds
    np.testing.assert_allclose(coarse.distance_mm, 10.0, atol=0.05)

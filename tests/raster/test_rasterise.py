"""Rasteriser: coverage against brute force, fill rule, z-buffer, interpolation,
perspective correctness and back-face culling."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from morphable.geometry.ops import barycentric_coordinates, triangle_normals
from morphable.raster import RasterBuffers, interpolate, rasterise

# ----------------------------------------------------------------------------- helpers


def cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z component of the cross product of 2D vectors (broadcasting)."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def pixel_centres(width: int, height: int) -> np.ndarray:
    """(h, w, 2) float64 pixel-centre coordinates (x, y)."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    return np.stack([xs, ys], axis=-1)


def brute_force_coverage(corners: np.ndarray, width: int, height: int) -> np.ndarray:
    """(h, w) bool: pixel centres inside a 2D triangle, by an independent formulation.

    Strictly inside: on the same side of every edge as the opposite corner. On an edge:
    covered when the triangle lies below the edge (larger y), or to its right when the
    edge is vertical — the rule the rasteriser documents — decided here from the
    position of the opposite corner, not from edge directions.
    """
    p = pixel_centres(width, height)
    covered = np.ones((height, width), dtype=bool)
    for k in range(3):
        a, b, opposite = corners[(k + 1) % 3], corners[(k + 2) % 3], corners[k]

        def side(q, a=a, b=b):
            return (b[0] - a[0]) * (q[..., 1] - a[1]) - (b[1] - a[1]) * (q[..., 0] - a[0])

        s_opp = side(opposite)
        s_pix = side(p)
        strictly = np.sign(s_pix) == np.sign(s_opp)
        if a[0] != b[0]:  # not vertical: is the opposite corner below the edge's line?
            t = (opposite[0] - a[0]) / (b[0] - a[0])
            owns = opposite[1] > a[1] + t * (b[1] - a[1])
        else:
            owns = opposite[0] > a[0]
        covered &= strictly | ((s_pix == 0) & owns)
    return covered


def coverage_counts(screen: np.ndarray, triangles: np.ndarray, width: int, height: int):
    """(h, w) int: how many triangles cover each pixel, one rasteriser run per triangle."""
    counts = np.zeros((height, width), dtype=int)
    for t in triangles:
        counts += rasterise(screen, t[None], width, height).mask
    return counts


def grid_mesh(nx: int, ny: int, x0: float, y0: float, step: float, *, alternate: bool):
    """A regular grid of (nx x ny) vertices split into triangles, both windings mixed."""
    xs, ys = np.meshgrid(x0 + step * np.arange(nx), y0 + step * np.arange(ny))
    points = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)], axis=1)
    tris = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            v00, v10 = j * nx + i, j * nx + i + 1
            v01, v11 = v00 + nx, v10 + nx
            if alternate and (i + j) % 2:
                tris += [[v00, v10, v11], [v00, v11, v01]]
            else:
                tris += [[v00, v10, v01], [v10, v11, v01]]
    return points, np.array(tris)


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere, triangles counter-clockwise seen from outside."""
    t = (1.0 + 5.0**0.5) / 2.0
    points = [
        [-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
        [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
        [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1],
    ]  # fmt: skip
    faces = [
        [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
        [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
        [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
        [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
    ]  # fmt: skip
    points = [np.array(p, float) / np.linalg.norm(p) for p in points]
    for _ in range(subdivisions):
        midpoint: dict[tuple[int, int], int] = {}

        def middle(i, j, midpoint=midpoint):
            key = (min(i, j), max(i, j))
            if key not in midpoint:
                m = points[i] + points[j]
                points.append(m / np.linalg.norm(m))
                midpoint[key] = len(points) - 1
            return midpoint[key]

        new_faces = []
        for a, b, c in faces:
            ab, bc, ca = middle(a, b), middle(b, c), middle(c, a)
            new_faces += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        faces = new_faces
    return np.array(points), np.array(faces)


def orthographic_front(points: np.ndarray, scale: float, width: int, height: int):
    """World (x right, y up, z to viewer) -> screen (x px, y px down, depth = -z)."""
    return np.stack(
        [
            (width - 1) / 2 + scale * points[:, 0],
            (height - 1) / 2 - scale * points[:, 1],
            -points[:, 2],
        ],
        axis=1,
    )


# ----------------------------------------------------------------------------- coverage


@pytest.mark.parametrize("integer_corners", [False, True])
def test_single_triangle_coverage_matches_brute_force(rng, integer_corners):
    width, height = 37, 29
    for _ in range(60):
        corners = rng.uniform(-8, 45, size=(3, 2))
        if integer_corners:  # pixel centres on edges and corners: exercises the tie rule
            corners = np.round(corners)
        screen = np.column_stack([corners, np.ones(3)])
        buffers = rasterise(screen, np.array([[0, 1, 2]]), width, height)
        area = cross2(corners[1] - corners[0], corners[2] - corners[0])
        if area == 0:
            assert not buffers.mask.any()
            continue
        expected = brute_force_coverage(corners, width, height)
        np.testing.assert_array_equal(buffers.mask, expected)
        # Barycentrics of the covered pixel centres, against geometry.ops.
        p = pixel_centres(width, height)[expected]
        if len(p):
            reference = barycentric_coordinates(p, np.broadcast_to(corners, (len(p), 3, 2)))
            np.testing.assert_allclose(buffers.barycentric[expected], reference, atol=1e-10)
        assert (buffers.triangle[expected] == 0).all()
        assert np.isinf(buffers.depth[~expected]).all()
        assert (buffers.barycentric[~expected] == 0).all()


def test_buffer_dtypes_and_shapes():
    screen = np.array([[0.0, 0.0, 1.0], [9.0, 0.0, 1.0], [0.0, 5.0, 1.0]])
    buffers = rasterise(screen, np.array([[0, 1, 2]]), 10, 6)
    assert isinstance(buffers, RasterBuffers)
    assert buffers.triangle.shape == (6, 10) and buffers.triangle.dtype == np.int32
    assert buffers.barycentric.shape == (6, 10, 3)
    assert buffers.barycentric.dtype == np.float64
    assert buffers.depth.shape == (6, 10) and buffers.depth.dtype == np.float64
    assert buffers.mask.dtype == bool and buffers.shape == (6, 10)


def test_shared_edge_through_pixel_centres_covered_once():
    # A square split along its diagonal, which passes through pixel centres (k, k).
    screen = np.array([[2, 2, 1], [12, 2, 1], [12, 12, 1], [2, 12, 1]], dtype=float)
    for triangles in ([[0, 1, 2], [0, 2, 3]], [[0, 2, 1], [0, 3, 2]], [[1, 3, 0], [1, 2, 3]]):
        triangles = np.array(triangles)
        counts = coverage_counts(screen, triangles, 16, 16)
        assert counts.max() == 1
        # The half-open square: the tie rule keeps the top and left sides' centres.
        expected = np.zeros((16, 16), dtype=int)
        expected[2:12, 2:12] = 1
        np.testing.assert_array_equal(counts, expected)
        np.testing.assert_array_equal(rasterise(screen, triangles, 16, 16).mask, counts > 0)


def test_fan_around_vertex_covers_once(rng):
    # A fan of 12 triangles around a vertex at a pixel centre, spokes at integer points.
    centre = np.array([20.0, 20.0])
    angles = np.sort(rng.uniform(0, 2 * np.pi, 12))
    rim = np.round(centre + 15 * np.column_stack([np.cos(angles), np.sin(angles)]))
    points = np.vstack([centre, rim])
    screen = np.column_stack([points, np.ones(len(points))])
    k = np.arange(12)
    triangles = np.column_stack([np.zeros(12, int), 1 + k, 1 + (k + 1) % 12])
    triangles[::3] = triangles[::3, [0, 2, 1]]  # mixed windings must not matter
    counts = coverage_counts(screen, triangles, 41, 41)
    assert counts.max() == 1
    assert counts[20, 20] == 1  # the shared vertex itself
    # Every pixel strictly inside some fan triangle or on a spoke is covered once.
    strictly_inside = np.zeros((41, 41), dtype=bool)
    p = pixel_centres(41, 41)
    for tri in triangles:
        a, b, c = points[tri]
        e = [cross2(q1 - q0, p - q0) * np.sign(cross2(b - a, c - a)) for q0, q1 in
             ((b, c), (c, a), (a, b))]  # fmt: skip
        inside = (e[0] > 0) & (e[1] > 0) & (e[2] > 0)
        on_spoke = (e[0] > 0) & (((e[1] == 0) & (e[2] > 0)) | ((e[2] == 0) & (e[1] > 0)))
        strictly_inside |= inside | on_spoke
    assert (counts[strictly_inside] == 1).all()


quarter_pixels = st.integers(-12, 100).map(lambda k: k * 0.25)  # exact in binary


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(quarter_pixels, quarter_pixels), min_size=4, max_size=4))
def test_shared_edge_property(corners):
    # Two triangles on opposite sides of a shared edge p0-p1, in both windings: the
    # pixels they cover are those of the brute-force rule, each exactly once.
    p = np.array(corners)
    d = p[1] - p[0]
    s2, s3 = cross2(d, p[2] - p[0]), cross2(d, p[3] - p[0])
    if s2 == 0 or s3 == 0 or np.sign(s2) == np.sign(s3):
        return
    screen = np.column_stack([p, np.ones(4)])
    triangles = np.array([[0, 1, 2], [1, 0, 3]])
    counts = coverage_counts(screen, triangles, 24, 20)
    assert counts.max() <= 1
    expected = brute_force_coverage(p[[0, 1, 2]], 24, 20).astype(int)
    expected += brute_force_coverage(p[[1, 0, 3]], 24, 20)
    np.testing.assert_array_equal(counts, expected)


@pytest.mark.parametrize("alternate", [False, True])
def test_regular_grid_partitions_its_rectangle(alternate):
    # Grid vertices at integer points: diagonals run through pixel centres.
    points, triangles = grid_mesh(7, 6, 3.0, 2.0, 4.0, alternate=alternate)
    width, height = 34, 27
    counts = coverage_counts(points, triangles, width, height)
    expected = np.zeros((height, width), dtype=int)
    expected[2:22, 3:27] = 1  # x in [3, 27), y in [2, 22): half-open by the tie rule
    np.testing.assert_array_equal(counts, expected)


def test_jittered_grid_partitions_its_rectangle(rng):
    # Interior vertices jittered by quarter pixels (exact in binary): many centres lie
    # exactly on edges; the boundary stays straight so the union is the rectangle.
    points, triangles = grid_mesh(9, 8, 2.0, 3.0, 3.0, alternate=True)
    x, y = points[:, 0], points[:, 1]
    interior = (x > x.min()) & (x < x.max()) & (y > y.min()) & (y < y.max())
    points[interior, :2] += rng.integers(-4, 5, size=(interior.sum(), 2)) * 0.25
    width, height = 30, 27
    counts = coverage_counts(points, triangles, width, height)
    assert counts.max() == 1
    expected = np.zeros((height, width), dtype=int)
    expected[3:24, 2:26] = 1
    np.testing.assert_array_equal(counts, expected)


def test_random_mesh_has_no_gaps_or_double_coverage(rng):
    # Arbitrary float vertices: a perturbed grid rasterised in one pass, with each
    # triangle's own coverage summed — union and sum must agree.
    points, triangles = grid_mesh(10, 10, 1.3, 0.7, 2.9, alternate=True)
    x, y = points[:, 0], points[:, 1]
    interior = (x > x.min()) & (x < x.max()) & (y > y.min()) & (y < y.max())
    points[interior, :2] += rng.uniform(-1.0, 1.0, size=(interior.sum(), 2))
    counts = coverage_counts(points, triangles, 30, 30)
    assert counts.max() == 1
    p = pixel_centres(30, 30)
    inside = (p[..., 0] > 1.3) & (p[..., 0] < 1.3 + 9 * 2.9) & (p[..., 1] > 0.7)
    inside &= p[..., 1] < 0.7 + 9 * 2.9
    assert (counts[inside] == 1).all()
    np.testing.assert_array_equal(rasterise(points, triangles, 30, 30).mask, counts == 1)


# ----------------------------------------------------------------------------- z-buffer


def test_nearer_triangle_wins_regardless_of_order():
    near = [[2, 2, 1.0], [20, 3, 1.5], [4, 18, 2.0]]
    far = [[0, 0, 5.0], [22, 1, 5.0], [1, 21, 6.0]]
    for order in ((near, far), (far, near)):
        screen = np.array(order[0] + order[1], dtype=float)
        buffers = rasterise(screen, np.array([[0, 1, 2], [3, 4, 5]]), 24, 24)
        near_index = 0 if order[0] is near else 1
        near_only = rasterise(screen, np.array([[0, 1, 2], [3, 4, 5]])[[near_index]], 24, 24)
        assert (buffers.triangle[near_only.mask] == near_index).all()
        assert (buffers.triangle[buffers.mask & ~near_only.mask] == 1 - near_index).all()
        assert (buffers.depth[near_only.mask] < 2.0 + 1e-12).all()


def test_equal_depth_goes_to_lower_index():
    screen = np.array([[0, 0, 3.0], [10, 0, 3.0], [0, 10, 3.0]])
    buffers = rasterise(screen, np.array([[0, 2, 1], [0, 1, 2], [1, 2, 0]]), 12, 12)
    assert buffers.mask.sum() > 40
    assert (buffers.triangle[buffers.mask] == 0).all()


def test_degenerate_nonfinite_and_offscreen_triangles():
    screen = np.array(
        [
            [1, 1, 1],
            [5, 5, 1],
            [9, 9, 1],  # collinear with the first two
            [np.nan, 2, 1],
            [3, np.inf, 1],
            [-1e7, -1e7, 1],
            [1e7, -1e7, 1],
            [0, 1e7, 1],
            [-50, -50, 1],
            [-40, -50, 1],
            [-50, -40, 1],
        ],
        dtype=float,
    )
    assert not rasterise(screen, np.array([[0, 1, 2]]), 12, 12).mask.any()
    assert not rasterise(screen, np.array([[0, 1, 3], [0, 4, 1]]), 12, 12).mask.any()
    assert not rasterise(screen, np.array([[8, 9, 10]]), 12, 12).mask.any()
    # A huge triangle containing the image is clipped to it and covers every pixel.
    huge = rasterise(screen, np.array([[5, 6, 7]]), 12, 12)
    assert huge.mask.all()
    np.testing.assert_allclose(huge.barycentric.sum(axis=-1), 1.0)


def test_empty_and_invalid_input():
    screen = np.zeros((3, 3))
    empty = rasterise(screen, np.zeros((0, 3), dtype=int), 4, 3)
    assert not empty.mask.any() and np.isinf(empty.depth).all()
    with pytest.raises(ValueError, match="screen"):
        rasterise(np.zeros((3, 2)), np.array([[0, 1, 2]]), 4, 4)
    with pytest.raises(ValueError, match="triangles"):
        rasterise(screen, np.array([[0, 1, 3]]), 4, 4)
    with pytest.raises(ValueError, match="triangles"):
        rasterise(screen, np.array([[0.0, 1.0, 2.0]]), 4, 4)
    with pytest.raises(ValueError, match="width"):
        rasterise(screen, np.array([[0, 1, 2]]), 0, 4)


# ----------------------------------------------------------------------------- interpolation


def test_interpolated_linear_function_is_exact(rng):
    points, triangles = grid_mesh(12, 10, -3.5, -2.5, 4.1, alternate=True)
    x, y = points[:, 0], points[:, 1]
    interior = (x > x.min()) & (x < x.max()) & (y > y.min()) & (y < y.max())
    points[interior, :2] += rng.uniform(-1.5, 1.5, size=(interior.sum(), 2))
    coefficients = rng.normal(size=(3, 4))  # four linear functions of (x, y, 1)
    plane = np.array([0.01, -0.02, 5.0])  # depth = plane . (x, y, 1)
    homogeneous = np.column_stack([points[:, :2], np.ones(len(points))])
    points[:, 2] = homogeneous @ plane
    attributes = homogeneous @ coefficients
    buffers = rasterise(points, triangles, 40, 33)
    values = interpolate(buffers, attributes, triangles)
    assert values.shape == (33, 40, 4)
    p = pixel_centres(40, 33)
    ph = np.concatenate([p, np.ones((33, 40, 1))], axis=-1)
    mask = buffers.mask
    assert mask.sum() > 1000
    np.testing.assert_allclose(values[mask], ph[mask] @ coefficients, atol=1e-10)
    np.testing.assert_allclose(buffers.depth[mask], ph[mask] @ plane, atol=1e-10)
    assert np.isnan(values[~mask]).all()
    # Per-corner attributes give the same result.
    per_corner = attributes[triangles]
    np.testing.assert_array_equal(interpolate(buffers, per_corner, triangles), values)


def test_interpolate_validates_attributes():
    screen = np.array([[0, 0, 1.0], [5, 0, 1.0], [0, 5, 1.0]])
    triangles = np.array([[0, 1, 2]])
    buffers = rasterise(screen, triangles, 6, 6)
    with pytest.raises(ValueError, match="per-vertex"):
        interpolate(buffers, np.zeros((2, 1)), triangles)
    with pytest.raises(ValueError, match="per-corner"):
        interpolate(buffers, np.zeros((2, 3, 1)), triangles)
    with pytest.raises(ValueError, match="attributes"):
        interpolate(buffers, np.zeros(3), triangles)
    with pytest.raises(ValueError, match="buffers reference"):
        interpolate(buffers, np.zeros((3, 1)), np.zeros((0, 3), int))


# ----------------------------------------------------------------------------- perspective


def test_perspective_correct_barycentrics_recover_3d_points(rng):
    # A strongly tilted 3D quad (two triangles) in camera space, z > 0 along the view axis.
    f, cx, cy, width, height = 120.0, 31.5, 24.0, 64, 48
    normal = np.array([0.3, -0.5, 0.8])
    normal /= np.linalg.norm(normal)
    origin = np.array([0.05, -0.02, 1.0])
    u = np.cross(normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    corners2d = np.array([[-0.6, -0.6], [0.6, -0.6], [0.6, 0.6], [-0.6, 0.6]])
    vertices = origin + corners2d[:, :1] * u + corners2d[:, 1:] * v
    assert (vertices[:, 2] > 0.3).all() and np.ptp(vertices[:, 2]) > 0.5
    triangles = np.array([[0, 1, 2], [0, 2, 3]])

    def project(q):
        return np.column_stack([cx + f * q[:, 0] / q[:, 2], cy - f * q[:, 1] / q[:, 2]])

    screen = np.column_stack([project(vertices), vertices[:, 2]])
    buffers = rasterise(screen, triangles, width, height, perspective=True)
    mask = buffers.mask
    assert mask.sum() > 500
    recovered = interpolate(buffers, vertices, triangles)[mask]
    p = pixel_centres(width, height)[mask]
    # On the back-projected ray of each pixel centre ...
    np.testing.assert_allclose(project(recovered), p, atol=1e-9)
    # ... and on the 3D plane, with the depth buffer holding its z.
    np.testing.assert_allclose((recovered - origin) @ normal, 0.0, atol=1e-9)
    np.testing.assert_allclose(buffers.depth[mask], recovered[:, 2], atol=1e-9)
    np.testing.assert_allclose(buffers.barycentric[mask].sum(axis=1), 1.0, atol=1e-12)
    # The affine barycentrics are measurably wrong for this tilt (the test can fail).
    affine = rasterise(screen, triangles, width, height)
    np.testing.assert_array_equal(affine.triangle, buffers.triangle)
    wrong = interpolate(affine, vertices, triangles)[mask]
    assert np.abs(project(wrong) - p).max() > 0.5


def test_perspective_skips_triangles_behind_camera():
    screen = np.array([[0, 0, 1.0], [9, 0, -1.0], [0, 9, 1.0]])
    assert not rasterise(screen, np.array([[0, 1, 2]]), 10, 10, perspective=True).mask.any()
    assert rasterise(screen, np.array([[0, 1, 2]]), 10, 10).mask.any()


# ----------------------------------------------------------------------------- culling


def test_backface_culling_of_closed_mesh_seen_from_front():
    points, triangles = icosphere(3)
    normals = triangle_normals(points, triangles)
    centroids = points[triangles].mean(axis=1)
    assert ((normals * centroids).sum(axis=1) > 0).all()  # counter-clockwise outwards
    width, height = 96, 80
    screen = orthographic_front(points, 35.0, width, height)
    plain = rasterise(screen, triangles, width, height)
    culled = rasterise(screen, triangles, width, height, cull_backfaces=True)
    assert plain.mask.sum() > 3000
    np.testing.assert_array_equal(culled.triangle, plain.triangle)
    np.testing.assert_array_equal(culled.depth, plain.depth)
    # Only front faces (normal towards the viewer, +z) are ever visible.
    assert (normals[plain.triangle[plain.mask], 2] > 0).all()
    # Culling removes the back half: with depth reversed (the back hemisphere nearest)
    # an unculled render shows back faces, a culled one still only front faces.
    reversed_depth = screen * [1.0, 1.0, -1.0]
    back = rasterise(reversed_depth, triangles, width, height)
    back_culled = rasterise(reversed_depth, triangles, width, height, cull_backfaces=True)
    assert (normals[back.triangle[back.mask], 2] < 0).all()
    np.testing.assert_array_equal(back_culled.triangle, plain.triangle)
    # Per triangle: a culled render keeps exactly the front-facing ones that cover pixels.
    a, b, c = (screen[triangles[:, k], :2] for k in range(3))
    sign = cross2(b - a, c - a)  # signed area in (x, y-down) pixels
    assert ((sign < 0) == (normals[:, 2] > 0)).all()  # front-facing <=> negative area


def test_backface_culling_with_perspective_camera():
    points, triangles = icosphere(2)
    camera = points + [0.0, 0.0, -4.0]  # viewer at the origin looking down -z
    depth = -camera[:, 2]
    screen = np.column_stack(
        [40 + 60 * camera[:, 0] / depth, 30 - 60 * camera[:, 1] / depth, depth]
    )
    plain = rasterise(screen, triangles, 80, 60, perspective=True)
    culled = rasterise(screen, triangles, 80, 60, perspective=True, cull_backfaces=True)
    assert plain.mask.sum() > 500
    np.testing.assert_array_equal(culled.triangle, plain.triangle)
    # Facing from the camera: the view ray to the triangle meets its outward normal.
    normals = triangle_normals(camera, triangles)
    facing = (normals * camera[triangles].mean(axis=1)).sum(axis=1) < 0
    assert facing[plain.triangle[plain.mask]].all()
    only_back = rasterise(screen, triangles[~facing], 80, 60, cull_backfaces=True)
    assert not only_back.mask.any()


def test_real_face_seen_from_front(ict_model_path):
    # The ICT-FaceKit neutral head (counter-clockwise outwards, open at the neck and
    # mouth): frontal renders are the same with and without culling, show front faces
    # only, and carry a landmark vertex's pixel back to that vertex (the landmark stage).
    with np.load(ict_model_path) as data:
        points = data["neutral"].astype(np.float64)
        triangles = data["triangles"].astype(np.int64)
        landmarks = data["landmarks68"].astype(np.int64)
    width, height = 320, 400
    centre = (points.max(axis=0) + points.min(axis=0)) / 2
    scale = 0.95 * height / np.ptp(points[:, 1])
    screen = orthographic_front(points - centre, scale, width, height)
    plain = rasterise(screen, triangles, width, height)
    culled = rasterise(screen, triangles, width, height, cull_backfaces=True)
    assert plain.mask.mean() > 0.3
    np.testing.assert_array_equal(culled.triangle, plain.triangle)
    normals = triangle_normals(points, triangles)
    assert (normals[plain.triangle[plain.mask], 2] > 0).all()
    xyz = interpolate(plain, points, triangles)
    nose_tip = landmarks[30]  # iBUG point 31 (1-based): the tip of the nose
    i, j = np.round(screen[nose_tip, :2]).astype(int)
    assert np.linalg.norm(xyz[j, i] - points[nose_tip]) < 2.0 / scale  # within 2 pixels

"""Renders: silhouettes of known shapes, views, culling, lighting, albedo sources."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.geometry import TexturedMesh
from morphable.imaging.camera import FRAMING_MARGIN as MARGIN
from morphable.imaging.lighting import BlinnPhongLight as Light
from morphable.viz.render import Framing, framing_for, render_mesh, view_rotation


def _sphere(radius=50.0, n_lat=48, n_lon=96) -> TexturedMesh:
    """A UV sphere with counter-clockwise outward triangles."""
    lat = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    th, ph = np.meshgrid(lat, lon, indexing="ij")
    ring = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1)
    points = np.vstack([[0, 1, 0], ring.reshape(-1, 3), [0, -1, 0]]) * radius
    tris = []
    idx = lambda i, j: 1 + i * n_lon + (j % n_lon)  # noqa: E731
    for j in range(n_lon):
        tris.append([0, idx(0, j + 1), idx(0, j)])
        last = n_lat - 2
        tris.append([len(points) - 1, idx(last, j), idx(last, j + 1)])
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j), idx(i + 1, j + 1)
            tris += [[a, b, d], [a, d, c]]
    mesh = TexturedMesh(points, np.array(tris))
    # make sure the winding is outward (normals agree with the position)
    if np.mean(np.sum(mesh.vertex_normals * mesh.points, axis=1)) < 0:
        mesh = TexturedMesh(points, np.array(tris)[:, ::-1])
    return mesh


def _face_like() -> TexturedMesh:
    """A shallow height field z = f(x, y) with a nose bump, facing +z."""
    x, y = np.meshgrid(np.linspace(-60, 60, 41), np.linspace(-80, 80, 53))
    z = 30 * np.exp(-(x**2 + y**2) / 1500) + 20 * np.exp(-(x**2 + (y + 5) ** 2) / 60)
    points = np.stack([x, y, z], -1).reshape(-1, 3)
    rows, cols = x.shape
    tris = []
    for r in range(rows - 1):
        for c in range(cols - 1):
            a, b, d, e = r * cols + c, r * cols + c + 1, (r + 1) * cols + c, (r + 1) * cols + c + 1
            tris += [[a, b, e], [a, e, d]]  # counter-clockwise seen from +z
    return TexturedMesh(points, tris)


def test_sphere_renders_a_disc_of_the_right_radius():
    sphere = _sphere()
    size = 201
    # framing radius 100 mm -> scale (1 - 2 margin) * size / 200 px per mm
    image = render_mesh(sphere, size=size, framing=Framing((0.0, 0.0, 0.0), 100.0))
    covered = (image != 255).any(axis=2)

    expected_radius = 50.0 * (1 - 2 * MARGIN) * size / 200.0
    yy, xx = np.mgrid[:size, :size] - (size - 1) / 2
    r = np.hypot(xx, yy)
    assert covered[r < expected_radius - 1.5].all()
    assert not covered[r > expected_radius + 1.5].any()
    area_radius = np.sqrt(covered.sum() / np.pi)
    assert area_radius == pytest.approx(expected_radius, rel=0.02)


def test_sphere_silhouette_is_the_same_in_every_view():
    sphere = _sphere()
    frame = framing_for(sphere)
    masks = [
        (render_mesh(sphere, view=v, size=96, framing=frame) != 255).any(axis=2)
        for v in ("front", "three_quarter", "side")
    ]
    assert all(abs(int(m.sum()) - int(masks[0].sum())) < 0.02 * masks[0].sum() for m in masks)


def test_side_view_of_a_face_differs_from_front():
    face = _face_like()
    front = (render_mesh(face, view="front", size=128) != 255).any(axis=2)
    side = (render_mesh(face, view="side", size=128) != 255).any(axis=2)
    cols_front = np.flatnonzero(front.any(axis=0))
    cols_side = np.flatnonzero(side.any(axis=0))
    # frontal: 120 mm wide; side view of a 50 mm deep height field: much narrower
    assert len(cols_side) < 0.6 * len(cols_front)
    # the side view looks at the +x edge: the nose points to image left (r = -z)
    rows = np.flatnonzero(side.any(axis=1))
    middle = side[rows[len(rows) // 2]]
    assert np.flatnonzero(middle)[0] < 64
    three_quarter = (render_mesh(face, view="three_quarter", size=128) != 255).any(axis=2)
    assert len(cols_side) < np.flatnonzero(three_quarter.any(axis=0)).size < len(cols_front)


def test_back_faces_are_culled_and_nearest_surface_wins():
    face = _face_like()
    behind = render_mesh(face, view=(0.0, 0.0, -1.0), size=64)
    assert (behind == 255).all()  # the sheet is seen from behind: nothing drawn
    red = np.tile([255, 0, 0], (face.n_points, 1)).astype(np.uint8)
    near = TexturedMesh(face.points + [0, 0, 200.0], face.triangles, colours=red)
    pair = TexturedMesh(
        np.vstack([face.points, near.points]),
        np.vstack([face.triangles, near.triangles + face.n_points]),
        colours=np.vstack([np.full((face.n_points, 3), 255, np.uint8), red]),
    )
    image = render_mesh(pair, size=64, framing=framing_for(face))
    centre = image[32, 32].astype(int)
    assert centre[0] > 2 * max(centre[1], centre[2])  # the red, nearer sheet is in front


def test_lighting_and_albedo():
    sphere = _sphere()
    lit_from_left = render_mesh(sphere, size=64, light=Light(direction=(-1.0, 0.0, 0.3)))
    grey = lit_from_left.astype(float).mean(axis=2)
    assert grey[32, 12] > grey[32, 52] + 40  # brighter on the lit side
    colours = np.tile([0.0, 0.0, 1.0], (sphere.n_points, 1))
    blue = render_mesh(sphere, size=64, colours=colours)
    assert blue[32, 32, 2] > 100 and blue[32, 32, 0] < 30  # blue plus a weak white highlight
    plain = render_mesh(sphere.with_colours(np.full((sphere.n_points, 3), 200, np.uint8)), size=64)
    untextured = render_mesh(
        sphere.with_colours(np.zeros((sphere.n_points, 3), np.uint8)), size=64, untextured=True
    )
    assert untextured[32, 32].min() > 100 and plain[32, 32].min() > 100
    with pytest.raises(ValueError, match="colours"):
        render_mesh(sphere, colours=np.zeros((3, 3)))


def test_texture_is_sampled_through_uv():
    square = TexturedMesh(
        [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]],
        [[0, 1, 2], [0, 2, 3]],
        uv=[[0, 0], [1, 0], [1, 1], [0, 1]],
        texture=np.concatenate(
            [np.full((4, 8, 3), [0, 255, 0], np.uint8), np.full((4, 8, 3), [255, 0, 0], np.uint8)]
        ),  # top half green, bottom half red
    )
    image = render_mesh(square, size=40, light=Light(ambient=1.0, diffuse=0.0, specular=0.0))
    assert image[8, 20].tolist() == [0, 255, 0] and image[31, 20].tolist() == [255, 0, 0]


def test_view_rotation_is_right_handed_and_validates():
    for view in ("front", "three_quarter", "side"):
        rot = view_rotation(view)
        assert np.allclose(rot @ rot.T, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1)
    with pytest.raises(ValueError, match="view"):
        view_rotation("top")
    with pytest.raises(ValueError, match="non-zero"):
        view_rotation((0.0, 0.0, 0.0))

"""Visibility from the z-buffer and the image renderer."""

import numpy as np

from morphable.geometry import TexturedMesh
from morphable.imaging.camera import OrthographicCamera, PerspectiveCamera, ViewCamera, look_at
from morphable.imaging.lighting import BlinnPhongLight, HeadLight, SHLighting
from morphable.imaging.render import render, visible_vertices


def uv_sphere(n_lat=40, n_lon=80, radius=50.0):
    """A closed sphere, triangles counter-clockwise from outside."""
    theta = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    pts = np.column_stack(
        [
            np.sin(t).ravel() * np.cos(p).ravel(),
            np.cos(t).ravel(),
            np.sin(t).ravel() * np.sin(p).ravel(),
        ]
    )
    pts = np.vstack([[0, 1, 0], pts, [0, -1, 0]]) * radius
    tris = []
    ring = lambda i, j: 1 + i * n_lon + (j % n_lon)  # noqa: E731
    for j in range(n_lon):
        tris.append([0, ring(0, j + 1), ring(0, j)])
        tris.append([len(pts) - 1, ring(n_lat - 2, j), ring(n_lat - 2, j + 1)])
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b, c, d = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            tris.append([a, b, d])
            tris.append([a, d, c])
    tris = np.array(tris)
    # orient outward
    centre = pts[tris].mean(axis=1)
    normal = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    flip = np.sum(normal * centre, axis=1) < 0
    tris[flip] = tris[flip][:, ::-1]
    return pts, tris


def test_front_half_of_a_sphere_is_visible():
    pts, tris = uv_sphere()
    for yaw in (0.0, 0.6):
        cam = OrthographicCamera((0.0, yaw, 0.0), 2.0, (160.0, 120.0))
        vis = visible_vertices(cam.screen(pts), tris, 320, 240)
        towards = cam.view(pts)[:, 2] / 50.0
        assert vis[towards > 0.15].all()
        assert not vis[towards < -0.15].any()


def test_occluded_vertices_are_hidden():
    pts, tris = uv_sphere(20, 40, 30.0)
    behind = pts + [0.0, 0.0, -100.0]  # a second sphere behind the first
    both = np.vstack([pts, behind])
    all_tris = np.vstack([tris, tris + len(pts)])
    cam = OrthographicCamera((0, 0, 0), 2.0, (100.0, 100.0))
    vis = visible_vertices(cam.screen(both), all_tris, 200, 200)
    front_facing_behind = (behind[:, 2] + 100 > 5) & (np.hypot(pts[:, 0], pts[:, 1]) < 27)
    assert not vis[len(pts) :][front_facing_behind].any()
    assert vis[: len(pts)][pts[:, 2] > 5].all()


def test_render_interpolates_vertex_colours():
    pts, tris = uv_sphere()
    cam = OrthographicCamera((0, 0, 0), 2.0, (160.0, 120.0))
    colours = np.clip(pts / 100.0 + 0.5, 0, 1)
    r = render(TexturedMesh(pts, tris), cam, (320, 240), colours=colours)
    assert r.mask[120, 160] and not r.mask[5, 5]
    # centre pixel sees the point nearest (0, 0, 50): colour ~ (0.5, 0.5, 1.0)
    np.testing.assert_allclose(r.image[120, 160], [0.5, 0.5, 1.0], atol=0.02)
    assert abs(r.mask.sum() - np.pi * 100**2) / (np.pi * 100**2) < 0.02


def test_the_pose_cameras_are_their_chains(rng):
    pts = rng.normal(size=(30, 3)) * 50.0
    for cam in (
        OrthographicCamera((0.2, -0.3, 0.1), 1.7, (120.0, 90.0)),
        PerspectiveCamera((0.1, 0.2, -0.1), (5.0, -3.0, -700.0), 900.0, (159.5, 119.5)),
    ):
        chain = cam.as_view_camera()
        assert isinstance(chain, ViewCamera) and chain.perspective == cam.perspective
        np.testing.assert_array_equal(chain.screen(pts), cam.screen(pts))
        np.testing.assert_array_equal(chain.transform().apply(pts), cam.screen(pts))
        np.testing.assert_array_equal(chain.project(pts), cam.project(pts))


def test_pinhole_back_projection_inverts_the_screen(rng):
    from morphable.imaging.camera import Pinhole

    cam = ViewCamera(
        look_at((0.3, 0.2, 1.0)), np.array([1.0, 2.0, -600.0]), Pinhole(800.0, (99.5, 79.5))
    )
    pts = rng.normal(size=(20, 3)) * 40.0
    screen = cam.screen(pts)
    np.testing.assert_allclose(cam.back_project(screen[:, :2], screen[:, 2]), pts, atol=1e-9)


def test_look_at_is_right_handed_and_keeps_the_up_direction():
    for forward in ((0.0, 0.0, 1.0), (1.0, 0.3, 0.2), (0.0, 0.995, 0.1), (0.0, -1.0, 0.0)):
        rot = look_at(forward)
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(rot) > 0
        np.testing.assert_allclose(rot[2], np.asarray(forward) / np.linalg.norm(forward))
    # a face pitched 70 degrees back stays upright (its up is the world's +y projected)
    theta = np.radians(70.0)
    rot = look_at((0.0, np.sin(theta), np.cos(theta)))
    assert rot[1] @ [0.0, 1.0, 0.0] > 0 and rot[0] @ [1.0, 0.0, 0.0] > 0
    # an explicit up wins unless parallel to the view
    np.testing.assert_allclose(look_at((0.0, 0.0, 1.0), up=(1.0, 0.0, 0.0))[1], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(look_at((0.0, 0.0, 1.0), up=(0.0, 0.0, 2.0)), np.eye(3))


def test_render_lightings_shade_a_sphere_brightest_towards_the_light():
    pts, tris = uv_sphere()
    mesh = TexturedMesh(pts, tris)
    cam = OrthographicCamera((0.0, 0.0, 0.0), 1.5, (79.5, 79.5))
    left = np.array([-1.0, 0.0, 0.4])
    for lighting in (
        BlinnPhongLight(direction=tuple(left), specular=0.0),
        SHLighting.ambient(0.2),
        None,
    ):
        r = render(mesh, cam, (160, 160), lighting=lighting, background=(0, 0, 255))
        assert r.mask[80, 80] and (r.image[0, 0] == [0.0, 0.0, 1.0]).all()
        if isinstance(lighting, BlinnPhongLight):
            assert r.image[80, 40, 0] > r.image[80, 120, 0] + 0.2
    head = render(mesh, cam, (160, 160), lighting=HeadLight())
    assert head.image[80, 80, 0] > head.image[80, 8, 0]  # rim darker than the centre

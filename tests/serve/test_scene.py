"""The server's orbit views: the imaging layer's orbit camera, overlays on its projection."""

from __future__ import annotations

import numpy as np

from morphable.geometry import TexturedMesh
from morphable.imaging.camera import look_at, orbit_camera, orbit_direction
from morphable.serve.scene import MAX_PITCH, Camera, group_colour, render_view
from morphable.viz.render import framing_for


def _sphere(n_lat=24, n_lon=48, radius=40.0) -> TexturedMesh:
    theta = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    pts = np.column_stack(
        [
            np.sin(t).ravel() * np.sin(p).ravel(),
            np.cos(t).ravel(),
            np.sin(t).ravel() * np.cos(p).ravel(),
        ]
    )
    pts = np.vstack([[0, 1, 0], pts, [0, -1, 0]]) * radius
    ring = lambda i, j: 1 + i * n_lon + (j % n_lon)  # noqa: E731
    tris = [[0, ring(0, j), ring(0, j + 1)] for j in range(n_lon)]
    tris += [[len(pts) - 1, ring(n_lat - 2, j + 1), ring(n_lat - 2, j)] for j in range(n_lon)]
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b, c, d = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            tris += [[a, c, d], [a, d, b]]
    tris = np.array(tris)
    normal = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    flip = np.sum(normal * pts[tris].mean(axis=1), axis=1) < 0
    tris[flip] = tris[flip][:, ::-1]
    return TexturedMesh(pts, tris)


def test_the_request_camera_is_the_imaging_orbit():
    cam = Camera.from_request({"yaw": 30, "pitch": 200, "size": 96})
    assert cam.pitch == MAX_PITCH
    assert cam.direction == orbit_direction(30.0, MAX_PITCH)
    np.testing.assert_allclose(look_at(cam.direction)[2], cam.direction)


def test_landmarks_in_front_are_drawn_and_those_behind_are_hidden():
    mesh = _sphere()
    front, back = [0.0, 0.0, 40.0], [0.0, 0.0, -40.0]
    size = 96
    frame = framing_for(mesh)
    cam = orbit_camera(0.0, 0.0, frame.centre, frame.radius, (size, size))
    fx, fy = np.rint(cam.project(np.array([front]))[0]).astype(int)
    drawn = render_view(mesh, Camera(size=size), landmarks=np.array([front]))
    assert drawn[fy, fx].tolist() == list(group_colour("points"))
    hidden = render_view(mesh, Camera(size=size), landmarks=np.array([back]))
    assert (hidden == render_view(mesh, Camera(size=size))).all()

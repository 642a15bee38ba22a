"""The texture's camera from texture coordinates, and the rays it gives 2D landmarks."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.dataset import find_scans
from morphable.geometry import TexturedMesh
from morphable.geometry.conventions import pixel_to_uv
from morphable.landmarks.texture_camera import TextureCamera, fit_texture_camera
from morphable.synth import synthesise_dataset

#: a pinhole 500 mm in front of the face, 800 px focal length, 640 x 800 image, y down
PINHOLE = np.array([[800.0, 0, 320, 0], [0, -800, 400, 0], [0, 0, -1, 500]])


def curved_grid(n: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """(n*n, 3) points of a curved sheet, mm, and its (2 (n-1)^2, 3) triangles."""
    x, y = np.meshgrid(np.linspace(-60, 60, n), np.linspace(-80, 80, n))
    points = np.c_[x.ravel(), y.ravel(), 40 * np.cos(x.ravel() / 50) + 5 * np.sin(y.ravel() / 30)]
    quads = np.arange(n * n).reshape(n, n)[:-1, :-1].ravel()
    triangles = np.r_[
        np.c_[quads, quads + 1, quads + n + 1], np.c_[quads, quads + n + 1, quads + n]
    ]
    return points, triangles


def photographed(points, triangles, camera: TextureCamera, size=(640, 800)) -> TexturedMesh:
    uv = pixel_to_uv(camera.project(points), *size)
    return TexturedMesh(points, triangles, uv, texture=np.zeros((size[1], size[0], 3), np.uint8))


def test_a_pinhole_texture_gives_back_its_camera_and_its_rays():
    points, triangles = curved_grid()
    truth = TextureCamera(PINHOLE, 0.0)
    camera = fit_texture_camera(photographed(points, triangles, truth))
    assert camera is not None and camera.residual_px < 1e-6
    probe = np.array([[10.0, -20.0, 35.0], [-70.0, 90.0, -10.0]])  # off the sheet, too
    np.testing.assert_allclose(camera.project(probe), truth.project(probe), atol=1e-6)
    origins, directions = camera.rays(truth.project(probe))
    centre = np.linalg.solve(PINHOLE[:, :3], -PINHOLE[:, 3])  # P [C, 1] = 0
    np.testing.assert_allclose(origins, [centre] * 2, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0)
    # each point lies on its pixel's ray: the nearest point to it there is itself
    np.testing.assert_allclose(
        camera.nearest_on_rays(truth.project(probe), probe), probe, atol=1e-6
    )
    # and a guess off the ray comes back onto it, where the ray passes closest
    guess = probe + np.array([3.0, -2.0, 7.0])
    lifted = camera.nearest_on_rays(truth.project(probe), guess)
    np.testing.assert_allclose(camera.project(lifted), truth.project(probe), atol=1e-6)
    along = np.einsum("nd,nd->n", guess - lifted, directions)
    np.testing.assert_allclose(along, 0.0, atol=1e-9)


def test_an_affine_texture_has_parallel_rays():
    points, triangles = curved_grid()
    frontal = TextureCamera(np.array([[2.0, 0, 0, 320], [0, -2, 0, 400], [0, 0, 0, 1]]), 0.0)
    camera = fit_texture_camera(photographed(points, triangles, frontal))
    assert camera is not None
    origins, directions = camera.rays(np.array([[300.0, 380.0], [100.0, 700.0]]))
    np.testing.assert_allclose(np.abs(directions), [[0, 0, 1]] * 2, atol=1e-9)
    lifted = camera.nearest_on_rays(np.array([[300.0, 380.0]]), np.array([[0.0, 0.0, 25.0]]))
    np.testing.assert_allclose(lifted, [[-10.0, 10.0, 25.0]], atol=1e-6)


def test_a_texture_atlas_of_two_views_has_no_single_camera():
    points, triangles = curved_grid()
    left = TextureCamera(PINHOLE, 0.0)
    turned = PINHOLE.copy()
    turned[:, :3] = PINHOLE[:, :3] @ np.array(  # the same camera turned 40 degrees
        [[np.cos(0.7), 0, np.sin(0.7)], [0, 1, 0], [-np.sin(0.7), 0, np.cos(0.7)]]
    )
    right = TextureCamera(turned, 0.0)
    pixels = left.project(points) * [0.5, 1.0]  # the left half of the image
    other = points[:, 0] > 0
    pixels[other] = right.project(points[other]) * [0.5, 1.0] + [320.0, 0.0]
    mesh = TexturedMesh(
        points, triangles, pixel_to_uv(pixels, 640, 800), texture=np.zeros((800, 640, 3), np.uint8)
    )
    assert fit_texture_camera(mesh) is None


def test_no_texture_no_camera():
    points, triangles = curved_grid()
    assert fit_texture_camera(TexturedMesh(points, triangles)) is None


@pytest.fixture(scope="module")
def hard_scan(tmp_path_factory):
    data = tmp_path_factory.mktemp("camera") / "scans"
    synthesise_dataset(data, subjects=1, emotions=("happy",), seed=3, workers=1, conditions="hard")
    return find_scans(data).scans[0]


def test_the_synthetic_scanners_texture_camera_puts_2d_landmarks_on_rays_through_3d_ones(
    hard_scan,
):
    camera = fit_texture_camera(hard_scan.load())
    assert camera is not None and camera.residual_px < 0.01
    with np.load(hard_scan.path.with_name(hard_scan.path.stem + ".gt.npz")) as truth:
        pixels, points = truth["landmarks_2d"], truth["landmarks_3d"]
    # every true landmark, seen or hidden, scanned or in a hole, is on its pixel's ray
    np.testing.assert_allclose(camera.nearest_on_rays(pixels, points), points, atol=1e-3)

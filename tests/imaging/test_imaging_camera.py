"""Cameras: projections follow the conventions; Jacobians match finite differences."""

import numpy as np
import pytest

from morphable.fitting.fit import initial_pose
from morphable.imaging.camera import (
    OrthographicCamera,
    PerspectiveCamera,
    camera_from_dict,
)

CAMERAS = [
    OrthographicCamera((0.2, -0.4, 0.1), 2.3, (310.0, 250.0)),
    PerspectiveCamera((-0.1, 0.5, -0.2), (12.0, -8.0, -600.0), 900.0, (319.5, 239.5)),
]


@pytest.fixture
def points(rng):
    return rng.normal(size=(25, 3)) * 60.0


@pytest.mark.parametrize("camera", CAMERAS, ids=["ortho", "pinhole"])
def test_pose_jacobian_matches_finite_differences(camera, points):
    analytic = camera.jacobian_params(points)
    h = 1e-6
    for k in range(6):
        step = np.zeros(6)
        step[k] = h
        plus = camera.with_params(camera.params + step).project(points)
        minus = camera.with_params(camera.params - step).project(points)
        np.testing.assert_allclose(
            analytic[:, :, k], (plus - minus) / (2 * h), rtol=1e-5, atol=1e-5
        )


@pytest.mark.parametrize("camera", CAMERAS, ids=["ortho", "pinhole"])
def test_point_jacobian_matches_finite_differences(camera, points):
    analytic = camera.jacobian_points(points)
    h = 1e-5
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        fd = (camera.project(points + step) - camera.project(points - step)) / (2 * h)
        np.testing.assert_allclose(analytic[:, :, k], fd, rtol=1e-6, atol=1e-7)


def test_image_y_is_world_y_flipped():
    for camera in (
        OrthographicCamera((0, 0, 0), 1.0, (100.0, 100.0)),
        PerspectiveCamera((0, 0, 0), (0, 0, -500.0), 500.0, (100.0, 100.0)),
    ):
        up_right = camera.project(np.array([[10.0, 10.0, 0.0]]))[0]
        assert up_right[0] > 100 and up_right[1] < 100
        # nearer points have smaller depth
        depth = camera.screen(np.array([[0.0, 0.0, 10.0], [0.0, 0.0, -10.0]]))[:, 2]
        assert depth[0] < depth[1]


@pytest.mark.parametrize("camera", CAMERAS, ids=["ortho", "pinhole"])
def test_dict_round_trip(camera):
    again = camera_from_dict(camera.to_dict())
    assert type(again) is type(camera)
    np.testing.assert_allclose(again.params, camera.params)


def test_initial_pose_perspective_is_close_for_a_distant_face(points):
    true = PerspectiveCamera((0.1, 0.3, -0.05), (5.0, 3.0, -3000.0), 5000.0, (320.0, 240.0))
    cam = initial_pose(
        points, true.project(points), kind="perspective", focal=5000.0, principal_point=(320, 240)
    )
    np.testing.assert_allclose(cam.params[:3], true.params[:3], atol=0.02)
    assert abs(cam.params[5] - true.params[5]) < 0.05 * 3000


def test_bad_scale_rejected():
    with pytest.raises(ValueError, match="scale"):
        OrthographicCamera((0, 0, 0), -1.0, (0, 0))

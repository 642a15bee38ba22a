"""The cheek contour of 2D landmarks, re-placed where the face turns 75 degrees from front."""

import numpy as np
import pytest

from morphable.correspond.contour import MAX_MOVE_MM, march_contour
from morphable.transforms.similarity import Similarity


def half_cylinder(max_angle_deg: float = 90.0, radius: float = 50.0):
    """A face-like half cylinder facing +z (mm): points and outward unit normals."""
    angle = np.deg2rad(np.linspace(-max_angle_deg, max_angle_deg, 361))
    a, y = np.meshgrid(angle, np.arange(-20.0, 21.0))
    points = np.stack([radius * np.sin(a), y, radius * np.cos(a)], axis=-1).reshape(-1, 3)
    normals = np.stack([np.sin(a), 0 * a, np.cos(a)], axis=-1).reshape(-1, 3)
    return points, normals


def clicks(right, left):
    """17 jaw landmarks: point 2 (the subject's right) and 14 (left) at the given places."""
    points = np.zeros((17, 3))
    points[2], points[14] = right, left
    contour = np.isin(np.arange(17), [2, 14])
    return points, contour


def test_clicks_anywhere_on_the_cheek_go_to_the_same_turning_point():
    points, normals = half_cylinder()
    turn_x = 50 * np.sin(np.deg2rad(75.5))  # the grid's first vertex past 75 degrees
    for right_x, left_x in [(-25.0, 49.0), (-48.0, 30.0)]:
        right = [right_x, 5.0, np.sqrt(50**2 - right_x**2)]
        left = [left_x, -5.0, np.sqrt(50**2 - left_x**2)]
        landmarks, contour = clicks(right, left)
        done = march_contour(points, normals, landmarks, np.ones(17, bool), contour,
                             Similarity.identity())  # fmt: skip
        np.testing.assert_allclose(done.points[[2, 14], 0], [-turn_x, turn_x], atol=0.3)
        np.testing.assert_allclose(done.points[[2, 14], 1], [5.0, -5.0], atol=1.5)
        assert np.flatnonzero(done.moved).tolist() == [2, 14] and not done.dropped.any()
        untouched = ~contour
        np.testing.assert_array_equal(done.points[untouched], landmarks[untouched])


def test_the_turning_point_does_not_depend_on_the_scan_s_pose():
    points, normals = half_cylinder()
    landmarks, contour = clicks([-30.0, 0.0, 40.0], [30.0, 0.0, 40.0])
    plain = march_contour(points, normals, landmarks, np.ones(17, bool), contour,
                          Similarity.identity())  # fmt: skip
    yaw = np.deg2rad(25.0)
    rotation = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    pose = Similarity(rotation, 1.0, np.array([10.0, -4.0, 300.0]))  # the scanner's frame
    to_aligned = pose.inverse()
    turned = march_contour(pose.apply(points), normals @ rotation.T, pose.apply(landmarks),
                           np.ones(17, bool), contour, to_aligned)  # fmt: skip
    np.testing.assert_allclose(to_aligned.apply(turned.points), plain.points, atol=1e-6)


def test_a_cheek_the_scan_does_not_reach_is_missing_and_missing_points_stay_missing():
    points, normals = half_cylinder(max_angle_deg=45.0)  # the scanner saw 45 degrees round
    landmarks, contour = clicks([-30.0, 0.0, 40.0], [30.0, 0.0, 40.0])
    valid = np.ones(17, bool)
    valid[14] = False
    done = march_contour(points, normals, landmarks, valid, contour, Similarity.identity())
    assert done.dropped.tolist() == [j == 2 for j in range(17)]
    assert not done.valid[[2, 14]].any() and done.valid[np.r_[0:2, 3:14, 15:17]].all()
    assert not done.moved.any()


def test_a_turning_point_too_far_from_the_click_is_not_taken():
    points, normals = half_cylinder(radius=120.0)  # the turn is 104 mm out, the click near 0
    landmarks, contour = clicks([-2.0, 0.0, 120.0], [2.0, 0.0, 120.0])
    done = march_contour(points, normals, landmarks, np.ones(17, bool), contour,
                         Similarity.identity())  # fmt: skip
    assert done.dropped[[2, 14]].all() and MAX_MOVE_MM < 100


@pytest.mark.parametrize("contour", [np.zeros(17, bool)])
def test_nothing_to_march_returns_the_landmarks(contour):
    points, normals = half_cylinder()
    landmarks, _ = clicks([-30.0, 0.0, 40.0], [30.0, 0.0, 40.0])
    done = march_contour(points, normals, landmarks, np.ones(17, bool), contour,
                         Similarity.identity())  # fmt: skip
    np.testing.assert_array_equal(done.points, landmarks)
    assert done.valid.all() and not done.moved.any()


def test_a_noisy_normal_inside_the_turn_does_not_stop_the_walk():
    points, normals = half_cylinder()
    angle = np.arcsin(np.clip(points[:, 0] / 50.0, -1, 1))
    # one column of vertices at 55 degrees whose normals a scanner's noise turned sideways
    spike = np.abs(np.rad2deg(angle) - 55.0) < 0.25
    normals = normals.copy()
    normals[spike] = [np.sin(np.deg2rad(85.0)), 0.0, np.cos(np.deg2rad(85.0))]
    landmarks, contour = clicks([-30.0, 0.0, 40.0], [30.0, 0.0, 40.0])
    done = march_contour(points, normals, landmarks, np.ones(17, bool), contour,
                         Similarity.identity())  # fmt: skip
    turn_x = 50 * np.sin(np.deg2rad(75.5))
    np.testing.assert_allclose(done.points[14, 0], turn_x, atol=0.3)  # the spiked side
    np.testing.assert_allclose(done.points[2, 0], -turn_x, atol=0.3)

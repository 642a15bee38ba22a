"""The 112-point scheme: the 68 iBUG points kept, 44 new points on the eye and lip contours."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.geometry.landmarks import Landmarks
from morphable.landmarks.schemes import (
    CONTOURS_112,
    LANDMARK_NAMES_112,
    SCHEME_112_GROUPS,
    catmull_rom_closed,
    landmark_names,
    propose_112,
)

# Each contour as an ellipse (centre, radii) and the (non-uniform) angles of its iBUG
# points, going round in the order of the iBUG indices.
ELLIPSES = {
    "right_eye": ((60.0, 50.0), (14.0, 5.0), [180, 120, 60, 0, -60, -120]),
    "left_eye": ((120.0, 50.0), (14.0, 5.0), [180, 125, 55, 0, -50, -130]),
    "outer_lips": (
        (90.0, 120.0),
        (30.0, 12.0),
        [180, 150, 120, 100, 80, 60, 0, -30, -70, -90, -110, -150],
    ),
    "inner_lips": ((90.0, 120.0), (20.0, 4.0), [180, 135, 90, 45, 0, -45, -90, -135]),
}


def face_68(rng: np.random.Generator) -> tuple[Landmarks, dict[str, np.ndarray]]:
    points = rng.uniform(0, 200, size=(68, 2))
    angles = {}
    for name, (centre, radii, degrees) in ELLIPSES.items():
        theta = np.radians(degrees)
        # Image y down: going "up" the lid is -y; any orientation works for the test.
        points[CONTOURS_112[name][0]] = np.column_stack(
            [centre[0] - radii[0] * np.cos(theta), centre[1] - radii[1] * np.sin(theta)]
        )
        angles[name] = theta
    return Landmarks(points), angles


def ellipse_angle(name: str, xy: np.ndarray) -> np.ndarray:
    (cx, cy), (rx, ry), _ = ELLIPSES[name]
    return np.arctan2(-(xy[:, 1] - cy) / ry, -(xy[:, 0] - cx) / rx)


def ellipse_radius(name: str, xy: np.ndarray) -> np.ndarray:
    (cx, cy), (rx, ry), _ = ELLIPSES[name]
    return np.hypot((xy[:, 0] - cx) / rx, (xy[:, 1] - cy) / ry)


def test_keeps_the_68_and_adds_44(rng):
    lm68, _ = face_68(rng)
    lm112 = propose_112(lm68)
    assert lm112.n_points == 112 and lm112.space == "image"
    assert np.array_equal(lm112.points[:68], lm68.points)
    for name, idx in lm68.groups.items():  # the iBUG groups survive unchanged
        assert np.array_equal(lm112.groups[name], idx)
    extra = np.concatenate([lm112.groups[f"{n}_extra"] for n in CONTOURS_112])
    assert np.array_equal(np.sort(extra), np.arange(68, 112))


def test_new_points_lie_on_the_contour_between_their_neighbours(rng):
    lm112 = propose_112(face_68(rng)[0])
    for name, (ibug, per_segment) in CONTOURS_112.items():
        dense = lm112.groups[f"{name}_dense"]
        assert len(dense) == len(ibug) * (per_segment + 1)
        xy = lm112.points[dense]
        # On (near) the ellipse the iBUG points were sampled from: a smooth closed
        # curve through them is within a few percent of its radius.
        np.testing.assert_allclose(ellipse_radius(name, xy), 1.0, atol=0.06)
        # Going round the dense contour the ellipse angle strictly decreases (the
        # iBUG order): each new point lies between its two iBUG neighbours, in order.
        theta = np.unwrap(ellipse_angle(name, xy))
        steps = np.diff(np.append(theta, theta[0] - 2 * np.pi))
        assert np.all(steps < 0), (name, np.degrees(steps))


def test_arc_length_placement_on_a_circle():
    # Six unevenly spaced points on a circle: the spline bulges to nearly the circle,
    # and the midpoint of each arc is (by arc length) near the middle angle.
    degrees = np.array([0, 40, 100, 180, 230, 300])
    theta = np.radians(degrees)
    circle = np.column_stack([np.cos(theta), np.sin(theta)]) * 10
    mid = catmull_rom_closed(circle, np.array([0.5]))[:, 0]
    middle = theta + np.diff(np.append(theta, 2 * np.pi)) / 2
    got = np.arctan2(mid[:, 1], mid[:, 0]) % (2 * np.pi)
    np.testing.assert_allclose(got, middle, atol=np.radians(3))
    # Much nearer the circle than the chord's midpoint (what linear interpolation gives).
    chord_mid = 10 * np.cos(np.diff(np.append(theta, 2 * np.pi)) / 2)
    assert np.all(np.abs(np.hypot(*mid.T) - 10) < 0.5 * (10 - chord_mid))
    # At fractions 0 and 1 the segment's end points are returned (interpolating).
    ends = catmull_rom_closed(circle, np.array([0.0, 1.0]))
    np.testing.assert_allclose(ends[:, 0], circle, atol=1e-12)
    np.testing.assert_allclose(ends[:, 1], np.roll(circle, -1, axis=0), atol=1e-12)


def test_closed_mouth_is_handled(rng):
    lm68, _ = face_68(rng)
    points = lm68.points.copy()
    # Inner lips closed: the lower inner points coincide with the upper ones.
    points[[67, 66, 65]] = points[[61, 62, 63]]
    lm112 = propose_112(lm68.with_points(points))
    inner = lm112.points[lm112.groups["inner_lips_extra"]]
    assert np.isfinite(inner).all()
    # Upper and lower inner lip are the same curve traversed both ways: the midpoint of
    # 62-63 is that of 65-66 (= 63-62), and all lie between the mouth corners.
    np.testing.assert_allclose(inner[2], inner[5], atol=1e-9)
    np.testing.assert_allclose(inner[1], inner[6], atol=1e-9)
    lo, hi = sorted([points[60, 0], points[64, 0]])
    assert np.all((inner[:, 0] > lo) & (inner[:, 0] < hi))


def test_works_in_3d_and_rejects_other_sizes(rng):
    lm68 = Landmarks(rng.normal(size=(68, 3)), "mesh")
    lm112 = propose_112(lm68)
    assert lm112.points.shape == (112, 3) and lm112.space == "mesh"
    with pytest.raises(ValueError, match="68"):
        propose_112(Landmarks(rng.normal(size=(83, 2))))


def test_names_are_unique_and_match_groups():
    assert len(set(LANDMARK_NAMES_112)) == 112
    assert landmark_names(68) == LANDMARK_NAMES_112[:68]
    for k, i in enumerate(SCHEME_112_GROUPS["outer_lips_extra"][:2]):
        assert LANDMARK_NAMES_112[i] == f"outer_lips_48_49_{k + 1}"
    assert LANDMARK_NAMES_112[SCHEME_112_GROUPS["left_eye_extra"][-1]] == "left_eye_47_42"
    with pytest.raises(ValueError):
        landmark_names(83)

"""Unit and orientation: plausibility, unit from the eye corners, frames, round trips."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.errors import FormatError
from morphable.geometry.mesh import TexturedMesh
from morphable.landmarks.orientation import (
    UNITS,
    ImplausibleScan,
    _unrotate,
    frame_from_extent,
    frame_from_landmarks,
    parse_up,
    plausible_units,
    read_frame,
    write_frame,
)


def head(scale: float = 1.0) -> TexturedMesh:
    """A 160 x 220 x 100 mm box-like surface facing +z, in units of ``1/scale`` mm."""
    xs, ys = np.meshgrid(np.linspace(-80, 80, 9), np.linspace(-110, 110, 11))
    zs = 100.0 * np.exp(-(xs**2 + ys**2) / 8000.0)
    points = np.column_stack([xs.ravel(), ys.ravel(), zs.ravel()]) / scale
    n = 9
    tris = []
    for r in range(10):
        for c in range(8):
            a, b, d, e = r * n + c, r * n + c + 1, (r + 1) * n + c, (r + 1) * n + c + 1
            tris += [[a, b, e], [a, e, d]]
    return TexturedMesh(points, np.array(tris))


def face_landmarks(scale: float = 1.0) -> np.ndarray:
    """68 points with outer eye corners 95 mm apart, eyes 40 mm above the mouth (+y)."""
    pts = np.zeros((68, 3))
    pts[:, 2] = 80.0
    pts[36:48, 1] = 30.0
    pts[48:68, 1] = -10.0
    pts[36, 0], pts[45, 0] = -47.5, 47.5
    return pts / scale


def test_units_plausible_for_a_face():
    assert plausible_units(300.0) == ("mm",)
    assert plausible_units(0.3) == ("m",)
    assert set(plausible_units(14.0)) == {"cm", "in"}
    assert plausible_units(0.001) == ()


@pytest.mark.parametrize("scale", [1e-4, 1e5])
def test_an_implausible_scan_is_refused_with_the_reason(scale):
    with pytest.raises(ImplausibleScan, match="implausible for a face in mm, cm, m or inches"):
        frame_from_extent(head(scale))


def test_a_given_unit_is_checked():
    with pytest.raises(ImplausibleScan, match="given unit m"):
        frame_from_extent(head(), unit="m")
    assert frame_from_extent(head(), unit="mm").unit_source == "given"


@pytest.mark.parametrize("unit", list(UNITS))
def test_the_eye_corners_pick_the_unit(unit):
    scale = UNITS[unit]
    frame = frame_from_landmarks(head(scale), face_landmarks(scale))
    assert frame.unit == unit and frame.unit_source == "landmarks"
    assert frame.eye_span_mm == pytest.approx(95.0)
    np.testing.assert_allclose(frame.up, [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(frame.rotation @ frame.rotation.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(frame.from_mm(frame.to_mm(face_landmarks(scale))),
                               face_landmarks(scale))


def test_the_frame_follows_a_turned_scan():
    turn = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # +y -> +z, +z -> -y
    mesh = head()
    moved = TexturedMesh(mesh.points @ turn.T, mesh.triangles)
    frame = frame_from_landmarks(moved, face_landmarks() @ turn.T)
    assert frame.up_label == "+z"
    np.testing.assert_allclose(frame.forward, [0, -1, 0], atol=0.05)


def test_unrotate_inverts_rot90():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (7, 11))
    ys, xs = np.mgrid[0:7, 0:11]
    for k in range(4):
        turned = np.rot90(image, k)
        h, w = turned.shape
        pix = np.column_stack([rng.integers(0, w, 20), rng.integers(0, h, 20)]).astype(float)
        back = _unrotate(pix, k, image.shape).astype(int)
        np.testing.assert_array_equal(image[back[:, 1], back[:, 0]],
                                      turned[pix[:, 1].astype(int), pix[:, 0].astype(int)])


def test_parse_up():
    np.testing.assert_array_equal(parse_up("-z"), [0, 0, -1])
    np.testing.assert_array_equal(parse_up("y"), [0, 1, 0])
    with pytest.raises(ValueError, match="--up"):
        parse_up("up")


def test_frame_file_round_trip(tmp_path):
    frame = frame_from_landmarks(head(10.0), face_landmarks(10.0))
    path = write_frame(tmp_path / "a.frame.json", frame, source="texture")
    back = read_frame(path)
    assert back.unit == "cm" and back.scale == 10.0
    np.testing.assert_allclose(back.up, frame.up)
    (tmp_path / "bad.frame.json").write_text('{"frame": {"unit": "furlong"}}')
    with pytest.raises(FormatError, match="bad.frame.json"):
        read_frame(tmp_path / "bad.frame.json")

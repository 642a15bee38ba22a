import numpy as np
import pytest

from morphable.flatten import fit_cylindrical_unwrap
from morphable.geometry import Landmarks, TexturedMesh


def face_arc(rng, count=68):
    """Landmarks on a ~120 degree frontal arc of a 95 mm cylinder centred at z = -30."""
    angles = rng.uniform(-1.05, 1.05, count)
    heights = rng.uniform(-70, 50, count)
    return np.stack([95 * np.sin(angles), heights, -30 + 95 * np.cos(angles)], axis=1)


def test_fit_recovers_the_cylinder_and_keeps_the_face_off_the_cut(rng):
    landmarks = face_arc(rng)
    unwrap = fit_cylindrical_unwrap(landmarks)
    np.testing.assert_allclose(unwrap.centre_xz, [0.0, -30.0], atol=1e-9)
    assert unwrap.radius == pytest.approx(95.0)
    flat = unwrap.apply(landmarks)
    np.testing.assert_allclose(flat[:, 2], 95.0)  # all on the cylinder
    assert np.abs(flat[:, 0]).max() < 0.5 * np.pi * 95.0  # well away from the cut at +-pi r
    np.testing.assert_array_equal(flat[:, 1], landmarks[:, 1])


def test_unwrap_a_mesh_with_its_landmarks(rng):
    points = face_arc(rng, 200) + rng.normal(0, 2, (200, 3))
    triangles = np.array([[0, 1, 2], [2, 3, 4]])
    landmarks = Landmarks(points[:10], space="mesh", vertex_indices=np.arange(10))
    mesh = TexturedMesh(points, triangles, landmarks=landmarks)
    unwrap = fit_cylindrical_unwrap(points)
    flat = mesh.transformed(unwrap)
    np.testing.assert_allclose(flat.landmarks.points, unwrap.apply(points[:10]))
    back = flat.transformed(unwrap.inverse())
    np.testing.assert_allclose(back.points, points, atol=1e-12)


def test_rejects_a_face_not_facing_plus_z(rng):
    backwards = face_arc(rng) * [1.0, 1.0, -1.0]
    with pytest.raises(ValueError, match="post-align"):
        fit_cylindrical_unwrap(backwards)
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        fit_cylindrical_unwrap(np.zeros((5, 2)))

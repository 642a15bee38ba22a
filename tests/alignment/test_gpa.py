import numpy as np
import pytest

from morphable.alignment import face_frame_rotation, gpa, post_align, procrustes, rescale
from morphable.geometry import IBUG_68_GROUPS
from morphable.transforms import Similarity


def random_rotation(rng, dim=3):
    q, r = np.linalg.qr(rng.normal(size=(dim, dim)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def synthetic_face(*, mouth_forward=0.0):
    """A 68-point iBUG-like face in the canonical frame (mm, x to the subject's left,
    y up, z out of the face). Eyes and mouth sit at z = 15 (+ ``mouth_forward``)."""
    points = np.zeros((68, 3))
    t = np.linspace(-1, 1, 17)
    points[0:17] = np.stack([70 * np.sin(1.2 * t), 15 - 65 * np.cos(t * 1.3) ** 0.5, -25 * t**2], 1)
    for start, side in ((17, -1), (22, 1)):  # brows: right (x < 0) first
        u = np.linspace(0, 1, 5) if side > 0 else np.linspace(1, 0, 5)
        points[start : start + 5] = np.stack(
            [side * (12 + 38 * u), 38 + 6 * np.sin(np.pi * u), 18 - 8 * u], 1
        )
    points[27:31] = np.stack([np.zeros(4), np.linspace(28, 0, 4), np.linspace(22, 38, 4)], 1)
    points[31:36] = np.stack(
        [np.linspace(-14, 14, 5), np.full(5, -8.0), 26 + 4 * np.cos(np.linspace(-1.5, 1.5, 5))], 1
    )
    angles = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    for start, cx in ((36, -32.0), (42, 32.0)):
        points[start : start + 6] = np.stack(
            [cx + 12 * np.cos(angles), 22 + 4 * np.sin(angles), 15 + 2 * np.cos(angles)], 1
        )
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    points[48:60] = np.stack(
        [25 * np.cos(angles), -35 + 9 * np.sin(angles), 15 + mouth_forward + 3 * np.cos(angles)], 1
    )
    angles = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    points[60:68] = np.stack(
        [16 * np.cos(angles), -35 + 3 * np.sin(angles), 16 + mouth_forward + 2 * np.cos(angles)], 1
    )
    return points


def normalised(shape):
    centred = shape - shape.mean(axis=0)
    return centred / np.linalg.norm(centred)


def random_similarity(rng):
    return Similarity(random_rotation(rng), rng.uniform(0.5, 3.0), rng.normal(0, 200, 3))


def test_recovers_known_similarities(rng):
    base = synthetic_face()
    truths = [random_similarity(rng) for _ in range(12)]
    sigma = 0.05  # mm of landmark noise on a ~100 mm face
    shapes = np.stack([t.apply(base + rng.normal(0, sigma, base.shape)) for t in truths])
    result = gpa(shapes)
    assert result.converged and result.n_iter < 100
    assert result.aligned.shape == shapes.shape and result.mean.shape == base.shape
    # each transform maps its original onto its aligned shape
    for shape, aligned, transform in zip(shapes, result.aligned, result.transforms, strict=True):
        np.testing.assert_allclose(transform.apply(shape), aligned, atol=1e-12)
        assert not transform.is_reflection
    # aligned shapes agree up to the noise (unit size: noise / centroid size)
    size = np.linalg.norm(base - base.mean(0))
    spread = np.abs(result.aligned - result.mean).max()
    assert spread < 6 * sigma / size
    # truth followed by our transform is one common similarity (the shape-space gauge)
    gauges = [truth.compose(ours) for truth, ours in zip(truths, result.transforms, strict=True)]
    for gauge in gauges[1:]:
        assert gauge.allclose(gauges[0], atol=5e-3)
    # and inverting our transforms reaches the truth up to that gauge
    for truth, ours in zip(truths, result.transforms, strict=True):
        assert gauges[0].compose(ours.inverse()).allclose(truth, atol=2.0)  # mm, scale ~200


def test_noise_free_recovery_is_exact(rng):
    base = synthetic_face()
    truths = [random_similarity(rng) for _ in range(5)]
    result = gpa(np.stack([t.apply(base) for t in truths]))
    # the mean is the normalised base shape, rotated into the first shape's frame
    first = Similarity(truths[0].rotation).compose(Similarity(result.transforms[0].rotation))
    np.testing.assert_allclose(result.mean, first.apply(normalised(base)), atol=1e-10)
    np.testing.assert_allclose(
        result.aligned, np.broadcast_to(result.mean, result.aligned.shape), atol=1e-10
    )
    assert result.procrustes_distances.max() < 1e-10
    gauges = [truth.compose(ours) for truth, ours in zip(truths, result.transforms, strict=True)]
    for gauge in gauges[1:]:
        assert gauge.allclose(gauges[0], atol=1e-9)


def test_no_reflections_even_when_they_fit_better(rng):
    base = synthetic_face()
    mirrored = base * [-1.0, 1.0, 1.0] + rng.normal(0, 2, base.shape)  # chirality flipped
    originals = [base @ random_rotation(rng).T for _ in range(5)]
    shapes = np.stack([*originals, mirrored @ random_rotation(rng).T])
    result = gpa(shapes)
    assert all(not t.is_reflection for t in result.transforms)
    proper = procrustes(shapes[5], result.mean)
    improper = procrustes(shapes[5], result.mean, allow_reflection=True)
    assert improper.residual < proper.residual  # a mirror would have fitted better
    assert result.procrustes_distances[5] > 3 * result.procrustes_distances[:5].max()


def test_non_convergence_is_a_field(rng):
    base = synthetic_face()
    shapes = np.stack(
        [base @ random_rotation(rng).T + rng.normal(0, 3, base.shape) for _ in range(6)]
    )
    result = gpa(shapes, max_iter=1, tol=1e-15)
    assert result.converged is False and result.n_iter == 1
    assert result.mean_change > 1e-15
    full = gpa(shapes, tol=1e-12)
    assert full.converged and full.n_iter > 1 and full.mean_change < 1e-12
    # the thesis objective never grows with iterations
    assert full.total_procrustes_distance <= result.total_procrustes_distance + 1e-12


def test_rescale_to_input_size(rng):
    base = synthetic_face()
    shapes = np.stack([s * base @ random_rotation(rng).T for s in (0.9, 1.0, 1.1)])
    unit = gpa(shapes)
    mm = gpa(shapes, rescale_to_input=True)
    sizes = [np.linalg.norm(s - s.mean(0)) for s in shapes]
    assert mm.units == "input" and mm.input_size == pytest.approx(np.mean(sizes))
    assert np.linalg.norm(mm.mean) == pytest.approx(np.mean(sizes))
    np.testing.assert_allclose(mm.aligned, unit.aligned * mm.input_size, atol=1e-9)
    np.testing.assert_allclose(mm.procrustes_distances, unit.procrustes_distances * mm.input_size)
    for shape, aligned, transform in zip(shapes, mm.aligned, mm.transforms, strict=True):
        np.testing.assert_allclose(transform.apply(shape), aligned, atol=1e-9)
    assert rescale(unit, 2.0).mean == pytest.approx(2 * unit.mean)
    with pytest.raises(ValueError, match="positive"):
        rescale(unit, -1.0)


@pytest.mark.parametrize("n_points", [68, 112])
def test_post_alignment_restores_canonical_pose(rng, n_points):
    base = synthetic_face()
    if n_points == 112:  # 112-point scheme: first 68 are iBUG, then extra points
        extra = np.column_stack([rng.uniform(-60, 60, (44, 2)), rng.uniform(-10, 30, 44)])
        base = np.concatenate([base, extra])
    shapes = np.stack(
        [random_similarity(rng).apply(base + rng.normal(0, 0.2, base.shape)) for _ in range(8)]
    )
    result = gpa(shapes, post_align=True, rescale_to_input=True)
    assert result.oriented
    # Eyes and mouth share z in this face, so the rule's frame is the canonical one.
    expected = normalised(base) * result.input_size
    assert np.abs(result.mean - expected).max() < 1.0  # mm, noise-level
    mean = result.mean
    nose_tip, eyes, mouth = mean[30], mean[36:48].mean(0), mean[48:60].mean(0)
    assert eyes[1] > mouth[1] + 40  # y up
    assert mean[IBUG_68_GROUPS["left_eye"]][:, 0].mean() > 20  # subject's left at +x
    assert nose_tip[2] > mean[:68, 2].mean() + 15  # faces +z
    for shape, aligned, transform in zip(shapes, result.aligned, result.transforms, strict=True):
        np.testing.assert_allclose(transform.apply(shape), aligned, atol=1e-9)


def test_post_align_rule_on_realistic_face_and_pca_fallback(rng):
    realistic = synthetic_face(mouth_forward=10.0)  # mouth ahead of the eyes
    rotation = face_frame_rotation(realistic)
    angle = np.degrees(np.arccos((np.trace(rotation) - 1) / 2))
    assert 0 < angle < 12  # only a small pitch from the eye-mouth tilt
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    # PCA fallback: a shallow dish facing +z, tilted by 20 degrees about x.
    xy = np.stack(np.meshgrid(np.linspace(-50, 50, 11), np.linspace(-60, 60, 13)), -1)
    xy = xy.reshape(-1, 2)
    dish = np.column_stack([xy, -0.004 * (xy**2).sum(1)])
    tilt = np.radians(20)
    rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    recovered = face_frame_rotation(dish @ rx.T) @ rx
    np.testing.assert_allclose(recovered, np.eye(3), atol=0.02)
    # A dish facing -z is turned round only when told where the nose is.
    flipped = dish * [-1, 1, -1]
    nose = int(np.argmin(flipped[:, 2]))  # the most protruding point, now at -z
    q = face_frame_rotation(flipped, nose_index=nose)
    assert (flipped @ q.T)[nose, 2] > (flipped @ q.T)[:, 2].mean()
    with pytest.raises(ValueError, match="3D"):
        post_align(gpa(rng.normal(size=(3, 10, 2))))
    with pytest.raises(ValueError, match="scheme"):
        face_frame_rotation(dish, scheme="nope")


def test_bad_input():
    with pytest.raises(ValueError, match="shape"):
        gpa(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="coincident"):
        gpa(np.stack([np.eye(3), np.zeros((3, 3))]))
    with pytest.raises(ValueError, match="NaN"):
        gpa(np.full((2, 4, 3), np.nan))
    with pytest.raises(ValueError, match="tol"):
        gpa(np.random.default_rng(0).normal(size=(2, 4, 3)), tol=0)

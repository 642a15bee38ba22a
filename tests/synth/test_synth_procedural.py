"""The procedural head prior: topology, landmarks, identity and expression behaviour."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.geometry.landmarks import IBUG_68_GROUPS
from morphable.geometry.ops import triangle_areas, vertex_normals
from morphable.synth import EMOTIONS, FacePrior, procedural_prior


@pytest.fixture(scope="module")
def prior():
    return procedural_prior()


def test_topology_size_and_outward_orientation(prior):
    topo = prior.topology
    assert 20_000 <= topo.n_points <= 40_000
    assert isinstance(prior, FacePrior)
    assert (triangle_areas(topo.points, topo.triangles) > 1e-3).all()
    normals = vertex_normals(topo.points, topo.triangles)
    # outwards: away from the head's vertical axis almost everywhere on the face
    radial = topo.points.copy()
    radial[:, 1] = 0.0
    face = topo.face_mask
    outward = np.einsum("nd,nd->n", normals[face], radial[face]) > 0
    assert outward.mean() > 0.97
    # open at the neck only: boundary edges form one loop at the bottom
    edges = np.sort(topo.triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = unique[counts == 1]
    assert len(boundary) > 0 and (counts <= 2).all()
    assert topo.points[boundary.ravel(), 1].max() < -150.0


def test_landmarks_are_anatomically_ordered(prior):
    lm = prior.topology.points[prior.topology.landmarks]
    assert len(np.unique(prior.topology.landmarks)) == 68
    assert prior.topology.face_mask[prior.topology.landmarks[17:]].all()
    # subject's right (iBUG "right") is -x
    assert lm[36, 0] < lm[39, 0] < 0 < lm[42, 0] < lm[45, 0]
    assert lm[48, 0] < 0 < lm[54, 0]
    jaw = lm[IBUG_68_GROUPS["jaw"]]
    assert np.all(np.diff(jaw[:, 0]) > 0)
    assert np.argmin(lm[:, 1]) == 8  # chin lowest
    assert np.argmax(lm[:, 2]) == 30  # nose tip most forward
    assert lm[19, 1] > lm[37, 1] > lm[41, 1] > lm[30, 1] > lm[51, 1] > lm[57, 1]
    # inner lips: upper above lower, distinct vertices
    assert (lm[[61, 62, 63], 1] > lm[[67, 66, 65], 1]).all()


def test_same_seed_same_subject(prior):
    a = np.random.default_rng(7)
    b = np.random.default_rng(7)
    ia, ib = prior.sample_identity(a), prior.sample_identity(b)
    np.testing.assert_array_equal(ia, ib)
    ea, eb = prior.expression("happy", a), prior.expression("happy", b)
    np.testing.assert_array_equal(ea, eb)
    np.testing.assert_array_equal(prior.shape(ia, ea), prior.shape(ib, eb))
    lm = prior.topology.points[prior.topology.landmarks]
    np.testing.assert_array_equal(prior.albedo(a).colour(lm), prior.albedo(b).colour(lm))


def test_subjects_differ_in_shape_and_albedo(prior):
    rng = np.random.default_rng(1)
    zero = np.zeros(len(prior.expression_names))
    shapes = [prior.shape(prior.sample_identity(rng), zero) for _ in range(3)]
    albedos = [prior.albedo(rng).vertex_colours(prior.topology.points) for _ in range(3)]
    face = prior.topology.face_mask
    for i in range(3):
        for j in range(i + 1, 3):
            d = np.linalg.norm(shapes[i][face] - shapes[j][face], axis=1)
            assert d.max() > 3.0 and np.median(d) > 0.5
            diff = np.abs(albedos[i][face].astype(int) - albedos[j][face].astype(int))
            assert diff.mean() > 5
    # but shapes stay plausible: within a few cm of the mean
    for s in shapes:
        assert np.abs(s - prior.topology.points).max() < 40.0


def test_happy_and_sad_move_mouth_corners_and_brows(prior):
    rng = np.random.default_rng(3)
    identity = prior.sample_identity(rng)
    lm = prior.topology.landmarks
    neutral = prior.shape(identity, prior.expression("neutral", rng))[lm]
    for _ in range(6):
        happy = prior.shape(identity, prior.expression("happy", rng))[lm]
        sad = prior.shape(identity, prior.expression("sad", rng))[lm]
        for corner, outward in ((48, -1), (54, 1)):
            assert happy[corner, 1] - neutral[corner, 1] > 1.0  # up
            assert happy[corner, 2] - neutral[corner, 2] < -1.0  # back
            assert outward * (happy[corner, 0] - neutral[corner, 0]) > 0.5  # stretched
            assert sad[corner, 1] - neutral[corner, 1] < -1.5  # down
        for inner_brow in (21, 22):
            assert sad[inner_brow, 1] - neutral[inner_brow, 1] > 1.5
        assert sad[57, 1] - neutral[57, 1] > 0.5  # lower lip pushed up


def test_every_emotion_and_bad_emotion(prior):
    rng = np.random.default_rng(0)
    identity = prior.sample_identity(rng)
    assert set(prior.emotions) == set(EMOTIONS)
    for emotion in EMOTIONS:
        shape = prior.shape(identity, prior.expression(emotion, rng))
        assert np.isfinite(shape).all()
    with pytest.raises(ValueError, match="disgust"):
        prior.expression("disgust", rng)
    with pytest.raises(ValueError, match="identity"):
        prior.shape(identity[:-1], prior.expression("neutral", rng))


def test_albedo_regions(prior):
    rng = np.random.default_rng(5)
    albedo = prior.albedo(rng)
    topo = prior.topology
    lm = topo.points[topo.landmarks]
    eye_centre = lm[36:42].mean(axis=0)
    pupil = albedo.colour(eye_centre[None] + [0.0, 0.0, 0.0])[0]
    cheek = albedo.colour((lm[2] * 0.5 + lm[30] * 0.5)[None])[0]
    lip = albedo.colour(((lm[51] + lm[62]) / 2)[None])[0]
    # the brow points mark the brow's upper edge: hair below them, skin above
    brow = albedo.colour((lm[19] + [0.0, -2.0, 0.0])[None])[0]
    above = albedo.colour((lm[19] + [0.0, 3.0, 0.0])[None])[0]
    assert pupil.sum() < 0.3 < cheek.sum()
    assert lip[0] / lip[1] > cheek[0] / cheek[1]  # redder lips
    assert brow.sum() < cheek.sum()
    assert brow.sum() < 0.8 * above.sum()


def test_no_triangle_folds_over(prior):
    # every deformation is smooth enough that no triangle turns over, even for subjects
    # well outside the usual spread
    from morphable.geometry.ops import triangle_normals

    rng = np.random.default_rng(8)
    triangles = prior.topology.triangles
    reference = triangle_normals(prior.topology.points, triangles)
    for _ in range(8):
        identity = 1.5 * prior.sample_identity(rng)
        for emotion in EMOTIONS:
            shape = prior.shape(identity, prior.expression(emotion, rng))
            dots = np.einsum("md,md->m", triangle_normals(shape, triangles), reference)
            assert dots.min() > 0.0, emotion

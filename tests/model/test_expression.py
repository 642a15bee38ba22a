"""Tests for morphable.model.expression and the expression part of MorphableModel."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.model import build_model
from morphable.model.expression import (
    build_expression_model,
    can_build_expression,
    project_subject,
    split_by_neutral,
    training_coefficients,
)
from morphable.model.model import FaceCoefficients, MorphableModel

N_POINTS = 60
EMOTIONS = ("neutral", "happy", "sad")


def synthetic(rng, n_subjects=10, *, noise=0.0):
    """Linear faces: mean + identity (4 modes) + one true mode per emotion (+ noise)."""
    mean = rng.normal(size=(N_POINTS, 3)) * 40 + [0, 0, 100]
    identity_modes = rng.normal(size=(4, N_POINTS, 3)) * [[[3.0]], [[2.0]], [[1.5]], [[1.0]]]
    expression_modes = {e: rng.normal(size=(N_POINTS, 3)) for e in ("happy", "sad")}
    shapes, subjects, emotions, levels = [], [], [], []
    for s in range(n_subjects):
        face = mean + np.tensordot(rng.normal(size=4), identity_modes, axes=1)
        for emotion in EMOTIONS:
            level = 0.0 if emotion == "neutral" else rng.uniform(1.0, 3.0)
            shape = face + (level * expression_modes[emotion] if level else 0.0)
            shapes.append(shape + rng.normal(size=shape.shape) * noise)
            subjects.append(f"S{s:02d}")
            emotions.append(emotion)
            levels.append(level)
    return np.array(shapes), subjects, emotions, expression_modes, identity_modes


@pytest.fixture
def data(rng):
    return synthetic(rng)


def _build(data, **kw):
    shapes, subjects, emotions, _, _ = data
    colours = np.clip(0.5 + 0.01 * shapes / 40, 0, 1)
    ids = [f"{s}_{e}" for s, e in zip(subjects, emotions, strict=True)]
    return build_expression_model(
        shapes, colours, [[0, 1, 2]], subjects, emotions, sample_ids=ids, **kw
    )


def test_split_and_guard():
    split = split_by_neutral(["a", "a", "b"], ["neutral", "happy", "sad"])
    assert split.neutral.tolist() == [0] and split.expression.tolist() == [1]
    assert split.estimated.tolist() == [2] and split.subjects_without_neutral == ("b",)
    assert not can_build_expression(["a", "a", "b"], ["neutral", "happy", "sad"])
    assert can_build_expression(["a", "a", "b", "b"], ["neutral", "happy"] * 2)
    with pytest.raises(ValueError, match="expression model needs"):
        build_expression_model(
            np.zeros((3, 5, 3)), None, [[0, 1, 2]], ["a", "a", "b"], ["neutral", "happy", "sad"]
        )


def test_identity_from_neutrals_expression_from_offsets(data):
    shapes, subjects, emotions, modes, _ = data
    built = _build(data, tangent=False)
    model = built.model
    assert model.has_expression and model.colour is not None
    neutral = shapes[0::3]
    np.testing.assert_allclose(model.shape.mean, neutral.mean(axis=0).ravel(), atol=1e-9)
    assert model.shape.n_components == 4  # 10 neutrals of a 4-mode population
    # the offsets span exactly the two true expression modes
    assert model.expression.n_components == 2
    true = np.stack([modes["happy"].ravel(), modes["sad"].ravel()], axis=1)
    q, _ = np.linalg.qr(true)
    cosines = np.linalg.svd(q.T @ model.expression.basis, compute_uv=False)
    np.testing.assert_allclose(cosines, 1.0, atol=1e-9)
    # one blendshape per emotion: the mean offset from the subject's neutral
    assert model.blendshape_names == ("happy", "sad")
    happy = [i for i, e in enumerate(emotions) if e == "happy"]
    expected = np.mean([shapes[i] - shapes[i - 1] for i in happy], axis=0)
    np.testing.assert_allclose(model.blendshapes[0], expected, atol=1e-9)
    assert model.n_samples == len(shapes) and len(model.sample_ids) == len(shapes)
    assert not built.estimated_neutrals


def test_joint_projection_recovers_identity_and_expression(data):
    shapes, subjects, emotions, _, _ = data
    model = _build(data, tangent=False).model
    fit = model.project_joint(shapes[1])
    # the training face is reproduced, and its neutral is the subject's neutral scan
    assert fit.residual_mm < 1e-8
    np.testing.assert_allclose(fit.neutral, shapes[0], atol=1e-8)
    face = model.instance(fit.coefficients.identity, expression=fit.coefficients.expression)
    np.testing.assert_allclose(face.points, shapes[1], atol=1e-8)
    # a batch gives the same numbers
    batch = model.project_joint(shapes[:3])
    np.testing.assert_allclose(batch.coefficients.identity[1], fit.coefficients.identity)
    assert batch.residual_mm.shape == (3,)
    # regularisation shrinks the coefficients
    shrunk = model.project_joint(shapes[1], regularisation=100.0)
    assert np.linalg.norm(shrunk.coefficients.expression) < np.linalg.norm(
        fit.coefficients.expression
    )


def test_training_coefficients_keep_identity_across_expressions(data):
    shapes, subjects, emotions, _, _ = data
    model = _build(data, tangent=False).model
    ids = [str(i) for i in range(len(shapes))]
    table = training_coefficients(model, shapes, ids, subjects, emotions)
    assert table.identity.shape == (30, 4) and table.expression.shape == (30, 2)
    per_subject = table.identity.reshape(10, 3, 4)
    within = per_subject.var(axis=1).mean()
    between = per_subject.mean(axis=1).var(axis=0).mean()
    assert within / between < 1e-12
    assert np.abs(table.expression[0::3]).max() > 0  # neutral is not the mean expression
    np.testing.assert_allclose(table.residual_mm, 0, atol=1e-8)


def test_subject_without_neutral_is_estimated(rng):
    shapes, subjects, emotions, modes, _ = synthetic(rng, n_subjects=12)
    dropped = (subjects.index("S11"),)  # S11's neutral scan
    keep = [i for i in range(len(shapes)) if i not in dropped]
    shapes = shapes[keep]
    subjects = [subjects[i] for i in keep]
    emotions = [emotions[i] for i in keep]
    true_neutral = synthetic(np.random.default_rng(12345), n_subjects=12)[0][33]
    built = build_expression_model(shapes, None, [[0, 1, 2]], subjects, emotions, tangent=False)
    assert built.split.subjects_without_neutral == ("S11",)
    # the estimated neutral is the true one: identity and expression subspaces are apart
    np.testing.assert_allclose(built.estimated_neutrals["S11"], true_neutral, atol=1e-6)
    assert built.model.n_samples == len(shapes)
    fit = project_subject(built.model, shapes[-2:])
    np.testing.assert_allclose(fit.neutral, true_neutral, atol=1e-6)
    assert fit.expression.shape == (2, built.model.expression.n_components)
    table = training_coefficients(
        built.model, shapes, [str(i) for i in range(len(shapes))], subjects, emotions
    )
    np.testing.assert_allclose(table.identity[-1], table.identity[-2])  # one shared identity


def test_tangent_identity_model_projects_training_faces(data):
    shapes, _, _, _, _ = data
    model = _build(data, tangent=True).model
    assert model.shape.tangent_normal is not None
    fit = model.project_joint(shapes[4])
    assert fit.residual_mm < 1e-3  # mm: tangent scale and offsets nearly commute here


def test_sampling_instance_and_mahalanobis(data, rng):
    model = _build(data, tangent=False).model
    c = model.sample_face_coefficients(np.random.default_rng(3))
    assert c.identity.shape == (4,) and c.expression.shape == (2,) and c.colour is not None
    plain = model.sample_coefficients(np.random.default_rng(3))
    np.testing.assert_array_equal(plain.alpha, c.identity)
    face = model.sample_face(np.random.default_rng(3))
    expected = model.instance(c.identity, c.colour, expression=c.expression)
    np.testing.assert_allclose(face.points, expected.points)
    neutral = model.instance(c.identity)
    offset = face.points - neutral.points
    np.testing.assert_allclose(offset.ravel(), model.expression.vector(c.expression))
    parts = model.mahalanobis_parts(FaceCoefficients(np.zeros(4), np.array([3.0, 4.0]), None))
    assert set(parts) == {"identity", "expression"}
    assert float(parts["identity"][0]) == 0.0 and float(parts["expression"][0]) == 5.0
    happy = model.instance(blendshape_weights={"happy": 1.0})
    np.testing.assert_allclose(happy.points - model.mean_mesh().points, model.blendshapes[0])
    with pytest.raises(ValueError, match="unknown blendshape 'angry'"):
        model.instance(blendshape_weights={"angry": 1.0})


def test_models_without_expression_refuse_expression_calls(data):
    shapes, _, _, _, _ = data
    plain = build_model(shapes, None, [[0, 1, 2]], tangent=False)
    assert not plain.has_expression
    with pytest.raises(ValueError, match="no expression"):
        plain.instance(expression=[1.0])
    with pytest.raises(ValueError, match="expression part"):
        plain.project_joint(shapes[0])
    c = plain.sample_face_coefficients(np.random.default_rng(0))
    assert c.expression is None
    with pytest.raises(ValueError, match="blendshapes need"):
        MorphableModel(plain.shape, None, plain.triangles, blendshapes=np.zeros((1, N_POINTS, 3)),
                       blendshape_names=("x",))


def test_joint_shape_is_the_same_gaussian(data):
    shapes, _, _, _, _ = data
    model = _build(data, tangent=False).model
    joint = model.joint_shape()
    assert joint.n_components == model.shape.n_components + model.expression.n_components
    a_s = model.shape.basis * model.shape.stddevs
    a_e = model.expression.basis * model.expression.stddevs
    covariance = a_s @ a_s.T + a_e @ a_e.T
    np.testing.assert_allclose(
        (joint.basis * joint.variances) @ joint.basis.T, covariance, atol=1e-8
    )
    np.testing.assert_allclose(joint.mean, model.shape.mean + model.expression.mean)
    # a face of the joint model splits back into identity and expression exactly
    face = joint.vector(np.linspace(-1, 1, joint.n_components)).reshape(-1, 3)
    fit = model.project_joint(face)
    assert fit.residual_mm < 1e-8
    recombined = model.instance(fit.coefficients.identity, expression=fit.coefficients.expression)
    np.testing.assert_allclose(recombined.points, face, atol=1e-8)


# -- offsets aligned onto the subject's neutral ------------------------------------------
def _rotation(rng, degrees):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.radians(degrees)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def moved_scans(rng, n_subjects=8):
    """Faces whose expression moves only the first fifth of the vertices (the "mouth"),
    each expressive scan also turned, shifted and scaled as a whole, as a frame fixed by
    aligning every whole scan leaves it; returns the scans, the true offsets and labels."""
    mean = rng.normal(size=(N_POINTS, 3)) * 40 + [0, 0, 100]
    identity_modes = rng.normal(size=(3, N_POINTS, 3)) * [[[3.0]], [[2.0]], [[1.0]]]
    mouth = N_POINTS // 5
    modes = {}
    for e in ("happy", "sad"):
        modes[e] = np.zeros((N_POINTS, 3))
        modes[e][:mouth] = rng.normal(size=(mouth, 3)) * 3.0
    shapes, offsets, subjects, emotions = [], [], [], []
    for s in range(n_subjects):
        face = mean + np.tensordot(rng.normal(size=3), identity_modes, axes=1)
        for emotion in EMOTIONS:
            offset = (
                np.zeros((N_POINTS, 3))
                if emotion == "neutral"
                else (rng.uniform(1.0, 2.0) * modes[emotion])
            )
            scan = face + offset
            if emotion != "neutral":
                centre = scan.mean(axis=0)
                scan = (
                    rng.uniform(0.97, 1.06) * (scan - centre) @ _rotation(rng, rng.uniform(1, 3)).T
                    + centre
                    + rng.uniform(-5, 5, size=3)
                )
            shapes.append(scan)
            offsets.append(offset)
            subjects.append(f"S{s:02d}")
            emotions.append(emotion)
    return np.array(shapes), np.array(offsets), subjects, emotions, modes


def test_align_to_neutral_removes_the_scan_motion(rng):
    from morphable.alignment.procrustes import procrustes
    from morphable.model.expression import align_to_neutral

    shapes, offsets, _, _, _ = moved_scans(rng, 2)
    neutral, scan, true = shapes[0], shapes[1], offsets[1]
    got = align_to_neutral(scan, neutral).apply(scan) - neutral
    np.testing.assert_allclose(got, true, atol=1e-8)
    # a plain Procrustes on all vertices spreads the mouth's motion over the whole face
    plain = procrustes(scan, neutral).transform.apply(scan) - neutral
    assert np.abs(plain[N_POINTS // 5 :]).max() > 0.1
    # rigid: no scale is estimated, so a scaled scan keeps its size difference
    rigid = align_to_neutral(scan, neutral, scaling=False)
    assert rigid.scale == 1.0
    with pytest.raises(ValueError, match="keep"):
        align_to_neutral(scan, neutral, keep=0.0)


def test_aligned_expression_offsets_are_free_of_the_scan_motion(rng, tmp_path):
    from morphable.model.h5 import read_model_h5, write_model_h5

    shapes, offsets, subjects, emotions, modes = moved_scans(rng)
    tri = [[0, 1, 2]]
    plain = build_expression_model(shapes, None, tri, subjects, emotions, tangent=False)
    built = build_expression_model(
        shapes, None, tri, subjects, emotions, tangent=False, align="similarity"
    )
    model = built.model
    assert plain.model.expression_alignment == "none" and not plain.alignments
    assert model.expression_alignment == "similarity"
    # the offsets are the expression alone: two modes, exactly the true ones
    assert model.expression.n_components == 2
    true = np.stack([modes["happy"].ravel(), modes["sad"].ravel()], axis=1)
    q, _ = np.linalg.qr(true)
    cosines = np.linalg.svd(q.T @ model.expression.basis, compute_uv=False)
    np.testing.assert_allclose(cosines, 1.0, atol=1e-8)
    happy = np.array([e == "happy" for e in emotions])
    np.testing.assert_allclose(model.blendshapes[0], offsets[happy].mean(axis=0), atol=1e-8)
    # without the alignment the motion takes components of its own
    assert plain.model.expression.n_components > 2
    # a scan is fitted with its pose: reproduced in its own frame, its identity the
    # subject's neutral and its expression the true offset in the neutral's frame
    fit = model.project_joint(shapes[1])
    assert fit.residual_mm < 1e-4
    np.testing.assert_allclose(
        fit.neutral, built.alignments[1].inverse().apply(shapes[0]), atol=1e-4
    )
    face = model.instance(fit.coefficients.identity, expression=fit.coefficients.expression)
    np.testing.assert_allclose(face.points, shapes[0] + offsets[1], atol=1e-4)
    # the choice travels with the model file
    write_model_h5(tmp_path / "m.h5", model)
    assert read_model_h5(tmp_path / "m.h5").expression_alignment == "similarity"
    with pytest.raises(ValueError, match="align must be"):
        build_expression_model(shapes, None, tri, subjects, emotions, align="affine")

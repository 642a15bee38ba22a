"""Fitting a model with an expression part: identity and expression are fitted together."""

import json

import numpy as np
import pytest

from morphable.fitting.fit import FitConfig, fit_image, write_fit
from morphable.fitting.photos import face_part
from morphable.imaging.camera import OrthographicCamera
from morphable.model.expression import build_expression_model
from morphable.synth.procedural import procedural_prior


@pytest.fixture(scope="module")
def model():
    prior = procedural_prior(n_lon=100, n_rows=70)
    topo = prior.topology
    kept, tri, landmark_indices = face_part(topo)
    rng = np.random.default_rng(5)
    shapes, colours, subjects, emotions = [], [], [], []
    for s in range(8):
        identity = prior.sample_identity(rng)
        albedo = prior.albedo(rng).vertex_colours(topo.points[kept]) / 255.0
        for emotion in ("neutral", "happy", "sad"):
            shapes.append(prior.shape(identity, prior.expression(emotion, rng))[kept])
            colours.append(albedo)
            subjects.append(f"S{s}")
            emotions.append(emotion)
    return build_expression_model(
        np.array(shapes), np.array(colours), tri, subjects, emotions, tangent=False,
        landmark_indices=landmark_indices,
    ).model


def test_landmark_fit_estimates_identity_and_expression(model, tmp_path):
    gamma = np.zeros(model.expression.n_components)
    gamma[0] = 2.5
    alpha = np.zeros(model.shape.n_components)
    alpha[:2] = (1.0, -0.5)
    face = model.instance(alpha, expression=gamma).points
    camera = OrthographicCamera((0.05, -0.2, 0.0), 1.3, (160.0, 120.0))
    targets = camera.project(face[model.landmark_indices])
    image = np.zeros((240, 320, 3), np.uint8)
    config = FitConfig(contour_weight=1.0)
    result = fit_image(model, image, landmarks=targets, stages=(1, 2), config=config)
    assert result.extra["expression"].shape == (model.expression.n_components,)
    assert result.extra["identity"].shape == (model.shape.n_components,)
    # the smile is found, and the fitted face is the identity part plus the expression part
    assert result.extra["expression"][0] > 1.0
    recombined = model.instance(result.extra["identity"], expression=result.extra["expression"])
    np.testing.assert_allclose(recombined.points, result.mesh_model.points, atol=1e-6)
    # fitting identity alone cannot explain the expressive landmarks as well
    identity_only = fit_image(
        model.__class__(model.shape, model.colour, model.triangles, model.landmark_indices),
        image,
        landmarks=targets,
        stages=(1, 2),
        config=config,
    )
    assert result.landmark_error_px < 0.7 * identity_only.landmark_error_px
    files = write_fit(result, tmp_path)
    saved = json.loads(files["json"].read_text())
    assert len(saved["expression"]) == model.expression.n_components


def test_expressive_photos_are_scored_in_3d_and_identity_only(model, tmp_path):
    from morphable.fitting.evaluate import evaluate_fits
    from morphable.fitting.photos import read_truth, synthesise_photos

    paths = synthesise_photos(model, tmp_path, n=1, seed=2, size=(320, 240))
    truth = read_truth(paths[0])
    assert truth.expression.shape == (model.expression.n_components,)
    true_face = model.instance(truth.alpha, expression=truth.expression).points
    # the true landmarks are the expressive face's
    assert np.abs(true_face - model.instance(truth.alpha).points).max() > 0.5
    evaluation = evaluate_fits(tmp_path, model, stages=(1, 2))
    (score,) = evaluation.scores
    assert np.isfinite(score.error_full_mm) and np.isfinite(score.error_identity_mm)
    assert score.error_full_mm < score.error_mean_mm
    assert evaluation.summary()["identity_only_mm"] == score.error_identity_mm

"""Emotion directions (:mod:`morphable.model.directions`) on small synthetic models, no HTTP."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.model.directions import (
    NEUTRAL,
    EmotionDirections,
    apply_emotions,
    emotion_directions,
    emotion_labels,
    single_emotion,
)
from morphable.model.model import build_model

N = 12
TRIANGLES = np.array([[i, i + 1, i + 2] for i in range(N - 2)])
#: How far each emotion moves the faces, mm (one smooth displacement field each).
OFFSETS = {"neutral": 0.0, "happy": 3.0, "sad": -2.0}


def _faces(rng, emotion: str, k: int = 4):
    base = np.linspace(0, 60, N * 3).reshape(N, 3)
    field = np.sin(np.arange(N * 3)).reshape(N, 3)
    shapes = np.stack([base + OFFSETS[emotion] * field + rng.normal(size=(N, 3)) for _ in range(k)])
    colours = np.clip(0.5 + 0.05 * OFFSETS[emotion] + 0.02 * rng.normal(size=(k, N, 3)), 0, 1)
    return shapes, colours


@pytest.fixture(scope="module")
def models():
    """A mixed model of three emotions and a single-emotion model of each."""
    rng = np.random.default_rng(3)
    faces = {e: _faces(rng, e) for e in OFFSETS}
    shapes = np.concatenate([faces[e][0] for e in OFFSETS])
    colours = np.concatenate([faces[e][1] for e in OFFSETS])
    labels = [e for e in OFFSETS for _ in range(4)]
    mixed = build_model(shapes, colours, TRIANGLES, tangent=False, sample_emotions=labels)
    single = {
        e: build_model(faces[e][0], faces[e][1], TRIANGLES, tangent=False,
                       sample_emotions=[e] * 4)  # fmt: skip
        for e in OFFSETS
    }
    return mixed, single


def _mean_face(model, direction, weight=1.0):
    alpha, beta = apply_emotions(
        direction, {"happy": weight}, np.zeros(model.shape.n_components),
        np.zeros(model.colour.n_components),
    )  # fmt: skip
    return model.shape.vector(alpha), model.colour.vector(beta)


def test_labels_leave_out_unlabelled_faces(models):
    mixed, single = models
    assert emotion_labels(mixed) == ("happy", "neutral", "sad")
    steps = np.arange(3)[:, None, None]
    unlabelled = build_model(
        single["happy"].shape.mean.reshape(1, N, 3) + steps,
        None, TRIANGLES, tangent=False, sample_emotions=["unknown", "", "happy"],
    )  # fmt: skip
    assert emotion_labels(unlabelled) == ("happy",)


def test_a_direction_moves_the_face_from_the_neutral_mean_to_the_emotion_mean(models):
    mixed, single = models
    found = emotion_directions(mixed, single)
    assert found.reference == NEUTRAL and list(found.directions) == ["happy", "sad"]
    # the mixed model spans every training face: each emotion's mean is reproduced exactly
    shape, colour = _mean_face(mixed, found)
    neutral_s = mixed.shape.vector(mixed.shape.project(single["neutral"].shape.mean))
    neutral_c = mixed.colour.vector(mixed.colour.project(single["neutral"].colour.mean))
    np.testing.assert_allclose(
        shape - mixed.shape.mean, single["happy"].shape.mean - neutral_s, atol=1e-9
    )
    np.testing.assert_allclose(
        colour - mixed.colour.mean, single["happy"].colour.mean - neutral_c, atol=1e-9
    )
    np.testing.assert_allclose(neutral_s, single["neutral"].shape.mean, atol=1e-9)
    # half the weight, half the way
    half, _ = _mean_face(mixed, found, 0.5)
    np.testing.assert_allclose(half - mixed.shape.mean, (shape - mixed.shape.mean) / 2, atol=1e-9)


def test_without_a_neutral_model_the_origin_is_the_mixed_mean(models):
    mixed, single = models
    found = emotion_directions(mixed, {"happy": single["happy"]})
    assert found.reference is None and list(found.directions) == ["happy"]
    shape, _ = _mean_face(mixed, found)
    np.testing.assert_allclose(shape, single["happy"].shape.mean, atol=1e-9)
    np.testing.assert_array_equal(
        found.directions["happy"].shape, mixed.shape.project(single["happy"].shape.mean)
    )


def test_colour_only_where_both_models_have_it(models):
    mixed, single = models
    happy_shape_only = build_model(
        np.stack([single["happy"].shape.mean.reshape(N, 3) + d for d in (0.0, 1.0)]),
        None, TRIANGLES, tangent=False, sample_emotions=["happy"] * 2,
    )  # fmt: skip
    found = emotion_directions(mixed, {"neutral": single["neutral"], "happy": happy_shape_only})
    assert found.directions["happy"].colour is None
    beta = np.full(mixed.colour.n_components, 0.25)
    alpha, beta_after = apply_emotions(found, {"happy": 1.0}, np.zeros(mixed.shape.n_components),
                                       beta)  # fmt: skip
    np.testing.assert_array_equal(beta_after, beta)
    assert np.abs(alpha).max() > 0
    shape_only_mixed = build_model(
        np.stack([mixed.shape.vector(c).reshape(N, 3) for c in np.eye(3)]), None, TRIANGLES,
        tangent=False, sample_emotions=["happy", "neutral", "happy"],
    )  # fmt: skip
    found = emotion_directions(shape_only_mixed, single)
    assert all(d.colour is None for d in found.directions.values())


def test_single_emotion_models_must_share_the_topology_and_one_label(models):
    mixed, single = models
    assert single_emotion(mixed, single["sad"]) == "sad"
    assert single_emotion(mixed, mixed) is None  # three labels
    half = single["sad"].shape.mean.reshape(1, N, 3)[:, :6] + np.arange(2)[:, None, None]
    smaller = build_model(half, None, TRIANGLES[:4], tangent=False, sample_emotions=["sad"] * 2)
    assert single_emotion(mixed, smaller) is None


def test_applying_weights_adds_each_direction_and_leaves_the_inputs(models):
    mixed, single = models
    found = emotion_directions(mixed, single)
    alpha = np.linspace(-1, 1, mixed.shape.n_components)
    beta = np.zeros(mixed.colour.n_components)
    keep = alpha.copy()
    out_s, out_c = apply_emotions(found, {"happy": 1.5, "sad": -0.5}, alpha, beta)
    d = found.directions
    np.testing.assert_array_equal(out_s, alpha + 1.5 * d["happy"].shape + -0.5 * d["sad"].shape)
    np.testing.assert_array_equal(out_c, beta + 1.5 * d["happy"].colour + -0.5 * d["sad"].colour)
    np.testing.assert_array_equal(alpha, keep)
    same_s, same_c = apply_emotions(found, {}, alpha, None)
    assert same_s is alpha and same_c is None
    with pytest.raises(KeyError, match="neutral"):
        apply_emotions(found, {"neutral": 1.0}, alpha, beta)  # the origin has no direction
    with pytest.raises(KeyError):
        apply_emotions(EmotionDirections(), {"happy": 1.0}, alpha, beta)

"""Experiments of thesis 7.2 and beyond, on data with known structure."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from morphable.model.experiments import (
    auc_one_vs_rest,
    choose_held_out,
    emotion_separation,
    expression_basis,
    expression_differences,
    fisher_ratio,
    normalised_error,
    principal_angles,
    projection_experiment,
)


def _faces(rng, subjects=8, n=40, noise=0.0):
    """Faces = base + identity (2 modes) + emotion offset (happy/sad directions)."""
    base = rng.normal(size=(n, 3)) * 40 + [0, 0, 100]
    identity = rng.normal(size=(2, n, 3))
    expression = {"neutral": 0, "happy": rng.normal(size=(n, 3)), "sad": rng.normal(size=(n, 3))}
    shapes, emotions, subject_ids = [], [], []
    for s in range(subjects):
        who = base + np.tensordot(rng.normal(size=2) * 3, identity, axes=1)
        for emotion, offset in expression.items():
            shapes.append(who + 4 * offset + noise * rng.normal(size=(n, 3)))
            emotions.append(emotion)
            subject_ids.append(f"S{s}")
    return np.array(shapes), emotions, subject_ids, expression


def test_auc_matches_mann_whitney_and_extremes(rng):
    scores = rng.normal(size=40)
    positive = rng.random(40) < 0.4
    scores[positive] += 0.7
    u = stats.mannwhitneyu(scores[positive], scores[~positive]).statistic
    assert auc_one_vs_rest(scores, positive) == pytest.approx(
        u / (positive.sum() * (~positive).sum())
    )
    separated = np.r_[np.zeros(5), np.ones(5)]
    labels = np.r_[np.zeros(5, bool), np.ones(5, bool)]
    assert auc_one_vs_rest(separated, labels) == 1.0
    assert auc_one_vs_rest(separated, ~labels) == 0.0
    assert auc_one_vs_rest(np.zeros(6), labels[2:8]) == 0.5  # all tied
    with pytest.raises(ValueError, match="positive"):
        auc_one_vs_rest(np.zeros(3), np.zeros(3, bool))


def test_fisher_ratio_known_values():
    x = np.array([[0.0, 1.0], [2.0, 3.0], [10.0, 1.0], [12.0, 3.0]])
    labels = ["a", "a", "b", "b"]
    # column 0: means 1 and 11, overall 6: between 2*25 + 2*25 = 100, within 4 * 1 = 4
    assert fisher_ratio(x, labels).tolist() == pytest.approx([25.0, 0.0])


def test_separation_finds_the_emotion_component(rng):
    k = 60
    emotions = ["happy", "sad", "neutral"] * (k // 3)
    coefficients = rng.normal(size=(k, 4))
    happy = np.array([e == "happy" for e in emotions])
    coefficients[:, 2] = np.where(happy, 5.0, -5.0) + 0.1 * rng.normal(size=k)
    result = emotion_separation(coefficients, emotions)
    assert result.emotions == ("happy", "neutral", "sad")
    assert int(np.argmax(result.fisher)) == 2
    assert result.auc[2, 0] == 1.0  # happy perfectly separated by component 3
    assert result.separation[[0, 1, 3], 0].max() < 0.8
    assert result.table()[2]["auc_happy"] == 1.0


def test_principal_angles_identical_orthogonal_and_known():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 3))
    mixed = a @ rng.normal(size=(3, 3))  # same span, other basis
    assert np.abs(principal_angles(a, mixed)).max() < 1e-7
    q, _ = np.linalg.qr(rng.normal(size=(50, 6)))
    assert np.allclose(principal_angles(q[:, :3], q[:, 3:]), np.pi / 2)
    theta = 0.3
    u = np.c_[q[:, 0], q[:, 1]]
    v = np.c_[q[:, 0], np.cos(theta) * q[:, 1] + np.sin(theta) * q[:, 2]]
    assert principal_angles(u, v) == pytest.approx([0.0, theta], abs=1e-12)
    assert len(principal_angles(q[:, :2], q[:, :5])) == 2


def test_expression_subspace_recovered_from_differences(rng):
    shapes, emotions, subjects, expression = _faces(rng, noise=0.01)
    diffs, pairs = expression_differences(shapes, subjects, emotions)
    assert diffs.shape == (16, 120) and len(pairs) == 16
    basis = expression_basis(diffs, n_dims=2)
    truth = np.stack([expression["happy"].ravel(), expression["sad"].ravel()], axis=1)
    assert principal_angles(basis, truth).max() < 0.01
    with pytest.raises(ValueError, match="neutral"):
        expression_differences(shapes[:1], ["a"], ["happy"])


def test_normalised_error_is_eq_7_16():
    face = np.array([3.0, 4.0])
    assert normalised_error(face + [0.0, 1.0], face) == pytest.approx(1 / 25)
    with pytest.raises(ValueError, match="zeros"):
        normalised_error(face, np.zeros(2))


def test_held_out_choice_is_stratified_and_deterministic():
    emotions = ["neutral", "happy", "sad"] * 5
    members = np.arange(15)
    a = choose_held_out(emotions, members, np.random.default_rng(4))
    assert sorted(emotions[i] for i in a) == ["happy", "neutral", "sad"]
    assert a == choose_held_out(emotions, members, np.random.default_rng(4))
    happy = np.flatnonzero([e == "happy" for e in emotions])
    assert set(choose_held_out(emotions, happy, np.random.default_rng(1))) <= set(happy)


@pytest.mark.parametrize("tangent", [False, True])
def test_projection_experiment_protocol(rng, tangent):
    shapes, emotions, _, _ = _faces(rng, subjects=8, noise=0.05)
    colours = np.clip(0.5 + 0.05 * rng.normal(size=shapes.shape), 0, 1)
    groups = {"mixed": np.arange(len(shapes))}
    for emotion in ("neutral", "happy", "sad"):
        groups[emotion] = np.flatnonzero([e == emotion for e in emotions])
    result = projection_experiment(
        shapes, colours, emotions, groups, rng=np.random.default_rng(0), tangent=tangent
    )
    held = result.held_out
    assert set(held) == set(groups) and all(len(v) == 3 for v in held.values())
    table = {(row["model"], row["emotion"]): row for row in result.table()}
    # each emotion model trains on k - 3 = 5 faces, projects on k - 4 = 4 components
    assert table[("happy", "happy")]["n_train"] == 5
    assert table[("happy", "happy")]["n_components"] == 4
    assert table[("mixed", "happy")]["n_train"] == 21
    # the data are exactly identity + emotion offsets + small noise: the mixed model
    # (identity and emotion modes) rebuilds any held-out face nearly exactly, and an
    # emotion model rebuilds its own emotion much better than an unseen one
    assert table[("mixed", "sad")]["e_shape_centred"] < 0.05
    assert table[("happy", "happy")]["e_shape_centred"] < 0.05
    assert table[("happy", "sad")]["mean_error_mm"] > 5 * table[("happy", "happy")]["mean_error_mm"]
    for case in result.cases:  # a held-out face never trained its model
        assert case.face not in np.setdiff1d(groups[case.model], held[case.model])
    assert {(e.model, e.face) for e in result.examples} == {
        (m, f) for m, faces in held.items() for f in faces
    }
    again = projection_experiment(
        shapes, colours, emotions, groups, rng=np.random.default_rng(0), tangent=tangent
    )
    assert again.table() == result.table()
    example = result.examples[0]
    assert example.vertex_error.shape == (shapes.shape[1],)

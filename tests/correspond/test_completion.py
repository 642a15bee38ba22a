"""Unobserved vertices predicted from the other registrations (issue 17)."""

import numpy as np
import pytest

from morphable.correspond.completion import (
    METHOD_NONE,
    METHOD_POSTERIOR,
    METHOD_TEMPLATE,
    CompletionConfig,
    fit_completion,
    posterior_mean,
    smooth_unobserved,
)
from morphable.correspond.dense import Registration, fill_from_template
from morphable.correspond.reference import build_reference
from morphable.transforms.similarity import Similarity


def _landmarks_uv():
    t = np.linspace(-np.pi * 0.9, -np.pi * 0.1, 17)
    jaw = np.stack([45 * np.cos(t), 35 * np.sin(t) - 5], 1)
    brows = np.stack([np.linspace(-40, 40, 10), 30 + np.zeros(10)], 1)
    inner = np.random.default_rng(0).uniform([-30, -5], [30, 20], (41, 2))
    return np.concatenate([jaw, brows, inner])


def _population(rng, k, reference, n_modes=4):
    """``k`` smooth synthetic faces on the reference: a dome plus random smooth modes
    (aligned frame, mm), colours following the shape."""
    u, v = reference.uv_mm.T
    dome = np.column_stack([u, v, 60 - (u**2 + v**2) / 80])
    modes = []
    for _ in range(n_modes):
        fu, fv, phase = rng.uniform(0.02, 0.08), rng.uniform(0.02, 0.08), rng.uniform(0, 6)
        field = np.sin(fu * u + phase) * np.cos(fv * v)
        direction = rng.normal(size=3) * [0.3, 0.3, 1.0]
        modes.append(field[:, None] * direction)
    weights = rng.normal(0.0, 4.0, (k, n_modes))
    shapes = dome + np.einsum("km,mnd->knd", weights, np.array(modes))
    colours = 0.5 + 0.02 * (shapes - dome)
    return shapes, np.clip(colours, 0, 1)


def _registration(points, colours, covered, transform):
    """A registration in the scan frame ``transform^-1`` of the aligned ``points``, its
    unobserved part garbage."""
    garbage = np.where(covered[:, None], points, 1e3)
    return Registration(
        points=transform.inverse().apply(garbage),
        colours=np.where(covered[:, None], colours, 0.0),
        texture=None,
        covered=covered,
        texture_coverage=float(covered.mean()),
        to_aligned=transform,
    )


def test_posterior_mean_recovers_a_face_of_the_training_span():
    rng = np.random.default_rng(1)
    basis = rng.normal(size=(3, 200))
    training = rng.normal(size=(25, 3)) @ basis + 5.0
    face = np.array([1.0, -2.0, 0.5]) @ basis + 5.0
    seen = rng.random(200) < 0.4
    guess = posterior_mean(training, np.where(seen, face, np.nan), seen, noise=1e-6)
    np.testing.assert_allclose(guess, face, atol=1e-3)


def test_a_held_out_patch_of_a_synthetic_population_is_recovered():
    rng = np.random.default_rng(2)
    reference = build_reference(_landmarks_uv(), step=2.0)
    shapes, colours = _population(rng, 21, reference)
    template = shapes[1:].mean(axis=0)
    # each face misses a different patch (the far cheek, a hole); face 0 misses a big one
    regs = []
    for i in range(len(shapes)):
        centre = rng.uniform([-30, -20], [30, 20])
        covered = np.linalg.norm(reference.uv_mm - centre, axis=1) > 12.0
        if i == 0:
            covered = reference.uv_mm[:, 0] < 15.0  # the whole side beyond u = 15 mm
        angle = rng.uniform(-0.2, 0.2)
        rotation = np.array(
            [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
        )
        transform = Similarity(rotation=rotation, scale=1.0, translation=rng.normal(0, 10, 3))
        regs.append(_registration(shapes[i], colours[i], covered, transform))
    ids = [f"s{i}" for i in range(len(regs))]
    completion = fit_completion(ids, regs, template, reference)
    assert completion.iterations == 2
    done, method = completion.complete("s0", regs[0], template, reference)
    assert method == METHOD_POSTERIOR
    hidden = ~regs[0].covered
    predicted = done.to_aligned.apply(done.points)
    error = np.linalg.norm(predicted - shapes[0], axis=1)
    # stated accuracy: the population's modes are 4 mm (1 sigma) smooth fields; the
    # held-out side is predicted within 0.5 mm on average, 1.5 mm at worst
    assert error[hidden].mean() < 0.5 and error[hidden].max() < 1.5
    # observed vertices are the registration's own, bit for bit
    np.testing.assert_array_equal(done.points[~hidden], regs[0].points[~hidden])
    # the mean-template fill is far worse on the same patch
    plain = fill_from_template(regs[0], template, reference)
    plain_error = np.linalg.norm(plain.to_aligned.apply(plain.points) - shapes[0], axis=1)
    assert plain_error[hidden].mean() > 3 * error[hidden].mean()
    colour_error = np.abs(done.colours - colours[0])[hidden]
    assert colour_error.max() < 0.05


def test_few_registrations_fall_back_to_the_template_and_complete_ones_are_left_alone():
    rng = np.random.default_rng(3)
    reference = build_reference(_landmarks_uv(), step=4.0)
    shapes, colours = _population(rng, 4, reference)
    covered = reference.uv_mm[:, 0] < 10.0
    regs = [
        _registration(s, c, covered, Similarity.identity())
        for s, c in zip(shapes, colours, strict=True)
    ]
    full = _registration(
        shapes[0], colours[0], np.ones(reference.n_points, bool), Similarity.identity()
    )
    template = shapes.mean(axis=0)
    completion = fit_completion(list("abcd"), regs, template, reference, CompletionConfig())
    assert completion.iterations == 0
    done, method = completion.complete("a", regs[0], template, reference)
    assert method == METHOD_TEMPLATE
    expected = fill_from_template(regs[0], template, reference)
    expected = smooth_unobserved(
        expected.points, covered, reference, CompletionConfig().smoothing, base=template
    )
    np.testing.assert_allclose(done.points, expected, atol=1e-9)
    same, method = completion.complete("z", full, template, reference)
    assert method == METHOD_NONE and same is full


def test_smoothing_removes_noise_of_the_unobserved_part_only():
    rng = np.random.default_rng(4)
    reference = build_reference(_landmarks_uv(), step=2.0)
    u, v = reference.uv_mm.T
    surface = np.column_stack([u, v, 60 - (u**2 + v**2) / 80])
    noisy = surface + rng.normal(0, 0.5, surface.shape)
    covered = u < 0
    smoothed = smooth_unobserved(noisy, covered, reference, 10, base=surface + 3.0)
    np.testing.assert_array_equal(smoothed[covered], noisy[covered])
    before = np.abs(noisy - surface)[~covered].mean()
    after = np.abs(smoothed - surface)[~covered].mean()
    assert after < 0.5 * before


def test_each_scans_json_records_its_unobserved_vertices_and_method(tmp_path):
    import json

    from morphable.dataset import find_scans
    from morphable.pipeline.correspond import CorrespondConfig, correspond_dataset
    from morphable.synth import synthesise_dataset, write_truth_landmarks
    from morphable.synth.scanner import ScannerConfig

    small = ScannerConfig(width=240, height=300, focal=490.0)
    synthesise_dataset(
        tmp_path / "scans",
        subjects=2,
        emotions=("neutral", "happy"),
        seed=3,
        workers=1,
        scanner=small,
    )
    dataset = find_scans(tmp_path / "scans")
    write_truth_landmarks(dataset, tmp_path / "lm")
    config = CorrespondConfig(
        landmarks_dir=tmp_path / "lm", landmark_suffix=".csv", grid_step=4.0, texture_width=64
    )
    result = correspond_dataset(dataset, tmp_path / "out", config)
    assert len(result.registered) == 4
    for scan_id in result.registered:
        record = json.loads((tmp_path / "out" / "registered" / f"{scan_id}.json").read_text())
        unobserved = record["unobserved"]
        assert unobserved["count"] == len(record["filled_vertices"]) > 0
        # 3 other registrations are too few for the population model: the template fill
        assert unobserved["method"] == "template"
        assert record["vertex_coverage"] == pytest.approx(
            1 - unobserved["count"] / result.reference.n_points
        )

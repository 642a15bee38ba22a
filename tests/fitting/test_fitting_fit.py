"""The five-stage fit on small synthetic problems: pose, energies, recovery, outputs."""

import json
import os

import numpy as np
import pytest

from morphable.fitting.evaluate import evaluate_fits, shape_error
from morphable.fitting.fit import FitConfig, fit_image, write_fit
from morphable.fitting.photos import model_from_prior, read_truth, synthesise_photos
from morphable.imaging.camera import OrthographicCamera, PerspectiveCamera
from morphable.io import read_mesh
from morphable.io.images import read_image
from morphable.synth.procedural import procedural_prior
from morphable.viz.fit import write_fit_figures

# few landmark components: the landmark-only state leaves shape for the photometric stages
FAST = FitConfig(iterations=(20, 20, 3, 10, 10), max_vertices=2500, landmark_components=3)


@pytest.fixture(scope="module")
def model():
    prior = procedural_prior(n_lon=100, n_rows=70)
    return model_from_prior(prior, n_faces=10, rng=np.random.default_rng(3))


@pytest.fixture(scope="module")
def photos(model, tmp_path_factory):
    out = tmp_path_factory.mktemp("photos")
    paths = synthesise_photos(model, out, n=2, seed=7, size=(320, 240))
    return out, paths


@pytest.mark.parametrize("kind", ["orthographic", "perspective"])
def test_stage_one_recovers_a_known_pose(model, kind):
    points = model.shape.vector().reshape(-1, 3)
    if kind == "orthographic":
        true = OrthographicCamera((0.15, -0.35, 0.08), 1.4, (170.0, 110.0))
    else:
        true = PerspectiveCamera((0.15, -0.35, 0.08), (10.0, -5.0, -500.0), 480.0, (159.5, 119.5))
    targets = true.project(points[model.landmark_indices])
    image = np.zeros((240, 320, 3), np.uint8)
    cfg = FitConfig(focal=480.0, contour_weight=1.0)
    result = fit_image(model, image, landmarks=targets, stages=(1,), camera=kind, config=cfg)
    np.testing.assert_allclose(result.camera.params[:3], true.params[:3], atol=1e-4)
    np.testing.assert_allclose(result.camera.params[3:], true.params[3:], rtol=1e-4, atol=1e-3)
    assert result.landmark_error_px < 1e-3


def test_photometric_stages_lower_energy_and_recover_alpha(model, photos):
    _, paths = photos
    truth = read_truth(paths[0])
    image = read_image(paths[0])
    seen = []
    result = fit_image(model, image, landmarks=truth.landmarks, config=FAST, progress=seen.append)
    assert [s.stage for s in result.stages] == [1, 2, 3, 4, 5]
    for energies in result.energies:
        assert len(energies) >= 2
        assert np.all(np.diff(energies) < 0)
    assert {p.stage for p in seen if p.done} == {1, 2, 3, 4, 5}
    landmark_only = shape_error(model, result.stage(2).state.alpha, truth.alpha)
    full = shape_error(model, result.alpha, truth.alpha)
    mean = shape_error(model, np.zeros(0), truth.alpha)
    # recovery of the known shape: the vertex error (after similarity alignment, which
    # absorbs the scale that an orthographic camera cannot tell from face size)
    assert full < 0.95 * landmark_only and full < 0.7 * mean, (full, landmark_only, mean)
    # the photometric fit finds the true pose too
    np.testing.assert_allclose(result.camera.params[:3], truth.camera.params[:3], atol=0.05)


def test_phong_lighting_switch(model, photos):
    from dataclasses import replace

    from morphable.imaging.lighting import PhongLighting

    _, paths = photos
    truth = read_truth(paths[0])
    config = replace(FAST, lighting="phong")
    result = fit_image(model, read_image(paths[0]), landmarks=truth.landmarks, config=config)
    assert isinstance(result.lighting, PhongLighting)
    for energies in result.energies:
        assert np.all(np.diff(energies) < 0)
    assert len(result.stage(3).energies) == 2  # stage 3 found a better light
    full = shape_error(model, result.alpha, truth.alpha)
    assert full < 0.95 * shape_error(model, result.stage(2).state.alpha, truth.alpha)
    with pytest.raises(ValueError, match="lighting"):
        FitConfig(lighting="flat")


def test_outputs_are_written_atomically(model, photos, tmp_path):
    _, paths = photos
    truth = read_truth(paths[1])
    result = fit_image(
        model, read_image(paths[1]), landmarks=truth.landmarks, stages=(1, 2, 3), config=FAST
    )
    out = tmp_path / "fit"
    written = write_fit(result, out) | write_fit_figures(result, out)
    assert sorted(os.listdir(out)) == sorted(p.name for p in written.values())  # no temp files
    data = json.loads(written["json"].read_text())
    assert len(data["stages"]) == 3 and len(data["alpha"]) == model.shape.n_components
    mesh = read_mesh(written["mesh_model"])
    assert mesh.points.shape == (model.n_points, 3) and mesh.colours is not None
    cam_mesh = read_mesh(written["mesh_camera"])
    np.testing.assert_allclose(cam_mesh.points, result.camera.view(mesh.points), atol=1e-4)
    figure = read_image(written["figure"])
    assert figure.shape == (3 * 240, 3 * 320, 3)


def test_synthetic_photos_have_consistent_truth(model, photos):
    out, paths = photos
    assert [p.name for p in paths] == ["000.png", "001.png"]
    names = sorted(os.listdir(out))
    assert names == sorted(
        f"{i:03d}{s}" for i in range(2) for s in (".png", ".truth.json", ".truth.npz")
    )
    truth = read_truth(paths[0])
    points = model.shape.vector(truth.alpha).reshape(-1, 3)
    np.testing.assert_allclose(
        truth.camera.project(points[model.landmark_indices]), truth.landmarks
    )
    again = synthesise_photos(model, out / "again", n=1, seed=7, size=(320, 240))
    assert np.array_equal(read_image(again[0]), read_image(paths[0]))


def test_evaluate_fits_reports_both_states(model, photos):
    out, _ = photos
    evaluation = evaluate_fits(out, model, config=FAST, limit=1)
    summary = evaluation.summary()
    assert summary["n"] == 1
    assert summary["full_mm"] < summary["landmark_only_mm"] < summary["mean_face_mm"]
    json.dumps(evaluation.to_dict())


def test_bad_inputs_are_rejected(model):
    image = np.zeros((50, 60, 3), np.uint8)
    with pytest.raises(ValueError, match="stages"):
        fit_image(model, image, landmarks=np.zeros((68, 2)), stages=(2, 3))
    with pytest.raises(ValueError, match="68"):
        fit_image(model, image, landmarks=np.zeros((5, 2)))
    with pytest.raises(ValueError, match="uint8"):
        fit_image(model, image.astype(float), landmarks=np.zeros((68, 2)))


def test_the_schedule_is_a_table_of_stage_specs():
    from morphable.fitting.fit import FIT_STAGES, STAGE_NAMES, fit_schedule

    schedule = fit_schedule(FitConfig(iterations=(3, 4, 5, 6, 7)))
    assert [s.number for s in schedule] == [1, 2, 3, 4, 5]
    assert [s.iterations for s in schedule] == [3, 4, 5, 6, 7]
    assert {s.number: s.name for s in FIT_STAGES} == STAGE_NAMES
    lighting = schedule[2]
    assert not lighting.pose and not lighting.landmarks and lighting.photometric
    assert all(s.keep_fitted and s.drop_outliers and s.colour for s in schedule[3:])

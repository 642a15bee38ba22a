"""Hard scan conditions: lip gap, eye holes, rim fins, hair and shoulders, annotator clicks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from morphable.geometry.closest import closest_points_on_mesh
from morphable.io.landmarks import read_landmarks
from morphable.raster import rasterise
from morphable.synth import ScannerConfig, procedural_prior, synthesise_dataset, synthesise_scan
from morphable.synth.conditions import (
    MOUTH_OPENING,
    PRESETS,
    ScanConditions,
    eye_openings,
    lip_gap,
    mouth_opens,
)
from morphable.synth.priors import emotion_code
from morphable.synth.scanner import SOURCE_EXTRA, SOURCE_FACE, SOURCE_FLYAWAY

# a quarter of the default pixels (as other tests do): the conditions scale with it
SMALL = ScannerConfig(width=320, height=400, focal=650.0)
HARD = PRESETS["hard"]
EYES = (slice(36, 42), slice(42, 48))


@pytest.fixture(scope="module")
def prior():
    return procedural_prior()


@pytest.fixture(scope="module")
def hard_scan(prior):
    # subject 1's sad scan opens its mouth under the hard mix's share
    assert mouth_opens(1, emotion_code("sad"), HARD.open_mouths, seed=0)
    return synthesise_scan(prior, seed=0, subject=1, emotion="sad", scanner=SMALL, conditions=HARD)


def _footprint(result) -> np.ndarray:
    """(h, w) bool: photograph pixels inside a scan triangle's texture footprint."""
    pixels = result.truth.pixel.astype(np.float64)
    screen = np.column_stack([pixels, np.ones(len(pixels))])
    return rasterise(screen, result.mesh.triangles, SMALL.width, SMALL.height).triangle >= 0


def _at(image: np.ndarray, point: np.ndarray) -> bool:
    x, y = np.round(point).astype(int)
    return bool(image[y, x])


def test_presets_and_validation():
    assert not PRESETS["none"].active and HARD.active
    assert HARD.open_mouths >= 0.3 and HARD.eye_holes and HARD.rim_triangles
    assert HARD.beyond_face and HARD.annotator
    assert ScanConditions.preset("hard", eye_holes=False).eye_holes is False
    with pytest.raises(ValueError, match="unknown conditions"):
        ScanConditions.preset("brutal")
    with pytest.raises(ValueError, match="open_mouths"):
        ScanConditions(open_mouths=1.5)


def test_open_mouth_share_holds_on_a_benchmark_set():
    codes = [emotion_code(e) for e in ("happy", "sad")]
    for seed in (0, 1, 11):
        opens = [mouth_opens(s, c, HARD.open_mouths, seed=seed) for s in range(30) for c in codes]
        assert 0.4 <= np.mean(opens) <= 0.6  # at least 30 % of the expressive scans
        assert sum(opens[:20]) >= 6  # ... on a set of 10 subjects too
    other = [mouth_opens(s, c, 0.5, seed=1) for s in range(30) for c in codes]
    assert other != opens  # the seed picks which scans
    assert not any(mouth_opens(s, 0, 1.0) for s in range(30))  # neutral never


def test_no_conditions_is_the_plain_scan(prior):
    plain, _ = synthesise_scan(prior, seed=2, subject=0, emotion="happy", scanner=SMALL)
    none, _ = synthesise_scan(
        prior, seed=2, subject=0, emotion="happy", scanner=SMALL, conditions=PRESETS["none"]
    )
    np.testing.assert_array_equal(plain.mesh.points, none.mesh.points)
    np.testing.assert_array_equal(plain.mesh.texture, none.mesh.texture)
    assert none.truth.source is None and none.truth.annotator_2d is None


def test_lip_gap_is_a_hole_and_lips_part(prior, hard_scan):
    result, instance = hard_scan
    truth, topology = result.truth, prior.topology
    j = prior.expression_names.index("lipsPart")
    assert instance.expression[j] >= MOUTH_OPENING["lipsPart"][0]
    lm = truth.landmarks_3d
    assert np.linalg.norm(lm[62] - lm[66]) > 3.0  # the lips part by millimetres
    gap = truth.absent_triangles
    assert gap.sum() > 10
    # no scan vertex comes from a gap triangle, and the gap's middle is no surface
    face = truth.source == SOURCE_FACE
    assert not gap[truth.triangle[face]].any()
    middle = SMALL.project(0.5 * (lm[62] + lm[66])[None])[0, :2]
    assert not _at(_footprint(result), middle)
    # the inner lip landmarks keep lip triangles: they lie on the gap's rim, not in it
    for k in range(60, 68):
        incident = (topology.triangles == topology.landmarks[k]).any(axis=1)
        assert (incident & ~gap).any() and (incident & gap).any() or k in (60, 64)


def test_lip_gap_needs_parted_lips(prior):
    points = prior.topology.points
    assert not lip_gap(prior.topology, points, points).any()


def test_eyes_are_holes(prior, hard_scan):
    result, _ = hard_scan
    truth = result.truth
    holes = truth.unscanned_triangles
    np.testing.assert_array_equal(holes, eye_openings(prior.topology))
    face = truth.source == SOURCE_FACE
    assert not holes[truth.triangle[face]].any()
    footprint = _footprint(result)
    for eye in EYES:
        centre = SMALL.project(truth.landmarks_3d[eye].mean(axis=0)[None])[0, :2]
        assert not _at(footprint, centre)


def test_truth_is_exact_where_the_face_is_observed(prior, hard_scan):
    result, _ = hard_scan
    truth, mesh = result.truth, result.mesh
    face = truth.source == SOURCE_FACE
    assert face.mean() > 0.4
    corners = prior.topology.triangles[truth.triangle[face]]
    surface = np.einsum("pk,pkd->pd", truth.barycentric[face], truth.points[corners])
    distance = np.linalg.norm(mesh.points[face] - surface, axis=1)
    np.testing.assert_allclose(distance, np.abs(truth.noise[face]), atol=1e-9)
    np.testing.assert_allclose(SMALL.project(surface)[:, :2], truth.pixel[face], atol=1e-6)
    # vertices beyond the face carry no truth
    assert (truth.triangle[~face] == -1).all() and (truth.noise[~face] == 0).all()


def test_observed_truth_vertices_lie_on_the_scan(prior, hard_scan):
    result, _ = hard_scan
    truth, mesh = result.truth, result.mesh
    topology = prior.topology
    face = truth.source == SOURCE_FACE
    seen = np.unique(topology.triangles[np.unique(truth.triangle[face])])
    seen = seen[topology.face_mask[seen]]
    distance = closest_points_on_mesh(mesh.points, mesh.triangles, truth.points[seen]).distances
    assert np.median(distance) < 0.2 and np.percentile(distance, 95) < 0.8
    # the eye and inner-lip landmarks on the rims of the holes: within a grid spacing
    # (2 mm at this scanner's resolution) of the scan's edge
    rims = topology.landmarks[np.r_[36:48, 60:68]]
    rim = closest_points_on_mesh(mesh.points, mesh.triangles, truth.points[rims]).distances
    assert rim.max() < 2.5


def test_flying_pixels_make_long_thin_rim_triangles(prior, hard_scan):
    result, _ = hard_scan
    truth, mesh = result.truth, result.mesh
    flying = truth.source == SOURCE_FLYAWAY
    assert flying.sum() > 20
    # off every surface the camera saw: behind the true head along the ray
    hit = closest_points_on_mesh(truth.points, prior.topology.triangles, mesh.points[flying])
    assert np.median(hit.distances) > 2.0
    tri = mesh.triangles
    edges = np.linalg.norm(mesh.points[tri] - mesh.points[np.roll(tri, 1, axis=1)], axis=2)
    fins = flying[tri].any(axis=1)
    assert np.median(edges[fins].max(axis=1)) > 4.0 * np.median(edges[~fins])


def test_hair_and_shoulders_are_scanned_without_truth(hard_scan):
    result, _ = hard_scan
    truth, mesh = result.truth, result.mesh
    extra = truth.source == SOURCE_EXTRA
    assert extra.sum() > 500
    lm = truth.landmarks_3d
    up = truth.pose.rotation[:, 1]
    height = (mesh.points[extra] - lm[8]) @ up  # along the head's up axis, from the chin
    assert (height < -70.0).sum() > 100  # shoulders under the neck
    assert (height > (lm[27] - lm[8]) @ up + 40.0).sum() > 50  # hair above the brows


def test_annotator_clicks_fall_on_hole_rims(hard_scan):
    result, _ = hard_scan
    truth = result.truth
    shift = truth.annotator_2d - truth.annotation_2d
    assert 0.5 < np.abs(shift).mean() < 3.0  # a few pixels of click noise
    assert np.abs(shift).max() <= 3.0 * HARD.click_noise_px + 1e-9
    footprint = _footprint(result)
    on = np.array([_at(footprint, p) for p in truth.annotator_2d])
    np.testing.assert_array_equal(on, truth.annotator_on_surface)
    off = ~truth.annotator_on_surface
    assert 8 <= off.sum() <= 40
    rims = np.r_[36:48, 60:68]
    assert off[rims].sum() >= 4  # eye and inner-lip points in the holes
    # ... just off the surface: within a few pixels of it
    assert np.median(truth.annotator_offset_px[rims][off[rims]]) <= 3.0
    assert (truth.annotator_offset_px[~off] == 0).all()


def test_dataset_files_and_determinism(tmp_path):
    kwargs = dict(subjects=2, emotions=("sad",), seed=0, scanner=SMALL, workers=1)
    first = synthesise_dataset(tmp_path / "a", conditions="hard", **kwargs)
    path = first[1]  # M001, an open mouth
    annot = read_landmarks(path.with_name("000.annot.pts"))
    with np.load(path.with_name("000.gt.npz")) as gt:
        np.testing.assert_allclose(annot.points, gt["annotator_2d"], atol=1e-3)
        assert gt["absent_triangles"].any() and gt["unscanned_triangles"].any()
        assert set(np.unique(gt["source"])) == {0, 1, 2}
        np.testing.assert_allclose(
            read_landmarks(path.with_name("000.gt.pts")).points, gt["landmarks_2d"], atol=1e-3
        )
    meta = json.loads((tmp_path / "a" / "synth.json").read_text())
    assert meta["conditions"]["eye_holes"] is True
    scan_meta = json.loads(path.with_name("000.gt.json").read_text())
    assert scan_meta["lip_gap_triangles"] > 0 and scan_meta["vertices_flying"] > 0
    again = synthesise_dataset(tmp_path / "b", conditions="hard", **kwargs)
    for a, b in zip(first, again, strict=True):
        for name in ("000.obj", "000.png", "000.gt.npz", "000.annot.pts"):
            assert a.with_name(name).read_bytes() == b.with_name(name).read_bytes(), name
    plain = synthesise_dataset(tmp_path / "c", **{**kwargs, "subjects": 1})
    assert not plain[0].with_name("000.annot.pts").exists()
    assert "conditions" not in json.loads((tmp_path / "c" / "synth.json").read_text())


def test_cli_options_choose_the_conditions(tmp_path):
    from typer.testing import CliRunner

    from morphable.cli import app

    out = tmp_path / "cli"
    args = ["synth", str(out), "--subjects", "1", "--emotions", "happy"]
    options = ["--conditions", "hard", "--no-rim-triangles", "--no-beyond-face"]
    result = CliRunner().invoke(app, [*args, *options, "--open-mouths", "1"])
    assert result.exit_code == 0, result.output
    conditions = json.loads((out / "synth.json").read_text())["conditions"]
    assert conditions["open_mouths"] == 1.0 and conditions["eye_holes"] is True
    assert conditions["rim_triangles"] is False and conditions["beyond_face"] is False
    assert (out / "F001" / "Happy" / "000.annot.pts").is_file()
    with np.load(out / "F001" / "Happy" / "000.gt.npz") as gt:
        assert set(np.unique(gt["source"])) == {SOURCE_FACE}  # no hair, shoulders, fins
        assert gt["absent_triangles"].any()  # every expressive scan opens its mouth
    bad = CliRunner().invoke(app, [*args, "--conditions", "brutal"])
    assert bad.exit_code != 0 and "--conditions" in str(bad.exception)

"""The ICT-FaceKit prior (skips where ../shared is absent)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from morphable.errors import FormatError
from morphable.synth import FacePrior, ict_prior, scan, synthesise_dataset


@lru_cache(maxsize=1)
def _load(path: str):
    return ict_prior(path, n_identity=40)


@pytest.fixture
def ict(ict_model_path):
    return _load(str(ict_model_path)), ict_model_path


def test_topology_keeps_skin_and_eyes_not_mouth_interior(ict):
    prior, path = ict
    assert isinstance(prior, FacePrior)
    with np.load(path) as data:
        regions = list(data["region_names"])
        region = data["vertex_region"][prior.source_vertices]
        np.testing.assert_array_equal(
            prior.topology.points[prior.topology.landmarks],
            data["neutral"][data["landmarks68"]].astype(np.float64),
        )
    kept = {regions[i] for i in np.unique(region)}
    assert kept == {"face", "head_neck", "eyeball_left", "eyeball_right"}
    assert prior.topology.face_mask.sum() == (region == regions.index("face")).sum()
    assert prior.n_identity == 40
    used = np.unique(prior.topology.triangles)
    assert len(used) > 0.95 * prior.topology.n_points


def test_identity_and_emotions(ict):
    prior, _ = ict
    rng = np.random.default_rng(0)
    identity = prior.sample_identity(rng)
    lm = prior.topology.landmarks
    neutral = prior.shape(identity, prior.expression("neutral", rng))
    other = prior.shape(prior.sample_identity(rng), prior.expression("neutral", rng))
    assert np.abs(neutral - other)[prior.topology.face_mask].max() > 2.0
    happy = prior.shape(identity, prior.expression("happy", rng))[lm]
    sad = prior.shape(identity, prior.expression("sad", rng))[lm]
    for corner in (48, 54):
        assert happy[corner, 1] - neutral[lm][corner, 1] > 2.0
        assert sad[corner, 1] - neutral[lm][corner, 1] < -0.5
    for brow in (21, 22):
        assert sad[brow, 1] - neutral[lm][brow, 1] > 1.0
    for emotion in prior.emotions:
        assert np.isfinite(prior.shape(identity, prior.expression(emotion, rng))).all()


def test_ict_scan_ground_truth(ict):
    prior, _ = ict
    rng = np.random.default_rng(3)
    points = prior.shape(prior.sample_identity(rng), prior.expression("happy", rng))
    result = scan(points, prior.topology, prior.albedo(rng), rng)
    truth = result.truth
    corners = prior.topology.triangles[truth.triangle]
    surface = np.einsum("pk,pkd->pd", truth.barycentric, truth.points[corners])
    distance = np.linalg.norm(result.mesh.points - surface, axis=1)
    assert 25_000 < result.mesh.n_points < 70_000
    assert distance.max() < 1.0 and distance.mean() < 0.25


def test_ict_dataset(ict, tmp_path):
    _, path = ict
    paths = synthesise_dataset(tmp_path, subjects=1, emotions=("happy",), prior=path, workers=1)
    assert paths == [tmp_path / "F001" / "Happy" / "000.obj"]
    gt = np.load(paths[0].with_suffix(".gt.npz"))
    assert str(gt["prior"]) == "ict-facekit"
    assert len(gt["identity"]) == 60
    assert "source_vertices" in np.load(tmp_path / "prior.npz").files


def test_bad_prior_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(FormatError, match="bad.npz"):
        ict_prior(bad)
    np.savez(tmp_path / "partial.npz", neutral=np.zeros((3, 3)))
    with pytest.raises(FormatError, match="missing"):
        ict_prior(tmp_path / "partial.npz")
    with pytest.raises(FormatError, match="no such file"):
        synthesise_dataset(tmp_path / "out", subjects=1, prior=tmp_path / "absent.npz")

"""synthesise_dataset: BU-4DFE layout, ground-truth files, determinism, subsets."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from morphable.dataset import find_scans
from morphable.io import read_mesh
from morphable.io.landmarks import read_landmarks
from morphable.synth import procedural_prior, subject_id, synthesise_dataset, synthesise_scan


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "data"
    calls = []
    paths = synthesise_dataset(
        out,
        subjects=2,
        emotions=("neutral", "sad"),
        seed=5,
        format="mixed",
        workers=1,
        progress=lambda done, total: calls.append((done, total)),
    )
    return out, paths, calls


def test_layout_and_manifest(dataset):
    out, paths, calls = dataset
    assert [p.relative_to(out).as_posix() for p in paths] == [
        "F001/Neutral/000.obj",  # mixed: parity of subject + emotion code
        "F001/Sad/000.obj",
        "M001/Neutral/000.wrl",
        "M001/Sad/000.wrl",
    ]
    assert calls[0] == (0, 4) and calls[-1] == (4, 4)
    for p in paths:
        assert p.is_file()
        for suffix in (".gt.npz", ".gt.pts", ".gt.json", ".gt.ply"):
            assert p.with_suffix(suffix).is_file()
        image = ".png" if p.suffix == ".obj" else ".bmp"
        assert p.with_suffix(image).is_file()
    with open(out / "manifest.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["path"], r["subject"], r["emotion"]) for r in rows] == [
        (p.relative_to(out).as_posix(), p.parts[-3], p.parts[-2].lower()) for p in paths
    ]
    meta = json.loads((out / "synth.json").read_text())
    assert meta["subjects"] == 2 and meta["emotions"] == ["neutral", "sad"]
    assert meta["seed"] == 5 and meta["prior"] == "procedural"
    topology = np.load(out / "prior.npz")
    prior = procedural_prior()
    np.testing.assert_array_equal(topology["triangles"], prior.topology.triangles)
    np.testing.assert_array_equal(topology["landmarks"], prior.topology.landmarks)
    assert not list(out.rglob("*.part"))  # atomic writes left no temporaries


def test_discovery_sees_scans_not_ground_truth(dataset):
    out, paths, _ = dataset
    found = find_scans(out)
    assert len(found) == len(paths)
    assert {s.emotion for s in found} == {"neutral", "sad"}


def test_files_match_the_in_memory_scan(dataset):
    out, paths, _ = dataset
    prior = procedural_prior()
    cases = [(0, "neutral"), (0, "sad"), (1, "neutral")]
    for path, (subject, emotion) in zip(paths[:3], cases, strict=True):
        result, instance = synthesise_scan(prior, seed=5, subject=subject, emotion=emotion)
        mesh = read_mesh(path)
        assert mesh.n_points == result.mesh.n_points
        np.testing.assert_array_equal(mesh.triangles, result.mesh.triangles)
        np.testing.assert_allclose(mesh.points, result.mesh.points, atol=1e-4)
        np.testing.assert_array_equal(mesh.texture, result.mesh.texture)
        np.testing.assert_allclose(mesh.per_vertex_uv(), result.mesh.uv, atol=1e-5)
        gt = np.load(path.with_suffix(".gt.npz"))
        np.testing.assert_array_equal(gt["triangle"], result.truth.triangle)
        np.testing.assert_array_equal(gt["barycentric"], result.truth.barycentric)
        np.testing.assert_array_equal(gt["identity"], instance.identity)
        assert str(gt["emotion"]) == emotion and str(gt["subject"]) == subject_id(subject)
        # the ground truth in the file reconstructs the mesh read back from disk
        corners = prior.topology.triangles[gt["triangle"]]
        surface = np.einsum("pk,pkd->pd", gt["barycentric"], gt["points"][corners])
        assert np.linalg.norm(mesh.points - surface, axis=1).max() < 1.0
        pts = read_landmarks(path.with_suffix(".gt.pts"))
        np.testing.assert_allclose(pts.points, gt["landmarks_2d"], atol=1e-3)
        np.testing.assert_array_equal(gt["annotation_2d"], result.truth.annotation_2d)
        np.testing.assert_array_equal(gt["annotation_3d"], result.truth.annotation_3d)
        np.testing.assert_array_equal(gt["annotation_visible"], result.truth.annotation_visible)
        np.testing.assert_allclose(gt["rotation"] @ gt["rotation"].T, np.eye(3), atol=1e-12)
        true_mesh = read_mesh(path.with_suffix(".gt.ply"))
        np.testing.assert_array_equal(true_mesh.points, gt["points"])
        np.testing.assert_array_equal(true_mesh.colours, gt["albedo"])
        meta = json.loads(path.with_suffix(".gt.json").read_text())
        assert meta["emotion"] == emotion and meta["vertices"] == mesh.n_points


def test_same_seed_same_files_and_subsets_reproduce(dataset, tmp_path):
    out, _, _ = dataset
    again = tmp_path / "again"
    synthesise_dataset(again, subjects=2, emotions=("sad",), seed=5, format="mixed", workers=1)
    first, second = _files(out), _files(again)
    scans = [k for k in second if k.startswith(("F001/Sad", "M001/Sad"))]
    assert len(scans) >= 10
    for name in scans:
        assert first[name] == second[name], name
    other = tmp_path / "other"
    synthesise_dataset(other, subjects=1, emotions=("sad",), seed=6, format="mixed", workers=1)
    assert _files(other)["F001/Sad/000.gt.npz"] != first["F001/Sad/000.gt.npz"]


def test_two_workers_write_the_same_files(dataset, tmp_path):
    out, _, _ = dataset
    parallel = tmp_path / "parallel"
    synthesise_dataset(
        parallel, subjects=1, emotions=("neutral", "sad"), seed=5, format="mixed", workers=2
    )
    first, second = _files(out), _files(parallel)
    for name in second:
        if name.startswith("F001/"):
            assert first[name] == second[name], name


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"subjects": 0}, "subjects"),
        ({"subjects": 1, "format": "stl"}, "format"),
        ({"subjects": 1, "emotions": ("bored",)}, "bored"),
        ({"subjects": 1, "emotions": ("sad", "sad")}, "repeat"),
        ({"subjects": 1, "seed": -1}, "seed"),
    ],
)
def test_bad_arguments(tmp_path, options, message):
    with pytest.raises(ValueError, match=message):
        synthesise_dataset(tmp_path / "x", **options)
    assert not (tmp_path / "x").exists()

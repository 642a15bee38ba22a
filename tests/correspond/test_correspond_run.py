"""End to end: synthetic scans -> correspond -> evaluate against the known truth."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from morphable.correspond.landmark_prior import LandmarkPriorConfig
from morphable.dataset import find_scans
from morphable.evaluate.correspondence import evaluate_correspondence
from morphable.geometry.closest import closest_points_on_mesh
from morphable.io import read_mesh
from morphable.pipeline.correspond import CorrespondConfig, correspond_dataset
from morphable.synth import synthesise_dataset, write_truth_landmarks


def within_subject_error(run, data) -> float:
    """Mean length of each scan's correspondence error minus its subject's mean, mm."""
    entries = json.loads((run / "correspond.json").read_text())["registered"]
    with np.load(data / "prior.npz") as prior:
        triangles = prior["triangles"].astype(np.int64)
    reg, tru = [], []
    for entry in entries:
        source = Path(entry["source"])
        with np.load(source.with_name(source.stem + ".gt.npz")) as truth:
            rotation, translation = truth["rotation"], truth["translation"]
            tru.append((truth["points"] - translation) @ rotation)
        mesh = read_mesh(run / "registered" / f"{entry['scan']}.ply")
        reg.append((mesh.points - translation) @ rotation)
    reg, tru = np.stack(reg), np.stack(tru)
    location = closest_points_on_mesh(tru.mean(axis=0), triangles, reg.mean(axis=0))
    true_at = np.einsum("nc,kncd->knd", location.barycentric, tru[:, triangles[location.triangles]])
    diff = reg - true_at
    subjects = np.array([entry["subject"] for entry in entries])
    for subject in set(subjects):
        diff[subjects == subject] -= diff[subjects == subject].mean(axis=0)
    return float(np.linalg.norm(diff, axis=2).mean())


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    root = tmp_path_factory.mktemp("corr")
    data = root / "scans"
    synthesise_dataset(data, subjects=3, emotions=("neutral", "happy"), seed=11)
    dataset = find_scans(data)
    write_truth_landmarks(dataset, root / "truth")
    return root, data, dataset


@pytest.fixture(scope="module")
def corresponded(synthetic):
    root, data, dataset = synthetic
    config = CorrespondConfig(
        landmarks_dir=root / "truth", landmark_suffix=".csv", grid_step=2.0, texture_width=128
    )
    out = root / "out"
    return out, correspond_dataset(dataset, out, config)


def test_every_scan_on_one_topology_overlaying_its_scan(synthetic, corresponded):
    _, _, dataset = synthetic
    out, result = corresponded
    assert sorted(result.registered) == sorted(s.id for s in dataset)
    reference = read_mesh(out / "reference.ply")
    for scan in dataset:
        registered = read_mesh(out / "registered" / f"{scan.id}.ply")
        assert registered.n_points == reference.n_points
        np.testing.assert_array_equal(registered.triangles, reference.triangles)
        assert registered.colours is not None and registered.texture is not None
        raw = scan.load()
        meta = json.loads((out / "registered" / f"{scan.id}.json").read_text())
        covered = np.ones(registered.n_points, bool)
        covered[meta["filled_vertices"]] = False
        hit = closest_points_on_mesh(raw.points, raw.triangles, registered.points[covered])
        assert np.median(hit.distances) < 0.05  # on the raw scan, in its own frame
        assert 0.6 < meta["vertex_coverage"] <= 1.0


def test_accuracy_against_truth(synthetic, corresponded):
    _, data, _ = synthetic
    out, _ = corresponded
    evaluation = evaluate_correspondence(out, data)
    assert evaluation.surface.mean < 0.5
    assert evaluation.correspondence.mean < 3.0
    assert set(evaluation.by_emotion) == {"neutral", "happy"}
    # plausibility beside its floor, and the tail of the error
    assert evaluation.plausibility.count == evaluation.truth_plausibility.count == 6
    assert evaluation.plausibility.worst_fold_share <= 0.01
    c = evaluation.correspondence
    assert c.p95 <= c.p99 <= c.max and 0.0 <= c.over_10mm <= c.over_5mm <= 1.0


def test_each_registration_records_its_plausibility(synthetic, corresponded):
    """Folds and spikes per registered face in its JSON; the implausible ones listed."""
    out, result = corresponded
    summary = json.loads((out / "correspond.json").read_text())
    listed = {entry["scan"] for entry in summary["implausible"]}
    assert listed == set(result.implausible)
    for scan_id in result.registered:
        meta = json.loads((out / "registered" / f"{scan_id}.json").read_text())
        record = meta["plausibility"]
        assert record["interior_edges"] > 0 and 0.0 <= record["fold_share"] <= 1.0
        assert record["plausible"] == (scan_id not in listed)


def test_bad_landmark_file_fails_one_scan_not_the_batch(synthetic, tmp_path):
    root, data, dataset = synthetic
    bad = dataset.scans[0]
    (tmp_path / "truth").mkdir()
    for scan in dataset:
        target = tmp_path / "truth" / f"{scan.id}.csv"
        target.parent.mkdir(parents=True, exist_ok=True)
        source = (root / "truth" / f"{scan.id}.csv").read_text()
        target.write_text("x,y\n1,2\n" if scan is bad else source)
    config = CorrespondConfig(
        landmarks_dir=tmp_path / "truth", landmark_suffix=".csv", grid_step=3.0, texture_width=64
    )
    result = correspond_dataset(dataset, tmp_path / "out", config)
    assert list(result.failed) == [bad.id]
    assert len(result.registered) == len(dataset) - 1
    report = json.loads((tmp_path / "out" / "correspond.json").read_text())
    assert report["failed"][0]["scan"] == bad.id


def test_nicp_refinement_improves_correspondence(synthetic, corresponded):
    root, data, dataset = synthetic
    tps_out, _ = corresponded
    config = CorrespondConfig(
        landmarks_dir=root / "truth",
        landmark_suffix=".csv",
        grid_step=2.0,
        texture_width=128,
        refine="nicp",
        # three subjects of two scans: each has four scans of others to learn from
        landmark_prior=LandmarkPriorConfig(min_training=4),
    )
    out = root / "nicp"
    correspond_dataset(dataset, out, config)
    tps = evaluate_correspondence(tps_out, data)
    nicp = evaluate_correspondence(out, data)
    assert nicp.correspondence.mean < tps.correspondence.mean
    assert nicp.surface.mean < 0.5
    reference = json.loads((out / "reference.json").read_text())
    assert reference["refine"] == "nicp" and reference["subject_flow"]
    assert reference["landmark_prior"]
    # every subject has two scans: the subject flow and the landmark prior moved all
    report = json.loads((out / "correspond.json").read_text())["registered"]
    assert all(entry["subject_flow"] and entry["landmark_prior"] for entry in report)

    alone = root / "nicp-alone"
    correspond_dataset(dataset, alone, replace(config, subject_flow=False, landmark_prior=None))
    report = json.loads((alone / "correspond.json").read_text())["registered"]
    assert not any(e["subject_flow"] or e["landmark_prior"] for e in report)
    # the flow brings a subject's two scans onto the same skin: what varies between them
    # shrinks (the shared, identity part it cannot see)
    assert within_subject_error(out, data) < within_subject_error(alone, data)

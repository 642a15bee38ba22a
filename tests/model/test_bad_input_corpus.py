"""A bad-input corpus mixed into a small good synthetic dataset, run through build_dataset.

The corpus is generated at test time (no binary test data in the repository): every
mesh format truncated and as garbage bytes, NaN coordinates, zero-area and duplicate
triangles, a missing texture, a wrong landmark count and coincident landmarks. Each bad
scan must end in ``failures.csv`` with a reason naming its file; the good scans build.
"""

from __future__ import annotations

import csv
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from morphable.correspond.config import CorrespondConfig
from morphable.dataset import find_scans
from morphable.geometry import Landmarks, TexturedMesh
from morphable.io import write_mesh
from morphable.io.landmarks import write_landmarks
from morphable.model.build import BuildConfig
from morphable.model.h5 import read_model_h5
from morphable.pipeline.build import build_dataset

#: Bad subject folder: ``BAD/<Emotion>/<case>.<ext>`` keeps the BU-4DFE layout.
BAD = "ZBAD"
FORMATS = ("obj", "ply", "wrl", "off", "stl")


@dataclass(frozen=True)
class Corpus:
    scans: Path
    config: CorrespondConfig
    good: tuple[str, ...]
    bad: dict  # scan id -> text the failure reason must contain (besides the file name)


def _truth_landmarks(scan_path: Path) -> np.ndarray:
    with np.load(scan_path.with_name(scan_path.stem + ".gt.npz")) as truth:
        return truth["landmarks_3d"]


def make_corpus(root: Path, *, seed: int = 5) -> Corpus:
    """Write the good synthetic scans and the bad ones beside them (see module docstring)."""
    from morphable.synth import synthesise_dataset
    from morphable.synth.scanner import ScannerConfig

    scans, lm = root / "scans", root / "lm"
    small = ScannerConfig(width=240, height=300, focal=490.0)
    synthesise_dataset(
        scans, subjects=3, emotions=("neutral", "happy"), seed=seed, workers=1, scanner=small
    )
    (scans / "manifest.csv").unlink()  # discover by folder layout, bad scans included
    good = find_scans(scans)
    for scan in good:
        write_landmarks(lm / f"{scan.id}.csv", Landmarks(_truth_landmarks(scan.path), "mesh"))
    donor = next(iter(good))
    mesh = donor.load()
    points = _truth_landmarks(donor.path)
    rng = np.random.default_rng(seed)
    bad: dict[str, str] = {}

    def add(case: str, suffix: str, expect: str, *, landmarks=points) -> Path:
        path = scans / BAD / "Neutral" / f"{case}.{suffix}"
        path.parent.mkdir(parents=True, exist_ok=True)
        scan_id = f"{BAD}/Neutral/{case}"
        if landmarks is not None:
            write_landmarks(lm / f"{scan_id}.csv", Landmarks(landmarks, space="mesh"))
        bad[scan_id] = expect
        return path

    for suffix in FORMATS:
        # garbage: random bytes under the format's suffix
        add(f"garbage_{suffix}", suffix, "").write_bytes(rng.bytes(4096))
        # truncated: a valid file of the format cut inside its vertex data
        path = add(f"truncated_{suffix}", suffix, "")
        write_mesh(path, mesh)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 5])
    # NaN coordinates in an otherwise valid OBJ
    path = add("nan_points", "obj", "nan")
    write_mesh(path, mesh)
    lines = path.read_text().splitlines(keepends=True)
    vertex_lines = [i for i, line in enumerate(lines) if line.startswith("v ")]
    for i in vertex_lines[::50]:
        lines[i] = "v nan nan nan\n"
    path.write_text("".join(lines))
    # every triangle collapsed to zero area
    tri = np.array(mesh.triangles)
    flat = np.column_stack([tri[:, 0], tri[:, 0], tri[:, 1]])
    write_mesh(
        add("zero_area", "obj", "zero-area"),
        TexturedMesh(
            mesh.points, flat, uv=mesh.uv, triangles_uv=mesh.triangles_uv, texture=mesh.texture
        ),
    )
    # every triangle written twice
    twice = np.concatenate([tri, tri])
    uv_twice = None if mesh.triangles_uv is None else np.concatenate([mesh.triangles_uv] * 2)
    write_mesh(
        add("duplicate_triangles", "obj", "duplicate"),
        TexturedMesh(mesh.points, twice, uv=mesh.uv, triangles_uv=uv_twice, texture=mesh.texture),
    )
    # the OBJ's material names a texture image that is not there
    path = add("missing_texture", "obj", "texture")
    write_mesh(path, mesh)
    for image in path.parent.glob("missing_texture*.png"):
        image.unlink()
    # landmark files: the wrong count, and every landmark at one point
    path = add("wrong_landmark_count", "obj", "landmarks", landmarks=points[:60])
    write_mesh(path, mesh)
    coincident = np.repeat(points[30:31], len(points), axis=0)
    path = add("coincident_landmarks", "obj", "coincident", landmarks=coincident)
    write_mesh(path, mesh)
    config = CorrespondConfig(
        landmarks_dir=lm, landmark_suffix=".csv", grid_step=4.0, texture_width=64
    )
    return Corpus(scans, config, tuple(s.id for s in good), bad)


@pytest.fixture(scope="module")
def corpus_build(tmp_path_factory):
    root = tmp_path_factory.mktemp("corpus")
    corpus = make_corpus(root)
    out = root / "out"
    result = build_dataset(
        corpus.scans, out, BuildConfig(group_by="none", evaluate=False),
        correspond_config=corpus.config,
    )
    return corpus, result, out


def test_every_bad_scan_is_recorded_with_its_file_and_reason(corpus_build):
    corpus, result, out = corpus_build
    with (out / "failures.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["scan", "stage", "reason"]
    recorded = {row["scan"]: row for row in rows}
    assert set(recorded) == set(corpus.bad)
    for scan_id, expect in corpus.bad.items():
        reason = recorded[scan_id]["reason"]
        name = scan_id.rsplit("/", 1)[1]
        assert name in reason, (scan_id, reason)  # the message names the file
        assert expect.lower() in reason.lower(), (scan_id, reason)
        assert recorded[scan_id]["stage"] == "correspond"
    assert [tuple(r.values()) for r in rows] == [tuple(f) for f in result.failures]


def test_good_scans_still_build(corpus_build):
    corpus, result, out = corpus_build
    assert result.n_faces == len(corpus.good) == 6
    assert result.n_scans == len(corpus.good) + len(corpus.bad)
    model = read_model_h5(out / "model.h5")
    assert sorted(model.sample_ids) == sorted(corpus.good)
    summary = json.loads((out / "build.json").read_text())
    assert summary["n_faces"] == 6 and summary["n_scans"] == result.n_scans
    assert {s["scan"] for s in summary["skipped"]} == set(corpus.bad)


def test_corpus_covers_every_mesh_format(corpus_build):
    corpus, _, _ = corpus_build
    for suffix in FORMATS:
        assert f"{BAD}/Neutral/garbage_{suffix}" in corpus.bad
        assert f"{BAD}/Neutral/truncated_{suffix}" in corpus.bad


def test_a_scan_broken_after_registration_is_a_build_failure(corpus_build, tmp_path):
    corpus, _, out = corpus_build
    copy = tmp_path / "corr"
    shutil.copytree(out / "correspond", copy)
    victim = corpus.good[0]
    (copy / "registered" / f"{victim}.ply").write_bytes(b"ply\nformat ascii 1.0\n")
    from morphable.model.build import build_models

    result = build_models(copy, tmp_path / "out", BuildConfig(group_by="none", evaluate=False))
    stages = {scan: stage for scan, stage, _ in result.failures}
    assert stages[victim] == "build" and result.n_faces == 5
    assert all(stages[k] == "correspond" for k in corpus.bad)
    text = (tmp_path / "out" / "failures.csv").read_text()
    assert f"{victim},build," in text


def test_landmarking_failure_supersedes_the_missing_file_it_causes():
    from morphable.model.build import failure_rows

    skipped = {
        "a": "correspondence failed: a.pts: landmark file not found",
        "b": "b.ply: no such file",
    }
    rows = failure_rows(skipped, ("c",), {"a": "no face found in a.png"})
    assert rows == (
        ("a", "landmark", "no face found in a.png"),
        ("b", "build", "b.ply: no such file"),
        ("c", "outlier", "dropped as a shape outlier (outliers.csv)"),
    )


def test_two_dask_workers_build_the_same_model_and_failures(corpus_build, tmp_path):
    pytest.importorskip("distributed")
    corpus, _, out = corpus_build
    build_dataset(
        corpus.scans,
        tmp_path,
        BuildConfig(group_by="none", evaluate=False),
        correspond_config=corpus.config,
        workers=2,
    )
    for name in ("model.h5", "failures.csv", "correspond/correspond.json"):
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes(), name
    summary = [json.loads((o / "build.json").read_text()) for o in (tmp_path, out)]
    for s in summary:
        del s["correspond_dir"]  # the only difference: where each build's folder is
    assert summary[0] == summary[1]

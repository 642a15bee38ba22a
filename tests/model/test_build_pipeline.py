"""build_models on a real (small) synthetic correspondence run: files, groups, determinism."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from morphable.correspond.config import CorrespondConfig
from morphable.dataset import find_scans
from morphable.errors import MorphableError
from morphable.io import read_mesh
from morphable.io.images import read_image
from morphable.model.build import BuildConfig, build_models, component_grid
from morphable.model.h5 import read_model_h5
from morphable.model.training import load_training_set
from morphable.pipeline.build import build_dataset
from morphable.pipeline.correspond import correspond_dataset
from morphable.transforms.similarity import Similarity


@pytest.fixture(scope="module")
def correspond_dir(tmp_path_factory) -> Path:
    """3 subjects x 3 emotions of the procedural prior, registered with 3D truth landmarks."""
    from morphable.synth import synthesise_dataset, write_truth_landmarks
    from morphable.synth.scanner import ScannerConfig

    root = tmp_path_factory.mktemp("build")
    small = ScannerConfig(width=320, height=400, focal=650.0)  # a quarter of the pixels
    synthesise_dataset(root / "scans", subjects=3, seed=11, workers=1, scanner=small)
    dataset = find_scans(root / "scans")
    write_truth_landmarks(dataset, root / "lm")
    config = CorrespondConfig(
        landmarks_dir=root / "lm", landmark_suffix=".csv", grid_step=3.0, texture_width=96
    )
    correspond_dataset(dataset, root / "corr", config)
    return root / "corr"


@pytest.fixture(scope="module")
def built(correspond_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    return build_models(correspond_dir, out), out


def test_models_are_written_in_the_aligned_frame(built, correspond_dir):
    result, out = built
    assert set(result.models) == {"mixed", "happy", "neutral", "sad"}
    assert result.n_faces == 9 and dict(result.groups) == {"happy": 3, "neutral": 3, "sad": 3}
    mixed = read_model_h5(result.models["mixed"])
    assert mixed.n_samples == 9 and mixed.shape.n_components == 8
    assert mixed.colour is not None and mixed.colour.n_components == 8
    assert sorted(set(mixed.sample_emotions)) == ["happy", "neutral", "sad"]
    reference = json.loads((correspond_dir / "reference.json").read_text())
    assert mixed.landmark_indices.tolist() == reference["landmark_vertices"]
    # the mean shape is the mean of the registered faces mapped with to_aligned (float32 file)
    aligned, seen = [], np.ones(mixed.n_points, dtype=bool)
    for scan_id in mixed.sample_ids:
        ply = correspond_dir / "registered" / f"{scan_id}.ply"
        record = json.loads(ply.with_suffix(".json").read_text())
        aligned.append(Similarity.from_dict(record["to_aligned"]).apply(read_mesh(ply).points))
        seen[record["filled_vertices"]] = False
    plain = np.mean(aligned, axis=0)
    # tangent-space mean differs from the plain mean only by per-face scale (< 1 mm here);
    # vertices some face did not observe the builder re-estimates (model.missing)
    assert np.abs(mixed.mean_mesh().points - plain)[seen].max() < 1.0
    happy = read_model_h5(out / "models" / "happy.h5")
    assert set(happy.sample_emotions) == {"happy"} and happy.n_samples == 3


def test_previews_texture_outliers_and_summary(built):
    result, out = built
    for name in ("mixed", "happy"):
        assert (out / "faces" / name / "mean.ply").is_file()
        assert (out / "faces" / name / "shape_pc01_plus3sd.ply").is_file()
    texture = read_image(out / "mean_texture.png")
    assert texture.ndim == 3 and texture.shape[1] == 96 and texture.mean() > 20
    with (out / "outliers.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 9 and [int(r["rank"]) for r in rows] == list(range(1, 10))
    scores = [float(r["shape_score"]) for r in rows]
    assert scores == sorted(scores, reverse=True)
    summary = json.loads((out / "build.json").read_text())
    assert summary["n_faces"] == 9 and summary["models"]["sad"]["n_faces"] == 3
    assert summary["emotions"] == {"happy": 3, "neutral": 3, "sad": 3}
    quality = json.loads((out / "quality.json").read_text())
    assert quality["mixed"]["shape"]["generalisation"]["n_components"] == component_grid(7)
    experiments = json.loads((out / "experiments.json").read_text())
    # per-emotion groups of 3 faces are too small to hold 3 out; the mixed model holds
    # out one face of each emotion (fig. 7.11)
    table = experiments["projection"]["table"]
    assert {row["model"] for row in table} == {"mixed"}
    assert sorted(row["emotion"] for row in table) == ["happy", "neutral", "sad"]
    assert all(0 < row["e_shape"] < 0.01 and row["n_components"] == 5 for row in table)
    assert len(experiments["emotion_separation"]["shape"]) == 8


def test_rebuild_is_byte_identical(built, correspond_dir, tmp_path):
    _, out = built
    build_models(correspond_dir, tmp_path)
    for name in ("model.h5", "models/happy.h5", "build.json", "outliers.csv", "projection.npz"):
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes(), name


def test_bad_scan_is_skipped_and_outliers_dropped(correspond_dir, tmp_path):
    copy = tmp_path / "corr"
    shutil.copytree(correspond_dir, copy)
    victim = "F002/Sad/000"
    (copy / "registered" / f"{victim}.ply").unlink()
    broken = "M001/Happy/000"
    (copy / "registered" / f"{broken}.json").write_text("{not json")
    result = build_models(
        copy,
        tmp_path / "out",
        BuildConfig(group_by="none", outlier_fraction=0.2, evaluate=False),
    )
    assert set(result.skipped) == {victim, broken}
    assert f"{victim}.ply" in result.skipped[victim]
    assert "no such file" in result.skipped[victim].lower()
    assert len(result.dropped) == 2  # ceil(0.2 * 7)
    assert set(result.models) == {"mixed"} and result.n_faces == 5
    model = read_model_h5(tmp_path / "out" / "model.h5")
    assert set(model.sample_ids).isdisjoint({victim, broken, *result.dropped})
    summary = json.loads((tmp_path / "out" / "build.json").read_text())
    assert {s["scan"] for s in summary["skipped"]} == {victim, broken}
    assert not (tmp_path / "out" / "quality.json").exists()


def test_group_by_subject_and_truncation(correspond_dir, tmp_path):
    result = build_models(
        correspond_dir, tmp_path, BuildConfig(group_by="subject", n_components=2, evaluate=False)
    )
    assert set(result.models) == {"mixed", "F001", "F002", "M001"}
    model = read_model_h5(result.models["F001"])
    assert set(model.sample_subjects) == {"F001"} and model.shape.n_components == 2


def test_unreadable_folder_raises(tmp_path):
    with pytest.raises(MorphableError, match="correspond.json"):
        build_models(tmp_path, tmp_path / "out")
    with pytest.raises(ValueError, match="group_by"):
        build_models(tmp_path, tmp_path / "out", BuildConfig(group_by="age"))


def test_build_dataset_corresponds_then_builds(correspond_dir, tmp_path):
    # the synthetic scans carry their true 2D landmarks beside them (.gt.pts): no detection
    config = CorrespondConfig(landmark_suffix=".gt.pts", grid_step=4.0, texture_width=64)
    stages = []
    result = build_dataset(
        correspond_dir.parent / "scans",
        tmp_path,
        BuildConfig(group_by="none", evaluate=False),
        correspond_config=config,
        progress=lambda stage, done, total: stages.append(stage),
    )
    assert (tmp_path / "correspond" / "correspond.json").is_file()
    assert (result.expression_model or result.models["mixed"]) == tmp_path / "model.h5"
    # a scan whose 2D landmarks fall off its surface is recorded, not built
    assert result.n_faces >= 7 and result.n_faces + len(result.skipped) == 9
    assert {"registration", "read", "models"} <= set(stages)


def test_training_set_reads_sorted_ids(correspond_dir):
    data, skipped = load_training_set(correspond_dir)
    assert list(data.ids) == sorted(data.ids) and not skipped
    assert data.shapes.shape == (9, data.triangles.max() + 1, 3)
    assert 0 <= data.colours.min() and data.colours.max() <= 1


def test_float32_build_matches_float64(built, correspond_dir, tmp_path):
    reference, out = built
    result = build_models(correspond_dir, tmp_path, BuildConfig(dtype="float32", evaluate=False))
    ref = read_model_h5(reference.models["mixed"])
    low = read_model_h5(result.models["mixed"])
    assert low.shape.n_components == ref.shape.n_components
    np.testing.assert_allclose(low.shape.mean, ref.shape.mean, atol=1e-3)  # mm, float32 file
    np.testing.assert_allclose(low.shape.variances, ref.shape.variances, rtol=1e-3)
    np.testing.assert_allclose(low.colour.variances, ref.colour.variances, rtol=1e-3)
    leading = np.abs(np.sum(low.shape.basis[:, :3] * ref.shape.basis[:, :3], axis=0))
    np.testing.assert_allclose(leading, 1.0, atol=1e-4)  # same directions (signs too)
    assert json.loads((tmp_path / "build.json").read_text())["options"]["dtype"] == "float32"
    with pytest.raises(ValueError, match="dtype"):
        build_models(correspond_dir, tmp_path / "bad", BuildConfig(dtype="float16"))


def test_expression_model_is_built_beside_the_mixed_one(built):
    import csv

    result, out = built
    assert result.expression_model == out / "model.h5"
    assert result.models["mixed"] == out / "models" / "mixed.h5"
    model = read_model_h5(out / "model.h5")
    assert model.has_expression and model.blendshape_names == ("happy", "sad")
    assert model.shape.n_components == 2  # 3 neutral faces
    assert model.expression.n_components == 6  # 6 offsets from the neutrals, and three 0s
    rows = list(csv.DictReader((out / "coefficients.csv").open()))
    assert len(rows) == 9 and {r["emotion"] for r in rows} == {"neutral", "happy", "sad"}
    assert list(rows[0])[-1] == "residual_mm" and "identity_2" in rows[0]
    assert "expression_5" in rows[0]
    assert max(float(r["residual_mm"]) for r in rows) < 1e-2  # training faces, all modes
    assert (out / "blendshapes" / "happy.ply").is_file()
    assert (out / "blendshapes" / "sad.obj").is_file()
    summary = json.loads((out / "build.json").read_text())["expression"]
    assert summary["identity_faces"] == 3 and summary["expression_faces"] == 6
    assert summary["mixed_file"] == "models/mixed.h5"


def test_no_expression_keeps_the_mixed_model_in_model_h5(correspond_dir, tmp_path):
    result = build_models(
        correspond_dir, tmp_path, BuildConfig(group_by="none", evaluate=False, expression=False)
    )
    assert result.expression_model is None and result.models["mixed"] == tmp_path / "model.h5"
    assert not read_model_h5(tmp_path / "model.h5").has_expression
    assert not (tmp_path / "coefficients.csv").exists()


def test_expression_offsets_aligned_onto_the_neutrals(correspond_dir, tmp_path):
    config = BuildConfig(group_by="none", evaluate=False, expression_align="similarity")
    build_models(correspond_dir, tmp_path, config)
    model = read_model_h5(tmp_path / "model.h5")
    assert model.expression_alignment == "similarity"
    summary = json.loads((tmp_path / "build.json").read_text())["expression"]
    assert summary["offset_alignment"] == "similarity"
    # each training scan is still reproduced: its pose is fitted with its coefficients
    rows = list(csv.DictReader((tmp_path / "coefficients.csv").open()))
    assert max(float(r["residual_mm"]) for r in rows) < 1e-2
    with pytest.raises(ValueError, match="expression_align"):
        BuildConfig(expression_align="affine")

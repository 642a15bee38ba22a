"""The model builder reads each face's unobserved vertices and handles them (issue 17)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from morphable.geometry import TexturedMesh
from morphable.io import write_mesh
from morphable.model.build import BuildConfig, build_models
from morphable.model.h5 import read_model_h5
from morphable.model.training import load_training_set
from morphable.transforms.similarity import Similarity


def _grid(n=12):
    u, v = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    index = np.arange(n * n).reshape(n, n)
    a, b, c, d = index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]
    triangles = np.concatenate(
        [
            np.stack([a.ravel(), b.ravel(), c.ravel()], 1),
            np.stack([a.ravel(), c.ravel(), d.ravel()], 1),
        ]
    )
    return np.column_stack([u.ravel(), v.ravel(), np.zeros(n * n)]) * 5.0, triangles


def _folder(root: Path, faces, colours, holes) -> Path:
    """A correspondence folder of ``faces`` (k, N, 3) with ``holes`` (per face, vertex
    indices) recorded as unobserved and garbage in their place."""
    points, triangles = _grid()
    (root / "registered").mkdir(parents=True)
    write_mesh(root / "reference.ply", TexturedMesh(faces.mean(0), triangles))
    (root / "reference.json").write_text(json.dumps({"landmark_vertices": [0, 5, 77]}))
    records = []
    for i, (face, rgb, hole) in enumerate(zip(faces, colours, holes, strict=True)):
        scan = f"S{i:02d}"
        face, rgb = face.copy(), rgb.copy()
        face[hole] += 40.0  # what a bad fill would leave
        rgb[hole] = 0.0
        mesh = TexturedMesh(face, triangles, colours=np.rint(rgb * 255).astype(np.uint8))
        write_mesh(root / "registered" / f"{scan}.ply", mesh)
        record = {"scan": scan, "subject": scan, "emotion": ["neutral", "happy"][i % 2]}
        meta = {**record, "to_aligned": Similarity.identity().to_dict()}
        (root / "registered" / f"{scan}.json").write_text(
            json.dumps({**meta, "filled_vertices": [int(h) for h in hole]})
        )
        records.append(record)
    (root / "correspond.json").write_text(json.dumps({"registered": records, "failed": []}))
    return root


def _population(rng, k=16):
    points, _ = _grid()
    modes = rng.normal(size=(3, *points.shape)) * [1.0, 1.0, 4.0]
    faces = points + np.einsum("km,mnd->knd", rng.normal(size=(k, 3)), modes)
    colours = np.clip(0.5 + 0.05 * (faces - points), 0, 1)
    return faces, colours


def test_unobserved_vertices_are_re_estimated_and_the_method_recorded(tmp_path):
    rng = np.random.default_rng(0)
    faces, colours = _population(rng)
    n = faces.shape[1]
    holes = [rng.choice(n, 20, replace=False) for _ in faces]
    folder = _folder(tmp_path / "corr", faces, colours, holes)
    data, _ = load_training_set(folder)
    assert (~data.observed).sum() == 20 * len(faces)
    build_models(folder, tmp_path / "kept", BuildConfig(evaluate=False, group_by="none"))
    kept = json.loads((tmp_path / "kept" / "build.json").read_text())["missing_data"]
    assert kept["method"].startswith("kept") and kept["unobserved_vertex_fraction"] > 0
    build_models(
        folder, tmp_path / "out", BuildConfig(evaluate=False, group_by="none", missing="reestimate")
    )
    summary = json.loads((tmp_path / "out" / "build.json").read_text())
    record = summary["missing_data"]
    assert record["method"].startswith("leave-one-out Gaussian posterior")
    assert record["shape"]["n_iter"] >= 1
    model = read_model_h5(tmp_path / "out" / "model.h5")
    # the model's mean is the faces' mean: the garbage (+40 mm) did not reach it
    # (float32 on disk; the 3-mode population is re-estimated from a +40 mm first guess
    # to within 0.25 mm in 10 rounds)
    mean = model.shape.mean.reshape(-1, 3)
    assert np.abs(mean - faces.mean(0)).max() < 0.25


def test_without_unobserved_vertices_the_build_is_the_plain_one(tmp_path):
    rng = np.random.default_rng(1)
    faces, colours = _population(rng)
    folder = _folder(tmp_path / "corr", faces, colours, [np.array([], int)] * len(faces))
    data, _ = load_training_set(folder)
    assert data.observed is None
    build_models(folder, tmp_path / "out", BuildConfig(evaluate=False, group_by="none"))
    assert "missing_data" not in json.loads((tmp_path / "out" / "build.json").read_text())

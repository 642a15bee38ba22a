"""A re-run leaves registered meshes that did not change alone (issue 20: a cached
build re-run spent its time re-encoding every registered texture)."""

from __future__ import annotations

import json
import os

import numpy as np

from morphable.correspond.dense import Registration
from morphable.correspond.reference import build_reference
from morphable.io import read_mesh
from morphable.pipeline.correspond import write_registration
from morphable.transforms.similarity import Similarity


def _landmarks():
    t = np.linspace(-np.pi * 0.9, -np.pi * 0.1, 17)
    jaw = np.stack([70 * np.cos(t), 60 * np.sin(t)], 1)
    brows = np.stack([np.linspace(-60, 60, 10), 40 + np.zeros(10)], 1)
    inner = np.random.default_rng(0).uniform([-40, -40], [40, 30], (41, 2))
    return np.concatenate([jaw, brows, inner])


def _registration(reference, shift=0.0):
    n = reference.n_points
    rng = np.random.default_rng(1)
    return Registration(
        points=np.c_[reference.uv_mm, np.zeros(n)] + shift,
        colours=rng.uniform(size=(n, 3)),
        texture=rng.integers(0, 255, size=(16, 16, 3), dtype=np.uint8),
        covered=np.ones(n, dtype=bool),
        texture_coverage=1.0,
        to_aligned=Similarity(np.eye(3), 1.0, np.zeros(3)),
    )


RECORD = {
    "scan": "S1/Neutral/000",
    "subject": "S1",
    "emotion": "neutral",
    "source": "S1/Neutral/000.obj",
    "procrustes_distance_mm": 1.0,
    "missing_landmarks": [],
    "landmarks": {"file": "S1/Neutral/000.pts"},
    "unobserved_method": "none",
    "subject_flow": False,
    "landmark_prior": False,
    "plausibility": {"folds": 0, "spikes": 0, "plausible": True},
}


def test_unchanged_registration_is_not_rewritten_a_changed_one_is(tmp_path):
    reference = build_reference(_landmarks(), step=8.0)
    write_registration(tmp_path, _registration(reference), reference, RECORD)
    ply = tmp_path / "registered" / "S1" / "Neutral" / "000.ply"
    png = ply.with_suffix(".png")
    old = 10**9  # 2001: any rewrite moves the times on
    for path in (ply, png):
        os.utime(path, ns=(old, old))
    write_registration(tmp_path, _registration(reference), reference, RECORD)
    assert ply.stat().st_mtime_ns == old and png.stat().st_mtime_ns == old
    assert json.loads(ply.with_suffix(".json").read_text())["content_sha256"]

    write_registration(tmp_path, _registration(reference, shift=1.0), reference, RECORD)
    assert ply.stat().st_mtime_ns != old
    np.testing.assert_allclose(read_mesh(ply).points[:, 2], 1.0)

    png.unlink()  # a missing texture is written again
    write_registration(tmp_path, _registration(reference, shift=1.0), reference, RECORD)
    assert png.is_file()

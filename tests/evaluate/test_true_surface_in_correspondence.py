"""true_surface_in_correspondence on a fabricated run: the truth is given in each scan's
own frame, and a registration minus it is the correspondence error evaluate_correspondence
measures."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from morphable.errors import MorphableError
from morphable.evaluate.correspondence import (
    evaluate_correspondence,
    true_surface_in_correspondence,
)
from morphable.geometry import TexturedMesh
from morphable.io import write_mesh


def _run(tmp_path, grid, offsets):
    """Three posed scans of one true face; registration k is the truth moved by
    ``offsets[k]`` (canonical frame, mm)."""
    points, tris = grid
    rng = np.random.default_rng(1)
    truth, run = tmp_path / "truth", tmp_path / "run"
    truth.mkdir()
    np.savez(truth / "prior.npz", triangles=tris, landmarks=rng.choice(len(points), 68))
    registered, posed = [], {}
    for k, offset in enumerate(offsets):
        scan_id = f"S{k}/Neutral/000"
        source = truth / f"{scan_id}.obj"
        source.parent.mkdir(parents=True)
        rotation = Rotation.from_rotvec(rng.normal(scale=0.3, size=3)).as_matrix()
        translation = rng.normal(scale=50.0, size=3)
        true_points = points @ rotation.T + translation  # scan = R canonical + t
        np.savez(
            source.with_name("000.gt.npz"),
            points=true_points,
            rotation=rotation,
            translation=translation,
        )
        moved = (points + offset) @ rotation.T + translation
        write_mesh(run / "registered" / f"{scan_id}.ply", TexturedMesh(moved, tris))
        registered.append({"scan": scan_id, "source": str(source), "emotion": "neutral"})
        posed[scan_id] = (true_points, moved)
    (run / "correspond.json").write_text(json.dumps({"registered": registered, "failed": []}))
    return run, truth, posed


def test_the_truth_is_in_each_scan_frame(tmp_path, grid):
    # offsets along z that average to zero: each reference vertex's true location is
    # the prior vertex itself, so the truth is the posed true mesh
    run, truth, posed = _run(tmp_path, grid, [np.array([0, 0, z]) for z in (-0.4, 0.0, 0.4)])
    surface = true_surface_in_correspondence(run, truth)
    assert list(surface) == list(posed)
    for scan_id, (true_points, _) in posed.items():
        assert surface[scan_id].shape == true_points.shape
        np.testing.assert_allclose(surface[scan_id], true_points, atol=1e-6)


def test_registration_minus_truth_is_the_correspondence_error(tmp_path, grid):
    offsets = [np.array([0.3, -0.2, 0.5]), np.array([0.0, 0.1, 1.0]), np.array([-0.6, 0, 0])]
    run, truth, posed = _run(tmp_path, grid, offsets)
    surface = true_surface_in_correspondence(run, truth)
    evaluation = evaluate_correspondence(run, truth)
    for scan_id, (_, registration) in posed.items():
        error = np.linalg.norm(registration - surface[scan_id], axis=1).mean()
        expected = evaluation.per_scan[scan_id]["correspondence_error_mean_mm"]
        assert error == pytest.approx(expected, rel=1e-9)
        assert error > 0.1  # the offsets are not lost


def test_missing_truth_names_the_file(tmp_path, grid):
    run, truth, _ = _run(tmp_path, grid, [np.zeros(3)] * 2)
    (truth / "S1/Neutral/000.gt.npz").unlink()
    with pytest.raises(MorphableError, match="000.gt.npz"):
        true_surface_in_correspondence(run, truth)

"""evaluate_correspondence on a fabricated run: its progress ends at its total, and it
gives the per-vertex errors the report's heat map draws."""

from __future__ import annotations

import json

import numpy as np

from morphable.evaluate.correspondence import OTHER_REGION, REGIONS, evaluate_correspondence
from morphable.geometry import TexturedMesh
from morphable.io import write_mesh


def test_progress_ends_at_its_total_and_vertex_errors_are_given(tmp_path, grid):
    points, tris = grid
    rng = np.random.default_rng(0)
    truth, run = tmp_path / "truth", tmp_path / "run"
    truth.mkdir()
    np.savez(truth / "prior.npz", triangles=tris, landmarks=rng.choice(len(points), 68))
    registered = []
    for k in range(3):
        scan_id = f"S{k}/Neutral/000"
        source = truth / f"{scan_id}.obj"
        source.parent.mkdir(parents=True)
        np.savez(
            source.with_name("000.gt.npz"),
            points=points,
            rotation=np.eye(3),
            translation=np.zeros(3),
        )
        offset = np.array([0.0, 0.0, 0.5 * (k + 1)])  # k-th scan 0.5 (k + 1) mm off
        write_mesh(run / "registered" / f"{scan_id}.ply", TexturedMesh(points + offset, tris))
        registered.append({"scan": scan_id, "source": str(source), "emotion": "neutral"})
    (run / "correspond.json").write_text(json.dumps({"registered": registered, "failed": []}))

    calls = []
    result = evaluate_correspondence(run, truth, progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (3, 3)  # the bar ends full (it stopped at half before)
    assert [d for d, _ in calls] == [1, 2, 3]
    assert result.vertex_error.shape == (len(points),)
    # a flat offset along z: every vertex's mean error lies within the scans' offsets
    assert np.all(result.vertex_error <= 1.5 + 1e-6)
    assert set(result.vertex_region) <= {*REGIONS, OTHER_REGION}

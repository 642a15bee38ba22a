"""The landmark stage's per-scan files (landmarks/run.py owns them): round trips."""

from __future__ import annotations

import numpy as np

from morphable.geometry.landmarks import Landmarks
from morphable.io.landmarks import write_landmarks
from morphable.landmarks.orientation import ScanFrame, write_frame
from morphable.landmarks.run import (
    MeshLandmarking,
    landmark_files,
    read_mesh_landmarks,
    read_scan_landmarks,
    remove_derived,
    write_mesh_landmarks,
)
from morphable.landmarks.schemes import landmark_names


def _result(rng, n=68) -> MeshLandmarking:
    points = rng.normal(0, 30.0, (n, 3))
    status = tuple("off_surface" if i in (3, 40) else "ok" for i in range(n))
    return MeshLandmarking(
        Landmarks(rng.uniform(0, 200, (n, 2)), "image"),
        Landmarks(points, "mesh"),
        rng.integers(0, 500, n),
        rng.dirichlet(np.ones(3), n),
        np.full(n, -1, dtype=np.int64),
        status,
        "render",
        0.9,
        distance_px=np.where(np.array(status) == "ok", 0.0, 4.5),
    )


def test_mesh_csv_round_trip(rng, tmp_path):
    result = _result(rng)
    path = write_mesh_landmarks(tmp_path / "s.mesh.csv", result)
    back = read_mesh_landmarks(path)
    assert back.space == "mesh" and back.n_points == 68
    np.testing.assert_array_equal(back.points, result.mesh_landmarks.points)  # repr floats
    header = path.read_text().splitlines()[0].split(",")
    assert header[:5] == ["index", "name", "x", "y", "z"] and "surface_px" in header
    assert path.read_text().splitlines()[1].split(",")[1] == landmark_names(68)[0]
    # written again from what was read, the file is the same
    again = MeshLandmarking(
        None,
        back,
        result.triangle,
        result.barycentric,
        result.vertex,
        result.status,
        result.source,
        distance_px=result.distance_px,
    )
    assert write_mesh_landmarks(tmp_path / "t.mesh.csv", again).read_bytes() == path.read_bytes()


def test_a_scans_files_read_back_as_its_outcome(rng, tmp_path):
    result = _result(rng)
    paths = landmark_files(tmp_path, "F001/Happy/000")
    assert paths["pts"] == tmp_path / "F001" / "Happy" / "000.pts"
    paths["pts"].parent.mkdir(parents=True)
    write_landmarks(paths["pts"], result.texture_landmarks)
    write_mesh_landmarks(paths["mesh"], result)
    frame = ScanFrame("cm", 10.0, (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), "given", "given")
    write_frame(
        paths["frame"], frame, source="render", score=0.9, scheme=68, coordinates="mm, scan frame"
    )
    outcome = read_scan_landmarks("F001/Happy/000", paths)
    assert outcome.ok and outcome.source == "render" and outcome.unit == "cm"
    assert outcome.status == result.status and outcome.n_off_surface == 2
    assert outcome.distance_px == tuple(float(v) for v in result.distance_px)
    np.testing.assert_allclose(
        outcome.texture_landmarks.points, result.texture_landmarks.points, atol=1e-3
    )
    remove_derived(paths)
    assert paths["pts"].is_file() and not paths["mesh"].exists() and not paths["frame"].exists()
    assert read_scan_landmarks("F001/Happy/000", paths).mesh_landmarks is None

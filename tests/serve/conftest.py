"""Fixtures of the ``morphable serve`` tests: a small served folder and a running server."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from serve_helpers import NO_PTS, SCANS


def _front(mesh, depth_mm: float = 45.0):
    """The front ``depth_mm`` of a head (a face-sized mesh): points, triangles re-indexed."""
    keep = mesh.points[:, 2] >= mesh.points[:, 2].max() - depth_mm
    triangles = mesh.triangles[keep[mesh.triangles].all(axis=1)]
    used = np.unique(triangles)
    index = np.full(mesh.n_points, -1)
    index[used] = np.arange(len(used))
    return mesh.points[used], index[triangles]


def _model_faces(points, rng, k: int = 8):
    """``k`` faces on ``points``: smooth random deformations and colours."""
    centre = points.mean(axis=0)
    span = np.ptp(points, axis=0)
    u = (points - centre) / span  # about [-0.5, 0.5]
    shapes, colours = [], []
    base = np.array([0.75, 0.55, 0.45])
    for _ in range(k):
        a = rng.normal(size=(3, 3)) * 0.08
        shapes.append(points + (u @ a.T + 0.05 * rng.normal(size=3) * u**2) * span)
        tint = base + rng.normal(size=3) * 0.06 + 0.1 * rng.normal() * u[:, :1]
        colours.append(np.clip(np.broadcast_to(tint, points.shape), 0, 1))
    return np.stack(shapes), np.stack(colours)


@pytest.fixture(scope="session")
def served(tmp_path_factory) -> Path:
    """A folder with three synthetic scans (two with 112-point .pts), models and bad files.

    Layout::

        scans/F001/Happy/000.obj (+ .png texture, .pts), F001/Neutral/000.obj (+ .pts),
        scans/M001/Neutral/000.obj (no .pts)
        build/model.h5 (labels neutral/happy), build/models/{neutral,happy}.h5
        plain.h5 (no emotion labels), bad/broken.obj, bad/not_a_model.h5
    """
    from morphable.io import read_mesh
    from morphable.io.landmarks import read_landmarks, write_landmarks
    from morphable.landmarks.schemes import propose_112
    from morphable.model.h5 import write_model_h5
    from morphable.model.model import build_model
    from morphable.synth import synthesise_dataset
    from morphable.synth.scanner import ScannerConfig

    root = tmp_path_factory.mktemp("served")
    small = ScannerConfig(width=240, height=300, focal=490.0)
    synthesise_dataset(
        root / "scans", subjects=2, emotions=("neutral", "happy"), seed=4, workers=1,
        scanner=small,
    )  # fmt: skip
    (root / "scans" / "M001" / "Happy").rename(root / "M001-Happy-unused")
    shutil.rmtree(root / "M001-Happy-unused")
    manifest = root / "scans" / "manifest.csv"
    if manifest.exists():
        manifest.unlink()  # the BU-4DFE layout is found from the folders
    for scan_id in SCANS:
        truth = root / "scans" / f"{scan_id}.gt.pts"
        if scan_id != NO_PTS:
            write_landmarks(root / "scans" / f"{scan_id}.pts", propose_112(read_landmarks(truth)))

    rng = np.random.default_rng(7)
    points, triangles = _front(read_mesh(root / "scans" / "F001" / "Neutral" / "000.gt.ply"))
    shapes, colours = _model_faces(points, rng)
    emotions = ["neutral", "happy"] * (len(shapes) // 2)
    common = dict(triangles=triangles, tangent=False)
    write_model_h5(
        root / "build" / "model.h5",
        build_model(shapes, colours, sample_emotions=emotions, **common),
        build_time="2026-01-01T00:00:00+00:00",
    )
    for emotion in ("neutral", "happy"):
        pick = [i for i, e in enumerate(emotions) if e == emotion]
        write_model_h5(
            root / "build" / "models" / f"{emotion}.h5",
            build_model(shapes[pick], colours[pick], sample_emotions=[emotion] * len(pick),
                        **common),
            build_time="2026-01-01T00:00:00+00:00",
        )  # fmt: skip
    write_model_h5(root / "plain.h5", build_model(shapes, colours, **common))
    (root / "bad").mkdir()
    (root / "bad" / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")
    (root / "bad" / "not_a_model.h5").write_bytes(b"this is not HDF5\n")
    return root


@pytest.fixture
def served_copy(served, tmp_path) -> Path:
    """A private copy of :func:`served` (for tests that write)."""
    target = tmp_path / "served"
    shutil.copytree(served, target, symlinks=True)
    return target


@pytest.fixture
def server_for():
    """``server_for(root, **options)`` starts a server on 127.0.0.1 (ephemeral port).

    ``options`` go to :func:`morphable.serve.start_in_thread` (``landmarks=DIR``); all
    the servers stop after the test.
    """
    from morphable.serve import start_in_thread

    servers = []

    def start(root: Path, **options) -> str:
        server, url = start_in_thread(root, **options)
        servers.append(server)
        return url

    yield start
    for server in servers:
        server.shutdown()
        server.server_close()

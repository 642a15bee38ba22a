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


def _expression_faces(points, rng, n_subjects: int = 5):
    """Neutral, happy and sad faces of ``n_subjects`` subjects on ``points``.

    Returns shapes (3 n, N, 3) mm, colours, subjects and emotions. Happy lifts and widens
    the lower half (a smile-like smooth field of up to ~6 mm), sad lowers it and pushes it
    back; each subject's expression varies by ±20 % and a small smooth field of its own.
    """
    neutral, colours = _model_faces(points, rng, n_subjects)
    centre = points.mean(axis=0)
    span = np.ptp(points, axis=0)
    u = (points - centre) / span
    lower = np.clip(-u[:, 1:2] * 2.0 + 0.2, 0.0, None)  # 0 above, growing below the middle
    fields = {
        "happy": np.concatenate([6.0 * u[:, :1], 4.0 + 0 * u[:, :1], 2.0 + 0 * u[:, :1]], 1)
        * lower,
        "sad": np.concatenate([-2.0 * u[:, :1], -4.0 + 0 * u[:, :1], -3.0 + 0 * u[:, :1]], 1)
        * lower,
    }
    shapes, cols, subjects, emotions = [], [], [], []
    for s in range(n_subjects):
        for emotion in ("neutral", "happy", "sad"):
            face = neutral[s].copy()
            if emotion != "neutral":
                own = (u @ rng.normal(size=(3, 3)).T) * 0.6
                face = face + fields[emotion] * (1.0 + 0.2 * rng.normal()) + own * lower
            shapes.append(face)
            cols.append(colours[s])
            subjects.append(f"S{s + 1}")
            emotions.append(emotion)
    return np.stack(shapes), np.stack(cols), subjects, emotions


@pytest.fixture(scope="session")
def served(tmp_path_factory) -> Path:
    """A folder with three synthetic scans (two with 112-point .pts), models and bad files.

    Layout::

        scans/F001/Happy/000.obj (+ .png texture, .pts), F001/Neutral/000.obj (+ .pts),
        scans/M001/Neutral/000.obj (no .pts)
        build/model.h5 (labels neutral/happy), build/models/{neutral,happy}.h5
        expr/model.h5 (identity + expression, blendshapes happy and sad),
        expr/coefficients.csv, expr/models/happy.h5 (single-emotion, as build writes)
        plain.h5 (no emotion labels), bad/broken.obj, bad/not_a_model.h5
    """
    from morphable.io import read_mesh
    from morphable.io.landmarks import read_landmarks, write_landmarks
    from morphable.landmarks.schemes import propose_112
    from morphable.model.coefficients import write_coefficients_csv
    from morphable.model.expression import build_expression_model, training_coefficients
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
    shapes, colours, subjects, emotions = _expression_faces(points, rng)
    ids = [f"{s}/{e}" for s, e in zip(subjects, emotions, strict=True)]
    built = build_expression_model(shapes, colours, triangles, subjects, emotions,
                                   tangent=False, sample_ids=ids)  # fmt: skip
    write_model_h5(root / "expr" / "model.h5", built.model)
    write_coefficients_csv(
        root / "expr" / "coefficients.csv",
        training_coefficients(built.model, shapes, ids, subjects, emotions),
    )
    happy = [i for i, e in enumerate(emotions) if e == "happy"]
    write_model_h5(
        root / "expr" / "models" / "happy.h5",
        build_model(shapes[happy], colours[happy], sample_emotions=["happy"] * len(happy),
                    **common),
    )  # fmt: skip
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

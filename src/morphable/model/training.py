"""The registered faces of a correspondence folder as a training set (:class:`TrainingSet`).

Each registered face is ``registered/<id>.ply`` (points in the scan's own frame,
per-vertex colours, texture in the reference UV layout as ``<id>.png``) with
``registered/<id>.json`` holding ``to_aligned``; the training shape is
``to_aligned.apply(ply.points)`` (mm, aligned frame), its colour the per-vertex colours /
255. The folder is read through its owner, :mod:`morphable.correspond.folder`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphable.correspond.folder import (
    CorrespondFolder,
    read_reference,
    read_reference_mesh,
    read_registered,
    read_registered_mesh,
    read_summary,
)
from morphable.errors import MorphableError

__all__ = ["CORRESPONDENCE_FAILED", "FACE_DTYPES", "TrainingSet", "load_training_set"]


@dataclass(frozen=True, eq=False)
class TrainingSet:
    """Registered faces read from a correspondence folder, sorted by scan id.

    Attributes
    ----------
    ids, subjects, emotions : tuple of str
        Per face.
    shapes : (k, N, 3) float64
        mm, aligned frame.
    colours : (k, N, 3) float64 in [0, 1]
        Per-vertex RGB.
    triangles : (M, 3) int64
        Reference topology.
    landmark_indices : (L,) int64
        Reference vertex nearest to each mean landmark.
    texture_uv : (N, 2) float64 or None
        Reference texture coordinates (from ``reference.ply``).
    texture_paths : tuple of (Path or None)
        Each face's texture image in the reference layout.
    observed : (k, N) bool or None
        Vertices each face observed (the rest were predicted by correspondence:
        ``filled_vertices`` of ``registered/<id>.json``); None when all were observed.
    """

    ids: tuple[str, ...]
    subjects: tuple[str, ...]
    emotions: tuple[str, ...]
    shapes: np.ndarray
    colours: np.ndarray
    triangles: np.ndarray
    landmark_indices: np.ndarray
    texture_uv: np.ndarray | None
    texture_paths: tuple[Path | None, ...]
    observed: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def subset(self, indices: np.ndarray) -> TrainingSet:
        """The faces at ``indices`` (in that order)."""
        idx = np.asarray(indices, dtype=np.int64)
        pick = [int(i) for i in idx]
        return TrainingSet(
            tuple(self.ids[i] for i in pick),
            tuple(self.subjects[i] for i in pick),
            tuple(self.emotions[i] for i in pick),
            self.shapes[idx],
            self.colours[idx],
            self.triangles,
            self.landmark_indices,
            self.texture_uv,
            tuple(self.texture_paths[i] for i in pick),
            None if self.observed is None else self.observed[idx],
        )


#: Prefix of the skip reasons :func:`load_training_set` gives scans correspondence failed on.
CORRESPONDENCE_FAILED = "correspondence failed: "
#: Precisions the faces can be held in (``morphable build --dtype``).
FACE_DTYPES = ("float64", "float32")


def _load_face(folder: CorrespondFolder, scan_id: str, n_points: int):
    """One registered face: aligned points (mm), colours in [0, 1], its texture file or
    None, and its unobserved vertices."""
    record = read_registered(folder, scan_id)
    ply = folder.registered_mesh(scan_id)
    mesh = read_registered_mesh(folder, scan_id)
    if mesh.n_points != n_points:
        raise MorphableError(f"{ply}: {mesh.n_points} vertices, the reference has {n_points}")
    if mesh.colours is None:
        raise MorphableError(f"{ply}: no per-vertex colours")
    aligned = record.to_aligned.apply(mesh.points)
    if not np.isfinite(aligned).all():
        raise MorphableError(f"{ply}: non-finite aligned points")
    texture = folder.registered_texture(scan_id)
    unobserved = record.filled_vertices
    if unobserved.size and (unobserved.min() < 0 or unobserved.max() >= n_points):
        raise MorphableError(f"{folder.registered_record(scan_id)}: filled_vertices out of range")
    colours = mesh.colours.astype(np.float64) / 255.0
    return aligned, colours, texture if texture.is_file() else None, unobserved


def load_training_set(
    correspond_dir: Path,
    *,
    progress: Callable[[str, int, int], None] | None = None,
    dtype: str = "float64",
) -> tuple[TrainingSet, dict[str, str]]:
    """Read every registered face of a correspondence folder (module docstring).

    The faces go straight into two preallocated ``(k, N, 3)`` arrays of ``dtype``
    (``"float64"`` or ``"float32"``, half the memory); nothing else holds them.

    Returns
    -------
    training : TrainingSet
    skipped : dict of str to str
        Scan id -> reason, for scans correspondence failed on and for registered scans
        whose files are missing or bad.

    Raises
    ------
    MorphableError
        ``correspond.json``, ``reference.json`` or ``reference.ply`` is missing or bad,
        or fewer than two faces could be read.
    """
    folder = CorrespondFolder(Path(correspond_dir))
    summary = read_summary(folder)
    landmarks = read_reference(folder).landmark_vertices
    ref_mesh = read_reference_mesh(folder)
    records = sorted(summary.registered, key=lambda r: r["scan"])
    n = ref_mesh.n_points
    skipped = {k: f"{CORRESPONDENCE_FAILED}{v}" for k, v in summary.failed.items()}
    ids, subjects, emotions, textures, unobserved = [], [], [], [], []
    shapes = np.empty((len(records), n, 3), dtype=_face_dtype(dtype))
    colours = np.empty_like(shapes)
    for done, record in enumerate(records, start=1):
        scan_id = str(record["scan"])
        try:
            points, rgb, texture, holes = _load_face(folder, scan_id, n)
        except (MorphableError, ValueError) as error:  # FormatError is both
            skipped[scan_id] = str(error)
        else:
            shapes[len(ids)] = points
            colours[len(ids)] = rgb
            ids.append(scan_id)
            subjects.append(str(record.get("subject", "unknown")))
            emotions.append(str(record.get("emotion", "unknown")))
            textures.append(texture)
            unobserved.append(holes)
        if progress is not None:
            progress("read", done, len(records))
    if len(ids) < 2:
        raise MorphableError(
            f"{folder}: need at least 2 readable registered faces, have {len(ids)}"
        )
    uv = ref_mesh.per_vertex_uv() if ref_mesh.uv is not None else None
    observed = None
    if any(len(h) for h in unobserved):
        observed = np.ones((len(ids), n), dtype=bool)
        for row, holes in enumerate(unobserved):
            observed[row, holes] = False
    training = TrainingSet(
        tuple(ids),
        tuple(subjects),
        tuple(emotions),
        shapes[: len(ids)],  # a view: the unused rows of failed faces are never touched
        colours[: len(ids)],
        ref_mesh.triangles,
        landmarks,
        uv,
        tuple(textures),
        observed,
    )
    return training, dict(sorted(skipped.items()))


def _face_dtype(dtype: str) -> np.dtype:
    if str(dtype) not in FACE_DTYPES:
        raise ValueError(f"dtype must be one of {FACE_DTYPES}, got {dtype!r}")
    return np.dtype(dtype)

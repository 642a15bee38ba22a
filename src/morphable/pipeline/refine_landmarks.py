"""The landmark refinement stage (issue 18): landmarks checked against a shape model of a
first correspondence and replaced where they disagree, for a second correspondence.

:func:`refine_dataset_landmarks` reads a correspondence folder and, for every registered
scan, fits a shape model of the *other* subjects' registrations to the scan's surface
(:mod:`morphable.correspond.model_landmarks`: closest points only, so the landmarks do
not vote on their own check); each landmark that came from an image and lies farther than
the threshold from the fitted model's landmark vertex is replaced by that prediction.
Hand corrections (source ``manual``), points off the surface (missing) and 3D landmark
files (taken as given, issue 17) are never replaced.

Files, under ``out``:

``<scan id><base>.mesh.csv`` (+ ``<scan id><base>.frame.json`` copied)
    The scan's landmarks as correspondence reads them (``<base>`` is the landmark suffix
    without ``.pts``, e.g. ``.annot`` for ``.annot.pts``): the landmark stage's format
    (:func:`~morphable.io.landmarks.write_mesh_csv`, mm, scan frame), each replaced
    point with source ``model``. A scan that was not registered (or not refined) gets
    copies of its own landmark files instead, so the second correspondence finds every
    scan's landmarks here.
``landmarks_refined.csv``
    One row per landmark of every refined scan, largest disagreement first: ``scan,
    landmark, distance_mm`` (from the prediction; empty for a missing point, listed
    last), ``replaced, source, status, residual_mm`` (the fit's median closest-point
    distance).
"""

from __future__ import annotations

import csv
import io
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from morphable.correspond.config import CorrespondConfig
from morphable.correspond.folder import (
    read_reference,
    read_registered,
    read_registered_mesh,
    read_summary,
)
from morphable.correspond.inputs import (
    STATUS_GIVEN,
    landmark_path,
    mesh_landmark_path,
    scan_landmarks,
    scan_unit_scale,
)
from morphable.correspond.model_landmarks import (
    DEFAULT_THRESHOLD_MM,
    check_landmarks,
    fit_to_surface,
    shape_basis,
)
from morphable.dataset import Dataset
from morphable.errors import MorphableError
from morphable.geometry import Landmarks
from morphable.geometry.closest import closest_points_on_mesh
from morphable.io.atomic import atomic_write
from morphable.io.landmarks import write_mesh_csv
from morphable.pipeline.items import scaled_mesh

__all__ = ["RefinedLandmarks", "refine_dataset_landmarks", "refined_config"]

#: the shape model's components (at most; fewer with fewer training faces)
N_COMPONENTS = 30
#: training faces of each subject's model (evenly chosen among the others), as the
#: correspondence's completion caps its population model
MAX_TRAINING = 200
#: the report's file name
REPORT = "landmarks_refined.csv"
#: the source of a replaced landmark
SOURCE_MODEL = "model"
_FRAME_JSON = ".frame.json"


@dataclass(frozen=True)
class RefinedLandmarks:
    """What :func:`refine_dataset_landmarks` did.

    Attributes
    ----------
    landmarks_dir : Path
        Where the second correspondence finds every scan's landmarks.
    replaced : mapping
        Scan id -> the indices of its replaced landmarks (refined scans only).
    skipped : mapping
        Scan id -> why it was not refined (its landmarks were copied unchanged).
    report : Path
        ``landmarks_refined.csv``.
    """

    landmarks_dir: Path
    replaced: dict[str, tuple[int, ...]] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    report: Path | None = None

    @property
    def n_replaced(self) -> int:
        """Landmarks replaced over all scans."""
        return sum(len(v) for v in self.replaced.values())


def refined_config(config: CorrespondConfig, refined: RefinedLandmarks) -> CorrespondConfig:
    """``config`` reading the landmarks from the refined folder."""
    return replace(config, landmarks_dir=refined.landmarks_dir)


def _sidecars(pts: Path) -> tuple[Path, Path]:
    """The landmark stage's ``.mesh.csv`` and ``.frame.json`` beside a ``.pts`` file."""
    return mesh_landmark_path(pts), pts.with_name(pts.name[: -len(".pts")] + _FRAME_JSON)


def _copy_landmarks(scan, config: CorrespondConfig, out: Path) -> None:
    """Copy a scan's own landmark files (the file, its ``.mesh.csv`` and ``.frame.json``)
    into ``out`` under the names correspondence looks for, times kept (which is newer
    decides whether the ``.mesh.csv`` is current)."""
    source = landmark_path(scan, config)
    target = out / (scan.id + config.landmark_suffix)
    for src, dst in zip((source, *_sidecars(source)), (target, *_sidecars(target)), strict=True):
        if src.is_file():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
        else:  # an earlier round's refined file must not stand in for the scan's own
            dst.unlink(missing_ok=True)


def _training(ids: list[str], subjects: np.ndarray, subject: str) -> list[int]:
    others = np.flatnonzero(subjects != subject)
    if len(others) > MAX_TRAINING:
        others = others[np.linspace(0, len(others) - 1, MAX_TRAINING).astype(int)]
    return others.tolist()


def _check_scan(scan, record, aligned_face, basis, landmark_vertices, config, threshold_mm):
    """One scan's landmarks, the model fitted to it and the check of the first by the second."""
    mesh = scaled_mesh(scan.load(), scan_unit_scale(landmark_path(scan, config)))
    found = scan_landmarks(scan, mesh, config)
    tree = cKDTree(mesh.points)  # one tree over the scan for the fit and the prediction
    observed = np.ones(len(basis.mean), dtype=bool)
    observed[record.filled_vertices] = False
    start = np.tensordot(basis.components, aligned_face - basis.mean, axes=([1, 2], [0, 1]))
    fit = fit_to_surface(
        basis,
        mesh.points,
        mesh.triangles,
        record.to_aligned.inverse(),
        coefficients=start,
        observed=observed,
        tree=tree,
    )
    predicted = closest_points_on_mesh(  # the landmark vertices moved onto the scan
        mesh.points, mesh.triangles, fit.points[landmark_vertices], tree=tree
    ).points
    replaceable = (
        found.valid
        & np.array([s != "manual" for s in found.source])
        & np.array([s != STATUS_GIVEN for s in found.status])
    )
    check = check_landmarks(
        found.points, predicted, replaceable=replaceable, threshold_mm=threshold_mm
    )
    return found, fit, check


def _write_report(path: Path, rows: list[tuple]) -> Path:
    """``landmarks_refined.csv``, largest distance first, missing points last."""
    rows = sorted(rows, key=lambda r: -r[2] if np.isfinite(r[2]) else np.inf)
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        ("scan", "landmark", "distance_mm", "replaced", "source", "status", "residual_mm")
    )
    for scan_id, j, distance, replaced, src, status, residual in rows:
        shown = f"{distance:.3f}" if np.isfinite(distance) else ""
        writer.writerow((scan_id, j, shown, int(replaced), src, status, f"{residual:.3f}"))
    with atomic_write(path, "w", newline="") as handle:
        handle.write(buffer.getvalue())
    return path


def refine_dataset_landmarks(
    dataset: Dataset,
    correspond_dir: Path,
    out: Path,
    config: CorrespondConfig,
    *,
    threshold_mm: float = DEFAULT_THRESHOLD_MM,
    progress: Callable[[str, int, int], None] | None = None,
) -> RefinedLandmarks:
    """Check every registered scan's landmarks against a model fitted to its surface.

    Parameters
    ----------
    dataset : Dataset
        The scans the correspondence was made from.
    correspond_dir : Path
        The first correspondence (``morphable correspond``'s folder).
    out : Path
        Where the refined landmark files and the report go (see the module docstring).
    config : CorrespondConfig
        The correspondence's options (where its landmark files are).
    threshold_mm : float, keyword-only
        A landmark farther than this from its prediction is replaced, mm.
    progress : callable, keyword-only, optional
        ``progress("refining landmarks", done, total)``.

    Returns
    -------
    RefinedLandmarks

    Raises
    ------
    MorphableError
        The landmark suffix is not a ``.pts`` family one (3D files are taken as given, so
        there is nothing to refine), or fewer than two subjects were registered.
    """
    if not config.landmark_suffix.lower().endswith(".pts"):
        raise MorphableError(
            f"landmark files {config.landmark_suffix!r} are 3D, taken as given: "
            "only landmarks from images (.pts) are refined"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    reference = read_reference(correspond_dir)
    ids = list(read_summary(correspond_dir).scans)
    records = {i: read_registered(correspond_dir, i) for i in ids}
    subjects = np.array([records[i].subject for i in ids])
    if len(set(subjects.tolist())) < 2:
        raise MorphableError(
            f"{correspond_dir}: landmark refinement needs registrations of at least 2 "
            "subjects (each scan is checked against a model of the others)"
        )
    aligned = np.stack(
        [records[i].to_aligned.apply(read_registered_mesh(correspond_dir, i).points) for i in ids]
    )
    scans = {scan.id: scan for scan in dataset}
    landmark_vertices = np.asarray(reference.landmark_vertices)
    replaced: dict[str, tuple[int, ...]] = {}
    skipped: dict[str, str] = {}
    rows = []
    done = 0
    for subject in sorted(set(subjects.tolist())):
        basis = shape_basis(aligned[_training(ids, subjects, subject)], n_components=N_COMPONENTS)
        for k in np.flatnonzero(subjects == subject).tolist():
            scan_id = ids[k]
            done += 1
            if progress is not None:
                progress("refining landmarks", done, len(ids))
            if scan_id not in scans:
                continue  # registered from a scan no longer in the dataset
            scan = scans[scan_id]
            try:
                found, fit, check = _check_scan(
                    scan, records[scan_id], aligned[k], basis, landmark_vertices, config,
                    threshold_mm,
                )
            except MorphableError as error:  # one bad scan never stops the batch
                skipped[scan_id] = str(error)
                continue
            status = tuple(
                "ok" if r else s for r, s in zip(check.replaced, found.status, strict=True)
            )
            source = tuple(
                SOURCE_MODEL if r else s for r, s in zip(check.replaced, found.source, strict=True)
            )
            mesh_csv, frame = _sidecars(out / (scan_id + config.landmark_suffix))
            mesh_csv.parent.mkdir(parents=True, exist_ok=True)
            write_mesh_csv(mesh_csv, Landmarks(check.points, "mesh"), status, source)
            own_frame = _sidecars(landmark_path(scan, config))[1]
            if own_frame.is_file():
                shutil.copy2(own_frame, frame)
            replaced[scan_id] = tuple(np.flatnonzero(check.replaced).tolist())
            for j in range(len(check.distance_mm)):
                distance = float(check.distance_mm[j]) if found.valid[j] else float("nan")
                rows.append(
                    (scan_id, j, distance, bool(check.replaced[j]), found.source[j],
                     found.status[j], fit.residual_mm)
                )
    for scan in dataset:
        if scan.id not in replaced:
            skipped.setdefault(scan.id, "not registered")
            _copy_landmarks(scan, config, out)
    return RefinedLandmarks(out, replaced, skipped, _write_report(out / REPORT, rows))

"""``morphable correspond``: a dataset with landmarks -> registered meshes on one topology.

Artefacts under ``OUT``:

``reference.ply``
    The reference topology with the mean registered shape (aligned frame, mm) and the
    reference texture coordinates (normalised flattened ``(u, v)``).
``reference.json``
    Grid, cylinder, mean landmarks (aligned mm and flattened mm), the reference vertex
    nearest to each mean landmark, warp, and the scans used.
``registered/<scan id>.ply`` (+ ``.png`` texture beside it)
    The registered mesh in the scan's own coordinates (overlays the raw scan), with
    per-vertex colours and the texture in the reference UV layout.
``registered/<scan id>.json``
    The scan's similarity transform to the aligned frame, coverage, Procrustes distance.
``correspond.json``
    Per-scan summary and the scans that failed, with the reason.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from morphable.alignment.gpa import gpa
from morphable.correspond.dense import Warp, register_scan
from morphable.correspond.reference import ReferenceGrid, build_reference
from morphable.dataset import Dataset, Scan
from morphable.errors import MorphableError
from morphable.flatten.unwrap import fit_cylindrical_unwrap
from morphable.geometry import TexturedMesh
from morphable.io import write_mesh
from morphable.io.atomic import atomic_write

__all__ = ["CorrespondConfig", "CorrespondResult", "correspond_dataset", "scan_landmarks"]


@dataclass(frozen=True)
class CorrespondConfig:
    """Options of the correspondence stage.

    Attributes
    ----------
    warp : {"tps", "pwa"}
    grid_step : float
        Reference grid spacing, mm.
    texture_width : int
        Width of each registered texture in the reference layout, pixels.
    mask_margin : float
        Grow the face mask by this many mm beyond the perimeter landmarks.
    landmarks_dir : Path or None
        Folder holding ``<scan id><landmark_suffix>`` files; None: beside each scan.
    landmark_suffix : str
        ``.pts`` (the landmark stage's output) or e.g. ``.gt.pts`` for synthetic truth.
    """

    warp: Warp = "tps"
    grid_step: float = 1.0
    texture_width: int = 512
    mask_margin: float = 0.0
    landmarks_dir: Path | None = None
    landmark_suffix: str = ".pts"


@dataclass
class CorrespondResult:
    """What :func:`correspond_dataset` did."""

    reference: ReferenceGrid
    registered: dict[str, dict] = field(default_factory=dict)  # scan id -> summary
    failed: dict[str, str] = field(default_factory=dict)  # scan id -> reason


def landmark_path(scan: Scan, config: CorrespondConfig) -> Path:
    """Where the landmark file of ``scan`` is expected."""
    if config.landmarks_dir is None:
        return scan.path.with_name(scan.path.stem + config.landmark_suffix)
    return Path(config.landmarks_dir) / (scan.id + config.landmark_suffix)


def scan_landmarks(scan: Scan, mesh: TexturedMesh, config: CorrespondConfig) -> np.ndarray:
    """The scan's 3D landmarks (l, 3) mm: its texture landmark file mapped to the surface.

    Raises
    ------
    MorphableError
        The landmark file is missing or malformed, or a landmark lies off the surface.
    """
    from morphable.io.landmarks import read_landmarks
    from morphable.landmarks.texture_to_mesh import texture_to_mesh

    path = landmark_path(scan, config)
    if not path.is_file():
        raise MorphableError(f"{path}: landmark file not found (run `morphable landmark`)")
    landmarks = read_landmarks(path)
    if landmarks.space == "mesh":
        return landmarks.points
    if len(landmarks) not in (68, 112):
        raise MorphableError(f"{path}: expected 68 or 112 landmarks, found {len(landmarks)}")
    if mesh.uv is None:
        raise MorphableError(f"{scan.path}: scan has no texture coordinates to place landmarks")
    mapping = texture_to_mesh(mesh, landmarks, method="barycentric")
    off = np.flatnonzero(mapping.off_surface)
    if len(off):
        raise MorphableError(
            f"{path}: landmark(s) {', '.join(map(str, off[:5]))} lie off the textured surface"
        )
    return mapping.landmarks.points


def _write_json(path: Path, data: dict) -> None:
    with atomic_write(path, "w") as handle:
        json.dump(data, handle, indent=1)


def correspond_dataset(
    dataset: Dataset,
    out: Path,
    config: CorrespondConfig = CorrespondConfig(),
    *,
    progress: Callable[[str, int, int], None] | None = None,
) -> CorrespondResult:
    """Register every scan of ``dataset`` onto one reference topology (thesis 4–5).

    A scan that cannot be read or landmarked is recorded in ``failed`` and skipped; the
    others go on. ``progress(stage, done, total)`` is called after each scan.

    Raises
    ------
    MorphableError
        Fewer than two scans could be landmarked.
    """
    out = Path(out)
    landmarks: dict[str, np.ndarray] = {}
    failed: dict[str, str] = {}
    scans = list(dataset)
    for done, scan in enumerate(scans, start=1):
        try:
            landmarks[scan.id] = scan_landmarks(scan, scan.load(), config)
        except (MorphableError, ValueError) as error:
            failed[scan.id] = str(error)
        if progress is not None:
            progress("landmarks", done, len(scans))
    sizes = {len(v) for v in landmarks.values()}
    if len(sizes) > 1:
        raise MorphableError(f"scans have different landmark counts {sorted(sizes)}")
    if len(landmarks) < 2:
        reasons = "; ".join(f"{k}: {v}" for k, v in list(failed.items())[:3])
        raise MorphableError(f"need at least 2 landmarked scans, have {len(landmarks)} ({reasons})")

    ids = list(landmarks)
    alignment = gpa(np.stack([landmarks[i] for i in ids]), post_align=True, rescale_to_input=True)
    unwrap = fit_cylindrical_unwrap(alignment.mean)
    mean_uv = unwrap.apply(alignment.mean)[:, :2]
    reference = build_reference(mean_uv, step=config.grid_step, margin=config.mask_margin)
    result = CorrespondResult(reference, failed=failed)

    mean_shape = np.zeros((reference.n_points, 3))
    for done, (scan_id, transform, distance) in enumerate(
        zip(ids, alignment.transforms, alignment.procrustes_distances, strict=True), start=1
    ):
        scan = dataset[scan_id]
        try:
            registration = register_scan(
                scan.load(),
                landmarks[scan_id],
                to_aligned=transform,
                unwrap=unwrap,
                mean_landmarks_uv=mean_uv,
                reference=reference,
                warp=config.warp,
                texture_width=config.texture_width,
            )
        except (MorphableError, ValueError) as error:
            failed[scan_id] = str(error)
            continue
        target = out / "registered" / f"{scan_id}.ply"
        write_mesh(target, registration.mesh(reference))
        summary = {
            "scan": scan_id,
            "subject": scan.subject,
            "emotion": scan.emotion,
            "source": str(scan.path),
            "to_aligned": transform.to_dict(),
            "procrustes_distance_mm": float(distance),
            "vertex_coverage": registration.coverage,
            "texture_coverage": registration.texture_coverage,
        }
        _write_json(target.with_suffix(".json"), summary)
        result.registered[scan_id] = summary
        mean_shape += transform.apply(registration.points)
        if progress is not None:
            progress("registration", done, len(ids))
    if not result.registered:
        raise MorphableError("no scan could be registered")
    mean_shape /= len(result.registered)

    write_mesh(
        out / "reference.ply",
        TexturedMesh(mean_shape, reference.triangles, uv=reference.texture_uv),
    )
    nearest = cKDTree(reference.uv_mm).query(mean_uv)[1]
    _write_json(
        out / "reference.json",
        {
            "format": "morphable-reference/1",
            "warp": config.warp,
            "grid": reference.to_dict(),
            "texture_width": config.texture_width,
            "cylinder": unwrap.to_dict(),
            "mean_landmarks_aligned_mm": alignment.mean.tolist(),
            "mean_landmarks_uv_mm": mean_uv.tolist(),
            "landmark_vertices": nearest.tolist(),
            "gpa": {"converged": alignment.converged, "n_iter": alignment.n_iter},
            "scans": sorted(result.registered),
        },
    )
    _write_json(
        out / "correspond.json",
        {
            "registered": [result.registered[k] for k in sorted(result.registered)],
            "failed": [{"scan": k, "reason": v} for k, v in sorted(failed.items())],
        },
    )
    return result

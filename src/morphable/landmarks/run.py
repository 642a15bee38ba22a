"""Landmark every scan of a dataset (thesis 3.2-3.4): detect, extend, map, check, write.

For each scan:

1. Detect 68 iBUG points in the texture image, unless its texture coordinates are
   clearly not a frontal projection (:func:`~morphable.landmarks.render.texture_projection_r2`
   below :data:`MIN_PROJECTION_R2`: an atlas); if no face is found there, or more than
   :data:`MAX_OFF_SURFACE` of the points fall off the textured surface, render the mesh
   frontally and detect in the render (:mod:`morphable.landmarks.render`).
2. For the 112-point scheme, place the 44 extra eye and lip points on the contours
   through the detected points (:func:`~morphable.landmarks.schemes.propose_112`), in
   the image they were detected in.
3. Map to the surface: texture landmarks go through ``mapping`` (thesis 3.4); render
   landmarks are carried back through the render's buffers (with ``"nearest"`` the
   resulting texture pixels then go through the thesis's nearest-vertex rule, so both
   sources give vertex landmarks).
4. Write the files below and, for the batch, the QA report (:mod:`morphable.landmarks.qa`).

Files (``base`` is ``out / <scan id>`` or, without ``out``, the scan's own folder and
stem — so ``F001/Happy/000.wrl`` gives ``F001/Happy/000.pts``)

``<base>.pts``
    The texture landmarks: iBUG ``.pts`` format, 1-based pixel coordinates on disk
    (:mod:`morphable.io.landmarks`). Not written for scans without a texture image.
``<base>.mesh.csv``
    The mesh landmarks, one row per point: ``index, name, x, y, z`` (mm, scan frame),
    ``triangle, w0, w1, w2`` (the surface point as barycentric weights of a triangle of
    the scan, so it can be re-evaluated on the mesh or a deformation of it),
    ``status`` (``ok``, ``ambiguous``, ``off_surface``), ``source`` (``texture``,
    ``render``, ``manual``), ``group`` (``;``-separated group names) and, for the
    ``"nearest"`` mapping, ``vertex``. It is a landmark CSV of
    :mod:`morphable.io.landmarks` (``read_landmarks`` reads it); see also
    :func:`read_mesh_landmarks`.
``landmarks_qa.csv``, ``landmarks_qa.json``
    The QA report, worst first, at ``out`` (or the dataset root).

Hand corrections
    A landmark file is *corrected by hand* when a sidecar ``<base>.pts.manual`` exists
    (any content, empty is fine; the landmark browser creates it when it saves). Such a
    ``.pts`` is never overwritten: it is read and used as the texture landmarks (source
    ``"manual"``), and only the derived ``.mesh.csv`` is rewritten from it.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphable.dataset import Dataset, Scan
from morphable.errors import FormatError, MorphableError
from morphable.geometry.landmarks import Landmarks
from morphable.geometry.mesh import TexturedMesh
from morphable.io.atomic import atomic_write
from morphable.landmarks.detect import DlibLandmarker, default_landmarker
from morphable.landmarks.qa import QAEntry, ScanLandmarks, qa_report, write_qa_report
from morphable.landmarks.render import (
    DEFAULT_SIZE,
    map_to_surface,
    render_frontal,
    texture_projection_r2,
)
from morphable.landmarks.schemes import SCHEME_112_GROUPS, landmark_names, propose_112
from morphable.landmarks.texture_to_mesh import (
    MAPPINGS,
    STATUS_OFF_SURFACE,
    STATUS_OK,
    texture_to_mesh,
)

__all__ = [
    "MANUAL_SUFFIX",
    "MAX_OFF_SURFACE",
    "MIN_PROJECTION_R2",
    "LandmarkRunResult",
    "MeshLandmarking",
    "is_manual",
    "landmark_dataset",
    "landmark_mesh",
    "landmark_paths",
    "read_mesh_landmarks",
    "write_mesh_landmarks",
]

#: Suffix appended to a ``.pts`` path to mark it as corrected by hand.
MANUAL_SUFFIX = ".manual"
#: Below this R^2 of an affine fit from the frontal view to the UVs, the texture is
#: taken for an atlas and detection goes straight to the render. A projective photo
#: texture scores > 0.95; a two-camera stitched texture ~0.8-0.95; an atlas < 0.5.
MIN_PROJECTION_R2 = 0.5
#: Largest fraction of texture detections allowed off the textured surface before the
#: texture detection is distrusted and the render tried instead.
MAX_OFF_SURFACE = 0.25
QA_CSV = "landmarks_qa.csv"
QA_JSON = "landmarks_qa.json"
_SCHEMES = (68, 112)
#: Errors a bad scan can raise that must not stop the batch (unreadable files, invalid
#: geometry, dlib refusing an image); programming errors still propagate.
_SCAN_ERRORS = (MorphableError, ValueError, OSError, RuntimeError)


@dataclass(frozen=True, eq=False)
class MeshLandmarking:
    """Landmarks of one mesh, before anything is written.

    Attributes
    ----------
    texture_landmarks : Landmarks or None
        Texture-image pixels (None for meshes without texture).
    mesh_landmarks : Landmarks or None
        mm, mesh frame; None when no face was found.
    triangle : (l,) int64, barycentric : (l, 3) float64, vertex : (l,) int64
        Surface anchors of the mesh landmarks (vertex -1 unless ``"nearest"``).
    status : tuple of str
    source : str
        ``"texture"``, ``"render"``, ``"manual"`` or ``""`` (failed).
    score : float
    error : str
        Empty, or why no landmarks were found.
    """

    texture_landmarks: Landmarks | None
    mesh_landmarks: Landmarks | None
    triangle: np.ndarray
    barycentric: np.ndarray
    vertex: np.ndarray
    status: tuple[str, ...]
    source: str
    score: float = float("nan")
    error: str = ""


def _failed(error: str) -> MeshLandmarking:
    empty = np.zeros(0, dtype=np.int64)
    return MeshLandmarking(None, None, empty, np.zeros((0, 3)), empty, (), "", error=error)


def _from_texture(mesh, texture_lm, mapping, source, score) -> MeshLandmarking:
    mapped = texture_to_mesh(mesh, texture_lm, method=mapping)
    vertex = (
        mapped.landmarks.vertex_indices
        if mapped.landmarks.vertex_indices is not None
        else np.full(texture_lm.n_points, -1, dtype=np.int64)
    )
    return MeshLandmarking(
        texture_lm,
        mapped.landmarks,
        mapped.triangle,
        mapped.barycentric,
        vertex,
        mapped.status,
        source,
        score,
    )


def _scheme(landmarks: Landmarks, scheme: int) -> Landmarks:
    return propose_112(landmarks) if scheme == 112 else landmarks


def landmark_mesh(
    mesh: TexturedMesh,
    *,
    scheme: int = 68,
    mapping: str = "barycentric",
    landmarker: DlibLandmarker | None = None,
    render_size: int = DEFAULT_SIZE,
    texture_landmarks: Landmarks | None = None,
) -> MeshLandmarking:
    """Landmark one mesh: texture first, frontal render as the fallback.

    Parameters
    ----------
    mesh : TexturedMesh
    scheme : {68, 112}, keyword-only
    mapping : {"barycentric", "nearest"}, keyword-only
        Texture-to-mesh mapping (:func:`~morphable.landmarks.texture_to_mesh.texture_to_mesh`).
    landmarker : DlibLandmarker, keyword-only, optional
    render_size : int, keyword-only
        Longer side of the fallback render, pixels.
    texture_landmarks : Landmarks, keyword-only, optional
        Given (e.g. corrected by hand): no detection, only the mapping to the mesh.

    Returns
    -------
    MeshLandmarking
        ``error`` set (not an exception) when no face is found in texture nor render.
    """
    if scheme not in _SCHEMES:
        raise ValueError(f"scheme must be one of {_SCHEMES}, got {scheme!r}")
    if mapping not in MAPPINGS:
        raise ValueError(f"mapping must be one of {MAPPINGS}, got {mapping!r}")
    if texture_landmarks is not None:
        return _from_texture(mesh, texture_landmarks, mapping, "manual", float("nan"))
    landmarker = landmarker or default_landmarker()
    textured = mesh.has_texture
    reasons = []
    if textured and texture_projection_r2(mesh) >= MIN_PROJECTION_R2:
        found = landmarker.detect(mesh.texture)
        if found.found:
            result = _from_texture(
                mesh, _scheme(found.landmarks, scheme), mapping, "texture", found.score
            )
            off = sum(s == STATUS_OFF_SURFACE for s in result.status)
            if off <= MAX_OFF_SURFACE * len(result.status):
                return result
            reasons.append(f"texture: {off} of {len(result.status)} points off the surface")
        else:
            reasons.append(f"texture: {found.reason}")
    elif textured:
        reasons.append("texture: a UV atlas, not a frontal image")
    view = render_frontal(mesh, size=render_size)
    found = landmarker.detect(view.image)
    if not found.found:
        reasons.append(f"frontal render: {found.reason}")
        return _failed("; ".join(reasons))
    render_lm = _scheme(found.landmarks, scheme)
    surface = map_to_surface(view, mesh, render_lm.points)
    status = tuple(STATUS_OK if d == 0.0 else STATUS_OFF_SURFACE for d in surface.distance_px)
    texture_lm = None
    if surface.texture_pixels is not None:
        texture_lm = Landmarks(surface.texture_pixels, "image", render_lm.groups)
        if mapping == "nearest":
            return _from_texture(mesh, texture_lm, mapping, "render", found.score)
    return MeshLandmarking(
        texture_lm,
        Landmarks(surface.points, "mesh", render_lm.groups),
        surface.triangle,
        surface.barycentric,
        np.full(len(surface.points), -1, dtype=np.int64),
        status,
        "render",
        found.score,
    )


def landmark_paths(dataset: Dataset, scan: Scan, out: Path | None) -> dict[str, Path]:
    """The landmark files of a scan: keys ``"pts"``, ``"manual"``, ``"mesh"``."""
    root = Path(out) if out is not None else Path(dataset.root)
    base = root / scan.id
    return {
        "pts": base.with_name(base.name + ".pts"),
        "manual": base.with_name(base.name + ".pts" + MANUAL_SUFFIX),
        "mesh": base.with_name(base.name + ".mesh.csv"),
    }


def is_manual(pts_path: Path) -> bool:
    """True when ``pts_path`` is marked as corrected by hand (a ``.manual`` sidecar)."""
    pts_path = Path(pts_path)
    return pts_path.with_name(pts_path.name + MANUAL_SUFFIX).exists()


_MESH_COLUMNS = (
    "index", "name", "x", "y", "z", "group", "triangle", "w0", "w1", "w2", "status", "source",
)  # fmt: skip


def write_mesh_landmarks(path: Path, result: MeshLandmarking) -> Path:
    """Write mesh landmarks as ``<base>.mesh.csv`` (format in the module docstring)."""
    lm = result.mesh_landmarks
    if lm is None:
        raise ValueError("no mesh landmarks to write")
    names = (
        landmark_names(lm.n_points)
        if lm.n_points in _SCHEMES
        else tuple(f"p{i}" for i in range(lm.n_points))
    )
    membership = [[] for _ in range(lm.n_points)]
    for group, idx in lm.groups.items():
        for i in idx.tolist():
            membership[i].append(group)
    with_vertex = bool(len(result.vertex)) and int(result.vertex.min()) >= 0
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(_MESH_COLUMNS + (("vertex",) if with_vertex else ()))
    for i in range(lm.n_points):
        w = result.barycentric[i]
        row = [i, names[i], *(repr(float(v)) for v in lm.points[i]), ";".join(membership[i])]
        row += [int(result.triangle[i]), *(repr(float(v)) for v in w)]
        row += [result.status[i], result.source]
        if with_vertex:
            row.append(int(result.vertex[i]))
        writer.writerow(row)
    with atomic_write(path, "w", newline="") as handle:
        handle.write(buffer.getvalue())
    return Path(path)


def read_mesh_landmarks(path: str | Path) -> Landmarks:
    """Read a ``.mesh.csv`` written by :func:`write_mesh_landmarks`.

    The file is a landmark CSV of :mod:`morphable.io.landmarks` (``x, y, z, group``
    and, for ``"nearest"``, ``vertex`` columns; the other columns are extra), so
    :func:`morphable.io.landmarks.read_landmarks` reads it too.

    Returns
    -------
    Landmarks
        ``space="mesh"`` (mm), with the scheme's groups; ``vertex_indices`` for
        ``"nearest"`` landmarks.

    Raises
    ------
    FormatError
        Names the file (and line) when it is malformed.
    """
    from morphable.io.landmarks import read_csv

    lm = read_csv(path)
    if lm.space != "mesh":
        raise FormatError(path, "mesh landmarks need x, y and z columns")
    return lm


@dataclass(frozen=True, eq=False)
class LandmarkRunResult:
    """The outcome of :func:`landmark_dataset`.

    Attributes
    ----------
    scans : tuple of ScanLandmarks
        One per scan, in dataset order.
    qa : tuple of QAEntry
        The QA report, worst first.
    report_paths : tuple of Path
        The QA report files written (empty when nothing was written).
    """

    scans: tuple[ScanLandmarks, ...]
    qa: tuple[QAEntry, ...]
    report_paths: tuple[Path, ...]

    @property
    def n_landmarked(self) -> int:
        """Scans with landmarks."""
        return sum(s.ok for s in self.scans)

    @property
    def failed(self) -> tuple[ScanLandmarks, ...]:
        """Scans without landmarks (no face, unreadable ...)."""
        return tuple(s for s in self.scans if not s.ok)

    @property
    def flagged(self) -> tuple[QAEntry, ...]:
        """QA entries with a reason, worst first."""
        return tuple(e for e in self.qa if e.flagged)


def _landmark_scan(
    dataset: Dataset, scan: Scan, out, scheme, mapping, landmarker, render_size
) -> ScanLandmarks:
    from morphable.io.landmarks import read_landmarks, write_landmarks

    paths = landmark_paths(dataset, scan, out)
    manual = is_manual(paths["pts"])
    try:
        mesh = scan.load()
        given = None
        if manual:
            if not paths["pts"].is_file():
                raise FormatError(paths["pts"], "marked as corrected by hand but missing")
            given = read_landmarks(paths["pts"])
            if given.n_points == 112:
                given = Landmarks(given.points, "image", SCHEME_112_GROUPS)
        result = landmark_mesh(
            mesh,
            scheme=scheme,
            mapping=mapping,
            landmarker=landmarker,
            render_size=render_size,
            texture_landmarks=given,
        )
    except _SCAN_ERRORS as error:
        return ScanLandmarks(scan.id, error=f"{type(error).__name__}: {error}")
    if result.error:
        return ScanLandmarks(scan.id, error=result.error)
    files = []
    if result.texture_landmarks is not None and not manual:
        write_landmarks(paths["pts"], result.texture_landmarks)
        files.append(paths["pts"])
    write_mesh_landmarks(paths["mesh"], result)
    files.append(paths["mesh"])
    return ScanLandmarks(
        scan.id,
        result.texture_landmarks,
        result.mesh_landmarks,
        result.source,
        result.status,
        result.score,
        "",
        tuple(files),
    )


def landmark_dataset(
    dataset: Dataset,
    *,
    out: Path | None = None,
    scheme: int = 68,
    mapping: str = "barycentric",
    progress: Callable[[int, int, str], None] | None = None,
    landmarker: DlibLandmarker | None = None,
    render_size: int = DEFAULT_SIZE,
    write_report: bool = True,
) -> LandmarkRunResult:
    """Landmark every scan of a dataset and write the landmark files and QA report.

    Parameters
    ----------
    dataset : morphable.dataset.Dataset
    out : Path, keyword-only, optional
        Output root; files go to ``out / <scan id>.*``. Default: beside each scan.
    scheme : {68, 112}, keyword-only
    mapping : {"barycentric", "nearest"}, keyword-only
    progress : callable, keyword-only, optional
        Called as ``progress(done, total, scan_id)`` after each scan.
    landmarker : DlibLandmarker, keyword-only, optional
    render_size : int, keyword-only
    write_report : bool, keyword-only
        Write ``landmarks_qa.csv`` and ``landmarks_qa.json`` (default True).

    Returns
    -------
    LandmarkRunResult
        A scan that cannot be read or has no detectable face is recorded (its
        ``error``) and the batch goes on.
    """
    if scheme not in _SCHEMES:
        raise ValueError(f"scheme must be one of {_SCHEMES}, got {scheme!r}")
    if mapping not in MAPPINGS:
        raise ValueError(f"mapping must be one of {MAPPINGS}, got {mapping!r}")
    landmarker = landmarker or default_landmarker()
    results = []
    total = len(dataset)
    for done, scan in enumerate(dataset, start=1):
        results.append(_landmark_scan(dataset, scan, out, scheme, mapping, landmarker, render_size))
        if progress is not None:
            progress(done, total, scan.id)
    entries = qa_report(results)
    reports = ()
    if write_report:
        root = Path(out) if out is not None else Path(dataset.root)
        reports = (
            write_qa_report(root / QA_CSV, entries),
            write_qa_report(root / QA_JSON, entries),
        )
    return LandmarkRunResult(tuple(results), tuple(entries), reports)

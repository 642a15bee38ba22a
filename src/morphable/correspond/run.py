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

Memory is bounded in the number of scans: each parsed scan waits on disk between the
landmark and registration stages, each registration goes to disk as it finishes (under
``OUT/.registrations-*``, removed at the end, cleared by the next run after a crash) and is
written out from there one at a time; only landmarks and per-vertex sums stay in memory.
(``refine="nicp"`` still holds every filled registration for its tasks.)
"""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from morphable.alignment.incomplete import IncompleteGPAResult, gpa_incomplete
from morphable.correspond.dense import (
    Registration,
    Warp,
    fill_from_template,
    harmonic_fill,
    register_scan,
)
from morphable.correspond.landmark_prior import LandmarkPriorConfig
from morphable.correspond.reference import ReferenceGrid, build_reference
from morphable.dataset import Dataset, Scan
from morphable.errors import MorphableError
from morphable.flatten.unwrap import fit_cylindrical_unwrap
from morphable.geometry import IBUG_68_GROUPS, TexturedMesh
from morphable.geometry.plausibility import PlausibilityCheck
from morphable.io import write_mesh
from morphable.io.atomic import atomic_write
from morphable.landmarks.schemes import SCHEME_112_GROUPS
from morphable.landmarks.texture_to_mesh import (
    SNAP_TOLERANCE_MM,
    SNAP_TOLERANCE_PX,
    STATUS_OFF_SURFACE,
    STATUS_SNAPPED,
)

#: The landmarks a 68- or 112-point scan needs for its warp: each group's member iBUG
#: groups (a 112-point scheme's extra eye and lip points count with their eye or the
#: lips) and the fewest of them that must be present. Eye and lip points on the rim of a
#: hole are snapped or missing, a turned head hides half the jaw outline and a scanner
#: misses the grazing surface of the other half (a clean synthetic scan had 2 of its 17
#: jaw points on the surface), so the minimums ask for the structure (both eyes, the
#: nose, the mouth, the brows, one outline point), not for every point; a scan short in
#: any group is refused, naming the groups.
REQUIRED_LANDMARKS = MappingProxyType(
    {
        "jaw": (("jaw",), 1),
        "brows": (("right_eyebrow", "left_eyebrow"), 3),
        "nose": (("nose_bridge", "nose_base"), 4),
        "right eye": (("right_eye", "right_eye_extra"), 2),
        "left eye": (("left_eye", "left_eye_extra"), 2),
        "lips": (("outer_lips", "inner_lips", "outer_lips_extra", "inner_lips_extra"), 6),
    }
)
#: A present landmark farther than this (mm) from its median position after alignment is
#: missing (:func:`landmark_outliers`): between the spread of true landmarks around their
#: mean and where a hidden jaw point clicked in the photograph lands (both measured in
#: docs/landmark-input.md).
MAX_LANDMARK_DEVIATION_MM = 20.0
#: Landmark schemes other than 68 / 112 (3D files are taken as given) need at least this
#: fraction of their landmarks present.
MIN_VALID_FRACTION = 0.75
#: The landmark stage's mesh landmarks beside its ``<base>.pts``: ``<base>.mesh.csv``
_MESH_CSV = ".mesh.csv"
#: A ``.pts`` with ``<name>.manual`` beside it was corrected by hand (morphable.landmarks.run)
_MANUAL_SUFFIX = ".manual"
#: Landmarks whose RMS distance from their centroid is below this (mm) are coincident:
#: no similarity transform, warp or mask can be fitted to them.
MIN_LANDMARK_SPREAD_MM = 1.0
#: Landmarks whose second principal extent is below this fraction of the first lie on a
#: line (a similarity is not determined by them).
MIN_LANDMARK_PLANARITY = 1e-3
#: A scan with more than this fraction of zero-area or of repeated triangles is rejected
#: as degenerate (a real scanner mesh has a handful at most).
MAX_DEGENERATE_FRACTION = 0.1
#: Registrations wait on disk in ``OUT/<prefix>*`` between registering and writing
_SPILL_PREFIX = ".registrations-"

__all__ = [
    "MAX_LANDMARK_DEVIATION_MM",
    "REQUIRED_LANDMARKS",
    "CorrespondConfig",
    "CorrespondResult",
    "ScanLandmarks",
    "check_landmarks",
    "correspond_dataset",
    "landmark_outliers",
    "landmark_shortfall",
    "mesh_landmark_path",
    "scan_landmarks",
]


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
    snap_tolerance_px, snap_tolerance_mm : float
        A 2D texture landmark on no textured triangle but within this many texture
        pixels of one, and this many mm measured on its surface, is snapped onto it;
        farther off it is missing (:func:`scan_landmarks`,
        :func:`~morphable.landmarks.texture_to_mesh.texture_to_mesh`).
    fill : {"predict", "template", "harmonic"}
        How unobserved vertices (:func:`~morphable.correspond.dense.observed_vertices`)
        get their position and colour: predicted from the observed part of the same face
        by the other registrations' statistics
        (:mod:`morphable.correspond.completion`; with too few registrations, the
        template fill), from the mean registered face
        (:func:`~morphable.correspond.dense.fill_from_template`), or by a harmonic
        membrane from the surrounding data. Each scan's JSON records the method.
    outlier_z : float or None
        Landmarks whose aligned distance from the mean exceeds the landmark's median by
        this many robust standard deviations are treated as missing
        (:func:`landmark_outliers`); None keeps every landmark on the surface.
    refine : {"none", "nicp"}
        Refine every registration by optimal-step non-rigid ICP onto its raw scan
        (:mod:`morphable.correspond.nicp`; the reference-layout texture stays the TPS
        one, the per-vertex colours are resampled).
    subject_flow : bool
        With ``refine="nicp"``: then move each subject's registrations onto the same
        skin by optical flow between their textures
        (:mod:`morphable.correspond.texture_flow`). Subjects with one scan, and scans
        without a texture or vertex colours, are left as NICP put them.
    landmark_prior : LandmarkPriorConfig or None
        With ``refine="nicp"``: last, pull every registration along its surface towards
        the shape the other subjects' registrations predict from its landmarks
        (:mod:`morphable.correspond.landmark_prior`); None skips it. A subject with too
        few scans of other subjects (``min_training``) is left alone.
    """

    warp: Warp = "tps"
    grid_step: float = 1.0
    texture_width: int = 512
    mask_margin: float = 0.0
    landmarks_dir: Path | None = None
    landmark_suffix: str = ".pts"
    snap_tolerance_px: float = SNAP_TOLERANCE_PX
    snap_tolerance_mm: float = SNAP_TOLERANCE_MM
    fill: Literal["predict", "template", "harmonic"] = "predict"
    outlier_z: float | None = 3.5
    refine: Literal["none", "nicp"] = "none"
    subject_flow: bool = True
    landmark_prior: LandmarkPriorConfig | None = LandmarkPriorConfig()


@dataclass
class CorrespondResult:
    """What :func:`correspond_dataset` did."""

    reference: ReferenceGrid
    registered: dict[str, dict] = field(default_factory=dict)  # scan id -> summary
    failed: dict[str, str] = field(default_factory=dict)  # scan id -> reason
    # registered faces with too many folds or spikes (geometry.plausibility) -> reason
    implausible: dict[str, str] = field(default_factory=dict)


def landmark_path(scan: Scan, config: CorrespondConfig) -> Path:
    """Where the landmark file of ``scan`` is expected."""
    if config.landmarks_dir is None:
        return scan.path.with_name(scan.path.stem + config.landmark_suffix)
    return Path(config.landmarks_dir) / (scan.id + config.landmark_suffix)


def mesh_landmark_path(path: Path) -> Path | None:
    """The landmark stage's ``<base>.mesh.csv`` beside a ``<base>.pts``; None otherwise."""
    if not path.name.lower().endswith(".pts"):
        return None
    return path.with_name(path.name[: -len(".pts")] + _MESH_CSV)


@dataclass(frozen=True, eq=False)
class ScanLandmarks:
    """A scan's landmarks as correspondence takes them (:func:`scan_landmarks`).

    Attributes
    ----------
    points : (l, 3) float64
        mm, scan frame; a missing point holds the nearest surface point.
    valid : (l,) bool
        False for missing points: those the later stages ignore.
    status : tuple of str
        Per point: ``ok``, ``ambiguous`` or ``snapped`` (from the texture mapping or the
        ``.mesh.csv``), ``given`` (a 3D file), or ``off_surface`` (missing).
    source : tuple of str
        Per point: ``texture``, ``render`` or ``manual`` (the ``.mesh.csv``'s source
        column; ``manual`` also for a ``.pts`` marked as corrected by hand), else
        ``file`` (a landmark file read as given, or a 2D file mapped here).
    path : Path
        The file read.
    """

    points: np.ndarray
    valid: np.ndarray
    status: tuple[str, ...]
    source: tuple[str, ...]
    path: Path

    def summary(self) -> dict:
        """JSON-ready: the file, points per source, snapped and off-surface points."""
        sources = {name: self.source.count(name) for name in sorted(set(self.source))}
        return {
            "file": str(self.path),
            "sources": sources,
            "snapped": [i for i, s in enumerate(self.status) if s == STATUS_SNAPPED],
            "off_surface": [i for i, s in enumerate(self.status) if s == STATUS_OFF_SURFACE],
        }


def scan_landmarks(scan: Scan, mesh: TexturedMesh, config: CorrespondConfig) -> ScanLandmarks:
    """The scan's 3D landmarks, from the first of these that exists:

    1. The landmark stage's ``<base>.mesh.csv`` beside a ``<base>.pts`` landmark file
       (``morphable landmark``: its ``--mapping``, its render fallback and hand
       corrections made in ``morphable serve``), unless the ``.pts`` is newer (edited
       since): each point as the file's status says (``off_surface`` is missing).
    2. The landmark file itself: 3D files (CSV ``x,y,z``, BU-3DFE ``.bnd``, 3D
       ``.ljson``) are taken as given; 2D texture landmarks (``.pts``, 2D ``.ljson``
       or CSV) are mapped onto the surface
       (:func:`~morphable.landmarks.texture_to_mesh.texture_to_mesh`, ``barycentric``):
       a point off the textured surface by at most ``config.snap_tolerance_px``
       texture pixels and ``config.snap_tolerance_mm`` is snapped onto it, one farther
       off is missing.

    Whether enough remain is :func:`check_landmarks`'s question.

    Returns
    -------
    ScanLandmarks

    Raises
    ------
    MorphableError
        The landmark file is missing or malformed, has the wrong number of points, or
        is 2D and the scan has no texture coordinates.
    """
    from morphable.io.landmarks import read_landmarks, read_mesh_csv
    from morphable.landmarks.texture_to_mesh import texture_to_mesh

    path = landmark_path(scan, config)
    mesh_csv = mesh_landmark_path(path)
    if mesh_csv is not None and mesh_csv.is_file() and not _newer(path, mesh_csv):
        stage = read_mesh_csv(mesh_csv)
        points = stage.landmarks.points
        valid = np.array([s != STATUS_OFF_SURFACE for s in stage.status], dtype=bool)
        return ScanLandmarks(points, valid, stage.status, stage.source, mesh_csv)
    if not path.is_file():
        raise MorphableError(f"{path}: landmark file not found (run `morphable landmark`)")
    landmarks = read_landmarks(path)
    n = len(landmarks)
    if landmarks.space == "mesh":
        return ScanLandmarks(
            landmarks.points, np.ones(n, dtype=bool), ("given",) * n, ("file",) * n, path
        )
    if n not in (68, 112):
        raise MorphableError(f"{path}: expected 68 or 112 landmarks, found {n}")
    if mesh.uv is None:
        raise MorphableError(f"{scan.path}: scan has no texture coordinates to place landmarks")
    mapping = texture_to_mesh(
        mesh,
        landmarks,
        method="barycentric",
        snap_tolerance_px=config.snap_tolerance_px,
        snap_tolerance_mm=config.snap_tolerance_mm,
    )
    source = "manual" if path.with_name(path.name + _MANUAL_SUFFIX).exists() else "file"
    return ScanLandmarks(
        mapping.landmarks.points, ~mapping.off_surface, mapping.status, (source,) * n, path
    )


def _newer(path: Path, than: Path) -> bool:
    """True when ``path`` exists and was modified after ``than``."""
    try:
        return path.stat().st_mtime_ns > than.stat().st_mtime_ns
    except OSError:
        return False


def landmark_shortfall(valid: np.ndarray) -> str:
    """Why too few landmarks remain for the warp, or ``""`` when enough do.

    68 (iBUG) and 112 (iBUG + 44 eye and lip points) landmarks: every group of
    :data:`REQUIRED_LANDMARKS` needs its minimum present. Other schemes (3D files,
    taken as given): :data:`MIN_VALID_FRACTION` of the points.

    Parameters
    ----------
    valid : (l,) bool
        True for present landmarks.

    Examples
    --------
    >>> valid = np.ones(68, bool); valid[36:42] = False; valid[42:47] = False
    >>> landmark_shortfall(valid)
    'too few landmarks for the warp: right eye 0 of 6 (needs 2), left eye 1 of 6 (needs 2)'
    """
    valid = np.asarray(valid, dtype=bool)
    n = len(valid)
    if n in (68, 112):
        groups = SCHEME_112_GROUPS if n == 112 else IBUG_68_GROUPS
        short = []
        for name, (members, minimum) in REQUIRED_LANDMARKS.items():
            index = np.concatenate([groups[m] for m in members if m in groups])
            have = int(valid[index].sum())
            if have < minimum:
                short.append(f"{name} {have} of {len(index)} (needs {minimum})")
        return "too few landmarks for the warp: " + ", ".join(short) if short else ""
    if n == 0 or valid.mean() < MIN_VALID_FRACTION:
        return (
            f"too few landmarks for the warp: {int(valid.sum())} of {n} present"
            f" (needs {MIN_VALID_FRACTION:.0%})"
        )
    return ""


def check_scan_mesh(scan: Scan, mesh: TexturedMesh) -> None:
    """Reject a mesh that has no faces, or mostly zero-area or repeated triangles.

    Raises
    ------
    MorphableError
        Naming ``scan.path`` and the problem.
    """
    from morphable.geometry.ops import triangle_areas

    m = len(mesh.triangles)
    if m == 0 or mesh.n_points < 3:
        raise MorphableError(f"{scan.path}: no triangles ({mesh.n_points} vertices)")
    zero = float(np.mean(triangle_areas(mesh.points, mesh.triangles) <= 0.0))
    if zero > MAX_DEGENERATE_FRACTION:
        raise MorphableError(f"{scan.path}: degenerate mesh, {zero:.0%} zero-area triangles")
    corners = np.sort(mesh.triangles, axis=1).astype(np.int64)
    n = np.int64(mesh.n_points)
    if n < 2**21:  # one int64 code per triangle (n**3 < 2**63): a 1D sort, not a row sort
        codes = np.sort((corners[:, 0] * n + corners[:, 1]) * n + corners[:, 2])
        unique = 1 + int(np.count_nonzero(codes[1:] != codes[:-1]))
    else:
        unique = len(np.unique(corners, axis=0))
    repeated = 1.0 - unique / m
    if repeated > MAX_DEGENERATE_FRACTION:
        raise MorphableError(f"{scan.path}: degenerate mesh, {repeated:.0%} duplicate triangles")


def check_landmarks(points: np.ndarray, valid: np.ndarray, path: Path) -> None:
    """Reject landmarks too few for the warp (:func:`landmark_shortfall`), or non-finite,
    coincident or collinear (see the constants).

    Parameters
    ----------
    points : (l, 3) float64
        mm, scan frame.
    valid : (l,) bool
    path : Path
        The landmark file, for the message.

    Raises
    ------
    MorphableError
        Naming ``path`` and, for too few landmarks, the groups short of them.
    """
    shortfall = landmark_shortfall(valid)
    if shortfall:
        raise MorphableError(f"{path}: {shortfall}")
    present = points[valid]
    if not np.isfinite(present).all():
        raise MorphableError(f"{path}: landmarks hold NaN or inf")
    centred = present - present.mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum(centred**2, axis=1))))
    if spread < MIN_LANDMARK_SPREAD_MM:
        raise MorphableError(
            f"{path}: landmarks are coincident (RMS spread {spread:.3g} mm "
            f"< {MIN_LANDMARK_SPREAD_MM} mm)"
        )
    extents = np.linalg.svd(centred, compute_uv=False)
    if extents[1] < MIN_LANDMARK_PLANARITY * extents[0]:
        raise MorphableError(f"{path}: landmarks are collinear")


class _Spill:
    """Registrations kept on disk between the registration and writing passes (npz)."""

    def __init__(self, folder: Path):
        self.folder = folder

    def _path(self, scan_id: str) -> Path:
        return self.folder / f"{hashlib.sha1(scan_id.encode()).hexdigest()}.npz"

    def save(self, scan_id: str, registration: Registration) -> None:
        arrays = {
            "points": registration.points,
            "colours": registration.colours,
            "covered": registration.covered,
            "texture_coverage": np.float64(registration.texture_coverage),
        }
        if registration.texture is not None:
            arrays["texture"] = registration.texture
        np.savez(self._path(scan_id), **arrays)

    def load(self, scan_id: str, to_aligned) -> Registration:
        with np.load(self._path(scan_id), allow_pickle=False) as data:
            return Registration(
                points=data["points"],
                colours=data["colours"],
                texture=data["texture"] if "texture" in data.files else None,
                covered=data["covered"],
                texture_coverage=float(data["texture_coverage"]),
                to_aligned=to_aligned,
            )


#: A reference vertex that fewer than this share of the registrations observed (or fewer
#: than two) is unobserved in every one of them. Where the face mask reaches beyond what
#: the population saw (landmarks that put the jaw on the ear widen it into hair and rim),
#: the one or two scans that "saw" a vertex there saw the wrong surface; taken as data,
#: their points became the template and the population model's prediction there, and
#: every face of the demo grew the same fin.
MIN_SUPPORT_FRACTION = 0.25


class _OrderedSums:
    """Per-vertex sums over the registrations in scan order, fed in any order.

    The template (the mean aligned shape over the scans that had data at each vertex,
    vertices no scan covered filled harmonically from the rest) and the mean aligned
    shape, added up as
    the registrations arrive: the few that arrive before their predecessors wait (their
    aligned points and coverage only), so the sums are the same bytes as over a list.
    """

    def __init__(self, n_points: int):
        self.total = np.zeros((n_points, 3))
        self.count = np.zeros(n_points)
        self.shape_sum: np.ndarray | None = None
        self.n = 0
        self.next = 0
        self.waiting: dict[int, tuple[np.ndarray, np.ndarray] | None] = {}

    def add(self, index: int, registration: Registration | None) -> None:
        if registration is not None:
            aligned = registration.to_aligned.apply(registration.points)
            self.waiting[index] = (aligned, np.asarray(registration.covered))
        else:
            self.waiting[index] = None
        while self.next in self.waiting:
            entry = self.waiting.pop(self.next)
            self.next += 1
            if entry is None:
                continue
            aligned, covered = entry
            self.total[covered] += aligned[covered]
            self.count += covered
            self.shape_sum = aligned.copy() if self.shape_sum is None else self.shape_sum + aligned
            self.n += 1

    def supported(self) -> np.ndarray:
        """(N,) bool: vertices observed by enough of the registrations added to be trusted
        (:data:`MIN_SUPPORT_FRACTION` of them, and at least two)."""
        return self.count >= max(2.0, MIN_SUPPORT_FRACTION * self.n)

    def template(self, reference: ReferenceGrid, supported: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) template: mean covered aligned shape where ``supported`` (default: where
        any registration had data), harmonically filled elsewhere."""
        seen = self.count > 0 if supported is None else supported & (self.count > 0)
        mean = np.zeros_like(self.total)
        mean[seen] = self.total[seen] / self.count[seen, None]
        return harmonic_fill(reference.laplacian, mean, seen)

    def mean(self) -> np.ndarray:
        """(N, 3) mean aligned shape of the registrations added."""
        return self.shape_sum / self.n


def _mean_aligned(registrations) -> np.ndarray:
    """(N, 3) mean of the registrations' aligned points, summed in the given order."""
    total, n = None, 0
    for registration in registrations:
        aligned = registration.to_aligned.apply(registration.points)
        total = aligned.copy() if total is None else total + aligned
        n += 1
    return total / n


def _write_registered(
    out: Path, registration: Registration, reference: ReferenceGrid, record: dict
) -> dict:
    """Write ``registered/<id>.ply`` (+ texture) and ``.json``; return the summary.

    The mesh files are left alone when they already hold this registration (the JSON's
    ``content_sha256`` matches): a cached re-run then skips the texture's PNG encoding,
    the costliest part of writing.
    """
    from morphable.pipeline.cache import digest

    scan_id = record["scan"]
    target = out / "registered" / f"{scan_id}.ply"
    mesh = registration.mesh(reference)
    content = digest(
        "registered-mesh",
        tuple(
            None if a is None else np.asarray(a)
            for a in (mesh.points, mesh.triangles, mesh.uv, mesh.texture, mesh.colours)
        ),
    )
    if not _holds(target, content, mesh.texture is not None):
        write_mesh(target, mesh)
    summary = {
        "scan": scan_id,
        "subject": record["subject"],
        "emotion": record["emotion"],
        "source": record["source"],
        "to_aligned": registration.to_aligned.to_dict(),
        "procrustes_distance_mm": record["procrustes_distance_mm"],
        "vertex_coverage": registration.coverage,
        "texture_coverage": registration.texture_coverage,
        "missing_landmarks": record["missing_landmarks"],
        "landmarks": record["landmarks"],
        "unobserved": {
            "count": int(np.count_nonzero(~registration.covered)),
            "method": record["unobserved_method"],
            "vertices": "filled_vertices",
        },
        "subject_flow": record["subject_flow"],
        "landmark_prior": record["landmark_prior"],
        "plausibility": record["plausibility"],
    }
    holes = np.flatnonzero(~registration.covered).tolist()
    _write_json(
        target.with_suffix(".json"),
        {**summary, "filled_vertices": holes, "content_sha256": content},
    )
    return summary


def _holds(target: Path, content: str, textured: bool) -> bool:
    """Whether ``target`` (and its texture) were written from mesh arrays of digest
    ``content`` (its JSON says so)."""
    record = target.with_suffix(".json")
    if not target.is_file() or not record.is_file():
        return False
    if textured and not target.with_suffix(".png").is_file():
        return False
    try:
        return json.loads(record.read_text()).get("content_sha256") == content
    except (OSError, ValueError):
        return False


def _fit_completion(registered, load, template, reference):
    """The population model predicting unobserved vertices (correspond.completion), from
    at most ``max_training`` of the spilled registrations, read one at a time by
    ``load(scan_id)``."""
    from morphable.correspond.completion import CompletionConfig, _training_rows, fit_completion

    config = CompletionConfig()
    chosen = [registered[i] for i in _training_rows(len(registered), config.max_training)]
    registrations = [load(k) for k in chosen]
    return fit_completion(chosen, registrations, template, reference, config)


def _refine_nicp(registration, scan, template, reference, landmark_vertices, points, valid):
    """The registration refined by non-rigid ICP onto its raw scan (docs/refinement.md)."""
    from dataclasses import replace

    from morphable.correspond.nicp import NICPConfig, refine_registration

    refined, colours = refine_registration(
        registration.points,
        reference.triangles,
        scan.load(),
        landmark_vertices=landmark_vertices,
        scan_landmarks=points,
        valid=valid,
        template_points=registration.to_aligned.inverse().apply(template),
        filled=~registration.covered,
        config=NICPConfig(),
    )
    return replace(registration, points=refined, colours=colours)


def landmark_outliers(
    completion: IncompleteGPAResult,
    *,
    z: float = 3.5,
    floor_mm: float = 1.0,
    max_mm: float | None = MAX_LANDMARK_DEVIATION_MM,
) -> np.ndarray:
    """(k, l) bool: present landmarks implausibly far from the mean after alignment.

    For each landmark, the distances of the shapes' aligned positions from the mean
    (mm, aligned frame) are compared to their median plus ``z`` robust standard
    deviations (1.4826 x MAD, at least ``floor_mm``); and any farther than ``max_mm``
    from the landmark's median aligned position (coordinate-wise) is an outlier
    whatever the others do (a jaw point hidden by a turned head, clicked in the
    photograph, lands on the cheek in front of it on a good share of the scans, which
    the robust spread then absorbs).
    """
    result, valid = completion.result, completion.valid
    distance = np.linalg.norm(result.aligned - result.mean[None], axis=2)  # (k, l)
    outliers = np.zeros_like(valid)
    for j in range(valid.shape[1]):
        present = valid[:, j]
        if present.sum() < 5:
            continue
        d = distance[present, j]
        median = np.median(d)
        spread = max(1.4826 * np.median(np.abs(d - median)), floor_mm)
        outliers[present, j] = d > median + z * spread
    if max_mm is not None:
        # from the landmark's median aligned position: the mean moves towards a corruption
        # that many scans share, the median does not
        aligned = np.where(valid[..., None], result.aligned, np.nan)
        median_shape = np.nanmedian(aligned, axis=0)  # (l, 3); every landmark is present
        far = np.linalg.norm(result.aligned - median_shape[None], axis=2) > max_mm
        outliers |= valid & far
    return outliers


def _scan_fields(scan: Scan) -> tuple:
    """What a task needs of ``scan``, picklable (``Scan.extra`` is a mapping proxy)."""
    return scan.id, scan.path, scan.subject, scan.emotion, scan.texture_path


#: The arrays of a parsed scan kept between the landmark and registration stages
_MESH_ARRAYS = ("points", "triangles", "uv", "triangles_uv", "texture", "colours", "normals")


def _mesh_file(mesh_dir: str, scan_id: str) -> Path:
    return Path(mesh_dir) / f"{hashlib.sha1(scan_id.encode()).hexdigest()}.mesh.npz"


def _keep_mesh(mesh_dir: str | None, scan_id: str, mesh: TexturedMesh) -> None:
    """Store the parsed scan for the registration stage (parsing an OBJ costs far more)."""
    if mesh_dir is None or mesh.landmarks is not None:
        return
    arrays = {name: getattr(mesh, name) for name in _MESH_ARRAYS if getattr(mesh, name) is not None}
    if mesh.texture_path is not None:
        arrays["texture_path"] = np.array(str(mesh.texture_path))
    with atomic_write(_mesh_file(mesh_dir, scan_id), "wb") as handle:
        np.savez(handle, **arrays)


def _load_mesh(scan: Scan, mesh_dir: str | None) -> TexturedMesh:
    """The scan as the landmark stage parsed it (the file is then removed), else read."""
    if mesh_dir is not None:
        path = _mesh_file(mesh_dir, scan.id)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError):  # absent or torn: parse the scan again
            pass
        else:
            path.unlink(missing_ok=True)
            texture_path = arrays.pop("texture_path", None)
            return TexturedMesh(
                **arrays, texture_path=None if texture_path is None else Path(str(texture_path))
            )
    return scan.load()


def _landmark_task(fields: tuple, *, config: CorrespondConfig, mesh_dir: str | None = None):
    """Read one scan, check it and its landmarks.

    Returns ``(points (l, 3), valid (l,), summary)`` (:class:`ScanLandmarks`). With
    ``mesh_dir`` the parsed scan is kept there for the registration stage.
    """
    scan = Scan(*fields)
    mesh = scan.load()
    check_scan_mesh(scan, mesh)
    found = scan_landmarks(scan, mesh, config)
    check_landmarks(found.points, found.valid, found.path)
    _keep_mesh(mesh_dir, scan.id, mesh)
    return found.points, found.valid, found.summary()


def _register_task(item: tuple, *, unwrap, mean_uv, reference, warp, texture_width, mesh_dir=None):
    """Register one scan (:func:`~morphable.correspond.dense.register_scan`)."""
    fields, points, present, transform = item
    return register_scan(
        _load_mesh(Scan(*fields), mesh_dir),
        points,
        valid=present,
        to_aligned=transform,
        unwrap=unwrap,
        mean_landmarks_uv=mean_uv,
        reference=reference,
        warp=warp,
        texture_width=texture_width,
    )


def _refine_task(item: tuple, *, template, reference, landmark_vertices):
    """Refine one registration by non-rigid ICP onto its scan (:func:`_refine_nicp`)."""
    fields, registration, points, present = item
    return _refine_nicp(
        registration, Scan(*fields), template, reference, landmark_vertices, points, present
    )


def _consensus_task(item: tuple, *, reference) -> list:
    """One subject's registrations moved onto the same skin (texture_flow).

    ``item`` is ``(scan fields, registrations, hub)``; returns the registrations, moved
    ones with their colours resampled and ``None`` for scans left alone (no colour). Scans
    are read one at a time (a BU-4DFE subject has hundreds).
    """
    from morphable.correspond.texture_flow import NoColourError, subject_consensus

    fields, registrations, hub = item
    scans = [Scan(*f) for f in fields]
    usable = list(range(len(scans)))
    out: list = [None] * len(scans)
    while True:
        if len(usable) < 2:
            return out
        start = usable.index(hub) if hub in usable else 0
        try:
            moved = subject_consensus(
                [scans[k].load for k in usable],
                [registrations[k].points for k in usable],
                reference,
                hub=start,
            )
        except NoColourError as error:  # rare: leave that scan out and start again
            usable.pop(error.index)
        else:
            break
    for k, points in zip(usable, moved, strict=True):
        out[k] = _moved_to(registrations[k], scans[k].load(), points)
    return out


def _moved_to(registration: Registration, mesh: TexturedMesh, points) -> Registration:
    """``registration`` at ``points`` (N, 3, scan frame, mm), its colours resampled from
    its scan ``mesh`` at their closest surface points."""
    from dataclasses import replace

    from morphable.correspond.texture_flow import CLOSEST_NEIGHBOURS
    from morphable.geometry.closest import closest_points_on_mesh
    from morphable.raster.texture import sample_surface_colours

    hit = closest_points_on_mesh(mesh.points, mesh.triangles, points, k=CLOSEST_NEIGHBOURS)
    return replace(registration, points=points, colours=sample_surface_colours(mesh, hit))


def _recolour_task(item: tuple) -> Registration:
    """A registration at new points, its colours resampled from its scan there."""
    fields, registration, points = item
    return _moved_to(registration, Scan(*fields).load(), points)


def _subject_groups(scan_ids, dataset) -> list[tuple[list[str], int]]:
    """Scans of each subject with more than one (sorted), and the hub: the first neutral
    scan, else the first."""
    by_subject: dict[str, list[str]] = {}
    for scan_id in sorted(scan_ids):
        by_subject.setdefault(dataset[scan_id].subject, []).append(scan_id)
    groups = []
    for members in by_subject.values():
        if len(members) > 1:
            neutral = [k for k, m in enumerate(members) if dataset[m].emotion == "neutral"]
            groups.append((members, neutral[0] if neutral else 0))
    return groups


def _apply_landmark_prior(
    final, dataset, reference, landmark_vertices, prior_config, progress, run
) -> set:
    """Move the registrations ``final`` (scan id -> Registration, updated in place) by the
    landmark prior and resample their colours; the ids of those it moved."""
    from morphable.correspond.landmark_prior import landmark_prior
    from morphable.pipeline.executor import map_items

    ids = list(final)
    moved, predicted = landmark_prior(
        [final[k].points for k in ids],
        reference.triangles,
        landmark_vertices,
        [dataset[k].subject for k in ids],
        prior_config,
    )
    todo = [k for k, ok in enumerate(predicted) if ok]
    outcomes = map_items(
        _recolour_task,
        [(_scan_fields(dataset[ids[k]]), final[ids[k]], moved[k]) for k in todo],
        progress=_stage_progress(progress, "landmark prior"),
        **run,
    )
    pulled = set()
    for k, outcome in zip(todo, outcomes, strict=True):
        if outcome.ok:  # a scan that cannot be read again keeps its registration
            final[ids[k]] = outcome.value
            pulled.add(ids[k])
    return pulled


def _refine_stage_key(template, reference, landmark_vertices) -> str:
    """Hash of what every refinement of this run shares (:func:`_cached_refine_task`)."""
    from morphable.correspond.nicp import NICPConfig
    from morphable.pipeline.cache import digest

    return digest(
        "refine_registration",
        repr(NICPConfig()),
        np.asarray(template, dtype=np.float64),
        np.asarray(reference.triangles),
        np.asarray(landmark_vertices, dtype=np.int64),
    )


def _cached_refine_task(item: tuple, *, cache_dir: str, stage_key: str, **shared):
    """:func:`_refine_task`, stored in / taken from the content-addressed cache.

    The key covers the scan file's bytes, the registration being refined (points,
    colours, covered, transform), the landmarks and ``stage_key``; the entry holds the
    refined points and colours.
    """
    from dataclasses import replace

    from morphable.pipeline.cache import NpzStore, digest, file_digest

    fields, registration, points, present = item
    scan = Scan(*fields)
    key = digest(
        stage_key,
        file_digest(scan.path),
        "none" if scan.texture_path is None else file_digest(scan.texture_path),
        np.asarray(registration.points, dtype=np.float64),
        np.asarray(registration.colours, dtype=np.float64),
        np.asarray(registration.covered, dtype=bool),
        registration.to_aligned.to_dict(),
        np.asarray(points, dtype=np.float64),
        np.asarray(present, dtype=bool),
    )
    store = NpzStore(cache_dir)
    entry = store.load(key)
    if entry is not None:
        return replace(registration, points=entry["points"], colours=entry["colours"])
    refined = _refine_task(item, **shared)
    store.save(key, {"points": np.asarray(refined.points), "colours": np.asarray(refined.colours)})
    return refined


def _registration_stage_key(unwrap, mean_uv, reference, config: CorrespondConfig) -> str:
    """Hash of what every registration of this run shares (see :func:`_cached_register_task`)."""
    from morphable.correspond.dense import ObservationConfig
    from morphable.pipeline.cache import digest

    return digest(
        "register_scan",
        repr(ObservationConfig()),
        unwrap.to_dict(),
        np.asarray(mean_uv, dtype=np.float64),
        reference.to_dict(),
        np.asarray(reference.uv_mm),
        np.asarray(reference.triangles),
        config.warp,
        config.texture_width,
    )


def _cached_register_task(item: tuple, *, cache_dir: str, stage_key: str, **shared):
    """:func:`_register_task`, stored in / taken from the content-addressed cache.

    The key covers the loaded scan (every array of the mesh), its landmarks and valid
    mask, its transform to the aligned frame and ``stage_key``. The stored entry holds
    the registration's arrays; ``to_aligned`` is the transform of the item itself.
    """
    from morphable.pipeline.cache import NpzStore, digest

    fields, points, present, transform = item
    mesh = _load_mesh(Scan(*fields), shared.get("mesh_dir"))
    key = digest(
        stage_key,
        tuple(
            np.asarray(a) if a is not None else None
            for a in (
                mesh.points,
                mesh.triangles,
                mesh.uv,
                mesh.triangles_uv,
                mesh.texture,
                mesh.colours,
            )
        ),
        np.asarray(points, dtype=np.float64),
        np.asarray(present, dtype=bool),
        transform.to_dict(),
    )
    store = NpzStore(cache_dir)
    entry = store.load(key)
    if entry is not None:
        return Registration(
            points=entry["points"],
            colours=entry["colours"],
            texture=entry["texture"] if "texture" in entry else None,
            covered=entry["covered"],
            texture_coverage=float(entry["texture_coverage"]),
            to_aligned=transform,
        )
    registration = register_scan(
        mesh,
        points,
        valid=present,
        to_aligned=transform,
        unwrap=shared["unwrap"],
        mean_landmarks_uv=shared["mean_uv"],
        reference=shared["reference"],
        warp=shared["warp"],
        texture_width=shared["texture_width"],
    )
    arrays = {
        "points": np.asarray(registration.points),
        "colours": np.asarray(registration.colours),
        "covered": np.asarray(registration.covered),
        "texture_coverage": np.float64(registration.texture_coverage),
    }
    if registration.texture is not None:
        arrays["texture"] = np.asarray(registration.texture)
    store.save(key, arrays)
    return registration


def _stage_progress(progress, stage: str):
    if progress is None:
        return None
    return lambda done, total: progress(stage, done, total)


def _write_json(path: Path, data: dict) -> None:
    with atomic_write(path, "w") as handle:
        json.dump(data, handle, indent=1)


def correspond_dataset(
    dataset: Dataset,
    out: Path,
    config: CorrespondConfig = CorrespondConfig(),
    *,
    progress: Callable[[str, int, int], None] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    cache: Path | None = None,
) -> CorrespondResult:
    """Register every scan of ``dataset`` onto one reference topology (thesis 4–5).

    A scan that cannot be read or landmarked is recorded in ``failed`` and skipped; the
    others go on. ``progress(stage, done, total)`` is called after each scan.

    The per-scan stages (reading and landmarks; registration) run through
    :func:`~morphable.pipeline.executor.map_items`: in this process for ``workers``
    None or 1, on a local Dask cluster of ``workers`` processes, or on the Dask
    scheduler at ``scheduler`` (``tcp://host:port``). GPA, the reference, the template
    fill and the writing stay in this process, in scan order: the outputs are the same
    bytes whatever the number of workers.

    With ``cache`` (a folder; ``OUT/cache`` is a good choice, and on a remote cluster
    it must be visible to the workers) each registration is stored under the content
    hash of its inputs (the scan's mesh arrays, its landmarks, its transform to the
    aligned frame, the reference and the stage's options;
    :mod:`morphable.pipeline.cache`): a re-run, or a run after a crash, takes finished
    registrations from it and writes the same outputs as an uninterrupted run.

    Raises
    ------
    MorphableError
        Fewer than two scans could be landmarked.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(f"{_SPILL_PREFIX}*"):  # left by a killed run
        shutil.rmtree(stale, ignore_errors=True)
    # parsed scans wait here between the landmark and registration stages
    mesh_dir = tempfile.mkdtemp(prefix=_SPILL_PREFIX, dir=out)
    try:
        return _correspond(dataset, out, config, progress, workers, scheduler, cache, mesh_dir)
    finally:
        shutil.rmtree(mesh_dir, ignore_errors=True)


def _correspond(dataset, out, config, progress, workers, scheduler, cache, mesh_dir):
    """:func:`correspond_dataset` with a folder ``mesh_dir`` for the parsed scans."""
    from morphable.pipeline.executor import iter_items, map_items

    landmarks: dict[str, np.ndarray] = {}
    valid: dict[str, np.ndarray] = {}
    inputs: dict[str, dict] = {}  # scan id -> ScanLandmarks.summary()
    failed: dict[str, str] = {}
    scans = list(dataset)
    run = {"workers": workers, "scheduler": scheduler}
    outcomes = map_items(
        _landmark_task,
        [_scan_fields(scan) for scan in scans],
        shared={"config": config, "mesh_dir": mesh_dir},
        progress=_stage_progress(progress, "landmarks"),
        **run,
    )
    for scan, outcome in zip(scans, outcomes, strict=True):
        if outcome.ok:
            landmarks[scan.id], valid[scan.id], inputs[scan.id] = outcome.value
        else:
            failed[scan.id] = outcome.error
    sizes = [len(v) for v in landmarks.values()]
    if len(set(sizes)) > 1:
        # the most common count (the larger on a tie) is the scheme; the others fail
        count = max(sorted(set(sizes)), key=lambda n: (sizes.count(n), n))
        for scan_id in [k for k, v in landmarks.items() if len(v) != count]:
            failed[scan_id] = (
                f"{landmark_path(dataset[scan_id], config)}: {len(landmarks[scan_id])} "
                f"landmarks, the other scans have {count}"
            )
            del landmarks[scan_id], valid[scan_id]
    if len(landmarks) < 2:
        reasons = "; ".join(f"{k}: {v}" for k, v in list(failed.items())[:3])
        raise MorphableError(f"need at least 2 landmarked scans, have {len(landmarks)} ({reasons})")

    ids = list(landmarks)
    shapes = np.stack([landmarks[i] for i in ids])
    mask = np.stack([valid[i] for i in ids])
    # A landmark on the surface of fewer than two scans (the jaw outline of a scanner
    # that misses grazing surfaces) is taken at its nearest surface point on every scan:
    # without it the face mask and the warp would lose that stretch of outline.
    rare = mask.sum(axis=0) < 2
    mask[:, rare] = True
    completion = gpa_incomplete(shapes, mask, post_align=True, rescale_to_input=True)
    if config.outlier_z is not None:
        # A landmark far from where the others put it (e.g. a jaw point that a turned
        # head hides, mapped onto the cheek in front of it) is treated as missing.
        outliers = landmark_outliers(completion, z=config.outlier_z)
        # never leave a landmark in fewer than two scans or a scan short of landmarks
        outliers[:, rare | ((mask & ~outliers).sum(axis=0) < 2)] = False
        for k, kept in enumerate(mask & ~outliers):
            if landmark_shortfall(kept):
                outliers[k] = False
        if outliers.any():
            mask &= ~outliers
            completion = gpa_incomplete(shapes, mask, post_align=True, rescale_to_input=True)
    for k, scan_id in enumerate(ids):
        valid[scan_id] = mask[k]
    alignment = completion.result
    unwrap = fit_cylindrical_unwrap(alignment.mean)
    mean_uv = unwrap.apply(alignment.mean)[:, :2]
    reference = build_reference(mean_uv, step=config.grid_step, margin=config.mask_margin)
    result = CorrespondResult(reference, failed=failed)
    implausible = result.implausible

    shared = {
        "unwrap": unwrap,
        "mean_uv": mean_uv,
        "reference": reference,
        "warp": config.warp,
        "texture_width": config.texture_width,
        "mesh_dir": mesh_dir,
    }
    if cache is not None:
        shared["cache_dir"] = str(cache)
        shared["stage_key"] = _registration_stage_key(unwrap, mean_uv, reference, config)
    transforms = dict(zip(ids, alignment.transforms, strict=True))
    distances = dict(zip(ids, alignment.procrustes_distances, strict=True))
    landmark_vertices = cKDTree(reference.uv_mm).query(mean_uv)[1]
    with tempfile.TemporaryDirectory(prefix=_SPILL_PREFIX, dir=out) as spill_dir:
        # Registrations stream to disk as they finish; the sums the template and the
        # mean shape need are added in scan order (the same bytes as summing a list).
        spill = _Spill(Path(spill_dir))
        sums = _OrderedSums(reference.n_points)
        for index, outcome in iter_items(
            _register_task if cache is None else _cached_register_task,
            [
                (_scan_fields(dataset[scan_id]), landmarks[scan_id], valid[scan_id], transform)
                for scan_id, transform in transforms.items()
            ],
            shared=shared,
            progress=_stage_progress(progress, "registration"),
            **run,
        ):
            scan_id = ids[index]
            if outcome.ok:
                spill.save(scan_id, outcome.value)
                sums.add(index, outcome.value)
            else:
                failed[scan_id] = outcome.error
                sums.add(index, None)
            del outcome
        registered = [i for i in ids if i not in failed]
        if not registered:
            raise MorphableError("no scan could be registered")

        # Holes take the mean registered face's shape (see fill_from_template), or the
        # prediction of the other registrations (correspond.completion).
        supported = sums.supported()
        template = sums.template(reference, supported)
        mean_shape = sums.mean()

        def load(scan_id: str) -> Registration:
            """The spilled registration, unobserved where the population is not (above)."""
            registration = spill.load(scan_id, transforms[scan_id])
            if supported[registration.covered].all():
                return registration
            return replace(registration, covered=registration.covered & supported)

        completion = None
        if config.fill == "predict":
            completion = _fit_completion(registered, load, template, reference)
        methods: dict[str, str] = {}  # how each scan's unobserved vertices were filled

        def filled(scan_id: str) -> Registration:
            registration = load(scan_id)
            if completion is not None:
                registration, methods[scan_id] = completion.complete(
                    scan_id, registration, template, reference
                )
            elif config.fill == "template":
                registration = fill_from_template(registration, template, reference)
            methods.setdefault(scan_id, config.fill if not registration.covered.all() else "none")
            return registration

        flowed: set[str] = set()  # scans the subject flow moved
        pulled: set[str] = set()  # scans the landmark prior moved

        def record(scan_id: str) -> dict:
            scan = dataset[scan_id]
            return {
                "scan": scan_id,
                "subject": scan.subject,
                "emotion": scan.emotion,
                "source": str(scan.path),
                "procrustes_distance_mm": float(distances[scan_id]),
                "missing_landmarks": np.flatnonzero(~valid[scan_id]).tolist(),
                "landmarks": inputs[scan_id],
                "unobserved_method": methods.get(scan_id, config.fill),
                "subject_flow": scan_id in flowed,
                "landmark_prior": scan_id in pulled,
            }

        check = PlausibilityCheck(reference.triangles)

        def write(scan_id: str, registration: Registration) -> None:
            plausibility = check.of(registration.points)
            if not plausibility.plausible:
                implausible[scan_id] = plausibility.reason()
            result.registered[scan_id] = _write_registered(
                out,
                registration,
                reference,
                {**record(scan_id), "plausibility": plausibility.as_dict()},
            )

        if config.refine != "nicp":
            # in this process: filling in a Dask worker changed the filled vertices by
            # 1e-14 mm on one test scan (not yet understood), which breaks 1 vs N bytes
            for done, scan_id in enumerate(registered, start=1):
                write(scan_id, filled(scan_id))
                if progress is not None:
                    progress("writing", done, len(registered))
        else:
            # per scan and the costliest stage: tasks like the registrations (their items
            # hold every filled registration in memory)
            final = {scan_id: filled(scan_id) for scan_id in registered}
            shared = {
                "template": template,
                "reference": reference,
                "landmark_vertices": landmark_vertices,
            }
            if cache is not None:
                shared["cache_dir"] = str(cache)
                shared["stage_key"] = _refine_stage_key(template, reference, landmark_vertices)
            outcomes = map_items(
                _refine_task if cache is None else _cached_refine_task,
                [(_scan_fields(dataset[k]), r, landmarks[k], valid[k]) for k, r in final.items()],
                shared=shared,
                progress=_stage_progress(progress, "refinement"),
                **run,
            )
            for scan_id, outcome in zip(list(final), outcomes, strict=True):
                if outcome.ok:
                    final[scan_id] = outcome.value
                else:
                    failed[scan_id] = f"non-rigid refinement failed: {outcome.error}"
                    del final[scan_id]
            if not final:
                raise MorphableError("no registration could be refined")
            if config.subject_flow:
                groups = _subject_groups(final, dataset)
                outcomes = map_items(
                    _consensus_task,
                    [
                        (
                            [_scan_fields(dataset[k]) for k in members],
                            [final[k] for k in members],
                            hub,
                        )
                        for members, hub in groups
                    ],
                    shared={"reference": reference},
                    progress=_stage_progress(progress, "subject flow"),
                    **run,
                )
                for (members, _), outcome in zip(groups, outcomes, strict=True):
                    # a subject whose flow failed keeps its NICP registrations
                    moved = outcome.value if outcome.ok else [None] * len(members)
                    for scan_id, registration in zip(members, moved, strict=True):
                        if registration is not None:
                            final[scan_id] = registration
                            flowed.add(scan_id)
            if config.landmark_prior is not None:
                pulled = _apply_landmark_prior(
                    final,
                    dataset,
                    reference,
                    landmark_vertices,
                    config.landmark_prior,
                    progress,
                    run,
                )
            if len(final) < len(registered):  # the mean shape is over the refined scans
                mean_shape = _mean_aligned(spill.load(k, transforms[k]) for k in final)
            for scan_id, registration in final.items():
                write(scan_id, registration)

    write_mesh(
        out / "reference.ply",
        TexturedMesh(mean_shape, reference.triangles, uv=reference.texture_uv),
    )
    _write_json(
        out / "reference.json",
        {
            "format": "morphable-reference/1",
            "warp": config.warp,
            "refine": config.refine,
            "subject_flow": config.refine == "nicp" and config.subject_flow,
            "landmark_prior": config.refine == "nicp" and config.landmark_prior is not None,
            "grid": reference.to_dict(),
            "texture_width": config.texture_width,
            "cylinder": unwrap.to_dict(),
            "mean_landmarks_aligned_mm": alignment.mean.tolist(),
            "mean_landmarks_uv_mm": mean_uv.tolist(),
            "landmark_vertices": landmark_vertices.tolist(),
            "gpa": {"converged": alignment.converged, "n_iter": alignment.n_iter},
            "scans": sorted(result.registered),
        },
    )
    _write_json(
        out / "correspond.json",
        {
            "registered": [result.registered[k] for k in sorted(result.registered)],
            "failed": [{"scan": k, "reason": v} for k, v in sorted(failed.items())],
            "implausible": [{"scan": k, "reason": v} for k, v in sorted(implausible.items())],
        },
    )
    return result

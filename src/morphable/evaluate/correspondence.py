"""Evaluate a correspondence run against synthetic ground truth (``morphable synth``).

Two errors, both in millimetres:

surface distance
    Distance of each registered vertex (scan frame) to the scan's *true* surface (the
    prior's mesh as posed for that scan, before scanner noise): does the registration lie
    on the face?
dense correspondence error
    Does reference vertex ``j`` land on the same point of the face on every scan? Every
    registered mesh and its true mesh are brought into the prior's canonical frame with
    the true pose and averaged over scans. Each reference vertex's true location is the
    closest point of its mean registered position on the mean true mesh, as a prior
    triangle and barycentric coordinates; on every scan the error is the distance between
    the registered vertex and the true surface point at that same prior location.

Both are summarised by mean, median, 95th and 99th percentile, maximum and the shares of
vertices over 5 and 10 mm, by face region (eyes, nose, mouth, jaw line, cheeks and
forehead — each reference vertex takes the region of the nearest group of true mean
landmarks within :data:`REGION_RADIUS_MM`) and per emotion.

A third figure asks whether each registered face is a face at all: its folds and spikes
(:mod:`morphable.geometry.plausibility`). The floor beside them is the same count on the
true surface sampled at the reference vertices' true locations (the points the error is
measured against) with the reference's triangles: the truth, edge for edge.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from morphable.correspond.folder import (
    CorrespondFolder,
    read_registered,
    read_registered_mesh,
    read_summary,
)
from morphable.errors import MorphableError
from morphable.geometry.closest import closest_points_on_mesh
from morphable.geometry.plausibility import Plausibility, PlausibilityCheck

__all__ = [
    "REGIONS",
    "CorrespondenceEvaluation",
    "ErrorSummary",
    "PlausibilitySummary",
    "evaluate_correspondence",
    "true_surface_in_correspondence",
]

#: Regions and the iBUG landmarks that define them.
REGIONS = {
    "eyes": np.r_[36:48, 17:27],
    "nose": np.r_[27:36],
    "mouth": np.r_[48:68],
    "jaw line": np.r_[0:17],
}
#: A reference vertex belongs to a region when within this distance of one of its
#: landmarks (mean true face); otherwise to "cheeks and forehead".
REGION_RADIUS_MM = 15.0
OTHER_REGION = "cheeks and forehead"


#: Errors above these, mm, are counted as a share of all vertices (the tail).
TAIL_THRESHOLDS_MM = (5.0, 10.0)


@dataclass(frozen=True)
class ErrorSummary:
    """Mean, median, 95th and 99th percentile, maximum, tail shares and count of a set of
    errors, mm. ``over_5mm`` and ``over_10mm`` are fractions of ``count`` in [0, 1]."""

    mean: float
    median: float
    p95: float
    count: int
    p99: float = float("nan")
    max: float = float("nan")
    over_5mm: float = float("nan")
    over_10mm: float = float("nan")

    @classmethod
    def of(cls, errors: np.ndarray) -> ErrorSummary:
        errors = np.asarray(errors, dtype=np.float64).ravel()
        if errors.size == 0:
            return cls(float("nan"), float("nan"), float("nan"), 0)
        over_5, over_10 = (float(np.mean(errors > t)) for t in TAIL_THRESHOLDS_MM)
        return cls(
            float(errors.mean()),
            float(np.median(errors)),
            float(np.percentile(errors, 95)),
            int(errors.size),
            p99=float(np.percentile(errors, 99)),
            max=float(errors.max()),
            over_5mm=over_5,
            over_10mm=over_10,
        )

    def as_dict(self) -> dict:
        return {
            "mean_mm": self.mean,
            "median_mm": self.median,
            "p95_mm": self.p95,
            "p99_mm": self.p99,
            "max_mm": self.max,
            "share_over_5mm": self.over_5mm,
            "share_over_10mm": self.over_10mm,
            "count": self.count,
        }


@dataclass(frozen=True)
class PlausibilitySummary:
    """Folds and spikes of a set of meshes: pooled shares, the worst mesh, and the
    implausible ones (:attr:`Plausibility.plausible` false) with their reasons."""

    fold_share: float
    spike_share: float
    worst_fold_share: float
    worst_spike_share: float
    implausible: dict[str, str]
    count: int

    @classmethod
    def of(cls, faces: dict[str, Plausibility]) -> PlausibilitySummary:
        values = list(faces.values())
        if not values:
            return cls(0.0, 0.0, 0.0, 0.0, {}, 0)
        interior = sum(p.interior_edges for p in values)
        edges = sum(p.edges for p in values)
        return cls(
            fold_share=sum(p.folds for p in values) / interior if interior else 0.0,
            spike_share=sum(p.spikes for p in values) / edges if edges else 0.0,
            worst_fold_share=max(p.fold_share for p in values),
            worst_spike_share=max(p.spike_share for p in values),
            implausible={k: p.reason() for k, p in faces.items() if not p.plausible},
            count=len(values),
        )

    def as_dict(self) -> dict:
        return {
            "fold_share": self.fold_share,
            "spike_share": self.spike_share,
            "worst_fold_share": self.worst_fold_share,
            "worst_spike_share": self.worst_spike_share,
            "implausible": self.implausible,
            "count": self.count,
        }


@dataclass(frozen=True)
class CorrespondenceEvaluation:
    """Result of :func:`evaluate_correspondence`.

    ``surface`` and ``correspondence`` summarise all vertices of all scans;
    ``surface_covered`` only the vertices that had scan data (not filled);
    ``by_region`` / ``by_emotion`` split the correspondence error; ``per_scan`` holds
    each scan's mean errors and its fold and spike shares. ``plausibility`` counts folds
    and spikes on the registered faces, ``truth_plausibility`` on the true surfaces of
    the same scans sampled at the reference vertices' true locations (the floor).
    ``vertex_error`` ((N,) mm) is each reference vertex's mean correspondence error over
    the scans and ``vertex_region`` ((N,) str) its region, for heat maps (not in
    :meth:`as_dict`).
    """

    surface: ErrorSummary
    surface_covered: ErrorSummary
    correspondence: ErrorSummary
    by_region: dict[str, ErrorSummary]
    by_emotion: dict[str, ErrorSummary]
    per_scan: dict[str, dict]
    n_scans: int
    plausibility: PlausibilitySummary | None = None
    truth_plausibility: PlausibilitySummary | None = None
    vertex_error: np.ndarray | None = field(default=None, repr=False, compare=False)
    vertex_region: np.ndarray | None = field(default=None, repr=False, compare=False)

    def as_dict(self) -> dict:
        return {
            "n_scans": self.n_scans,
            "surface_distance": self.surface.as_dict(),
            "surface_distance_covered": self.surface_covered.as_dict(),
            "correspondence_error": self.correspondence.as_dict(),
            "correspondence_by_region": {k: v.as_dict() for k, v in self.by_region.items()},
            "correspondence_by_emotion": {k: v.as_dict() for k, v in self.by_emotion.items()},
            "plausibility": self.plausibility.as_dict() if self.plausibility else None,
            "truth_plausibility": (
                self.truth_plausibility.as_dict() if self.truth_plausibility else None
            ),
            "per_scan": self.per_scan,
        }


def _truth_path(truth_root: Path, source: Path, scan_id: str) -> Path:
    candidate = source.with_name(source.stem + ".gt.npz")
    if candidate.is_file():
        return candidate
    return truth_root / (scan_id + ".gt.npz")


def evaluate_correspondence(
    run: str | Path,
    truth: str | Path,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> CorrespondenceEvaluation:
    """Measure a ``morphable correspond`` output folder against synthetic ground truth.

    Parameters
    ----------
    run : path-like
        The correspondence output folder (``correspond.json``, ``registered/``).
    truth : path-like
        The ``morphable synth`` dataset folder (``prior.npz`` and ``<id>.gt.npz`` files).

    Raises
    ------
    MorphableError
        A file is missing, or the run registered no scan with ground truth.
    """
    run, truth = Path(run), Path(truth)
    registered, prior_triangles = _registered_and_prior(run, truth)

    canonical_reg, canonical_true, emotions, ids = [], [], [], []
    surface, surface_covered, per_scan = [], [], {}
    registered_check, faces = None, {}
    for done, entry in enumerate(registered, start=1):
        scan_id = entry["scan"]
        true_points, rotation, translation = _scan_truth(truth, entry)
        mesh = read_registered_mesh(run, scan_id)
        hit = closest_points_on_mesh(true_points, prior_triangles, mesh.points)
        covered = _covered(run, scan_id, mesh.n_points)
        surface.append(hit.distances)
        surface_covered.append(hit.distances[covered])
        # scan frame -> canonical: p = R^T (q - t)
        canonical_reg.append((mesh.points - translation) @ rotation)
        canonical_true.append((true_points - translation) @ rotation)
        emotions.append(entry.get("emotion", "unknown"))
        ids.append(scan_id)
        if registered_check is None:
            registered_check = PlausibilityCheck(mesh.triangles)
        faces[scan_id] = registered_check.of(mesh.points)
        per_scan[scan_id] = {
            "surface_distance_mean_mm": float(hit.distances.mean()),
            "fold_share": faces[scan_id].fold_share,
            "spike_share": faces[scan_id].spike_share,
        }
        if progress is not None:
            progress(done, len(registered))

    reg = np.stack(canonical_reg)  # (k, N, 3)
    tru = np.stack(canonical_true)  # (k, n, 3)
    mean_true = tru.mean(axis=0)
    location, true_at = _true_locations(reg, tru, prior_triangles)
    errors = np.linalg.norm(reg - true_at, axis=2)  # (k, N)
    true_faces = {}
    for k, scan_id in enumerate(ids):
        per_scan[scan_id]["correspondence_error_mean_mm"] = float(errors[k].mean())
        # the floor: the true surface sampled at the reference's own vertices and drawn
        # with its triangles, so truth and registration compare edge for edge
        true_faces[scan_id] = registered_check.of(true_at[k])

    with np.load(truth / "prior.npz") as prior:
        landmark_vertices = prior["landmarks"].astype(np.int64)
    mean_landmarks = mean_true[landmark_vertices]
    region = _regions(location.points, mean_landmarks)
    by_region = {
        name: ErrorSummary.of(errors[:, region == name]) for name in [*REGIONS, OTHER_REGION]
    }
    emotions_arr = np.array(emotions)
    by_emotion = {e: ErrorSummary.of(errors[emotions_arr == e]) for e in sorted(set(emotions))}
    return CorrespondenceEvaluation(
        surface=ErrorSummary.of(np.concatenate(surface)),
        surface_covered=ErrorSummary.of(np.concatenate(surface_covered)),
        correspondence=ErrorSummary.of(errors),
        by_region=by_region,
        by_emotion=by_emotion,
        per_scan=per_scan,
        n_scans=len(ids),
        plausibility=PlausibilitySummary.of(faces),
        truth_plausibility=PlausibilitySummary.of(true_faces),
        vertex_error=errors.mean(axis=0),
        vertex_region=region.astype(str),
    )


def true_surface_in_correspondence(run: str | Path, truth: str | Path) -> dict[str, np.ndarray]:
    """The true surface at every reference vertex of every registered scan, scan frame.

    The truth :func:`evaluate_correspondence` measures the dense correspondence error
    against: each reference vertex's true location is the closest point of its mean
    registered position (prior's canonical frame, over all registered scans of ``run``)
    on the mean true mesh, and on each scan its true point is the scan's true surface at
    that same prior location, here mapped back into the scan's own frame (the frame of
    ``registered/<id>.ply``), so that a registration minus its truth is its
    correspondence error.

    Parameters
    ----------
    run : path-like
        The correspondence output folder (``correspond.json``, ``registered/``).
    truth : path-like
        The ``morphable synth`` dataset folder (``prior.npz`` and ``<id>.gt.npz`` files).

    Returns
    -------
    dict of str to (N, 3) float64
        Scan id -> the true surface point of each of the ``N`` reference vertices, mm,
        in ``correspond.json``'s order of the registered scans.

    Raises
    ------
    MorphableError
        A file is missing, or the run registered no scan with ground truth.
    """
    run, truth = Path(run), Path(truth)
    registered, prior_triangles = _registered_and_prior(run, truth)
    reg, tru, poses = [], [], []
    for entry in registered:
        true_points, rotation, translation = _scan_truth(truth, entry)
        mesh = read_registered_mesh(run, entry["scan"])
        reg.append((mesh.points - translation) @ rotation)
        tru.append((true_points - translation) @ rotation)
        poses.append((rotation, translation))
    _, true_at = _true_locations(np.stack(reg), np.stack(tru), prior_triangles)
    # canonical -> scan frame: q = R p + t
    return {
        entry["scan"]: true_at[k] @ rotation.T + translation
        for k, (entry, (rotation, translation)) in enumerate(zip(registered, poses, strict=True))
    }


def _registered_and_prior(run: Path, truth: Path) -> tuple[list[dict], np.ndarray]:
    """``correspond.json``'s registered entries and the prior's ``(M, 3)`` triangles."""
    summary_path, prior_path = CorrespondFolder(run).summary, truth / "prior.npz"
    for path in (summary_path, prior_path):
        if not path.is_file():
            raise MorphableError(f"{path}: not found")
    registered = read_summary(run).registered
    if not registered:
        raise MorphableError(f"{summary_path}: no registered scans")
    with np.load(prior_path) as prior:
        return registered, prior["triangles"].astype(np.int64)


def _scan_truth(truth: Path, entry: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A registered scan's true points ``(n, 3)`` (scan frame, mm) and its true pose
    (rotation ``(3, 3)``, translation ``(3,)``: scan = R canonical + t)."""
    scan_id = entry["scan"]
    gt_path = _truth_path(truth, Path(entry["source"]), scan_id)
    if not gt_path.is_file():
        raise MorphableError(f"{gt_path}: ground truth not found for scan {scan_id}")
    with np.load(gt_path) as gt:
        return gt["points"].astype(np.float64), gt["rotation"], gt["translation"]


def _true_locations(reg: np.ndarray, tru: np.ndarray, prior_triangles: np.ndarray):
    """Each reference vertex's true location on the prior (closest point of its mean
    registered position on the mean true mesh) and its true point on every scan
    ``(k, N, 3)``, from canonical registrations ``(k, N, 3)`` and truths ``(k, n, 3)``."""
    location = closest_points_on_mesh(tru.mean(axis=0), prior_triangles, reg.mean(axis=0))
    corners = prior_triangles[location.triangles]  # (N, 3)
    return location, np.einsum("nc,kncd->knd", location.barycentric, tru[:, corners])


def _covered(run: Path, scan_id: str, n_points: int) -> np.ndarray:
    """Vertices that had scan data: all but the registration's ``filled_vertices``."""
    covered = np.ones(n_points, dtype=bool)
    if CorrespondFolder(run).registered_record(scan_id).is_file():
        covered[read_registered(run, scan_id).filled_vertices] = False
    return covered


def _regions(points: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """Region name of every point: the nearest landmark group within the radius."""
    names = np.full(len(points), OTHER_REGION, dtype=object)
    best = np.full(len(points), np.inf)
    for name, indices in REGIONS.items():
        d = np.linalg.norm(points[:, None, :] - landmarks[indices][None], axis=2).min(axis=1)
        take = (d < REGION_RADIUS_MM) & (d < best)
        names[take] = name
        best[take] = d[take]
    return names

"""Quality assurance of automatic landmarks: which scans need a human look first.

The thesis (3.3) assesses every automatic result and corrects it by hand; with
thousands of BU-4DFE frames a ranked list of likely failures decides where that time
goes. A scan is flagged when

* no face was found (or the scan could not be read): ``reasons`` holds the error;
* its landmark shape is an outlier: after similarity (Procrustes) alignment to the
  batch's robust mean shape, its RMS residual is far above the batch's — more than
  ``z_threshold`` robust standard deviations (``1.4826 x MAD``) above the median. A
  detector that locks onto the wrong structure, or a configuration swapped left/right,
  gives a residual many times the spread of honest expression and identity variation;
* points of the eyes, brows, nose or outer lips fell off the textured surface
  (``texture_to_mesh`` status ``off_surface``). Off-surface jaw points (0-16: the face
  outline, often beyond a scan's grazing edge) and inner-lip points (60-67 and 104-111:
  over an open mouth's hole) are counted in ``n_off_surface`` but are not a reason on
  their own — on synthetic BU-4DFE-like scans 7-16 of them per scan are normal.

Shapes are the mesh landmarks (mm) when every judged scan has them, else the texture
landmarks (pixels); a 112-point set is judged on its first 68 points when the batch
mixes schemes. With fewer than ``min_batch`` shapes no residual is flagged (there is no
"rest" to compare with), though residuals are still reported.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from morphable.alignment.procrustes import procrustes
from morphable.geometry.landmarks import Landmarks
from morphable.io.atomic import atomic_write
from morphable.landmarks.texture_to_mesh import STATUS_OFF_SURFACE

__all__ = [
    "QAEntry",
    "ScanLandmarks",
    "qa_report",
    "shape_residuals",
    "write_qa_report",
]

#: Default outlier threshold in robust standard deviations (Iglewicz & Hoaglin's 3.5
#: for the modified z-score).
Z_THRESHOLD = 3.5
#: Fewest shapes for which an outlier test is meaningful.
MIN_BATCH = 5
#: Normal-consistency constant: 1.4826 x MAD estimates the standard deviation.
_MAD_TO_SD = 1.4826
#: MAD floor as a fraction of the median residual, so that a batch of near-identical
#: shapes (synthetic data) does not flag tiny differences.
_MAD_FLOOR = 0.05
#: Robust mean-shape iterations (align to the median shape, re-take the median).
_MEAN_ITERATIONS = 5
#: Points that may legitimately fall off a scan's surface: the jaw outline and the inner
#: lips (iBUG indices, and the 112-scheme's inner-lip extras).
_EDGE_POINTS = frozenset(range(0, 17)) | frozenset(range(60, 68)) | frozenset(range(104, 112))


@dataclass(frozen=True, eq=False)
class ScanLandmarks:
    """The landmarking outcome of one scan.

    Attributes
    ----------
    scan_id : str
    texture_landmarks : Landmarks or None
        ``space="image"``: pixels of the scan's texture image.
    mesh_landmarks : Landmarks or None
        ``space="mesh"``: mm, scan frame.
    source : str
        Where the 2D points came from: ``"texture"`` (detected in the texture image),
        ``"render"`` (detected in a frontal render), ``"manual"`` (a hand-corrected
        ``.pts``), or ``""`` when landmarking failed.
    status : tuple of str
        Per-point mapping status (``"ok"``, ``"ambiguous"``, ``"off_surface"``).
    score : float
        Detector confidence (NaN for manual or failed).
    error : str
        Empty on success, else what went wrong (no face, unreadable file ...).
    files : tuple of Path
        Files written for this scan.
    """

    scan_id: str
    texture_landmarks: Landmarks | None = None
    mesh_landmarks: Landmarks | None = None
    source: str = ""
    status: tuple[str, ...] = ()
    score: float = float("nan")
    error: str = ""
    files: tuple[Path, ...] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        """True when landmarks were produced."""
        return not self.error and (
            self.texture_landmarks is not None or self.mesh_landmarks is not None
        )

    @property
    def n_off_surface(self) -> int:
        """Points that fell on no UV triangle."""
        return sum(s == STATUS_OFF_SURFACE for s in self.status)

    @property
    def n_off_surface_inner(self) -> int:
        """Off-surface points that should lie on the surface (not jaw, not inner lips)."""
        return sum(
            s == STATUS_OFF_SURFACE and i not in _EDGE_POINTS for i, s in enumerate(self.status)
        )


@dataclass(frozen=True)
class QAEntry:
    """One scan's line of the QA report.

    Attributes
    ----------
    scan_id : str
    flagged : bool
        True when any reason was found.
    reasons : tuple of str
        Human-readable reasons, most serious first.
    residual : float
        RMS Procrustes residual relative to the mean shape's RMS size (dimensionless);
        NaN when the scan has no landmarks.
    robust_z : float
        ``(residual - median) / (1.4826 MAD)`` over the batch; NaN when not computed.
    n_off_surface : int
    source : str
    """

    scan_id: str
    flagged: bool
    reasons: tuple[str, ...]
    residual: float
    robust_z: float
    n_off_surface: int
    source: str

    def sort_key(self) -> tuple:
        """Worst first: failures, then flagged by z, then the rest by z; then id."""
        failed = self.source == ""
        z = self.robust_z if math.isfinite(self.robust_z) else -math.inf
        return (not failed, not self.flagged, -z, -self.n_off_surface, self.scan_id)


def _normalise(shape: np.ndarray) -> np.ndarray:
    centred = shape - shape.mean(axis=0)
    size = np.sqrt((centred**2).sum(axis=1).mean())
    return centred / size if size > 0 else centred


def shape_residuals(shapes: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Similarity-aligned residual of each shape to the robust mean shape.

    The mean shape is the coordinate-wise median of the shapes after similarity
    alignment to it, iterated from the first shape (a robust variant of generalised
    Procrustes analysis, thesis 4: a few gross outliers do not move it).

    Parameters
    ----------
    shapes : sequence of (l, d) float
        Corresponding landmark sets, all the same shape.

    Returns
    -------
    residuals : (s,) float64
        RMS point distance after alignment, relative to the mean shape's RMS radius.
    mean : (l, d) float64
        The mean shape, centred, unit RMS radius.

    Examples
    --------
    >>> square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> shapes = [square, 2 * square + 3, square[[0, 1, 3, 2]]]
    >>> residuals, _ = shape_residuals(shapes)
    >>> [round(float(r), 6) for r in residuals[:2]], bool(residuals[2] > 0.3)
    ([0.0, 0.0], True)
    """
    stack = np.stack([np.asarray(s, dtype=np.float64) for s in shapes])
    if stack.ndim != 3 or stack.shape[1] < 3:
        raise ValueError(f"shapes must be (s, l >= 3, d) points, got {stack.shape}")
    mean = _normalise(stack[0])
    aligned = stack
    for _ in range(_MEAN_ITERATIONS):
        aligned = np.stack([procrustes(s, mean).transform.apply(s) for s in stack])
        mean = _normalise(np.median(aligned, axis=0))
    aligned = np.stack([procrustes(s, mean).transform.apply(s) for s in stack])
    residuals = np.sqrt(((aligned - mean) ** 2).sum(axis=2).mean(axis=1))
    return residuals, mean


def qa_report(
    results: Sequence[ScanLandmarks],
    *,
    z_threshold: float = Z_THRESHOLD,
    min_batch: int = MIN_BATCH,
) -> list[QAEntry]:
    """Rank a batch of landmarking results, worst first.

    Parameters
    ----------
    results : sequence of ScanLandmarks
    z_threshold : float, keyword-only
        Robust z-score above which a residual is an outlier.
    min_batch : int, keyword-only
        Fewest landmarked scans for the outlier test.

    Returns
    -------
    list of QAEntry
        Sorted by :meth:`QAEntry.sort_key`: failed scans, then flagged ones by
        decreasing robust z, then the rest.
    """
    judged = [r for r in results if r.ok]
    use_mesh = bool(judged) and all(r.mesh_landmarks is not None for r in judged)

    def shape_of(r: ScanLandmarks) -> np.ndarray:
        lm = r.mesh_landmarks if use_mesh else r.texture_landmarks
        return lm.points

    residual = {}
    z = {}
    shapes = [shape_of(r) for r in judged if (use_mesh or r.texture_landmarks is not None)]
    ids = [r.scan_id for r in judged if (use_mesh or r.texture_landmarks is not None)]
    if shapes:
        n_points = min(len(s) for s in shapes)
        if any(len(s) != n_points for s in shapes):
            n_points = min(n_points, 68)
        res, _ = shape_residuals([s[:n_points] for s in shapes])
        median = float(np.median(res))
        mad = float(np.median(np.abs(res - median)))
        spread = _MAD_TO_SD * max(mad, _MAD_FLOOR * median)
        for sid, r in zip(ids, res, strict=True):
            residual[sid] = float(r)
            z[sid] = float((r - median) / spread) if spread > 0 else 0.0
    test_outliers = len(shapes) >= min_batch
    entries = []
    for r in results:
        reasons = []
        if r.error:
            reasons.append(r.error)
        elif not r.ok:
            reasons.append("no landmarks")
        zi = z.get(r.scan_id, float("nan"))
        if test_outliers and math.isfinite(zi) and zi > z_threshold:
            reasons.append(
                f"landmark shape is an outlier: Procrustes residual {residual[r.scan_id]:.3f}"
                f" is {zi:.1f} robust SD above the batch median"
            )
        if r.n_off_surface_inner:
            reasons.append(
                f"{r.n_off_surface_inner} eye/brow/nose/lip point(s) off the textured surface"
            )
        entries.append(
            QAEntry(
                scan_id=r.scan_id,
                flagged=bool(reasons),
                reasons=tuple(reasons),
                residual=residual.get(r.scan_id, float("nan")),
                robust_z=zi,
                n_off_surface=r.n_off_surface,
                source=r.source if r.ok else "",
            )
        )
    entries.sort(key=QAEntry.sort_key)
    return entries


def _row(entry: QAEntry) -> dict:
    return {
        "scan_id": entry.scan_id,
        "flagged": entry.flagged,
        "source": entry.source,
        "residual": None if math.isnan(entry.residual) else round(entry.residual, 6),
        "robust_z": None if math.isnan(entry.robust_z) else round(entry.robust_z, 3),
        "n_off_surface": entry.n_off_surface,
        "reasons": list(entry.reasons),
    }


def write_qa_report(path: str | Path, entries: Sequence[QAEntry]) -> Path:
    """Write a QA report as CSV (``.csv``) or JSON (``.json``), atomically.

    CSV columns: ``scan_id, flagged, source, residual, robust_z, n_off_surface,
    reasons`` (reasons joined by ``"; "``, empty numbers for NaN). JSON: a list of
    objects with the same keys (``reasons`` a list, ``null`` for NaN), in the given
    order.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    rows = [_row(e) for e in entries]
    suffix = path.suffix.lower()
    if suffix == ".json":
        text = json.dumps(rows, indent=1) + "\n"
    elif suffix == ".csv":
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=list(_row(QAEntry("", False, (), 0, 0, 0, ""))))
        writer.writeheader()
        for row in rows:
            writer.writerow(
                {
                    **row,
                    "residual": "" if row["residual"] is None else row["residual"],
                    "robust_z": "" if row["robust_z"] is None else row["robust_z"],
                    "reasons": "; ".join(row["reasons"]),
                }
            )
        text = buffer.getvalue()
    else:
        raise ValueError(f"{path}: QA report must be .csv or .json")
    with atomic_write(path, "w", newline="") as handle:
        handle.write(text)
    return path

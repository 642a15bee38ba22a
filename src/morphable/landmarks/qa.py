"""Quality assurance of automatic landmarks: which scans need a human look first.

The thesis (3.3) assesses every automatic result and corrects it by hand; with
thousands of BU-4DFE frames a ranked list of likely failures decides where that time
goes. Each scan gets a *severity* and reasons; the report lists failures first, then
gross errors, then the other flags, then the rest (:meth:`QAEntry.sort_key`).

Severity 0, failed
    No face was found, the scan could not be read, or a hand-marked file is unusable.
Severity 1, gross (listed before every other flag)
    * a landmark count that is no scheme's (68 or 112 are; a 5-point ``.pts`` is not);
    * a degenerate configuration (all points collinear or coincident);
    * upside down: in the texture image the eyes lie below the mouth, in 3D they lie
      below the mouth along the scan's *up* direction (when known, see
      :mod:`morphable.landmarks.orientation`), or the similarity alignment to the
      batch's mean shape needs a rotation of more than :data:`MAX_ROTATION_DEG` away
      from the batch's typical one;
    * wrong unit: the outer eye corners (36, 45) of mesh landmarks lie outside
      :data:`EYE_SPAN_MM` apart (a scan in cm, m or inches read as mm), or the shape's
      size differs from the batch median by more than :data:`SIZE_RATIO`;
    * a gross point: a point more than :data:`GROSS_ERROR_MM` from the position the
      batch's landmark model predicts for it (below; :data:`JAW_GROSS_ERROR_MM` for
      the jaw contour, 2-4 and 12-14, whose marked position moves with the head's yaw,
      and :data:`JAW_END_GROSS_ERROR_MM` for its ends by the ears; the lower jaw and
      chin, 5-11, which face the camera, are held to :data:`GROSS_ERROR_MM`);
    * mesh landmarks off the scan's surface (when the surface distances are known):
      median distance above :data:`SURFACE_TOLERANCE_MM`;
    * the chin landmark (8) on the neck: more than :data:`CHIN_NECK_MM` behind the
      front of the scan's chin (when measured: only when the nose tip passes its test,
      see :func:`morphable.landmarks.profile.chin_depth`).
Severity 2, flagged
    * the landmark shape is an outlier: after similarity (Procrustes) alignment to the
      batch's robust mean shape its RMS residual is more than ``z_threshold`` robust
      standard deviations above the median; the robust SD is ``1.4826 x MAD`` floored
      at :data:`_MAD_FLOOR` of the median and at :data:`Z_SPREAD_FLOOR` (so a batch
      of near-identical shapes cannot give a z-score of millions);
    * :data:`MIN_INNER_OFF` or more eye, brow, nose or outer-lip points farther than
      :data:`SURFACE_TOLERANCE_PX` from the textured surface (a point within the
      snapping tolerance of the surface is not a flag: it is snapped onto it; one or
      two beyond it are missing points, which the correspondence tolerates).
      Off-surface jaw points (0-16: the face outline, often beyond a scan's grazing
      edge) and inner-lip points (60-67 and 104-111: over an open mouth's hole) are
      counted in ``n_off_surface`` only;
    * the nose-tip landmark (30) farther than :data:`NOSE_TIP_MM` from the scan's
      geometric nose tip (when measured, see :func:`nose_tip_offset`);
    * the lip line (inner-lip midpoints 62, 66) farther than :data:`MOUTH_MM` above or
      below the scan's, found on its midline profile (when measured: only when the
      nose tip passes its test, see :func:`morphable.landmarks.profile.mouth_offset`).

The landmark model
    Per scan, a point-distribution model of the *other* scans of the batch (those whose
    shape is not an outlier): their shapes similarity-aligned to the robust mean in mm,
    its first modes (at most :data:`MODEL_MODES`), fitted to the scan by iteratively
    reweighted ridge regression (Huber weights, scale :data:`_HUBER_MM`) so a few wrong
    points do not pull the fit. Points off the surface beyond tolerance are missing:
    they take no part (imputed by the mean in the models) and are not judged. A
    point's *predicted position* is the fit's; its distance is reported per point.
    Needs mesh landmarks and at least ``min_batch`` shapes.

Shapes are the mesh landmarks (mm) when every judged scan has them, else the texture
landmarks (pixels); a 112-point set is judged on its first 68 points when the batch
mixes schemes. With fewer than ``min_batch`` shapes no residual or model test is made
(there is no "rest" to compare with), though residuals are still reported.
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
from morphable.landmarks.profile import geometric_nose_tip
from morphable.landmarks.texture_to_mesh import STATUS_OFF_SURFACE

__all__ = [
    "CHIN_NECK_MM",
    "GROSS_ERROR_MM",
    "MOUTH_MM",
    "NOSE_TIP_MM",
    "QA_CSV",
    "QA_JSON",
    "VALID_COUNTS",
    "QAEntry",
    "ScanLandmarks",
    "gross_thresholds",
    "nose_tip_offset",
    "qa_csv_cells",
    "qa_report",
    "read_qa_report",
    "shape_residuals",
    "write_qa_report",
]

#: The QA report's file names (in the landmark folder, or the dataset root).
QA_CSV = "landmarks_qa.csv"
QA_JSON = "landmarks_qa.json"
#: Default outlier threshold in robust standard deviations (Iglewicz & Hoaglin's 3.5
#: for the modified z-score).
Z_THRESHOLD = 3.5
#: Fewest shapes for which an outlier test is meaningful.
MIN_BATCH = 5
#: Landmark counts of the schemes (iBUG 68, and 68 + 44 eye/lip points).
VALID_COUNTS = (68, 112)
#: A point farther than this from its model-predicted position is a gross error, mm.
GROSS_ERROR_MM = 15.0
#: The same for the jaw contour (2-4, 12-14), mm: where an annotator marks the visible face
#: outline moves over the cheek with the head's yaw; set above how far true annotations of
#: synthetic scans lie from a leave-one-out model's prediction (docs/landmark-scheme.md).
JAW_GROSS_ERROR_MM = 40.0
#: The same for the contour's two ends on each side (0, 1, 15, 16), mm: they start at
#: the ear and hardly slide with yaw (docs/landmark-scheme.md), and a point on the ear is
#: just beyond them.
JAW_END_GROSS_ERROR_MM = 20.0
_JAW_ENDS = (0, 1, 15, 16)
#: The lower jaw and chin (5-11) face the camera for the usual head turns (they are not
#: part of the sliding contour, :data:`morphable.correspond.inputs.CONTOUR_SEMILANDMARKS`):
#: they get :data:`GROSS_ERROR_MM`. True annotations of 90 synthetic scans (varied
#: population) lie at most 5.7-10.5 mm from their leave-one-out prediction there.
_CHIN = tuple(range(5, 12))
#: Texture-space distance from the textured surface within which a point is snapped
#: onto it rather than flagged, pixels.
SURFACE_TOLERANCE_PX = 3.0
#: Fewest eye/brow/nose/outer-lip points beyond tolerance that flag a scan: one or two
#: in a scanner's hole over an eye are missing points the correspondence handles.
MIN_INNER_OFF = 3
#: Median distance of mesh landmarks from the scan surface above which they are off it, mm.
SURFACE_TOLERANCE_MM = 2.0
#: Largest distance of the nose-tip landmark from the geometric nose tip, mm.
NOSE_TIP_MM = 8.0
#: A mouth whose lip line (inner-lip midpoints) lies farther than this from the scan's
#: (:func:`morphable.landmarks.profile.mouth_offset`) is flagged, mm. The landmark stage
#: moves a detected mouth that is off by more than 4 mm; this catches the others (hand-
#: marked files, files from elsewhere).
MOUTH_MM = 8.0
#: A chin landmark (iBUG 8) farther than this behind the front of the scan's chin
#: (:func:`morphable.landmarks.profile.chin_depth`) lies on the neck: a gross error, mm.
#: True annotations lie at most 33 mm behind on three synthetic populations, and dlib's
#: chins within 15 mm of the truth at most 42 mm; those on the neck lie 50-120 mm behind.
#: The landmark stage moves a detected one to the scan's menton.
CHIN_NECK_MM = 50.0
#: Largest rotation of a shape's alignment to the mean away from the batch's, degrees.
MAX_ROTATION_DEG = 60.0
#: Plausible distance of the outer eye corners (iBUG 36 and 45) in mm: adults measure
#: ~85-105 mm (biocular width), children and detector spread widen the range.
EYE_SPAN_MM = (55.0, 140.0)
#: Largest ratio of a shape's size to the batch median (either way).
SIZE_RATIO = 1.6
#: Modes of the leave-one-out landmark model.
MODEL_MODES = 7
#: Normal-consistency constant: 1.4826 x MAD estimates the standard deviation.
_MAD_TO_SD = 1.4826
#: MAD floor as a fraction of the median residual, so that a batch of near-identical
#: shapes (synthetic data) does not flag tiny differences.
_MAD_FLOOR = 0.05
#: Absolute floor of the robust SD of the (dimensionless) residual: 1 % of the shape's
#: RMS radius, ~0.5 mm on a face. Keeps z finite and readable when the batch is identical.
Z_SPREAD_FLOOR = 0.01
#: Robust mean-shape iterations (align to the median shape, re-take the median).
_MEAN_ITERATIONS = 5
#: Huber scale of the model fit's point weights, mm, and its iterations.
_HUBER_MM = 4.0
_IRLS_ITERATIONS = 10
#: Ratio of the second to the first singular value of centred points below which the
#: points are collinear (or coincident).
_COLLINEAR = 1e-3
#: Points that may legitimately fall off a scan's surface: the jaw outline and the inner
#: lips (iBUG indices, and the 112-scheme's inner-lip extras).
_EDGE_POINTS = frozenset(range(0, 17)) | frozenset(range(60, 68)) | frozenset(range(104, 112))
#: iBUG indices of the eyes, the mouth, the outer eye corners and the nose tip.
_EYES = np.arange(36, 48)
_MOUTH = np.arange(48, 68)
_EYE_CORNERS = (36, 45)
_NOSE_TIP = 30
#: Severities (the report's first sort key).
FAILED, GROSS, FLAGGED, CLEAN = 0, 1, 2, 3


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
        ``"render"`` (detected in a render), ``"manual"`` (a hand-corrected ``.pts``),
        or ``""`` when landmarking failed.
    status : tuple of str
        Per-point mapping status (``"ok"``, ``"ambiguous"``, ``"off_surface"``).
    score : float
        Detector confidence (NaN for manual or failed).
    error : str
        Empty on success, else what went wrong (no face, unreadable file ...).
    files : tuple of Path
        Files written for this scan.
    distance_px : tuple of float
        Per point, texture-space distance to the textured surface (0 on it); empty when
        unknown (then every ``off_surface`` point counts as beyond tolerance).
    surface_mm : tuple of float
        Per mesh landmark, distance to the scan surface, mm; empty when unknown
        (landmarks mapped by this package lie on it by construction).
    nose_tip_mm : float
        Distance of the nose-tip landmark from the geometric nose tip, mm (NaN unknown).
    mouth_mm : float
        How far the landmarks' lip line lies above the scan's (negative: below), mm
        (:func:`morphable.landmarks.profile.mouth_offset`; NaN unknown).
    chin_mm : float
        How far the chin landmark lies behind the front of the scan's chin, mm
        (:func:`morphable.landmarks.profile.chin_depth`; NaN unknown).
    up : (3,) tuple of float or None
        The scan's up direction, scan frame (:mod:`morphable.landmarks.orientation`).
    unit : str
        The scan file's unit (``"mm"``, ``"cm"``, ``"m"``, ``"in"``; empty unknown).
    manual : bool
        The landmarks were corrected by hand (never replaced automatically).
    """

    scan_id: str
    texture_landmarks: Landmarks | None = None
    mesh_landmarks: Landmarks | None = None
    source: str = ""
    status: tuple[str, ...] = ()
    score: float = float("nan")
    error: str = ""
    files: tuple[Path, ...] = field(default_factory=tuple)
    distance_px: tuple[float, ...] = ()
    surface_mm: tuple[float, ...] = ()
    nose_tip_mm: float = float("nan")
    mouth_mm: float = float("nan")
    chin_mm: float = float("nan")
    up: tuple[float, float, float] | None = None
    unit: str = ""
    manual: bool = False

    @property
    def ok(self) -> bool:
        """True when landmarks were produced."""
        return not self.error and (
            self.texture_landmarks is not None or self.mesh_landmarks is not None
        )

    @property
    def n_points(self) -> int:
        """Landmarks held (0 when none)."""
        lm = self.mesh_landmarks if self.mesh_landmarks is not None else self.texture_landmarks
        return 0 if lm is None else lm.n_points

    @property
    def n_off_surface(self) -> int:
        """Points that fell on no UV triangle."""
        return sum(s == STATUS_OFF_SURFACE for s in self.status)

    def _beyond_tolerance(self, i: int) -> bool:
        if i < len(self.distance_px):
            return self.distance_px[i] > SURFACE_TOLERANCE_PX
        return True

    @property
    def on_surface(self) -> np.ndarray:
        """(l,) bool: points on the surface or within snapping tolerance of it (the
        others are missing for the later stages)."""
        n = self.n_points
        if len(self.status) != n:
            return np.ones(n, dtype=bool)
        return np.array(
            [s != STATUS_OFF_SURFACE or not self._beyond_tolerance(i)
             for i, s in enumerate(self.status)],
            dtype=bool,
        )

    @property
    def n_off_surface_inner(self) -> int:
        """Off-surface points beyond snapping tolerance that should lie on the surface
        (not jaw, not inner lips)."""
        return sum(
            s == STATUS_OFF_SURFACE and i not in _EDGE_POINTS and self._beyond_tolerance(i)
            for i, s in enumerate(self.status)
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
        ``(residual - median) / robust SD`` over the batch (floored SD, see the module
        docstring); NaN when not computed.
    n_off_surface : int
    source : str
    severity : int
        0 failed, 1 gross error, 2 flagged, 3 clean.
    worst_point_mm : float
        Largest distance of a point from its model-predicted position, mm (NaN: no model).
    rotation_deg : float
        Rotation of the shape's alignment away from the batch's, degrees (NaN unknown).
    unit : str
        The scan's unit as recorded at landmarking (empty unknown).
    up : str
        The scan's up direction as recorded (e.g. ``"+y"``, or three numbers; empty unknown).
    manual : bool
        Corrected by hand.
    point_error_mm : tuple of float
        Per point, distance from the model-predicted position, mm (empty: no model).
    """

    scan_id: str
    flagged: bool
    reasons: tuple[str, ...]
    residual: float
    robust_z: float
    n_off_surface: int
    source: str
    severity: int = CLEAN
    worst_point_mm: float = float("nan")
    rotation_deg: float = float("nan")
    unit: str = ""
    up: str = ""
    manual: bool = False
    point_error_mm: tuple[float, ...] = ()

    def sort_key(self) -> tuple:
        """Worst first: failures, gross errors, other flags, the rest; then by z, id."""
        if math.isfinite(self.robust_z):
            z = self.robust_z
        else:  # not comparable with the batch: a gross one (wrong count ...) leads
            z = math.inf if self.severity == GROSS else -math.inf
        return (self.severity, -z, -self.n_off_surface, self.scan_id)


def _normalise(shape: np.ndarray) -> np.ndarray:
    centred = shape - shape.mean(axis=0)
    size = np.sqrt((centred**2).sum(axis=1).mean())
    return centred / size if size > 0 else centred


def _rms_radius(shape: np.ndarray) -> float:
    return float(np.sqrt(((shape - shape.mean(axis=0)) ** 2).sum(axis=1).mean()))


def is_degenerate(shape: np.ndarray) -> bool:
    """True when the points are coincident or collinear (no orientation is defined).

    Examples
    --------
    >>> is_degenerate(np.column_stack([np.arange(5.0), 2 * np.arange(5.0)]))
    True
    >>> is_degenerate(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    False
    """
    shape = np.asarray(shape, dtype=np.float64)
    if len(shape) < 3 or not np.isfinite(shape).all():
        return True
    s = np.linalg.svd(shape - shape.mean(axis=0), compute_uv=False)
    return bool(not s[0] > 0 or s[1] < _COLLINEAR * s[0])


def shape_residuals(shapes: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Similarity-aligned residual of each shape to the robust mean shape.

    The mean shape is the coordinate-wise median of the shapes after similarity
    alignment to it, iterated from the first non-degenerate shape (a robust variant of
    generalised Procrustes analysis, thesis 4: a few gross outliers do not move it).

    Parameters
    ----------
    shapes : sequence of (l, d) float
        Corresponding landmark sets, all the same shape.

    Returns
    -------
    residuals : (s,) float64
        RMS point distance after alignment, relative to the mean shape's RMS radius;
        ``inf`` for a degenerate shape (collinear or coincident points), which takes no
        part in the mean.
    mean : (l, d) float64
        The mean shape, centred, unit RMS radius.

    Raises
    ------
    ValueError
        Fewer than 3 points, or every shape is degenerate.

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
    good = np.array([not is_degenerate(s) for s in stack])
    if not good.any():
        raise ValueError("every shape is degenerate (collinear or coincident points)")
    aligned, mean = _robust_align(stack[good])
    residuals = np.full(len(stack), np.inf)
    residuals[good] = np.sqrt(((aligned - mean) ** 2).sum(axis=2).mean(axis=1))
    return residuals, mean


def _robust_align(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shapes (non-degenerate) aligned to their robust mean (unit RMS radius)."""
    mean = _normalise(stack[0])
    for _ in range(_MEAN_ITERATIONS):
        aligned = np.stack([procrustes(s, mean).transform.apply(s) for s in stack])
        mean = _normalise(np.median(aligned, axis=0))
    aligned = np.stack([procrustes(s, mean).transform.apply(s) for s in stack])
    return aligned, mean


def _rotation_angles(stack: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Degrees between each shape's rotation onto ``mean`` and the batch's typical one."""
    rotations = np.stack([procrustes(s, mean).transform.rotation for s in stack])
    u, _, vt = np.linalg.svd(np.median(rotations, axis=0))
    typical = u @ vt
    if np.linalg.det(typical) < 0:
        u[:, -1] *= -1
        typical = u @ vt
    d = stack.shape[2]
    relative = np.einsum("sij,kj->sik", rotations, typical)  # R_s R_typical^T
    cos = (np.trace(relative, axis1=1, axis2=2) - (d - 2)) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _fit_model(
    target: np.ndarray, others: np.ndarray, modes: int, valid: np.ndarray
) -> np.ndarray:
    """Per-point distance of ``target`` from a robust PCA-model fit of ``others``.

    ``target`` (l, d) and ``others`` (k, l, d) are aligned shapes in mm; ``valid`` (l,)
    bool the target's points that take part in the fit. Returns (l,).
    """
    mean = others.mean(axis=0)
    centred = (others - mean).reshape(len(others), -1)
    _, sing, vt = np.linalg.svd(centred, full_matrices=False)
    modes = min(modes, len(others) - 1, int((sing > 1e-9 * max(sing[0], 1e-300)).sum()))
    basis = vt[:modes].T  # (l d, m)
    variance = sing[:modes] ** 2 / max(len(others) - 1, 1)
    d = target.shape[1]
    weights = valid.astype(np.float64)
    shape = target
    for _ in range(_IRLS_ITERATIONS):
        # Re-align the model mean to the target with the current weights, then fit.
        w = np.repeat(weights, d)
        delta = (shape - mean).ravel()
        if modes:
            a = basis * w[:, None]
            ridge = np.diag(_HUBER_MM**2 / np.maximum(variance, 1e-12))
            coef = np.linalg.solve(basis.T @ a + ridge, a.T @ delta)
            predicted = mean + (basis @ coef).reshape(mean.shape)
        else:
            predicted = mean
        error = np.linalg.norm(shape - predicted, axis=1)
        weights = np.minimum(1.0, _HUBER_MM / np.maximum(error, 1e-12)) * valid
        # Weighted similarity alignment of the target onto the prediction.
        shape = _weighted_align(target, predicted, weights)
    return error


def _weighted_align(source: np.ndarray, target: np.ndarray, weights: np.ndarray) -> np.ndarray:
    w = weights / weights.sum()
    ms, mt = w @ source, w @ target
    a, b = source - ms, target - mt
    cov = (b * w[:, None]).T @ a
    u, s, vt = np.linalg.svd(cov)
    sign = np.ones(len(s))
    sign[-1] = np.sign(np.linalg.det(u @ vt)) or 1.0
    rotation = u @ np.diag(sign) @ vt
    var = float((w * (a**2).sum(axis=1)).sum())
    scale = float((s * sign).sum()) / var if var > 0 else 1.0
    return scale * a @ rotation.T + mt


def _point_errors(
    stack: np.ndarray, keep: np.ndarray, sizes: np.ndarray, valid: np.ndarray
) -> np.ndarray:
    """(s, l) mm distance of every point from its leave-one-out model prediction.

    ``stack`` (s, l, d) raw shapes in mm; ``keep`` (s,) bool shapes allowed in the
    models; ``sizes`` (s,) RMS radius of each shape in mm; ``valid`` (s, l) bool points
    on the surface (the others are missing: imputed by the mean in the models, NaN in
    the result).
    """
    aligned, mean = _robust_align(stack)
    radius = float(np.median(sizes))
    aligned = aligned * radius  # back to mm at the batch's typical size
    filled = np.where(valid[:, :, None], aligned, mean[None] * radius)
    errors = np.full(stack.shape[:2], np.nan)
    for i in range(len(stack)):
        others = keep.copy()
        others[i] = False
        if others.sum() < 2 or valid[i].sum() < 3:
            continue
        errors[i] = _fit_model(aligned[i], filled[others], MODEL_MODES, valid[i])
        errors[i] *= sizes[i] / radius  # in the scan's own mm
        errors[i][~valid[i]] = np.nan
    return errors


def gross_thresholds(n_points: int) -> np.ndarray:
    """(l,) mm: how far each point may be from its model-predicted position before it is a
    gross error: :data:`JAW_END_GROSS_ERROR_MM` at the jaw's ends, :data:`JAW_GROSS_ERROR_MM`
    on the rest of the contour, :data:`GROSS_ERROR_MM` elsewhere."""
    limit = np.full(n_points, GROSS_ERROR_MM)
    limit[: min(17, n_points)] = JAW_GROSS_ERROR_MM
    limit[[i for i in _JAW_ENDS if i < n_points]] = JAW_END_GROSS_ERROR_MM
    limit[[i for i in _CHIN if i < n_points]] = GROSS_ERROR_MM
    return limit


def nose_tip_offset(
    mesh_points: np.ndarray, landmarks: np.ndarray, forward: np.ndarray, *, radius: float = 25.0
) -> float:
    """Distance of the nose-tip landmark (iBUG 30) from the scan's nose tip, mm.

    The geometric nose tip is the vertex most advanced along ``forward`` within
    ``radius`` mm of the landmark (pronasale). A landmark set shifted or misplaced by
    1 cm leaves the tip at that distance.

    Parameters
    ----------
    mesh_points : (n, 3) float
        Scan vertices, mm.
    landmarks : (l >= 31, 3) float
        Mesh landmarks, mm, iBUG order.
    forward : (3,) float
        Unit direction the face looks in (scan frame).
    radius : float, keyword-only
        Search radius, mm.

    Returns
    -------
    float
        NaN when no vertex lies within ``radius``.
    """
    tip = np.asarray(landmarks, dtype=np.float64)[_NOSE_TIP]
    best = geometric_nose_tip(mesh_points, tip, forward, radius=radius)
    return float("nan") if best is None else float(np.linalg.norm(best - tip))


def _up_label(up) -> str:
    if up is None:
        return ""
    v = np.asarray(up, dtype=np.float64)
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) > 0.99:
        return ("+" if v[k] > 0 else "-") + "xyz"[k]
    return " ".join(f"{x:.3f}" for x in v)


def _intrinsic_checks(r: ScanLandmarks) -> list[str]:
    """Gross reasons one scan's landmarks show on their own (count, shape, orientation)."""
    reasons = []
    n = r.n_points
    if n not in VALID_COUNTS:
        reasons.append(
            f"wrong landmark count: {n} points ({' or '.join(map(str, VALID_COUNTS))} expected)"
        )
        return reasons
    for lm in (r.texture_landmarks, r.mesh_landmarks):
        if lm is not None and is_degenerate(lm.points):
            reasons.append(f"degenerate {lm.space} landmarks: all collinear or coincident")
            return reasons
    tex = r.texture_landmarks
    if tex is not None and r.source in ("texture", "manual"):
        eyes, mouth = tex.points[_EYES, 1].mean(), tex.points[_MOUTH, 1].mean()
        if eyes > mouth:  # image y points down
            reasons.append("upside down: the eyes lie below the mouth in the texture image")
    mesh = r.mesh_landmarks
    if mesh is not None:
        if r.up is not None:
            rise = (mesh.points[_EYES].mean(axis=0) - mesh.points[_MOUTH].mean(axis=0)) @ (
                np.asarray(r.up, dtype=np.float64)
            )
            if rise < 0:
                reasons.append(
                    f"upside down: the eyes lie below the mouth along the scan's up"
                    f" ({_up_label(r.up)})"
                )
        span = float(np.linalg.norm(mesh.points[_EYE_CORNERS[0]] - mesh.points[_EYE_CORNERS[1]]))
        lo, hi = EYE_SPAN_MM
        if not lo <= span <= hi:
            reasons.append(
                f"wrong unit: outer eye corners {span:.3g} apart, {lo:.0f}-{hi:.0f} mm expected"
                + (f" (scan unit recorded: {r.unit})" if r.unit else "")
            )
    if math.isfinite(r.chin_mm) and r.chin_mm > CHIN_NECK_MM:
        reasons.append(
            f"chin landmark (8) {r.chin_mm:.0f} mm behind the front of the scan's chin:"
            " on the neck"
        )
    if len(r.surface_mm):
        median = float(np.median(r.surface_mm))
        if median > SURFACE_TOLERANCE_MM:
            reasons.append(f"landmarks off the scan surface: median {median:.1f} mm from it")
    return reasons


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
        Fewest landmarked scans for the outlier, rotation, size and model tests.

    Returns
    -------
    list of QAEntry
        Sorted by :meth:`QAEntry.sort_key`: failed scans, gross errors, other flags,
        then the rest, each by decreasing robust z.
    """
    gross: dict[str, list[str]] = {}
    for r in results:
        if r.ok:
            gross[r.scan_id] = _intrinsic_checks(r)
    judged = [
        r for r in results if r.ok and not (gross[r.scan_id] and r.n_points not in VALID_COUNTS)
    ]
    judged = [
        r for r in judged if not any(g.startswith("degenerate") for g in gross[r.scan_id])
    ]
    use_mesh = bool(judged) and all(r.mesh_landmarks is not None for r in judged)
    if not use_mesh:
        judged = [r for r in judged if r.texture_landmarks is not None]

    def shape_of(r: ScanLandmarks) -> np.ndarray:
        return (r.mesh_landmarks if use_mesh else r.texture_landmarks).points

    residual, z, angle, point_error = {}, {}, {}, {}
    outlier = set()
    shapes = [shape_of(r) for r in judged]
    ids = [r.scan_id for r in judged]
    test = len(shapes) >= min_batch
    if shapes:
        n_points = min(len(s) for s in shapes)
        if any(len(s) != n_points for s in shapes):
            n_points = min(n_points, 68)
        stack = np.stack([s[:n_points] for s in shapes])
        res, mean = shape_residuals(stack)
        median = float(np.median(res))
        mad = float(np.median(np.abs(res - median)))
        spread = _MAD_TO_SD * max(mad, _MAD_FLOOR * median, Z_SPREAD_FLOOR)
        for sid, r in zip(ids, res, strict=True):
            residual[sid] = float(r)
            z[sid] = float((r - median) / spread)
            if r - median > z_threshold * spread:
                outlier.add(sid)
        if test:
            angles = _rotation_angles(stack, mean)
            sizes = np.array([_rms_radius(s) for s in stack])
            size_median = float(np.median(sizes))
            for sid, a, size in zip(ids, angles, sizes, strict=True):
                angle[sid] = float(a)
                if a > MAX_ROTATION_DEG:
                    gross[sid].append(
                        f"upside down or turned: landmarks rotated {a:.0f}° from the rest of"
                        " the batch"
                    )
                ratio = size / size_median
                if use_mesh and not 1 / SIZE_RATIO <= ratio <= SIZE_RATIO:
                    gross[sid].append(
                        f"wrong unit? landmark shape {ratio:.2g}x the batch's median size"
                    )
            if use_mesh:
                keep = np.array([sid not in outlier and not gross[sid] for sid in ids])
                valid = np.stack([r.on_surface[:n_points] for r in judged])
                errors = _point_errors(stack, keep, sizes, valid)
                for sid, e in zip(ids, errors, strict=True):
                    if not np.isfinite(e).any():
                        continue
                    point_error[sid] = e
                    excess = np.nan_to_num(e / gross_thresholds(len(e)), nan=0.0)
                    worst = int(np.argmax(excess))
                    if excess[worst] > 1.0:
                        n_bad = int((excess > 1.0).sum())
                        gross[sid].append(
                            f"gross error: point {worst} {e[worst]:.0f} mm from its"
                            f" model-predicted position ({n_bad} point(s) over"
                            f" the gross-error limit: {GROSS_ERROR_MM:.0f} mm, on the jaw"
                            f" contour {JAW_END_GROSS_ERROR_MM:.0f}-{JAW_GROSS_ERROR_MM:.0f})"
                        )
    entries = []
    for r in results:
        reasons = []
        severity = CLEAN
        if r.error:
            reasons.append(r.error)
            severity = FAILED
        elif not r.ok:
            reasons.append("no landmarks")
            severity = FAILED
        else:
            if gross.get(r.scan_id):
                reasons += gross[r.scan_id]
                severity = GROSS
            zi = z.get(r.scan_id, float("nan"))
            if test and r.scan_id in outlier:
                reasons.append(
                    f"landmark shape is an outlier: Procrustes residual"
                    f" {residual[r.scan_id]:.3f} is {zi:.1f} robust SD above the batch median"
                )
            if r.n_off_surface_inner >= MIN_INNER_OFF:
                reasons.append(
                    f"{r.n_off_surface_inner} eye/brow/nose/lip point(s) more than"
                    f" {SURFACE_TOLERANCE_PX:g} px off the textured surface"
                )
            if math.isfinite(r.nose_tip_mm) and r.nose_tip_mm > NOSE_TIP_MM:
                reasons.append(
                    f"nose-tip landmark {r.nose_tip_mm:.0f} mm from the scan's nose tip"
                )
            if math.isfinite(r.mouth_mm) and abs(r.mouth_mm) > MOUTH_MM:
                reasons.append(
                    f"mouth {abs(r.mouth_mm):.0f} mm {'above' if r.mouth_mm > 0 else 'below'}"
                    " the scan's lip line"
                )
            if reasons and severity == CLEAN:
                severity = FLAGGED
        errors = point_error.get(r.scan_id)
        finite = None if errors is None else errors[np.isfinite(errors)]
        entries.append(
            QAEntry(
                scan_id=r.scan_id,
                flagged=bool(reasons),
                reasons=tuple(reasons),
                residual=residual.get(r.scan_id, float("nan")),
                robust_z=z.get(r.scan_id, float("nan")),
                n_off_surface=r.n_off_surface,
                source=r.source if r.ok else "",
                severity=severity,
                worst_point_mm=float("nan") if not len(finite if finite is not None else ())
                else float(finite.max()),
                rotation_deg=angle.get(r.scan_id, float("nan")),
                unit=r.unit,
                up=_up_label(r.up),
                manual=r.manual,
                point_error_mm=() if errors is None else tuple(float(v) for v in errors),
            )
        )
    entries.sort(key=QAEntry.sort_key)
    return entries


def _number(value: float, digits: int):
    return None if not math.isfinite(value) else round(value, digits)


def _row(entry: QAEntry) -> dict:
    return {
        "scan_id": entry.scan_id,
        "flagged": entry.flagged,
        "source": entry.source,
        "residual": _number(entry.residual, 6),
        "robust_z": _number(entry.robust_z, 3),
        "n_off_surface": entry.n_off_surface,
        "reasons": list(entry.reasons),
        "severity": entry.severity,
        "worst_point_mm": _number(entry.worst_point_mm, 3),
        "rotation_deg": _number(entry.rotation_deg, 2),
        "unit": entry.unit,
        "up": entry.up,
        "manual": entry.manual,
    }


_NUMERIC = ("residual", "robust_z", "worst_point_mm", "rotation_deg")


def qa_csv_cells(entry: QAEntry) -> dict[str, str]:
    """One entry as the cells of its ``landmarks_qa.csv`` row, column -> text, in column
    order (:func:`write_qa_report`): reasons joined by ``"; "``, empty for NaN."""
    row = _row(entry)
    cells = {**row, **{k: "" if row[k] is None else row[k] for k in _NUMERIC}}
    cells["reasons"] = "; ".join(row["reasons"])
    return {k: str(v) for k, v in cells.items()}


def write_qa_report(path: str | Path, entries: Sequence[QAEntry]) -> Path:
    """Write a QA report as CSV (``.csv``) or JSON (``.json``), atomically.

    CSV columns: ``scan_id, flagged, source, residual, robust_z, n_off_surface,
    reasons, severity, worst_point_mm, rotation_deg, unit, up, manual`` (reasons joined
    by ``"; "``, empty numbers for NaN). JSON: a list of objects with the same keys
    (``reasons`` a list, ``null`` for NaN) plus ``point_error_mm`` (per point, mm, or
    ``null``), in the given order.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    rows = [_row(e) for e in entries]
    suffix = path.suffix.lower()
    if suffix == ".json":
        for row, entry in zip(rows, entries, strict=True):
            row["point_error_mm"] = (
                [round(v, 3) if math.isfinite(v) else None for v in entry.point_error_mm]
                if entry.point_error_mm
                else None
            )
        text = json.dumps(rows, indent=1) + "\n"
    elif suffix == ".csv":
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=list(_row(QAEntry("", False, (), 0, 0, 0, ""))))
        writer.writeheader()
        for entry in entries:
            writer.writerow(qa_csv_cells(entry))
        text = buffer.getvalue()
    else:
        raise ValueError(f"{path}: QA report must be .csv or .json")
    with atomic_write(path, "w", newline="") as handle:
        handle.write(text)
    return path


def read_qa_report(path: str | Path) -> tuple[QAEntry, ...]:
    """Read a QA report written by :func:`write_qa_report` (``.csv`` or ``.json``).

    The columns (keys) ``scan_id``, ``flagged`` and ``reasons`` are required, the others
    take :class:`QAEntry`'s defaults when absent (a report written by hand or by an older
    version). Numbers come back as written (rounded as :func:`write_qa_report` rounds
    them; NaN where empty or ``null``). The JSON file keeps each reason and the per-point
    errors; the CSV joins reasons with ``"; "``, so a reason holding ``"; "`` comes back
    split, and has no per-point errors.

    Returns
    -------
    tuple of QAEntry
        The entries in file order (worst first, as written).

    Raises
    ------
    morphable.errors.FormatError
        The file cannot be read, lacks a required column, or holds a value of the wrong
        kind (names the file, the row and the column).
    """
    from morphable.errors import FormatError

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".json"):
        raise FormatError(path, "a QA report is a .csv or .json file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise FormatError(path, f"unreadable QA report ({error})") from None
    if suffix == ".json":
        try:
            rows = json.loads(text)
        except json.JSONDecodeError as error:
            raise FormatError(path, f"unreadable QA report ({error})") from None
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise FormatError(path, "a QA report is a JSON list of objects")
        first_row = 1
    else:
        try:
            reader = csv.DictReader(io.StringIO(text, newline=""))
            rows = list(reader)
        except csv.Error as error:
            raise FormatError(path, f"unreadable QA report ({error})") from None
        first_row = 2  # the header is line 1
    entries = []
    for number, row in enumerate(rows, start=first_row):
        try:
            entries.append(_entry(row, from_csv=suffix == ".csv"))
        except (KeyError, TypeError, ValueError) as error:
            where = "line" if suffix == ".csv" else "entry"
            raise FormatError(path, f"{where} {number}: {error}") from None
    return tuple(entries)


_BOOLEANS = {"true": True, "false": False, "1": True, "0": False}


def _flag(value, column: str) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in _BOOLEANS:
        return _BOOLEANS[value.strip().lower()]
    raise ValueError(f"{column} must be True or False, got {value!r}")


def _real(value, column: str) -> float:
    if value is None or value == "":
        return float("nan")
    if isinstance(value, bool):
        raise ValueError(f"{column} must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{column} must be a number, got {value!r}") from None


def _whole(value, column: str, default: int) -> int:
    if value is None or value == "":
        return default
    number = _real(value, column)
    if not number.is_integer():
        raise ValueError(f"{column} must be a whole number, got {value!r}")
    return int(number)


def _entry(row: dict, *, from_csv: bool) -> QAEntry:
    """One :class:`QAEntry` from a row of :func:`write_qa_report`'s CSV or JSON."""
    for column in ("scan_id", "flagged", "reasons"):
        if column not in row:
            raise KeyError(f"no {column!r} column")
    reasons = row["reasons"]
    if from_csv:
        reasons = tuple(r for r in (reasons or "").split("; ") if r)
    elif isinstance(reasons, list) and all(isinstance(r, str) for r in reasons):
        reasons = tuple(reasons)
    else:
        raise ValueError(f"reasons must be a list of strings, got {reasons!r}")
    errors = row.get("point_error_mm") if not from_csv else None
    if errors is not None and not isinstance(errors, list):
        raise ValueError(f"point_error_mm must be a list, got {errors!r}")
    return QAEntry(
        scan_id=str(row["scan_id"]),
        flagged=_flag(row["flagged"], "flagged"),
        reasons=reasons,
        residual=_real(row.get("residual"), "residual"),
        robust_z=_real(row.get("robust_z"), "robust_z"),
        n_off_surface=_whole(row.get("n_off_surface"), "n_off_surface", 0),
        source=str(row.get("source") or ""),
        severity=_whole(row.get("severity"), "severity", CLEAN),
        worst_point_mm=_real(row.get("worst_point_mm"), "worst_point_mm"),
        rotation_deg=_real(row.get("rotation_deg"), "rotation_deg"),
        unit=str(row.get("unit") or ""),
        up=str(row.get("up") or ""),
        manual=_flag(row.get("manual", False), "manual"),
        point_error_mm=tuple(_real(v, "point_error_mm") for v in errors or ()),
    )

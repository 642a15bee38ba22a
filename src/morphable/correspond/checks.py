"""Checks of a scan and its landmarks before correspondence: what the warp needs.

Pure functions on a mesh and landmark arrays; each raises a
:class:`~morphable.errors.MorphableError` naming the file and the problem, or returns
what is short (:func:`landmark_shortfall`, :func:`landmark_outliers`).
"""

from __future__ import annotations

from pathlib import Path
from types import MappingProxyType

import numpy as np

from morphable.alignment.incomplete import IncompleteGPAResult
from morphable.dataset import Scan
from morphable.errors import MorphableError
from morphable.geometry import IBUG_68_GROUPS, TexturedMesh
from morphable.landmarks.schemes import SCHEME_112_GROUPS

__all__ = [
    "MAX_DEGENERATE_FRACTION",
    "MAX_LANDMARK_DEVIATION_MM",
    "MIN_LANDMARK_PLANARITY",
    "MIN_LANDMARK_SPREAD_MM",
    "MIN_VALID_FRACTION",
    "REQUIRED_LANDMARKS",
    "check_landmarks",
    "check_scan_mesh",
    "landmark_outliers",
    "landmark_shortfall",
    "outliers_to_keep",
]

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
#: missing (:func:`landmark_outliers`). The true landmarks of 30 synthetic scans (10
#: subjects x 3 expressions) stay within 10.6 mm of their mean; a hidden jaw point
#: clicked in the photograph lands 20-60 mm off (docs/landmark-input.md).
MAX_LANDMARK_DEVIATION_MM = 20.0
#: Landmark schemes other than 68 / 112 (3D files are taken as given) need at least this
#: fraction of their landmarks present.
MIN_VALID_FRACTION = 0.75
#: Landmarks whose RMS distance from their centroid is below this (mm) are coincident:
#: no similarity transform, warp or mask can be fitted to them.
MIN_LANDMARK_SPREAD_MM = 1.0
#: Landmarks whose second principal extent is below this fraction of the first lie on a
#: line (a similarity is not determined by them).
MIN_LANDMARK_PLANARITY = 1e-3
#: A scan with more than this fraction of zero-area or of repeated triangles is rejected
#: as degenerate (a real scanner mesh has a handful at most).
MAX_DEGENERATE_FRACTION = 0.1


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
        short = []
        for name, index, minimum in _required_groups(n):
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


def _required_groups(n: int) -> list[tuple[str, np.ndarray, int]]:
    """:data:`REQUIRED_LANDMARKS` for a 68- or 112-point scheme: each group's name, its
    landmark indices and the fewest of them that must be present."""
    groups = SCHEME_112_GROUPS if n == 112 else IBUG_68_GROUPS
    return [
        (name, np.concatenate([groups[m] for m in members if m in groups]), minimum)
        for name, (members, minimum) in REQUIRED_LANDMARKS.items()
    ]


def outliers_to_keep(valid: np.ndarray, outliers: np.ndarray, deviation: np.ndarray) -> np.ndarray:
    """The fewest outliers to keep so that the warp still has what it needs.

    A scan whose outliers, made missing, would leave it short (:func:`landmark_shortfall`)
    keeps, in each short group of :data:`REQUIRED_LANDMARKS` (other schemes: over all its
    landmarks), its least deviant outliers, as many as the group lacks; its other
    outliers stay missing.

    Parameters
    ----------
    valid : (l,) bool
        Present landmarks, outliers included.
    outliers : (l,) bool
        Present landmarks found implausible (:func:`landmark_outliers`).
    deviation : (l,) float
        How far each landmark lies from where the others put it, mm (any ordering
        measure: only its order within a group is used).

    Returns
    -------
    (l,) bool
        The outliers to keep (a subset of ``outliers``); none when the scan is not short.

    Examples
    --------
    >>> valid = np.ones(68, bool)
    >>> outliers = np.zeros(68, bool); outliers[:17] = True  # the whole jaw
    >>> deviation = np.full(68, 1.0); deviation[:17] = 30.0; deviation[8] = 21.0
    >>> np.flatnonzero(outliers_to_keep(valid, outliers, deviation)).tolist()
    [8]
    """
    valid = np.asarray(valid, dtype=bool)
    outliers = np.asarray(outliers, dtype=bool) & valid
    deviation = np.asarray(deviation, dtype=np.float64)
    keep = np.zeros(len(valid), dtype=bool)
    kept = valid & ~outliers
    if not landmark_shortfall(kept):
        return keep
    n = len(valid)
    if n in (68, 112):
        needs = [(index, minimum) for _, index, minimum in _required_groups(n)]
    else:
        needs = [(np.arange(n), int(np.ceil(MIN_VALID_FRACTION * n)))]
    for index, minimum in needs:
        lacking = minimum - int(kept[index].sum())
        if lacking <= 0:
            continue
        candidates = index[outliers[index]]
        order = candidates[np.argsort(deviation[candidates], kind="stable")]
        keep[order[:lacking]] = True
    return keep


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


def check_landmarks(
    points: np.ndarray, valid: np.ndarray, path: Path, *, liftable: np.ndarray | None = None
) -> None:
    """Reject landmarks too few for the warp (:func:`landmark_shortfall`), or non-finite,
    coincident or collinear (see the constants).

    Parameters
    ----------
    points : (l, 3) float64
        mm, scan frame.
    valid : (l,) bool
    path : Path
        The landmark file, for the message.
    liftable : (l,) bool, optional
        Missing 2D points correspondence will place on their texture camera's ray
        (:attr:`~morphable.correspond.config.CorrespondConfig.lift_along_rays`): they
        count towards each group's minimum, not towards the geometric checks (their
        place is not known yet).

    Raises
    ------
    MorphableError
        Naming ``path`` and, for too few landmarks, the groups short of them.
    """
    valid = np.asarray(valid, dtype=bool)
    shortfall = landmark_shortfall(valid if liftable is None else valid | liftable)
    if shortfall:
        lifted = "" if liftable is None or not np.any(liftable) else ", counting lifted points"
        raise MorphableError(f"{path}: {shortfall}{lifted}")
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
        seen = valid.any(axis=0)  # a landmark no scan has (its mean is its mirror image)
        aligned = np.where(valid[:, seen, None], result.aligned[:, seen], np.nan)
        median_shape = np.nanmedian(aligned, axis=0)  # (l', 3)
        far = np.linalg.norm(result.aligned[:, seen] - median_shape[None], axis=2) > max_mm
        outliers[:, seen] |= valid[:, seen] & far
    return outliers

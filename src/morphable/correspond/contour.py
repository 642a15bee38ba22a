"""The cheek contour of 2D landmarks, re-placed where the face turns away from the front.

A person or a detector puts jaw points 0-4 and 12-16 on the outline the photograph shows.
Where that outline lies on the face depends on the head's turn: on the far cheek of a
turned head it is forward on the cheek, on the near cheek back towards the ear. Lifted to
the surface, the same iBUG point lands tens of mm apart on two scans of one person, and the
warp pulls their cheeks onto each other's.

:func:`march_contour` gives each such point a definition that does not depend on the
photograph's view (the idea of "landmark marching", Zhu et al., CVPR 2016, run the other
way: from the image's silhouette to a fixed rule on the face). In the aligned frame (the
faces' GPA frame: facing +z, y up), it follows the scan's surface outward from the face's
middle, at the point's height, and takes the first vertex whose normal (smoothed over
:data:`NORMAL_RADIUS_MM`) has turned 75 degrees from the frontal direction
(``n_z < cos 75° =`` :data:`TURN_NZ`) while facing outward: just inside the outline a
frontal photograph shows, and where 3D landmark files put the jaw, on every scan alike. A
point whose turning vertex is farther than :data:`MAX_MOVE_MM` from the click, or that
the scan does not reach (the far cheek of a turned head, outside the scanner's view), is
missing.

Measured on the annotator sets of ``benchmarks/bench_robustness.py`` (5 subjects x 3,
hard scanner): docs/landmark-input.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from morphable.transforms.similarity import Similarity

__all__ = [
    "BAND_MM",
    "MAX_MOVE_MM",
    "MIN_SIDE_MM",
    "NORMAL_RADIUS_MM",
    "TURN_NZ",
    "ContourMarch",
    "march_contour",
]

#: The turning point: the first vertex outward whose smoothed unit normal's z (aligned
#: frame, the frontal direction) is below this, 75 degrees from frontal (cos 75°). Where
#: the three synthetic populations' 3D landmark files put the cheek contour: their jaw
#: points' normals are 72-80 degrees from frontal (docs/landmark-input.md).
TURN_NZ = float(np.cos(np.deg2rad(75.0)))
#: Each vertex's normal is the mean of its scan's vertex normals within this radius, mm:
#: single vertex normals near a grazing silhouette are noisy (a scanner's depth noise,
#: rim triangles), and the first noisy one would stop the walk short of the turn.
NORMAL_RADIUS_MM = 3.0
#: Vertices within this many mm of the point's height (aligned frame) are its cross-section.
BAND_MM = 1.5
#: The walk outward starts this many mm from the midline (x = 0 in the aligned frame),
#: beyond the nose's own flanks.
MIN_SIDE_MM = 20.0
#: Only vertices at most this many mm behind the click (aligned z) count: not the ears'
#: backs, the hair or the shoulders of a scan that has them.
MAX_DEPTH_MM = 60.0
#: A turning vertex farther than this from the click is not the point the click meant.
MAX_MOVE_MM = 40.0


@dataclass(frozen=True, eq=False)
class ContourMarch:
    """What :func:`march_contour` did to one scan's landmarks.

    Attributes
    ----------
    points : (l, 3) float64
        The landmarks, mm, scan frame: the re-placed contour points on scan vertices.
    valid : (l,) bool
        The input mask, less the contour points left without a turning vertex.
    moved : (l,) bool
        Contour points re-placed.
    dropped : (l,) bool
        Contour points that were present and are now missing.
    """

    points: np.ndarray
    valid: np.ndarray
    moved: np.ndarray
    dropped: np.ndarray


def march_contour(
    scan_points: np.ndarray,
    scan_normals: np.ndarray,
    landmarks: np.ndarray,
    valid: np.ndarray,
    contour: np.ndarray,
    to_aligned: Similarity,
) -> ContourMarch:
    """Re-place a scan's cheek contour points where its face turns 75 degrees from frontal.

    Parameters
    ----------
    scan_points : (n, 3) float64
        The scan's vertices, mm, scan frame.
    scan_normals : (n, 3) float64
        Their unit normals, scan frame, pointing out of the face.
    landmarks : (l, 3) float64
        The scan's landmarks, mm, scan frame.
    valid : (l,) bool
        Present landmarks.
    contour : (l,) bool
        The points to re-place (the cheek contour of landmarks from a 2D image); only
        present ones are: a missing point has no height to walk at. Points with index up
        to 8 are the subject's right (aligned x < 0), the rest the left (iBUG order).
    to_aligned : Similarity
        Scan frame -> the aligned frame (faces toward +z, y up, x to the subject's left,
        the midline at x = 0).

    Returns
    -------
    ContourMarch

    Examples
    --------
    A half cylinder of radius 50 mm facing +z, a vertex every degree round: the normal
    turns 75 degrees at x = 50 sin 75 = 48.3 mm; the first vertex past it (76 degrees) is
    at 48.5 mm, whatever the click said.

    >>> angle = np.linspace(-np.pi / 2, np.pi / 2, 181)
    >>> heights = np.arange(-10.0, 11.0)
    >>> a, y = np.meshgrid(angle, heights)
    >>> points = np.stack([50 * np.sin(a), y, 50 * np.cos(a)], axis=-1).reshape(-1, 3)
    >>> normals = np.stack([np.sin(a), 0 * a, np.cos(a)], axis=-1).reshape(-1, 3)
    >>> clicks = np.zeros((17, 3))
    >>> clicks[0], clicks[16] = [-30.0, 0, 40], [49.9, 0, 3]  # jaw 0 and 16
    >>> ends = np.isin(np.arange(17), [0, 16])
    >>> done = march_contour(points, normals, clicks, np.ones(17, bool), ends,
    ...                      Similarity.identity())
    >>> np.round(done.points[[0, 16], 0], 1).tolist(), np.flatnonzero(done.moved).tolist()
    ([-48.5, 48.5], [0, 16])
    """
    landmarks = np.asarray(landmarks, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool).copy()
    contour = np.asarray(contour, dtype=bool) & valid
    points = landmarks.copy()
    moved = np.zeros(len(landmarks), dtype=bool)
    dropped = np.zeros(len(landmarks), dtype=bool)
    if not contour.any():
        return ContourMarch(points, valid, moved, dropped)
    aligned = to_aligned.apply(np.asarray(scan_points, dtype=np.float64))
    normals = np.asarray(scan_normals, dtype=np.float64) @ to_aligned.rotation.T
    tree = cKDTree(aligned)
    clicks = to_aligned.apply(landmarks)
    for j in np.flatnonzero(contour):
        side = -1.0 if j <= 8 else 1.0
        click = clicks[j]
        band = np.flatnonzero(
            (np.abs(aligned[:, 1] - click[1]) < BAND_MM)
            & (side * aligned[:, 0] > MIN_SIDE_MM)
            & (aligned[:, 2] > click[2] - MAX_DEPTH_MM)
        )
        order = band[np.argsort(side * aligned[band, 0], kind="stable")]
        smooth = _smoothed(normals, tree.query_ball_point(aligned[order], NORMAL_RADIUS_MM))
        turned = order[(smooth[:, 2] < TURN_NZ) & (side * smooth[:, 0] > 0)]
        if len(turned) and np.linalg.norm(aligned[turned[0]] - click) <= MAX_MOVE_MM:
            points[j] = scan_points[turned[0]]
            moved[j] = True
        else:
            valid[j] = False
            dropped[j] = True
    return ContourMarch(points, valid, moved, dropped)


def _smoothed(normals: np.ndarray, neighbours) -> np.ndarray:
    """(k, 3) unit mean of ``normals`` over each list of ``neighbours`` (vertex indices)."""
    if len(neighbours) == 0:
        return np.zeros((0, 3))
    mean = np.stack([normals[n].mean(axis=0) for n in neighbours])
    length = np.linalg.norm(mean, axis=1, keepdims=True)
    return np.divide(mean, length, out=np.zeros_like(mean), where=length > 0)

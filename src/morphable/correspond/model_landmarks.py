"""Landmarks checked against a shape model fitted to the scan's surface (issue 18).

A detector's landmark can be grossly wrong (a jaw point on the ear or the neck) while
the surface around it is fine. After a first correspondence the registrations of the
*other* subjects give a shape model; fitted to a scan's surface by closest points alone,
it says where each landmark should lie on that scan without asking the landmarks, and a
detected point far from that prediction is replaced by it. LSFM (Booth et al., *Large
scale 3D morphable models*, IJCV 2018) and the Basel pipeline bootstrap their templates
in the same spirit: build, fit the model to each scan, build again.

1. :func:`shape_basis`: PCA of registered faces (aligned frame, mm), leading components.
2. :func:`fit_to_surface`: the model's similarity pose and its coefficients fitted to the
   scan (scan frame, mm) by iterative closest points, each iteration the similarity by
   Procrustes on the pairs and the coefficients by ridge regression with the prior
   ``noise_mm2 / variance`` (the posterior mean of a PPCA model, Tipping and Bishop
   1999); pairs farther than :data:`TRIM_FACTOR` x their median distance (at least
   :data:`TRIM_FLOOR_MM`) are left out, so holes and the hair do not pull.
3. :func:`check_landmarks`: each landmark against its prediction (the fitted model's
   landmark vertex, moved onto the scan surface by the caller); farther than
   ``threshold_mm``, and replaceable (a point from an image, not a hand correction nor
   a 3D file), it is replaced.

Frames: the model (mean, components) is in the correspondence's aligned frame; the
surface, the pose's output, the fitted points and the landmarks are in the scan's frame;
everything is in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from morphable.alignment.procrustes import procrustes
from morphable.geometry.closest import closest_points_on_mesh
from morphable.geometry.validation import frozen_copy
from morphable.transforms.similarity import Similarity

__all__ = [
    "DEFAULT_THRESHOLD_MM",
    "LandmarkCheck",
    "ShapeBasis",
    "SurfaceFit",
    "check_landmarks",
    "fit_to_surface",
    "shape_basis",
]

#: A landmark farther than this from the fitted model's prediction is replaced, mm: well
#: above the model's own prediction error on the inner points (2-5 mm on synthetic
#: heads), below the gross detector errors issue 18 names (> 15 mm).
DEFAULT_THRESHOLD_MM = 10.0
#: closest-point pairs farther than this times their median distance are left out
TRIM_FACTOR = 3.0
#: ... but never those within this, mm (a well-fitted face has a sub-millimetre median)
TRIM_FLOOR_MM = 2.0
#: model vertices used for the fit (spread evenly over the observed ones)
FIT_SAMPLES = 4000


@dataclass(frozen=True, eq=False)
class ShapeBasis:
    """A linear shape model: ``mean + sum_k c_k components[k]``.

    Attributes
    ----------
    mean : (n, 3) float64
        Mean face, mm, aligned frame.
    components : (q, n, 3) float64
        Orthonormal (flattened) directions, unitless.
    variance : (q,) float64
        Variance of the training faces along each, mm^2.
    """

    mean: np.ndarray
    components: np.ndarray
    variance: np.ndarray

    def instance(self, coefficients: np.ndarray) -> np.ndarray:
        """The face ``(n, 3)``, mm, aligned frame, of coefficients ``(q,)`` (mm)."""
        return self.mean + np.tensordot(coefficients, self.components, axes=1)


def shape_basis(faces: np.ndarray, *, n_components: int) -> ShapeBasis:
    """PCA of ``faces`` ``(k, n, 3)`` (mm, aligned frame, in correspondence), keeping at
    most ``n_components`` (and at most ``k - 1``) components of non-zero variance.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> faces = rng.normal(size=(1, 4, 3)) + rng.normal(size=(6, 1, 1)) * np.ones((1, 4, 3))
    >>> basis = shape_basis(faces, n_components=3)
    >>> basis.components.shape, bool(np.allclose(basis.mean, faces.mean(axis=0)))
    ((1, 4, 3), True)
    """
    faces = np.asarray(faces, dtype=np.float64)
    if faces.ndim != 3 or faces.shape[2] != 3 or len(faces) < 2:
        raise ValueError(f"faces must be (k >= 2, n, 3), got {faces.shape}")
    if n_components < 1:
        raise ValueError(f"n_components must be >= 1, got {n_components!r}")
    k, n, _ = faces.shape
    mean = faces.mean(axis=0)
    _, s, vt = np.linalg.svd((faces - mean).reshape(k, -1), full_matrices=False)
    variance = s**2 / (k - 1)
    keep = min(n_components, k - 1, int(np.sum(variance > 1e-12 * max(variance[0], 1e-300))))
    return ShapeBasis(
        frozen_copy(mean), frozen_copy(vt[:keep].reshape(keep, n, 3)), frozen_copy(variance[:keep])
    )


@dataclass(frozen=True, eq=False)
class SurfaceFit:
    """A shape model fitted to a surface (:func:`fit_to_surface`).

    Attributes
    ----------
    points : (n, 3) float64
        The fitted face, mm, scan frame.
    pose : Similarity
        Aligned frame -> scan frame.
    coefficients : (q,) float64
        Along the basis's components, mm.
    residual_mm : float
        Median closest-point distance of the kept pairs at the last iteration.
    """

    points: np.ndarray
    pose: Similarity
    coefficients: np.ndarray
    residual_mm: float


def fit_to_surface(
    basis: ShapeBasis,
    points: np.ndarray,
    triangles: np.ndarray,
    pose: Similarity,
    *,
    coefficients: np.ndarray | None = None,
    observed: np.ndarray | None = None,
    iterations: int = 10,
    noise_mm2: float = 1.0,
    tree: cKDTree | None = None,
) -> SurfaceFit:
    """Fit ``basis`` to the surface ``(points, triangles)`` by iterative closest points.

    Parameters
    ----------
    basis : ShapeBasis
        The model, aligned frame, mm.
    points : (p, 3) float
        The scan's vertices, mm, scan frame.
    triangles : (t, 3) int
    pose : Similarity
        Initial aligned frame -> scan frame.
    coefficients : (q,) float, keyword-only, optional
        Initial coefficients (mm); default the mean face.
    observed : (n,) bool, keyword-only, optional
        Model vertices that may pair with the surface (e.g. those the first registration
        observed); default all. At most :data:`FIT_SAMPLES` of them, evenly spread by
        index, are used.
    iterations : int, keyword-only
        Closest-point rounds.
    noise_mm2 : float, keyword-only
        The pairs' noise variance against the model's variances, mm^2 (ridge strength).
    tree : scipy.spatial.cKDTree, keyword-only, optional
        Over ``points``, to reuse.

    Returns
    -------
    SurfaceFit
    """
    n = len(basis.mean)
    q = len(basis.variance)
    c = np.zeros(q) if coefficients is None else np.asarray(coefficients, dtype=np.float64)
    if c.shape != (q,):
        raise ValueError(f"coefficients must be ({q},), got {c.shape}")
    if iterations < 1 or not noise_mm2 > 0.0:
        raise ValueError("iterations must be >= 1 and noise_mm2 > 0")
    use = np.flatnonzero(np.ones(n, dtype=bool) if observed is None else observed)
    if len(use) < 4:
        raise ValueError(f"need at least 4 observed model vertices, got {len(use)}")
    use = use[np.unique(np.linspace(0, len(use) - 1, min(len(use), FIT_SAMPLES)).astype(int))]
    mean = basis.mean[use]
    components = basis.components[:, use].reshape(q, -1).T  # (3 u, q)
    prior = np.diag(noise_mm2 / basis.variance)
    tree = cKDTree(points) if tree is None else tree
    residual = float("nan")
    for _ in range(iterations):
        face = mean + (components @ c).reshape(-1, 3)
        hit = closest_points_on_mesh(points, triangles, pose.apply(face), tree=tree)
        residual = float(np.median(hit.distances))
        kept = hit.distances <= max(TRIM_FACTOR * residual, TRIM_FLOOR_MM)
        if kept.sum() < 4:
            break
        pose = procrustes(face[kept], hit.points[kept]).transform
        target = pose.inverse().apply(hit.points[kept]) - mean[kept]
        rows = components.reshape(-1, 3, q)[kept].reshape(-1, q)
        c = np.linalg.solve(rows.T @ rows + prior, rows.T @ target.ravel())
    fitted = pose.apply(basis.instance(c))
    return SurfaceFit(frozen_copy(fitted), pose, frozen_copy(c), residual)


@dataclass(frozen=True, eq=False)
class LandmarkCheck:
    """Landmarks against a model's prediction (:func:`check_landmarks`).

    Attributes
    ----------
    points : (l, 3) float64
        The landmarks with the replaced ones at their prediction, mm, scan frame.
    predicted : (l, 3) float64
        The prediction, mm, scan frame.
    distance_mm : (l,) float64
        Each given landmark's distance from its prediction.
    replaced : (l,) bool
    """

    points: np.ndarray
    predicted: np.ndarray
    distance_mm: np.ndarray
    replaced: np.ndarray


def check_landmarks(
    landmarks: np.ndarray,
    predicted: np.ndarray,
    *,
    replaceable: np.ndarray,
    threshold_mm: float = DEFAULT_THRESHOLD_MM,
) -> LandmarkCheck:
    """Replace the ``replaceable`` landmarks farther than ``threshold_mm`` from ``predicted``.

    Parameters
    ----------
    landmarks, predicted : (l, 3) float
        mm, scan frame; ``predicted`` e.g. the fitted model's landmark vertices.
    replaceable : (l,) bool
        Landmarks that may be replaced (from an image, present; not corrected by hand).
    threshold_mm : float, keyword-only

    Returns
    -------
    LandmarkCheck

    Examples
    --------
    >>> given = np.array([[0.0, 0, 0], [50.0, 0, 0]])
    >>> model = np.array([[1.0, 0, 0], [10.0, 0, 0]])
    >>> check_landmarks(given, model, replaceable=np.array([True, True])).replaced.tolist()
    [False, True]
    """
    landmarks = np.asarray(landmarks, dtype=np.float64)
    predicted = np.asarray(predicted, dtype=np.float64)
    replaceable = np.asarray(replaceable, dtype=bool)
    if landmarks.shape != predicted.shape or landmarks.shape != (len(replaceable), 3):
        raise ValueError(
            f"landmarks {landmarks.shape}, predicted {predicted.shape} and replaceable "
            f"{replaceable.shape} must be (l, 3), (l, 3) and (l,)"
        )
    if not threshold_mm > 0.0:
        raise ValueError(f"threshold_mm must be > 0, got {threshold_mm!r}")
    distance = np.linalg.norm(landmarks - predicted, axis=1)
    replaced = replaceable & (distance > threshold_mm)
    points = np.where(replaced[:, None], predicted, landmarks)
    return LandmarkCheck(
        frozen_copy(points), frozen_copy(predicted), frozen_copy(distance), replaced
    )

"""Landmark prior: each registration pulled along its surface towards the shape that the
other subjects' registrations predict from its landmarks.

Closest points fix where a registration lies on the scan, and the subject flow
(:mod:`morphable.correspond.texture_flow`) which skin each of a subject's scans puts at
a vertex where the texture has detail. Across smooth skin (the cheeks, the sides of the
forehead) and over holes the placement *along* the surface is still what the
stiffness and the thin-plate spline left, and it errs differently in every scan. How the
skin moves with the landmarks, though, is much the same in every face: a smile pulls
the cheeks after the mouth corners. A ridge regression from the landmark vertices of
the registrations to their whole shape learns that from the population, and each
registration moves part of the way to its prediction, along its surface only (the scan
fixes the depth):

1. The registrations are aligned by generalised Procrustes analysis of their landmark
   vertices (:func:`morphable.alignment.gpa`, input units: mm). Aligned by all their
   vertices, a registration's errors elsewhere would move its landmarks and the
   regression would learn to predict them.
2. For every subject, the aligned shapes ``y`` (``3 N`` coordinates) of the *other*
   subjects' scans are regressed on their landmark vertices ``f`` (``3 L``) by ridge
   regression (penalty ``ridge_mm2``, mm^2, against the Gram matrix of the centred
   landmark coordinates), and the subject's shapes are predicted from their own
   landmark vertices. Leaving the subject out keeps a registration's own errors from
   predicting themselves.
3. The tangential part of (prediction - shape), the normal taken from the aligned
   shape, is split into its mean over the subject's scans and each scan's deviation
   from that mean. The deviation (how this expression moves the skin, learnt from every
   subject's expressions) is taken with ``within_weight``, the mean (where this
   person's skin lies, which the landmarks predict less well) with ``shared_weight``;
   the move is mapped back into the scan's frame.

It runs on the subject flow's output; trained on the NICP registrations before the
flow it gains much less. ``benchmarks/bench_nicp.py`` measures what it gains, mostly in
the part of the error that varies between a subject's scans and at the vertices without
scan data; docs/refinement.md has the figures and the settings compared.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from morphable.alignment import gpa
from morphable.geometry.ops import vertex_normals

__all__ = ["LandmarkPriorConfig", "landmark_predictions", "landmark_prior"]


@dataclass(frozen=True)
class LandmarkPriorConfig:
    """Options of :func:`landmark_prior`.

    Attributes
    ----------
    shared_weight : float
        Fraction, in [0, 1], of the mean of a subject's tangential steps to their
        predictions that its scans move.
    within_weight : float
        Fraction, in [0, 1], of each scan's deviation from that mean that it moves. Both
        weights at 1 (the prediction alone) are worse than the registrations it corrects.
    ridge_mm2 : float
        Ridge penalty, mm^2, added to the Gram matrix of the centred landmark vertices
        (``3 L`` coordinates per scan, mm).
    min_training : int
        Fewest scans of other subjects a prediction needs; a subject with fewer is left
        as it is: on small datasets the prior makes the error worse. The defaults'
        figures are in docs/refinement.md, "How the defaults were chosen".
    """

    shared_weight: float = 0.2
    within_weight: float = 0.75
    ridge_mm2: float = 100.0
    min_training: int = 30

    def __post_init__(self) -> None:
        for name in ("shared_weight", "within_weight"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if not (np.isfinite(self.ridge_mm2) and self.ridge_mm2 > 0):
            raise ValueError(f"ridge_mm2 must be positive, got {self.ridge_mm2}")
        if self.min_training < 1:
            raise ValueError(f"min_training must be at least 1, got {self.min_training}")


def landmark_predictions(
    shapes: np.ndarray,
    landmark_vertices: np.ndarray,
    groups: Sequence,
    *,
    ridge_mm2: float,
    min_training: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Leave-one-group-out ridge predictions of every shape from its landmark vertices.

    Parameters
    ----------
    shapes : (S, N, 3) float
        Aligned shapes in correspondence, mm.
    landmark_vertices : (L,) int
        Vertices whose coordinates are the regressors.
    groups : sequence of length S
        Group (subject) of each shape; a shape is predicted by the shapes of the other
        groups only.
    ridge_mm2 : float, keyword-only
        Ridge penalty, mm^2 (see :class:`LandmarkPriorConfig`).
    min_training : int, keyword-only
        Fewest training shapes a group's prediction needs.

    Returns
    -------
    predictions : (S, N, 3) float64
        Predicted shapes, mm; rows of unpredicted shapes are copies of the input.
    predicted : (S,) bool
        Which shapes had at least ``min_training`` training shapes.

    Examples
    --------
    Shapes that are an exact linear function of their landmarks are predicted exactly
    (up to the ridge's shrinkage):

    >>> rng = np.random.default_rng(0)
    >>> basis = rng.normal(size=(2, 5, 3))
    >>> shapes = np.einsum("sk,knd->snd", rng.normal(size=(12, 2)), basis)
    >>> predictions, predicted = landmark_predictions(
    ...     shapes, np.array([0, 1]), list(range(12)), ridge_mm2=1e-6
    ... )
    >>> bool(predicted.all()), bool(np.allclose(predictions, shapes, atol=1e-4))
    (True, True)
    """
    shapes = np.asarray(shapes, dtype=np.float64)
    if shapes.ndim != 3 or shapes.shape[2] != 3:
        raise ValueError(f"shapes must be (S, N, 3), got {shapes.shape}")
    n_shapes = len(shapes)
    groups = np.asarray(groups)
    if groups.shape != (n_shapes,):
        raise ValueError(f"groups must hold {n_shapes} labels, got {groups.shape}")
    landmark_vertices = np.asarray(landmark_vertices, dtype=np.int64)
    features = shapes[:, landmark_vertices].reshape(n_shapes, -1)
    targets = shapes.reshape(n_shapes, -1)
    # Every prediction is a weighted sum of the training shapes: row s of ``mix`` holds
    # the weights of shape s (zero on its own group), so one product predicts them all.
    mix = np.zeros((n_shapes, n_shapes))
    predicted = np.zeros(n_shapes, dtype=bool)
    for group in np.unique(groups):
        test = groups == group
        train = np.flatnonzero(~test)
        if len(train) < min_training:
            continue
        centred = features[train] - features[train].mean(axis=0)
        gram = centred @ centred.T + ridge_mm2 * np.eye(len(train))
        query = (features[test] - features[train].mean(axis=0)) @ centred.T
        coefficients = np.linalg.solve(gram, query.T).T  # (t, train); gram is symmetric
        # y = mean_train + coefficients (y_train - mean_train)
        weights = coefficients + (1.0 - coefficients.sum(axis=1, keepdims=True)) / len(train)
        rows = np.flatnonzero(test)
        mix[np.ix_(rows, train)] = weights
        predicted[rows] = True
    predictions = shapes.copy()
    if predicted.any():
        predictions[predicted] = (mix[predicted] @ targets).reshape(-1, *shapes.shape[1:])
    return predictions, predicted


def landmark_prior(
    points: Sequence[np.ndarray] | np.ndarray,
    triangles: np.ndarray,
    landmark_vertices: np.ndarray,
    groups: Sequence,
    config: LandmarkPriorConfig = LandmarkPriorConfig(),
) -> tuple[list[np.ndarray], np.ndarray]:
    """Move each registration along its surface towards its landmark prediction.

    Parameters
    ----------
    points : sequence of S (N, 3) float
        Registrations in correspondence, mm, each in its scan's frame.
    triangles : (T, 3) int
        The registrations' shared triangles (normals).
    landmark_vertices : (L,) int
        Vertices at the scans' landmarks.
    groups : sequence of length S
        Subject of each registration.
    config : LandmarkPriorConfig

    Returns
    -------
    moved : list of S (N, 3) float64
        The registrations, mm, scan frames; unmoved ones are copies.
    predicted : (S,) bool
        Which registrations moved (see ``min_training``).
    """
    points = [np.asarray(p, dtype=np.float64) for p in points]
    if len(points) < 2:
        return [p.copy() for p in points], np.zeros(len(points), dtype=bool)
    landmark_vertices = np.asarray(landmark_vertices, dtype=np.int64)
    # aligned by the landmark vertices alone: aligned by every vertex, a registration's
    # errors elsewhere would move its landmarks, and the regression would learn them
    alignment = gpa(np.stack([p[landmark_vertices] for p in points]), rescale_to_input=True)
    aligned = np.stack([t.apply(p) for t, p in zip(alignment.transforms, points, strict=True)])
    predictions, predicted = landmark_predictions(
        aligned,
        landmark_vertices,
        groups,
        ridge_mm2=config.ridge_mm2,
        min_training=config.min_training,
    )
    groups = np.asarray(groups)
    moved = [p.copy() for p in points]
    for group in np.unique(groups):
        members = np.flatnonzero((groups == group) & predicted)
        if len(members) == 0:
            continue
        normals = [vertex_normals(aligned[k], triangles) for k in members]
        steps = [
            _tangential(predictions[k] - aligned[k], n)
            for k, n in zip(members, normals, strict=True)
        ]
        shared = np.mean(steps, axis=0)
        for k, n, step in zip(members, normals, steps, strict=True):
            move = config.shared_weight * shared + config.within_weight * (step - shared)
            back = alignment.transforms[k].inverse()
            moved[k] = back.apply(aligned[k] + _tangential(move, n))
    return moved, predicted


def _tangential(vectors: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(n, 3) ``vectors`` less their components along the unit ``normals`` (n, 3)."""
    return vectors - np.einsum("nd,nd->n", vectors, normals)[:, None] * normals

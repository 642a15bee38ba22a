"""Generalised Procrustes Analysis of landmark sets with missing landmarks.

A scan's landmark can be unusable — hidden by the head's own pose, or in a hole of the
scan — so not every shape has every landmark. :func:`gpa_incomplete` fills each missing
landmark with the current mean mapped into that shape's frame and repeats thesis 4.3's
GPA until the fills settle (the EM approach to Procrustes with missing data, e.g.
Gower & Dijksterhuis, *Procrustes Problems*, 2004, ch. 8). A filled landmark sits exactly
on the mean once aligned, so it adds nothing to any shape's Procrustes distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.alignment.gpa import GPAResult, gpa
from morphable.alignment.procrustes import procrustes

__all__ = ["IncompleteGPAResult", "gpa_incomplete"]


@dataclass(frozen=True, eq=False)
class IncompleteGPAResult:
    """:class:`GPAResult` of the completed shapes, with the completion.

    Attributes
    ----------
    result : GPAResult
        The GPA of the completed shapes (``result.aligned`` includes the fills).
    completed : (k, l, d) float64
        The input shapes with every missing landmark filled, input frame and units.
    valid : (k, l) bool
        The input mask.
    n_rounds : int
        Fill-and-align rounds run.
    converged : bool
        Whether the fills moved by less than ``tol`` (input units) in the last round.
    """

    result: GPAResult
    completed: np.ndarray
    valid: np.ndarray
    n_rounds: int
    converged: bool


def gpa_incomplete(
    shapes: np.ndarray,
    valid: np.ndarray,
    *,
    tol: float = 1e-6,
    max_rounds: int = 50,
    post_align: bool = False,
    rescale_to_input: bool = False,
) -> IncompleteGPAResult:
    """GPA (thesis 4.3) when some landmarks of some shapes are missing.

    Parameters
    ----------
    shapes : (k, l, d) float
        Landmark sets; values at missing positions are ignored (may be NaN).
    valid : (k, l) bool
        True where a landmark is present.
    tol : float
        Stop when no fill moves by more than this (input units, e.g. mm).
    max_rounds : int
        Round limit; reaching it gives ``converged=False``.
    post_align, rescale_to_input : bool
        As for :func:`morphable.alignment.gpa.gpa`.

    Returns
    -------
    IncompleteGPAResult

    Raises
    ------
    ValueError
        A shape has fewer than ``d + 1`` landmarks, or a landmark is present in fewer
        than two shapes.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> base = rng.normal(size=(10, 3))
    >>> shapes = np.stack([base, base * 2 + 1, base + [0, 5, 0]])
    >>> valid = np.ones((3, 10), bool); valid[1, 3] = valid[2, 7] = False
    >>> out = gpa_incomplete(np.where(valid[..., None], shapes, np.nan), valid)
    >>> bool(np.allclose(out.completed, shapes, atol=1e-5)), out.converged
    (True, True)
    """
    shapes = np.array(shapes, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    k, l, d = shapes.shape
    if valid.shape != (k, l):
        raise ValueError(f"valid must have shape ({k}, {l}), got {valid.shape}")
    few = np.flatnonzero(valid.sum(axis=1) < d + 1)
    if len(few):
        raise ValueError(f"shape {few[0]} has {valid[few[0]].sum()} landmarks, needs {d + 1}")
    rare = np.flatnonzero(valid.sum(axis=0) < 2)
    if len(rare):
        raise ValueError(f"landmark {rare[0]} is present in fewer than two shapes")
    if not np.isfinite(shapes[valid]).all():
        raise ValueError("present landmarks hold NaN or inf")

    completed = shapes.copy()
    reference = int(np.argmax(valid.sum(axis=1)))
    # Start: fill from the most complete shape, itself filled from the landmark means of
    # the shapes similarity-aligned onto it.
    ref = np.where(valid[reference][:, None], shapes[reference], np.nan)
    for i in range(k):
        both = valid[i] & valid[reference]
        if both.sum() >= d + 1:
            aligned = procrustes(shapes[i][both], ref[both]).transform
            moved = aligned.apply(np.nan_to_num(shapes[i]))
            take = np.isnan(ref[:, 0]) & valid[i]
            ref[take] = moved[take]
    ref = np.where(np.isnan(ref), np.nanmean(np.where(valid[..., None], shapes, np.nan), 0), ref)
    for i in range(k):
        fit = procrustes(ref[valid[i]], shapes[i][valid[i]]).transform
        completed[i][~valid[i]] = fit.apply(ref)[~valid[i]]

    converged = False
    rounds = 0
    result = None
    while rounds < max_rounds:
        rounds += 1
        result = gpa(completed)
        change = 0.0
        for i, transform in enumerate(result.transforms):
            fill = transform.inverse().apply(result.mean)[~valid[i]]
            if len(fill):
                change = max(change, float(np.abs(fill - completed[i][~valid[i]]).max()))
                completed[i][~valid[i]] = fill
        if change < tol:
            converged = True
            break
    result = gpa(completed, post_align=post_align, rescale_to_input=rescale_to_input)
    completed.flags.writeable = False
    return IncompleteGPAResult(result, completed, valid.copy(), rounds, converged)

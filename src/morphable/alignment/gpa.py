"""Generalised Procrustes Analysis of landmark sets (thesis 4.3) and post alignment (4.4)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from morphable.geometry.landmarks import IBUG_68_GROUPS
from morphable.geometry.validation import frozen_copy
from morphable.transforms.similarity import Similarity

__all__ = ["GPAResult", "face_frame_rotation", "gpa", "post_align", "rescale"]

#: Schemes whose first 68 points are the iBUG 68 (68 itself, and the 112-point scheme).
IBUG_PREFIXED_SIZES = (68, 112)

#: A shape whose centroid size is below this fraction of the largest is degenerate.
DEGENERATE_SIZE_RTOL = 1e-12

OrientScheme = Literal["auto", "ibug68", "pca"]


@dataclass(frozen=True, eq=False)
class GPAResult:
    """Result of :func:`gpa`.

    Attributes
    ----------
    aligned : (k, l, d) float64
        Every shape in the common frame: centred, unit centroid size (or rescaled, see
        ``units``), rotated onto the mean (and post-aligned if ``oriented``).
    mean : (l, d) float64
        The Procrustes mean in the same frame: the normalised average of ``aligned``.
    transforms : tuple of Similarity, length k
        ``transforms[j].apply(shapes[j]) == aligned[j]`` (original frame -> aligned frame).
    procrustes_distances : (k,) float64
        ``|aligned[j] - mean|_F`` (root of summed squared landmark distances, thesis eq.
        4.2 per shape), in the units of ``aligned``.
    n_iter : int
        Iterations run.
    converged : bool
        Whether the mean moved by less than ``tol`` before ``max_iter`` was reached.
    mean_change : float
        Frobenius norm of the last change of the (unit-size) mean.
    input_size : float
        Mean centroid size of the input shapes, input units (mm for scans).
    units : {"unit", "input"}
        ``"unit"``: the mean has centroid size 1. ``"input"``: everything was scaled by
        ``input_size``, so lengths are in the inputs' units (mm).
    oriented : bool
        Whether :func:`post_align` has rotated the frame to face +z with y up.
    """

    aligned: np.ndarray
    mean: np.ndarray
    transforms: tuple[Similarity, ...]
    procrustes_distances: np.ndarray
    n_iter: int
    converged: bool
    mean_change: float
    input_size: float
    units: Literal["unit", "input"] = "unit"
    oriented: bool = False

    @property
    def total_procrustes_distance(self) -> float:
        """Thesis eq. 4.2: ``E_p = sum_j |aligned[j] - mean|^2``."""
        return float((self.procrustes_distances**2).sum())


def _check_shapes(shapes) -> np.ndarray:
    try:
        shapes = np.asarray(shapes, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"shapes must be a numeric (k, l, d) array: {error}") from None
    if shapes.ndim != 3 or shapes.shape[2] not in (2, 3) or shapes.shape[0] < 1:
        raise ValueError(f"shapes must have shape (k, l, 2|3) with k >= 1, got {shapes.shape}")
    if shapes.shape[1] < shapes.shape[2]:
        raise ValueError(f"each shape needs at least {shapes.shape[2]} landmarks")
    if not np.isfinite(shapes).all():
        bad = int(np.flatnonzero(~np.isfinite(shapes).all(axis=(1, 2)))[0])
        raise ValueError(f"shape {bad} holds NaN or inf")
    return shapes


def _rotations_onto(z: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Proper rotations ``(k, d, d)`` taking each centred ``z[j]`` onto ``mean`` (eq. 4.8)."""
    u, _, vt = np.linalg.svd(np.einsum("kli,lj->kij", z, mean))
    flip = np.linalg.det(vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)) < 0
    vt = vt.copy()
    vt[flip, -1, :] *= -1.0
    return vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)


def gpa(
    shapes: np.ndarray,
    *,
    tol: float = 1e-8,
    max_iter: int = 100,
    post_align: bool = False,
    rescale_to_input: bool = False,
) -> GPAResult:
    """Generalised Procrustes Analysis, as thesis 4.3 prescribes.

    1. Centre each shape on its landmark centroid (eqs. 4.3–4.4).
    2. Scale each to unit centroid size ``|a - a_cent|_F = 1`` (eqs. 4.5–4.7; eq. 4.5
       writes the sum of *squares*, but only its square root — Kendall's centroid size —
       makes the normalised shape scale-free, so that is used).
    3. Rotate each shape onto the current mean by the SVD of their cross-covariance,
       reflections excluded (eqs. 4.8–4.9); the first shape is the initial mean.
    4. Recompute the mean, normalise it to unit size, and stop once it moves by less
       than ``tol`` (Frobenius norm), else repeat 3.

    Rotations are always recomputed from the normalised originals, so each shape's
    transform is one similarity, not an accumulation.

    Parameters
    ----------
    shapes : (k, l, d) float, d = 2 or 3
        ``k`` landmark sets of ``l`` corresponding points, each in its own frame.
    tol : float, keyword-only
        Convergence threshold on the change of the unit-size mean.
    max_iter : int, keyword-only
        Iteration limit; reaching it gives ``converged=False`` (never an exception).
    post_align : bool, keyword-only
        Apply :func:`post_align` (thesis 4.4): face +z with y up. 3D only.
    rescale_to_input : bool, keyword-only
        Apply :func:`rescale` with the mean input centroid size, so the aligned set is in
        the inputs' units (millimetres for scans) instead of unit size.

    Returns
    -------
    GPAResult

    Examples
    --------
    >>> square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> turned = square @ np.array([[0.0, -1.0], [1.0, 0.0]]).T * 5 + 3
    >>> result = gpa(np.stack([square, turned]))
    >>> result.converged, bool(np.allclose(result.aligned[0], result.aligned[1]))
    (True, True)
    """
    shapes = _check_shapes(shapes)
    if not (tol > 0 and max_iter >= 1):
        raise ValueError(f"need tol > 0 and max_iter >= 1, got tol={tol}, max_iter={max_iter}")
    centroids = shapes.mean(axis=1)  # (k, d)
    centred = shapes - centroids[:, None, :]
    sizes = np.sqrt((centred**2).sum(axis=(1, 2)))  # centroid sizes, input units
    small = sizes <= DEGENERATE_SIZE_RTOL * sizes.max()
    if small.any():
        raise ValueError(f"shape {int(np.flatnonzero(small)[0])} has all landmarks coincident")
    z = centred / sizes[:, None, None]
    mean = z[0].copy()
    converged = False
    change = np.inf
    n_iter = 0
    while n_iter < max_iter:
        n_iter += 1
        rotations = _rotations_onto(z, mean)
        aligned = z @ rotations.transpose(0, 2, 1)
        new_mean = aligned.mean(axis=0)
        new_mean /= np.linalg.norm(new_mean)
        change = float(np.linalg.norm(new_mean - mean))
        mean = new_mean
        if change < tol:
            converged = True
            break
    transforms = tuple(
        Similarity(r, 1.0 / s, -(r @ c) / s)
        for r, s, c in zip(rotations, sizes, centroids, strict=True)
    )
    distances = np.sqrt(((aligned - mean) ** 2).sum(axis=(1, 2)))
    result = GPAResult(
        frozen_copy(aligned),
        frozen_copy(mean),
        transforms,
        frozen_copy(distances),
        n_iter,
        converged,
        change,
        float(sizes.mean()),
    )
    if post_align:
        result = _post_align(result, scheme="auto", nose_index=None)
    if rescale_to_input:
        result = rescale(result, result.input_size, units="input")
    return result


def _apply_similarity(result: GPAResult, similarity: Similarity, **changes) -> GPAResult:
    """``result`` with ``similarity`` (linear, about the origin) applied to its frame."""
    linear = similarity.scale * similarity.rotation
    return replace(
        result,
        aligned=frozen_copy(result.aligned @ linear.T),
        mean=frozen_copy(result.mean @ linear.T),
        transforms=tuple(t.compose(similarity) for t in result.transforms),
        procrustes_distances=frozen_copy(result.procrustes_distances * similarity.scale),
        **changes,
    )


def rescale(
    result: GPAResult, factor: float, *, units: Literal["unit", "input"] = "input"
) -> GPAResult:
    """Scale the aligned frame by ``factor`` about the origin (transforms updated).

    ``rescale(result, result.input_size)`` expresses the aligned set in the inputs' units
    (millimetres for scans): the mean then has the average centroid size of the inputs.
    ``units`` records what the result's lengths now mean.
    """
    factor = float(factor)
    if not (np.isfinite(factor) and factor > 0):
        raise ValueError(f"rescale factor must be positive, got {factor}")
    dim = result.mean.shape[1]
    return _apply_similarity(result, Similarity(np.eye(dim), factor), units=units)


def face_frame_rotation(
    landmarks: np.ndarray,
    *,
    scheme: OrientScheme = "auto",
    nose_index: int | None = None,
) -> np.ndarray:
    """The rotation ``Q`` (det +1) with ``landmarks @ Q.T`` facing +z, y up, x to the
    subject's left (the canonical frame of :mod:`morphable.geometry.conventions`).

    Rules (thesis 4.4 fixes the facing direction and assumes y up; these make that exact):

    ``"ibug68"`` (``"auto"`` picks it for 68 or 112 points, whose first 68 are iBUG):
        x = from the right-eye centroid (points 36–41) to the left-eye centroid (42–47);
        y = from the outer-lip centroid (48–59) up to the eyes' midpoint, made
        orthogonal to x; z = x × y (out of the face, towards the nose tip).
    ``"pca"`` (``"auto"`` otherwise):
        z = the smallest-variance principal axis of the landmarks (the face-plane
        normal), signed towards ``nose_index`` if given — else towards the current +z,
        i.e. the input is assumed to face roughly +z already; y = the current +y made
        orthogonal to z (the thesis's "y always faces up"); x = y × z. This only removes
        a moderate residual tilt; it cannot recover an arbitrary orientation.

    Parameters
    ----------
    landmarks : (l, 3) float64
        Mean (or any) landmarks, centred or not, any units.
    scheme : {"auto", "ibug68", "pca"}, keyword-only
    nose_index : int, optional, keyword-only
        Index of a landmark on the nose (e.g. the nose tip), for the ``"pca"`` sign.

    Returns
    -------
    (3, 3) float64
        Rows are the new x, y, z axes expressed in the old frame.
    """
    landmarks = np.asarray(landmarks, dtype=np.float64)
    if landmarks.ndim != 2 or landmarks.shape[1] != 3:
        raise ValueError(f"post alignment needs (l, 3) landmarks, got {landmarks.shape}")
    if scheme == "auto":
        scheme = "ibug68" if len(landmarks) in IBUG_PREFIXED_SIZES else "pca"
    if scheme == "ibug68":
        if len(landmarks) < 68:
            raise ValueError(f"the ibug68 rule needs >= 68 landmarks, got {len(landmarks)}")
        right = landmarks[IBUG_68_GROUPS["right_eye"]].mean(axis=0)
        left = landmarks[IBUG_68_GROUPS["left_eye"]].mean(axis=0)
        mouth = landmarks[IBUG_68_GROUPS["outer_lips"]].mean(axis=0)
        x = _unit(left - right, "eye centroids coincide")
        up = (left + right) / 2 - mouth
        y = _unit(up - (up @ x) * x, "mouth lies on the line through the eyes")
        z = np.cross(x, y)
    elif scheme == "pca":
        centred = landmarks - landmarks.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        z = vt[-1]
        towards = np.array([0.0, 0.0, 1.0]) if nose_index is None else centred[int(nose_index)]
        if z @ towards < 0:
            z = -z
        up = np.array([0.0, 1.0, 0.0])
        y = _unit(up - (up @ z) * z, "face normal is parallel to y: cannot keep y up")
        x = np.cross(y, z)
    else:
        raise ValueError(f"scheme must be 'auto', 'ibug68' or 'pca', got {scheme!r}")
    return np.stack([x, y, z])


def _unit(vector: np.ndarray, problem: str) -> np.ndarray:
    norm = float(np.linalg.norm(vector))
    if norm < 1e-12:
        raise ValueError(f"cannot orient the face: {problem}")
    return vector / norm


def post_align(
    result: GPAResult,
    *,
    scheme: OrientScheme = "auto",
    nose_index: int | None = None,
) -> GPAResult:
    """Rotate a 3D GPA result so the mean faces +z with y up (thesis 4.4).

    The rotation comes from :func:`face_frame_rotation` of ``result.mean`` (see there for
    the rule) and is appended to every shape's transform; distances are unchanged.
    """
    return _post_align(result, scheme=scheme, nose_index=nose_index)


def _post_align(result: GPAResult, *, scheme: OrientScheme, nose_index: int | None) -> GPAResult:
    if result.mean.shape[1] != 3:
        raise ValueError("post alignment is defined for 3D shapes only")
    rotation = face_frame_rotation(result.mean, scheme=scheme, nose_index=nose_index)
    return _apply_similarity(result, Similarity(rotation), oriented=True)

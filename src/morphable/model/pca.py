"""Principal Component Analysis of face attribute vectors, thesis chapter 6.

Every face attribute (shape or colour) is one vector of ``D = 3N`` parameter values,
vertex-interleaved (``x1 y1 z1 x2 ...`` or ``r1 g1 b1 r2 ...``, eq. 6.5). :func:`fit_pca`
finds the mean, an orthonormal principal basis sorted by variance and the variance along
each basis vector (eqs. 6.21-6.35), optionally after the thesis's projection of every face
into the tangent space of the unit hypersphere at the mean face (section 6.4.1).

Tangent space, exactly as section 6.3-6.4.1
-------------------------------------------
1. Each face is scaled to unit length, ``F_i = x_i / |x_i|`` (eq. 6.8).
2. The mean face is the plain average of the unit faces, ``F_m = (1/k) sum F_i``
   (eq. 6.11; it is *not* re-normalised, as in the thesis).
3. Each face is rescaled onto the plane ``<F_m|F> = 1`` by
   ``gamma_i = 1 / <F_m|F_i>`` (eqs. 6.12-6.14).

The tangent faces are unitless. To keep every model in millimetres (colours in the input's
units, [0, 1] RGB) the tangent plane is mapped back by one global factor
``s = (1/k) sum_i <F_m|x_i>`` (the mean of ``|x_i| / gamma_i``, in the input's units), i.e.
the PCA runs on ``y_i = s * gamma_i * F_i = x_i / <n|x_i>`` with ``n = F_m / s``. In those
units the mean is ``s`` times the tangent mean, the basis vectors (directions) are the
tangent basis vectors unchanged, and the variances are ``s**2`` times the tangent-space
variances. The projection removes each face's overall scale about the origin (size for
shape, brightness for colour): the basis is orthogonal to ``n``. ``n`` is kept in
:attr:`PCAResult.tangent_normal` so that new faces can be mapped the same way
(:func:`to_tangent`).

Routes
------
With ``A`` the ``(k, D)`` matrix of mean-centred faces (``F_mc^T`` of eq. 6.22), the
covariance ``A^T A / (k - 1)`` (eq. 6.31) is ``D x D``. When ``k <= D`` (the usual case:
fewer faces than dimensions) the eigenvectors come from the ``k x k`` Gram matrix
``A A^T`` instead: if ``A A^T u = lambda u`` then ``A^T u / sqrt(lambda)`` is a unit
eigenvector of ``A^T A`` with the same eigenvalue. Both routes give the same components
(tested), variances ``lambda / (k - 1)`` (eq. 6.26).

Determinism
-----------
Faces are put in a canonical order (by a hash of their bytes) before any sum, so a rebuild
from the same faces in another order is bit-identical; and each component's sign is fixed so
that its largest-magnitude entry is positive (as scikit-learn's ``svd_flip``; ties within a
relative ``1e-9`` go to the lowest index), which makes the two routes agree too.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg

__all__ = ["PCAResult", "fit_pca", "to_tangent", "normalise_signs"]

#: eigenvalues below this fraction of the largest are numerical zeros (rank deficiency)
_RELATIVE_EIGENVALUE_FLOOR = 1e-10
#: entries within this relative distance of the largest magnitude count as ties (signs)
_SIGN_TIE_TOLERANCE = 1e-9

Route = Literal["auto", "gram", "covariance"]


@dataclass(frozen=True)
class PCAResult:
    """The result of :func:`fit_pca`. All arrays float64 and read-only.

    Attributes
    ----------
    mean : (D,) float64
        Mean face, in the input's units (mm for shape); eq. 6.1 / 6.11.
    components : (K, D) float64
        Principal components as orthonormal **rows**, sorted by decreasing variance
        (eqs. 6.16, 6.27); the rows are the ``|P_i>`` of eq. 6.15.
    variances : (K,) float64
        ``sigma_i**2`` along each component (eq. 6.26), in squared input units, with the
        ``1 / (k - 1)`` normalisation of eq. 6.26.
    n_samples : int
        Number of training faces ``k``.
    total_variance : float
        Sum of the variances of *all* non-zero components, before any truncation
        (the trace of the covariance), for compactness.
    tangent : bool
        Whether the faces were projected into the tangent space first.
    tangent_normal : (D,) float64 or None
        ``n = F_m / s`` (units 1/input units): a face ``x`` maps to the model's tangent
        plane as ``x / <n|x>``. None for plain PCA.
    route : {"gram", "covariance"}
        Which eigenproblem was solved.
    """

    mean: np.ndarray
    components: np.ndarray
    variances: np.ndarray
    n_samples: int
    total_variance: float
    tangent: bool
    tangent_normal: np.ndarray | None
    route: str

    @property
    def n_components(self) -> int:
        """Number of retained components ``K``."""
        return int(self.components.shape[0])

    @property
    def stddevs(self) -> np.ndarray:
        """(K,) float64: ``sigma_i``, standard deviation along each component."""
        return np.sqrt(self.variances)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    a.flags.writeable = False
    return a


def normalise_signs(components: np.ndarray) -> np.ndarray:
    """Flip each row so that its largest-magnitude entry is positive.

    Parameters
    ----------
    components : (K, D) float
        Rows to normalise (not modified).

    Returns
    -------
    (K, D) float64
        A copy with deterministic signs. Entries within a relative ``1e-9`` of the
        largest magnitude count as tied; the lowest index among them decides.

    Examples
    --------
    >>> normalise_signs(np.array([[0.6, -0.8], [-1.0, 0.0]]))
    array([[-0.6,  0.8],
           [ 1. , -0. ]])
    """
    return _normalise_signs_inplace(np.array(components, dtype=np.float64, copy=True))


def _normalise_signs_inplace(c: np.ndarray) -> np.ndarray:
    """:func:`normalise_signs` on ``c`` itself, row by row (no full-size temporaries)."""
    for row in c:
        mag = np.abs(row)
        first = int(np.argmax(mag >= mag.max() * (1.0 - _SIGN_TIE_TOLERANCE)))
        if row[first] < 0:
            np.negative(row, out=row)
    return c


def _tangent_projection(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces in the tangent plane at the mean (eqs. 6.8-6.14), scaled back to data units.

    Returns ``(y, n)``: ``y = x / <n|x>`` row by row, and the normal ``n = F_m / s``.
    """
    norms = np.linalg.norm(data, axis=1)
    if np.any(norms == 0):
        raise ValueError("tangent-space PCA: a face vector is all zeros (eq. 6.8 undefined)")
    unit = data / norms[:, None]  # eq. 6.8
    f_mean = unit.mean(axis=0)  # eq. 6.11
    dots = unit @ f_mean  # <F_m|F_i>
    if np.any(dots <= 0):
        bad = int(np.flatnonzero(dots <= 0)[0])
        raise ValueError(
            f"tangent-space PCA: face {bad} points away from the mean face "
            "(<F_m|F_i> <= 0, eq. 6.14 undefined)"
        )
    # gamma_i = 1 / <F_m|F_i> (eq. 6.14); tangent face gamma_i F_i (eq. 6.12).
    # <F_m|x_i> = |x_i| <F_m|F_i>: x_i = <F_m|x_i> * (gamma_i F_i).
    scale = float(np.mean(norms * dots))  # s, mean of <F_m|x_i>, data units
    normal = f_mean / scale
    y = (unit / dots[:, None]) * scale  # s * gamma_i * F_i
    return y, normal


def to_tangent(data: np.ndarray, tangent_normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map faces into a model's tangent plane: ``x / <n|x>`` (thesis 6.4.1, 7.2).

    Parameters
    ----------
    data : (D,) or (k, D) float
        Face vectors, in the model's units.
    tangent_normal : (D,) float
        :attr:`PCAResult.tangent_normal`.

    Returns
    -------
    mapped : same shape as ``data``, float64
        The faces in the tangent plane (data units).
    factors : () or (k,) float64
        ``<n|x>`` per face: ``data == mapped * factors``.

    Examples
    --------
    >>> y, f = to_tangent(np.array([2.0, 0.0]), np.array([1.0, 0.0]))
    >>> y.tolist(), float(f)
    ([1.0, 0.0], 2.0)
    """
    x = np.asarray(data, dtype=np.float64)
    factors = x @ np.asarray(tangent_normal, dtype=np.float64)
    if np.any(factors <= 0):
        raise ValueError("face points away from the model's mean (<n|x> <= 0): no tangent image")
    return x / np.expand_dims(factors, -1), factors


def _canonical_order(data: np.ndarray) -> np.ndarray:
    keys = [hashlib.sha1(np.ascontiguousarray(row).tobytes()).digest() for row in data]
    return np.array(sorted(range(len(keys)), key=lambda i: keys[i]), dtype=np.int64)


def fit_pca(
    data: np.ndarray,
    *,
    tangent: bool = True,
    n_components: int | None = None,
    variance_fraction: float | None = None,
    route: Route = "auto",
) -> PCAResult:
    """Principal Component Analysis of ``k`` face vectors (thesis 6.3-6.4).

    Parameters
    ----------
    data : (k, D) float
        One face attribute vector per row (vertex-interleaved xyz or rgb), e.g. mm.
        Not modified. Needs ``k >= 2``.
    tangent : bool
        Project into the tangent space at the mean first (section 6.4.1, see the module
        docstring). False: plain PCA in the input's units, as BFM-style tools do it.
    n_components : int, optional
        Keep at most this many components.
    variance_fraction : float in (0, 1], optional
        Keep the fewest leading components whose variance reaches this fraction of the
        total. Combined with ``n_components``, the smaller count wins.
    route : {"auto", "gram", "covariance"}
        Eigenproblem: ``k x k`` Gram matrix (auto when ``k <= D``) or ``D x D`` covariance.

    Returns
    -------
    PCAResult
        At most ``min(k - 1, D)`` components; numerically zero ones (below ``1e-10`` of the
        largest variance) are dropped.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> x = rng.normal(size=(20, 2)) * [3.0, 0.5] + [10.0, 0.0]
    >>> pca = fit_pca(x, tangent=False)
    >>> pca.components.shape, bool(pca.variances[0] > pca.variances[1])
    ((2, 2), True)
    >>> bool(np.allclose(pca.variances, np.linalg.eigvalsh(np.cov(x.T))[::-1]))
    True
    """
    x = np.asarray(data, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"data must have shape (k, D), got {x.shape}")
    k, dim = x.shape
    if k < 2:
        raise ValueError(f"PCA needs at least 2 faces, got {k}")
    if dim == 0:
        raise ValueError("data has zero dimensions")
    if not np.isfinite(x).all():
        bad = int(np.flatnonzero(~np.isfinite(x).all(axis=1))[0])
        raise ValueError(f"data holds NaN or inf (first in face {bad})")
    if n_components is not None and n_components < 1:
        raise ValueError(f"n_components must be >= 1, got {n_components}")
    if variance_fraction is not None and not 0.0 < variance_fraction <= 1.0:
        raise ValueError(f"variance_fraction must lie in (0, 1], got {variance_fraction}")
    if route not in ("auto", "gram", "covariance"):
        raise ValueError(f"route must be 'auto', 'gram' or 'covariance', got {route!r}")

    x = x[_canonical_order(x)]  # sums in a fixed order: rebuilds are bit-identical
    normal = None
    if tangent:
        x, normal = _tangent_projection(x)
    mean = x.mean(axis=0)
    centred = x - mean if x is data else np.subtract(x, mean, out=x)  # A = F_mc^T, eq. 6.22
    chosen = ("gram" if k <= dim else "covariance") if route == "auto" else route

    if chosen == "gram":
        gram = centred @ centred.T  # k x k
        eigvals, eigvecs = np.linalg.eigh(gram)
        eigvals, eigvecs = eigvals[::-1], eigvecs[:, ::-1]
        keep = eigvals > _RELATIVE_EIGENVALUE_FLOOR * max(eigvals[0], 0.0)
        eigvals, eigvecs = eigvals[keep], eigvecs[:, keep]
        # (K, D) rows: unit eigenvectors of A^T A, one contiguous GEMM
        comps = (eigvecs.T @ centred) / np.sqrt(eigvals)[:, None]
        # One re-orthonormalisation pass removes the rounding of the Gram route:
        # Cholesky QR, C = L Q with L L^T = C C^T, i.e. Gram-Schmidt of the rows (the
        # same Q as a QR with positive diagonal), at the cost of two K x K x D products.
        lower = np.linalg.cholesky(comps @ comps.T)
        comps = scipy.linalg.solve_triangular(lower, comps, lower=True, check_finite=False)
    else:
        cov_unscaled = centred.T @ centred  # D x D, (k - 1) cov, eq. 6.31
        eigvals, eigvecs = np.linalg.eigh(cov_unscaled)
        eigvals, eigvecs = eigvals[::-1], eigvecs[:, ::-1]
        keep = eigvals > _RELATIVE_EIGENVALUE_FLOOR * max(eigvals[0], 0.0)
        keep[k - 1 :] = False  # k faces about their mean span at most k - 1 directions
        eigvals, comps = eigvals[keep], eigvecs[:, keep].T
    variances = eigvals / (k - 1)  # eq. 6.26
    comps = _normalise_signs_inplace(np.ascontiguousarray(comps))
    total = float(variances.sum())

    count = len(variances)
    if variance_fraction is not None and total > 0:
        cumulative = np.cumsum(variances) / total
        count = min(count, int(np.searchsorted(cumulative, variance_fraction * (1 - 1e-12))) + 1)
    if n_components is not None:
        count = min(count, n_components)
    return PCAResult(
        mean=_frozen(mean),
        components=_frozen(comps[:count]),
        variances=_frozen(variances[:count]),
        n_samples=k,
        total_variance=total,
        tangent=tangent,
        tangent_normal=None if normal is None else _frozen(normal),
        route=chosen,
    )

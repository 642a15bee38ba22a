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

__all__ = ["GRAM_BLOCK_FACES", "PCAResult", "fit_pca", "to_tangent", "normalise_signs"]

#: eigenvalues below this fraction of the largest are numerical zeros (rank deficiency)
_RELATIVE_EIGENVALUE_FLOOR = 1e-10
#: the same for float32 products (their rounding leaves ~1e-8 of the largest in the zeros)
_RELATIVE_EIGENVALUE_FLOOR_32 = 1e-6
#: entries within this relative distance of the largest magnitude count as ties (signs)
_SIGN_TIE_TOLERANCE = 1e-9
#: Faces per block of the Gram route (:func:`fit_pca`): fixed, so rebuilds are bit-identical
GRAM_BLOCK_FACES = 128
#: Entries of the (K, chunk) slices the re-orthonormalisation solves at a time
_SOLVE_CHUNK_ENTRIES = 1 << 22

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
    # C order: numpy 2.4's in-place ``np.negative`` on a strided row (the rows of a
    # Fortran-ordered array, e.g. ``(q @ u).T``) writes wrong values.
    return _normalise_signs_inplace(np.array(components, dtype=np.float64, order="C", copy=True))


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
    keys = [
        hashlib.sha1(np.ascontiguousarray(row, dtype=np.float64).tobytes()).digest()
        for row in data
    ]
    return np.array(sorted(range(len(keys)), key=lambda i: keys[i]), dtype=np.int64)


class _Faces:
    """Row blocks of the data in canonical order, as float64, mapped by ``y = c x - m``.

    The faces are never copied whole: every pass reads ``block`` rows at a time
    (``x[order[i:i + block]]``), so beyond the input itself the PCA holds two blocks,
    the ``k x k`` Gram matrix and the components.
    """

    def __init__(self, data: np.ndarray, order: np.ndarray, block: int):
        self.data, self.order, self.block = data, order, block
        self.scale = np.ones(len(order))  # c_i: tangent factors (1 for plain PCA)
        self.mean: np.ndarray | None = None

    def spans(self) -> list[tuple[int, int]]:
        k = len(self.order)
        return [(i, min(i + self.block, k)) for i in range(0, k, self.block)]

    def raw(self, start: int, stop: int) -> np.ndarray:
        return np.asarray(self.data[self.order[start:stop]], dtype=np.float64)

    def centred(self, start: int, stop: int, dtype) -> np.ndarray:
        """Rows ``start:stop`` of ``A = Y - mean`` (eq. 6.22), in ``dtype``."""
        y = self.raw(start, stop)
        y *= self.scale[start:stop, None]
        y -= self.mean
        return y if dtype == np.float64 else y.astype(dtype)


def _tangent_factors(faces: _Faces) -> np.ndarray:
    """Set ``faces.scale`` to ``c_i = s / (|x_i| <F_m|F_i>)``; return ``n = F_m / s``.

    The same quantities as :func:`_tangent_projection` (eqs. 6.8-6.14), computed block by
    block: ``y_i = s * gamma_i * F_i = c_i x_i``.
    """
    k = len(faces.order)
    norms = np.empty(k)
    f_sum = np.zeros(faces.data.shape[1])
    for start, stop in faces.spans():
        x = faces.raw(start, stop)
        norms[start:stop] = np.sqrt(np.einsum("ij,ij->i", x, x))
        if np.any(norms[start:stop] == 0):
            raise ValueError("tangent-space PCA: a face vector is all zeros (eq. 6.8 undefined)")
        f_sum += (x / norms[start:stop, None]).sum(axis=0)  # eq. 6.8
    f_mean = f_sum / k  # eq. 6.11
    dots = np.empty(k)
    for start, stop in faces.spans():
        dots[start:stop] = (faces.raw(start, stop) @ f_mean) / norms[start:stop]  # <F_m|F_i>
    if np.any(dots <= 0):
        bad = int(faces.order[np.flatnonzero(dots <= 0)[0]])
        raise ValueError(
            f"tangent-space PCA: face {bad} points away from the mean face "
            "(<F_m|F_i> <= 0, eq. 6.14 undefined)"
        )
    scale = float(np.mean(norms * dots))  # s, mean of <F_m|x_i>, data units
    faces.scale = scale / (norms * dots)
    return f_mean / scale


def _gram_eigen(faces: _Faces, dtype) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (decreasing, numerical zeros dropped) and eigenvectors of ``G = A A^T``.

    ``G`` is accumulated one pair of row blocks at a time (upper block triangle,
    mirrored); the products run in ``dtype`` (float32 halves their memory traffic), the
    eigendecomposition in float64.
    """
    k = len(faces.order)
    spans = faces.spans()
    gram = np.empty((k, k))
    for bi, (i0, i1) in enumerate(spans):
        rows = faces.centred(i0, i1, dtype)
        for j0, j1 in spans[bi:]:
            cols = rows if j0 == i0 else faces.centred(j0, j1, dtype)
            block = rows @ cols.T
            gram[i0:i1, j0:j1] = block
            gram[j0:j1, i0:i1] = block.T
    eigvals, eigvecs = np.linalg.eigh(gram)
    del gram
    eigvals, eigvecs = eigvals[::-1], eigvecs[:, ::-1]
    floor = _RELATIVE_EIGENVALUE_FLOOR if dtype == np.float64 else _RELATIVE_EIGENVALUE_FLOOR_32
    keep = eigvals > floor * max(eigvals[0], 0.0)
    keep[k - 1 :] = False  # k faces about their mean span at most k - 1 directions
    return eigvals[keep], eigvecs[:, keep]


def _gram_rows(faces: _Faces, eigvals: np.ndarray, eigvecs: np.ndarray, dtype) -> np.ndarray:
    """(K, D) float64 unit components ``A^T u / sqrt(lambda)``, one row block at a time.

    One Cholesky-QR pass in float64 then re-orthonormalises them (Gram-Schmidt of the
    rows: ``C = L Q`` with ``L L^T = C C^T``); row ``i`` depends on rows ``<= i`` only, so
    computing just the retained components changes nothing but the cost.
    """
    count = len(eigvals)
    comps = np.zeros((count, faces.data.shape[1]))
    vectors = np.ascontiguousarray(eigvecs.T, dtype=dtype)  # (K, k)
    for i0, i1 in faces.spans():
        rows = faces.centred(i0, i1, dtype)
        comps += vectors[:, i0:i1] @ rows
        del rows
    comps /= np.sqrt(eigvals)[:, None]
    lower = np.linalg.cholesky(comps @ comps.T)
    # L^-1 C column chunk by column chunk, in place (the columns are independent)
    width = max(1, _SOLVE_CHUNK_ENTRIES // max(count, 1))
    for c0 in range(0, comps.shape[1], width):
        comps[:, c0 : c0 + width] = scipy.linalg.solve_triangular(
            lower, comps[:, c0 : c0 + width], lower=True, check_finite=False
        )
    return comps


def fit_pca(
    data: np.ndarray,
    *,
    tangent: bool = True,
    n_components: int | None = None,
    variance_fraction: float | None = None,
    route: Route = "auto",
    dtype: type | str = np.float64,
    block_size: int = GRAM_BLOCK_FACES,
) -> PCAResult:
    """Principal Component Analysis of ``k`` face vectors (thesis 6.3-6.4).

    Parameters
    ----------
    data : (k, D) float
        One face attribute vector per row (vertex-interleaved xyz or rgb), e.g. mm;
        float64 or float32 (e.g. a memory map). Not modified and never copied whole.
        Needs ``k >= 2``.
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
    dtype : {float64, float32}
        Precision of the Gram route's matrix products (the bulk of the work and of the
        memory traffic). Sums, the eigendecomposition, the re-orthonormalisation and the
        result are float64 either way; float32 agrees with float64 to about 1e-5
        relative on the leading components (tested).
    block_size : int
        Faces per block of the Gram route: its working memory beyond the input and the
        ``(K, D)`` result is two ``block_size x D`` blocks and the ``k x k`` Gram matrix.
        The result depends on it in the last bits only; keep it fixed for bit-identical
        rebuilds.

    Returns
    -------
    PCAResult
        At most ``min(k - 1, D)`` components; numerically zero ones (below ``1e-10`` of the
        largest variance, ``1e-6`` with float32 products) are dropped.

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
    x = np.asarray(data)
    if x.dtype not in (np.float64, np.float32):
        x = x.astype(np.float64)
    work = np.dtype(dtype)
    if work not in (np.float64, np.float32):
        raise ValueError(f"dtype must be float64 or float32, got {work}")
    if x.ndim != 2:
        raise ValueError(f"data must have shape (k, D), got {x.shape}")
    k, dim = x.shape
    if k < 2:
        raise ValueError(f"PCA needs at least 2 faces, got {k}")
    if dim == 0:
        raise ValueError("data has zero dimensions")
    if block_size < 1:
        raise ValueError(f"block_size must be >= 1, got {block_size}")
    for start in range(0, k, block_size):
        finite = np.isfinite(x[start : start + block_size]).all(axis=1)
        if not finite.all():
            bad = start + int(np.flatnonzero(~finite)[0])
            raise ValueError(f"data holds NaN or inf (first in face {bad})")
    if n_components is not None and n_components < 1:
        raise ValueError(f"n_components must be >= 1, got {n_components}")
    if variance_fraction is not None and not 0.0 < variance_fraction <= 1.0:
        raise ValueError(f"variance_fraction must lie in (0, 1], got {variance_fraction}")
    if route not in ("auto", "gram", "covariance"):
        raise ValueError(f"route must be 'auto', 'gram' or 'covariance', got {route!r}")

    order = _canonical_order(x)  # sums in a fixed order: rebuilds are bit-identical
    chosen = ("gram" if k <= dim else "covariance") if route == "auto" else route
    normal = None
    if chosen == "gram":
        faces = _Faces(x, order, block_size)
        if tangent:
            normal = _tangent_factors(faces)
        total = np.zeros(dim)
        for start, stop in faces.spans():
            total += (faces.raw(start, stop) * faces.scale[start:stop, None]).sum(axis=0)
        mean = total / k
        faces.mean = mean
        eigvals, eigvecs = _gram_eigen(faces, work)
    else:
        # D < k: the data is small (D x D fits); the dense route of eqs. 6.31-6.35
        y = np.asarray(x[order], dtype=np.float64)
        if tangent:
            y, normal = _tangent_projection(y)
        mean = y.mean(axis=0)
        centred = np.subtract(y, mean, out=y)  # A = F_mc^T, eq. 6.22
        cov_unscaled = centred.T @ centred  # D x D, (k - 1) cov, eq. 6.31
        eigvals, eigvecs = np.linalg.eigh(cov_unscaled)
        eigvals, eigvecs = eigvals[::-1], eigvecs[:, ::-1]
        keep = eigvals > _RELATIVE_EIGENVALUE_FLOOR * max(eigvals[0], 0.0)
        keep[k - 1 :] = False  # k faces about their mean span at most k - 1 directions
        eigvals, eigvecs = eigvals[keep], eigvecs[:, keep]
    variances = eigvals / (k - 1)  # eq. 6.26
    total = float(variances.sum())
    count = len(variances)
    if variance_fraction is not None and total > 0:
        cumulative = np.cumsum(variances) / total
        count = min(count, int(np.searchsorted(cumulative, variance_fraction * (1 - 1e-12))) + 1)
    if n_components is not None:
        count = min(count, n_components)
    if chosen == "gram":
        comps = _gram_rows(faces, eigvals[:count], eigvecs[:, :count], work)
    else:
        comps = np.ascontiguousarray(eigvecs[:, :count].T)
    comps = _normalise_signs_inplace(comps)
    return PCAResult(
        mean=_frozen(mean),
        components=_frozen(comps),
        variances=_frozen(variances[:count]),
        n_samples=k,
        total_variance=total,
        tangent=tangent,
        tangent_normal=None if normal is None else _frozen(normal),
        route=chosen,
    )

"""Model quality metrics: compactness, generalisation and specificity.

The three standard measures of a statistical shape model (Styner et al., "Evaluation of
3D correspondence methods for model building", IPMI 2003; used by LSFM, Booth et al. 2016),
as curves against the number of components ``K``. Shape errors are mean per-vertex
Euclidean distances in millimetres; applied to colour arrays the same functions give RGB
distances in [0, 1] units. Each function returns a :class:`CurveResult` with plain arrays,
ready for a table or a plot (no plotting here).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from morphable.model.model import SubModel, submodel_from_pca
from morphable.model.pca import PCAResult, fit_pca

__all__ = ["CurveResult", "compactness", "generalisation", "specificity"]


@dataclass(frozen=True)
class CurveResult:
    """A metric against the number of components.

    Attributes
    ----------
    n_components : (n,) int64
        The ``K`` values.
    values : (n,) float64
        The metric at each ``K`` (a fraction for compactness, mm for shape errors).
    standard_errors : (n,) float64
        Standard error of each value (NaN where not defined).
    units : str
        What ``values`` measure, for table headers ("fraction", "mm", ...).
    """

    n_components: np.ndarray
    values: np.ndarray
    standard_errors: np.ndarray
    units: str

    def as_rows(self) -> list[tuple[int, float, float]]:
        """``(K, value, standard error)`` tuples, for tables."""
        return [
            (int(k), float(v), float(e))
            for k, v, e in zip(self.n_components, self.values, self.standard_errors, strict=True)
        ]


def _ks(requested: Sequence[int] | None, available: int) -> np.ndarray:
    if available < 1:
        raise ValueError("the model has no components")
    if requested is None:
        return np.arange(1, available + 1, dtype=np.int64)
    ks = np.asarray(requested, dtype=np.int64).reshape(-1)
    if ks.size == 0 or ks.min() < 1:
        raise ValueError("n_components must be a non-empty sequence of values >= 1")
    return np.minimum(ks, available)


def compactness(
    model: SubModel | PCAResult,
    *,
    n_samples: int | None = None,
    n_components: Sequence[int] | None = None,
) -> CurveResult:
    """Cumulative variance fraction ``C(K) = sum_{i<=K} lambda_i / total`` (thesis fig. 7.5).

    Parameters
    ----------
    model : SubModel or PCAResult
        For a :class:`SubModel` the total is :attr:`SubModel.total_variance` (retained
        variance plus the noise variance over the discarded dimensions), for a
        :class:`PCAResult` its ``total_variance``.
    n_samples : int, optional
        Training-set size for the standard error ``sum_{i<=K} sqrt(2 / n) lambda_i / total``
        (Styner et al. 2003). Taken from a PCAResult; NaN when unknown.
    n_components : sequence of int, optional
        ``K`` values (default ``1 .. K``).

    Examples
    --------
    >>> sub = SubModel(np.zeros(3), np.eye(3)[:, :2], [3.0, 1.0])
    >>> compactness(sub).values.tolist()
    [0.75, 1.0]
    """
    if isinstance(model, PCAResult):
        variances, total = model.variances, model.total_variance
        n_samples = model.n_samples if n_samples is None else n_samples
    else:
        variances, total = model.variances, model.total_variance
    ks = _ks(n_components, len(variances))
    if total <= 0:
        raise ValueError("the model has zero total variance")
    cumulative = np.cumsum(variances) / total
    values = cumulative[ks - 1]
    if n_samples:
        errors = np.sqrt(2.0 / n_samples) * values
    else:
        errors = np.full(len(ks), np.nan)
    return CurveResult(ks, values, errors, "fraction")


def _per_vertex(diff: np.ndarray) -> np.ndarray:
    """Mean per-vertex Euclidean norm of ``(..., 3N)`` differences."""
    d = diff.reshape(*diff.shape[:-1], -1, 3)
    return np.linalg.norm(d, axis=-1).mean(axis=-1)


def _flat(data, name: str) -> np.ndarray:
    a = np.asarray(data, dtype=np.float64)
    if a.ndim == 3 and a.shape[2] == 3:
        a = a.reshape(a.shape[0], -1)
    if a.ndim != 2 or a.shape[1] % 3:
        raise ValueError(f"{name} must have shape (k, N, 3) or (k, 3N), got {np.shape(data)}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} holds NaN or inf")
    return a


def generalisation(
    data: np.ndarray,
    *,
    tangent: bool = True,
    n_components: Sequence[int] | None = None,
) -> CurveResult:
    """Leave-one-out reconstruction error against ``K`` (thesis 7.2's projection test).

    For each face ``i``: a model is built from the other ``k - 1`` faces (Gram route,
    ``O(k^2 D)``), face ``i`` is projected on its first ``K`` components (eq. 7.15) and
    rebuilt (eq. 7.2); the error is the mean per-vertex distance between face and
    reconstruction. Values are means over the ``k`` faces, standard errors
    ``std / sqrt(k)``.

    Parameters
    ----------
    data : (k, N, 3) float
        Training faces in correspondence (mm, or [0, 1] RGB); ``k >= 3``.
    tangent : bool
        Build tangent-space (thesis) or plain models, as :func:`~morphable.model.build_model`.
    n_components : sequence of int, optional
        ``K`` values (default ``1 .. k - 2``, all a ``k - 1`` face model has); larger values
        are capped at that.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> faces = rng.normal(size=(6, 4, 3)) + 10
    >>> g = generalisation(faces, tangent=False)
    >>> bool(np.all(np.diff(g.values) <= 1e-12))
    True
    """
    x = _flat(data, "data")
    k = len(x)
    if k < 3:
        raise ValueError(f"leave-one-out needs at least 3 faces, got {k}")
    ks = _ks(n_components, k - 2)
    kmax = int(ks.max())
    errors = np.empty((k, len(ks)))
    everyone = np.arange(k)
    for i in range(k):
        pca = fit_pca(x[everyone != i], tangent=tangent, n_components=kmax, route="gram")
        sub = submodel_from_pca(pca)
        for j, kk in enumerate(ks):
            kk = min(int(kk), sub.n_components)
            errors[i, j] = _per_vertex(sub.reconstruct(x[i], n_components=kk) - x[i])
    return CurveResult(
        ks, errors.mean(axis=0), errors.std(axis=0, ddof=1) / np.sqrt(k), "data units"
    )


def specificity(
    model: SubModel,
    training: np.ndarray,
    *,
    rng: np.random.Generator,
    n_samples: int = 100,
    n_components: Sequence[int] | None = None,
) -> CurveResult:
    """Distance of random model faces to their nearest training face, against ``K``.

    ``n_samples`` coefficient vectors are drawn from ``N(0, I)`` (eq. 6.36) once; for each
    ``K`` the faces built from their first ``K`` entries (common random numbers, so the
    curve is smooth) are compared with every training face by mean per-vertex distance,
    and the distance to the nearest one is averaged. Standard error:
    ``std / sqrt(n_samples)``. Model samples of a tangent-space model have the mean's
    overall scale, so the distance includes the training faces' scale spread.

    Parameters
    ----------
    model : SubModel
        Shape (mm) or colour sub-model.
    training : (k, N, 3) float
        The faces the model was built from, same units.
    rng : numpy.random.Generator
    n_samples : int
    n_components : sequence of int, optional
        ``K`` values (default ``1 .. K``).

    Examples
    --------
    >>> sub = SubModel(np.zeros(3), np.eye(3)[:, :1], [1.0])
    >>> train = np.array([[[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]]])
    >>> s = specificity(sub, train, rng=np.random.default_rng(0), n_samples=50)
    >>> bool(0 < s.values[0] < 1)
    True
    """
    x = _flat(training, "training")
    if x.shape[1] != model.mean.size:
        raise ValueError(f"training faces have {x.shape[1]} values, the model {model.mean.size}")
    if n_samples < 2:
        raise ValueError(f"n_samples must be >= 2, got {n_samples}")
    ks = _ks(n_components, model.n_components)
    coefficients = rng.standard_normal((n_samples, int(ks.max())))
    values = np.empty(len(ks))
    errors = np.empty(len(ks))
    for j, kk in enumerate(ks):
        faces = model.vector(coefficients[:, :kk])  # (n, D)
        nearest = np.full(n_samples, np.inf)
        for face in x:  # k passes of O(n D), no (n, k, D) temporary
            np.minimum(nearest, _per_vertex(faces - face), out=nearest)
        values[j] = nearest.mean()
        errors[j] = nearest.std(ddof=1) / np.sqrt(n_samples)
    return CurveResult(ks, values, errors, "data units")

"""Outlier screening of training faces, as LSFM does it (Booth et al., IJCV 2018, 4.3).

A bad registration lands far from the rest of the training set in face space. Each face is
projected on the leading components of a model built from all faces; its score is the norm
of the *whitened* coefficients (``alpha_i / sigma_i``, the sigma-unit coefficients of
:mod:`morphable.model.model`), i.e. its Mahalanobis distance within that subspace. Faces
are ranked worst first and the worst share can be dropped before the final build, so that
a failed correspondence never silently enters the model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.model.model import SubModel, submodel_from_pca
from morphable.model.pca import fit_pca

__all__ = ["OutlierRanking", "OutlierScreen", "rank_outliers", "screen_outliers"]

#: default subspace: the fewest leading components explaining this share of the variance
DEFAULT_VARIANCE_FRACTION = 0.99


@dataclass(frozen=True)
class OutlierRanking:
    """Faces ranked by whitened-coefficient norm.

    Attributes
    ----------
    order : (k,) int64
        Face indices, worst (largest score) first; ties keep the lower index first.
    scores : (k,) float64
        Score of each face, indexed by face (not by rank): ``|c|`` over the leading
        ``n_components`` sigma-unit coefficients.
    n_components : int
        Number of leading components scored.
    """

    order: np.ndarray
    scores: np.ndarray
    n_components: int


@dataclass(frozen=True)
class OutlierScreen:
    """Result of :func:`screen_outliers`: kept and dropped face indices (ascending)."""

    kept: np.ndarray
    dropped: np.ndarray
    ranking: OutlierRanking


def _default_components(model: SubModel, k: int) -> int:
    cumulative = np.cumsum(model.variances) / max(model.total_variance, np.finfo(float).tiny)
    count = int(np.searchsorted(cumulative, DEFAULT_VARIANCE_FRACTION)) + 1
    # with every component the whitened norms of centred training data are all equal
    # (each face's leverage is (k - 1) / k), so keep the subspace well below k - 1
    return max(1, min(count, model.n_components, (k - 1) // 3))


def rank_outliers(
    model: SubModel, data: np.ndarray, *, n_components: int | None = None
) -> OutlierRanking:
    """Rank faces by the norm of their whitened coefficients on the leading components.

    Parameters
    ----------
    model : SubModel
        Usually built from ``data`` itself (see :func:`screen_outliers`).
    data : (k, N, 3) or (k, 3N) float
        The faces to score, in the model's units and vertex order.
    n_components : int, optional
        Leading components to score on. Default: the fewest explaining 99 % of the
        variance, at most ``(k - 1) // 3``.

    Returns
    -------
    OutlierRanking

    Examples
    --------
    >>> sub = SubModel(np.zeros(3), np.eye(3)[:, :2], [1.0, 1.0])
    >>> r = rank_outliers(sub, np.array([[0.1, 0, 0], [5.0, 0, 0], [0, 1.0, 0]]),
    ...                   n_components=2)
    >>> r.order.tolist()
    [1, 2, 0]
    """
    x = np.asarray(data, dtype=np.float64)
    x = x.reshape(len(x), -1) if x.ndim == 3 else x
    if x.ndim != 2 or x.shape[1] != model.mean.size:
        raise ValueError(f"data must have shape (k, {model.mean.size // 3}, 3), got {x.shape}")
    kk = _default_components(model, len(x)) if n_components is None else n_components
    if not 1 <= kk <= model.n_components:
        raise ValueError(f"n_components must lie in [1, {model.n_components}], got {kk}")
    scores = np.linalg.norm(model.project(x, n_components=kk), axis=1)
    order = np.argsort(-scores, kind="stable").astype(np.int64)
    return OutlierRanking(order, scores, int(kk))


def screen_outliers(
    data: np.ndarray,
    *,
    fraction: float = 0.05,
    tangent: bool = True,
    n_components: int | None = None,
) -> OutlierScreen:
    """Build a model from all faces, rank them, and drop the worst ``fraction``.

    Parameters
    ----------
    data : (k, N, 3) float
        Shapes (mm) or colours, in correspondence.
    fraction : float in [0, 1)
        Share of faces to drop: ``ceil(fraction * k)``, rounded down for floating error.
    tangent : bool
        Tangent-space or plain PCA for the screening model.
    n_components : int, optional
        See :func:`rank_outliers`.

    Returns
    -------
    OutlierScreen
        ``kept`` and ``dropped`` face indices (ascending), and the full ranking.
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"fraction must lie in [0, 1), got {fraction}")
    x = np.asarray(data, dtype=np.float64)
    x = x.reshape(len(x), -1) if x.ndim == 3 else x
    if x.ndim != 2 or len(x) < 3:
        raise ValueError(f"data must hold at least 3 faces (k, N, 3), got {np.shape(data)}")
    model = submodel_from_pca(fit_pca(x, tangent=tangent))
    ranking = rank_outliers(model, x, n_components=n_components)
    n_drop = int(np.ceil(fraction * len(x) - 1e-9))
    dropped = np.sort(ranking.order[:n_drop])
    kept = np.sort(ranking.order[n_drop:])
    return OutlierScreen(kept, dropped, ranking)

"""Statistical face models: tangent-space PCA, the morphable model, quality metrics.

Thesis chapter 6 (PCA, sensible-face region) and 7 (projection of out-of-sample faces).
"""

from morphable.model.metrics import (
    CurveResult,
    compactness,
    generalisation,
    specificity,
)
from morphable.model.model import (
    BoxRegion,
    Coefficients,
    MahalanobisBall,
    MorphableModel,
    SubModel,
    build_model,
    mahalanobis,
    submodel_from_pca,
)
from morphable.model.outliers import OutlierRanking, rank_outliers, screen_outliers
from morphable.model.pca import PCAResult, fit_pca, normalise_signs, to_tangent

__all__ = [
    "BoxRegion",
    "Coefficients",
    "CurveResult",
    "MahalanobisBall",
    "MorphableModel",
    "OutlierRanking",
    "PCAResult",
    "SubModel",
    "build_model",
    "compactness",
    "fit_pca",
    "generalisation",
    "mahalanobis",
    "normalise_signs",
    "rank_outliers",
    "screen_outliers",
    "specificity",
    "submodel_from_pca",
    "to_tangent",
]

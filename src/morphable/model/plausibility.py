"""Are a model's mean and its extreme faces faces? Folds and spikes of mean ± k sigma.

A model whose training faces carry fins or folds passes them on to its mean and, worse,
to the faces along its leading components: the ±3 sigma faces tear where the training
set disagreed. :func:`model_plausibility` counts folds and spikes
(:mod:`morphable.geometry.plausibility`) on the mean and on mean ± ``n_sigma`` sigma
along each of the first components, the faces a researcher looks at first.
"""

from __future__ import annotations

import numpy as np

from morphable.geometry.plausibility import Plausibility, PlausibilityCheck
from morphable.model.model import MorphableModel

__all__ = ["PREVIEW_FACES", "model_plausibility"]

#: How many leading shape components :func:`model_plausibility` checks by default.
PREVIEW_FACES = 5


def model_plausibility(
    model: MorphableModel, *, n_components: int = PREVIEW_FACES, n_sigma: float = 3.0
) -> dict[str, Plausibility]:
    """Folds and spikes of the model's mean and of mean ± n_sigma along its first components.

    Parameters
    ----------
    model : MorphableModel
    n_components : int
        Leading shape components to check (fewer if the model has fewer).
    n_sigma : float
        How far along each component, in standard deviations.

    Returns
    -------
    dict
        ``"mean"``, then ``"pc{k}+{n}sd"`` and ``"pc{k}-{n}sd"`` for k = 1, 2, ...:
        the :class:`~morphable.geometry.plausibility.Plausibility` of each face.
    """
    check = PlausibilityCheck(model.triangles)
    faces = {"mean": check.of(model.shape.vector().reshape(-1, 3))}
    for k in range(min(n_components, model.shape.n_components)):
        for sign, label in ((1.0, "+"), (-1.0, "-")):
            alpha = np.zeros(k + 1)
            alpha[k] = sign * n_sigma
            points = model.shape.vector(alpha).reshape(-1, 3)
            faces[f"pc{k + 1}{label}{n_sigma:g}sd"] = check.of(points)
    return faces

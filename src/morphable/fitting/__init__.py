"""Fitting a morphable model to a photograph (thesis 7.2.1): a five-stage
Levenberg–Marquardt analysis-by-synthesis fit (its schedule a table of stage specs),
synthetic photographs with ground truth, evaluation, and the data outputs of a fit.
Cameras, lighting and rendering are :mod:`morphable.imaging`'s; the fit's figures are
:mod:`morphable.viz.fit`'s."""

from morphable.fitting.fit import FitConfig, FitProgress, FitResult, FitState, fit_image
from morphable.imaging.camera import OrthographicCamera, PerspectiveCamera
from morphable.imaging.lighting import PhongLighting, SHLighting, estimate_sh, shade

__all__ = [
    "FitConfig",
    "FitProgress",
    "FitResult",
    "FitState",
    "OrthographicCamera",
    "PerspectiveCamera",
    "PhongLighting",
    "SHLighting",
    "estimate_sh",
    "fit_image",
    "shade",
]

"""Fitting a morphable model to a photograph (thesis 7.2.1): cameras, lighting, visibility,
a five-stage Levenberg–Marquardt analysis-by-synthesis fit, synthetic photographs with
ground truth, evaluation, and the outputs of a fit."""

from morphable.fitting.camera import OrthographicCamera, PerspectiveCamera
from morphable.fitting.fit import FitConfig, FitProgress, FitResult, FitState, fit_image
from morphable.fitting.lighting import PhongLighting, SHLighting, estimate_sh, shade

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

"""Scoring fits against synthetic photographs with known truth (``benchmarks/bench_fitting.py``).

For every photograph written by :func:`morphable.fitting.photos.synthesise_photos` the
model is fitted (with the true 2D landmarks, and optionally with dlib's) and the fitted
shape compared with the true one: mean per-vertex distance in mm over all model
vertices after a similarity alignment of the fitted mesh onto the true mesh (thesis 4.1
Procrustes), for the landmark-only state (after stage 2) and the final state.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphable.alignment.procrustes import procrustes
from morphable.fitting.fit import FitConfig, fit_image
from morphable.fitting.photos import read_truth
from morphable.io.images import read_image
from morphable.model.model import MorphableModel

__all__ = ["PhotoScore", "FitEvaluation", "evaluate_fits", "points_error", "shape_error"]


def shape_error(model: MorphableModel, fitted_alpha: np.ndarray, true_alpha: np.ndarray) -> float:
    """Mean vertex distance (mm) between two model shapes after similarity alignment."""
    fitted = model.shape.vector(fitted_alpha).reshape(-1, 3)
    true = model.shape.vector(true_alpha).reshape(-1, 3)
    return points_error(fitted, true)


def points_error(fitted: np.ndarray, true: np.ndarray) -> float:
    """Mean vertex distance (mm) between two ``(N, 3)`` faces after similarity alignment."""
    aligned = procrustes(fitted, true).transform.apply(fitted)
    return float(np.linalg.norm(aligned - true, axis=1).mean())


@dataclass(frozen=True)
class PhotoScore:
    """Scores of one photograph.

    Attributes
    ----------
    name : str
    landmark_source : str
        ``"truth"`` or ``"dlib"``.
    error_landmarks_mm : float
        3D shape error after the landmark-only stage 2 (NaN if it did not run).
    error_full_mm : float
        3D shape error after the last stage.
    error_mean_mm : float
        3D error of the model's mean face (the no-fit baseline).
    landmark_error_px : float
        Mean distance of the fitted landmarks from the **true** 2D landmarks, pixels.
    seconds : float
        Fit wall time.
    energies_decrease : bool
        Every stage's energies decreased monotonically.
    error_identity_mm : float
        For a model with an expression part: 3D error of the fitted face's identity part
        alone (the neutralised face) against the true neutral face; NaN otherwise.
    """

    name: str
    landmark_source: str
    error_landmarks_mm: float
    error_full_mm: float
    error_mean_mm: float
    landmark_error_px: float
    seconds: float
    energies_decrease: bool
    error_identity_mm: float = float("nan")


@dataclass(frozen=True)
class FitEvaluation:
    """All scores, and their summary (:meth:`summary`)."""

    scores: tuple[PhotoScore, ...]
    stages: tuple[int, ...]

    def summary(self, source: str = "truth") -> dict:
        """Means over the photographs fitted with landmarks from ``source``."""
        s = [x for x in self.scores if x.landmark_source == source]
        if not s:
            return {"source": source, "n": 0}
        lm = np.array([x.error_landmarks_mm for x in s])
        full = np.array([x.error_full_mm for x in s])
        return {
            "source": source,
            "n": len(s),
            "mean_face_mm": float(np.mean([x.error_mean_mm for x in s])),
            "landmark_only_mm": float(np.mean(lm)),
            "full_mm": float(np.mean(full)),
            "reduction": float(1.0 - np.mean(full) / np.mean(lm))
            if np.all(np.isfinite(lm))
            else float("nan"),
            "landmark_error_px": float(np.mean([x.landmark_error_px for x in s])),
            "identity_only_mm": float(np.mean([x.error_identity_mm for x in s])),
            "seconds_mean": float(np.mean([x.seconds for x in s])),
            "seconds_max": float(np.max([x.seconds for x in s])),
            "all_energies_decrease": bool(all(x.energies_decrease for x in s)),
        }

    def to_dict(self) -> dict:
        """JSON-ready scores and summaries."""
        return {
            "stages": list(self.stages),
            "summary": [
                self.summary(src) for src in sorted({x.landmark_source for x in self.scores})
            ],
            "photos": [x.__dict__ for x in self.scores],
        }


def evaluate_fits(
    photos_dir: Path,
    model: MorphableModel,
    *,
    stages: Sequence[int] = (1, 2, 3, 4, 5),
    config: FitConfig | None = None,
    camera: str | None = None,
    dlib: bool = False,
    limit: int | None = None,
    progress: Callable[[str, PhotoScore], None] | None = None,
) -> FitEvaluation:
    """Fit every synthetic photograph in ``photos_dir`` and score it against its truth.

    Parameters
    ----------
    photos_dir : path
        Output of :func:`~morphable.fitting.photos.synthesise_photos` for the same model.
    model : MorphableModel
    stages : sequence of int
        Stages to run (the landmark-only score needs stage 2).
    config : FitConfig, optional
        For pinhole photographs the focal length is taken from the truth unless set.
    camera : {"orthographic", "perspective"}, optional
        Default: each photograph's true camera kind.
    dlib : bool
        Also fit with dlib's landmarks (photos where dlib finds no face are skipped).
    limit : int, optional
        Only the first ``limit`` photographs.
    progress : callable, optional
        ``progress(name, score)`` after every fit.

    Returns
    -------
    FitEvaluation
    """
    from dataclasses import replace

    photos = sorted(p for p in Path(photos_dir).glob("*.png"))
    if not photos:
        raise ValueError(f"{photos_dir}: no synthetic photographs (*.png) found")
    if limit is not None:
        photos = photos[:limit]
    config = config or FitConfig()
    scores = []
    for png in photos:
        truth = read_truth(png)
        if truth.alpha.shape != (model.shape.n_components,):
            raise ValueError(
                f"{png}: truth has {len(truth.alpha)} shape coefficients, "
                f"the model {model.shape.n_components}"
            )
        image = read_image(png)
        kind = camera or ("perspective" if truth.camera.perspective else "orthographic")
        cfg = config
        if kind == "perspective" and truth.camera.perspective and config.focal is None:
            cfg = replace(config, focal=truth.camera.focal)
        sources = [("truth", truth.landmarks)]
        if dlib:
            from morphable.landmarks.detect import detect_landmarks

            found = detect_landmarks(image)
            if found.found:
                sources.append(("dlib", found.landmarks.points))
        if model.expression is None:
            mean_err = shape_error(model, np.zeros(0), truth.alpha)
        else:  # the true face carries its expression; the fit is of the joint model
            true_points = model.instance(truth.alpha, expression=truth.expression).points
            true_neutral = model.instance(truth.alpha).points
            mean_err = points_error(model.mean_mesh().points, true_points)
        for source, lm in sources:
            result = fit_image(model, image, landmarks=lm, stages=stages, camera=kind, config=cfg)
            lm_alpha = result.stage(2).state.alpha if 2 in stages else None
            fitted_lm = result.fitted_landmarks
            identity_err = float("nan")
            if model.expression is None:
                lm_err = (
                    float("nan") if lm_alpha is None else shape_error(model, lm_alpha, truth.alpha)
                )
                full_err = shape_error(model, result.alpha, truth.alpha)
            else:
                joint = result.model.shape
                lm_err = (
                    float("nan")
                    if lm_alpha is None
                    else points_error(joint.vector(lm_alpha).reshape(-1, 3), true_points)
                )
                full_err = points_error(result.mesh_model.points, true_points)
                identity_err = points_error(result.extra["neutral"], true_neutral)
            score = PhotoScore(
                name=png.stem,
                landmark_source=source,
                error_landmarks_mm=lm_err,
                error_full_mm=full_err,
                error_mean_mm=mean_err,
                landmark_error_px=float(np.linalg.norm(fitted_lm - truth.landmarks, axis=1).mean()),
                seconds=result.seconds,
                energies_decrease=all(bool(np.all(np.diff(e) < 0)) for e in result.energies),
                error_identity_mm=identity_err,
            )
            scores.append(score)
            if progress is not None:
                progress(png.stem, score)
    return FitEvaluation(tuple(scores), tuple(stages))

"""The build stage: landmark (where files are missing), correspond, build the models.

:func:`build_dataset` runs the three stages over a dataset folder: the landmark stage
(:func:`morphable.pipeline.landmark.landmark_dataset`) for scans without a landmark
file, the correspondence stage into ``out/correspond``
(:func:`~morphable.pipeline.correspond.correspond_dataset`), and the model building
(:func:`morphable.model.build.build_models`) into ``out``. Its own artefact is the
``failures.csv`` that covers all three (:mod:`morphable.model.build_files`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from morphable.correspond.config import CorrespondConfig
from morphable.correspond.inputs import landmark_path
from morphable.correspond.model_landmarks import DEFAULT_THRESHOLD_MM
from morphable.dataset import Dataset, find_scans
from morphable.errors import MorphableError
from morphable.model.build import BuildConfig, BuildResult, build_models, failure_rows
from morphable.model.build_files import write_failures
from morphable.pipeline.correspond import correspond_dataset
from morphable.pipeline.landmark import landmark_dataset
from morphable.pipeline.refine_landmarks import refine_dataset_landmarks, refined_config

__all__ = ["build_dataset"]


def build_dataset(
    dataset_dir: Path,
    out: Path,
    config: BuildConfig | None = None,
    *,
    correspond_config: CorrespondConfig | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    cache: Path | None = None,
    refine_landmarks: int = 0,
    landmark_threshold_mm: float = DEFAULT_THRESHOLD_MM,
) -> BuildResult:
    """Landmark (where files are missing), correspond into ``out/correspond``, build.

    Parameters
    ----------
    dataset_dir : Path
        A dataset root (:func:`~morphable.dataset.find_scans`).
    out : Path
        Output folder; the correspondence goes to ``out / "correspond"``.
    config : BuildConfig, optional
        The model building's options (:func:`~morphable.model.build.build_models`).
    correspond_config : CorrespondConfig, keyword-only, optional
        Correspondence options; its ``landmarks_dir`` / ``landmark_suffix`` say where
        landmark files are looked for. Scans without one are landmarked with
        :func:`~morphable.pipeline.landmark.landmark_dataset` (only when the suffix is
        ``.pts``, the landmark stage's output).
    progress : callable, keyword-only, optional
        ``progress(stage, done, total)`` of every stage.
    workers, scheduler : keyword-only
        Where the per-scan correspondence stages run (None/1: this process; N: a local
        Dask cluster; ``tcp://host:port``: a running Dask scheduler), as
        :func:`~morphable.pipeline.correspond.correspond_dataset`. The outputs do not depend
        on it.
    cache : Path, keyword-only, optional
        Content-addressed store of finished registrations (e.g. ``out / "cache"``): a
        re-run skips them (:func:`~morphable.pipeline.correspond.correspond_dataset`).
    refine_landmarks : int, keyword-only
        Rounds of model-based landmark refinement (issue 18; 0: none). Each round
        registers the scans into ``out/refine/correspond`` and checks every landmark
        from an image against a shape model of the other subjects fitted to its scan
        (:func:`~morphable.pipeline.refine_landmarks.refine_dataset_landmarks`), writing
        the refined landmarks and ``landmarks_refined.csv`` to ``out/refine/landmarks``;
        the last correspondence, into ``out/correspond``, reads them. Only for ``.pts``
        landmark files (3D files are taken as given).
    landmark_threshold_mm : float, keyword-only
        A landmark farther than this from the model's prediction is replaced, mm.

    Returns
    -------
    BuildResult
        With ``n_scans`` the scans found in ``dataset_dir`` and ``failures`` (also
        ``out/failures.csv``) every scan that did not go into the model, landmarking
        failures included.

    Raises
    ------
    MorphableError
        Fewer than two scans could be landmarked or registered (nothing to build), or
        ``refine_landmarks`` with 3D landmark files (nothing to refine).
    """
    config = BuildConfig() if config is None else config  # validated before the long run
    if not isinstance(config, BuildConfig):
        raise TypeError(f"config must be a BuildConfig, got {type(config).__name__}")
    correspond_config = correspond_config or CorrespondConfig()
    if refine_landmarks < 0:
        raise ValueError(f"refine_landmarks must be >= 0, got {refine_landmarks!r}")
    if refine_landmarks and not correspond_config.landmark_suffix.lower().endswith(".pts"):
        raise MorphableError(
            f"--refine-landmarks: landmark files {correspond_config.landmark_suffix!r} are 3D, "
            "taken as given; only landmarks from images (.pts) are refined"
        )
    dataset = find_scans(Path(dataset_dir))
    missing = [s for s in dataset if not landmark_path(s, correspond_config).is_file()]
    if missing and correspond_config.landmark_suffix == ".pts":

        def report(done: int, total: int, scan_id: str) -> None:
            if progress is not None:
                progress("landmark", done, total)

        landmarks_dir = correspond_config.landmarks_dir
        landmarked = landmark_dataset(
            Dataset(dataset.root, dataset.layout, tuple(missing)),
            out=None if landmarks_dir is None else Path(landmarks_dir),
            progress=report,
        )
        landmark_failed = {s.scan_id: s.error or "no landmarks found" for s in landmarked.failed}
    else:
        landmark_failed = {}
    run = {"progress": progress, "workers": workers, "scheduler": scheduler, "cache": cache}
    final_config = correspond_config
    for _ in range(refine_landmarks):
        first = Path(out) / "refine" / "correspond"
        correspond_dataset(dataset, first, final_config, **run)
        refined = refine_dataset_landmarks(
            dataset,
            first,
            Path(out) / "refine" / "landmarks",
            correspond_config,
            threshold_mm=landmark_threshold_mm,
            progress=progress,
        )
        final_config = refined_config(correspond_config, refined)
    correspond_dataset(dataset, Path(out) / "correspond", final_config, **run)
    result = build_models(Path(out) / "correspond", out, config, progress=progress)
    failures = failure_rows(result.skipped, result.dropped, landmark_failed)
    if failures != result.failures:
        write_failures(Path(out) / "failures.csv", failures)
    return replace(result, n_scans=len(dataset), failures=failures)

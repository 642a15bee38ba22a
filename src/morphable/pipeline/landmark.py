"""The landmark stage: landmark every scan of a dataset, write its files and the QA report.

Per scan (:func:`~morphable.landmarks.run.landmark_mesh`): detect, extend to the scheme,
map to the surface; then write ``<base>.pts``, ``<base>.mesh.csv`` and ``<base>.frame.json``
(their layout and owner: :mod:`morphable.landmarks.run`), and for the batch the QA report
``landmarks_qa.csv`` / ``landmarks_qa.json`` (owner: :mod:`morphable.landmarks.qa`), worst
first, at ``out`` (or the dataset root).

A run over part of a dataset (``build`` landmarking only the scans that lack files)
re-judges its scans together with those already in the report, whose landmark files are
read back: the report always covers every scan landmarked so far.

A hand-corrected ``.pts`` (a ``.pts.manual`` marker beside it) is never overwritten: it is
read and used as the texture landmarks, and only the derived files are rewritten from it.
A hand-marked file with a count no scheme has (not 68 or 112) is a failure of its scan (the
derived files are removed, so no stale ``.mesh.csv`` is used), never counted as landmarked.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphable.dataset import Dataset, Scan
from morphable.errors import FormatError, MorphableError
from morphable.geometry.landmarks import Landmarks
from morphable.io.landmarks import read_landmarks, write_landmarks
from morphable.landmarks.detect import DlibLandmarker, default_landmarker
from morphable.landmarks.orientation import UNITS, write_frame
from morphable.landmarks.qa import (
    QA_CSV,
    QA_JSON,
    VALID_COUNTS,
    QAEntry,
    ScanLandmarks,
    qa_report,
    read_qa_report,
    write_qa_report,
)
from morphable.landmarks.render import DEFAULT_SIZE
from morphable.landmarks.run import (
    SCHEMES,
    MeshLandmarking,
    is_manual,
    landmark_files,
    landmark_mesh,
    landmark_paths,
    printable,
    read_scan_landmarks,
    remove_derived,
    scan_result,
    write_mesh_landmarks,
)
from morphable.landmarks.schemes import SCHEME_112_GROUPS
from morphable.landmarks.texture_to_mesh import MAPPINGS

__all__ = ["LandmarkConfig", "LandmarkRunResult", "landmark_dataset"]

#: Errors a bad scan can raise that must not stop the batch (unreadable files, invalid
#: geometry, dlib refusing an image); programming errors still propagate.
_SCAN_ERRORS = (MorphableError, ValueError, OSError, RuntimeError)
#: Smallest fallback render (pixels of its longer side) a face can be detected in.
MIN_RENDER_SIZE = 64


@dataclass(frozen=True)
class LandmarkConfig:
    """Options of the landmark stage (:func:`landmark_dataset`), validated when made.

    Attributes
    ----------
    scheme : {68, 112}
        68 iBUG points, or 112 (iBUG + 44 eye and lip points).
    mapping : {"barycentric", "nearest"}
        Texture-to-mesh mapping (thesis 3.4,
        :func:`~morphable.landmarks.texture_to_mesh.texture_to_mesh`).
    render_size : int
        Longer side of the fallback render, pixels (at least :data:`MIN_RENDER_SIZE`).
    unit : {"mm", "cm", "m", "in"} or None
        Every scan's unit (``--unit``); None: estimated per scan.
    up : (3,) tuple of float or None
        Every scan's up direction, scan frame (``--up``); None: estimated per scan.

    Raises
    ------
    ValueError
        An option out of its range; the message names the option.

    Examples
    --------
    >>> LandmarkConfig(scheme=112).mapping
    'barycentric'
    >>> LandmarkConfig(unit="ft")
    Traceback (most recent call last):
    ...
    ValueError: unit must be one of mm, cm, m, in or None, got 'ft'
    """

    scheme: int = 68
    mapping: str = "barycentric"
    render_size: int = DEFAULT_SIZE
    unit: str | None = None
    up: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {SCHEMES}, got {self.scheme!r}")
        if self.mapping not in MAPPINGS:
            raise ValueError(f"mapping must be one of {MAPPINGS}, got {self.mapping!r}")
        if (
            isinstance(self.render_size, bool)
            or not isinstance(self.render_size, int)
            or self.render_size < MIN_RENDER_SIZE
        ):
            raise ValueError(
                f"render_size must be a whole number >= {MIN_RENDER_SIZE}, got {self.render_size!r}"
            )
        if self.unit is not None and self.unit not in UNITS:
            raise ValueError(f"unit must be one of {', '.join(UNITS)} or None, got {self.unit!r}")
        if self.up is not None:
            up = np.asarray(self.up, dtype=np.float64)
            if up.shape != (3,) or not np.isfinite(up).all() or not up.any():
                raise ValueError(f"up must be 3 finite numbers, not all 0, got {self.up!r}")


def _landmark_scan(
    dataset: Dataset, scan: Scan, out, config: LandmarkConfig, landmarker
) -> ScanLandmarks:
    paths = landmark_paths(dataset, scan, out)
    manual = is_manual(paths["pts"])
    try:
        mesh = scan.load()
        given = None
        if manual:
            if not paths["pts"].is_file():
                raise FormatError(paths["pts"], "marked as corrected by hand but missing")
            given = read_landmarks(paths["pts"])
            if given.n_points not in VALID_COUNTS:
                remove_derived(paths)
                raise FormatError(
                    paths["pts"],
                    f"hand-marked file has {given.n_points} points, a scheme has"
                    f" {' or '.join(map(str, VALID_COUNTS))}; fix it (`morphable serve`)",
                )
            if given.n_points == 112:
                given = Landmarks(given.points, "image", SCHEME_112_GROUPS)
        result = landmark_mesh(
            mesh,
            scheme=config.scheme,
            mapping=config.mapping,
            landmarker=landmarker,
            render_size=config.render_size,
            texture_landmarks=given,
            unit=config.unit,
            up=None if config.up is None else np.asarray(config.up),
        )
    except _SCAN_ERRORS as error:
        return ScanLandmarks(
            scan.id, error=printable(f"{type(error).__name__}: {error}"), manual=manual
        )
    if result.error:
        return ScanLandmarks(scan.id, error=printable(result.error), manual=manual)
    frame = result.frame
    files = []
    if result.texture_landmarks is not None and not manual:
        write_landmarks(paths["pts"], result.texture_landmarks)
        files.append(paths["pts"])
    write_mesh_landmarks(paths["mesh"], result)
    files.append(paths["mesh"])
    write_frame(
        paths["frame"],
        frame,
        source=result.source,
        score=None if not np.isfinite(result.score) else float(result.score),
        scheme=result.mesh_landmarks.n_points,
        coordinates="mm, scan frame",
        view=result.view,
        **_check_records(result),
    )
    files.append(paths["frame"])
    return scan_result(scan.id, mesh, result, manual=manual, files=tuple(files))


def _check_records(result: MeshLandmarking) -> dict:
    """The checks' records for ``frame.json``, in this order: ``view_note``,
    ``mouth_offset_mm``, ``mouth_note``, ``chin_depth_mm``, ``chin_note``,
    ``outline_note``; a measure only when measured (mm, 2 decimals), a note only when
    there is one."""
    records = {
        "view_note": result.note,
        "mouth_offset_mm": result.mouth_offset_mm,
        "mouth_note": result.mouth_note,
        "chin_depth_mm": result.chin_depth_mm,
        "chin_note": result.chin_note,
        "outline_note": result.outline_note,
    }
    out = {}
    for key, value in records.items():
        if isinstance(value, str):
            if value:
                out[key] = value
        elif np.isfinite(value):
            out[key] = round(float(value), 2)
    return out


def _previous_results(root: Path, done: set[str]) -> list[ScanLandmarks]:
    """The scans of an existing QA report at ``root`` that this run did not redo."""
    report = root / QA_JSON
    if not report.is_file():
        return []
    try:
        entries = read_qa_report(report)
    except MorphableError:
        return []
    previous = []
    for entry in entries:
        sid = entry.scan_id
        if sid in done:
            continue
        found = read_scan_landmarks(sid, landmark_files(root, sid))
        if found is None:  # no files: it failed before; keep why
            reasons = entry.reasons
            found = ScanLandmarks(sid, error=reasons[0] if reasons else "no landmarks")
        previous.append(found)
    return previous


@dataclass(frozen=True, eq=False)
class LandmarkRunResult:
    """The outcome of :func:`landmark_dataset`.

    Attributes
    ----------
    scans : tuple of ScanLandmarks
        One per scan of this run, in dataset order.
    qa : tuple of QAEntry
        The QA report, worst first (this run's scans and, merged, the earlier report's).
    report_paths : tuple of Path
        The QA report files written (empty when nothing was written).
    """

    scans: tuple[ScanLandmarks, ...]
    qa: tuple[QAEntry, ...]
    report_paths: tuple[Path, ...]

    @property
    def n_landmarked(self) -> int:
        """Scans of this run with landmarks."""
        return sum(s.ok for s in self.scans)

    @property
    def n_mesh_only(self) -> int:
        """Scans of this run landmarked without a texture image (a ``.mesh.csv`` only)."""
        return sum(s.ok and s.texture_landmarks is None for s in self.scans)

    @property
    def failed(self) -> tuple[ScanLandmarks, ...]:
        """Scans without landmarks (no face, unreadable ...)."""
        return tuple(s for s in self.scans if not s.ok)

    @property
    def flagged(self) -> tuple[QAEntry, ...]:
        """QA entries of landmarked scans with a reason, worst first (failures are in
        :attr:`failed`)."""
        ok = {s.scan_id for s in self.scans if s.ok}
        return tuple(e for e in self.qa if e.flagged and e.scan_id in ok)


def landmark_dataset(
    dataset: Dataset,
    config: LandmarkConfig | None = None,
    *,
    out: Path | None = None,
    progress: Callable[[int, int, str], None] | None = None,
    landmarker: DlibLandmarker | None = None,
    write_report: bool = True,
) -> LandmarkRunResult:
    """Landmark every scan of a dataset and write the landmark files and QA report.

    Parameters
    ----------
    dataset : morphable.dataset.Dataset
    config : LandmarkConfig, optional
        Scheme, mapping, render size, unit and up direction (default ``LandmarkConfig()``).
    out : Path, keyword-only, optional
        Output root; files go to ``out / <scan id>.*``. Default: beside each scan.
    progress : callable, keyword-only, optional
        Called as ``progress(done, total, scan_id)`` after each scan.
    landmarker : DlibLandmarker, keyword-only, optional
    write_report : bool, keyword-only
        Write ``landmarks_qa.csv`` and ``landmarks_qa.json`` (default True), merged
        with the scans of an existing report that this run did not landmark.

    Returns
    -------
    LandmarkRunResult
        A scan that cannot be read or has no detectable face is recorded (its
        ``error``) and the batch goes on.
    """
    config = LandmarkConfig() if config is None else config
    if not isinstance(config, LandmarkConfig):
        raise TypeError(f"config must be a LandmarkConfig, got {type(config).__name__}")
    landmarker = landmarker or default_landmarker()
    results = []
    total = len(dataset)
    for done, scan in enumerate(dataset, start=1):
        results.append(_landmark_scan(dataset, scan, out, config, landmarker))
        if progress is not None:
            progress(done, total, scan.id)
    root = Path(out) if out is not None else Path(dataset.root)
    previous = _previous_results(root, {r.scan_id for r in results}) if write_report else []
    entries = qa_report(results + previous)
    reports = ()
    if write_report:
        reports = (
            write_qa_report(root / QA_CSV, entries),
            write_qa_report(root / QA_JSON, entries),
        )
    return LandmarkRunResult(tuple(results), tuple(entries), reports)

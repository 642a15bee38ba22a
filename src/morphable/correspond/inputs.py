"""A scan's 3D landmarks as correspondence takes them (:func:`scan_landmarks`).

The landmark stage's ``<base>.mesh.csv`` (read through :mod:`morphable.io.landmarks`,
its owner) when present and current, else the landmark file itself: 3D files as given,
2D texture landmarks mapped onto the surface.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphable.correspond.config import CorrespondConfig
from morphable.dataset import Scan
from morphable.errors import MorphableError
from morphable.geometry import TexturedMesh
from morphable.landmarks.texture_to_mesh import STATUS_OFF_SURFACE, STATUS_SNAPPED

__all__ = [
    "CONTOUR_SEMILANDMARKS",
    "LIFT_MAX_MM",
    "STATUS_GIVEN",
    "STATUS_LIFTED",
    "ScanLandmarks",
    "contour_semilandmarks",
    "enclosed_by_texture",
    "landmark_path",
    "landmark_smoothing",
    "liftable",
    "mesh_landmark_path",
    "scan_landmarks",
    "scan_unit_scale",
]

#: iBUG-68 cheek-contour points (jaw 0-4 and 12-16): in a photograph a person or a
#: detector puts them on the face's outline along horizontal lines ("landmark marching",
#: Zhu et al., CVPR 2016), not on fixed points of the jaw. The lower jaw and chin (5-11)
#: face the camera for the usual head turns and are measured as they are.
CONTOUR_SEMILANDMARKS = (0, 1, 2, 3, 4, 12, 13, 14, 15, 16)
#: The status of a landmark read from a 3D file (measured on the surface as given).
STATUS_GIVEN = "given"
#: The status of a 2D landmark off the textured surface that correspondence placed on its
#: texture camera's ray (:func:`morphable.pipeline.correspond` ``_lift_along_rays``).
STATUS_LIFTED = "lifted"
#: A 2D landmark is lifted onto its ray only when the ray passes within this many mm of
#: where the aligned batch's mean puts it: a click or detection farther off is not one
#: the surface merely failed to catch (the landmark QA's gross-error limit).
LIFT_MAX_MM = 15.0

#: The landmark stage's mesh landmarks beside its ``<base>.pts``: ``<base>.mesh.csv``
_MESH_CSV = ".mesh.csv"
_FRAME_JSON = ".frame.json"
#: A ``.pts`` with ``<name>.manual`` beside it was corrected by hand (morphable.landmarks.run)
_MANUAL_SUFFIX = ".manual"


def landmark_path(scan: Scan, config: CorrespondConfig) -> Path:
    """Where the landmark file of ``scan`` is expected."""
    if config.landmarks_dir is None:
        return scan.path.with_name(scan.path.stem + config.landmark_suffix)
    return Path(config.landmarks_dir) / (scan.id + config.landmark_suffix)


def scan_unit_scale(path: Path) -> float:
    """Millimetres per unit of the scan whose landmark file is ``path``: the landmark
    stage's ``scale_to_mm`` in ``<base>.frame.json`` beside a ``<base>.pts``
    (:mod:`morphable.landmarks.orientation`; its ``.mesh.csv`` points are already in mm),
    else 1 (the scan is taken to be in mm).

    Raises
    ------
    MorphableError
        The frame file exists but cannot be read (it names the file).
    """
    from morphable.landmarks.orientation import read_frame

    if not path.name.lower().endswith(".pts"):
        return 1.0
    frame = path.with_name(path.name[: -len(".pts")] + _FRAME_JSON)
    return read_frame(frame).scale if frame.is_file() else 1.0


def mesh_landmark_path(path: Path) -> Path | None:
    """The landmark stage's ``<base>.mesh.csv`` beside a ``<base>.pts``; None otherwise."""
    if not path.name.lower().endswith(".pts"):
        return None
    return path.with_name(path.name[: -len(".pts")] + _MESH_CSV)


@dataclass(frozen=True, eq=False)
class ScanLandmarks:
    """A scan's landmarks as correspondence takes them (:func:`scan_landmarks`).

    Attributes
    ----------
    points : (l, 3) float64
        mm, scan frame; a missing point holds the nearest surface point.
    valid : (l,) bool
        False for missing points: those the later stages ignore.
    status : tuple of str
        Per point: ``ok``, ``ambiguous`` or ``snapped`` (from the texture mapping or the
        ``.mesh.csv``), ``given`` (a 3D file), or ``off_surface`` (missing).
    source : tuple of str
        Per point: ``texture``, ``render`` or ``manual`` (the ``.mesh.csv``'s source
        column; ``manual`` also for a ``.pts`` marked as corrected by hand), else
        ``file`` (a landmark file read as given, or a 2D file mapped here).
    path : Path
        The file read.
    pixels : (l, 2) float64 or None
        Each 2D landmark's texture pixel (x right, y down, pixel centres at integers):
        the ``.pts`` clicks or detections, NaN rows for points that came from a render;
        None for 3D landmark files.
    """

    points: np.ndarray
    valid: np.ndarray
    status: tuple[str, ...]
    source: tuple[str, ...]
    path: Path
    pixels: np.ndarray | None = None

    def summary(self) -> dict:
        """JSON-ready: the file, points per source, snapped and off-surface points."""
        sources = {name: self.source.count(name) for name in sorted(set(self.source))}
        return {
            "file": str(self.path),
            "sources": sources,
            "snapped": [i for i, s in enumerate(self.status) if s == STATUS_SNAPPED],
            "off_surface": [i for i, s in enumerate(self.status) if s == STATUS_OFF_SURFACE],
        }


def scan_landmarks(scan: Scan, mesh: TexturedMesh, config: CorrespondConfig) -> ScanLandmarks:
    """The scan's 3D landmarks, from the first of these that exists:

    1. The landmark stage's ``<base>.mesh.csv`` beside a ``<base>.pts`` landmark file
       (``morphable landmark``: its ``--mapping``, its render fallback and hand
       corrections made in ``morphable serve``), unless the ``.pts`` is newer (edited
       since): each point as the file's status says (``off_surface`` is missing).
    2. The landmark file itself: 3D files (CSV ``x,y,z``, BU-3DFE ``.bnd``, 3D
       ``.ljson``) are taken as given; 2D texture landmarks (``.pts``, 2D ``.ljson``
       or CSV) are mapped onto the surface
       (:func:`~morphable.landmarks.texture_to_mesh.texture_to_mesh`, ``barycentric``):
       a point off the textured surface by at most ``config.snap_tolerance_px``
       texture pixels and ``config.snap_tolerance_mm`` is snapped onto it, one farther
       off is missing.

    Whether enough remain is :func:`~morphable.correspond.checks.check_landmarks`'s question.

    Returns
    -------
    ScanLandmarks

    Raises
    ------
    MorphableError
        The landmark file is missing or malformed, has the wrong number of points, or
        is 2D and the scan has no texture coordinates.
    """
    from morphable.io.landmarks import read_landmarks, read_mesh_csv
    from morphable.landmarks.texture_to_mesh import texture_to_mesh

    path = landmark_path(scan, config)
    mesh_csv = mesh_landmark_path(path)
    if mesh_csv is not None and mesh_csv.is_file() and not _newer(path, mesh_csv):
        stage = read_mesh_csv(mesh_csv)
        points = stage.landmarks.points
        valid = np.array([s != STATUS_OFF_SURFACE for s in stage.status], dtype=bool)
        pixels = _texture_pixels(path, stage.source)
        return ScanLandmarks(points, valid, stage.status, stage.source, mesh_csv, pixels)
    if not path.is_file():
        raise MorphableError(f"{path}: landmark file not found (run `morphable landmark`)")
    landmarks = read_landmarks(path)
    n = len(landmarks)
    if landmarks.space == "mesh":
        return ScanLandmarks(
            landmarks.points, np.ones(n, dtype=bool), (STATUS_GIVEN,) * n, ("file",) * n, path
        )
    if n not in (68, 112):
        raise MorphableError(f"{path}: expected 68 or 112 landmarks, found {n}")
    if mesh.uv is None:
        raise MorphableError(f"{scan.path}: scan has no texture coordinates to place landmarks")
    mapping = texture_to_mesh(
        mesh,
        landmarks,
        method="barycentric",
        snap_tolerance_px=config.snap_tolerance_px,
        snap_tolerance_mm=config.snap_tolerance_mm,
    )
    source = "manual" if path.with_name(path.name + _MANUAL_SUFFIX).exists() else "file"
    return ScanLandmarks(
        mapping.landmarks.points,
        ~mapping.off_surface,
        mapping.status,
        (source,) * n,
        path,
        np.array(landmarks.points, dtype=np.float64),
    )


def _texture_pixels(path: Path, sources: tuple[str, ...]) -> np.ndarray | None:
    """The texture pixels behind a ``.mesh.csv``: its ``.pts`` (``path``), for the points
    detected or corrected on the texture (NaN for the others); None when there is no
    readable ``.pts`` with one row per point."""
    from morphable.errors import FormatError
    from morphable.io.landmarks import read_landmarks

    if not path.is_file():
        return None
    try:
        found = read_landmarks(path)
    except FormatError:
        return None
    if found.space != "image" or len(found) != len(sources):
        return None
    pixels = np.array(found.points, dtype=np.float64)
    pixels[[s not in ("texture", "manual") for s in sources]] = np.nan
    return pixels


def contour_semilandmarks(status: tuple[str, ...], config: CorrespondConfig) -> np.ndarray:
    """Which landmarks slide (:attr:`CorrespondConfig.contour`): the cheek contour
    (:data:`CONTOUR_SEMILANDMARKS`) of landmarks that come from a 2D image.

    Parameters
    ----------
    status : tuple of str
        :attr:`ScanLandmarks.status`, one per landmark (68 or 112, iBUG order first).
    config : CorrespondConfig

    Returns
    -------
    (l,) bool
    """
    sliding = np.zeros(len(status), dtype=bool)
    if config.contour in ("march", "slide") and len(status) >= 68:
        index = np.array(CONTOUR_SEMILANDMARKS)
        sliding[index] = [status[i] != STATUS_GIVEN for i in index]
    return sliding


def liftable(status: tuple[str, ...], valid: np.ndarray, pixels: np.ndarray | None) -> np.ndarray:
    """``(l,) bool``: the 2D landmarks :attr:`CorrespondConfig.lift_along_rays` may place
    on their texture rays: off the surface, missing, with a texture pixel, and not on the
    cheek contour (:data:`CONTOUR_SEMILANDMARKS`, which :attr:`CorrespondConfig.contour`
    places, and whose outline pixel is not the point on the face it names).

    Examples
    --------
    >>> status = ("ok", "off_surface", "off_surface")
    >>> liftable(status, np.array([True, False, False]),
    ...          np.array([[1.0, 2.0], [3.0, 4.0], [np.nan, np.nan]])).tolist()
    [False, True, False]
    """
    if pixels is None:
        return np.zeros(len(status), dtype=bool)
    lift = np.array([s == STATUS_OFF_SURFACE for s in status], dtype=bool)
    lift &= ~np.asarray(valid, dtype=bool) & np.isfinite(pixels).all(axis=1)
    if len(status) >= 68:
        lift[list(CONTOUR_SEMILANDMARKS)] = False
    return lift


def enclosed_by_texture(mesh: TexturedMesh, pixels: np.ndarray) -> np.ndarray:
    """``(l,) bool``: texture pixels that lie on the mesh's textured footprint or in a hole
    it encloses (an eye left open, the lip gap), not outside the textured face.

    The footprint is the texture image's pixels covered by a triangle's texture
    coordinates, its holes filled (``scipy.ndimage.binary_fill_holes``). A 2D
    landmark off the surface but inside it can be lifted along its texture ray; one
    outside it (a click on the background, a garbled file) is not counted as liftable by
    the refusal check (:func:`~morphable.correspond.checks.check_landmarks`).

    Parameters
    ----------
    mesh : TexturedMesh
        With texture coordinates and a texture image.
    pixels : (l, 2) float
        Texture pixels, x right and y down from the top-left pixel's centre; NaN rows
        are outside.
    """
    import scipy.ndimage

    from morphable.landmarks.texture_to_mesh import texture_corner_pixels
    from morphable.raster import rasterise

    pixels = np.asarray(pixels, dtype=np.float64)
    inside = np.zeros(len(pixels), dtype=bool)
    if mesh.uv is None or mesh.texture is None:
        return inside
    height, width = mesh.texture.shape[:2]
    corners = texture_corner_pixels(mesh).reshape(-1, 2)
    screen = np.column_stack([corners, np.zeros(len(corners))])
    triangles = np.arange(len(corners)).reshape(-1, 3)
    footprint = rasterise(screen, triangles, width, height).triangle >= 0
    footprint = scipy.ndimage.binary_fill_holes(footprint)
    finite = np.isfinite(pixels).all(axis=1)
    x = np.round(np.where(finite, pixels[:, 0], -1)).astype(np.int64)
    y = np.round(np.where(finite, pixels[:, 1], -1)).astype(np.int64)
    ok = finite & (x >= 0) & (x < width) & (y >= 0) & (y < height)
    inside[ok] = footprint[y[ok], x[ok]]
    return inside


def landmark_smoothing(status: tuple[str, ...], config: CorrespondConfig) -> float | np.ndarray:
    """The warp's smoothing for these landmarks: 0 when every landmark comes from a 3D
    file or the warp cannot smooth; else :attr:`CorrespondConfig.landmark_smoothing`,
    and :attr:`CorrespondConfig.contour_smoothing` for the cheek contour
    (:data:`CONTOUR_SEMILANDMARKS`) where it differs: then an (l,) array, one per point.
    """
    from morphable.correspond.warps import WARPS

    from_images = any(s != STATUS_GIVEN for s in status)
    if not (from_images and WARPS[config.warp].smooths):
        return 0.0
    if config.contour_smoothing == config.landmark_smoothing or len(status) < 68:
        return config.landmark_smoothing
    smoothing = np.full(len(status), config.landmark_smoothing)
    smoothing[list(CONTOUR_SEMILANDMARKS)] = config.contour_smoothing
    return smoothing


def _newer(path: Path, than: Path) -> bool:
    """True when ``path`` exists and was modified after ``than``."""
    try:
        return path.stat().st_mtime_ns > than.stat().st_mtime_ns
    except OSError:
        return False

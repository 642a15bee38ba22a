"""Landmark one scan (thesis 3.2-3.4): detect, extend, map; and the landmark files.

:func:`landmark_mesh` landmarks one mesh; this module also owns the landmark stage's
per-scan files (where they are, how they are written and read back). The stage over a
dataset, with its QA report, is :func:`morphable.pipeline.landmark.landmark_dataset`.

For each scan:

1. Detect 68 iBUG points in the texture image, unless its texture coordinates are
   clearly not a frontal projection (:func:`~morphable.landmarks.render.texture_projection_r2`
   below :data:`MIN_PROJECTION_R2`: an atlas); if no face is found there, or more than
   :data:`MAX_OFF_SURFACE` of the points fall off the textured surface, render the mesh
   frontally and detect in the render (:mod:`morphable.landmarks.render`). A texture
   detection whose nose-tip landmark lies more than
   :data:`~morphable.landmarks.qa.NOSE_TIP_MM` from the scan's geometric nose tip (a
   face found but placed wrong, which the QA would flag) is checked against renders
   turned by :data:`RETRY_YAWS_DEG` about the scan's up: the render detection whose nose
   tip lies closest to the scan's replaces it when that one is within the limit and at
   most :data:`RETRY_GAIN` of the texture's offset (and has no more than
   :data:`MAX_OFF_SURFACE` of its points off the surface), and the choice is recorded
   (``view``, ``note``).
2. For the 112-point scheme, place the 44 extra eye and lip points on the contours
   through the detected points (:func:`~morphable.landmarks.schemes.propose_112`), in
   the image they were detected in.
3. Map to the surface: texture landmarks go through ``mapping`` (thesis 3.4); render
   landmarks are carried back through the render's buffers (with ``"nearest"`` the
   resulting texture pixels then go through the thesis's nearest-vertex rule, so both
   sources give vertex landmarks).
4. Check the mouth against the scan's lip line (:mod:`morphable.landmarks.profile`): a
   detected mouth (outer and inner lips) whose lip line lies more than
   :data:`MOUTH_MOVE_MM` above or below the scan's is moved along the scan's up by that
   offset and put back on the surface (its texture points follow through the UVs;
   points that were off the surface, over an open mouth's gap, stay missing);
   the offset found and the move are recorded (``mouth_offset_mm``, ``mouth_note``).
   Then the chin: a chin landmark (iBUG 8) more than
   :data:`~morphable.landmarks.qa.CHIN_NECK_MM` behind the front of the scan's chin is
   on the neck (a texture's chin outline mapped onto the neck behind it) and is moved
   to the scan's menton, where its midline profile turns
   back to the neck (:func:`~morphable.landmarks.profile.menton`; ``chin_depth_mm``,
   ``chin_note``). The profile is read from the nose down, so both are done only when
   the nose-tip landmark passes its test (within
   :data:`~morphable.landmarks.qa.NOSE_TIP_MM` of the scan's nose tip). Last, for
   points detected in the texture, the jaw contour: a point that the texture maps onto a
   surface behind the face's outline (the neck, an ear; the surface jumps forward on the
   way to the nose in the image) is moved onto the outline
   (:func:`~morphable.landmarks.outline.behind_outline`; ``outline_note``). Landmarks
   given by hand are never moved.
5. The stage (:mod:`morphable.pipeline.landmark`) writes the files below and, for the
   batch, the QA report (:mod:`morphable.landmarks.qa`).

Files (``base`` is ``out / <scan id>`` or, without ``out``, the scan's own folder and
stem — so ``F001/Happy/000.wrl`` gives ``F001/Happy/000.pts``)

``<base>.pts``
    The texture landmarks: iBUG ``.pts`` format, 1-based pixel coordinates on disk
    (:mod:`morphable.io.landmarks`). Not written for scans without a texture image.
``<base>.mesh.csv``
    The mesh landmarks, one row per point: ``index, name, x, y, z`` (mm, scan frame),
    ``triangle, w0, w1, w2`` (the surface point as barycentric weights of a triangle of
    the scan, so it can be re-evaluated on the mesh or a deformation of it),
    ``status`` (``ok``, ``ambiguous``, ``off_surface``), ``source`` (``texture``,
    ``render``, ``manual``), ``surface_px`` (how far the detection was from the surface
    it was mapped onto, pixels), ``group`` (``;``-separated group names) and, for the
    ``"nearest"`` mapping, ``vertex``. It is a landmark CSV of
    :mod:`morphable.io.landmarks` (``read_landmarks`` reads it); see also
    :func:`read_mesh_landmarks`.
``<base>.frame.json``
    The scan's unit and orientation (:mod:`morphable.landmarks.orientation`): ``unit``,
    ``scale_to_mm``, ``up``, ``forward`` (scan frame), how each was found, plus the
    landmarks' ``source``, ``score``, ``scheme``, ``view`` (the image they were detected
    in, :attr:`MeshLandmarking.view`; with ``view_note`` when turned renders were tried
    for a texture detection off the scan's nose), ``mouth_offset_mm`` (how far the
    detected lip line lay above the scan's, when measured) with ``mouth_note`` when the
    mouth was moved onto it, ``chin_depth_mm`` and ``chin_note`` likewise for the chin,
    ``outline_note`` when jaw points were moved off a surface behind the outline,
    and ``coordinates`` (always
    ``"mm, scan frame"``: the ``.mesh.csv`` points are the scan's coordinates times
    ``scale_to_mm``; divide by it to get back to the file's unit).
``landmarks_qa.csv``, ``landmarks_qa.json``
    The QA report, worst first, at ``out`` (or the dataset root): written and read by
    :mod:`morphable.landmarks.qa` (:func:`~morphable.landmarks.qa.write_qa_report`,
    :func:`~morphable.landmarks.qa.read_qa_report`).

Scans without a texture image
    Get landmarks from a render (shaded, or coloured by skin-like vertex colours) and
    only a ``.mesh.csv`` (there is no texture for a ``.pts``): the 3D landmark file is
    what the correspondence stage reads for them.

Hand corrections
    A landmark file is *corrected by hand* when a sidecar ``<base>.pts.manual`` exists
    (any content, empty is fine; the landmark browser creates it when it saves). Such a
    ``.pts`` is never overwritten: it is read and used as the texture landmarks (source
    ``"manual"``), and only the derived ``.mesh.csv`` is rewritten from it. A
    hand-marked file with a count no scheme has (not 68 or 112) is a failure of its
    scan (the derived files are removed, so no stale ``.mesh.csv`` is used), never
    counted as landmarked.
"""

from __future__ import annotations

import csv
import io
import unicodedata
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from morphable.dataset import Dataset, Scan
from morphable.errors import FormatError, MorphableError
from morphable.geometry.closest import closest_points_on_mesh
from morphable.geometry.landmarks import Landmarks
from morphable.geometry.mesh import TexturedMesh
from morphable.io.atomic import atomic_write
from morphable.landmarks.detect import DlibLandmarker, default_landmarker
from morphable.landmarks.orientation import (
    ScanFrame,
    estimate_frame,
    frame_from_extent,
    frame_from_landmarks,
)
from morphable.landmarks.outline import JUMP_MM as OUTLINE_JUMP_MM
from morphable.landmarks.outline import behind_outline
from morphable.landmarks.profile import MidlineReading, read_midline
from morphable.landmarks.qa import (
    CHIN_NECK_MM,
    NOSE_TIP_MM,
    VALID_COUNTS,
    ScanLandmarks,
    nose_tip_offset,
)
from morphable.landmarks.render import (
    DEFAULT_SIZE,
    map_to_surface,
    render_frontal,
    texture_pixels_at,
    texture_projection_r2,
)
from morphable.landmarks.schemes import landmark_names, propose_112
from morphable.landmarks.texture_to_mesh import (
    MAPPINGS,
    STATUS_OFF_SURFACE,
    STATUS_OK,
    texture_to_mesh,
)

__all__ = [
    "FRAME_SUFFIX",
    "MANUAL_SUFFIX",
    "MAX_OFF_SURFACE",
    "MIN_PROJECTION_R2",
    "MOUTH_MOVE_MM",
    "RETRY_GAIN",
    "RETRY_YAWS_DEG",
    "SCHEMES",
    "MeshLandmarking",
    "is_manual",
    "landmark_files",
    "landmark_mesh",
    "landmark_paths",
    "printable",
    "read_mesh_landmarks",
    "read_scan_landmarks",
    "remove_derived",
    "scan_result",
    "write_mesh_landmarks",
]

#: Suffix appended to a ``.pts`` path to mark it as corrected by hand.
MANUAL_SUFFIX = ".manual"
#: Below this R^2 of an affine fit from the frontal view to the UVs, the texture is
#: taken for an atlas and detection goes straight to the render. A projective photo
#: texture scores > 0.95; a two-camera stitched texture ~0.8-0.95; an atlas < 0.5.
MIN_PROJECTION_R2 = 0.5
#: Largest fraction of texture detections allowed off the textured surface before the
#: texture detection is distrusted and the render tried instead.
MAX_OFF_SURFACE = 0.25
#: Suffix of the unit-and-orientation file beside the landmark files.
FRAME_SUFFIX = ".frame.json"
#: Longest error message kept per scan (characters).
_MAX_MESSAGE = 240
#: The landmark schemes: 68 iBUG points, or 112 (iBUG + 44 eye and lip points).
SCHEMES = (68, 112)
#: Turns (degrees about the scan's up) of the renders tried when a texture detection's
#: nose tip is off the scan's (:func:`landmark_mesh`).
RETRY_YAWS_DEG = (-20.0, 0.0, 20.0)
#: A turned render's detection replaces the texture's only when its nose tip is at most
#: this fraction of the texture's distance from the scan's: a clear gain, not a borderline
#: one (true annotations themselves lie up to 9 mm off by this test on some scans; a
#: texture detection at 8.9 mm replaced by a render at 4.9 mm was worse everywhere else).
RETRY_GAIN = 0.5
#: A detected mouth whose lip line lies farther than this above or below the scan's
#: (:func:`~morphable.landmarks.profile.mouth_offset`) is moved onto it, mm. The scan's
#: lip line was found within 2.1 mm of the true one on 149 of 150 synthetic scans of three
#: populations (``benchmarks/bench_midline_profile.py``); a detector's mouth was up to
#: 27 mm off.
MOUTH_MOVE_MM = 4.0
_CHIN = 8  # iBUG's chin (menton) point


def printable(text: str, *, limit: int = _MAX_MESSAGE) -> str:
    """``text`` safe for a terminal and a report: control and non-ASCII characters (a
    binary file's bytes quoted in a parser's message) become ``?``, runs of them one
    ``?``; at most ``limit`` characters.

    Examples
    --------
    >>> printable("bad line '\\x00\\x97\\ufffd\\ufffdab' here")
    "bad line '?ab' here"
    """
    out = []
    for ch in str(text):
        ok = ch.isascii() and (ch.isprintable() or ch == " ") and (
            unicodedata.category(ch)[0] != "C"
        )
        if ok:
            out.append(ch)
        elif not out or out[-1] != "?":
            out.append("?")
    cleaned = "".join(out)
    # Escapes as repr() writes them (\x97) are binary bytes too.
    import re

    cleaned = re.sub(r"(?:\\x[0-9a-fA-F]{2}|\\u[0-9a-fA-F]{4}|\?)+", "?", cleaned)
    return cleaned if len(cleaned) <= limit else cleaned[: limit - 3] + "..."


@dataclass(frozen=True, eq=False)
class MeshLandmarking:
    """Landmarks of one mesh, before anything is written.

    Attributes
    ----------
    texture_landmarks : Landmarks or None
        Texture-image pixels (None for meshes without texture).
    mesh_landmarks : Landmarks or None
        mm, mesh frame; None when no face was found.
    triangle : (l,) int64, barycentric : (l, 3) float64, vertex : (l,) int64
        Surface anchors of the mesh landmarks (vertex -1 unless ``"nearest"``).
    status : tuple of str
    source : str
        ``"texture"``, ``"render"``, ``"manual"`` or ``""`` (failed).
    score : float
    error : str
        Empty, or why no landmarks were found.
    distance_px : (l,) float64
        Per point, distance from where it was detected to the surface it was mapped
        onto (texture or render pixels; 0 on the surface).
    frame : ScanFrame or None
        The scan's unit and orientation; the mesh landmarks are in mm
        (``frame.scale`` x the scan's coordinates). None only on failure.
    view : str
        The image the points were detected in: ``"texture"``, ``"render"`` (the upright
        frontal render), ``"render +20 deg"`` (a render turned about the scan's up), or
        ``""`` (given or failed).
    note : str
        When the texture's detection failed the nose-tip test: the views tried, their
        nose-tip offsets and the one kept (empty otherwise).
    mouth_offset_mm : float
        How far the detected lip line lay above the scan's (negative: below), mm, before
        any move (:func:`~morphable.landmarks.profile.mouth_offset`; NaN when not
        measured).
    mouth_note : str
        When the mouth was moved onto the scan's lip line: by how much (empty otherwise).
    chin_depth_mm : float
        How far the detected chin landmark (iBUG 8) lay behind the front of the scan's
        chin, mm, before any move (:func:`~morphable.landmarks.profile.chin_depth`; NaN
        when not measured).
    chin_note : str
        When the chin landmark was moved off the neck to the scan's menton (empty
        otherwise).
    outline_note : str
        When jaw-contour points detected in the texture lay on a surface behind the
        face's outline and were moved onto it: which, and how far the surface jumped
        (empty otherwise).
    midline : MidlineReading or None
        The scan's midline profile as the mouth and chin checks read it (None when they
        did not: hand-placed points, a nose tip off the scan's); it depends only on the
        nose and eye corners, which no check moves, so the QA record reuses it.
    """

    texture_landmarks: Landmarks | None
    mesh_landmarks: Landmarks | None
    triangle: np.ndarray
    barycentric: np.ndarray
    vertex: np.ndarray
    status: tuple[str, ...]
    source: str
    score: float = float("nan")
    error: str = ""
    distance_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frame: ScanFrame | None = None
    view: str = ""
    note: str = ""
    mouth_offset_mm: float = float("nan")
    mouth_note: str = ""
    chin_depth_mm: float = float("nan")
    chin_note: str = ""
    outline_note: str = ""
    midline: MidlineReading | None = None


def _failed(error: str) -> MeshLandmarking:
    empty = np.zeros(0, dtype=np.int64)
    return MeshLandmarking(None, None, empty, np.zeros((0, 3)), empty, (), "", error=error)


def _from_texture(mesh, texture_lm, mapping, source, score) -> MeshLandmarking:
    """Texture landmarks mapped onto ``mesh``; ``view`` "texture" unless given by hand."""
    mapped = texture_to_mesh(mesh, texture_lm, method=mapping)
    vertex = (
        mapped.landmarks.vertex_indices
        if mapped.landmarks.vertex_indices is not None
        else np.full(texture_lm.n_points, -1, dtype=np.int64)
    )
    return MeshLandmarking(
        texture_lm,
        mapped.landmarks,
        mapped.triangle,
        mapped.barycentric,
        vertex,
        mapped.status,
        source,
        score,
        distance_px=np.asarray(mapped.distance_px, dtype=np.float64),
        view="texture" if source == "texture" else "",
    )


def _in_mm(result: MeshLandmarking, mesh: TexturedMesh, frame: ScanFrame) -> MeshLandmarking:
    """``result`` with its mesh landmarks in mm (scan frame) and ``frame`` recorded."""
    lm = result.mesh_landmarks
    if lm is not None and frame.scale != 1.0:
        lm = Landmarks(frame.to_mm(lm.points), "mesh", lm.groups, lm.vertex_indices)
    return replace(result, mesh_landmarks=lm, frame=frame)


def _frame_of(mesh, result, unit, up) -> ScanFrame:
    """The frame the landmarks give the scan (extent only for a wrong count)."""
    points = result.mesh_landmarks.points
    if len(points) in VALID_COUNTS:
        return frame_from_landmarks(mesh, points, unit=unit, up=up, score=result.score)
    return frame_from_extent(mesh, unit=unit, up=up)


def _scheme(landmarks: Landmarks, scheme: int) -> Landmarks:
    return propose_112(landmarks) if scheme == 112 else landmarks


def landmark_mesh(
    mesh: TexturedMesh,
    *,
    scheme: int = 68,
    mapping: str = "barycentric",
    landmarker: DlibLandmarker | None = None,
    render_size: int = DEFAULT_SIZE,
    texture_landmarks: Landmarks | None = None,
    unit: str | None = None,
    up: np.ndarray | None = None,
) -> MeshLandmarking:
    """Landmark one mesh: texture first, an upright render as the fallback, turned
    renders when the texture's face is off the scan's nose (module docstring, step 1).

    Parameters
    ----------
    mesh : TexturedMesh
        As read: the scan's own unit and frame.
    scheme : {68, 112}, keyword-only
    mapping : {"barycentric", "nearest"}, keyword-only
        Texture-to-mesh mapping (:func:`~morphable.landmarks.texture_to_mesh.texture_to_mesh`).
    landmarker : DlibLandmarker, keyword-only, optional
    render_size : int, keyword-only
        Longer side of the fallback render, pixels.
    texture_landmarks : Landmarks, keyword-only, optional
        Given (e.g. corrected by hand): no detection, only the mapping to the mesh.
    unit : str, keyword-only, optional
        The scan's unit (``"mm"``, ``"cm"``, ``"m"``, ``"in"``); default estimated
        (:mod:`morphable.landmarks.orientation`).
    up : (3,) float, keyword-only, optional
        The scan's up direction; default estimated.

    Returns
    -------
    MeshLandmarking
        Mesh landmarks in mm (scan frame) with the :class:`ScanFrame` found; ``error``
        set (not an exception) when no face is found in texture nor render.

    Raises
    ------
    ImplausibleScan
        The scan's extent is not a face's in any unit (or in ``unit``).
    """
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    if mapping not in MAPPINGS:
        raise ValueError(f"mapping must be one of {MAPPINGS}, got {mapping!r}")
    frame_from_extent(mesh, unit=unit, up=up)  # refuse an implausible scan before detecting
    if texture_landmarks is not None:
        result = _from_texture(mesh, texture_landmarks, mapping, "manual", float("nan"))
        return _in_mm(result, mesh, _frame_of(mesh, result, unit, up))
    landmarker = landmarker or default_landmarker()
    textured = mesh.has_texture
    reasons = []
    if textured and texture_projection_r2(mesh) >= MIN_PROJECTION_R2:
        found = landmarker.detect(mesh.texture)
        if found.found:
            result = _from_texture(
                mesh, _scheme(found.landmarks, scheme), mapping, "texture", found.score
            )
            off = sum(s == STATUS_OFF_SURFACE for s in result.status)
            if off <= MAX_OFF_SURFACE * len(result.status):
                frame = _frame_of(mesh, result, unit, up)
                if _nose_tip_mm(mesh, result, frame) > NOSE_TIP_MM:
                    result, frame = _turned_views(
                        mesh, result, frame, landmarker, scheme, mapping, render_size, unit, up
                    )
                return _on_outline(mesh, _on_midline(mesh, _in_mm(result, mesh, frame)))
            reasons.append(f"texture: {off} of {len(result.status)} points off the surface")
        else:
            reasons.append(f"texture: {found.reason}")
    elif textured:
        reasons.append("texture: a UV atlas, not a frontal image")
    search = estimate_frame(mesh, landmarker=landmarker, unit=unit, up=up)
    frame = search.frame
    view = render_frontal(
        mesh, direction=np.asarray(frame.forward), up=np.asarray(frame.up), size=render_size
    )
    found = landmarker.detect(view.image)
    if not found.found:
        reasons.append(f"render ({search.n_tried} orientations tried): {found.reason}")
        return _failed("; ".join(reasons))
    result = _from_render(mesh, view, found, scheme, mapping)
    if frame.up_source == "assumed" and mapping != "nearest":
        # the search found no face; the upright render did
        frame = frame_from_landmarks(
            mesh, result.mesh_landmarks.points[:68], forward=view.rotation[2], unit=unit, up=up
        )
    return _on_midline(mesh, _in_mm(result, mesh, frame))


def _from_render(mesh, view, found, scheme, mapping, name="render") -> MeshLandmarking:
    """The detection ``found`` in the render ``view`` carried back onto ``mesh``."""
    render_lm = _scheme(found.landmarks, scheme)
    surface = map_to_surface(view, mesh, render_lm.points)
    status = tuple(STATUS_OK if d == 0.0 else STATUS_OFF_SURFACE for d in surface.distance_px)
    texture_lm = None
    if surface.texture_pixels is not None:
        texture_lm = Landmarks(surface.texture_pixels, "image", render_lm.groups)
        if mapping == "nearest":
            result = _from_texture(mesh, texture_lm, mapping, "render", found.score)
            return replace(result, view=name)
    return MeshLandmarking(
        texture_lm,
        Landmarks(surface.points, "mesh", render_lm.groups),
        surface.triangle,
        surface.barycentric,
        np.full(len(surface.points), -1, dtype=np.int64),
        status,
        "render",
        found.score,
        distance_px=np.asarray(surface.distance_px, dtype=np.float64),
        view=name,
    )


def _nose_tip_mm(mesh: TexturedMesh, result: MeshLandmarking, frame: ScanFrame) -> float:
    """How far ``result``'s nose-tip landmark is from the scan's geometric nose tip, mm
    (:func:`~morphable.landmarks.qa.nose_tip_offset`; NaN for a wrong count)."""
    points = result.mesh_landmarks.points
    if len(points) not in VALID_COUNTS:
        return float("nan")
    return frame.scale * nose_tip_offset(mesh.points, points, np.asarray(frame.forward))


def _turned_views(
    mesh, texture_result, frame, landmarker, scheme, mapping, render_size, unit, up
) -> tuple[MeshLandmarking, ScanFrame]:
    """The texture detection, or the render detection at one of :data:`RETRY_YAWS_DEG`
    whose nose tip lies closest to the scan's, when that one passes the test the texture
    failed (within :data:`~morphable.landmarks.qa.NOSE_TIP_MM`, and at most
    :data:`RETRY_GAIN` of the texture's offset) and the one it passed (at most
    :data:`MAX_OFF_SURFACE` of its points off the surface).

    Called for a texture detection whose nose-tip landmark is more than
    :data:`~morphable.landmarks.qa.NOSE_TIP_MM` from the scan's nose tip (a face found
    but placed wrong): the QA would flag it, and a view of the same surface turned by a
    few tens of degrees often puts the detector's face where the geometry is.
    """
    axis = np.asarray(frame.up, dtype=np.float64)
    forward = np.asarray(frame.forward, dtype=np.float64)
    best, best_frame = texture_result, frame
    best_mm = first_mm = _nose_tip_mm(mesh, texture_result, frame)
    tried = [f"texture {first_mm:.1f} mm"]
    for yaw in RETRY_YAWS_DEG:
        direction = _rotation_about(axis, yaw) @ forward
        view = render_frontal(mesh, direction=direction, up=axis, size=render_size)
        found = landmarker.detect(view.image)
        if not found.found:
            tried.append(f"render {yaw:+.0f} deg: no face")
            continue
        name = f"render {yaw:+.0f} deg"
        candidate = _from_render(mesh, view, found, scheme, mapping, name)
        off = sum(s == STATUS_OFF_SURFACE for s in candidate.status)
        if off > MAX_OFF_SURFACE * len(candidate.status):  # the texture's own test
            tried.append(f"{name}: {off} points off the surface")
            continue
        candidate_frame = _frame_of(mesh, candidate, unit, up)
        offset = _nose_tip_mm(mesh, candidate, candidate_frame)
        tried.append(f"{name} {offset:.1f} mm")
        if offset <= min(NOSE_TIP_MM, RETRY_GAIN * first_mm) and offset < best_mm:
            best, best_frame, best_mm = candidate, candidate_frame, offset
    note = (
        f"texture detection's nose tip {first_mm:.1f} mm from the scan's (over "
        f"{NOSE_TIP_MM:.0f} mm); nose-tip offsets tried: {', '.join(tried)}; kept {best.view}"
    )
    return replace(best, note=note), best_frame


def _on_outline(mesh: TexturedMesh, result: MeshLandmarking) -> MeshLandmarking:
    """``result`` (mm) with its jaw-contour points that the texture mapped onto a surface
    behind the face's outline (the neck, an ear) moved onto the outline
    (:func:`~morphable.landmarks.outline.behind_outline`; module docstring, step 4).
    Only for points detected in the texture itself: a render's points come from its own
    depth buffer, and hand-placed points are never moved."""
    lm, frame, texture = result.mesh_landmarks, result.frame, result.texture_landmarks
    if result.view != "texture" or lm is None or frame is None or texture is None:
        return result
    if lm.n_points not in SCHEMES:
        return result
    crossings = behind_outline(
        mesh,
        texture.points,
        lm.points,
        result.status,
        np.asarray(frame.forward),
        scale_to_mm=frame.scale,
    )
    if not crossings:
        return result
    index = np.array([c.index for c in crossings])
    targets = np.stack([c.point for c in crossings])
    jumps = ", ".join(f"{c.index} ({c.jump_mm:.0f} mm)" for c in crossings)
    note = (
        f"jaw point(s) {jumps} lay behind the face's outline (the surface jumps forward"
        f" by over {OUTLINE_JUMP_MM:g} mm on the way to the nose); moved onto the outline"
    )
    moved = _moved(mesh, result, frame.to_mm(mesh.points), index, targets)
    return replace(moved, outline_note=note)


def _mouth_indices(landmarks: Landmarks) -> np.ndarray:
    """The outer- and inner-lip points (iBUG 48-67, and the 112 scheme's extra lip points)."""
    lips = [idx for name, idx in landmarks.groups.items() if name.endswith("_lips")
            or name.endswith("_lips_extra")]  # fmt: skip
    return np.unique(np.concatenate(lips)) if lips else np.arange(48, 68)


def _on_midline(mesh: TexturedMesh, result: MeshLandmarking) -> MeshLandmarking:
    """``result`` (mm) checked against the scan's midline profile (module docstring,
    step 4): its mouth moved onto the scan's lip line when more than
    :data:`MOUTH_MOVE_MM` off it, then its chin landmark moved to the scan's menton when
    it lies on the neck (more than :data:`~morphable.landmarks.qa.CHIN_NECK_MM` behind
    the chin's front); the offset and depth are recorded either way. One reading of the
    profile serves both: it depends on the nose and eye corners, which neither moves."""
    lm, frame = result.mesh_landmarks, result.frame
    if lm is None or frame is None or lm.n_points not in SCHEMES:
        return result
    points = frame.to_mm(mesh.points)
    up, forward = np.asarray(frame.up), np.asarray(frame.forward)
    if not nose_tip_offset(points, lm.points, forward) <= NOSE_TIP_MM:
        return result  # the profile is read from the nose down: not from a misplaced nose
    reading = read_midline(points, lm.points, up, forward)
    if reading is None:
        return result
    offset = reading.mouth_offset(lm.points)
    result = replace(result, mouth_offset_mm=offset, midline=reading)
    if abs(offset) > MOUTH_MOVE_MM:  # NaN: no lip line found, nothing to move
        mouth = _mouth_indices(lm)
        # points off the surface (over an open mouth's gap) are missing downstream
        mouth = mouth[[result.status[i] != STATUS_OFF_SURFACE for i in mouth.tolist()]]
        target = lm.points[mouth] - offset * reading.up
        direction = "down" if offset > 0 else "up"
        note = (
            f"mouth moved {abs(offset):.1f} mm {direction} onto the scan's lip line (its lip"
            f" line was over {MOUTH_MOVE_MM:g} mm off)"
        )
        result = replace(_moved(mesh, result, points, mouth, target), mouth_note=note)
    depth = reading.chin_depth(result.mesh_landmarks.points)
    result = replace(result, chin_depth_mm=depth)
    on_neck = depth > CHIN_NECK_MM and result.status[_CHIN] != STATUS_OFF_SURFACE
    if on_neck and reading.menton is not None:
        note = (
            f"chin landmark ({_CHIN}) was {depth:.0f} mm behind the chin's front (over"
            f" {CHIN_NECK_MM:g} mm: on the neck); moved to the scan's menton"
        )
        chin = np.array([_CHIN])
        result = replace(_moved(mesh, result, points, chin, reading.menton[None]), chin_note=note)
    return result


def _moved(
    mesh: TexturedMesh,
    result: MeshLandmarking,
    points: np.ndarray,
    index: np.ndarray,
    targets: np.ndarray,
) -> MeshLandmarking:
    """``result`` with its points ``index`` moved to the surface points nearest ``targets``
    ((k, 3) mm; ``points`` the scan's vertices in mm): surface anchors, status and
    texture pixels (through the UVs) follow; vertex landmarks stay vertices."""
    lm = result.mesh_landmarks
    surface = closest_points_on_mesh(points, mesh.triangles, targets)
    triangle, barycentric = result.triangle.copy(), result.barycentric.copy()
    triangle[index], barycentric[index] = surface.triangles, surface.barycentric
    vertex = result.vertex.copy()
    moved = surface.points
    if len(vertex) and int(vertex.min()) >= 0:  # "nearest": vertex landmarks stay vertices
        vertex[index] = mesh.triangles[surface.triangles, np.argmax(surface.barycentric, 1)]
        barycentric[index] = np.eye(3)[np.argmax(surface.barycentric, 1)]
        moved = points[vertex[index]]
    mesh_points = lm.points.copy()
    mesh_points[index] = moved
    texture = result.texture_landmarks
    at = texture_pixels_at(mesh, triangle[index], barycentric[index])
    if texture is not None and at is not None:
        pixels = texture.points.copy()
        pixels[index] = at
        texture = Landmarks(pixels, "image", texture.groups)
    status = list(result.status)
    for i in index.tolist():
        status[i] = STATUS_OK
    distance = np.asarray(result.distance_px, dtype=np.float64).copy()
    distance[index[index < len(distance)]] = 0.0
    return replace(
        result,
        texture_landmarks=texture,
        mesh_landmarks=Landmarks(
            mesh_points, "mesh", lm.groups, None if lm.vertex_indices is None else vertex
        ),
        triangle=triangle,
        barycentric=barycentric,
        vertex=vertex,
        status=tuple(status),
        distance_px=distance,
    )


def _rotation_about(axis: np.ndarray, degrees: float) -> np.ndarray:
    """(3, 3) rotation by ``degrees`` about the unit ``axis`` (Rodrigues)."""
    a = np.radians(degrees)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * (k @ k)


def landmark_paths(dataset: Dataset, scan: Scan, out: Path | None) -> dict[str, Path]:
    """The landmark files of a scan: keys ``"pts"``, ``"manual"``, ``"mesh"``, ``"frame"``."""
    return landmark_files(Path(out) if out is not None else Path(dataset.root), scan.id)


def landmark_files(root: Path, scan_id: str) -> dict[str, Path]:
    """The landmark files of scan ``scan_id`` under ``root`` (``root / <scan id>.*``),
    keyed as :func:`landmark_paths`."""
    base = Path(root) / scan_id
    return {
        "pts": base.with_name(base.name + ".pts"),
        "manual": base.with_name(base.name + ".pts" + MANUAL_SUFFIX),
        "mesh": base.with_name(base.name + ".mesh.csv"),
        "frame": base.with_name(base.name + FRAME_SUFFIX),
    }


def is_manual(pts_path: Path) -> bool:
    """True when ``pts_path`` is marked as corrected by hand (a ``.manual`` sidecar)."""
    pts_path = Path(pts_path)
    return pts_path.with_name(pts_path.name + MANUAL_SUFFIX).exists()


_MESH_COLUMNS = (
    "index", "name", "x", "y", "z", "group", "triangle", "w0", "w1", "w2", "status", "source",
    "surface_px",
)  # fmt: skip


def write_mesh_landmarks(path: Path, result: MeshLandmarking) -> Path:
    """Write mesh landmarks as ``<base>.mesh.csv`` (format in the module docstring)."""
    lm = result.mesh_landmarks
    if lm is None:
        raise ValueError("no mesh landmarks to write")
    names = (
        landmark_names(lm.n_points)
        if lm.n_points in SCHEMES
        else tuple(f"p{i}" for i in range(lm.n_points))
    )
    membership = [[] for _ in range(lm.n_points)]
    for group, idx in lm.groups.items():
        for i in idx.tolist():
            membership[i].append(group)
    with_vertex = bool(len(result.vertex)) and int(result.vertex.min()) >= 0
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(_MESH_COLUMNS + (("vertex",) if with_vertex else ()))
    for i in range(lm.n_points):
        w = result.barycentric[i]
        row = [i, names[i], *(repr(float(v)) for v in lm.points[i]), ";".join(membership[i])]
        row += [int(result.triangle[i]), *(repr(float(v)) for v in w)]
        row += [result.status[i], result.source]
        row.append(repr(float(result.distance_px[i])) if i < len(result.distance_px) else "")
        if with_vertex:
            row.append(int(result.vertex[i]))
        writer.writerow(row)
    with atomic_write(path, "w", newline="") as handle:
        handle.write(buffer.getvalue())
    return Path(path)


def read_mesh_landmarks(path: str | Path) -> Landmarks:
    """Read a ``.mesh.csv`` written by :func:`write_mesh_landmarks`.

    The file is a landmark CSV of :mod:`morphable.io.landmarks` (``x, y, z, group``
    and, for ``"nearest"``, ``vertex`` columns; the other columns are extra), so
    :func:`morphable.io.landmarks.read_landmarks` reads it too.

    Returns
    -------
    Landmarks
        ``space="mesh"`` (mm), with the scheme's groups; ``vertex_indices`` for
        ``"nearest"`` landmarks.

    Raises
    ------
    FormatError
        Names the file (and line) when it is malformed.
    """
    from morphable.io.landmarks import read_csv

    lm = read_csv(path)
    if lm.space != "mesh":
        raise FormatError(path, "mesh landmarks need x, y and z columns")
    return lm


def scan_result(
    scan_id: str,
    mesh: TexturedMesh,
    result: MeshLandmarking,
    *,
    manual: bool = False,
    files: tuple[Path, ...] = (),
) -> ScanLandmarks:
    """The QA record of one scan's landmarking (:class:`~morphable.landmarks.qa.ScanLandmarks`).

    Parameters
    ----------
    scan_id : str
    mesh : TexturedMesh
        The scan as read (its own unit).
    result : MeshLandmarking
        From :func:`landmark_mesh` on ``mesh``.
    manual : bool, keyword-only
        The texture landmarks were corrected by hand.
    files : tuple of Path, keyword-only
        The files written for it.
    """
    if result.error or result.mesh_landmarks is None:
        return ScanLandmarks(scan_id, error=printable(result.error or "no landmarks"),
                             manual=manual)
    frame = result.frame
    nose = mouth = chin = float("nan")
    if result.mesh_landmarks.n_points in VALID_COUNTS:
        points, landmarks = frame.to_mm(mesh.points), result.mesh_landmarks.points
        forward = np.asarray(frame.forward)
        nose = nose_tip_offset(points, landmarks, forward)
        if nose <= NOSE_TIP_MM:  # the lip line and the chin are found from the nose down
            reading = result.midline
            if reading is None:  # not read by the checks (e.g. hand-placed points)
                reading = read_midline(points, landmarks, np.asarray(frame.up), forward)
            if reading is not None:
                mouth, chin = reading.mouth_offset(landmarks), reading.chin_depth(landmarks)
    return ScanLandmarks(
        scan_id,
        result.texture_landmarks,
        result.mesh_landmarks,
        result.source,
        result.status,
        result.score,
        "",
        tuple(files),
        distance_px=tuple(float(v) for v in result.distance_px),
        nose_tip_mm=nose,
        mouth_mm=mouth,
        chin_mm=chin,
        up=frame.up,
        unit=frame.unit,
        manual=manual,
    )


def remove_derived(paths: dict[str, Path]) -> None:
    """Remove the files derived from a ``.pts`` (never the ``.pts`` itself)."""
    for key in ("mesh", "frame"):
        paths[key].unlink(missing_ok=True)


def read_scan_landmarks(scan_id: str, paths: dict[str, Path]) -> ScanLandmarks | None:
    """A scan's landmarking outcome read back from its files (for a merged QA report).

    Parameters
    ----------
    scan_id : str
    paths : dict
        :func:`landmark_paths` of the scan.

    Returns
    -------
    ScanLandmarks or None
        None when the scan has neither a ``.mesh.csv`` nor a ``.pts``; an ``error``
        naming the file when one is unreadable.
    """
    from morphable.io.landmarks import read_landmarks
    from morphable.landmarks.orientation import read_frame

    if not paths["mesh"].is_file() and not paths["pts"].is_file():
        return None
    manual = is_manual(paths["pts"])
    try:
        texture = read_landmarks(paths["pts"]) if paths["pts"].is_file() else None
        mesh = status = None
        source, distance = ("manual" if manual else "texture"), ()
        if paths["mesh"].is_file():
            mesh = read_mesh_landmarks(paths["mesh"])
            with paths["mesh"].open(newline="", encoding="utf-8") as handle:
                rows = list(csv.DictReader(handle))
            status = tuple(r.get("status") or "ok" for r in rows)
            source = (rows[0].get("source") if rows else "") or source
            cells = [r.get("surface_px") or "" for r in rows]
            if all(cells):
                distance = tuple(float(c) for c in cells)
        frame = read_frame(paths["frame"]) if paths["frame"].is_file() else None
    except (MorphableError, ValueError, OSError, csv.Error) as error:
        return ScanLandmarks(scan_id, error=printable(str(error)), manual=manual)
    return ScanLandmarks(
        scan_id,
        texture,
        mesh,
        source,
        status or (),
        distance_px=distance,
        up=None if frame is None else frame.up,
        unit="" if frame is None else frame.unit,
        manual=manual,
    )

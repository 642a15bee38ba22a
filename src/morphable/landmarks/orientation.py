"""A scan's unit and orientation, estimated from its geometry and face detections.

Scanners write millimetres, centimetres, metres or inches, and any axis may point up.
Before landmarks are detected on a render, the landmark stage finds

* the **unit**: the bounding-box diagonal rules out units in which the scan cannot be
  a face (:data:`FACE_DIAGONAL_MM`; a scan implausible in every unit is refused with
  that reason, :class:`ImplausibleScan`), and among the rest the distance of the outer
  eye corners (iBUG 36-45) picks the one that makes it closest to
  :data:`EYE_SPAN_MM` (adults: ~85-105 mm; cm and inches differ by 2.54x, far more
  than people do). Without a detection the diagonal alone decides (closest to
  :data:`TYPICAL_DIAGONAL_MM`), and ``unit_source`` says so;
* the **forward** direction (from the face towards a frontal viewer): first the scan's
  area-weighted mean normal (:func:`~morphable.landmarks.render.view_direction`), then
  the six axis directions;
* the **up** direction: the scan is rendered looking along each forward candidate, the
  render turned by 0, 90, 180 and 270 degrees, and the turn at which the face detector
  scores best is upright (the 24 axis-aligned orientations when the mean normal does
  not already give a confident face). Up is then refined to the direction from the
  mouth to the eyes of the detected landmarks, orthogonal to forward.

Nothing is resampled: the result is a :class:`ScanFrame`, a value recording the scale
to millimetres and the directions in the scan's own frame. Landmark outputs stay in the
scan's frame, multiplied by :attr:`ScanFrame.scale` (so in mm), and the frame is written
beside them (``<base>.frame.json``, :func:`write_frame`); ``ScanFrame.rotation`` maps
the scan frame to a canonical one (x right, y up, z forward) and its transpose back.
``--unit`` and ``--up`` override the estimate (``unit_source`` / ``up_source`` then read
``"given"``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from morphable.errors import FormatError, MorphableError
from morphable.geometry.mesh import TexturedMesh
from morphable.io.atomic import atomic_write

__all__ = [
    "EYE_SPAN_MM",
    "FACE_DIAGONAL_MM",
    "UNITS",
    "ImplausibleScan",
    "ScanFrame",
    "estimate_frame",
    "frame_from_extent",
    "frame_from_landmarks",
    "parse_up",
    "plausible_units",
    "read_frame",
    "write_frame",
]

#: Millimetres per unit of each unit a scan file may be in.
UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
#: Plausible bounding-box diagonal of a face scan, mm: from a tight crop of the inner
#: face (~12 cm) to a head with neck and shoulders (~70 cm).
FACE_DIAGONAL_MM = (100.0, 750.0)
#: The diagonal of a typical face scan, mm (decides the unit when no face is detected).
TYPICAL_DIAGONAL_MM = 300.0
#: Typical distance of the outer eye corners (exocanthion to exocanthion), mm.
EYE_SPAN_MM = 95.0
#: Longer side of the renders the orientation search runs the detector on, pixels.
SEARCH_SIZE = 400
#: Detector margin at which the search stops early (a detection at dlib's threshold).
CONFIDENT_SCORE = 0.0
#: Axis directions within this angle of the mean normal are not tried again, degrees.
_SAME_DIRECTION_DEG = 25.0
#: iBUG indices used for the frame: eyes, mouth, outer eye corners, nose tip.
_EYES = np.arange(36, 48)
_MOUTH = np.arange(48, 68)
_EYE_CORNERS = (36, 45)
_AXES = {
    "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
}  # fmt: skip


class ImplausibleScan(MorphableError, ValueError):
    """A scan whose size is not a face's in any known unit (or not the given unit's)."""


@dataclass(frozen=True)
class ScanFrame:
    """Unit and orientation of a scan, in the scan's own frame.

    Attributes
    ----------
    unit : str
        One of :data:`UNITS`.
    scale : float
        Millimetres per scan unit (``UNITS[unit]``).
    up, forward : (3,) tuple of float
        Unit vectors in the scan frame: from chin to forehead, and from the face
        towards a frontal viewer; orthogonal.
    unit_source : str
        ``"given"``, ``"landmarks"`` (eye-corner distance) or ``"extent"`` (diagonal).
    up_source : str
        ``"given"``, ``"landmarks"`` (detected landmarks) or ``"assumed"`` (no face
        found: the render's default up, +y).
    score : float
        Detector margin of the face the orientation rests on (NaN when none).
    diagonal : float
        Bounding-box diagonal in scan units.
    eye_span_mm : float
        Outer eye-corner distance in mm under ``unit`` (NaN when not measured).
    """

    unit: str
    scale: float
    up: tuple[float, float, float]
    forward: tuple[float, float, float]
    unit_source: str
    up_source: str
    score: float = float("nan")
    diagonal: float = float("nan")
    eye_span_mm: float = float("nan")

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) rows ``right, up, forward``: scan frame -> canonical (x right, y up, z
        towards the viewer); its transpose maps back."""
        f = np.asarray(self.forward, dtype=np.float64)
        u = np.asarray(self.up, dtype=np.float64)
        return np.stack([np.cross(u, f), u, f])

    @property
    def up_label(self) -> str:
        """``"+y"``-style name of ``up`` when it is within 5 degrees of an axis, else
        its three components."""
        return direction_label(self.up)

    def to_mm(self, points: np.ndarray) -> np.ndarray:
        """(p, 3) scan-unit points -> (p, 3) mm, scan frame (a new array)."""
        return np.asarray(points, dtype=np.float64) * self.scale

    def from_mm(self, points: np.ndarray) -> np.ndarray:
        """(p, 3) mm -> (p, 3) scan units, scan frame: the inverse of :meth:`to_mm`."""
        return np.asarray(points, dtype=np.float64) / self.scale

    def as_dict(self) -> dict:
        """A JSON-ready dict (NaN as None)."""
        def number(v: float):
            return None if not math.isfinite(v) else float(v)

        return {
            "unit": self.unit,
            "scale_to_mm": self.scale,
            "up": [float(v) for v in self.up],
            "forward": [float(v) for v in self.forward],
            "up_label": self.up_label,
            "unit_source": self.unit_source,
            "up_source": self.up_source,
            "score": number(self.score),
            "diagonal": number(self.diagonal),
            "eye_span_mm": number(self.eye_span_mm),
        }


def direction_label(v) -> str:
    """``"+x"`` ... ``"-z"`` for a unit vector within 5 degrees of an axis, else numbers.

    Examples
    --------
    >>> direction_label((0.0, -1.0, 0.0)), direction_label((0.6, 0.8, 0.0))
    ('-y', '0.600 0.800 0.000')
    """
    v = np.asarray(v, dtype=np.float64)
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) >= math.cos(math.radians(5.0)):
        return ("+" if v[k] > 0 else "-") + "xyz"[k]
    return " ".join(f"{x:.3f}" for x in v)


def parse_up(text: str) -> np.ndarray:
    """An ``--up`` value: ``+x``, ``-x``, ``+y``, ``-y``, ``+z``, ``-z`` (or ``x`` ...).

    Raises
    ------
    ValueError
        Anything else.
    """
    key = text.strip().lower()
    key = key if key[:1] in "+-" else "+" + key
    if key not in _AXES:
        raise ValueError(f"--up must be one of {', '.join(_AXES)}, got {text!r}")
    return np.array(_AXES[key])


def _diagonal(mesh: TexturedMesh) -> float:
    used = np.unique(mesh.triangles) if mesh.n_triangles else np.arange(mesh.n_points)
    if not len(used):
        return 0.0
    points = mesh.points[used]
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def plausible_units(diagonal: float) -> tuple[str, ...]:
    """Units in which a bounding-box diagonal of ``diagonal`` scan units is a face's.

    Examples
    --------
    >>> plausible_units(300.0), plausible_units(0.3), plausible_units(14.0)
    (('mm',), ('m',), ('cm', 'in'))
    """
    lo, hi = FACE_DIAGONAL_MM
    return tuple(u for u, mm in UNITS.items() if lo <= diagonal * mm <= hi)


def _check_extent(diagonal: float, unit: str | None) -> tuple[str, ...]:
    lo, hi = FACE_DIAGONAL_MM
    if unit is not None:
        if unit not in UNITS:
            raise ValueError(f"--unit must be one of {', '.join(UNITS)}, got {unit!r}")
        if not lo <= diagonal * UNITS[unit] <= hi:
            raise ImplausibleScan(
                f"bounding-box diagonal {diagonal * UNITS[unit]:.4g} mm in the given unit"
                f" {unit}: a face scan measures {lo:.0f}-{hi:.0f} mm"
            )
        return (unit,)
    units = plausible_units(diagonal)
    if not units:
        raise ImplausibleScan(
            f"bounding-box diagonal {diagonal:.4g} scan units: implausible for a face in"
            f" mm, cm, m or inches (a face scan measures {lo:.0f}-{hi:.0f} mm)"
        )
    return units


def _orthogonal(v: np.ndarray, to: np.ndarray) -> np.ndarray | None:
    to = to / np.linalg.norm(to)
    w = v - (v @ to) * to
    n = np.linalg.norm(w)
    return None if n < 1e-9 else w / n


def frame_from_landmarks(
    mesh: TexturedMesh,
    points: np.ndarray,
    *,
    forward: np.ndarray | None = None,
    unit: str | None = None,
    up: np.ndarray | None = None,
    score: float = float("nan"),
) -> ScanFrame:
    """The frame a set of 68 (or 112) mesh landmarks gives a scan.

    Parameters
    ----------
    mesh : TexturedMesh
        The scan, in its own unit.
    points : (l >= 68, 3) float
        Landmarks on the scan, scan units and frame, iBUG order.
    forward : (3,) float, keyword-only, optional
        Forward direction (default the scan's mean normal).
    unit : str, keyword-only, optional
        Given unit (else estimated from the eye-corner distance).
    up : (3,) float, keyword-only, optional
        Given up (else from the mouth to the eyes).
    score : float, keyword-only
        Detector margin, recorded.

    Raises
    ------
    ImplausibleScan
        The scan's size is not a face's in any unit (or the given one).
    """
    from morphable.landmarks.render import view_direction

    points = np.asarray(points, dtype=np.float64)
    diagonal = _diagonal(mesh)
    units = _check_extent(diagonal, unit)
    span = float(np.linalg.norm(points[_EYE_CORNERS[0]] - points[_EYE_CORNERS[1]]))
    if unit is not None:
        chosen, unit_source = unit, "given"
    elif span > 0:
        chosen = min(units, key=lambda u: abs(math.log(span * UNITS[u] / EYE_SPAN_MM)))
        unit_source = "landmarks"
    else:
        chosen, unit_source = _unit_from_extent(diagonal, units), "extent"
    f = np.asarray(view_direction(mesh) if forward is None else forward, dtype=np.float64)
    if up is not None:
        u = np.asarray(up, dtype=np.float64)
        u = u / np.linalg.norm(u)
        up_source = "given"
    else:
        u = points[_EYES].mean(axis=0) - points[_MOUTH].mean(axis=0)
        up_source = "landmarks"
    if not np.linalg.norm(u) > 0:  # coincident eyes and mouth: nothing to go by
        return replace(frame_from_extent(mesh, unit=unit, up=up), score=float(score))
    f_up = _orthogonal(f, u)
    if f_up is None:  # forward along up: take the landmarks' own normal
        f_up = _orthogonal(np.cross(points[_EYE_CORNERS[1]] - points[_EYE_CORNERS[0]], u), u)
    if f_up is None:  # collinear landmarks
        return replace(frame_from_extent(mesh, unit=unit, up=up), score=float(score))
    f = f_up
    u = u / np.linalg.norm(u)
    return ScanFrame(
        unit=chosen,
        scale=UNITS[chosen],
        up=tuple(float(v) for v in u),
        forward=tuple(float(v) for v in f),
        unit_source=unit_source,
        up_source=up_source,
        score=float(score),
        diagonal=diagonal,
        eye_span_mm=span * UNITS[chosen] if span > 0 else float("nan"),
    )


def frame_from_extent(
    mesh: TexturedMesh, *, unit: str | None = None, up: np.ndarray | None = None
) -> ScanFrame:
    """A frame from the scan's extent alone (no detection): the unit whose diagonal is
    most typical of a face, up as given or assumed +y, forward the mean normal.

    Raises
    ------
    ImplausibleScan
        The scan's extent is not a face's in any unit (or in the given one).
    """
    from morphable.landmarks.render import view_direction

    diagonal = _diagonal(mesh)
    units = _check_extent(diagonal, unit)
    chosen = unit or _unit_from_extent(diagonal, units)
    u = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    f = _orthogonal(view_direction(mesh), u)
    if f is None:
        f = _orthogonal(np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.eye(3)[0], u)
    return ScanFrame(
        unit=chosen,
        scale=UNITS[chosen],
        up=tuple(float(v) for v in u),
        forward=tuple(float(v) for v in f),
        unit_source="given" if unit else "extent",
        up_source="given" if up is not None else "assumed",
        diagonal=diagonal,
    )


def _unit_from_extent(diagonal: float, units: tuple[str, ...]) -> str:
    return min(units, key=lambda u: abs(math.log(diagonal * UNITS[u] / TYPICAL_DIAGONAL_MM)))


def _unrotate(pixels: np.ndarray, k: int, shape: tuple[int, int]) -> np.ndarray:
    """Pixels of ``np.rot90(image, k)`` back to pixels of ``image`` (shape ``(h, w)``)."""
    shapes = [shape]
    for _ in range(k):
        shapes.append((shapes[-1][1], shapes[-1][0]))
    p = np.asarray(pixels, dtype=np.float64)
    for j in range(k, 0, -1):
        width_before = shapes[j - 1][1]
        # One counter-clockwise turn maps (x, y) of the image before it to
        # (y, width_before - 1 - x); undo it.
        p = np.stack([width_before - 1 - p[:, 1], p[:, 0]], axis=1)
    return p


def _forward_candidates(mesh: TexturedMesh) -> list[np.ndarray]:
    from morphable.landmarks.render import view_direction

    first = view_direction(mesh)
    cos = math.cos(math.radians(_SAME_DIRECTION_DEG))
    axes = sorted((np.array(a) for a in _AXES.values()), key=lambda a: -float(a @ first))
    return [first] + [a for a in axes if a @ first < cos]


@dataclass(frozen=True, eq=False)
class FrameSearch:
    """The outcome of :func:`estimate_frame`.

    Attributes
    ----------
    frame : ScanFrame
    landmarks : (68, 3) float64 or None
        The detection the frame rests on, on the scan surface (scan units); None when
        no face was found at any orientation.
    n_tried : int
        Renders scored (forward directions x 4 turns).
    """

    frame: ScanFrame
    landmarks: np.ndarray | None
    n_tried: int


def estimate_frame(
    mesh: TexturedMesh,
    *,
    landmarker=None,
    unit: str | None = None,
    up: np.ndarray | None = None,
    size: int = SEARCH_SIZE,
) -> FrameSearch:
    """Estimate a scan's unit, forward and up directions (module docstring).

    Parameters
    ----------
    mesh : TexturedMesh
        The scan as read (its own unit and frame).
    landmarker : DlibLandmarker, keyword-only, optional
        Default :func:`~morphable.landmarks.detect.default_landmarker`.
    unit : str, keyword-only, optional
        Given unit (``--unit``): not estimated, only checked for plausibility.
    up : (3,) float, keyword-only, optional
        Given up direction (``--up``): the render search then only turns forward.
    size : int, keyword-only
        Longer side of the search renders, pixels.

    Returns
    -------
    FrameSearch

    Raises
    ------
    ImplausibleScan
        The scan's extent is not a face's in any unit (or in the given one).
    """
    from morphable.landmarks.detect import default_landmarker
    from morphable.landmarks.render import map_to_surface, render_frontal

    diagonal = _diagonal(mesh)
    _check_extent(diagonal, unit)
    landmarker = landmarker or default_landmarker()
    best = (-np.inf, None, 0)  # score, view, turn
    tried = 0
    candidates = _forward_candidates(mesh)
    if up is not None:
        candidates = [c for c in candidates if _orthogonal(c, np.asarray(up, float)) is not None]
    for forward in candidates:
        view = render_frontal(mesh, direction=forward, size=size, up=up)
        turns = (0,) if up is not None else (0, 1, 2, 3)
        for k in turns:
            score = landmarker.face_score(np.rot90(view.image, k), upsample=0)
            tried += 1
            if score > best[0]:
                best = (score, view, k)
        if best[0] >= CONFIDENT_SCORE:
            break
    score, view, k = best
    if view is not None:
        found = landmarker.detect(np.ascontiguousarray(np.rot90(view.image, k)))
        if found.found:
            pixels = _unrotate(found.landmarks.points, k, view.image.shape[:2])
            surface = map_to_surface(view, mesh, pixels)
            frame = frame_from_landmarks(
                mesh,
                surface.points,
                forward=view.rotation[2],
                unit=unit,
                up=up,
                score=found.score,
            )
            return FrameSearch(frame, surface.points, tried)
    frame = frame_from_extent(mesh, unit=unit, up=up)
    return FrameSearch(frame, None, tried)


def write_frame(path: str | Path, frame: ScanFrame, **extra) -> Path:
    """Write a frame (and ``extra`` JSON-ready fields) as JSON, atomically."""
    document = {"frame": frame.as_dict(), **extra}
    with atomic_write(path, "w", newline="\n") as handle:
        json.dump(document, handle, indent=1)
        handle.write("\n")
    return Path(path)


def read_frame(path: str | Path) -> ScanFrame:
    """Read the frame written by :func:`write_frame`.

    Raises
    ------
    FormatError
        Names the file when it is not such a document.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))["frame"]
        unit = data["unit"]
        if unit not in UNITS:
            raise ValueError(f"unknown unit {unit!r}")
        return ScanFrame(
            unit=unit,
            scale=float(data["scale_to_mm"]),
            up=tuple(float(v) for v in data["up"]),
            forward=tuple(float(v) for v in data["forward"]),
            unit_source=str(data["unit_source"]),
            up_source=str(data["up_source"]),
            score=float("nan") if data.get("score") is None else float(data["score"]),
            diagonal=float("nan") if data.get("diagonal") is None else float(data["diagonal"]),
            eye_span_mm=(
                float("nan") if data.get("eye_span_mm") is None else float(data["eye_span_mm"])
            ),
        )
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise FormatError(path, f"unreadable frame file ({error})") from None
    except (KeyError, TypeError, ValueError) as error:
        raise FormatError(path, f"not a frame file ({error})") from None

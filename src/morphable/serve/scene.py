"""Server-rendered views: orbit camera, wireframe and landmark overlays, as PNG.

The pages draw their 3D views in the browser (WebGL2, ``static/gl.js``) from the typed
arrays of :mod:`morphable.serve.binary`, with the same orbit camera. The render routes
(``/api/scan/render``, ``/api/mesh/render``, ``/api/model/face``) still answer with a PNG
made here by the project's one renderer (:func:`morphable.viz.render.render_mesh`, on
:func:`morphable.imaging.render.render`), for scripts and for
``benchmarks/bench_viewer.py``, which compares the two paths.

Camera
    An orbit around the centre of the mesh's bounding box
    (:func:`morphable.imaging.camera.orbit_camera`): ``yaw`` (degrees, about the mesh's
    y axis, positive towards the subject's left ear, +x) and ``pitch`` (degrees,
    positive from above, clamped to ±:data:`MAX_PITCH`) give the view direction
    ``f = (sin yaw cos pitch, sin pitch, cos yaw cos pitch)``
    (:func:`~morphable.imaging.camera.orbit_direction`) of
    :func:`~morphable.imaging.camera.look_at`; ``zoom`` divides the radius the image
    frames (1 = the whole bounding sphere).
Overlays
    Drawn on the render with the same projection: the edges of every triangle visible
    in the z-buffer (wireframe), and landmarks as dots coloured by group where the
    surface does not hide them (a landmark farther than :data:`DEPTH_TOLERANCE` of the
    radius behind the visible surface is hidden).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

from morphable.geometry import TexturedMesh
from morphable.geometry.landmarks import IBUG_68_GROUPS
from morphable.imaging.camera import orbit_direction
from morphable.viz.render import Framing, framing_for, render_with_buffers

__all__ = [
    "GROUP_COLOURS",
    "Camera",
    "encode_png",
    "point_groups",
    "render_view",
]

#: Largest |pitch|, degrees (beyond it the camera's up vector would flip).
MAX_PITCH = 85.0
#: Zoom range (radius divisor).
ZOOM_RANGE = (0.25, 10.0)
#: Image side range, pixels.
SIZE_RANGE = (64, 1024)
#: A landmark more than this fraction of the framing radius behind the visible surface
#: is drawn as hidden (not drawn).
DEPTH_TOLERANCE = 0.02

#: RGB of each landmark group (iBUG groups; the 112-scheme's extra points take their
#: contour's colour). Shared with the page, which draws the texture landmarks.
GROUP_COLOURS: dict[str, tuple[int, int, int]] = {
    "jaw": (70, 130, 230),
    "right_eyebrow": (240, 150, 30),
    "left_eyebrow": (240, 150, 30),
    "nose_bridge": (240, 220, 40),
    "nose_base": (200, 200, 30),
    "right_eye": (40, 210, 120),
    "left_eye": (40, 210, 210),
    "outer_lips": (230, 40, 60),
    "inner_lips": (230, 60, 200),
    "points": (250, 250, 250),
}
_EXTRA = {"right_eye": 6, "left_eye": 6, "outer_lips": 24, "inner_lips": 8}


def point_groups(n_points: int) -> tuple[str, ...]:
    """The colouring group of each point of a scheme of ``n_points``.

    68 and 112 points follow :data:`~morphable.geometry.landmarks.IBUG_68_GROUPS` and
    :mod:`morphable.landmarks.schemes` (an extra point is ``<contour>_extra``); any other
    count is one group ``"points"``.

    Examples
    --------
    >>> g = point_groups(112)
    >>> g[0], g[36], g[68], g[80], g[111]
    ('jaw', 'right_eye', 'right_eye_extra', 'outer_lips_extra', 'inner_lips_extra')
    >>> set(point_groups(5))
    {'points'}
    """
    if n_points not in (68, 112):
        return ("points",) * n_points
    out = [""] * n_points
    for name, idx in IBUG_68_GROUPS.items():
        for i in idx.tolist():
            out[i] = name
    if n_points == 112:
        k = 68
        for contour, count in _EXTRA.items():
            out[k : k + count] = [f"{contour}_extra"] * count
            k += count
    return tuple(out)


def group_colour(group: str) -> tuple[int, int, int]:
    """RGB of a group name (``<contour>_extra`` takes its contour's colour)."""
    return GROUP_COLOURS.get(group.removesuffix("_extra"), GROUP_COLOURS["points"])


@dataclass(frozen=True)
class Camera:
    """Orbit camera of a view (module docstring); values are clamped into range."""

    yaw: float = 0.0
    pitch: float = 0.0
    zoom: float = 1.0
    size: int = 480

    @classmethod
    def from_request(cls, data: dict) -> Camera:
        """From JSON fields ``yaw, pitch, zoom, size`` (missing: defaults; bad: ValueError)."""

        def number(key: str, default: float) -> float:
            value = data.get(key, default)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{key} must be a number, got {value!r}")
            if not np.isfinite(value):
                raise ValueError(f"{key} must be finite")
            return float(value)

        return cls(
            yaw=number("yaw", 0.0),
            pitch=float(np.clip(number("pitch", 0.0), -MAX_PITCH, MAX_PITCH)),
            zoom=float(np.clip(number("zoom", 1.0), *ZOOM_RANGE)),
            size=int(np.clip(number("size", 480), *SIZE_RANGE)),
        )

    @property
    def direction(self) -> tuple[float, float, float]:
        """View direction, face -> camera, mesh frame."""
        return orbit_direction(self.yaw, self.pitch)


def render_view(
    mesh: TexturedMesh,
    camera: Camera = Camera(),
    *,
    wireframe: bool = False,
    textured: bool = True,
    landmarks: np.ndarray | None = None,
    landmark_groups: Sequence[str] | None = None,
) -> np.ndarray:
    """Render ``mesh`` from an orbit camera with optional overlays.

    Parameters
    ----------
    mesh : TexturedMesh
    camera : Camera
    wireframe : bool, keyword-only
        Draw the visible triangles' edges.
    textured : bool, keyword-only
        Texture / vertex colours (True) or plain grey shading.
    landmarks : (l, 3) float, keyword-only, optional
        Mesh-frame points (mm) to draw; NaN rows are skipped.
    landmark_groups : sequence of str, keyword-only, optional
        Colouring group per landmark (default :func:`point_groups`).

    Returns
    -------
    (size, size, 3) uint8

    Examples
    --------
    >>> tri = TexturedMesh([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> image = render_view(tri, Camera(size=64), wireframe=True, landmarks=np.zeros((1, 3)))
    >>> image.shape, image[32, 32].tolist() == list(group_colour("points"))
    ((64, 64, 3), True)
    """
    size = camera.size
    base = framing_for(mesh)
    framing = Framing(base.centre, base.radius / camera.zoom)
    rendering = render_with_buffers(
        mesh,
        view=camera.direction,
        size=size,
        framing=framing,
        untextured=not textured,
        background=(38, 40, 46),
    )
    if not wireframe and landmarks is None:
        return rendering.image
    screen, buffers = rendering.screen, rendering.buffers
    canvas = Image.fromarray(rendering.image)
    draw = ImageDraw.Draw(canvas)
    if wireframe:
        visible = np.unique(buffers.triangle[buffers.mask])
        xy = screen[:, :2]
        for tri in mesh.triangles[visible]:
            a, b, c = (tuple(xy[i]) for i in tri)
            draw.line([a, b, c, a], fill=(20, 20, 20), width=1)
    if landmarks is not None and len(landmarks):
        lm = np.asarray(landmarks, dtype=np.float64).reshape(-1, 3)
        groups = landmark_groups or point_groups(len(lm))
        finite = np.isfinite(lm).all(axis=1)
        lm_screen = rendering.camera.screen(np.where(finite[:, None], lm, 0.0))
        radius = max(2.0, size / 160)
        tolerance = DEPTH_TOLERANCE * framing.radius
        for i, (x, y, depth) in enumerate(lm_screen):
            if not finite[i]:
                continue
            col, row = int(round(x)), int(round(y))
            if not (0 <= col < size and 0 <= row < size):
                continue
            if depth > buffers.depth[row, col] + tolerance:
                continue  # behind the visible surface
            box = [x - radius, y - radius, x + radius, y + radius]
            draw.ellipse(box, fill=group_colour(groups[i]), outline=(0, 0, 0))
    return np.asarray(canvas)


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an ``(h, w, 3)`` uint8 image (fast compression)."""
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buffer, format="PNG", compress_level=3)
    return buffer.getvalue()

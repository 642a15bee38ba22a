"""Cameras as chains of small transforms, one look-at, and the fitting's pose cameras.

A camera maps world points to the rasteriser's screen space in two or three steps
(:mod:`morphable.geometry.conventions` for every frame and the pixel origin):

.. code-block:: text

    world (mm; x to the subject's left ear, y up, z towards the viewer)
      -- Rotation R        :  X = p R^T              (mm, rotated world)
      -- Translation t     :  X = X + t              (mm, view frame: x right, y up,
                                                      z towards the camera)
      -- Orthographic      :  x = (X_x - c_x) s + o_x,  y = (c_y - X_y) s + o_y
         or Pinhole        :  x = c_x + f X_x / (-X_z), y = c_y - f X_y / (-X_z)
                                                     (px, y down, pixel centres at
                                                      integers from 0)
                              depth = -X_z           (mm, grows away from the camera)

Each step is a value with ``apply(points)``; :meth:`ViewCamera.transform` composes them
(:func:`morphable.transforms.compose`, left to right). Every user of an image builds
its camera here:

* :class:`OrthographicCamera` and :class:`PerspectiveCamera` — six pose parameters
  (:attr:`~OrthographicCamera.params`) with analytic Jacobians of the pixel positions
  with respect to them and to the points, for Gauss–Newton / Levenberg–Marquardt
  fitting (thesis 7.2.1); the model-to-view rotation is ``R = Rz(roll) Ry(yaw) Rx(pitch)``
  (:func:`~morphable.transforms.rotation.euler_to_rotation`).
* :func:`look_at` — the one rotation from a view direction (and an optional up); with
  :func:`framed_camera` it frames a bounding sphere (figures, the server's orbit views,
  :func:`orbit_camera`), and :func:`fit_camera` a point set's extent (landmark renders).
* A :class:`ViewCamera` from :class:`Translation` and :class:`Pinhole` is the synthetic
  scanner's frontal camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from morphable.transforms import compose
from morphable.transforms.base import Composition
from morphable.transforms.rotation import euler_to_rotation, rotation_derivatives

__all__ = [
    "Camera",
    "FRAMING_MARGIN",
    "Fitted",
    "LOOK_AT_PARALLEL",
    "Orthographic",
    "OrthographicCamera",
    "PerspectiveCamera",
    "Pinhole",
    "Rotation",
    "Translation",
    "ViewCamera",
    "camera_from_dict",
    "fit_camera",
    "framed_camera",
    "look_at",
    "orbit_camera",
    "orbit_direction",
    "rotation_derivatives",
]

#: ``|forward . y|`` at or above which the world's +y is too close to the view direction to
#: be the up hint of :func:`look_at`, which then takes +z (up to 81.9 degrees from the
#: horizontal the image's up is the world's +y projected: an upright face stays upright)
LOOK_AT_PARALLEL = 0.99
#: an explicit ``up`` is used unless ``|up x forward|`` is below this times ``|up|``
_UP_PARALLEL = 1e-6
#: empty border of :func:`framed_camera` around the bounding sphere, fraction of the
#: image size
FRAMING_MARGIN = 0.04


def _points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {p.shape}")
    return p


# -- the steps ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Rotation:
    """World mm -> rotated mm: ``X = p R^T`` (rows of ``matrix``: the new axes).

    Parameters
    ----------
    matrix : (3, 3) float64
    """

    matrix: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) rotated points (a new array)."""
        return _points(points) @ self.matrix.T


@dataclass(frozen=True, eq=False)
class Translation:
    """Rotated mm -> view mm: ``X = X + t``.

    Parameters
    ----------
    offset : (3,) float64
        mm.
    """

    offset: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) shifted points (a new array)."""
        return _points(points) + np.asarray(self.offset)


@dataclass(frozen=True)
class Orthographic:
    """View mm -> screen ``(x px, y px, depth mm)`` by a scaled orthographic projection.

    ``x = (X_x - c_x) s + o_x``, ``y = (c_y - X_y) s + o_y`` (y down), depth ``-X_z``.

    Parameters
    ----------
    scale : float
        Pixels per millimetre ``s``.
    offset : (2,) float
        Pixel ``o`` at which the view point ``c`` lands.
    centre : (2,) float, optional
        View-frame ``(x, y)`` mm ``c`` (default: the origin, not subtracted).

    Examples
    --------
    >>> Orthographic(2.0, (10.0, 10.0), (1.0, 1.0)).apply(np.array([[2.0, 3.0, 4.0]]))
    array([[12.,  6., -4.]])
    """

    scale: float
    offset: tuple[float, float]
    centre: tuple[float, float] | None = None
    perspective: bool = field(default=False, init=False)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) screen points of view-frame points (n, 3) mm."""
        x = _points(points)
        s, (ox, oy) = self.scale, self.offset
        if self.centre is None:
            return np.column_stack([s * x[:, 0] + ox, -s * x[:, 1] + oy, -x[:, 2]])
        cx, cy = self.centre
        return np.column_stack([(x[:, 0] - cx) * s + ox, (cy - x[:, 1]) * s + oy, -x[:, 2]])


@dataclass(frozen=True)
class Pinhole:
    """View mm -> screen ``(x px, y px, depth mm)`` by a pinhole at the view origin
    looking down ``-z``: ``x = c_x + f X_x / w``, ``y = c_y - f X_y / w``, depth
    ``w = -X_z`` (rasterise with ``perspective=True``).

    Parameters
    ----------
    focal : float
        Focal length, pixels.
    principal_point : (2,) float
        Pixel of the optical axis.

    Examples
    --------
    >>> Pinhole(100.0, (5.0, 5.0)).apply(np.array([[1.0, 1.0, -10.0]]))
    array([[15., -5., 10.]])
    """

    focal: float
    principal_point: tuple[float, float]
    perspective: bool = field(default=True, init=False)

    def pixels(self, x: np.ndarray) -> np.ndarray:
        """(n, 2) pixel positions of view-frame points (n, 3) mm."""
        w = -x[:, 2]
        return np.column_stack(
            [
                self.principal_point[0] + self.focal * x[:, 0] / w,
                self.principal_point[1] - self.focal * x[:, 1] / w,
            ]
        )

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) screen points of view-frame points (n, 3) mm."""
        x = _points(points)
        return np.column_stack([self.pixels(x), -x[:, 2]])

    def back_project(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(n, 3) view-frame points (mm) seen at ``pixels`` (n, 2) at ``depth`` (n,) mm:
        the inverse of :meth:`apply`."""
        px = np.asarray(pixels, dtype=np.float64)
        d = np.asarray(depth, dtype=np.float64)
        x = (px[:, 0] - self.principal_point[0]) * d / self.focal
        y = -((px[:, 1] - self.principal_point[1]) * d / self.focal)
        return np.column_stack([x, y, -d])

    def d_pixels_d_view(self, x: np.ndarray) -> np.ndarray:
        """(n, 2, 3) d(pixel)/d(view-frame point) at view-frame points ``x`` (n, 3)."""
        w = -x[:, 2]
        f = self.focal
        out = np.zeros((len(x), 2, 3))
        out[:, 0, 0] = f / w
        out[:, 0, 2] = f * x[:, 0] / (w * w)
        out[:, 1, 1] = -f / w
        out[:, 1, 2] = -f * x[:, 1] / (w * w)
        return out


Projection = Orthographic | Pinhole


# -- cameras -----------------------------------------------------------------------------
class Camera(Protocol):
    """What a renderer needs from a camera."""

    @property
    def perspective(self) -> bool: ...

    @property
    def rotation(self) -> np.ndarray: ...

    def view(self, points: np.ndarray) -> np.ndarray: ...

    def screen(self, points: np.ndarray) -> np.ndarray: ...

    def project(self, points: np.ndarray) -> np.ndarray: ...

    def view_directions(self, points: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class ViewCamera:
    """A camera as its chain: an optional rotation, an optional translation and a
    projection (module docstring).

    Parameters
    ----------
    rotation : (3, 3) float64 or None
        World-to-view rotation (rows: image right, image up, towards the camera); None
        is the identity (not applied).
    translation : (3,) float64 or None
        mm, added after the rotation; None adds nothing.
    projection : Orthographic or Pinhole

    Examples
    --------
    >>> cam = ViewCamera(None, np.array([0.0, 0.0, -100.0]), Pinhole(50.0, (9.5, 9.5)))
    >>> cam.screen(np.array([[10.0, 0.0, 0.0]]))
    array([[ 14.5,   9.5, 100. ]])
    """

    rotation_matrix: np.ndarray | None
    translation: np.ndarray | None
    projection: Projection

    @property
    def perspective(self) -> bool:
        """Whether the rasteriser interpolates perspective-correctly (a pinhole)."""
        return self.projection.perspective

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) float64 world-to-view rotation."""
        return np.eye(3) if self.rotation_matrix is None else self.rotation_matrix

    def steps(self) -> tuple:
        """The chain's steps, first to last."""
        out = []
        if self.rotation_matrix is not None:
            out.append(Rotation(self.rotation_matrix))
        if self.translation is not None:
            out.append(Translation(self.translation))
        return (*out, self.projection)

    def transform(self) -> Composition:
        """World mm -> screen, as one :class:`~morphable.transforms.Composition`."""
        return compose(*self.steps())

    def view(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) view-frame points (mm) of world points (n, 3) mm."""
        x = _points(points)
        if self.rotation_matrix is not None:
            x = x @ self.rotation_matrix.T
        if self.translation is not None:
            x = x + np.asarray(self.translation)
        return x

    def screen(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) ``(x px, y px, depth mm)`` of world points (n, 3) mm."""
        return self.projection.apply(self.view(points))

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 2) pixel positions of world points (n, 3) mm."""
        return np.ascontiguousarray(self.screen(points)[:, :2])

    def back_project(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(n, 3) world points (mm) seen at ``pixels`` (n, 2) at screen ``depth`` (n,) mm
        (a pinhole camera's inverse)."""
        x = self.projection.back_project(pixels, depth)
        if self.translation is not None:
            x = x - np.asarray(self.translation)
        if self.rotation_matrix is not None:
            x = x @ self.rotation_matrix
        return x

    def view_directions(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) unit vectors from each point towards the camera, view frame."""
        if not self.perspective:
            return np.tile([0.0, 0.0, 1.0], (len(_points(points)), 1))
        x = -self.view(points)
        return x / np.linalg.norm(x, axis=1, keepdims=True)


def look_at(forward, *, up=None, normalise: bool = True) -> np.ndarray:
    """The world-to-view rotation of a camera looking back along ``forward``.

    Rows ``r, u, f``: image right ``r = normalise(hint x f)``, image up ``u = f x r`` and
    ``f`` (from the scene towards the camera), a right-handed frame, so the rasteriser's
    back-face test holds. ``hint`` is ``up`` when given and not parallel to ``f``; else
    the world's +y, or +z where ``|f_y| >= LOOK_AT_PARALLEL`` (looking nearly along y).

    Parameters
    ----------
    forward : (3,) float
        View direction, scene -> camera, world frame (non-zero).
    up : (3,) float, optional
        The direction that should point up in the image (its part orthogonal to ``f``).
    normalise : bool
        Divide ``forward`` by its norm (default). False uses it as given: for a unit
        vector built by trigonometry, whose re-normalisation would move its last bits.

    Returns
    -------
    (3, 3) float64

    Examples
    --------
    >>> look_at((0.0, 0.0, 2.0)).tolist()
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    >>> (look_at((0.0, 1.0, 0.0)) + 0.0).tolist()  # from above: the face's front (+z) is up
    [[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]
    """
    f = np.asarray(forward, dtype=np.float64)
    if f.shape != (3,) or not np.linalg.norm(f) > 0:
        raise ValueError(f"a view direction must be a non-zero (3,) vector, got {forward!r}")
    if normalise:
        f = f / np.linalg.norm(f)
    hint = np.array([0.0, 1.0, 0.0]) if abs(f[1]) < LOOK_AT_PARALLEL else np.array([0.0, 0.0, 1.0])
    if up is not None:
        up = np.asarray(up, dtype=np.float64)
        if np.linalg.norm(np.cross(up, f)) > _UP_PARALLEL * np.linalg.norm(up):
            hint = up
    r = np.cross(hint, f)
    r /= np.linalg.norm(r)
    return np.stack([r, np.cross(f, r), f])


def framed_camera(rotation: np.ndarray, centre, radius: float, size: tuple[int, int]) -> ViewCamera:
    """Orthographic camera that frames a bounding sphere in the image, with a margin.

    World mm -> view mm by ``rotation``; the sphere's ``centre`` lands at the image
    centre ``((w - 1) / 2, (h - 1) / 2)`` px and its ``radius`` fills
    ``(1 - 2 FRAMING_MARGIN) min(w, h) / 2`` px.

    Parameters
    ----------
    rotation : (3, 3) float64
        :func:`look_at` of the view.
    centre : (3,) float
        World mm.
    radius : float
        mm, > 0.
    size : (width, height)
        Pixels.
    """
    w, h = size
    c = rotation @ np.asarray(centre, dtype=np.float64)
    scale = (1.0 - 2 * FRAMING_MARGIN) * min(w, h) / (2.0 * radius)
    projection = Orthographic(scale, ((w - 1) / 2.0, (h - 1) / 2.0), (c[0], c[1]))
    return ViewCamera(rotation, None, projection)


def orbit_direction(yaw: float, pitch: float) -> tuple[float, float, float]:
    """View direction (scene -> camera) of an orbit: ``yaw`` about +y (degrees, towards
    +x), ``pitch`` from above (degrees): ``(sin yaw cos pitch, sin pitch, cos yaw cos pitch)``.

    Examples
    --------
    >>> orbit_direction(0.0, 0.0)
    (0.0, 0.0, 1.0)
    """
    y, p = np.radians(yaw), np.radians(pitch)
    return (
        float(np.sin(y) * np.cos(p)),
        float(np.sin(p)),
        float(np.cos(y) * np.cos(p)),
    )


def orbit_camera(
    yaw: float, pitch: float, centre, radius: float, size: tuple[int, int]
) -> ViewCamera:
    """:func:`framed_camera` looking along :func:`orbit_direction` at a bounding sphere."""
    return framed_camera(look_at(orbit_direction(yaw, pitch)), centre, radius, size)


@dataclass(frozen=True, eq=False)
class Fitted:
    """:func:`fit_camera`'s camera and the image size it chose."""

    camera: ViewCamera
    width: int
    height: int


def fit_camera(
    rotation: np.ndarray,
    points: np.ndarray,
    *,
    size: int,
    margin: float,
    used: np.ndarray | None = None,
) -> Fitted:
    """Orthographic camera whose image holds ``points``' extent across the view.

    The larger of the extents along the image axes spans ``size - 2 margin`` pixels;
    the top-left of the extent (smallest ``r``, largest ``u``) lands at pixel
    ``(margin, margin)``, and the image is as large as the extent needs.

    Parameters
    ----------
    rotation : (3, 3) float64
        :func:`look_at` of the view.
    points : (n, 3) float
        World mm.
    size : int
        Pixels along the longer side, margin included.
    margin : float
        Pixels.
    used : (k,) int, optional
        The points that must be seen (default: all).

    Raises
    ------
    ValueError
        Zero extent across the view.
    """
    cam = _points(points) @ rotation.T
    if used is not None:
        cam = cam[used]
    lo = cam.min(axis=0)
    hi = cam.max(axis=0)
    extent = hi[:2] - lo[:2]
    if not np.all(extent > 0):
        raise ValueError("mesh has zero extent across the view")
    scale = (size - 2.0 * margin) / float(extent.max())
    width = int(np.ceil(extent[0] * scale + 2.0 * margin))
    height = int(np.ceil(extent[1] * scale + 2.0 * margin))
    projection = Orthographic(float(scale), (margin, margin), (lo[0], hi[1]))
    return Fitted(ViewCamera(rotation, None, projection), width, height)


@dataclass(frozen=True)
class OrthographicCamera:
    """Scaled orthographic (weak-perspective) camera.

    ``X = R p`` (view frame, mm); pixel ``u = s X_x + t_x``, ``v = -s X_y + t_y``;
    screen depth ``-X_z`` mm.

    Parameters
    ----------
    angles : (3,) float
        ``(pitch, yaw, roll)`` radians.
    scale : float
        Pixels per millimetre, > 0.
    translation : (2,) float
        Pixel position of the model origin.

    Examples
    --------
    >>> cam = OrthographicCamera((0.0, 0.0, 0.0), 2.0, (320.0, 240.0))
    >>> cam.project(np.array([[10.0, 10.0, 5.0]]))
    array([[340., 220.]])
    """

    angles: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 1.0
    translation: tuple[float, float] = (0.0, 0.0)
    perspective: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        angles = tuple(float(a) for a in np.asarray(self.angles, dtype=np.float64).reshape(3))
        t = tuple(float(a) for a in np.asarray(self.translation, dtype=np.float64).reshape(2))
        if not (np.isfinite(angles).all() and np.isfinite(t).all()):
            raise ValueError("camera angles and translation must be finite")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"scale must be positive and finite, got {self.scale}")
        object.__setattr__(self, "angles", angles)
        object.__setattr__(self, "translation", t)
        object.__setattr__(self, "scale", float(self.scale))

    @property
    def params(self) -> np.ndarray:
        """(6,) float64: ``pitch, yaw, roll, scale, t_x, t_y``."""
        return np.array([*self.angles, self.scale, *self.translation])

    def with_params(self, params: np.ndarray) -> OrthographicCamera:
        """The camera with new :attr:`params`."""
        p = np.asarray(params, dtype=np.float64)
        return OrthographicCamera(tuple(p[:3]), float(p[3]), tuple(p[4:6]))

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) float64 model-to-view rotation."""
        return euler_to_rotation(*self.angles)

    @property
    def projection(self) -> Orthographic:
        """The last step of the chain: view mm -> screen."""
        return Orthographic(self.scale, self.translation)

    def as_view_camera(self) -> ViewCamera:
        """The chain: :class:`Rotation` ``R``, then :attr:`projection`."""
        return ViewCamera(self.rotation, None, self.projection)

    def view(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) view-frame points ``R p`` (mm)."""
        return _points(points) @ self.rotation.T

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 2) pixel positions ``(x, y)`` of model-frame points ``(n, 3)`` mm."""
        return np.ascontiguousarray(self.screen(points)[:, :2])

    def screen(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) ``(x px, y px, depth mm)`` for the rasteriser (``perspective=False``)."""
        return self.projection.apply(self.view(points))

    def jacobian_params(self, points: np.ndarray) -> np.ndarray:
        """(n, 2, 6) float64: d(pixel)/d(:attr:`params`)."""
        p = _points(points)
        d = rotation_derivatives(*self.angles)
        x = p @ self.rotation.T
        out = np.zeros((len(p), 2, 6))
        for k in range(3):
            dx = p @ d[k].T
            out[:, 0, k] = self.scale * dx[:, 0]
            out[:, 1, k] = -self.scale * dx[:, 1]
        out[:, 0, 3] = x[:, 0]
        out[:, 1, 3] = -x[:, 1]
        out[:, 0, 4] = 1.0
        out[:, 1, 5] = 1.0
        return out

    def jacobian_points(self, points: np.ndarray) -> np.ndarray:
        """(n, 2, 3) float64: d(pixel)/d(model-frame point), pixels per mm."""
        r = self.rotation
        rows = np.stack([self.scale * r[0], -self.scale * r[1]])
        return np.broadcast_to(rows, (len(_points(points)), 2, 3)).copy()

    def view_directions(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) unit vectors from each point towards the camera, view frame (+z)."""
        return np.tile([0.0, 0.0, 1.0], (len(_points(points)), 1))

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {
            "kind": "orthographic",
            "pitch": self.angles[0],
            "yaw": self.angles[1],
            "roll": self.angles[2],
            "scale_px_per_mm": self.scale,
            "translation_px": list(self.translation),
        }


@dataclass(frozen=True)
class PerspectiveCamera:
    """Pinhole camera at the view-frame origin looking down ``-z``.

    ``X = R p + t`` (mm); pixel ``u = c_x + f X_x / (-X_z)``, ``v = c_y - f X_y / (-X_z)``;
    screen depth ``-X_z`` mm (rasterise with ``perspective=True``).

    Parameters
    ----------
    angles : (3,) float
        ``(pitch, yaw, roll)`` radians.
    translation : (3,) float
        mm; ``t_z < 0`` puts the model in front of the camera.
    focal : float
        Focal length in pixels (fixed, not a pose parameter).
    principal_point : (2,) float
        Pixel position of the optical axis.

    Examples
    --------
    >>> cam = PerspectiveCamera((0.0, 0.0, 0.0), (0.0, 0.0, -500.0), 1000.0, (320.0, 240.0))
    >>> cam.project(np.array([[50.0, 50.0, 0.0]]))
    array([[420., 140.]])
    """

    angles: tuple[float, float, float] = (0.0, 0.0, 0.0)
    translation: tuple[float, float, float] = (0.0, 0.0, -1000.0)
    focal: float = 1000.0
    principal_point: tuple[float, float] = (0.0, 0.0)
    perspective: bool = field(default=True, init=False)

    def __post_init__(self) -> None:
        angles = tuple(float(a) for a in np.asarray(self.angles, dtype=np.float64).reshape(3))
        t = tuple(float(a) for a in np.asarray(self.translation, dtype=np.float64).reshape(3))
        c = tuple(float(a) for a in np.asarray(self.principal_point, dtype=np.float64).reshape(2))
        if not (np.isfinite(angles).all() and np.isfinite(t).all() and np.isfinite(c).all()):
            raise ValueError("camera angles, translation and principal point must be finite")
        if not (np.isfinite(self.focal) and self.focal > 0):
            raise ValueError(f"focal must be positive and finite, got {self.focal}")
        object.__setattr__(self, "angles", angles)
        object.__setattr__(self, "translation", t)
        object.__setattr__(self, "principal_point", c)
        object.__setattr__(self, "focal", float(self.focal))

    @property
    def params(self) -> np.ndarray:
        """(6,) float64: ``pitch, yaw, roll, t_x, t_y, t_z``."""
        return np.array([*self.angles, *self.translation])

    def with_params(self, params: np.ndarray) -> PerspectiveCamera:
        """The camera with new :attr:`params` (focal and principal point kept)."""
        p = np.asarray(params, dtype=np.float64)
        return PerspectiveCamera(tuple(p[:3]), tuple(p[3:6]), self.focal, self.principal_point)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) float64 model-to-view rotation."""
        return euler_to_rotation(*self.angles)

    @property
    def projection(self) -> Pinhole:
        """The last step of the chain: view mm -> screen."""
        return Pinhole(self.focal, self.principal_point)

    def as_view_camera(self) -> ViewCamera:
        """The chain: :class:`Rotation` ``R``, :class:`Translation` ``t``, :attr:`projection`."""
        return ViewCamera(self.rotation, np.asarray(self.translation), self.projection)

    def view(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) view-frame points ``R p + t`` (mm)."""
        return _points(points) @ self.rotation.T + np.asarray(self.translation)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 2) pixel positions of model-frame points ``(n, 3)`` mm."""
        return self.projection.pixels(self.view(points))

    def screen(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) ``(x px, y px, depth mm)`` for the rasteriser (``perspective=True``)."""
        return self.projection.apply(self.view(points))

    def _d_pixels_d_view(self, x: np.ndarray) -> np.ndarray:
        return self.projection.d_pixels_d_view(x)

    def jacobian_params(self, points: np.ndarray) -> np.ndarray:
        """(n, 2, 6) float64: d(pixel)/d(:attr:`params`)."""
        p = _points(points)
        x = self.view(p)
        dpx = self._d_pixels_d_view(x)  # (n, 2, 3)
        d = rotation_derivatives(*self.angles)
        out = np.zeros((len(p), 2, 6))
        for k in range(3):
            out[:, :, k] = np.einsum("nij,nj->ni", dpx, p @ d[k].T)
        out[:, :, 3:6] = dpx
        return out

    def jacobian_points(self, points: np.ndarray) -> np.ndarray:
        """(n, 2, 3) float64: d(pixel)/d(model-frame point), pixels per mm."""
        p = _points(points)
        return self._d_pixels_d_view(self.view(p)) @ self.rotation

    def view_directions(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) unit vectors from each point towards the camera centre, view frame."""
        x = -self.view(points)
        return x / np.linalg.norm(x, axis=1, keepdims=True)

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {
            "kind": "perspective",
            "pitch": self.angles[0],
            "yaw": self.angles[1],
            "roll": self.angles[2],
            "translation_mm": list(self.translation),
            "focal_px": self.focal,
            "principal_point_px": list(self.principal_point),
        }


def camera_from_dict(data: dict) -> OrthographicCamera | PerspectiveCamera:
    """Inverse of ``to_dict`` (``ValueError`` for an unknown kind)."""
    kind = data.get("kind")
    angles = (data["pitch"], data["yaw"], data["roll"])
    if kind == "orthographic":
        return OrthographicCamera(angles, data["scale_px_per_mm"], data["translation_px"])
    if kind == "perspective":
        return PerspectiveCamera(
            angles, data["translation_mm"], data["focal_px"], data["principal_point_px"]
        )
    raise ValueError(f"unknown camera kind {kind!r}")

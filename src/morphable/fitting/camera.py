"""Cameras for fitting a model to a photograph: scaled orthographic and pinhole perspective.

Frames (:mod:`morphable.geometry.conventions`)
    *Model frame*: mm, x to the subject's left ear, y up, z towards the viewer.
    *View frame*: the model frame rotated by ``R = Rz(roll) Ry(yaw) Rx(pitch)``
    (:func:`~morphable.transforms.rotation.euler_to_rotation`) and, for the pinhole
    camera, translated: ``X = R p (+ t)``. x right, y up, z towards the camera.
    *Image*: pixels, x right, y down, pixel centres at integers; so the image y is the
    view y flipped.

Both cameras are frozen values with six pose parameters (:attr:`params`), analytic
Jacobians of the pixel positions with respect to those parameters and to the points
(for Gauss–Newton / Levenberg–Marquardt fitting, thesis 7.2.1), and a ``screen``
mapping ``(x px, y px, depth)`` for :func:`morphable.raster.rasterise` (depth grows away
from the camera).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from morphable.transforms.rotation import euler_to_rotation, rotation_derivatives

__all__ = [
    "Camera",
    "OrthographicCamera",
    "PerspectiveCamera",
    "rotation_derivatives",
]


def _points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {p.shape}")
    return p


class Camera(Protocol):
    """What the fitting stages need from a camera (six pose parameters)."""

    perspective: bool

    @property
    def params(self) -> np.ndarray: ...

    def with_params(self, params: np.ndarray) -> Camera: ...

    @property
    def rotation(self) -> np.ndarray: ...

    def view(self, points: np.ndarray) -> np.ndarray: ...

    def project(self, points: np.ndarray) -> np.ndarray: ...

    def screen(self, points: np.ndarray) -> np.ndarray: ...

    def jacobian_params(self, points: np.ndarray) -> np.ndarray: ...

    def jacobian_points(self, points: np.ndarray) -> np.ndarray: ...

    def view_directions(self, points: np.ndarray) -> np.ndarray: ...

    def to_dict(self) -> dict: ...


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

    def view(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) view-frame points ``R p`` (mm)."""
        return _points(points) @ self.rotation.T

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 2) pixel positions ``(x, y)`` of model-frame points ``(n, 3)`` mm."""
        x = self.view(points)
        return np.column_stack(
            [
                self.scale * x[:, 0] + self.translation[0],
                -self.scale * x[:, 1] + self.translation[1],
            ]
        )

    def screen(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) ``(x px, y px, depth mm)`` for the rasteriser (``perspective=False``)."""
        x = self.view(points)
        return np.column_stack(
            [
                self.scale * x[:, 0] + self.translation[0],
                -self.scale * x[:, 1] + self.translation[1],
                -x[:, 2],
            ]
        )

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

    def view(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) view-frame points ``R p + t`` (mm)."""
        return _points(points) @ self.rotation.T + np.asarray(self.translation)

    def _pixels(self, x: np.ndarray) -> np.ndarray:
        w = -x[:, 2]
        return np.column_stack(
            [
                self.principal_point[0] + self.focal * x[:, 0] / w,
                self.principal_point[1] - self.focal * x[:, 1] / w,
            ]
        )

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 2) pixel positions of model-frame points ``(n, 3)`` mm."""
        return self._pixels(self.view(points))

    def screen(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) ``(x px, y px, depth mm)`` for the rasteriser (``perspective=True``)."""
        x = self.view(points)
        return np.column_stack([self._pixels(x), -x[:, 2]])

    def _d_pixels_d_view(self, x: np.ndarray) -> np.ndarray:
        w = -x[:, 2]
        f = self.focal
        out = np.zeros((len(x), 2, 3))
        out[:, 0, 0] = f / w
        out[:, 0, 2] = f * x[:, 0] / (w * w)
        out[:, 1, 1] = -f / w
        out[:, 1, 2] = -f * x[:, 1] / (w * w)
        return out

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


__all__ += ["camera_from_dict"]

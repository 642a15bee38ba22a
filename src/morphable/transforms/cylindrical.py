"""Cylindrical unwrapping of a head about a vertical axis (thesis 5.2, eqs. 5.22–5.23)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.transforms.base import as_points

__all__ = ["CylindricalRewrap", "CylindricalUnwrap"]


@dataclass(frozen=True, eq=False)
class CylindricalUnwrap:
    """Map the canonical frame ``(x, y, z)`` to the flattened frame ``(u, v, rho)``.

    With the cylinder axis parallel to y through ``(x, z) = centre_xz``::

        x_c, z_c = x - centre_x, z - centre_z
        theta = atan2(x_c, z_c)        # 0 straight ahead (+z), positive towards +x
        u     = radius * theta         # arc length on the fitted cylinder, mm
        v     = y                      # height, mm, unchanged
        rho   = sqrt(x_c^2 + z_c^2)    # radial distance from the axis, mm (depth)

    ``theta`` lies in ``(-pi, pi]``: the cut (discontinuity) is the half-plane
    ``x_c = 0, z_c < 0`` straight behind the head, where ``theta = +pi``. ``(u, v)`` is then
    laid out like a frontal view (u to the subject's left, v up), in millimetres, so 2D
    warps in this space work in mm. A point on the axis (``rho = 0``) gets ``theta = 0``.

    This differs from thesis eq. 5.23 in three documented ways: theta is scaled by the
    fitted radius ``r_0`` (mm, not radians), the sign is fixed by ``atan2`` (thesis
    ``-atan(z_c / x_c)`` is ambiguous by quadrant), and depth is ``rho`` itself rather
    than ``rho - r_0`` (the inverse is simpler; subtract ``radius`` for the thesis value).

    Parameters
    ----------
    centre_xz : (2,) float64
        Axis position ``(x, z)``, mm, canonical frame.
    radius : float
        Fitted cylinder radius ``r_0`` > 0, mm.

    Examples
    --------
    >>> unwrap = CylindricalUnwrap([0.0, 0.0], 100.0)
    >>> unwrap.apply(np.array([[0.0, 5.0, 100.0], [100.0, 5.0, 0.0]])).round(6)
    array([[  0.      ,   5.      , 100.      ],
           [157.079633,   5.      , 100.      ]])
    """

    centre_xz: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        centre = np.array(self.centre_xz, dtype=np.float64)
        if centre.shape != (2,) or not np.isfinite(centre).all():
            raise ValueError(f"centre_xz must be a finite (2,) vector, got {self.centre_xz}")
        radius = float(self.radius)
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"radius must be positive and finite, got {self.radius}")
        centre.flags.writeable = False
        object.__setattr__(self, "centre_xz", centre)
        object.__setattr__(self, "radius", radius)

    def theta(self, points: np.ndarray) -> np.ndarray:
        """Angle ``theta`` in ``(-pi, pi]`` (radians) of ``(n, 3)`` canonical points."""
        points = as_points(points, "points", dims=(3,))
        return self._theta(points[:, 0] - self.centre_xz[0], points[:, 2] - self.centre_xz[1])

    @staticmethod
    def _theta(xc: np.ndarray, zc: np.ndarray) -> np.ndarray:
        theta = np.arctan2(xc, zc)
        return np.where(theta <= -np.pi, np.pi, theta)  # atan2(-0.0, z<0) = -pi -> +pi

    def apply(self, points: np.ndarray) -> np.ndarray:
        """``(n, 3)`` canonical mm -> ``(n, 3)`` flattened ``(u, v, rho)`` mm."""
        points = as_points(points, "points", dims=(3,))
        xc = points[:, 0] - self.centre_xz[0]
        zc = points[:, 2] - self.centre_xz[1]
        theta = self._theta(xc, zc)
        return np.stack([self.radius * theta, points[:, 1], np.hypot(xc, zc)], axis=1)

    def inverse(self) -> CylindricalRewrap:
        """The map back from ``(u, v, rho)`` to ``(x, y, z)``."""
        return CylindricalRewrap(self)

    def to_dict(self) -> dict:
        """JSON-able record ``{"type", "centre_xz", "radius"}``."""
        return {
            "type": "cylindrical_unwrap",
            "centre_xz": self.centre_xz.tolist(),
            "radius": self.radius,
        }

    @classmethod
    def from_dict(cls, data: dict) -> CylindricalUnwrap:
        """From :meth:`to_dict` output."""
        if data.get("type") != "cylindrical_unwrap":
            raise ValueError(f"not a cylindrical unwrap record: type={data.get('type')!r}")
        return cls(np.array(data["centre_xz"]), data["radius"])


@dataclass(frozen=True)
class CylindricalRewrap:
    """Inverse of :class:`CylindricalUnwrap`: ``(u, v, rho)`` mm -> ``(x, y, z)`` mm.

    ``x = centre_x + rho sin(u / r_0)``, ``y = v``, ``z = centre_z + rho cos(u / r_0)``;
    any ``u`` is accepted (angles beyond the cut wrap round).
    """

    unwrap: CylindricalUnwrap

    def apply(self, points: np.ndarray) -> np.ndarray:
        """``(n, 3)`` flattened ``(u, v, rho)`` -> ``(n, 3)`` canonical ``(x, y, z)``."""
        points = as_points(points, "points", dims=(3,))
        theta = points[:, 0] / self.unwrap.radius
        rho = points[:, 2]
        cx, cz = self.unwrap.centre_xz
        return np.stack([cx + rho * np.sin(theta), points[:, 1], cz + rho * np.cos(theta)], axis=1)

    def inverse(self) -> CylindricalUnwrap:
        """The forward unwrap."""
        return self.unwrap

"""Lighting for analysis-by-synthesis fitting (thesis 7.2.1's "lighting model").

Two models of the colour a camera sees at a surface point with albedo ``a`` (linear RGB
in [0, 1]) and unit normal ``n`` (view frame, :mod:`morphable.fitting.camera`):

* :class:`SHLighting` — spherical harmonics up to order 2 (Ramamoorthi & Hanrahan 2001,
  "An efficient representation for irradiance environment maps"): per colour channel
  ``c``, ``colour_c = a_c * sum_k L[c, k] Y_k(n)`` with the 9 real SH basis functions
  :func:`sh_basis`. Linear in ``L`` (27 numbers), so :func:`estimate_sh` is a linear
  least-squares solve.
* :class:`PhongLighting` — ambient plus one directional light, Lambertian diffuse plus
  a Phong specular lobe: ``a * (ambient + diffuse max(0, n.l)) + ks max(0, r.v)^shininess``.

:func:`shade` evaluates either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

__all__ = [
    "SH_COEFFICIENTS",
    "SHLighting",
    "PhongLighting",
    "sh_basis",
    "shade",
    "estimate_sh",
    "estimate_phong",
    "sh_from_directional",
]

#: number of SH basis functions up to order 2
SH_COEFFICIENTS = 9
# normalisation constants of the real SH basis (order 0, 1, 2)
_C0 = 0.5 * np.sqrt(1.0 / np.pi)  # 0.282095
_C1 = np.sqrt(3.0 / (4.0 * np.pi))  # 0.488603
_C2 = 0.5 * np.sqrt(15.0 / np.pi)  # 1.092548
_C20 = 0.25 * np.sqrt(5.0 / np.pi)  # 0.315392
_C22 = 0.25 * np.sqrt(15.0 / np.pi)  # 0.546274
#: clamped-cosine kernel per band (Ramamoorthi & Hanrahan's A_l: pi, 2 pi / 3, pi / 4)
_COSINE_BANDS = np.pi * np.array([1.0, 2 / 3, 2 / 3, 2 / 3, 0.25, 0.25, 0.25, 0.25, 0.25])


def _unit_rows(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {a.shape}")
    return a


def sh_basis(normals: np.ndarray) -> np.ndarray:
    """(n, 9) float64 real spherical harmonics up to order 2 at unit ``normals`` (n, 3).

    Order: ``Y00, Y1-1 (y), Y10 (z), Y11 (x), Y2-2 (xy), Y2-1 (yz), Y20 (3z^2-1),
    Y21 (xz), Y22 (x^2-y^2)``, orthonormal on the sphere.

    Examples
    --------
    >>> y = sh_basis(np.array([[0.0, 0.0, 1.0]]))
    >>> np.round(y, 4)[0, :4].tolist()
    [0.2821, 0.0, 0.4886, 0.0]
    """
    n = _unit_rows(normals, "normals")
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    return np.column_stack(
        [
            np.full(len(n), _C0),
            _C1 * y,
            _C1 * z,
            _C1 * x,
            _C2 * x * y,
            _C2 * y * z,
            _C20 * (3.0 * z * z - 1.0),
            _C2 * x * z,
            _C22 * (x * x - y * y),
        ]
    )


@dataclass(frozen=True, eq=False)
class SHLighting:
    """Order-2 spherical-harmonics lighting, 9 coefficients per RGB channel.

    Parameters
    ----------
    coefficients : (3, 9) float64
        ``L[c, k]``; the irradiance of channel ``c`` at normal ``n`` is
        ``sum_k L[c, k] Y_k(n)`` (a multiplier of the albedo: 1 is unlit albedo).
    """

    coefficients: np.ndarray

    def __post_init__(self) -> None:
        c = np.array(self.coefficients, dtype=np.float64, copy=True)
        if c.shape != (3, SH_COEFFICIENTS) or not np.isfinite(c).all():
            raise ValueError(f"SH coefficients must be a finite (3, 9) array, got {c.shape}")
        c.flags.writeable = False
        object.__setattr__(self, "coefficients", c)

    @classmethod
    def ambient(cls, level: float = 1.0) -> SHLighting:
        """Uniform light: irradiance ``level`` at every normal."""
        c = np.zeros((3, SH_COEFFICIENTS))
        c[:, 0] = level / _C0
        return cls(c)

    @property
    def params(self) -> np.ndarray:
        """(27,) float64, channel-major."""
        return self.coefficients.reshape(-1).copy()

    def with_params(self, params: np.ndarray) -> SHLighting:
        """The lighting with new :attr:`params`."""
        return SHLighting(np.asarray(params, dtype=np.float64).reshape(3, SH_COEFFICIENTS))

    def irradiance(self, normals: np.ndarray) -> np.ndarray:
        """(n, 3) per-channel albedo multiplier at unit ``normals`` (view frame)."""
        return sh_basis(normals) @ self.coefficients.T

    def shade(self, albedo: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """(n, 3) colour ``albedo * irradiance``."""
        return _unit_rows(albedo, "albedo") * self.irradiance(normals)

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {"kind": "sh", "coefficients": self.coefficients.tolist()}


@dataclass(frozen=True, eq=False)
class PhongLighting:
    """Ambient plus directional light with Lambert diffuse and Phong specular terms.

    Parameters
    ----------
    ambient, diffuse : (3,) float64
        RGB multipliers of the albedo.
    direction : (3,) float64
        Unit vector towards the light, view frame (normalised on construction).
    specular : float
        Specular intensity ``ks`` (added equally to all channels).
    shininess : float
        Phong exponent, > 0.
    """

    ambient: np.ndarray
    diffuse: np.ndarray
    direction: np.ndarray
    specular: float = 0.0
    shininess: float = 20.0

    def __post_init__(self) -> None:
        for name in ("ambient", "diffuse", "direction"):
            a = np.array(getattr(self, name), dtype=np.float64, copy=True).reshape(-1)
            if a.shape != (3,) or not np.isfinite(a).all():
                raise ValueError(f"{name} must be a finite (3,) vector")
            if name == "direction":
                norm = np.linalg.norm(a)
                if norm == 0:
                    raise ValueError("direction must be non-zero")
                a = a / norm
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        if not self.shininess > 0:
            raise ValueError(f"shininess must be positive, got {self.shininess}")
        object.__setattr__(self, "specular", float(self.specular))
        object.__setattr__(self, "shininess", float(self.shininess))

    def shade(
        self, albedo: np.ndarray, normals: np.ndarray, view_directions: np.ndarray | None = None
    ) -> np.ndarray:
        """(n, 3) colour; ``view_directions`` (n, 3) towards the camera, default ``+z``."""
        a = _unit_rows(albedo, "albedo")
        n = _unit_rows(normals, "normals")
        v = np.array([0.0, 0.0, 1.0]) if view_directions is None else view_directions
        cos = n @ self.direction
        lambert = np.maximum(cos, 0.0)
        out = a * (self.ambient + lambert[:, None] * self.diffuse)
        if self.specular:
            r = 2.0 * cos[:, None] * n - self.direction
            rv = np.maximum(np.sum(r * v, axis=-1), 0.0) * (cos > 0)
            out = out + (self.specular * rv**self.shininess)[:, None]
        return out

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {
            "kind": "phong",
            "ambient": self.ambient.tolist(),
            "diffuse": self.diffuse.tolist(),
            "direction": self.direction.tolist(),
            "specular": self.specular,
            "shininess": self.shininess,
        }


Lighting = SHLighting | PhongLighting


def shade(
    albedo: np.ndarray,
    normals: np.ndarray,
    lighting: Lighting,
    *,
    view_directions: np.ndarray | None = None,
) -> np.ndarray:
    """(n, 3) shaded colour of ``albedo`` (n, 3) at unit ``normals`` (n, 3), view frame.

    Examples
    --------
    >>> albedo = np.full((2, 3), 0.5)
    >>> normals = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    >>> shade(albedo, normals, SHLighting.ambient(2.0)).tolist()
    [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]
    """
    if isinstance(lighting, SHLighting):
        return lighting.shade(albedo, normals)
    return lighting.shade(albedo, normals, view_directions)


def sh_from_directional(
    ambient: np.ndarray, diffuse: np.ndarray, direction: np.ndarray
) -> SHLighting:
    """SH approximation of ``ambient + diffuse * max(0, n . direction)`` (per channel).

    The clamped cosine projected on order 2 (Ramamoorthi & Hanrahan 2001, eq. 8), whose
    error is a few percent of the peak.
    """
    d = np.asarray(direction, dtype=np.float64).reshape(1, 3)
    d = d / np.linalg.norm(d)
    y = sh_basis(d)[0] * _COSINE_BANDS
    coefficients = np.outer(np.asarray(diffuse, dtype=np.float64).reshape(3), y)
    coefficients[:, 0] += np.asarray(ambient, dtype=np.float64).reshape(3) / _C0
    return SHLighting(coefficients)


def _observation(albedo, normals, observed, weights):
    a = _unit_rows(albedo, "albedo")
    n = _unit_rows(normals, "normals")
    o = _unit_rows(observed, "observed")
    if not (len(a) == len(n) == len(o)):
        raise ValueError("albedo, normals and observed must have the same length")
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(a),):
        raise ValueError(f"weights must have shape ({len(a)},)")
    return a, n, o, w


def estimate_sh(
    albedo: np.ndarray,
    normals: np.ndarray,
    observed: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    regularisation: float = 1e-6,
) -> SHLighting:
    """Least-squares SH lighting that best maps ``albedo`` to ``observed`` colours.

    Per channel ``c``: minimise ``sum_i w_i (a_ic sum_k L_ck Y_k(n_i) - o_ic)^2 +
    regularisation |L_c|^2`` — a 9x9 linear solve (float64).

    Parameters
    ----------
    albedo, normals, observed : (n, 3) float64
        Linear RGB albedo, unit normals (view frame) and observed RGB in [0, 1].
    weights : (n,) float64, optional
        Per-point weights (e.g. visibility), default 1.
    regularisation : float
        Tikhonov weight (keeps the solve defined for few or degenerate normals).

    Returns
    -------
    SHLighting
    """
    a, n, o, w = _observation(albedo, normals, observed, weights)
    y = sh_basis(n)
    out = np.zeros((3, SH_COEFFICIENTS))
    for c in range(3):
        design = a[:, c : c + 1] * y
        lhs = design.T @ (design * w[:, None]) + regularisation * np.eye(SH_COEFFICIENTS)
        out[c] = np.linalg.solve(lhs, design.T @ (w * o[:, c]))
    return SHLighting(out)


def estimate_phong(
    albedo: np.ndarray,
    normals: np.ndarray,
    observed: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    view_directions: np.ndarray | None = None,
    initial: PhongLighting | None = None,
    fit_specular: bool = True,
) -> PhongLighting:
    """Non-linear least-squares Phong lighting (trust-region, ``scipy.optimize``).

    Parameters are the ambient and diffuse RGB, the light direction (two angles) and,
    with ``fit_specular``, the specular intensity (the shininess stays at its initial
    value). Same inputs as :func:`estimate_sh`.
    """
    a, n, o, w = _observation(albedo, normals, observed, weights)
    init = initial or PhongLighting(
        np.full(3, 0.5), np.full(3, 0.5), np.array([0.0, 0.0, 1.0]), 0.0
    )
    d = init.direction
    theta0 = [np.arccos(np.clip(d[1], -1, 1)), np.arctan2(d[0], d[2])]
    sw = np.sqrt(w)[:, None]

    def unpack(x):
        theta, phi = x[6], x[7]
        direction = np.array(
            [np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)]
        )
        ks = x[8] if fit_specular else init.specular
        return PhongLighting(x[:3], x[3:6], direction, ks, init.shininess)

    def residual(x):
        return ((unpack(x).shade(a, n, view_directions) - o) * sw).ravel()

    x0 = np.concatenate([init.ambient, init.diffuse, theta0, [init.specular]])
    result = least_squares(residual, x0 if fit_specular else x0[:8].copy(), method="trf")
    x = result.x if fit_specular else np.append(result.x, init.specular)
    return unpack(x)

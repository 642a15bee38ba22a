"""Lighting: every model of the colour a camera sees, in one place.

Normals and light directions are in the camera's view frame (x right, y up, z towards
the camera; :mod:`morphable.imaging.camera`) unless a function says otherwise; colours
are linear RGB in [0, 1].

Shaded at the vertices (Gouraud; :func:`morphable.imaging.render.render` interpolates
the shaded colours), for analysis-by-synthesis fitting (thesis 7.2.1's "lighting model"),
the colour at a surface point with albedo ``a`` and unit normal ``n``:

* :class:`SHLighting` — spherical harmonics up to order 2 (Ramamoorthi & Hanrahan 2001,
  "An efficient representation for irradiance environment maps"): per colour channel
  ``c``, ``colour_c = a_c * sum_k L[c, k] Y_k(n)`` with the 9 real SH basis functions
  :func:`sh_basis`. Linear in ``L`` (27 numbers), so :func:`estimate_sh` is a linear
  least-squares solve.
* :class:`PhongLighting` — ambient plus one directional light, Lambertian diffuse plus
  a Phong specular lobe: ``a * (ambient + diffuse max(0, n.l)) + ks max(0, r.v)^shininess``.

:func:`shade` evaluates either.

Shaded at the pixels (per-pixel interpolated normals):

* :class:`BlinnPhongLight` — a directional light fixed to the camera with Blinn-Phong
  terms, for figures and the server's views;
* :class:`HeadLight` — Lambert from the view direction, for untextured landmark renders.

The synthetic scanner's photograph: :func:`shadow_fraction` (a directional light's shadow
map) and :func:`sky_irradiance` (an environment light's occlusion from
:func:`sky_directions`' shadow maps).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from morphable.imaging.camera import look_at
from morphable.raster import rasterise

__all__ = [
    "BlinnPhongLight",
    "HeadLight",
    "VERTEX_LIGHTING",
    "shadow_fraction",
    "sky_directions",
    "sky_irradiance",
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
#: the lightings :func:`morphable.imaging.render.render` evaluates at the vertices
VERTEX_LIGHTING = (SHLighting, PhongLighting)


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


# -- per-pixel lights of figures and renders ----------------------------------------------
@dataclass(frozen=True)
class BlinnPhongLight:
    """A directional light fixed to the camera, Blinn-Phong coefficients.

    ``rgb = albedo (ambient + diffuse max(n.l, 0)) + specular max(n.h, 0)^shininess``
    (the highlight only where ``n.l > 0``), ``h = normalise(l + z)``, ``z`` towards the
    viewer.

    Attributes
    ----------
    direction : (3,) float
        Towards the light, view frame: default from the upper left front.
    ambient, diffuse, specular : float
        Weights, on [0, 1] RGB.
    shininess : float
        Blinn-Phong exponent.
    """

    direction: tuple[float, float, float] = (-0.35, 0.45, 0.82)
    ambient: float = 0.3
    diffuse: float = 0.7
    specular: float = 0.08
    shininess: float = 20.0

    def shade(self, albedo: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """(p, 3) colour of ``albedo`` (p, 3) at unit view-frame ``normals`` (p, 3)."""
        to_light = np.asarray(self.direction, dtype=np.float64)
        to_light = to_light / np.linalg.norm(to_light)
        half = to_light + np.array([0.0, 0.0, 1.0])
        half /= np.linalg.norm(half)
        lambert = np.clip(normals @ to_light, 0.0, None)
        spec = np.clip(normals @ half, 0.0, None) ** self.shininess * (lambert > 0)
        shaded = albedo * (self.ambient + self.diffuse * lambert)[:, None]
        return shaded + self.specular * spec[:, None]


@dataclass(frozen=True)
class HeadLight:
    """Lambert shading from the view direction: ``colour (ambient + diffuse cos)``.

    ``cos = max(n . f, 0) / |n|`` with ``n`` an (interpolated, not normalised) world-frame
    normal and ``f`` the direction towards the camera, world frame.
    """

    ambient: float = 0.25
    diffuse: float = 0.75

    def shade(self, colour: np.ndarray, normals: np.ndarray, forward: np.ndarray) -> np.ndarray:
        """(p, 3) shaded ``colour`` (p, 3) at world-frame ``normals`` (p, 3)."""
        lambert = np.clip(normals @ forward, 0.0, None) / np.maximum(
            np.linalg.norm(normals, axis=1), 1e-12
        )
        return colour * (self.ambient + self.diffuse * lambert)[:, None]


# -- the synthetic scanner's photograph ---------------------------------------------------
def shadow_fraction(
    points: np.ndarray,
    triangles: np.ndarray,
    surface: np.ndarray,
    direction: np.ndarray,
    *,
    pixel: float,
    bias: float,
) -> np.ndarray:
    """(p,) fraction of a directional light reaching ``surface`` points: a shadow map.

    The mesh is rasterised orthographically along ``direction`` (towards the light, a
    unit vector, used as given) into a depth map of ``pixel`` mm pixels, in the frame
    of :func:`~morphable.imaging.camera.look_at` with up +y; a point is lit where it is
    no more than ``bias`` mm behind the map, averaged over 3 x 3 map pixels (soft edges).

    Parameters
    ----------
    points : (n, 3) float64
        Mesh vertices, mm, any frame (the light's ``direction`` in the same frame).
    triangles : (m, 3) int64
    surface : (p, 3) float64
        The points to test, mm.
    direction : (3,) float64
    pixel, bias : float
        mm.
    """
    e1, e2, f = look_at(direction, up=(0.0, 1.0, 0.0), normalise=False)
    frame = np.stack([e1, e2, -f])  # rows: map x, map y, depth away from the light
    mapped = points @ frame.T
    lo = mapped[:, :2].min(axis=0) - 2.0 * pixel
    size = np.ceil((mapped[:, :2].max(axis=0) + 2.0 * pixel - lo) / pixel)
    width, height = (int(v) + 1 for v in size)
    screen = np.column_stack([(mapped[:, :2] - lo) / pixel, mapped[:, 2]])
    depth = rasterise(screen, triangles, width, height).depth
    query = surface @ frame.T
    qx = np.round((query[:, 0] - lo[0]) / pixel).astype(np.int64)
    qy = np.round((query[:, 1] - lo[1]) / pixel).astype(np.int64)
    lit = np.zeros(len(surface))
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            x = np.clip(qx + dx, 0, width - 1)
            y = np.clip(qy + dy, 0, height - 1)
            lit += query[:, 2] <= depth[y, x] + bias
    return lit / 9.0


def sky_directions(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) directions of an environment light and (n,) their weights (sum 1).

    A Fibonacci spiral over the hemisphere facing the camera (z > 0) tilted 20 degrees
    upwards; weights favour the sky (up) over the floor's bounce (down).
    """
    k = np.arange(n) + 0.5
    z = 1.0 - k / n  # uniform in solid angle over the hemisphere
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(1.0 - z**2)
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    tilt = np.radians(20.0)
    rot = np.array(
        [[1.0, 0.0, 0.0], [0.0, np.cos(tilt), np.sin(tilt)], [0.0, -np.sin(tilt), np.cos(tilt)]]
    )
    d = d @ rot.T
    w = 0.5 + 0.5 * np.clip(d[:, 1] + 0.3, 0.0, 1.0)
    return d, w / w.sum()


def sky_irradiance(
    points: np.ndarray,
    triangles: np.ndarray,
    surface: np.ndarray,
    normal: np.ndarray,
    *,
    directions: int,
    pixel: float,
    bias: float,
) -> np.ndarray:
    """(p,) environment irradiance at ``surface`` with its occlusion, about 1 in the open.

    Sum over :func:`sky_directions` of weight x cosine x :func:`shadow_fraction`, divided
    by the same sum for an unoccluded surface facing the camera: the ambient occlusion
    of a soft sky light, in effect. ``normal`` (p, 3) unit normals; ``pixel`` and
    ``bias`` as for :func:`shadow_fraction`.
    """
    dirs, weights = sky_directions(directions)
    total = np.zeros(len(surface))
    for d, w in zip(dirs, weights, strict=True):
        cosine = np.clip(normal @ d, 0.0, None)
        total += w * cosine * shadow_fraction(points, triangles, surface, d, pixel=pixel, bias=bias)
    open_sky = float((weights * np.clip(dirs[:, 2], 0.0, None)).sum())
    return total / open_sky

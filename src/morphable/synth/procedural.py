"""The built-in prior: a procedural parametric head, linear in its parameters.

Topology
    A (vertical, longitude) grid swept by horizontal superellipse sections whose size,
    front/back depth and squareness are smooth (PCHIP) functions of a vertical parameter
    ``t``: neck (open at the bottom), under-chin, jaw, face, skull, closed at the crown by a
    pole vertex. Rows and columns are denser over the face (about 1.3 mm spacing there).
    Section key frames are calibrated against the ICT-FaceKit neutral face (the jaw,
    under-chin and neck: midline depth and front widths, so that the jaw line and the
    chin's lower outline show as in a photograph; docs/benchmarks.md).

Mean face
    Smooth localised displacements along the base normal (Gaussian / smoothstep bumps in
    the base surface's x-y coordinates): eye sockets with eyeballs and lids, brow ridge
    (socket depth and brow-ridge breadth fitted to ICT-FaceKit's depth profiles through
    the eyes, so that no dark band across the face passes for the eyes),
    nose (dorsum, tip, alae, columella), maxilla, lips with a mouth groove, mentolabial
    sulcus, chin, cheekbones, and two simple ears.

Identity and expression
    Each identity mode (face width and height, jaw, nose length/width/protrusion/bridge,
    brow ridge, cheekbones, eye spacing/height/socket depth, lips, mouth width, chin,
    forehead, asymmetry, ...) and each expression mode (smile, cheek raise, lip stretch,
    lips part, frown, inner/outer brow raise, brow lower, lower lip up, eyes wide) is a
    fixed per-vertex displacement field, so shapes are linear in the coefficients, like a
    morphable model (thesis 2.3), and the 68 landmarks, being vertices, move with every
    deformation.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.interpolate import PchipInterpolator

from morphable.geometry.ops import vertex_normals
from morphable.synth.priors import ExpressionTerm, FaceTopology, LinearFacePrior

__all__ = ["procedural_prior"]

# Section key frames: t, height y, half-width a, front depth, back depth, front exponent.
_SECTIONS = np.array(
    [
        [0.00, -185.0, 57.0, 46.0, -60.0, 2.0],
        [0.10, -140.0, 55.0, 38.0, -60.0, 2.0],
        [0.19, -104.0, 52.0, 51.0, -64.0, 2.0],
        [0.25, -89.0, 53.0, 60.0, -68.0, 1.3],
        [0.30, -80.0, 56.0, 92.0, -70.0, 1.2],
        [0.36, -68.0, 58.0, 101.0, -71.0, 1.4],
        [0.44, -45.0, 64.0, 107.0, -72.0, 1.9],
        [0.52, -20.0, 70.0, 104.0, -76.0, 2.3],
        [0.60, 8.0, 74.0, 101.0, -82.0, 2.5],
        [0.69, 40.0, 76.0, 100.0, -87.0, 2.5],
        [0.78, 75.0, 77.0, 101.0, -87.0, 2.3],
        [0.86, 103.0, 71.0, 90.0, -76.0, 2.2],
        [0.93, 126.0, 55.0, 66.0, -55.0, 2.1],
        [0.985, 143.0, 28.0, 30.0, -25.0, 2.0],
    ]
)
_BACK_EXPONENT = 2.2
_CROWN_Y = 146.0
_MOUTH_Y, _MOUTH_HALF_WIDTH, _MOUTH_CURVE = -33.5, 25.3, 1.6
_EYE_X, _EYE_Y, _EYE_HALF_WIDTH, _EYE_HALF_HEIGHT = 31.5, 34.8, 13.4, 4.4

# Landmark targets (x, y) in mm on the mean face, iBUG order (calibrated on ICT-FaceKit).
_LANDMARK_XY = np.array(
    [
        [-73.0, 37.0],
        [-72.5, 15.0],
        [-69.0, -4.6],
        [-65.0, -23.6],
        [-57.0, -45.0],
        [-43.0, -62.0],
        [-30.5, -69.0],
        [-15.4, -73.0],
        [0.0, -76.0],
        [15.4, -73.0],
        [30.5, -69.0],
        [43.0, -62.0],
        [57.0, -45.0],
        [65.0, -23.6],
        [69.0, -4.6],
        [72.5, 15.0],
        [73.0, 37.0],
        [-58.2, 52.0],
        [-49.3, 59.8],
        [-37.9, 62.6],
        [-24.1, 61.9],
        [-11.7, 59.1],
        [11.7, 59.1],
        [24.1, 61.9],
        [37.9, 62.6],
        [49.3, 59.8],
        [58.2, 52.0],
        [0.0, 37.4],
        [0.0, 26.3],
        [0.0, 16.1],
        [0.0, 4.1],
        [-12.5, -11.4],
        [-6.0, -11.4],
        [0.0, -12.0],
        [6.0, -11.4],
        [12.5, -11.4],
        [-44.6, 34.6],
        [-38.7, 38.8],
        [-27.8, 39.2],
        [-18.4, 34.0],
        [-27.3, 30.6],
        [-38.6, 30.6],
        [18.4, 34.0],
        [27.8, 39.2],
        [38.7, 38.8],
        [44.6, 34.6],
        [38.6, 30.6],
        [27.3, 30.6],
        [-25.3, -35.1],
        [-17.0, -27.8],
        [-7.3, -24.2],
        [0.0, -24.8],
        [7.3, -24.2],
        [17.0, -27.8],
        [25.3, -35.1],
        [18.0, -40.6],
        [10.3, -43.0],
        [0.0, -43.8],
        [-10.3, -43.0],
        [-18.0, -40.6],
        [-22.1, -34.9],
        [-10.0, -33.0],
        [0.0, -33.2],
        [10.0, -33.0],
        [22.1, -34.9],
        [10.7, -33.8],
        [0.0, -34.0],
        [-10.7, -33.8],
    ]
)
_INNER_UPPER = (61, 62, 63)
_INNER_LOWER = (65, 66, 67)

_EXPRESSIONS = (
    "mouthSmile_L", "mouthSmile_R", "cheekRaise_L", "cheekRaise_R", "lipStretch",
    "lipsPart", "mouthFrown_L", "mouthFrown_R", "browInnerUp_L", "browInnerUp_R",
    "browOuterUp_L", "browOuterUp_R", "browDown_L", "browDown_R", "lowerLipUp",
    "eyeWide_L", "eyeWide_R",
)  # fmt: skip

_RECIPES = {
    "happy": (
        ExpressionTerm(("mouthSmile_L", "mouthSmile_R"), 0.6, 1.0),
        ExpressionTerm(("cheekRaise_L", "cheekRaise_R"), 0.4, 1.0),
        ExpressionTerm(("lipStretch",), 0.3, 0.8),
        ExpressionTerm(("lipsPart",), 0.2, 0.6, probability=0.5),
    ),
    "sad": (
        ExpressionTerm(("mouthFrown_L", "mouthFrown_R"), 0.6, 1.0),
        ExpressionTerm(("browInnerUp_L", "browInnerUp_R"), 0.6, 1.0),
        ExpressionTerm(("lowerLipUp",), 0.5, 1.0),
    ),
    "surprise": (
        ExpressionTerm(("browInnerUp_L", "browInnerUp_R"), 0.7, 1.0),
        ExpressionTerm(("browOuterUp_L", "browOuterUp_R"), 0.7, 1.0),
        ExpressionTerm(("eyeWide_L", "eyeWide_R"), 0.6, 1.0),
        ExpressionTerm(("lipsPart",), 1.0, 1.6),
    ),
    "angry": (
        ExpressionTerm(("browDown_L", "browDown_R"), 0.7, 1.0),
        ExpressionTerm(("lowerLipUp",), 0.3, 0.6),
        ExpressionTerm(("cheekRaise_L", "cheekRaise_R"), 0.1, 0.4),
    ),
}


def _smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _warped(n: int, density, lo: float, hi: float, *, endpoint: bool) -> np.ndarray:
    """``n`` samples of [lo, hi] spaced inversely to ``density`` (a function on [lo, hi])."""
    fine = np.linspace(lo, hi, 4097)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density(fine[1:]) + density(fine[:-1])))])
    cdf /= cdf[-1]
    u = np.linspace(0.0, 1.0, n, endpoint=endpoint)
    return np.interp(u, cdf, fine)


def _base_grid(n_lon: int, n_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Base head points ``(n_rows * n_lon + 1, 3)`` and triangles (crown pole last)."""
    theta = _warped(
        n_lon,
        lambda th: 1.0 + 2.2 * _smoothstep(1.45, 1.2, np.abs(th)),
        -np.pi,
        np.pi,
        endpoint=False,
    )
    t = _warped(
        n_rows,
        lambda s: 1.0 + 2.2 * _smoothstep(0.22, 0.3, s) * _smoothstep(0.8, 0.72, s),
        0.0,
        _SECTIONS[-1, 0],
        endpoint=True,
    )
    key = _SECTIONS[:, 0]
    y, a, zf, zb, pf = (PchipInterpolator(key, _SECTIONS[:, k])(t) for k in range(1, 6))
    st, ct = np.sin(theta)[None, :], np.cos(theta)[None, :]
    front = ct >= 0
    # superellipse |x/a|^p + |z/c|^p = 1 in polar form (uniform angular spacing, smooth)
    p = np.where(front, pf[:, None], _BACK_EXPONENT)
    c = np.where(front, zf[:, None], -zb[:, None])
    r = (np.abs(st / a[:, None]) ** p + np.abs(ct / c) ** p) ** (-1.0 / p)
    x, z = r * st, r * ct
    points = np.stack([x, np.broadcast_to(y[:, None], x.shape), z], axis=-1).reshape(-1, 3)
    points = np.vstack([points, [[0.0, _CROWN_Y, 0.0]]])

    r, j = np.meshgrid(np.arange(n_rows - 1), np.arange(n_lon), indexing="ij")
    bl = r * n_lon + j
    br = r * n_lon + (j + 1) % n_lon
    tl, tr = bl + n_lon, br + n_lon
    quads = np.concatenate(
        [np.stack([bl, br, tr], -1).reshape(-1, 3), np.stack([bl, tr, tl], -1).reshape(-1, 3)]
    )
    top = (n_rows - 1) * n_lon + np.arange(n_lon)
    pole = np.full(n_lon, len(points) - 1)
    cap = np.stack([top, np.roll(top, -1), pole], -1)
    return points, np.concatenate([quads, cap]).astype(np.int64)


class _Fields:
    """Displacement-field building blocks on the base head's vertices."""

    def __init__(self, base: np.ndarray, triangles: np.ndarray):
        self.X, self.Y, self.Z = base.T
        self.normal = vertex_normals(base, triangles)
        # front weight: localised bumps never leak to the back of the head
        self.front = _smoothstep(10.0, 45.0, self.Z)

    def g(self, cx: float, cy: float, sx: float, sy: float) -> np.ndarray:
        """(n,) Gaussian bump on the front of the head."""
        return self.front * np.exp(-0.5 * (((self.X - cx) / sx) ** 2 + ((self.Y - cy) / sy) ** 2))

    def pair(self, cx: float, cy: float, sx: float, sy: float) -> np.ndarray:
        """(n,) the bump mirrored to both sides."""
        return self.g(cx, cy, sx, sy) + self.g(-cx, cy, sx, sy)

    def along_normal(self, amplitude: np.ndarray) -> np.ndarray:
        return amplitude[:, None] * self.normal

    def vector(self, weight: np.ndarray, d: tuple[float, float, float]) -> np.ndarray:
        return weight[:, None] * np.asarray(d, dtype=np.float64)

    def mouth_line(self) -> np.ndarray:
        return _MOUTH_Y - _MOUTH_CURVE * (self.X / _MOUTH_HALF_WIDTH) ** 2

    def eye_radius(self, side: float) -> np.ndarray:
        """(n,) elliptical radius about an eye centre, 1 on the lid margins."""
        return np.hypot(
            (self.X - side * _EYE_X) / _EYE_HALF_WIDTH, (self.Y - _EYE_Y) / _EYE_HALF_HEIGHT
        )


def _mean_features(f: _Fields) -> dict[str, np.ndarray]:
    """Named normal-displacement amplitudes (n,) of the mean face, mm."""
    X, Y = f.X, f.Y
    feats: dict[str, np.ndarray] = {}
    feats["socket"] = -4.5 * f.pair(_EYE_X, 36.0, 15.0, 11.0)
    eye = np.zeros_like(X)
    for side in (-1.0, 1.0):
        r = f.eye_radius(side)
        upper = _smoothstep(_EYE_Y, _EYE_Y + 3.0, Y) * np.exp(
            -0.5 * ((X - side * _EYE_X) / 12.0) ** 2
        )
        eye += 3.0 * np.clip(1.0 - r**2, 0.0, None)  # eyeball between the lids
        eye += 1.6 * np.exp(-(((r - 1.12) / 0.22) ** 2))  # lid margins
        eye += 1.4 * upper * np.exp(-(((r - 1.9) / 0.45) ** 2))  # upper lid fold
    feats["eyes"] = eye * f.front
    brow_y = 57.0 + 3.5 * np.cos(np.clip(X / 60.0, -1.5, 1.5) * 1.6) - 4.0
    feats["brow"] = 7.0 * np.exp(-(((Y - brow_y) / 13.0) ** 2)) * _smoothstep(
        64.0, 44.0, np.abs(X)
    ) * f.front + 2.0 * f.g(0.0, 45.0, 10.0, 8.0)
    # dorsum: height rising about linearly from the nasion (y = 37) to the tip (y = 4),
    # with a softplus knee at the nasion and a fade under the tip; the lower tip and
    # columella fitted to ICT-FaceKit's depth profiles through the nose (so that dlib
    # places the nose base where it is; docs/benchmarks.md)
    ramp = np.logaddexp(0.0, (37.0 - Y) / 3.0) * 3.0 / 33.0
    fade = np.where(Y < 2.0, np.exp(-(((Y - 2.0) / 6.0) ** 2)), 1.0)
    fade *= np.where(Y > 37.0, np.exp(-(((Y - 37.0) / 6.0) ** 2)), 1.0)
    width = 5.0 + 5.5 * np.clip(ramp, 0.0, 1.0) + 8.0 * _smoothstep(37.0, 50.0, Y)
    dorsum = (4.0 + 19.0 * ramp) * fade * np.exp(-0.5 * (X / width) ** 2) * f.front
    feats["nose"] = (
        dorsum
        + 4.0 * f.g(0.0, 3.0, 6.5, 6.0)
        + 14.0 * f.g(0.0, -8.0, 5.5, 4.0)
        + 7.0 * f.pair(12.0, -6.0, 5.0, 4.5)
        - 1.5 * f.pair(18.0, -7.0, 2.0, 5.0)
    )
    feats["muzzle"] = 8.0 * f.g(0.0, -30.0, 26.0, 16.0)
    feats["upper_lip"] = 3.5 * f.g(0.0, -27.5, 16.0, 4.5) - 0.8 * f.g(0.0, -18.0, 2.5, 4.0)
    feats["lower_lip"] = 3.5 * f.g(0.0, -40.5, 14.0, 4.0)
    feats["mouth"] = -3.0 * np.exp(-(((Y - f.mouth_line()) / 1.3) ** 2)) * _smoothstep(
        _MOUTH_HALF_WIDTH + 2.0, _MOUTH_HALF_WIDTH - 3.0, np.abs(X)
    ) * f.front - 1.5 * f.pair(_MOUTH_HALF_WIDTH, _MOUTH_Y - 1.6, 3.0, 3.0)
    feats["sulcus"] = -2.5 * f.g(0.0, -50.0, 14.0, 4.0)
    feats["chin"] = 7.0 * f.g(0.0, -66.0, 15.0, 10.0)
    feats["cheekbones"] = 4.0 * f.pair(48.0, 12.0, 14.0, 10.0)
    feats["ears"] = _ears(f)
    return feats


def _ears(f: _Fields) -> np.ndarray:
    """(n,) outward displacement of two simple ears on the sides of the head, mm."""
    side = _smoothstep(45.0, 60.0, np.abs(f.X))
    shell = np.exp(-0.5 * ((f.Y - 18.0) / 12.0) ** 2) * np.exp(-0.5 * ((f.Z + 8.0) / 7.0) ** 2)
    return 12.0 * side * shell


def _identity_fields(f: _Fields, mean: np.ndarray, feats: dict[str, np.ndarray]) -> np.ndarray:
    """(k, n, 3) identity modes, each the offset of a one-standard-deviation change."""
    X, Y = f.X, f.Y
    Mx, My, Mz = mean.T
    side = np.tanh(X / 8.0)  # smooth through the midline, so columns never cross
    zero = np.zeros_like(X)
    face = f.g(0.0, -5.0, 45.0, 55.0)

    def dx(w):
        return np.stack([w, zero, zero], -1)

    def dy(w):
        return np.stack([zero, w, zero], -1)

    modes = [
        dx(0.045 * Mx),  # head width
        dy(0.045 * My),  # head height
        np.stack([zero, zero, 0.04 * Mz], -1),  # head depth
        dx(0.05 * Mx * face),  # face width
        dy(-6.0 * _smoothstep(0.0, -75.0, Y) * f.front * _smoothstep(90.0, 60.0, np.abs(X))),
        dx(0.08 * Mx * _smoothstep(-15.0, -60.0, Y) * f.front),  # jaw width
        dy(-3.0 * f.g(0.0, 0.0, 14.0, 14.0)),  # nose length
        dx(0.15 * X * f.g(0.0, -2.0, 12.0, 12.0)),  # nose width
        f.along_normal(0.12 * feats["nose"]),  # nose protrusion
        f.along_normal(2.0 * f.g(0.0, 25.0, 6.0, 9.0)),  # nose bridge
        f.along_normal(0.25 * feats["brow"]),  # brow ridge
        f.along_normal(0.5 * feats["cheekbones"]),  # cheekbones
        dx(2.2 * side * f.pair(_EYE_X, _EYE_Y, 16.0, 12.0)),  # eye spacing
        dy(2.5 * f.pair(_EYE_X, _EYE_Y, 18.0, 14.0)),  # eye height
        f.along_normal(0.3 * feats["socket"]),  # socket depth
        f.along_normal(0.4 * feats["upper_lip"]),  # upper lip fullness
        f.along_normal(0.4 * feats["lower_lip"]),  # lower lip fullness
        dx(0.09 * X * f.g(0.0, -34.0, 22.0, 10.0)),  # mouth width
        f.along_normal(0.4 * feats["chin"]),  # chin protrusion
        dy(-3.0 * f.g(0.0, -70.0, 18.0, 12.0)),  # chin height
        f.along_normal(-3.0 * _smoothstep(50.0, 110.0, Y) * f.front),  # forehead slope
        f.along_normal(0.3 * feats["muzzle"]),  # maxilla
        f.along_normal(3.0 * f.pair(40.0, -20.0, 14.0, 14.0)),  # cheek fullness
        dy(1.5 * X / 60.0 * f.g(0.0, 10.0, 60.0, 60.0)),  # asymmetry
        dy(0.1 * (Y - _EYE_Y) * f.pair(_EYE_X, _EYE_Y, 12.0, 8.0)),  # eye opening
    ]
    return np.stack(modes)


def _expression_fields(f: _Fields) -> np.ndarray:
    """(j, n, 3) expression modes at intensity 1, in the order of ``_EXPRESSIONS``."""
    X, Y = f.X, f.Y
    ym = f.mouth_line()
    # 1 under the mouth line: the lips part there; beyond the corners the skin stretches
    width = 0.3 + 8.0 * _smoothstep(_MOUTH_HALF_WIDTH - 3.0, _MOUTH_HALF_WIDTH + 9.0, np.abs(X))
    below = 1.0 / (1.0 + np.exp(-(ym - Y) / width))
    lips = _smoothstep(_MOUTH_HALF_WIDTH + 3.0, _MOUTH_HALF_WIDTH - 5.0, np.abs(X))
    jaw = below * np.exp(-0.5 * (X / 40.0) ** 2) * _smoothstep(-115.0, -85.0, Y) * f.front
    modes = {}
    for name, s in (("_L", 1.0), ("_R", -1.0)):
        corner = f.g(s * _MOUTH_HALF_WIDTH, _MOUTH_Y - 1.6, 10.0, 9.0)
        modes["mouthSmile" + name] = f.vector(corner, (s * 4.5, 8.0, -4.5)) + f.along_normal(
            2.5 * f.g(s * 33.0, -18.0, 10.0, 10.0)
        )
        modes["cheekRaise" + name] = f.vector(
            f.g(s * 40.0, 5.0, 15.0, 12.0), (0.0, 4.0, 2.5)
        ) + f.vector(f.g(s * _EYE_X, _EYE_Y - 4.0, 10.0, 3.0), (0.0, 1.5, 0.0))
        modes["mouthFrown" + name] = f.vector(
            f.g(s * _MOUTH_HALF_WIDTH, _MOUTH_Y - 2.0, 8.0, 7.0), (s * 0.8, -5.5, -1.5)
        )
        modes["browInnerUp" + name] = f.vector(f.g(s * 14.0, 58.0, 9.0, 7.0), (0.0, 5.5, 1.0))
        modes["browOuterUp" + name] = f.vector(f.g(s * 45.0, 58.0, 10.0, 7.0), (0.0, 4.0, 0.0))
        modes["browDown" + name] = f.vector(f.g(s * 20.0, 56.0, 12.0, 7.0), (-s * 1.5, -4.0, 1.0))
        modes["eyeWide" + name] = f.vector(
            f.g(s * _EYE_X, _EYE_Y + 4.0, 10.0, 2.5) * _smoothstep(_EYE_Y, _EYE_Y + 3.0, Y),
            (0.0, 1.8, 0.0),
        )
    modes["lipStretch"] = np.stack(
        [
            0.15 * X * f.g(0.0, _MOUTH_Y, 20.0, 8.0),
            np.zeros_like(X),
            -1.0 * f.g(0.0, _MOUTH_Y, 20.0, 8.0),
        ],
        -1,
    )
    groove = -2.5 * np.exp(-(((Y - ym) / 1.5) ** 2)) * lips * f.front
    modes["lipsPart"] = f.vector(jaw, (0.0, -6.0, -1.0)) + f.vector(groove, (0.0, 0.0, 1.0))
    modes["lowerLipUp"] = f.vector(f.g(0.0, -42.0, 14.0, 6.0), (0.0, 3.5, 3.0)) + f.vector(
        f.g(0.0, -62.0, 14.0, 10.0), (0.0, 2.0, 3.0)
    )
    return np.stack([modes[name] for name in _EXPRESSIONS])


def _landmarks(points: np.ndarray, triangles: np.ndarray, base_y: np.ndarray, ym: np.ndarray, ears):
    """Vertex index of each iBUG-68 target on the front of ``points`` (not on the ears)."""
    normals = vertex_normals(points, triangles)
    candidates = np.flatnonzero((normals[:, 2] > 0.15) & (points[:, 2] > 0.0) & (ears < 0.3))
    index = np.empty(68, dtype=np.int64)
    for k, (x, y) in enumerate(_LANDMARK_XY):
        pool = candidates
        if k in _INNER_UPPER:
            pool = pool[base_y[pool] > ym[pool]]
        elif k in _INNER_LOWER:
            pool = pool[base_y[pool] < ym[pool]]
        d = np.hypot(points[pool, 0] - x, points[pool, 1] - y)
        index[k] = pool[np.argmin(d)]
    return index


@lru_cache(maxsize=4)
def procedural_prior(*, n_lon: int = 240, n_rows: int = 160) -> LinearFacePrior:
    """The built-in procedural head prior (no data files).

    Parameters
    ----------
    n_lon, n_rows : int
        Grid size: columns around the head and rows from neck to crown
        (``n_lon * n_rows + 1`` vertices; the default 240 x 160 gives 38,401).

    Returns
    -------
    LinearFacePrior
        Named ``"procedural"``; 25 identity modes, 17 expression modes, emotions neutral,
        happy, sad, surprise, angry.

    Examples
    --------
    >>> prior = procedural_prior(n_lon=120, n_rows=80)
    >>> prior.topology.n_points, prior.n_identity
    (9601, 25)
    """
    if n_lon < 16 or n_rows < 16:
        raise ValueError(f"grid too small: n_lon={n_lon}, n_rows={n_rows} (need >= 16)")
    base, triangles = _base_grid(n_lon, n_rows)
    fields = _Fields(base, triangles)
    feats = _mean_features(fields)
    mean = base + fields.along_normal(sum(feats.values()))
    identity = _identity_fields(fields, mean, feats)
    expression = _expression_fields(fields)
    landmarks = _landmarks(mean, triangles, fields.Y, fields.mouth_line(), feats["ears"])
    face = ((fields.X / 80.0) ** 2 + ((fields.Y + 5.0) / 95.0) ** 2 < 1.0) & (fields.Z > 20.0)
    topology = FaceTopology(points=mean, triangles=triangles, face_mask=face, landmarks=landmarks)
    return LinearFacePrior(
        name="procedural",
        topology=topology,
        identity_basis=identity,
        expression_basis=expression,
        expression_names=_EXPRESSIONS,
        recipes=_RECIPES,
    )

"""Procedural skin albedo: a seeded solid texture laid out by the 68 iBUG landmarks.

The albedo of a synthetic subject is a function of the *template-frame* position of a
surface point (where the point sits on the prior's neutral mean face, mm, canonical frame),
so it can be evaluated per vertex or per rendered pixel and moves with the skin under any
identity or expression. Regions (brows, lips, eyes with sclera / iris / pupil, nostrils,
hair) are placed from the template landmarks in the x-y plane, restricted to the front of
the head; skin tone, blotches and fine noise vary per subject.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from morphable.geometry.ops import points_in_polygon

__all__ = ["SkinAlbedo", "sample_albedo"]

# Skin-tone palette, light to dark (linear-ish RGB in [0, 1]).
_SKIN_PALETTE = np.array(
    [
        [0.92, 0.75, 0.65],
        [0.80, 0.60, 0.47],
        [0.63, 0.44, 0.31],
        [0.40, 0.26, 0.18],
    ]
)
_HAIR_PALETTE = np.array(
    [
        [0.05, 0.04, 0.035],
        [0.16, 0.10, 0.06],
        [0.32, 0.22, 0.13],
        [0.55, 0.42, 0.26],
    ]
)
_IRIS_PALETTE = np.array(
    [
        [0.28, 0.16, 0.08],  # brown
        [0.14, 0.08, 0.04],  # dark brown
        [0.30, 0.42, 0.55],  # blue
        [0.32, 0.40, 0.22],  # green
        [0.40, 0.30, 0.15],  # hazel
    ]
)
_SCLERA = np.array([0.90, 0.86, 0.82])
_PUPIL = np.array([0.02, 0.02, 0.02])
_CARUNCLE = np.array([0.80, 0.50, 0.48])
_BROW_HEIGHT = 2.6  # brow height at its head (inner end), in units of ``brow_width``
_MOUTH_INTERIOR = np.array([0.22, 0.07, 0.07])
_NOSTRIL = np.array([0.12, 0.06, 0.05])
_ONE, _ONE_AMP = np.ones(1), np.ones((1, 2))  # a single unit octave of the noise
_FRONT_DEPTH = 30.0  # mm behind a region's landmarks that still counts as "in front"


def _smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _segment_distance(xy: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """(p,) distance of points ``xy`` (p, 2) to an open polyline (k, 2)."""
    best = np.full(len(xy), np.inf)
    for a, b in zip(polyline[:-1], polyline[1:], strict=True):
        ab = b - a
        t = np.clip(((xy - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        d = np.hypot(*(xy - (a + t[:, None] * ab)).T)
        np.minimum(best, d, out=best)
    return best


def _polygon_mask(xy: np.ndarray, polygon: np.ndarray, soft: float) -> np.ndarray:
    """(p,) soft inside-mask in [0, 1]: 1 inside, 0 beyond ``soft`` mm outside."""
    d = _segment_distance(xy, np.vstack([polygon, polygon[:1]]))
    signed = np.where(points_in_polygon(xy, polygon), -d, d)
    return np.clip(0.5 - signed / soft, 0.0, 1.0)


@numba.njit(cache=True, nogil=True)
def _value_noise(points, table, scales, offsets, amps):
    """(p, c) multi-octave 3D value noise at ``points`` (p, 3), mm.

    Octave ``o`` interpolates (smoothstep-weighted trilinear) random lattice values
    ``table[hash(cell)]`` (``table`` (T, c), ``T`` a power of two) on a lattice of spacing
    ``scales[o]`` mm shifted by ``offsets[o]`` cells, weighted by ``amps[o]`` (c,). An
    isotropic, seeded solid texture: smooth within a lattice cell, no plane-wave stripes.
    """
    n_points, n_channels = points.shape[0], table.shape[1]
    mask = table.shape[0] - 1
    out = np.zeros((n_points, n_channels))
    for i in range(n_points):
        for o in range(scales.shape[0]):
            x = points[i, 0] / scales[o] + offsets[o, 0]
            y = points[i, 1] / scales[o] + offsets[o, 1]
            z = points[i, 2] / scales[o] + offsets[o, 2]
            ix, iy, iz = np.floor(x), np.floor(y), np.floor(z)
            fx, fy, fz = x - ix, y - iy, z - iz
            sx = fx * fx * (3.0 - 2.0 * fx)
            sy = fy * fy * (3.0 - 2.0 * fy)
            sz = fz * fz * (3.0 - 2.0 * fz)
            for corner in range(8):
                dx, dy, dz = corner & 1, (corner >> 1) & 1, (corner >> 2) & 1
                w = (sx if dx else 1.0 - sx) * (sy if dy else 1.0 - sy) * (sz if dz else 1.0 - sz)
                h = (int(ix) + dx) * 73856093 + (int(iy) + dy) * 19349663
                h = (h ^ ((int(iz) + dz) * 83492791)) & 0x7FFFFFFF
                h = ((h ^ (h >> 13)) * 1274126177) & 0x7FFFFFFF
                h = h ^ (h >> 16)
                for c in range(n_channels):
                    out[i, c] += amps[o, c] * w * table[h & mask, c]
    return out


def _near(xy: np.ndarray, region: np.ndarray, margin: float) -> np.ndarray:
    """Indices of points ``xy`` within ``margin`` mm of the bounding box of ``region``."""
    lo = region.min(axis=0) - margin
    hi = region.max(axis=0) + margin
    x, y = xy[:, 0], xy[:, 1]
    return np.flatnonzero((x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]))


@dataclass(frozen=True, eq=False)
class SkinAlbedo:
    """One subject's albedo as a function of template-frame position.

    Parameters
    ----------
    landmarks : (68, 3) float64
        The prior's template landmarks, mm, canonical frame (region layout).
    skin : (3,) float64
        Base skin RGB in [0, 1].
    hair : (3,) float64
        Brow, lash and scalp-hair RGB.
    iris : (3,) float64
        Iris RGB.
    lip_tint : (3,) float64
        Multiplier of the skin colour on the lips.
    brow_width : float
        Brow size, mm: the brow is ``2.6 * brow_width`` high at its head (inner end),
        thinning to 40 % of that at the tail, and hangs below the line of the iBUG brow
        points (which mark its upper edge).
    hairline : float
        Height of the frontal hairline above the brows' top, mm.
    noise_table : (T, 2) float64
        Random lattice values (luminance, redness) of the solid noise.
    noise_scales : (o,) float64
        Lattice spacing of each noise octave, mm (centimetre blotches to sub-mm grain).
    noise_offsets : (o, 3) float64
        Lattice shift of each octave, cells.
    noise_amps : (o, 2) float64
        Relative luminance and redness amplitude of each octave.
    """

    landmarks: np.ndarray
    skin: np.ndarray
    hair: np.ndarray
    iris: np.ndarray
    lip_tint: np.ndarray
    brow_width: float
    hairline: float
    noise_table: np.ndarray
    noise_scales: np.ndarray
    noise_offsets: np.ndarray
    noise_amps: np.ndarray

    def _front(self, points: np.ndarray, indices: slice | list[int]) -> np.ndarray:
        """(p,) bool: in front of (not far behind) the landmarks ``indices``."""
        return points[:, 2] > self.landmarks[indices, 2].min() - _FRONT_DEPTH

    def hair_density(self, points: np.ndarray) -> np.ndarray:
        """(p,) scalp-hair coverage in [0, 1] at template-frame ``points`` (p, 3)."""
        points = np.asarray(points, dtype=np.float64)
        lm = self.landmarks
        brow_top = lm[17:27, 1].max()
        x, y, z = points.T
        front_line = brow_top + self.hairline + 0.004 * x**2
        ear_level = lm[0, 1] + 5.0
        # blend from a frontal hairline (z > 0) to hair down to ear level at the back
        back = _smoothstep(lm[0, 2], lm[0, 2] - 40.0, z)
        line = front_line * (1.0 - back) + ear_level * back
        return _smoothstep(line, line + 4.0, y)

    def colour(self, points: np.ndarray) -> np.ndarray:
        """RGB albedo at template-frame positions.

        Parameters
        ----------
        points : (p, 3) float
            Template-frame positions, mm (e.g. barycentric combinations of the prior's
            template vertices).

        Returns
        -------
        (p, 3) float64 in [0, 1].
        """
        points = np.ascontiguousarray(points, dtype=np.float64)
        lm = self.landmarks
        xy = points[:, :2]
        rgb = np.broadcast_to(self.skin, points.shape).copy()

        # blotches and skin grain (luminance, redness), cheeks
        noise = _value_noise(
            points, self.noise_table, self.noise_scales, self.noise_offsets, self.noise_amps
        )
        fine = noise[:, 0]
        rgb *= 1.0 + fine[:, None] + noise[:, 1:2] * np.array([0.5, -0.5, -0.4])
        for eye in (slice(36, 42), slice(42, 48)):
            centre = lm[eye].mean(axis=0)[:2] + np.array([0.0, -28.0])
            at = _near(xy, centre[None], 40.0)
            at = at[self._front(points[at], eye)]
            d2 = ((xy[at] - centre) ** 2).sum(axis=1)
            cheek = 0.10 * np.exp(-d2 / (2 * 14.0**2))
            rgb[at] *= 1.0 + cheek[:, None] * np.array([0.3, -0.5, -0.4])

        # lips and the dark mouth line between them
        at = _near(xy, lm[48:60, :2], 2.0)
        at = at[self._front(points[at], slice(48, 68))]
        pxy, prgb = xy[at], rgb[at]
        lips = _polygon_mask(pxy, lm[48:60, :2], 1.2)
        prgb = prgb * (1.0 - lips[:, None]) + (prgb * self.lip_tint) * lips[:, None]
        inner = np.vstack(
            [lm[60], (lm[61] + lm[67]) / 2, (lm[62] + lm[66]) / 2, (lm[63] + lm[65]) / 2, lm[64]]
        )
        # fully dark within 0.8 mm of the inner-lip line (what parted lips open onto)
        mouth_line = np.clip((1.6 - _segment_distance(pxy, inner[:, :2])) / 0.8, 0.0, 1.0)
        prgb += mouth_line[:, None] * (_MOUTH_INTERIOR - prgb)
        rgb[at] = prgb

        # nostrils: dark ellipses under the nose
        for a, b in ((31, 33), (35, 33)):
            centre = 0.55 * lm[a, :2] + 0.45 * lm[b, :2] + np.array([0.0, 2.0])
            at = _near(xy, centre[None], 5.0)
            at = at[self._front(points[at], slice(31, 36))]
            r2 = ((xy[at, 0] - centre[0]) / 3.2) ** 2 + ((xy[at, 1] - centre[1]) / 1.8) ** 2
            nostril = np.clip(1.5 - r2, 0.0, 1.0) * 0.85
            rgb[at] += nostril[:, None] * (_NOSTRIL - rgb[at])

        # brows: the iBUG brow points lie on the brow's upper edge (the 300-W markup);
        # the hair grows below it, thickest at the head (the inner end) and thinning to
        # the tail, with strand-like modulation
        height = _BROW_HEIGHT * self.brow_width
        for brow, inner in ((slice(17, 22), 4), (slice(22, 27), 0)):
            line = lm[brow, :2]
            at = _near(xy, line, height + 3.0)
            at = at[self._front(points[at], brow)]
            pxy = xy[at]
            order = np.argsort(line[:, 0])
            top = np.interp(pxy[:, 0], line[order, 0], line[order, 1]) + 0.4
            span = abs(line[inner, 0] - line[4 - inner, 0])
            s_out = np.abs(pxy[:, 0] - line[inner, 0]) / span  # 0 at the head, 1 at the tail
            beyond_head = np.sign(line[4 - inner, 0] - line[inner, 0]) * (
                pxy[:, 0] - line[inner, 0]
            )
            thickness = height * (1.0 - 0.6 * np.clip(s_out, 0.0, 1.0))
            below = top - pxy[:, 1]
            density = (
                _smoothstep(-0.6, 0.6, below)
                * _smoothstep(thickness + 1.0, thickness - 1.0, below)
                * _smoothstep(-2.5, 0.5, beyond_head)
                * _smoothstep(1.0 + 3.0 / span, 1.0 - 1.0 / span, s_out)
            )
            # hair strands: noise stretched across the brow (long along it, fine across)
            stretched = points[at] * np.array([0.3, 2.5, 1.0])
            hairs = _value_noise(stretched, self.noise_table, _ONE, self.noise_offsets, _ONE_AMP)
            strands = 0.75 + 0.5 * hairs[:, 0]
            amount = np.clip(0.92 * density * strands, 0.0, 1.0)
            rgb[at] += amount[:, None] * (self.hair - rgb[at])

        # scalp hair
        hair = self.hair_density(points)
        at = np.flatnonzero(hair > 0.0)
        rgb[at] += (0.95 * hair[at])[:, None] * (self.hair * (1.0 + 4.0 * fine[at, None]) - rgb[at])

        # eyes: sclera, iris, pupil, and the lash line along the upper lid
        for eye, upper, lower in (
            (slice(36, 42), [36, 37, 38, 39], [40, 41]),
            (slice(42, 48), [42, 43, 44, 45], [46, 47]),
        ):
            corners = lm[eye, :2]
            at = _near(xy, corners, 3.0)
            at = at[self._front(points[at], eye)]
            pxy, prgb = xy[at], rgb[at]
            centre = corners.mean(axis=0)
            width = np.linalg.norm(corners[3] - corners[0])
            opening = _polygon_mask(pxy, centre + 1.08 * (corners - centre), 0.6)
            offset = pxy - centre
            r = np.hypot(offset[:, 0], offset[:, 1])
            iris_r, pupil_r = 0.21 * width, 0.075 * width
            limbus = _smoothstep(iris_r - 0.6, iris_r + 0.2, r)
            radial = 1.0 + 0.15 * np.sin(np.arctan2(offset[:, 1], offset[:, 0]) * 23.0)
            eye_rgb = (1.0 - limbus)[:, None] * self.iris * radial[:, None]
            eye_rgb += limbus[:, None] * _SCLERA
            pupil = _smoothstep(pupil_r + 0.3, pupil_r - 0.3, r)
            eye_rgb += pupil[:, None] * (_PUPIL - eye_rgb)
            # the upper lid and lashes shade the eyeball; the corners are darker and, at
            # the inner one, pink (the caruncle)
            upper_lid = lm[upper, :2]
            lower_lid = lm[[upper[3], *lower, upper[0]], :2]
            d_upper = _segment_distance(pxy, upper_lid)
            eye_rgb *= (1.0 - 0.45 * np.exp(-d_upper / 1.3))[:, None]
            corner_d = np.minimum(np.hypot(*(pxy - corners[0]).T), np.hypot(*(pxy - corners[3]).T))
            eye_rgb *= (1.0 - 0.25 * np.exp(-corner_d / 2.0))[:, None]
            inner_corner = lm[upper[3] if upper[0] == 36 else upper[0], :2]
            caruncle = np.exp(-(((pxy - inner_corner) ** 2).sum(axis=1)) / (2 * 1.2**2))
            eye_rgb += (0.7 * caruncle)[:, None] * (_CARUNCLE - eye_rgb)
            prgb += opening[:, None] * (eye_rgb - prgb)
            lash_line = upper_lid + np.array([0.0, 0.3])
            lash = np.clip(1.4 - _segment_distance(pxy, lash_line) / 0.9, 0.0, 1.0)
            prgb += (0.85 * np.clip(lash, 0.0, 1.0))[:, None] * (0.5 * self.hair - prgb)
            lower_lash = np.clip(1.0 - _segment_distance(pxy, lower_lid) / 0.6, 0.0, 1.0)
            prgb += (0.35 * lower_lash)[:, None] * (0.6 * self.hair - prgb)
            rgb[at] = prgb

        return np.clip(rgb, 0.0, 1.0)

    def vertex_colours(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) uint8 albedo of template vertices ``points`` (n, 3)."""
        return np.round(self.colour(points) * 255.0).astype(np.uint8)


def sample_albedo(landmarks: np.ndarray, rng: np.random.Generator) -> SkinAlbedo:
    """A random subject's albedo.

    Parameters
    ----------
    landmarks : (68, 3) float
        Template-frame iBUG landmarks of the prior, mm.
    rng : numpy.random.Generator

    Returns
    -------
    SkinAlbedo

    Examples
    --------
    >>> from morphable.synth.procedural import procedural_prior
    >>> prior = procedural_prior()
    >>> lm = prior.topology.points[prior.topology.landmarks]
    >>> albedo = sample_albedo(lm, np.random.default_rng(1))
    >>> rgb = albedo.colour(lm)
    >>> rgb.shape, bool(((0 <= rgb) & (rgb <= 1)).all())
    ((68, 3), True)
    """
    landmarks = np.asarray(landmarks, dtype=np.float64)
    if landmarks.shape != (68, 3):
        raise ValueError(f"landmarks must have shape (68, 3), got {landmarks.shape}")

    def palette(colours: np.ndarray, t: float) -> np.ndarray:
        position = t * (len(colours) - 1)
        i = min(int(position), len(colours) - 2)
        return colours[i] + (position - i) * (colours[i + 1] - colours[i])

    skin = palette(_SKIN_PALETTE, rng.random()) * (1.0 + rng.normal(0.0, 0.03, 3))
    hair = palette(_HAIR_PALETTE, rng.random() ** 1.5) * (1.0 + rng.normal(0.0, 0.05, 3))
    iris = _IRIS_PALETTE[rng.integers(len(_IRIS_PALETTE))] * (1.0 + rng.normal(0.0, 0.08, 3))
    lip_tint = np.array([0.95, 0.62, 0.66]) * (1.0 + rng.normal(0.0, 0.04, 3))

    scales = np.array([28.0, 10.0, 3.0, 1.0])
    amps = np.array([[0.05, 0.05], [0.035, 0.04], [0.03, 0.01], [0.025, 0.0]])
    amps = amps * rng.uniform(0.6, 1.4, (len(scales), 1))
    return SkinAlbedo(
        landmarks=landmarks,
        skin=np.clip(skin, 0.05, 1.0),
        hair=np.clip(hair, 0.0, 1.0),
        iris=np.clip(iris, 0.0, 1.0),
        lip_tint=lip_tint,
        brow_width=float(rng.uniform(2.0, 3.5)),
        hairline=float(rng.uniform(30.0, 50.0)),
        noise_table=rng.standard_normal((1 << 14, 2)),
        noise_scales=scales,
        noise_offsets=rng.uniform(0.0, 1000.0, (len(scales), 3)),
        noise_amps=amps,
    )

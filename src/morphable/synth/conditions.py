"""Hard scan conditions: what real scanners and annotators do that the plain scanner does not.

:class:`ScanConditions` says which conditions a dataset gets; :data:`PRESETS` names two
mixes: ``"none"`` (the plain scanner: files byte-identical to a run without conditions)
and ``"hard"`` (all of them, the benchmark mix). Each condition, for one scan:

open mouths (``open_mouths``: the share of expressive scans)
    Expressive (non-neutral) scans open their mouths by a low-discrepancy rule
    (:func:`mouth_opens`: the share holds on any run of subjects, not only on average,
    and the seed picks which). Its mouth-opening
    expression mode (:data:`MOUTH_OPENING`: the procedural prior's ``lipsPart``,
    ICT-FaceKit's ``jawOpen``) is raised to a uniform intensity in that mode's range, so
    the lips part by several millimetres. With ``open_mouths > 0`` every scan's *lip gap*
    is removed: the prior triangles near the inner lip line stretched to more than
    :data:`GAP_STRETCH` times their closed-mouth area (:func:`lip_gap`). They are no
    surface; the camera sees through the gap into the head. Lip vertices keep their
    exact ground truth (they are prior vertices; only triangles between them go).
eye holes (``eye_holes``)
    Prior triangles whose template centroid lies inside an eye's lid polygon (iBUG
    36-41, 42-47, grown by :data:`EYE_MARGIN` mm) are photographed but not scanned
    (:func:`eye_openings`): the lid-margin landmarks lie on the rim of the hole.
rim triangles (``rim_triangles``)
    The scanner's rim and flying pixels (:mod:`~morphable.synth.scanner`): long thin
    triangles reaching in depth from grazing silhouettes towards the background.
beyond the face (``beyond_face``)
    Hair (a shell over the scalp, partly scanned) and shoulders (a torso under the
    neck), scanned but outside the ground truth (:func:`beyond_face`); the prior's own
    ears and neck are scanned as before. The scalp-hair holes of the plain scanner are
    then covered by the hair.
annotator points (``annotator``)
    The 68 points as a person clicks them in the photograph (``annotation_2d`` plus
    ``click_noise_px`` Gaussian noise), written as ``<stem>.annot.pts``. Eye-corner,
    lid and inner-lip points then fall on the rim of the eye holes and lip gap, the
    cheek contour on the silhouette: some of them just off the textured surface.

All draws come from a stream of their own (``default_rng([seed, subject, 1 + emotion
code, CONDITIONS_STREAM])``), so the prior's and the scanner's draws are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from morphable.geometry.ops import points_in_polygon, vertex_normals
from morphable.synth.albedo import SkinAlbedo
from morphable.synth.priors import FaceTopology
from morphable.synth.scanner import ExtraGeometry, Imperfections

__all__ = [
    "CONDITIONS_STREAM",
    "EYE_MARGIN",
    "GAP_STRETCH",
    "MOUTH_OPENING",
    "PRESETS",
    "ScanConditions",
    "beyond_face",
    "eye_openings",
    "lip_gap",
    "mouth_opens",
]

#: Fourth seed word of the conditions' random stream.
CONDITIONS_STREAM = 17
#: Mouth-opening expression modes and the intensity range an open mouth gets.
MOUTH_OPENING: dict[str, tuple[float, float]] = {
    "lipsPart": (0.7, 1.6),  # procedural: 4-10 mm between the lips
    "jawOpen": (0.25, 0.55),  # ICT-FaceKit
}
#: A mouth triangle stretched to more than this times its closed area is lip gap.
GAP_STRETCH = 1.6
#: mm the eye holes reach beyond the lid polygon (lashes and wet lid margins).
EYE_MARGIN = 0.5
_GOLDEN = (5.0**0.5 - 1.0) / 2.0  # the golden ratio, less 1
_SQRT2 = 2.0**0.5
_MOUTH_MARGIN = 4.0  # mm around the inner lip line within which lip gap may form
_HAIR_MIN = 0.2  # hair density above which the hair shell covers the scalp
_HAIR_THICKNESS = (4.0, 18.0)  # mm, range of a subject's hair thickness
_HAIR_SCANNED = 0.6  # about this share of the hair returns depth
_SHOULDER_SECTIONS = np.array(
    # y below the chin (mm), half-width a, depth c (front and back) of a torso section
    [[60.0, 62.0, 58.0], [85.0, 110.0, 80.0], [110.0, 165.0, 98.0], [140.0, 190.0, 104.0],
     [320.0, 195.0, 106.0]]
)  # fmt: skip


@dataclass(frozen=True)
class ScanConditions:
    """Which hard conditions a synthetic dataset gets (module docstring).

    Parameters
    ----------
    open_mouths : float
        Share of expressive scans with an open mouth, in [0, 1]; above 0 the lip gap of
        every scan whose lips part is a hole.
    eye_holes : bool
    rim_triangles : bool
    beyond_face : bool
        Hair and shoulders.
    annotator : bool
        Write ``<stem>.annot.pts``.
    click_noise_px : float
        The annotator's click noise, pixels per axis (standard deviation).
    """

    open_mouths: float = 0.0
    eye_holes: bool = False
    rim_triangles: bool = False
    beyond_face: bool = False
    annotator: bool = False
    click_noise_px: float = 1.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.open_mouths <= 1.0:
            raise ValueError(f"open_mouths must be in [0, 1], got {self.open_mouths!r}")
        if not self.click_noise_px > 0.0:
            raise ValueError(f"click_noise_px must be > 0, got {self.click_noise_px!r}")

    @property
    def active(self) -> bool:
        """Whether any condition is on (else the scans are the plain scanner's)."""
        return bool(
            self.open_mouths > 0
            or self.eye_holes
            or self.rim_triangles
            or self.beyond_face
            or self.annotator
        )

    @classmethod
    def preset(cls, name: str, **overrides) -> ScanConditions:
        """The named mix of :data:`PRESETS`, with ``overrides`` replacing its fields."""
        try:
            conditions = PRESETS[name]
        except KeyError:
            raise ValueError(f"unknown conditions {name!r}; known: {', '.join(PRESETS)}") from None
        return replace(conditions, **overrides)


#: Named mixes: ``"none"``, the plain scanner; ``"hard"``, the benchmark mix.
PRESETS: dict[str, ScanConditions] = {
    "none": ScanConditions(),
    "hard": ScanConditions(
        open_mouths=0.5, eye_holes=True, rim_triangles=True, beyond_face=True, annotator=True
    ),
}


def mouth_opens(subject: int, emotion_code: int, share: float, *, seed: int = 0) -> bool:
    """Whether this scan gets an open mouth (``emotion_code`` 0, neutral, never does).

    Scan ``i = 5 * subject + emotion_code`` opens when ``frac(i * g + seed * sqrt 2) <
    share`` (``g`` the golden ratio less 1): a low-discrepancy sequence, so the share
    holds on any run of subjects, and other subjects open their mouths under another
    seed.

    Examples
    --------
    >>> opens = [mouth_opens(s, e, 0.5) for s in range(30) for e in (1, 2)]
    >>> 0.4 < sum(opens) / len(opens) < 0.6
    True
    """
    if emotion_code == 0 or share <= 0.0:
        return False
    index = 5 * subject + emotion_code
    return bool((index * _GOLDEN + seed * _SQRT2) % 1.0 < share)


def open_mouth(
    expression: np.ndarray, names: tuple[str, ...], rng: np.random.Generator
) -> np.ndarray:
    """``expression`` with its mouth-opening mode raised to a random open intensity.

    Raises
    ------
    ValueError
        If the prior has none of the :data:`MOUTH_OPENING` modes.
    """
    for name, (low, high) in MOUTH_OPENING.items():
        if name in names:
            opened = np.array(expression, dtype=np.float64, copy=True)
            j = names.index(name)
            opened[j] = max(opened[j], rng.uniform(low, high))
            return opened
    raise ValueError(f"the prior has no mouth-opening mode ({', '.join(MOUTH_OPENING)})")


def _areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p = points[triangles]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def lip_gap(topology: FaceTopology, closed: np.ndarray, opened: np.ndarray) -> np.ndarray:
    """(m,) bool: the prior triangles a parted mouth has no surface for.

    The inner lip line is the mean of the upper and lower inner lip landmarks (iBUG
    60-64 and 64-67-60, template frame, interpolated in x). Gap triangles have corners
    on both sides of it (template y), lie between the mouth corners (iBUG 60, 64) within
    :data:`_MOUTH_MARGIN` mm of it, in front of the mouth corners' depth less 15 mm, and
    are stretched in ``opened`` to more than :data:`GAP_STRETCH` times their area in
    ``closed`` (the same subject, neutral). The inner lip landmarks are the vertex rows
    next to that line, so they keep their lip triangles and lie on the gap's rim.

    Parameters
    ----------
    topology : FaceTopology
    closed, opened : (n, 3) float64
        The subject's shape with a closed and with the scanned mouth, canonical frame.
    """
    template = topology.points
    lm = template[topology.landmarks]
    upper = lm[[60, 61, 62, 63, 64]]
    lower = lm[[60, 67, 66, 65, 64]]
    x = template[:, 0]
    line = 0.5 * (np.interp(x, upper[:, 0], upper[:, 1]) + np.interp(x, lower[:, 0], lower[:, 1]))
    above = template[:, 1] > line
    tri = topology.triangles
    centroid = template[tri].mean(axis=1)
    cx = centroid[:, 0]
    near = (cx > lm[60, 0]) & (cx < lm[64, 0])
    near &= np.abs(centroid[:, 1] - line[tri].mean(axis=1)) < _MOUTH_MARGIN
    near &= centroid[:, 2] > min(lm[60, 2], lm[64, 2]) - 15.0
    near &= above[tri].any(axis=1) & ~above[tri].all(axis=1)
    gap = np.zeros(len(tri), dtype=bool)
    at = np.flatnonzero(near)
    before = np.maximum(_areas(closed, tri[at]), 1e-9)
    gap[at] = _areas(opened, tri[at]) > GAP_STRETCH * before
    return gap


def eye_openings(topology: FaceTopology, *, margin: float = EYE_MARGIN) -> np.ndarray:
    """(m,) bool: prior triangles over the eyeballs, which the scanner does not scan.

    Those whose template centroid lies inside an eye's lid polygon (iBUG 36-41 or
    42-47, template x-y, grown by ``margin`` mm about its centre) and at most 25 mm
    behind the lid landmarks' mean depth (not the back of the head).
    """
    lm = topology.points[topology.landmarks]
    centroid = topology.points[topology.triangles].mean(axis=1)
    holes = np.zeros(len(centroid), dtype=bool)
    for eye in (slice(36, 42), slice(42, 48)):
        polygon = lm[eye, :2]
        middle = polygon.mean(axis=0)
        radius = np.linalg.norm(polygon - middle, axis=1, keepdims=True)
        grown = middle + (polygon - middle) * (1.0 + margin / np.maximum(radius, 1e-9))
        front = centroid[:, 2] > lm[eye, 2].mean() - 25.0
        holes |= front & points_in_polygon(centroid[:, :2], grown)
    return holes


def _smooth_noise(points: np.ndarray, rng: np.random.Generator, wavelength: float) -> np.ndarray:
    """(p,) smooth random field about in [-1, 1]: a sum of 8 random plane waves."""
    directions = rng.normal(size=(8, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    phases = rng.uniform(0.0, 2.0 * np.pi, 8)
    waves = np.cos(points @ directions.T * (2.0 * np.pi / wavelength) + phases)
    return waves.sum(axis=1) / np.sqrt(8.0 / 2.0) / 2.0


def beyond_face(
    topology: FaceTopology, points: np.ndarray, albedo: SkinAlbedo, rng: np.random.Generator
) -> ExtraGeometry:
    """Hair and shoulders for one subject, canonical frame (module docstring).

    Hair
        A copy of the scalp (the prior triangles whose corners all have hair density
        above :data:`_HAIR_MIN` at the template) moved out along the shape's vertex
        normals by ``T * smoothstep(density) * (1 + 0.4 * noise)`` with ``T`` uniform in
        :data:`_HAIR_THICKNESS` mm and a smooth noise of 40 mm wavelength; the albedo's
        hair colour with 25 % strand noise; scanned where a second smooth field (25 mm)
        is in its upper :data:`_HAIR_SCANNED` share.
    Shoulders
        A torso of superelliptic sections (:data:`_SHOULDER_SECTIONS`: depth below the
        chin, half-width, depth) under the neck, centred on the neck's axis 15 mm
        behind it, swept over the front 250 degrees; one random clothing colour with
        fine noise. It moves rigidly with the head.

    Parameters
    ----------
    topology : FaceTopology
    points : (n, 3) float64
        The subject's shape, canonical frame, mm.
    albedo : SkinAlbedo
    rng : numpy.random.Generator

    Returns
    -------
    ExtraGeometry
    """
    template = topology.points
    density = albedo.hair_density(template)
    in_shell = density > _HAIR_MIN
    shell_tri = topology.triangles[in_shell[topology.triangles].all(axis=1)]
    shell = np.unique(shell_tri)
    remap = np.full(len(template), -1, dtype=np.int64)
    remap[shell] = np.arange(len(shell))
    normals = vertex_normals(points, topology.triangles)[shell]
    thickness = rng.uniform(*_HAIR_THICKNESS)
    ramp = np.clip((density[shell] - _HAIR_MIN) / (0.7 - _HAIR_MIN), 0.0, 1.0)
    bumps = 1.0 + 0.4 * _smooth_noise(template[shell], rng, 40.0)
    offset = np.maximum(thickness * ramp * ramp * (3.0 - 2.0 * ramp) * bumps, 0.5)
    hair_points = points[shell] + offset[:, None] * normals
    strands = 1.0 + 0.25 * _smooth_noise(template[shell] * [4.0, 0.5, 4.0], rng, 6.0)
    hair_colours = np.clip(albedo.hair[None, :] * strands[:, None], 0.0, 1.0)
    patches = _smooth_noise(template[shell], rng, 25.0)
    hair_scanned = patches > np.quantile(patches, 1.0 - _HAIR_SCANNED)

    lm = points[topology.landmarks]
    chin_y = lm[8, 1]
    neck = points[points[:, 1] < chin_y - 60.0]
    axis_x = float(np.median(neck[:, 0])) if len(neck) else 0.0
    axis_z = float(np.median(neck[:, 2])) - 15.0 if len(neck) else lm[8, 2] - 90.0
    n_rows, n_cols = 40, 96
    depth_below = np.linspace(_SHOULDER_SECTIONS[0, 0], _SHOULDER_SECTIONS[-1, 0], n_rows)
    a = np.interp(depth_below, _SHOULDER_SECTIONS[:, 0], _SHOULDER_SECTIONS[:, 1])
    c = np.interp(depth_below, _SHOULDER_SECTIONS[:, 0], _SHOULDER_SECTIONS[:, 2])
    theta = np.radians(np.linspace(-125.0, 125.0, n_cols))
    st, ct = np.sin(theta)[None, :], np.cos(theta)[None, :]
    power = 2.6
    r = (np.abs(st / a[:, None]) ** power + np.abs(ct / c[:, None]) ** power) ** (-1.0 / power)
    torso = np.stack(
        [axis_x + r * st, np.broadcast_to(chin_y - depth_below[:, None], r.shape),
         axis_z + r * ct],
        axis=-1,
    ).reshape(-1, 3)  # fmt: skip
    i, j = np.meshgrid(np.arange(n_rows - 1), np.arange(n_cols - 1), indexing="ij")
    v00 = (i * n_cols + j).ravel()
    v01, v10 = v00 + 1, v00 + n_cols
    v11 = v10 + 1
    # rows go down and columns from the right (-x) side round the front: outward winding
    torso_tri = np.concatenate([np.stack([v00, v10, v01], 1), np.stack([v01, v10, v11], 1)])
    cloth = rng.uniform(0.1, 0.7, 3)
    weave = 1.0 + 0.06 * _smooth_noise(torso, rng, 8.0)
    torso_colours = np.clip(cloth[None, :] * weave[:, None], 0.0, 1.0)

    return ExtraGeometry(
        points=np.vstack([hair_points, torso]),
        triangles=np.vstack([remap[shell_tri], torso_tri + len(shell)]).astype(np.int64),
        colours=np.vstack([hair_colours, torso_colours]),
        scannable=np.concatenate([hair_scanned, np.ones(len(torso), dtype=bool)]),
    )


def imperfections(
    conditions: ScanConditions,
    topology: FaceTopology,
    closed: np.ndarray,
    points: np.ndarray,
    albedo: SkinAlbedo,
    rng: np.random.Generator,
) -> Imperfections:
    """The scanner's :class:`~morphable.synth.scanner.Imperfections` for one scan.

    Parameters
    ----------
    conditions : ScanConditions
    topology : FaceTopology
    closed : (n, 3) float64
        The subject's neutral shape (for the lip gap), canonical frame, mm.
    points : (n, 3) float64
        The scanned shape.
    albedo : SkinAlbedo
    rng : numpy.random.Generator
        The conditions' stream.
    """
    absent = lip_gap(topology, closed, points) if conditions.open_mouths > 0 else None
    unscanned = eye_openings(topology) if conditions.eye_holes else None
    extra = beyond_face(topology, points, albedo, rng) if conditions.beyond_face else None
    return Imperfections(
        rng=rng,
        absent=absent,
        unscanned=unscanned,
        extra=extra,
        rim=conditions.rim_triangles,
        annotator_noise=conditions.click_noise_px if conditions.annotator else 0.0,
    )

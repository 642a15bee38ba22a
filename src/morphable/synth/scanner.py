"""A pseudo-3D scanner in the manner of BU-4DFE's: one frontal pinhole camera, depth from a
z-buffer, a new grid topology per scan, and a colour photograph as the texture.

Frames
    The subject's shape arrives in the prior's canonical frame. The scanner poses it,
    ``p_scan = R @ p + t`` (``R`` from Euler angles in the order of
    :mod:`morphable.geometry.conventions`), and the scan is written in that *scan frame*:
    canonical axes (x to the image right, y up, z towards the camera), mm, the camera
    centre at ``camera_centre`` looking along -z. A scan-frame point ``(X, Y, Z)`` is seen at
    pixel ``x = cx + f (X - Cx) / (Cz - Z)``, ``y = cy - f (Y - Cy) / (Cz - Z)`` (pixel
    centres at integers, y down).

Scanning (one call of :func:`scan`)
    1. Rasterise the posed true mesh with perspective-correct barycentrics
       (:func:`morphable.raster.rasterise`), so each pixel's visible surface point is an
       exact barycentric combination of its true triangle's corners.
    2. Render the photograph: the subject's albedo (a function of template-frame position)
       under a random key light from above the horizon (Lambert with cast shadows from a
       shadow map + a weak Blinn-Phong highlight) plus a sky-like environment light whose
       occlusion is taken from shadow maps in :data:`_SKY_DIRECTIONS` directions (so eye
       sockets, nostrils, mouth corners and the neck under the jaw are darker, as in a
       photograph), over a backdrop with soft blotches and a vignette; then a
       face-metered exposure (gain ``sqrt(0.5 / median face luminance)``, within
       0.7-2.0), sensor noise and a slight optical blur (the rasteriser itself does not
       anti-alias).
    3. Keep a pixel of the vertex grid (every ``step``-th pixel) unless it sees nothing, sees
       the surface at a grazing angle (``normal · view < grazing_cos``), sees hair, or
       is too dark to scan (pupils), or falls in one of a few random blob holes.
    4. Each kept pixel becomes a vertex: the surface point moved along its camera ray by
       Gaussian depth noise. Two triangles per 2 x 2 block of kept pixels, dropping those
       across depth discontinuities; unreferenced vertices are removed. Texture
       coordinates point at each vertex's pixel of the photograph.

Imperfections
    ``imperfections=``, :class:`Imperfections`; none by default, and then the scan is
    exactly the one described above.

    * ``absent`` prior triangles are no surface at all (the skin a parted mouth would need
      between its lips): neither photographed nor scanned; the camera looks through them
      into the head, which the scanner drops (it faces away) and the photograph shows dark.
    * ``unscanned`` prior triangles are photographed but return no depth (the eyeballs:
      a structured-light scanner sees no surface on the cornea).
    * ``extra`` geometry (hair, shoulders) is photographed and scanned like the face but
      has no ground truth: its scan vertices have ``triangle == -1`` and ``source == 1``.
    * ``rim``: pixels down to ``normal · view`` :data:`_RIM_COS` are kept with their depth
      noise grown as ``grazing_cos / (normal · view)`` (up to :data:`_RIM_NOISE_MAX` x),
      and grid pixels just beyond a grazing silhouette become "flying pixels" with
      probability :data:`_FLYAWAY_P`: a vertex on that pixel's ray, farther than its
      surface neighbour by an exponential depth of mean :data:`_FLYAWAY_DEPTH` mm. Their
      triangles, kept whatever their depth span, are the long thin fins a
      structured-light scanner leaves at silhouettes (``source == 2``, no ground truth).
    * ``annotator_noise`` > 0: the 68 points as a person clicks them in the photograph
      (``annotation_2d`` plus Gaussian noise of that many pixels per axis, clipped at
      3 sigma), with whether each lands on the scan's textured surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.geometry import TexturedMesh
from morphable.geometry.conventions import pixel_to_uv
from morphable.geometry.ops import triangle_normals, vertex_normals
from morphable.imaging.camera import Pinhole, ViewCamera
from morphable.imaging.lighting import shadow_fraction, sky_irradiance
from morphable.imaging.render import rasterise_view
from morphable.raster import rasterise
from morphable.synth.albedo import SkinAlbedo
from morphable.synth.priors import FaceTopology
from morphable.transforms.rotation import euler_to_rotation

__all__ = [
    "OUTLINE_LANDMARKS",
    "ExtraGeometry",
    "Imperfections",
    "Pose",
    "ScanTruth",
    "ScannerConfig",
    "SyntheticScan",
    "scan",
]


_OCCLUSION_TOLERANCE = 2.0  # mm nearer than a landmark that still counts as "not in front"
_SHADOW_PIXEL = 0.5  # mm, shadow-map resolution
_SHADOW_BIAS = 1.5  # mm behind the shadow map that still counts as lit (self-shadow acne)
_CAVITY = np.array([0.10, 0.04, 0.04])  # colour of back-facing surface seen through a hole
_LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance weights
_SKY_DIRECTIONS = 14  # shadow maps of the environment light's occlusion
_SENSOR_NOISE = 0.008  # standard deviation of the photograph's pixel noise
_BLUR_SIGMA = 0.6  # pixels, the photograph's optical blur
_EXPOSURE_TARGET = 0.5  # median face luminance the auto-exposure aims at

#: iBUG indices annotated on the visible face outline (the cheek part of the jaw contour,
#: 0-4 and 12-16), not at a fixed anatomical point: see :func:`_outline_landmarks`. The
#: chin and the lower jaw (5-11) face the camera in the scanner's poses and keep their
#: anatomical points (under the chin the surface turns away gradually: no outline there
#: would be better defined than the anatomical point).
OUTLINE_LANDMARKS = np.array([0, 1, 2, 3, 4, 12, 13, 14, 15, 16])
_MARCH_BAND = 0.6  # mm, half-width of a marching line (template frame)
_MARCH_INWARD = 40.0  # mm a contour point may move towards the face centre
_MARCH_OUTWARD = 30.0  # mm it may move away from it
_MARCH_BEHIND = 28.0  # mm behind its anatomical point (template z) it may move back
_EAR_FRONT_Z = 10.0  # template z (mm) of the front of the ears, in both priors' frames
_RIM_COS = 0.03  # with rim imperfections, pixels are kept down to this normal · view
_RIM_NOISE_MAX = 10.0  # ... with their depth noise grown by at most this factor
_FLYAWAY_FACING = 0.35  # a flying pixel borders a kept pixel seen below this normal · view
_FLYAWAY_P = 0.3  # chance that such a border pixel becomes a flying pixel
_FLYAWAY_DEPTH = 12.0  # mm, mean of its exponential depth beyond its surface neighbour
_ANNOTATOR_CLIP = 3.0  # annotator click noise is clipped at this many standard deviations

#: ``ScanTruth.source`` values: what each scan vertex is.
SOURCE_FACE, SOURCE_EXTRA, SOURCE_FLYAWAY = 0, 1, 2


@dataclass(frozen=True)
class ScannerConfig:
    """Camera, pose and imperfection settings of the simulated scanner.

    Parameters
    ----------
    width, height : int
        Photograph (texture) size, pixels.
    focal : float
        Focal length, pixels.
    camera_centre : (float, float, float)
        Camera centre in the scan frame, mm (it looks along -z).
    step : int
        One vertex per ``step`` x ``step`` pixels of the photograph.
    depth_noise : float
        Standard deviation of the noise along each camera ray, mm.
    grazing_cos : float
        Pixels whose true surface normal makes ``normal · view`` below this are holes.
    max_yaw, max_pitch, max_roll : float
        Pose angles are uniform in ``±max``, degrees.
    max_offset : (float, float, float)
        Translation is uniform in ``±max_offset``, mm.
    blob_holes : (int, int)
        The number of random blob holes is uniform in this inclusive range.
    blob_radius : (float, float)
        Their radii, pixels of the photograph.
    discontinuity : float
        Triangles whose corners' camera depths differ by more than this many grid
        spacings (mm at that depth) are dropped.
    hair_holes : bool
        Drop pixels on scalp hair (structured-light scanners fail there).
    dark_threshold : float
        Drop pixels whose albedo luminance is below this (pupils: too dark to scan).
    """

    width: int = 640
    height: int = 800
    focal: float = 1300.0
    camera_centre: tuple[float, float, float] = (0.0, 0.0, 650.0)
    step: int = 2
    depth_noise: float = 0.2
    grazing_cos: float = 0.2
    max_yaw: float = 25.0
    max_pitch: float = 12.0
    max_roll: float = 6.0
    max_offset: tuple[float, float, float] = (10.0, 10.0, 20.0)
    blob_holes: tuple[int, int] = (1, 4)
    blob_radius: tuple[float, float] = (4.0, 16.0)
    discontinuity: float = 4.0
    hair_holes: bool = True
    dark_threshold: float = 0.04

    @property
    def intrinsics(self) -> np.ndarray:
        """(3, 3) camera matrix ``[[f, 0, cx], [0, -f, cy], [0, 0, 1]]`` acting on
        ``(X - Cx, Y - Cy, Cz - Z)``."""
        cx, cy = (self.width - 1) / 2.0, (self.height - 1) / 2.0
        return np.array([[self.focal, 0.0, cx], [0.0, -self.focal, cy], [0.0, 0.0, 1.0]])

    @property
    def camera(self) -> ViewCamera:
        """The scanner's camera: scan frame -> view frame by ``-camera_centre``
        (no rotation), then a pinhole at the image centre ``((w - 1) / 2, (h - 1) / 2)``."""
        centre = np.asarray(self.camera_centre, dtype=np.float64)
        principal = ((self.width - 1) / 2.0, (self.height - 1) / 2.0)
        return ViewCamera(None, -centre, Pinhole(self.focal, principal))

    def project(self, points: np.ndarray) -> np.ndarray:
        """(p, 3) pixel ``(x, y)`` and camera depth ``Cz - Z`` (mm) of scan-frame points."""
        return self.camera.screen(points)


@dataclass(frozen=True)
class Pose:
    """A rigid pose ``p_scan = R @ p_canonical + t``.

    Parameters
    ----------
    pitch, yaw, roll : float
        Degrees, conventions' Euler order and signs.
    translation : (3,) float64
        mm.
    """

    pitch: float
    yaw: float
    roll: float
    translation: np.ndarray

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) float64 rotation matrix."""
        return euler_to_rotation(*np.radians([self.pitch, self.yaw, self.roll]))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) canonical-frame points to the scan frame."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    @classmethod
    def sample(cls, config: ScannerConfig, rng: np.random.Generator) -> Pose:
        """A uniformly random pose within the config's ranges."""
        pitch, yaw, roll = rng.uniform(-1.0, 1.0, 3) * [
            config.max_pitch,
            config.max_yaw,
            config.max_roll,
        ]
        t = rng.uniform(-1.0, 1.0, 3) * np.asarray(config.max_offset)
        return cls(float(pitch), float(yaw), float(roll), t)


@dataclass(frozen=True, eq=False)
class ScanTruth:
    """What the scanner knows and the pipeline must find.

    Parameters
    ----------
    points : (n, 3) float64
        The true mesh on the prior's topology, scan frame, mm.
    triangle : (p,) int64
        For each scan vertex, the prior triangle it was sampled from.
    barycentric : (p, 3) float64
        Its barycentric coordinates in that triangle (3D weights of the true surface
        point, before noise).
    noise : (p,) float64
        The signed depth noise added along the camera ray, mm (positive = away from the
        camera).
    pixel : (p, 2) int64
        The photograph pixel ``(x, y)`` of each scan vertex.
    landmarks_3d : (68, 3) float64
        iBUG landmarks on the true mesh, scan frame, mm.
    landmarks_2d : (68, 2) float64
        Their projections into the photograph, pixels (0-based, centres at integers).
    landmarks_visible : (68,) bool
        False where the landmark faces away from the camera or the head itself hides it:
        at all four pixel centres around its projection the z-buffer holds a surface more
        than 2 mm nearer than the landmark.
    pose : Pose
    annotation_2d : (68, 2) float64
        The 68 points where an iBUG / 300-W annotator marks them in the photograph:
        ``landmarks_2d`` except the cheek contour (:data:`OUTLINE_LANDMARKS`, iBUG 0-4
        and 12-16), which lies on the visible outline of the face (see
        :func:`_outline_landmarks`), pixels.
    annotation_3d : (68, 3) float64
        The visible surface point under each of them, scan frame, mm (for 5-67 the
        same as ``landmarks_3d``).
    annotation_visible : (68,) bool
        ``landmarks_visible``, except that a cheek-contour point is visible when its
        marching line is (it is then on the outline by construction).
    source : (p,) int8, optional
        With imperfections: what each scan vertex is, :data:`SOURCE_FACE` (0, on the
        true surface: ``triangle`` and ``barycentric`` hold), :data:`SOURCE_EXTRA` (1,
        hair or shoulders) or :data:`SOURCE_FLYAWAY` (2, a flying pixel); for 1 and 2
        ``triangle`` is -1, ``barycentric`` and ``noise`` are 0.
    absent_triangles, unscanned_triangles : (m,) bool, optional
        The imperfections' prior-triangle masks (lip gap; eyes), as scanned.
    annotator_2d : (68, 2) float64, optional
        The points as a person clicks them, pixels (see the module docstring).
    annotator_on_surface : (68,) bool, optional
        Whether the pixel nearest each lies inside a scan triangle's texture footprint.
    annotator_offset_px : (68,) float64, optional
        Its distance to the nearest pixel that does, pixels (0 where on the surface).
    """

    points: np.ndarray
    triangle: np.ndarray
    barycentric: np.ndarray
    noise: np.ndarray
    pixel: np.ndarray
    landmarks_3d: np.ndarray
    landmarks_2d: np.ndarray
    landmarks_visible: np.ndarray
    pose: Pose
    annotation_2d: np.ndarray
    annotation_3d: np.ndarray
    annotation_visible: np.ndarray
    source: np.ndarray | None = None
    absent_triangles: np.ndarray | None = None
    unscanned_triangles: np.ndarray | None = None
    annotator_2d: np.ndarray | None = None
    annotator_on_surface: np.ndarray | None = None
    annotator_offset_px: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class ExtraGeometry:
    """Geometry beyond the face (hair, shoulders): scanned, not in correspondence.

    Parameters
    ----------
    points : (q, 3) float64
        Canonical frame (posed with the face), mm.
    triangles : (r, 3) int64
        Counter-clockwise seen from outside.
    colours : (q, 3) float64
        Albedo, RGB in [0, 1].
    scannable : (q,) bool
        Where the scanner returns depth (hair only in part); interpolated per pixel.
    """

    points: np.ndarray
    triangles: np.ndarray
    colours: np.ndarray
    scannable: np.ndarray


@dataclass(frozen=True, eq=False)
class Imperfections:
    """What a hard scan adds to the scanner's usual holes and noise (module docstring).

    Parameters
    ----------
    rng : numpy.random.Generator
        Every draw the imperfections need (flying pixels, annotator clicks), so that the
        scanner's own stream is left as it is.
    absent : (m,) bool, optional
        Prior triangles with no surface (a parted mouth's lip gap).
    unscanned : (m,) bool, optional
        Prior triangles photographed but not scanned (eyes).
    extra : ExtraGeometry, optional
    rim : bool
        Grazing-angle rim pixels and flying pixels.
    annotator_noise : float
        Standard deviation of an annotator's clicks, pixels per axis; 0: no annotator.
    """

    rng: np.random.Generator
    absent: np.ndarray | None = None
    unscanned: np.ndarray | None = None
    extra: ExtraGeometry | None = None
    rim: bool = False
    annotator_noise: float = 0.0


@dataclass(frozen=True, eq=False)
class SyntheticScan:
    """A simulated raw scan and its ground truth."""

    mesh: TexturedMesh
    truth: ScanTruth


def _smooth_field(shape: tuple[int, int], cell: int, rng: np.random.Generator) -> np.ndarray:
    """(h, w) smooth random field in about [-1, 1]: bicubic-ish upsampled lattice noise."""
    from scipy.ndimage import zoom

    h, w = shape
    coarse = rng.standard_normal((h // cell + 3, w // cell + 3))
    fine = zoom(coarse, cell, order=3, mode="nearest")
    return np.clip(fine[:h, :w] / 1.5, -1.0, 1.0)


def _background(
    config: ScannerConfig, rng: np.random.Generator, photo_rng: np.random.Generator
) -> np.ndarray:
    """(h, w, 3) float photographic backdrop.

    A vertical gradient with mild noise (drawn from ``rng``, as before), plus soft
    out-of-focus blotches of two sizes with their own tints and a vignette (drawn from
    ``photo_rng``): a studio backdrop is not a flat colour.
    """
    top = rng.uniform(0.25, 0.55, 3)
    bottom = top * rng.uniform(0.6, 0.9)
    ramp = np.linspace(0.0, 1.0, config.height)[:, None, None]
    image = top + (bottom - top) * ramp
    image = np.broadcast_to(image, (config.height, config.width, 3)).copy()
    image += rng.normal(0.0, 0.01, (config.height, config.width, 1))
    shape = (config.height, config.width)
    for cell, amount in ((160, 0.12), (40, 0.05)):
        tint = 1.0 + photo_rng.normal(0.0, 0.15, 3)
        image *= 1.0 + amount * _smooth_field(shape, cell, photo_rng)[..., None] * tint
    gy, gx = np.mgrid[0 : config.height, 0 : config.width]
    r2 = ((gx - config.width / 2) / config.width) ** 2
    r2 = r2 + ((gy - config.height / 2) / config.height) ** 2
    image *= (1.0 - photo_rng.uniform(0.2, 0.5) * r2)[..., None]
    return image


def _light(rng: np.random.Generator) -> tuple[np.ndarray, float, float, np.ndarray]:
    """Direction (towards the light), ambient, diffuse strength, RGB tint.

    The key light is above the horizon (elevation 5-45 degrees), as indoors and outdoors
    photographs mostly are: the shadow under the jaw and the nose then falls as in them.
    """
    elevation = np.radians(rng.uniform(5.0, 45.0))
    azimuth = np.radians(rng.uniform(-40.0, 40.0))
    direction = np.array(
        [
            np.sin(azimuth) * np.cos(elevation),
            np.sin(elevation),
            np.cos(azimuth) * np.cos(elevation),
        ]
    )
    ambient = rng.uniform(0.3, 0.5)
    diffuse = rng.uniform(0.6, 0.8)
    tint = 1.0 + rng.normal(0.0, 0.03, 3)
    return direction, ambient, diffuse, tint


def _lit(
    points: np.ndarray, triangles: np.ndarray, surface: np.ndarray, direction: np.ndarray
) -> np.ndarray:
    """(p,) fraction of the key light reaching ``surface`` points
    (:func:`~morphable.imaging.lighting.shadow_fraction`, :data:`_SHADOW_PIXEL` mm map
    pixels, :data:`_SHADOW_BIAS` mm bias)."""
    return shadow_fraction(
        points, triangles, surface, direction, pixel=_SHADOW_PIXEL, bias=_SHADOW_BIAS
    )


def _sky(
    points: np.ndarray, triangles: np.ndarray, surface: np.ndarray, normal: np.ndarray
) -> np.ndarray:
    """(p,) environment irradiance at ``surface`` with its occlusion, about 1 in the open
    (:func:`~morphable.imaging.lighting.sky_irradiance` over :data:`_SKY_DIRECTIONS`
    directions, scan frame)."""
    return sky_irradiance(
        points,
        triangles,
        surface,
        normal,
        directions=_SKY_DIRECTIONS,
        pixel=_SHADOW_PIXEL,
        bias=_SHADOW_BIAS,
    )


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    from scipy.ndimage import gaussian_filter

    return gaussian_filter(image, sigma=(sigma, sigma, 0.0), mode="nearest")


def _outline_landmarks(
    topology: FaceTopology,
    posed: np.ndarray,
    rotation: np.ndarray,
    template: np.ndarray,
    surface: np.ndarray,
    pixels: np.ndarray,
    facing: np.ndarray,
    config: ScannerConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Jaw-contour points on the visible face outline ("landmark marching").

    iBUG / 300-W annotators put the contour points on the outline of the face as the
    photograph shows it, not on fixed anatomical points: when the head turns, the far
    cheek's points move onto its silhouette and the near cheek's back towards the ear.
    As in 3DDFA's landmark marching (Zhu et al., CVPR 2016), each contour point ``k`` of
    :data:`OUTLINE_LANDMARKS`
    owns a marching line on the template: the template surface within
    :data:`_MARCH_BAND` mm of the horizontal (template x) line through the anatomical
    point, outwards on its side, from
    :data:`_MARCH_INWARD` mm inside to :data:`_MARCH_OUTWARD` mm outside it, no more
    than :data:`_MARCH_BEHIND` mm behind it (template z: the chin's line ends under the
    chin, not on the neck) and not behind the front of the ears (template z
    :data:`_EAR_FRONT_Z`; the side of the face, as the near cheek of a turned head shows
    it, ends there). The annotated point is the pixel of the line, among the
    visible front-facing surface in the z-buffer, farthest along the image direction of
    that outward normal: the silhouette where the line passes one, else the line's
    visible end.

    Parameters
    ----------
    topology : FaceTopology
    posed : (n, 3) float64
        True mesh, scan frame.
    rotation : (3, 3) float64
        Pose rotation (template axes to the scan frame).
    template, surface : (p, 3) float64
        Template-frame and scan-frame position of the surface seen at each covered pixel.
    pixels : (p, 2) float64
        Those pixels (x, y).
    facing : (p,) float64
        ``normal · view`` of their triangles.
    config : ScannerConfig

    Returns
    -------
    points_2d : (10, 2) float64
        Pixels of the :data:`OUTLINE_LANDMARKS`; the anatomical projection where the line
        is not seen at all.
    points_3d : (10, 3) float64
        The surface point at each (the anatomical point where not seen).
    seen : (10,) bool
        Whether the line is seen.
    """
    jaw = topology.points[topology.landmarks[OUTLINE_LANDMARKS]]
    # horizontal marching lines (template x), outwards on each point's side
    normal = np.zeros((len(jaw), 2))
    normal[:, 0] = np.sign(jaw[:, 0])
    anatomical = posed[topology.landmarks[OUTLINE_LANDMARKS]]
    points_2d = config.project(anatomical)[:, :2]
    points_3d = anatomical.copy()
    seen = np.zeros(len(jaw), dtype=bool)
    front = facing > 0.0
    for k, (p, n) in enumerate(zip(jaw, normal, strict=True)):
        rel = template[:, :2] - p[:2]
        along = rel @ n
        across = rel[:, 0] * n[1] - rel[:, 1] * n[0]
        band = np.flatnonzero(
            front
            & (np.abs(across) < _MARCH_BAND)
            & (along > -_MARCH_INWARD)
            & (along < _MARCH_OUTWARD)
            & (template[:, 2] > max(p[2] - _MARCH_BEHIND, _EAR_FRONT_Z))
        )
        if not len(band):
            continue
        # image direction of the outward normal at the anatomical point (y down)
        tip = config.project(np.vstack([anatomical[k], anatomical[k] + rotation[:, :2] @ n]))
        direction = tip[1, :2] - tip[0, :2]
        best = band[np.argmax(pixels[band] @ direction)]
        points_2d[k], points_3d[k], seen[k] = pixels[best], surface[best], True
    return points_2d, points_3d, seen


def _scene(
    posed: np.ndarray, triangles: np.ndarray, pose: Pose, imp: Imperfections
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The surfaces in front of the camera: the face less its absent triangles, + extras.

    Returns scene points (n + q, 3), scene triangles (M, 3), each scene triangle's prior
    triangle (M,) (-1 for extra geometry), extra colours per scene vertex (n + q, 3) and
    scannability per scene vertex (n + q,) float.
    """
    kept = np.arange(len(triangles))
    if imp.absent is not None:
        kept = np.flatnonzero(~np.asarray(imp.absent, dtype=bool))
    n = len(posed)
    scene_triangles, owner = triangles[kept], kept
    colours, scannable = np.zeros((n, 3)), np.ones(n)
    points = posed
    if imp.extra is not None:
        extra = imp.extra
        points = np.vstack([posed, pose.apply(extra.points)])
        scene_triangles = np.vstack([scene_triangles, np.asarray(extra.triangles) + n])
        owner = np.concatenate([owner, np.full(len(extra.triangles), -1, dtype=np.int64)])
        colours = np.vstack([colours, extra.colours])
        scannable = np.concatenate([scannable, np.asarray(extra.scannable, dtype=np.float64)])
    return points, scene_triangles, owner, colours, scannable


def _flying_pixels(
    grid_keep: np.ndarray,
    grid_facing: np.ndarray,
    node_depth: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid nodes that become flying pixels: ``(rows, cols, camera depth)``.

    A node not kept whose 4-neighbour is kept and seen at a grazing angle
    (``normal · view`` < :data:`_FLYAWAY_FACING`) becomes one with probability
    :data:`_FLYAWAY_P`, at that neighbour's depth (the first of up, down, left, right)
    plus an exponential depth of mean :data:`_FLYAWAY_DEPTH` mm.
    """
    rows, cols = grid_keep.shape
    grazing = grid_keep & (np.nan_to_num(grid_facing, nan=1.0) < _FLYAWAY_FACING)
    source = np.full(grid_keep.shape, -1.0)
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        shifted = np.zeros(grid_keep.shape, dtype=bool)
        depth = np.full(grid_keep.shape, -1.0)
        r0, r1 = max(dr, 0), rows + min(dr, 0)
        c0, c1 = max(dc, 0), cols + min(dc, 0)
        shifted[r0 - dr : r1 - dr, c0 - dc : c1 - dc] = grazing[r0:r1, c0:c1]
        depth[r0 - dr : r1 - dr, c0 - dc : c1 - dc] = node_depth[r0:r1, c0:c1]
        take = shifted & (source < 0) & ~grid_keep
        source[take] = depth[take]
    r, c = np.nonzero(source > 0)
    chosen = rng.random(len(r)) < _FLYAWAY_P
    extra = rng.exponential(_FLYAWAY_DEPTH, len(r))
    return r[chosen], c[chosen], source[r, c][chosen] + extra[chosen]


def _annotator(
    annotation_2d: np.ndarray,
    mesh_pixels: np.ndarray,
    faces: np.ndarray,
    config: ScannerConfig,
    noise: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Annotator clicks, whether each is on the textured surface, and how far off, px."""
    from scipy.ndimage import distance_transform_edt

    clicks = annotation_2d + np.clip(
        rng.normal(0.0, noise, annotation_2d.shape), -_ANNOTATOR_CLIP * noise,
        _ANNOTATOR_CLIP * noise,
    )
    screen = np.column_stack([mesh_pixels.astype(np.float64), np.ones(len(mesh_pixels))])
    footprint = rasterise(screen, faces, config.width, config.height).triangle >= 0
    offset = distance_transform_edt(~footprint)
    ix = np.clip(np.round(clicks[:, 0]).astype(int), 0, config.width - 1)
    iy = np.clip(np.round(clicks[:, 1]).astype(int), 0, config.height - 1)
    return clicks, footprint[iy, ix], offset[iy, ix].astype(np.float64)


def scan(
    points: np.ndarray,
    topology: FaceTopology,
    albedo: SkinAlbedo,
    rng: np.random.Generator,
    *,
    config: ScannerConfig | None = None,
    pose: Pose | None = None,
    imperfections: Imperfections | None = None,
) -> SyntheticScan:
    """Scan a face shape: a textured grid mesh in the scan frame and its ground truth.

    Parameters
    ----------
    points : (n, 3) float
        The subject's true shape on ``topology``, canonical frame, mm.
    topology : FaceTopology
        The prior's topology (triangles, landmarks; ``topology.points`` is the template
        at which ``albedo`` is evaluated).
    albedo : SkinAlbedo
    rng : numpy.random.Generator
        Draws, in this order: pose (unless given), light, background, blob holes, noise.
        What only the photograph needs beyond that (backdrop blotches, sensor noise)
        comes from a stream spawned from it (``rng.spawn``), which leaves its draws, and
        so the scan's geometry, as they were.
    config : ScannerConfig, optional
    pose : Pose, optional
        A fixed pose instead of a random one.
    imperfections : Imperfections, optional
        Lip gap, eye holes, extra geometry, rim and flying pixels, annotator clicks
        (module docstring); their own draws come from ``imperfections.rng``.

    Returns
    -------
    SyntheticScan
        ``mesh``: per-vertex UV, texture = the photograph; ``truth``: :class:`ScanTruth`.

    Raises
    ------
    ValueError
        If ``points`` does not match the topology, or the scan sees too little surface.
    """
    config = config or ScannerConfig()
    imp = imperfections
    points = np.asarray(points, dtype=np.float64)
    if points.shape != topology.points.shape:
        raise ValueError(f"points must have shape {topology.points.shape}, got {points.shape}")
    if pose is None:
        pose = Pose.sample(config, rng)
    triangles = topology.triangles
    posed = pose.apply(points)
    centre = np.asarray(config.camera_centre, dtype=np.float64)
    scene_points, scene_triangles, owner = posed, triangles, None
    if imp is not None:
        scene_points, scene_triangles, owner, extra_colours, scannable = _scene(
            posed, triangles, pose, imp
        )

    # 1. visibility: perspective-correct z-buffer of the true surface
    screen, buffers = rasterise_view(
        scene_points, scene_triangles, config.camera, (config.width, config.height)
    )
    tri_img = buffers.triangle
    covered = tri_img >= 0
    ys, xs = np.nonzero(covered)
    tri = tri_img[ys, xs].astype(np.int64)
    bary = buffers.barycentric[ys, xs]
    corners = scene_triangles[tri]
    surface = np.einsum("pk,pkd->pd", bary, scene_points[corners])
    if owner is None:
        prior_tri, on_prior = tri, None
        template = np.einsum("pk,pkd->pd", bary, topology.points[corners])
        on_face_px = topology.face_mask[corners].all(axis=1)
    else:
        prior_tri = owner[tri]
        on_prior = prior_tri >= 0
        prior_corners = triangles[prior_tri[on_prior]]
        template = np.zeros_like(surface)
        template[on_prior] = np.einsum(
            "pk,pkd->pd", bary[on_prior], topology.points[prior_corners]
        )
        on_face_px = np.zeros(len(tri), dtype=bool)
        on_face_px[on_prior] = topology.face_mask[prior_corners].all(axis=1)
    view = centre - surface
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    facing = np.einsum("pd,pd->p", triangle_normals(scene_points, scene_triangles)[tri], view)

    # 2. the photograph
    photo_rng = rng.spawn(1)[0]
    direction, ambient, diffuse, tint = _light(rng)
    image = _background(config, rng, photo_rng)
    shading_normals = vertex_normals(scene_points, scene_triangles)
    normal = np.einsum("pk,pkd->pd", bary, shading_normals[corners])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    lambert = np.clip(normal @ direction, 0.0, None) * _lit(
        scene_points, scene_triangles, surface, direction
    )
    sky = _sky(scene_points, scene_triangles, surface, normal)
    half = view + direction
    half /= np.linalg.norm(half, axis=1, keepdims=True)
    specular = 0.06 * np.clip(np.einsum("pd,pd->p", normal, half), 0.0, None) ** 24
    if on_prior is None:
        base = albedo.colour(template)
    else:
        base = np.einsum("pk,pkd->pd", bary, extra_colours[corners])
        base[on_prior] = albedo.colour(template[on_prior])
    rgb = base * (1.3 * ambient * sky + diffuse * lambert)[:, None] + specular[:, None]
    # the inside of the head, seen through an opening (a mouth without its interior): dark
    rgb[facing < 0.0] = _CAVITY
    image[ys, xs] = np.clip(rgb * tint, 0.0, 1.0)
    # the camera exposes for the face (face-priority auto-exposure, half-way to the
    # target): a dark face under a dim light is brightened, a light one a little darkened
    metered = image[ys, xs][on_face_px] @ _LUMA
    if len(metered):
        gain = np.sqrt(_EXPOSURE_TARGET / max(float(np.median(metered)), 1e-3))
        image *= float(np.clip(gain, 0.7, 2.0))
    image = _blur(image, _BLUR_SIGMA)
    image += photo_rng.normal(0.0, _SENSOR_NOISE, image.shape)
    texture = np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)

    # 3. which grid pixels the scanner keeps
    rim = imp is not None and imp.rim
    keep_img = np.zeros(covered.shape, dtype=bool)
    keep_img[ys, xs] = facing > (_RIM_COS if rim else config.grazing_cos)
    if on_prior is None:
        if config.hair_holes:
            keep_img[ys, xs] &= albedo.hair_density(template) < 0.5
    else:
        scanned = np.einsum("pk,pk->p", bary, scannable[corners]) >= 0.5
        if config.hair_holes:
            scanned[on_prior] &= albedo.hair_density(template[on_prior]) < 0.5
        if imp.unscanned is not None:
            unscanned = np.asarray(imp.unscanned, dtype=bool)
            scanned[on_prior] &= ~unscanned[prior_tri[on_prior]]
        keep_img[ys, xs] &= scanned
    if config.dark_threshold > 0:
        keep_img[ys, xs] &= base @ _LUMA > config.dark_threshold
    n_blobs = int(rng.integers(config.blob_holes[0], config.blob_holes[1] + 1))
    on_face = np.zeros(covered.shape, dtype=bool)
    on_face[ys, xs] = on_face_px
    face_pixels = np.flatnonzero((keep_img & on_face).ravel())
    gy, gx = np.mgrid[0 : config.height, 0 : config.width]
    for _ in range(n_blobs):
        if not len(face_pixels):
            break
        at = face_pixels[rng.integers(len(face_pixels))]
        by, bx = divmod(int(at), config.width)
        radius = rng.uniform(*config.blob_radius)
        aspect = rng.uniform(0.5, 1.0)
        angle = rng.uniform(0.0, np.pi)
        lo_y, hi_y = max(by - int(radius) - 1, 0), min(by + int(radius) + 2, config.height)
        lo_x, hi_x = max(bx - int(radius) - 1, 0), min(bx + int(radius) + 2, config.width)
        dx = gx[lo_y:hi_y, lo_x:hi_x] - bx
        dy = gy[lo_y:hi_y, lo_x:hi_x] - by
        u = dx * np.cos(angle) + dy * np.sin(angle)
        v = (-dx * np.sin(angle) + dy * np.cos(angle)) / aspect
        keep_img[lo_y:hi_y, lo_x:hi_x] &= u**2 + v**2 > radius**2

    step = config.step
    grid_keep = keep_img[::step, ::step]
    rows, cols = grid_keep.shape
    node = np.full(grid_keep.shape, -1, dtype=np.int64)
    node[grid_keep] = np.arange(int(grid_keep.sum()))
    gys, gxs = np.nonzero(grid_keep)
    py, px = gys * step, gxs * step
    # index of each kept grid pixel in the covered-pixel arrays
    lookup = np.full(covered.shape, -1, dtype=np.int64)
    lookup[ys, xs] = np.arange(len(ys))
    sel = lookup[py, px]

    # 4. vertices: surface points moved along their rays by depth noise
    noise = rng.normal(0.0, config.depth_noise, len(sel))
    if rim:
        # grazing rim pixels: depth noise grows as the surface turns away
        noise *= np.clip(config.grazing_cos / np.maximum(facing[sel], 1e-6), 1.0, _RIM_NOISE_MAX)
    ray = -view[sel]
    vertices = surface[sel] + noise[:, None] * ray
    depth = centre[2] - vertices[:, 2]
    n_surface = len(sel)
    if rim:
        facing_img = np.full(covered.shape, np.nan)
        facing_img[ys, xs] = facing
        node_depth = np.full(grid_keep.shape, -1.0)
        node_depth[grid_keep] = depth
        fr, fc, fly_depth = _flying_pixels(
            grid_keep, facing_img[::step, ::step], node_depth, imp.rng
        )
        node[fr, fc] = n_surface + np.arange(len(fr))
        fly_pixels = np.column_stack([fc * step, fr * step]).astype(np.float64)
        fly = config.camera.back_project(fly_pixels, fly_depth)
        vertices = np.vstack([vertices, fly])
        depth = np.concatenate([depth, fly_depth])
        noise = np.concatenate([noise, np.zeros(len(fr))])
        sel = np.concatenate([sel, np.full(len(fr), -1, dtype=np.int64)])
        py = np.concatenate([py, fr * step])
        px = np.concatenate([px, fc * step])

    a = node[:-1, :-1].ravel()
    b = node[:-1, 1:].ravel()
    c = node[1:, :-1].ravel()
    d = node[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    faces = faces[(faces >= 0).all(axis=1)]
    fd = depth[faces]
    spacing = step * fd.mean(axis=1) / config.focal
    smooth = (fd.max(axis=1) - fd.min(axis=1)) <= config.discontinuity * spacing
    if rim:
        # a flying pixel's triangles with surface pixels stay, however deep they reach
        flying = faces >= n_surface
        smooth |= flying.any(axis=1) & ~flying.all(axis=1)
    faces = faces[smooth]
    if len(faces) < 100:
        raise ValueError(f"the scan sees too little surface ({len(faces)} triangles)")
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    faces = remap[faces]
    vertices, noise, sel = vertices[used], noise[used], sel[used]
    if imp is None:
        pixels = np.stack([xs[sel], ys[sel]], axis=1)
    else:
        pixels = np.stack([px[used], py[used]], axis=1)

    mesh = TexturedMesh(
        points=vertices,
        triangles=faces,
        uv=pixel_to_uv(pixels, config.width, config.height),
        texture=texture,
    )

    # ground-truth landmarks: projected, with self-occlusion
    lm3d = posed[topology.landmarks]
    proj = config.project(lm3d)
    lm_view = centre - lm3d
    lm_view /= np.linalg.norm(lm_view, axis=1, keepdims=True)
    lm_facing = np.einsum("pd,pd->p", shading_normals[topology.landmarks], lm_view) > 0.0
    # visible: nothing nearer (beyond a tolerance) at one of the 4 surrounding pixel centres
    unoccluded = np.zeros(68, dtype=bool)
    x0, y0 = np.floor(proj[:, 0]).astype(int), np.floor(proj[:, 1]).astype(int)
    for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        ix = np.clip(x0 + dx, 0, config.width - 1)
        iy = np.clip(y0 + dy, 0, config.height - 1)
        unoccluded |= buffers.depth[iy, ix] > proj[:, 2] - _OCCLUSION_TOLERANCE
    visible = unoccluded & lm_facing
    seen = slice(None) if on_prior is None else on_prior
    outline_2d, outline_3d, outline_seen = _outline_landmarks(
        topology,
        posed,
        pose.rotation,
        template[seen],
        surface[seen],
        np.column_stack([xs, ys]).astype(np.float64)[seen],
        facing[seen],
        config,
    )
    annotation_2d, annotation_3d = proj[:, :2].copy(), lm3d.copy()
    annotation_visible = visible.copy()
    annotation_2d[OUTLINE_LANDMARKS] = outline_2d
    annotation_3d[OUTLINE_LANDMARKS] = outline_3d
    annotation_visible[OUTLINE_LANDMARKS] = outline_seen
    hard = {}
    if imp is None:
        true_triangle, true_bary = tri[sel], bary[sel]
    else:
        source = np.full(len(sel), SOURCE_FLYAWAY, dtype=np.int8)
        on_surface = sel >= 0
        source[on_surface] = np.where(
            prior_tri[sel[on_surface]] >= 0, SOURCE_FACE, SOURCE_EXTRA
        ).astype(np.int8)
        face_vertex = source == SOURCE_FACE
        true_triangle = np.full(len(sel), -1, dtype=np.int64)
        true_triangle[face_vertex] = prior_tri[sel[face_vertex]]
        true_bary = np.zeros((len(sel), 3))
        true_bary[face_vertex] = bary[sel[face_vertex]]
        noise = np.where(face_vertex, noise, 0.0)
        m = len(triangles)
        hard = {
            "source": source,
            "absent_triangles": np.zeros(m, bool) if imp.absent is None else imp.absent,
            "unscanned_triangles": (
                np.zeros(m, bool) if imp.unscanned is None else imp.unscanned
            ),
        }
        if imp.annotator_noise > 0:
            clicks, on_mesh, offset = _annotator(
                annotation_2d, pixels, faces, config, imp.annotator_noise, imp.rng
            )
            hard.update(
                annotator_2d=clicks, annotator_on_surface=on_mesh, annotator_offset_px=offset
            )
    truth = ScanTruth(
        points=posed,
        triangle=true_triangle,
        barycentric=true_bary,
        noise=noise,
        pixel=pixels,
        landmarks_3d=lm3d,
        landmarks_2d=proj[:, :2],
        landmarks_visible=visible,
        pose=pose,
        annotation_2d=annotation_2d,
        annotation_3d=annotation_3d,
        annotation_visible=annotation_visible,
        **hard,
    )
    return SyntheticScan(mesh=mesh, truth=truth)

"""Subject consensus: a subject's registrations moved onto the same skin by texture flow.

Geometry leaves a registration free to slide along the surface wherever landmarks are
far (the cheeks under an expression): non-rigid ICP (:mod:`morphable.correspond.nicp`)
and the thin-plate spline each put a subject's neutral and smiling faces on slightly
different skin. A subject's scans share one skin, though, and its texture — freckles,
blotches, the redness of the skin — moves with it. This stage measures the slide from the
textures and removes it, in the spirit of Blanz and Vetter's optical-flow correspondence
(*A Morphable Model for the Synthesis of 3D Faces*, SIGGRAPH 1999), between the scans of
one subject only (different people share no skin pattern):

1. Every registration is rendered into the reference texture layout
   (:meth:`~morphable.correspond.reference.ReferenceGrid.texture_uv`, isotropic pixels of
   ``pixel_mm``): each pixel's point on the registration, its closest point on the scan,
   and the scan's colour there.
2. Each image becomes a few band-passed features (:data:`DEFAULT_FEATURES`): the log
   red/green chromaticity ``log(R / G)``, which the shading, shadows and exposure that
   differ between scans leave alone (they scale all channels alike), at two scales, and
   the log luminance, which carries the skin's fine grain but also its shading.
3. TV-L1 optical flow (:func:`morphable.correspond.optical_flow.tvl1`) between the pairs
   of :func:`flow_graph` (the hub scan, neutral else the first, to every other, and each
   other scan to the next), one flow per feature, their per-pixel median taken (each
   feature fails somewhere else, and the median outvotes one), forwards and backwards
   averaged (``symmetric``).
4. Each vertex's offset in shared skin coordinates, per scan, solves the pairs' flows
   in least squares (:func:`skin_offsets`); the consensus is their mean over the scans
   with data there, and every scan's vertex moves to its own surface point at the
   consensus.
5. Vertices without data take the harmonic interpolation of their neighbours' moves;
   every move keeps only its part along the surface (NICP already put the registration
   on the scan, and the scan's depth noise should not come back) and is smoothed over
   the grid (``smoothing_mm``).

The stage reduces the part of the correspondence error that varies between a subject's
scans; the part they share (where the subject's skin is put on the reference: identity)
it cannot see. ``benchmarks/bench_nicp.py`` measures both (docs/refinement.md). The
landmark prior (:mod:`morphable.correspond.landmark_prior`) runs after it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse
from scipy import ndimage

from morphable.correspond.dense import harmonic_fill
from morphable.correspond.optical_flow import tvl1
from morphable.correspond.reference import ReferenceGrid
from morphable.geometry import TexturedMesh
from morphable.geometry.closest import closest_points_on_mesh
from morphable.geometry.conventions import uv_to_pixel
from morphable.geometry.ops import vertex_normals
from morphable.raster.rasterise import RasterBuffers, interpolate, rasterise
from morphable.raster.texture import sample_surface_colours

__all__ = [
    "DEFAULT_FEATURES",
    "SIGNALS",
    "FlowConfig",
    "FlowFeature",
    "NoColourError",
    "SurfaceImage",
    "band_feature",
    "flow_graph",
    "has_colour",
    "reference_raster",
    "skin_offsets",
    "subject_consensus",
    "surface_image",
]

#: Nearest scan vertices whose triangles are searched for each pixel's surface point.
CLOSEST_NEIGHBOURS = 3
#: Smallest colour value before the logarithm (linear RGB in [0, 1]).
DARKEST = 1e-3
#: Variance per axis, in grid steps squared, that one neighbour-averaging step adds on
#: the reference grid (6 neighbours at (1, 0), (0, 1), (1, 1) and opposites, plus self).
_SPREAD_PER_STEP = 4.0 / 7.0


#: Image signals a flow feature can be taken from: ``"chromaticity"`` ``log(R / G)``,
#: which shading, shadows and exposure leave alone, and ``"luminance"`` ``log((R + G + B)
#: / 3)``, which carries the skin's fine grain but also its shading.
SIGNALS = ("chromaticity", "luminance")


@dataclass(frozen=True)
class FlowFeature:
    """One band-passed image signal, and how closely the flow follows it.

    Attributes
    ----------
    signal : {"chromaticity", "luminance"}
        See :data:`SIGNALS`.
    fine_mm, coarse_mm : float
        Gaussian sigmas of the band-pass, mm: below ``fine_mm`` is sensor noise, above
        ``coarse_mm`` shading and colour cast.
    attachment : float
        TV-L1 data weight (``attachment`` of
        :func:`~morphable.correspond.optical_flow.tvl1`, for features of unit standard
        deviation): larger follows the texture more closely, smaller gives a smoother
        flow.
    """

    signal: str
    fine_mm: float
    coarse_mm: float
    attachment: float

    def __post_init__(self) -> None:
        if self.signal not in SIGNALS:
            raise ValueError(f"signal must be one of {SIGNALS}, got {self.signal!r}")
        for name in ("fine_mm", "coarse_mm", "attachment"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        if self.coarse_mm <= self.fine_mm:
            raise ValueError(f"coarse_mm ({self.coarse_mm}) must exceed fine_mm ({self.fine_mm})")


#: The default features. Each signal fails somewhere else (fine chromaticity on sensor
#: noise, luminance at cast shadows, coarse chromaticity where the blotches are large),
#: and the per-pixel median of their flows outvotes one (docs/refinement.md compares it
#: with fine chromaticity alone against the true flow).
DEFAULT_FEATURES = (
    FlowFeature("chromaticity", 0.4, 1.2, 5.0),
    FlowFeature("luminance", 0.4, 1.2, 10.0),
    FlowFeature("chromaticity", 1.0, 3.0, 5.0),
)


@dataclass(frozen=True)
class FlowConfig:
    """Options of :func:`subject_consensus`.

    Attributes
    ----------
    pixel_mm : float
        Pixel size of the reference-layout images, mm (0.6 mm: about 335 x 220 pixels
        for a face). Smaller pixels cost time in proportion to their number.
    features : tuple of FlowFeature
        The signals a flow is computed from, one TV-L1 flow each; a pair's flow is their
        per-pixel median (:data:`DEFAULT_FEATURES`).
    symmetric : bool
        Also compute every pair's flow backwards and average the two (``(f_ab - f_ba) /
        2``): TV-L1 is not symmetric, and the mean of both directions is less noisy, at
        twice the flow time.
    num_warp : int
        Warps per pyramid level of every TV-L1 flow; fewer are faster and slightly less
        accurate.
    max_gap_mm : float
        A pixel has scan data when its registered point lies within this of the scan, mm.
    smoothing_mm : float
        Width (Gaussian sigma, about) of the smoothing of every vertex's move along the
        surface, mm: the flow is piecewise smooth and noisy where the skin has little
        pattern, a correspondence field is smooth (unsmoothed moves also give models that
        generalise worse). The figures behind the defaults are in docs/refinement.md,
        "How the defaults were chosen".
    """

    pixel_mm: float = 0.6
    features: tuple[FlowFeature, ...] = DEFAULT_FEATURES
    symmetric: bool = True
    num_warp: int = 5
    max_gap_mm: float = 1.0
    smoothing_mm: float = 4.5

    def __post_init__(self) -> None:
        for name in ("pixel_mm", "max_gap_mm"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        if not self.features or not all(isinstance(f, FlowFeature) for f in self.features):
            raise ValueError("features must be a non-empty tuple of FlowFeature")
        if self.num_warp < 1:
            raise ValueError(f"num_warp must be at least 1, got {self.num_warp}")
        if not (np.isfinite(self.smoothing_mm) and self.smoothing_mm >= 0):
            raise ValueError(f"smoothing_mm must be non-negative, got {self.smoothing_mm}")


class NoColourError(ValueError):
    """A scan given to :func:`subject_consensus` has neither a texture nor vertex colours.

    Attributes
    ----------
    index : int
        Its position in the ``scans`` argument.
    """

    def __init__(self, index: int):
        super().__init__(f"scan {index} has neither a texture nor vertex colours")
        self.index = index


class SurfaceImage(NamedTuple):
    """A registration rendered into the reference texture layout.

    Attributes
    ----------
    colour : (h, w, 3) float64
        The scan's RGB in [0, 1] at each pixel's surface point (NaN outside the layout).
    points : (h, w, 3) float64
        That surface point, mm, scan frame (NaN outside the layout).
    valid : (h, w) bool
        Pixels whose registered point lies within ``max_gap_mm`` of the scan.
    """

    colour: np.ndarray
    points: np.ndarray
    valid: np.ndarray


def has_colour(scan: TexturedMesh) -> bool:
    """True when ``scan`` has a texture or per-vertex colours to take flow from."""
    return bool(scan.has_texture or scan.colours is not None)


def reference_raster(
    texture_uv: np.ndarray, triangles: np.ndarray, extent_mm: np.ndarray, pixel_mm: float
) -> tuple[RasterBuffers, np.ndarray]:
    """Rasterise the reference topology in its texture layout.

    Parameters
    ----------
    texture_uv : (N, 2) float
        Per-vertex texture coordinates in [0, 1] (origin bottom-left, v up).
    triangles : (M, 3) int
    extent_mm : (2, 2) float
        ``[[u_min, v_min], [u_max, v_max]]`` of the layout, mm (sets the image size).
    pixel_mm : float
        Pixel size, mm.

    Returns
    -------
    buffers : RasterBuffers
        Triangle and barycentric buffers, ``(h, w)``.
    pixels : (N, 2) float64
        Every vertex's pixel ``(x, y)`` (x right, y down, centres at integers).
    """
    span = np.asarray(extent_mm, dtype=np.float64)
    width, height = np.maximum(np.rint((span[1] - span[0]) / pixel_mm).astype(int) + 1, 2)
    # as every texture: (u, v) in [0, 1] spans the image's outer edges (conventions)
    pixels = uv_to_pixel(np.asarray(texture_uv, dtype=np.float64), int(width), int(height))
    screen = np.column_stack([pixels, np.zeros(len(pixels))])
    return rasterise(screen, np.asarray(triangles), int(width), int(height)), pixels


def surface_image(
    scan: TexturedMesh,
    points: np.ndarray,
    triangles: np.ndarray,
    buffers: RasterBuffers,
    max_gap_mm: float,
) -> SurfaceImage:
    """Render a registration of ``scan`` (``points`` on ``triangles``) into ``buffers``.

    Each covered pixel's point on the registration is moved to its closest point on the
    scan, which gives the pixel's colour and surface point.
    """
    inside = buffers.mask
    on_registration = interpolate(buffers, np.asarray(points, np.float64), triangles)[inside]
    hit = closest_points_on_mesh(scan.points, scan.triangles, on_registration, k=CLOSEST_NEIGHBOURS)
    height, width = buffers.shape
    colour = np.full((height, width, 3), np.nan)
    surface = np.full((height, width, 3), np.nan)
    valid = np.zeros((height, width), dtype=bool)
    colour[inside] = sample_surface_colours(scan, hit)
    surface[inside] = hit.points
    valid[inside] = hit.distances <= max_gap_mm
    return SurfaceImage(colour, surface, valid)


def band_feature(
    image: SurfaceImage, fine_px: float, coarse_px: float, signal: str = "chromaticity"
) -> np.ndarray:
    """(h, w) band-passed ``signal`` (:data:`SIGNALS`) of the valid pixels, unit std.

    Masked Gaussian filters of sigma ``fine_px`` minus ``coarse_px`` pixels (normalised by
    the blurred mask, so holes do not darken their rims); 0 at invalid pixels.

    Examples
    --------
    A uniform colour has no pattern:

    >>> flat = SurfaceImage(np.full((8, 8, 3), 0.5), np.zeros((8, 8, 3)), np.ones((8, 8), bool))
    >>> float(np.abs(band_feature(flat, 1.0, 3.0)).max())
    0.0
    """
    if signal not in SIGNALS:
        raise ValueError(f"signal must be one of {SIGNALS}, got {signal!r}")
    rgb = np.clip(np.nan_to_num(image.colour, nan=0.5), DARKEST, None)
    if signal == "chromaticity":
        values = np.log(rgb[..., 0] / rgb[..., 1])
    else:
        values = np.log(rgb.mean(axis=2))
    weight = image.valid.astype(np.float64)

    def blur(sigma: float) -> np.ndarray:
        total = ndimage.gaussian_filter(values * weight, sigma)
        return total / np.maximum(ndimage.gaussian_filter(weight, sigma), 1e-6)

    band = np.where(image.valid, blur(fine_px) - blur(coarse_px), 0.0)
    spread = band[image.valid].std() if image.valid.any() else 0.0
    return band / spread if spread > 1e-12 else band


def _sample(image: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Bilinear samples of an (h, w) or (h, w, c) image at fractional pixels; NaN outside."""
    if image.ndim == 2:
        return ndimage.map_coordinates(image, [rows, cols], order=1, cval=np.nan)
    return np.stack([_sample(image[..., d], rows, cols) for d in range(image.shape[2])], axis=1)


def _smoother(laplacian, sigma: float) -> Callable[[np.ndarray], np.ndarray]:
    """Per-vertex values smoothed over the grid by about a Gaussian of ``sigma`` grid steps.

    Repeated averaging of each vertex with its neighbours: on the reference's triangulated
    grid one step spreads a value by a variance of about 0.57 steps squared per axis. The
    averaging matrix is built once, for all of a subject's scans.
    """
    iterations = int(round(sigma**2 / _SPREAD_PER_STEP))
    degree = laplacian.diagonal()
    adjacency = scipy.sparse.diags(degree) - laplacian
    average = scipy.sparse.diags(1.0 / (degree + 1.0)) @ (
        adjacency + scipy.sparse.identity(len(degree))
    )

    def smooth(values: np.ndarray) -> np.ndarray:
        for _ in range(iterations):
            values = average @ values
        return values

    return smooth


def flow_graph(k: int, hub: int) -> list[tuple[int, int]]:
    """The scan pairs a subject's flows are computed between: ``(from, to)`` indices.

    Every scan from the hub (a star), and each non-hub scan from the one before it (a
    chain, in the order given: consecutive frames of a sequence are alike). Each pair
    is one more measurement of the same slides, so the offsets solved from all of them
    (:func:`skin_offsets`) are less noisy than the star alone gives; for three scans the
    graph holds all three pairs.

    >>> flow_graph(3, hub=0)
    [(0, 1), (0, 2), (1, 2)]
    """
    others = [j for j in range(k) if j != hub]
    return [(hub, j) for j in others] + list(zip(others[:-1], others[1:], strict=True))


def skin_offsets(
    edges: Sequence[tuple[int, int]],
    observed: np.ndarray,
    weight: np.ndarray,
    k: int,
    *,
    chunk: int = 4096,
) -> tuple[np.ndarray, np.ndarray]:
    """Where every scan's vertices sit on the subject's skin, from pairwise flows.

    The flow ``f_ab`` from scan ``a`` to ``b`` says ``o_b - o_a = -f_ab(p)`` for a vertex
    at pixel ``p`` (``o`` its offset in shared skin coordinates; flows are small against
    their variation, so both are evaluated at ``p``). Per vertex, the offsets solve these
    equations in weighted least squares over the edges with data there; only their
    differences are measured, and a vanishing ridge picks the solution of zero mean in
    each group of scans the edges connect. So a vertex the hub lacks is still put on the
    same skin in the scans that have it.

    Parameters
    ----------
    edges : sequence of (int, int), length E
        ``(a, b)`` pairs (:func:`flow_graph`).
    observed : (E, 2, N) float
        Each edge's flow at every vertex's pixel, pixels (rows, cols).
    weight : (E, N) float
        Each edge's weight at every vertex, 0 where either scan lacks data.
    k : int
        Number of scans.
    chunk : int
        Vertices solved at a time (bounds memory for long sequences).

    Returns
    -------
    offsets : (k, 2, N) float64
        Each scan's vertex offsets, pixels (rows, cols).
    seen : (k, N) bool
        Scans with an edge with data at the vertex; the others have offset 0.

    Examples
    --------
    Three scans, the second slid by 1 pixel down, the third by 2 (the flows from the first
    say so, and from the second to the third, 1):

    >>> observed = np.array([[[-1.0], [0.0]], [[-2.0], [0.0]], [[-1.0], [0.0]]])
    >>> offsets, seen = skin_offsets([(0, 1), (0, 2), (1, 2)], observed, np.ones((3, 1)), 3)
    >>> np.round(offsets[:, 0, 0], 6).tolist(), seen[:, 0].tolist()
    ([-1.0, 0.0, 1.0], [True, True, True])
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    n = observed.shape[2]
    on = np.asarray(weight) > 0
    seen = np.zeros((k, n), dtype=bool)
    for (a, b), w in zip(edges, on, strict=True):
        seen[a] |= w
        seen[b] |= w
    incidence = np.zeros((len(edges), k))
    incidence[np.arange(len(edges)), edges[:, 1]] += 1.0
    incidence[np.arange(len(edges)), edges[:, 0]] -= 1.0
    offsets = np.zeros((k, 2, n))
    ridge = 1e-9 * np.eye(k)
    for start in range(0, n, chunk):
        w = np.asarray(weight[:, start : start + chunk], dtype=np.float64).T  # (c, E)
        normal = np.einsum("ce,ei,ej->cij", w, incidence, incidence) + ridge
        rhs = np.einsum("ce,ei,edc->cid", w, incidence, -observed[:, :, start : start + chunk])
        offsets[:, :, start : start + chunk] = np.linalg.solve(normal, rhs).transpose(1, 2, 0)
    offsets[~np.repeat(seen[:, None, :], 2, axis=1)] = 0.0
    return offsets, seen


def _pair_flow(features_a: list, features_b: list, config: FlowConfig) -> np.ndarray:
    """(2, h, w) flow from one scan's features to another's: the per-pixel median of one
    TV-L1 flow per feature, averaged with the negated backward flow if ``symmetric``."""

    def median_flow(source: list, target: list) -> np.ndarray:
        each = [
            tvl1(x, y, attachment=f.attachment, num_warp=config.num_warp)
            for x, y, f in zip(source, target, config.features, strict=True)
        ]
        return np.median(each, axis=0) if len(each) > 1 else each[0]

    flow = median_flow(features_a, features_b)
    if config.symmetric:
        flow = 0.5 * (flow - median_flow(features_b, features_a))
    return flow


def subject_consensus(
    scans: Sequence[TexturedMesh | Callable[[], TexturedMesh]],
    registrations: Sequence[np.ndarray],
    reference: ReferenceGrid,
    *,
    hub: int = 0,
    config: FlowConfig = FlowConfig(),
) -> list[np.ndarray]:
    """Move one subject's registrations onto the same skin (module docstring).

    Parameters
    ----------
    scans : sequence of TexturedMesh, or of callables returning one
        The subject's raw scans, mm, each with a texture or per-vertex colours. Given as
        callables (e.g. ``scan.load``), each is read once and not kept: a subject's
        hundreds of BU-4DFE frames then need about 2 MB each (their flow and surface
        images, float32), not their textures.
    registrations : sequence of (N, 3) float
        Their registrations on the reference topology, mm, each in its scan's frame.
    reference : ReferenceGrid
        The reference topology (its triangles, texture layout and Laplacian).
    hub : int
        Index of the scan the others are matched to (the neutral one).
    config : FlowConfig

    Returns
    -------
    list of (N, 3) float64
        The moved registrations, mm, scan frames, in the order given.

    Raises
    ------
    NoColourError
        A scan has no colour (a ValueError).
    ValueError
        Mismatched lengths or shapes.
    """
    k = len(scans)
    if len(registrations) != k or k < 1:
        raise ValueError(
            f"need as many registrations as scans: {k} scans, {len(registrations)} registrations"
        )
    if not 0 <= hub < k:
        raise ValueError(f"hub must index one of the {k} scans, got {hub}")
    n, triangles = reference.n_points, reference.triangles
    points = [np.asarray(r, dtype=np.float64) for r in registrations]
    for index, p in enumerate(points):
        if p.shape != (n, 3):
            raise ValueError(f"registration {index}: points {p.shape}, expected ({n}, 3)")
    if k == 1:
        return [points[0].copy()]

    buffers, pixels = reference_raster(
        reference.texture_uv, triangles, reference.extent, config.pixel_mm
    )

    def image(index: int) -> SurfaceImage:
        scan = scans[index] if isinstance(scans[index], TexturedMesh) else scans[index]()
        if not has_colour(scan):
            raise NoColourError(index)
        return surface_image(scan, points[index], triangles, buffers, config.max_gap_mm)

    def features(image: SurfaceImage) -> list[np.ndarray]:
        px = config.pixel_mm
        return [
            band_feature(image, f.fine_mm / px, f.coarse_mm / px, f.signal).astype(np.float32)
            for f in config.features
        ]

    # one scan in memory at a time; kept per scan: where it has data, its surface points
    # and its features (float32, about 2 MB a scan at 0.6 mm pixels)
    valid, surface, scan_features = [], [], []
    for index in range(k):
        current = image(index)
        valid.append(current.valid)
        surface.append(current.points.astype(np.float32))
        scan_features.append(features(current))
        del current
    cols, rows = pixels[:, 0], pixels[:, 1]
    edges = flow_graph(k, hub)
    observed = np.zeros((len(edges), 2, n))
    weight = np.zeros((len(edges), n))
    for e, (a, b) in enumerate(edges):
        flow = _pair_flow(scan_features[a], scan_features[b], config)
        observed[e] = [ndimage.map_coordinates(flow[d], [rows, cols], order=1) for d in range(2)]
        both = (valid[a] & valid[b]).astype(np.float64)
        weight[e] = ndimage.map_coordinates(both, [rows, cols], order=1) > 0.99
    del scan_features
    offsets, seen = skin_offsets(edges, observed, weight, k)
    consensus = (offsets * seen[:, None]).sum(axis=0) / np.maximum(seen.sum(axis=0), 1)

    smooth = _smoother(reference.laplacian, config.smoothing_mm / reference.step)
    out = []
    for index, p in enumerate(points):
        # where the consensus skin point of each vertex lies in this scan's image
        to_rows = rows + consensus[0] - offsets[index, 0]
        to_cols = cols + consensus[1] - offsets[index, 1]
        usable = valid[index].astype(np.float64)
        target = _sample(surface[index].astype(np.float64), to_rows, to_cols)
        # (seen: a pair with data at the vertex, so this scan has data there)
        good = np.isfinite(target).all(axis=1) & seen[index]
        good &= _sample(usable, to_rows, to_cols) > 0.99
        move = np.zeros((n, 3))
        move[good] = target[good] - p[good]
        if good.any() and not good.all():
            move = harmonic_fill(reference.laplacian, move, good)
        # along the surface only: the target points carry the scan's noise in depth, and
        # where the face is NICP already put the registration
        normals = vertex_normals(p, triangles)
        move -= np.einsum("nd,nd->n", move, normals)[:, None] * normals
        out.append(p + smooth(move))
    return out

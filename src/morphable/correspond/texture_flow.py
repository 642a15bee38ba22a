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
2. Each image becomes a band-passed log red/green chromaticity ``log(R / G)`` (Gaussian
   ``fine_mm`` minus ``coarse_mm``): skin pattern without the shading, shadows, exposure
   and colour cast that differ between scans of the subject (they scale all channels
   alike or vary slowly).
3. TV-L1 optical flow (:func:`skimage.registration.optical_flow_tvl1`) from the hub scan
   (the neutral one, else the first) to every other scan of the subject, where both
   have data.
4. In the hub's skin coordinates, vertex ``i`` of scan ``k`` sits at ``p_i - f_k(p_i)``
   (``p_i`` its pixel, ``f_k`` the flow, 0 for the hub); the consensus ``c_i`` is the
   mean over the subject's scans, and every scan's vertex ``i`` moves to its own surface
   point at ``c_i + f_k(c_i)``.
5. Vertices without flow on both sides take the harmonic interpolation of their
   neighbours' moves; every move keeps only its part along the surface (NICP already
   put the registration on the scan, and the scan's depth noise should not come back)
   and is smoothed over the grid (``smoothing_mm``).

On the ICT benchmark (``benchmarks/bench_nicp.py``, 30 subjects x 3 emotions) the stage
takes the part of the correspondence error that varies between a subject's scans from
0.735 to 0.615 mm after NICP (mean error 1.066 -> 0.992 mm; docs/refinement.md); the
part they share (where the subject's skin is put on the reference: identity) it cannot
see, and it stays at 0.76 mm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse
from scipy import ndimage

from morphable.correspond.dense import harmonic_fill
from morphable.correspond.reference import ReferenceGrid
from morphable.geometry import TexturedMesh
from morphable.geometry.closest import closest_points_on_mesh
from morphable.geometry.conventions import uv_to_pixel
from morphable.geometry.ops import vertex_normals
from morphable.raster.rasterise import RasterBuffers, interpolate, rasterise
from morphable.raster.texture import sample_surface_colours

__all__ = [
    "FlowConfig",
    "NoColourError",
    "SurfaceImage",
    "chromaticity",
    "has_colour",
    "reference_raster",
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


@dataclass(frozen=True)
class FlowConfig:
    """Options of :func:`subject_consensus`.

    Attributes
    ----------
    pixel_mm : float
        Pixel size of the reference-layout images, mm (0.5 mm: about 400 x 270 pixels
        for a face; 0.4 mm was no more accurate on the benchmark and a third slower).
    fine_mm, coarse_mm : float
        Gaussian sigmas of the band-pass, mm: below ``fine_mm`` is sensor noise, above
        ``coarse_mm`` shading and colour cast. (0.4 / 1.2 mm beat 0.4 / 1.6, 0.4 / 2.4,
        0.8 / 2.4 and 1.0 / 3.5 mm on the benchmark.)
    attachment : float
        TV-L1 data weight (``optical_flow_tvl1``'s ``attachment``, for features of unit
        standard deviation): larger follows the texture more closely, smaller gives a
        smoother flow (5 beat 2.5, 3, 8 and 10).
    max_gap_mm : float
        A pixel has scan data when its registered point lies within this of the scan, mm.
    smoothing_mm : float
        Width (Gaussian sigma, about) of the smoothing of every vertex's move along the
        surface, mm: the flow is piecewise smooth and noisy where the skin has little
        pattern, a correspondence field is smooth. Unsmoothed moves also gave models
        that generalised worse (benchmark: 0.942 against 0.893 mm at 20 components with
        3.8 mm); 7 mm beat 3.8 and 12 mm on the current synthetic scans.
    """

    pixel_mm: float = 0.5
    fine_mm: float = 0.4
    coarse_mm: float = 1.2
    attachment: float = 5.0
    max_gap_mm: float = 1.0
    smoothing_mm: float = 7.0

    def __post_init__(self) -> None:
        for name in ("pixel_mm", "fine_mm", "coarse_mm", "attachment", "max_gap_mm"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        if self.coarse_mm <= self.fine_mm:
            raise ValueError(f"coarse_mm ({self.coarse_mm}) must exceed fine_mm ({self.fine_mm})")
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


def chromaticity(image: SurfaceImage, fine_px: float, coarse_px: float) -> np.ndarray:
    """(h, w) band-passed ``log(R / G)`` of the valid pixels, unit standard deviation.

    Masked Gaussian filters (normalised by the blurred mask, so holes do not darken
    their rims); 0 at invalid pixels.

    Examples
    --------
    A uniform colour has no pattern:

    >>> flat = SurfaceImage(np.full((8, 8, 3), 0.5), np.zeros((8, 8, 3)), np.ones((8, 8), bool))
    >>> float(np.abs(chromaticity(flat, 1.0, 3.0)).max())
    0.0
    """
    rgb = np.clip(np.nan_to_num(image.colour, nan=0.5), DARKEST, None)
    signal = np.log(rgb[..., 0] / rgb[..., 1])
    weight = image.valid.astype(np.float64)

    def blur(sigma: float) -> np.ndarray:
        total = ndimage.gaussian_filter(signal * weight, sigma)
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
    from skimage.registration import optical_flow_tvl1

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
    fine, coarse = config.fine_mm / config.pixel_mm, config.coarse_mm / config.pixel_mm

    def image(index: int) -> SurfaceImage:
        scan = scans[index] if isinstance(scans[index], TexturedMesh) else scans[index]()
        if not has_colour(scan):
            raise NoColourError(index)
        return surface_image(scan, points[index], triangles, buffers, config.max_gap_mm)

    # one scan in memory at a time; kept per scan: where it has data, its surface points
    # and the flow from the hub to it, zero where either lacks data ((2, h, w): rows, cols)
    hub_image = image(hub)
    hub_feature = chromaticity(hub_image, fine, coarse)
    valid, surface, flows = [], [], []
    for index in range(k):
        current = hub_image if index == hub else image(index)
        both = hub_image.valid & current.valid
        if index == hub:
            flow = np.zeros((2, *buffers.shape), dtype=np.float32)
        else:
            flow = optical_flow_tvl1(
                hub_feature, chromaticity(current, fine, coarse), attachment=config.attachment
            )
            flow = np.where(both, flow, 0.0).astype(np.float32)
        valid.append(both)
        surface.append(current.points.astype(np.float32))
        flows.append(flow)
    del hub_image, current
    cols, rows = pixels[:, 0], pixels[:, 1]
    at_vertices = np.stack(
        [[ndimage.map_coordinates(f[d], [rows, cols], order=1) for d in range(2)] for f in flows]
    )  # (k, 2, N)
    consensus_rows = rows - at_vertices[:, 0].mean(axis=0)
    consensus_cols = cols - at_vertices[:, 1].mean(axis=0)

    smooth = _smoother(reference.laplacian, config.smoothing_mm / reference.step)
    out = []
    for index, p in enumerate(points):
        flow = flows[index]
        to_rows = consensus_rows + ndimage.map_coordinates(
            flow[0], [consensus_rows, consensus_cols], order=1
        )
        to_cols = consensus_cols + ndimage.map_coordinates(
            flow[1], [consensus_rows, consensus_cols], order=1
        )
        usable = valid[index]
        target = _sample(surface[index].astype(np.float64), to_rows, to_cols)
        good = np.isfinite(target).all(axis=1)
        good &= _sample(usable.astype(np.float64), to_rows, to_cols) > 0.99
        good &= _sample(usable.astype(np.float64), rows, cols) > 0.99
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

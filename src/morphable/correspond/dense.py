"""Dense correspondence of one scan: flatten, warp, resample (thesis 5.2–5.3).

For one scan with its 3D landmarks:

1. the scan's similarity transform (from GPA) takes it to the aligned frame, and the
   cylindrical unwrap flattens it to ``(u, v, rho)`` (mm);
2. a warp (thin-plate spline, or piecewise affine) fitted from the scan's flattened
   landmarks to the mean's moves every scan vertex in ``(u, v)``;
3. the warped mesh is rasterised twice with its *original scan coordinates* and texture
   coordinates as attributes (the thesis's coordinate framebuffer, 5.3.1): once into a
   buffer whose pixel centres are exactly the reference grid's vertices (shape), once at
   the reference texture's resolution (texture). Depth is ``-rho``: where the warped
   mesh folds over itself, the outermost surface wins;
4. a reference vertex is **observed** only when the warped triangle it samples is
   trustworthy scan surface (:func:`observed_vertices`); it is *unobserved* when no
   triangle covers it (a hole, the far cheek of a turned head, the mask edge beyond the
   scan), or the triangle is a grazing rim triangle (its normal nearly perpendicular to
   the cylinder's radial direction, or it has a corner on the scan's boundary and faces
   the cylinder at a steep angle), spans a hole (an edge far longer than the scan's
   median edge), is stretched by the warp far beyond the scan's own size, or lies in an
   open mouth's lip gap (inside the scan's inner-lip landmark polygon). Unobserved
   vertices are filled here by harmonic interpolation over the reference mesh from the
   observed ones (a placeholder: :mod:`morphable.correspond.completion` predicts them
   from the other registrations), and texels by the nearest covered texel, so no
   registered vertex or texel lacks data (the black-sample artefact of thesis 7.1.1);
   the fraction observed is reported as coverage.

The registered points are in the scan's **own** coordinates, so the registered mesh
overlays the raw scan.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.ndimage
import scipy.sparse.linalg

from morphable.correspond.reference import ReferenceGrid
from morphable.correspond.warps import Warp, fit_warp
from morphable.geometry import TexturedMesh
from morphable.geometry.topology import boundary_vertices
from morphable.raster import interpolate, rasterise, sample_texture
from morphable.transforms.cylindrical import CylindricalUnwrap
from morphable.transforms.semilandmarks import slide_semilandmarks
from morphable.transforms.similarity import Similarity

__all__ = [
    "ObservationConfig",
    "Registration",
    "fill_from_template",
    "harmonic_fill",
    "observed_vertices",
    "register_scan",
    "suspect_triangles",
]

#: No semilandmark slides farther than this, mm (a third of a face's width).
MAX_CONTOUR_SLIDE_MM = 30.0
#: Triangles whose flattened u-extent exceeds this fraction of the circumference
#: straddle the cut behind the head; they are dropped before rasterising.
CUT_FRACTION = 0.5

#: Scan triangles further than this fraction of the landmarks' extent outside the
#: landmarks' bounding box (flattened space) are not resampled.
CROP_PADDING = 0.3

#: iBUG indices of the inner lip contour in order (60 left corner, upper lip, 64 right
#: corner, lower lip): the polygon of an open mouth's lip gap.
IBUG_INNER_LIPS = np.arange(60, 68)


@dataclass(frozen=True)
class ObservationConfig:
    """When a resampled reference vertex counts as observed (:func:`suspect_triangles`).

    Attributes
    ----------
    rim_cos : float
        A triangle whose unit normal (aligned frame) has a dot product below this with
        the cylinder's outward radial direction at its centroid is seen edge-on or from
        behind by the flattening: a grazing rim triangle. 0.1 is about 84 degrees.
    boundary_rim_cos : float
        The same, for triangles with a corner on the scan's boundary (where scanners
        leave their flyaway triangles): 0.35 is about 70 degrees.
    edge_factor : float
        A triangle whose longest edge exceeds this many times the scan's median edge
        spans a hole (or connects a foreground to a background surface).
    stretch_factor : float
        A triangle whose warped longest edge (flattened ``(u, v)``, mm) exceeds this many
        times the scan's median edge has been stretched across a gap by the warp.
    lip_gap_mm : float
        The mouth is open when the inner lips' upper and lower landmarks are on average
        further apart than this (mm); then triangles inside the inner-lip polygon
        (flattened space) are the lip gap (teeth, tongue, or a membrane), not the face.
    """

    rim_cos: float = 0.1
    boundary_rim_cos: float = 0.35
    edge_factor: float = 4.0
    stretch_factor: float = 6.0
    lip_gap_mm: float = 2.0


def _lip_gap(
    flat_landmarks: np.ndarray, landmarks_3d: np.ndarray, use: np.ndarray, gap_mm: float
) -> np.ndarray | None:
    """The inner-lip polygon (8, 2) in the flattened space when the mouth is open, else None."""
    if len(flat_landmarks) < 68 or not use[IBUG_INNER_LIPS].all():
        return None
    upper, lower = landmarks_3d[[61, 62, 63]], landmarks_3d[[67, 66, 65]]
    if np.linalg.norm(upper - lower, axis=1).mean() <= gap_mm:
        return None
    return flat_landmarks[IBUG_INNER_LIPS]


def suspect_triangles(
    aligned: np.ndarray,
    triangles: np.ndarray,
    warped: np.ndarray,
    unwrap: CylindricalUnwrap,
    config: ObservationConfig,
    *,
    flat: np.ndarray | None = None,
    lip_polygon: np.ndarray | None = None,
    subset: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Which scan triangles are no trustworthy face surface, by reason.

    Parameters
    ----------
    aligned : (n, 3) float64
        Scan vertices in the aligned frame, mm.
    triangles : (m, 3) int64
        The scan's triangles (counter-clockwise, outward).
    warped : (n, 2) float64
        Vertices' warped flattened ``(u, v)``, mm.
    unwrap : CylindricalUnwrap
    config : ObservationConfig
    flat : (n, 2) float64, optional
        Vertices' flattened ``(u, v)`` before the warp (for the lip gap).
    lip_polygon : (q, 2) float64, optional
        The scan's open lip gap in the flattened space (:func:`_lip_gap`).
    subset : (s,) int64, optional
        Only judge these triangles (e.g. those some reference vertex samples; the others
        come back False); the median edge is then theirs. Default: all.

    Returns
    -------
    dict of str to (m,) bool
        ``"rim"``, ``"hole"``, ``"stretched"``, ``"lip_gap"``.
    """

    on_boundary = boundary_vertices(triangles, len(aligned))
    if subset is not None:
        judged = {
            name: np.zeros(len(triangles), dtype=bool)
            for name in ("rim", "hole", "stretched", "lip_gap")
        }
        if len(subset):
            part = _suspect(
                aligned, triangles[subset], warped, unwrap, config, flat, lip_polygon, on_boundary
            )
            for name, value in part.items():
                judged[name][subset] = value
        return judged
    return _suspect(aligned, triangles, warped, unwrap, config, flat, lip_polygon, on_boundary)


def _suspect(aligned, triangles, warped, unwrap, config, flat, lip_polygon, on_boundary):
    """:func:`suspect_triangles` of ``triangles``, boundary vertices given."""
    from morphable.correspond.reference import points_in_polygon

    corners = aligned[triangles]  # (m, 3, 3)
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    centroid = corners.mean(axis=1)
    radial = np.column_stack(
        [
            centroid[:, 0] - unwrap.centre_xz[0],
            np.zeros(len(centroid)),
            centroid[:, 2] - unwrap.centre_xz[1],
        ]
    )
    radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-300)
    facing = np.einsum("md,md->m", normal, radial)
    on_boundary = on_boundary[triangles].any(axis=1)
    rim = (facing < config.rim_cos) | (on_boundary & (facing < config.boundary_rim_cos))

    edges = np.stack(
        [
            corners[:, 1] - corners[:, 0],
            corners[:, 2] - corners[:, 1],
            corners[:, 0] - corners[:, 2],
        ],
        1,
    )
    longest = np.linalg.norm(edges, axis=2).max(axis=1)
    median = float(np.median(longest)) if len(longest) else 0.0
    hole = longest > config.edge_factor * median
    w = warped[triangles]
    warped_longest = np.linalg.norm(w - np.roll(w, -1, axis=1), axis=2).max(axis=1)
    stretched = warped_longest > config.stretch_factor * median
    lip_gap = np.zeros(len(triangles), dtype=bool)
    if lip_polygon is not None and flat is not None:
        lip_gap = points_in_polygon(flat[triangles].mean(axis=1), lip_polygon)
    return {"rim": rim, "hole": hole, "stretched": stretched, "lip_gap": lip_gap}


def observed_vertices(
    triangle_at_vertex: np.ndarray, suspect: dict[str, np.ndarray]
) -> tuple[np.ndarray, dict[str, int]]:
    """Reference vertices observed: covered by a triangle that no reason suspects.

    Parameters
    ----------
    triangle_at_vertex : (N,) int64
        Index of the (kept) scan triangle each reference vertex samples, -1 for none.
    suspect : dict of str to (m,) bool
        :func:`suspect_triangles` of the kept triangles.

    Returns
    -------
    observed : (N,) bool
    counts : dict of str to int
        Unobserved vertices by reason: ``"no_surface"`` and each of ``suspect``'s (a
        vertex counts under the first reason that applies, in that order).
    """
    hit = triangle_at_vertex >= 0
    observed = hit.copy()
    counts = {"no_surface": int((~hit).sum())}
    index = triangle_at_vertex[hit]
    for name, bad in suspect.items():
        flagged = np.zeros_like(hit)
        flagged[hit] = bad[index]
        counts[name] = int((flagged & observed).sum())
        observed &= ~flagged
    return observed, counts


@dataclass(frozen=True, eq=False)
class Registration:
    """One scan in dense correspondence with the reference.

    Attributes
    ----------
    points : (N, 3) float64
        Registered vertices, mm, in the scan's own frame.
    colours : (N, 3) float64
        Per-vertex RGB in [0, 1], sampled from the scan's texture (or colours).
    texture : (H, W, 3) uint8 or None
        The scan's texture resampled into the reference texture layout.
    covered : (N,) bool
        Vertices *observed*: they sample trustworthy scan surface (module docstring).
        The rest are unobserved, and hold a fill or a prediction.
    texture_coverage : float
        Fraction of reference texels inside the face mask that had scan data.
    to_aligned : Similarity
        Scan frame -> aligned (Procrustes, post-aligned, mm) frame.
    """

    points: np.ndarray
    colours: np.ndarray
    texture: np.ndarray | None
    covered: np.ndarray
    texture_coverage: float
    to_aligned: Similarity

    @property
    def unobserved(self) -> np.ndarray:
        """(N,) bool: the vertices that are not observed."""
        return ~np.asarray(self.covered, dtype=bool)

    @property
    def coverage(self) -> float:
        """Fraction of reference vertices that had scan data."""
        return float(self.covered.mean())

    def mesh(self, reference: ReferenceGrid) -> TexturedMesh:
        """The registered face as a mesh on the reference topology, with colours and
        (when present) the texture in the reference UV layout."""
        colours = np.clip(np.rint(self.colours * 255), 0, 255).astype(np.uint8)
        return TexturedMesh(
            points=self.points,
            triangles=reference.triangles,
            uv=reference.texture_uv if self.texture is not None else None,
            texture=self.texture,
            colours=colours,
        )


def harmonic_fill(laplacian, values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill ``values[~known]`` by solving the Laplace equation with known values fixed."""
    unknown = ~known
    if not unknown.any() or not known.any():
        return values
    lap = laplacian.tocsr()
    l_uu = lap[unknown][:, unknown].tocsc()
    l_uk = lap[unknown][:, known]
    rhs = -(l_uk @ values[known])
    # Components without any known vertex make l_uu singular: give them a tiny
    # diagonal pull to zero, then replace by their nearest known value below.
    l_uu = l_uu + scipy.sparse.identity(l_uu.shape[0], format="csc") * 1e-9
    filled = values.copy()
    filled[unknown] = scipy.sparse.linalg.spsolve(l_uu, rhs).reshape(-1, values.shape[1])
    return filled


def fill_from_template(
    registration: Registration, template: np.ndarray, reference: ReferenceGrid
) -> Registration:
    """Refill a registration's uncovered vertices from a template face.

    Where the scan had no data (a hole, the far cheek of a turned head) a harmonic
    membrane across the gap is a poor guess of the face. Here the gap takes the
    template's shape instead (e.g. the mean of the registered faces, aligned frame),
    offset by the harmonic interpolation of the scan's difference from the template:
    ``x = t + harmonic(x - t)``, which equals the scan wherever it has data and blends
    smoothly into the template's shape across the gap.

    Parameters
    ----------
    registration : Registration
    template : (N, 3) float64
        A complete face on the reference topology, aligned frame, mm.
    reference : ReferenceGrid

    Returns
    -------
    Registration
        Same covered vertices, new filled ones (scan frame).
    """
    covered = registration.covered
    if covered.all() or not covered.any():
        return registration
    aligned = registration.to_aligned.apply(registration.points)
    offset = harmonic_fill(reference.laplacian, aligned - template, covered)
    points = registration.to_aligned.inverse().apply(template + offset)
    points[covered] = registration.points[covered]
    return replace(registration, points=points)


def _coincident(points: np.ndarray, use: np.ndarray, *, tol: float = 1e-6) -> np.ndarray:
    """(l,) bool: used landmarks that coincide (within ``tol`` mm) with an earlier used one.

    Two landmarks mapped to one surface point (inner and outer lip corners of a closed
    mouth) would make the warp singular; the later of each pair is left out of the fit.
    """
    from scipy.spatial import cKDTree

    index = np.flatnonzero(use)
    duplicate = np.zeros(len(points), dtype=bool)
    for i, j in sorted(cKDTree(points[index]).query_pairs(tol)):
        duplicate[index[max(i, j)]] = True
    return duplicate


def _fill_texture(image: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Copy into every invalid pixel the value of the nearest valid pixel."""
    if valid.all() or not valid.any():
        return image
    _, (rows, cols) = scipy.ndimage.distance_transform_edt(~valid, return_indices=True)
    return image[rows, cols]


def _screen(pixels: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """Screen points for the rasteriser: depth ``-rho`` so the outermost surface wins."""
    return np.column_stack([pixels, -rho])


def register_scan(
    mesh: TexturedMesh,
    landmarks: np.ndarray,
    *,
    valid: np.ndarray | None = None,
    to_aligned: Similarity,
    unwrap: CylindricalUnwrap,
    mean_landmarks_uv: np.ndarray,
    reference: ReferenceGrid,
    warp: Warp = "tps",
    texture_width: int | None = 512,
    observation: ObservationConfig = ObservationConfig(),
    sliding: np.ndarray | None = None,
    smoothing: float | np.ndarray = 0.0,
) -> Registration:
    """Bring one scan into dense correspondence with the reference (module docstring).

    Parameters
    ----------
    mesh : TexturedMesh
        The raw scan, mm, scan frame, with texture coordinates and texture (or per-vertex
        colours).
    landmarks : (l, 3) float64
        The scan's landmarks on its surface, mm, scan frame.
    valid : (l,) bool, optional
        Landmarks to use; the warp is fitted to these only (default: all).
    to_aligned : Similarity
        Scan frame -> aligned frame (GPA, post-aligned, rescaled to mm).
    unwrap : CylindricalUnwrap
        The cylinder fitted to the mean landmarks.
    mean_landmarks_uv : (l, 2) float64
        The mean landmarks in the flattened space, mm.
    reference : ReferenceGrid
    warp : {"tps", "pwa"}
    texture_width : int or None
        Width in pixels of the resampled texture; None skips the texture.
    observation : ObservationConfig
        When a resampled vertex counts as observed (:func:`suspect_triangles`).
    sliding : (l,) bool, optional
        Semilandmarks: each slides along u of the flattened space (around the face, at
        its height), by at most :data:`MAX_CONTOUR_SLIDE_MM`,
        to where the warp from the mean bends least
        (:func:`~morphable.transforms.semilandmarks.slide_semilandmarks`), before the
        warp is fitted. Default: none.
    smoothing : float or (l,) float
        The warp approximates the landmarks with this smoothing, one value or one per
        landmark (:func:`~morphable.correspond.warps.fit_warp`); 0 interpolates them.

    Returns
    -------
    Registration
    """
    landmarks = np.asarray(landmarks, dtype=np.float64)
    if landmarks.shape != mean_landmarks_uv.shape[:1] + (3,):
        raise ValueError(f"scan has {len(landmarks)} landmarks, the mean {len(mean_landmarks_uv)}")
    aligned = to_aligned.apply(mesh.points)
    flat = unwrap.apply(aligned)  # (n, 3): u, v mm; rho mm
    use = np.ones(len(landmarks), bool) if valid is None else np.array(valid, dtype=bool)
    all_flat_landmarks = unwrap.apply(to_aligned.apply(landmarks))[:, :2]
    use &= ~_coincident(all_flat_landmarks, use)
    lip_polygon = _lip_gap(all_flat_landmarks, landmarks, use, observation.lip_gap_mm)
    flat_landmarks = all_flat_landmarks[use]
    if sliding is not None and np.any(np.asarray(sliding, dtype=bool)[use]):
        directions = np.zeros_like(flat_landmarks)
        directions[np.asarray(sliding, dtype=bool)[use], 0] = 1.0  # along u
        flat_landmarks, _ = slide_semilandmarks(
            flat_landmarks, mean_landmarks_uv[use], directions, max_slide=MAX_CONTOUR_SLIDE_MM
        )
    if np.ndim(smoothing):
        smoothing = np.asarray(smoothing, dtype=np.float64)[use]
    fitted = fit_warp(flat_landmarks, mean_landmarks_uv[use], warp, smoothing=smoothing)
    warped = fitted.apply(flat[:, :2])

    triangles = mesh.triangles
    u = flat[triangles, 0]
    straddles = u.max(axis=1) - u.min(axis=1) > CUT_FRACTION * 2 * np.pi * unwrap.radius
    # Only the face matters: far from the landmarks a warp extrapolates wildly and could
    # fold the back of the head or the neck over the face.
    lo, hi = flat_landmarks.min(axis=0), flat_landmarks.max(axis=0)
    pad = CROP_PADDING * (hi - lo)
    near = ((flat[:, :2] >= lo - pad) & (flat[:, :2] <= hi + pad)).all(axis=1)
    keep = (
        ~straddles & near[triangles].all(axis=1) & np.isfinite(warped[triangles]).all(axis=(1, 2))
    )
    triangles = triangles[keep]
    corner_uv = None if mesh.uv is None else mesh.uv[mesh.triangles_uv[keep]]  # (m, 3, 2)

    # Shape: a buffer whose pixel centres are the reference grid's vertices.
    rows, cols = reference.shape
    grid_px = reference.to_grid_pixels(warped)
    buffers = rasterise(_screen(grid_px, flat[:, 2]), triangles, cols, rows)
    col, row = reference.grid_index.T
    sampled = buffers.triangle[row, col]
    suspect = suspect_triangles(
        aligned,
        triangles,
        warped,
        unwrap,
        observation,
        flat=flat[:, :2],
        lip_polygon=lip_polygon,
        subset=np.unique(sampled[sampled >= 0]),  # only the triangles sampled
    )
    covered, _ = observed_vertices(sampled, suspect)
    xyz = interpolate(buffers, mesh.points, triangles)[row, col]
    points = np.where(covered[:, None], xyz, 0.0)

    if mesh.has_texture:
        uv_at = interpolate(buffers, corner_uv, triangles)[row, col]
        colours = np.zeros((reference.n_points, 3))
        colours[covered] = sample_texture(mesh.texture, uv_at[covered])
    elif mesh.colours is not None:
        colours = interpolate(buffers, mesh.colours / 255.0, triangles)[row, col]
        colours = np.where(covered[:, None], colours, 0.0)
    else:
        colours = np.full((reference.n_points, 3), 0.5)

    points = harmonic_fill(reference.laplacian, points, covered)
    colours = harmonic_fill(reference.laplacian, colours, covered)

    texture = None
    texture_coverage = float(covered.mean())
    if texture_width is not None and mesh.has_texture:
        width, height = reference.texture_size(texture_width)
        tex_px = reference.to_texture_pixels(warped, texture_width)
        tex_buffers = rasterise(_screen(tex_px, flat[:, 2]), triangles, width, height)
        valid = tex_buffers.mask
        uv_img = interpolate(tex_buffers, corner_uv, triangles)
        image = np.zeros((height, width, 3))
        image[valid] = sample_texture(mesh.texture, uv_img[valid])
        inside = reference.texture_mask(texture_width)
        texture_coverage = float(valid[inside].mean()) if inside.any() else 0.0
        image = _fill_texture(image, valid)
        texture = np.clip(np.rint(image * 255), 0, 255).astype(np.uint8)

    return Registration(
        points=points,
        colours=np.clip(colours, 0.0, 1.0),
        texture=texture,
        covered=covered,
        texture_coverage=texture_coverage,
        to_aligned=to_aligned,
    )

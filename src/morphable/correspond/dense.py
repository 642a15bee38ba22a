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
4. reference vertices that no warped triangle covers (holes in the scan, or the mask edge
   beyond the scan) are filled by harmonic interpolation over the reference mesh from
   the covered ones, and texels by the nearest covered texel, so no registered vertex or
   texel lacks data (the black-sample artefact of thesis 7.1.1); the fraction that had
   real data is reported as coverage.

The registered points are in the scan's **own** coordinates, so the registered mesh
overlays the raw scan.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import scipy.ndimage
import scipy.sparse.linalg

from morphable.correspond.reference import ReferenceGrid
from morphable.geometry import TexturedMesh
from morphable.raster import interpolate, rasterise, sample_texture
from morphable.transforms.cylindrical import CylindricalUnwrap
from morphable.transforms.piecewise_affine import PiecewiseAffine
from morphable.transforms.similarity import Similarity
from morphable.transforms.tps import ThinPlateSpline

__all__ = ["Registration", "fill_from_template", "fit_warp", "harmonic_fill", "register_scan"]

Warp = Literal["tps", "pwa"]

#: Triangles whose flattened u-extent exceeds this fraction of the circumference
#: straddle the cut behind the head; they are dropped before rasterising.
CUT_FRACTION = 0.5

#: Scan triangles further than this fraction of the landmarks' extent outside the
#: landmarks' bounding box (flattened space) are not resampled.
CROP_PADDING = 0.3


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
        Vertices that had scan data (the rest were filled).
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


def fit_warp(source: np.ndarray, target: np.ndarray, kind: Warp = "tps"):
    """The 2D warp taking ``source`` (l, 2) landmarks to ``target`` (l, 2), in mm."""
    if kind == "tps":
        return ThinPlateSpline.fit(source, target)
    if kind == "pwa":
        return PiecewiseAffine.fit(source, target, extrapolate=False)
    raise ValueError(f"warp must be 'tps' or 'pwa', got {kind!r}")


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

    Returns
    -------
    Registration
    """
    landmarks = np.asarray(landmarks, dtype=np.float64)
    if landmarks.shape != mean_landmarks_uv.shape[:1] + (3,):
        raise ValueError(f"scan has {len(landmarks)} landmarks, the mean {len(mean_landmarks_uv)}")
    flat = unwrap.apply(to_aligned.apply(mesh.points))  # (n, 3): u, v mm; rho mm
    use = np.ones(len(landmarks), bool) if valid is None else np.array(valid, dtype=bool)
    use &= ~_coincident(unwrap.apply(to_aligned.apply(landmarks))[:, :2], use)
    flat_landmarks = unwrap.apply(to_aligned.apply(landmarks[use]))[:, :2]
    warped = fit_warp(flat_landmarks, mean_landmarks_uv[use], warp).apply(flat[:, :2])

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
    covered = buffers.triangle[row, col] >= 0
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

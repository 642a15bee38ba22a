"""Texture landmarks (pixels) to mesh landmarks (mm): thesis 3.4.

Two mappings from a landmark's position in the texture image to a point on the scan:

``"nearest"`` (the thesis's method)
    Each landmark is assigned the vertex whose texture coordinate, converted to pixels,
    is nearest to it (least squares in pixel space). When two landmarks claim the same
    vertex, the one whose *second*-nearest vertex is nearer is reassigned to that second
    vertex and the other keeps the contested one — the thesis's greedy tie rule. The rule
    is applied until no vertex is claimed twice: in a conflict among several landmarks
    the one whose next candidate is farthest keeps the vertex and every other claimant
    moves on to its next candidate (pairwise, that is the thesis's rule), equal
    distances going to the lower landmark index. The result is a vertex, so the error is
    up to half an inter-vertex distance (~0.5-1 mm on BU-4DFE).

``"barycentric"`` (default)
    The triangle whose texture-space triangle (through its per-corner texture
    coordinates, so UV seams are honoured) contains the landmark is found, and the 3D
    point with the same barycentric coordinates on that triangle is returned: exact on
    the piecewise-linear surface. Where UV triangles overlap, the one with the
    texture layout's dominant orientation is preferred (a fold or a back-projected patch
    has the opposite one), then the lower triangle index.

Snapping (``"barycentric"``)
    A landmark inside no UV triangle — an annotator's click on the rim of an eye hole or
    of the gap between open lips, where the photograph shows skin the scanner did not
    capture — gets the closest point of the nearest UV triangle (nearest in texture
    pixels), lifted to 3D through that triangle's barycentric coordinates. Within
    ``snap_tolerance_px`` (default :data:`SNAP_TOLERANCE_PX`) of the surface, and
    within ``snap_tolerance_mm`` (:data:`SNAP_TOLERANCE_MM`) when that texture step is
    measured on the surface through the nearest triangle's texture-to-3D map, it is
    trusted: status ``"snapped"``. Farther off it is ``"off_surface"``: the point is
    still given (the nearest surface point) but is to be treated as missing.
    ``docs/landmark-input.md`` has the measurement behind the default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from morphable.geometry.conventions import uv_to_pixel
from morphable.geometry.landmarks import Landmarks
from morphable.geometry.mesh import TexturedMesh

__all__ = [
    "MAPPINGS",
    "STATUS_AMBIGUOUS",
    "STATUS_OFF_SURFACE",
    "STATUS_OK",
    "STATUS_SNAPPED",
    "SNAP_TOLERANCE_MM",
    "SNAP_TOLERANCE_PX",
    "TextureMapping",
    "texture_corner_pixels",
    "texture_to_mesh",
]

Mapping = Literal["barycentric", "nearest"]
MAPPINGS = ("barycentric", "nearest")

#: The landmark lies inside exactly one UV triangle (or, for ``nearest``, got a vertex).
STATUS_OK = "ok"
#: Inside several overlapping UV triangles; one was chosen by the documented rule.
STATUS_AMBIGUOUS = "ambiguous"
#: Inside no UV triangle but within the snapping tolerance: the closest point of the
#: nearest UV triangle, trusted.
STATUS_SNAPPED = "snapped"
#: Inside no UV triangle and beyond the snapping tolerance: the nearest triangle's closest
#: point is given, but the landmark is missing for every later stage.
STATUS_OFF_SURFACE = "off_surface"
#: Texture pixels within which a landmark outside every UV triangle is snapped onto the
#: surface (the closest point of the nearest UV triangle) rather than dropped. Chosen
#: from the snapping error against the true surface point as a function of the
#: distance, on synthetic scans with eye and mouth holes (docs/landmark-input.md).
SNAP_TOLERANCE_PX = 3.0
#: ... and within this many mm, the snapping step measured through the nearest
#: triangle's texture-to-3D map (about 3 px on a frontal face photographed at
#: 0.5 mm per pixel; far fewer pixels on a rim seen at a grazing angle).
SNAP_TOLERANCE_MM = 1.5

#: Barycentric tolerance for "inside" (points on a shared edge belong to both).
_INSIDE_EPS = 1e-9
#: Landmarks tested against the triangles' bounding boxes at once (bounds memory to
#: about _CHUNK x m booleans).
_CHUNK = 16
#: UV-triangle centroids examined for the closest-triangle fallback.
_FALLBACK_K = 64
#: Vertex candidates per landmark initially fetched for the nearest-vertex tie rule.
_NEAREST_K = 8


@dataclass(frozen=True, eq=False)
class TextureMapping:
    """Mesh landmarks derived from texture landmarks, with per-point diagnostics.

    Attributes
    ----------
    landmarks : Landmarks
        ``space="mesh"``: (l, 3) float64 points in millimetres in the mesh's frame, with
        the texture landmarks' groups; ``vertex_indices`` set for ``"nearest"``.
    method : {"barycentric", "nearest"}
    triangle : (l,) int64
        Triangle holding each point; for ``"nearest"`` the first triangle using the
        assigned vertex.
    barycentric : (l, 3) float64
        Weights of the triangle's corners, summing to 1; for ``"nearest"`` the assigned
        vertex's corner has weight 1.
    status : tuple of str
        Per point: :data:`STATUS_OK`, :data:`STATUS_AMBIGUOUS`, :data:`STATUS_SNAPPED`
        or :data:`STATUS_OFF_SURFACE`.
    distance_px : (l,) float64
        Texture-space distance from the landmark to where it was mapped from: 0 inside a
        triangle, the gap to the nearest triangle off the surface, the distance to the
        assigned vertex's texture coordinate for ``"nearest"``.
    distance_mm : (l,) float64
        Off the surface (``"barycentric"``): the snapping step in mm, through the
        nearest triangle's texture-to-3D map; 0 elsewhere.
    """

    landmarks: Landmarks
    method: str
    triangle: np.ndarray
    barycentric: np.ndarray
    status: tuple[str, ...]
    distance_px: np.ndarray
    distance_mm: np.ndarray

    @property
    def off_surface(self) -> np.ndarray:
        """(l,) bool: points on no UV triangle and beyond the snapping tolerance (missing)."""
        return np.array([s == STATUS_OFF_SURFACE for s in self.status], dtype=bool)

    @property
    def snapped(self) -> np.ndarray:
        """(l,) bool: points on no UV triangle, snapped onto the nearest one."""
        return np.array([s == STATUS_SNAPPED for s in self.status], dtype=bool)


def texture_corner_pixels(
    mesh: TexturedMesh, image_size: tuple[int, int] | None = None
) -> np.ndarray:
    """``(m, 3, 2)`` texture pixel of every triangle corner (x right, y down, pixel centres
    at integers; :func:`~morphable.geometry.conventions.uv_to_pixel`), in the mesh's
    texture image or one of ``image_size = (width, height)``.

    Raises
    ------
    ValueError
        No texture coordinates, or neither a texture image nor ``image_size``.
    """
    if mesh.uv is None:
        raise ValueError("mesh has no texture coordinates: texture landmarks cannot be mapped")
    if image_size is None:
        if mesh.texture is None:
            raise ValueError("mesh has no texture image; pass image_size=(width, height)")
        height, width = mesh.texture.shape[:2]
    else:
        width, height = image_size
    return uv_to_pixel(mesh.corner_uv, width, height)


def _closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on 2D triangles to a point, as barycentric weights and distance.

    p : (2,), tri : (k, 3, 2) -> weights (k, 3), distance (k,). The closest point is
    inside (the projection), or on one of the three edges.
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    best_w = np.zeros((len(tri), 3))
    best_d = np.full(len(tri), np.inf)
    for (i, j), (u, v) in zip(((0, 1), (1, 2), (2, 0)), ((a, b), (b, c), (c, a)), strict=True):
        e = v - u
        length2 = np.einsum("ij,ij->i", e, e)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(length2 > 0, np.einsum("ij,ij->i", p - u, e) / length2, 0.0)
        s = np.clip(s, 0.0, 1.0)
        q = u + s[:, None] * e
        d = np.linalg.norm(p - q, axis=1)
        better = d < best_d
        w = np.zeros((len(tri), 3))
        w[:, i] = 1.0 - s
        w[:, j] = s
        best_w[better] = w[better]
        best_d[better] = d[better]
    return best_w, best_d


def _inside_weights(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(k, 3) barycentric weights of one 2D point in k triangles (NaN if degenerate)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        wb = ((p[0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (p[1] - a[:, 1]) * (c[:, 0] - a[:, 0])) / det
        wc = ((b[:, 0] - a[:, 0]) * (p[1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (p[0] - a[:, 0])) / det
    return np.stack([1.0 - wb - wc, wb, wc], axis=1)


def _extrapolated_mm(p: np.ndarray, tri2d: np.ndarray, tri3d: np.ndarray, w: np.ndarray) -> float:
    """3D length (mm) of the texture step from the closest point ``w`` of a triangle to
    ``p`` (px), through the triangle's own texture-to-surface map (inf if degenerate)."""
    e2 = np.column_stack([tri2d[1] - tri2d[0], tri2d[2] - tri2d[0]])  # (2, 2) px
    e3 = np.column_stack([tri3d[1] - tri3d[0], tri3d[2] - tri3d[0]])  # (3, 2) mm
    if abs(np.linalg.det(e2)) < 1e-12:
        return np.inf
    step = np.linalg.solve(e2, p - w @ tri2d)  # px -> the triangle's edge coordinates
    return float(np.linalg.norm(e3 @ step))


def _barycentric(
    mesh: TexturedMesh,
    pixels: np.ndarray,
    corners: np.ndarray,
    snap_tolerance_px: float,
    snap_tolerance_mm: float,
):
    m = len(corners)
    lo = corners.min(axis=1) - 1e-9  # (m, 2)
    hi = corners.max(axis=1) + 1e-9
    signed = (corners[:, 1, 0] - corners[:, 0, 0]) * (corners[:, 2, 1] - corners[:, 0, 1]) - (
        corners[:, 1, 1] - corners[:, 0, 1]
    ) * (corners[:, 2, 0] - corners[:, 0, 0])
    dominant = 1.0 if (signed > 0).sum() >= (signed < 0).sum() else -1.0
    tree = None
    n = len(pixels)
    triangle = np.full(n, -1, dtype=np.int64)
    weights = np.zeros((n, 3))
    distance = np.zeros(n)
    distance_mm = np.zeros(n)
    status = [STATUS_OK] * n
    for start in range(0, n, _CHUNK):
        block = pixels[start : start + _CHUNK]
        in_box = (
            (block[:, None, 0] >= lo[None, :, 0])
            & (block[:, None, 0] <= hi[None, :, 0])
            & (block[:, None, 1] >= lo[None, :, 1])
            & (block[:, None, 1] <= hi[None, :, 1])
        )
        for r, p in enumerate(block):
            k = start + r
            candidates = np.flatnonzero(in_box[r])
            w = _inside_weights(p, corners[candidates])
            inside = np.all(w >= -_INSIDE_EPS, axis=1) & np.isfinite(w).all(axis=1)
            hits = candidates[inside]
            if len(hits):
                # Prefer the layout's dominant orientation, then the lowest index;
                # several hits with the same orientation on a shared edge or corner
                # are not ambiguous (they give the same 3D point).
                oriented = hits[np.sign(signed[hits]) == dominant]
                chosen = oriented[0] if len(oriented) else hits[0]
                if len(oriented) > 1 and not _shares_point(mesh, oriented, corners, p):
                    status[k] = STATUS_AMBIGUOUS
                triangle[k] = chosen
                weights[k] = np.clip(w[inside][hits == chosen][0], 0.0, None)
                weights[k] /= weights[k].sum()
                continue
            if tree is None:
                tree = cKDTree(corners.mean(axis=1))
            _, near = tree.query(p, k=min(_FALLBACK_K, m))
            near = np.atleast_1d(near)
            w, d = _closest_on_triangles(p, corners[near])
            best = int(np.argmin(d))
            triangle[k] = near[best]
            weights[k] = w[best]
            distance[k] = d[best]
            t = near[best]
            corners3d = mesh.points[mesh.triangles[t]]
            distance_mm[k] = _extrapolated_mm(p, corners[t], corners3d, w[best])
            near_enough = d[best] <= snap_tolerance_px and distance_mm[k] <= snap_tolerance_mm
            status[k] = STATUS_SNAPPED if near_enough else STATUS_OFF_SURFACE
    corners3d = mesh.points[mesh.triangles[triangle]]  # (n, 3, 3)
    points = np.einsum("nk,nkd->nd", weights, corners3d)
    return points, triangle, weights, tuple(status), distance, distance_mm


def _shares_point(mesh: TexturedMesh, hits: np.ndarray, corners: np.ndarray, p) -> bool:
    """True when all hit triangles put ``p`` at the same 3D point (an edge/corner tie)."""
    w = np.clip(_inside_weights(p, corners[hits]), 0.0, None)
    w /= w.sum(axis=1, keepdims=True)
    points = np.einsum("hk,hkd->hd", w, mesh.points[mesh.triangles[hits]])
    return bool(np.allclose(points, points[0], atol=1e-9, rtol=0.0))


def _corner_vertex_pixels(mesh: TexturedMesh, corners: np.ndarray):
    """Distinct (vertex, texture pixel) pairs: a seam vertex has one row per UV."""
    vertex = mesh.triangles.ravel()
    pix = corners.reshape(-1, 2)
    key = np.stack([vertex.astype(np.float64), pix[:, 0], pix[:, 1]], axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    first = np.sort(first)
    return vertex[first], pix[first]


def _next_distance(candidates: tuple[np.ndarray, np.ndarray], pointer: int) -> float:
    """Distance of a landmark's next candidate vertex after ``pointer`` (inf if none)."""
    verts, dists = candidates
    return float(dists[pointer + 1]) if pointer + 1 < len(verts) else np.inf


def _nearest(mesh: TexturedMesh, pixels: np.ndarray, corners: np.ndarray):
    vertex_of, pix = _corner_vertex_pixels(mesh, corners)
    tree = cKDTree(pix)
    n = len(pixels)
    k = min(_NEAREST_K, len(pix))

    def candidates(kk: int) -> list[tuple[np.ndarray, np.ndarray]]:
        d, idx = tree.query(pixels, k=kk)
        d, idx = np.atleast_2d(d).reshape(n, -1), np.atleast_2d(idx).reshape(n, -1)
        out = []
        for row_d, row_i in zip(d, idx, strict=True):
            verts = vertex_of[row_i]
            _, first = np.unique(verts, return_index=True)  # nearest UV of each vertex
            first = np.sort(first)
            out.append((verts[first], row_d[first]))
        return out

    cand = candidates(k)
    pointer = np.zeros(n, dtype=np.int64)
    while True:
        # Make sure every landmark has a next candidate to move to.
        short = [i for i in range(n) if pointer[i] + 1 >= len(cand[i][0])]
        if short and k < len(pix):
            k = min(2 * k, len(pix))
            cand = candidates(k)
            continue
        claimed = np.array([cand[i][0][pointer[i]] for i in range(n)])
        order = np.argsort(claimed, kind="stable")
        values, starts, counts = np.unique(claimed[order], return_index=True, return_counts=True)
        conflicts = [order[s : s + c] for s, c in zip(starts, counts, strict=True) if c > 1]
        if not conflicts:
            break
        moved = False
        for group in conflicts:
            group = np.sort(group)
            nxt = np.array([_next_distance(cand[i], pointer[i]) for i in group])
            # The claimant with the farthest next candidate keeps the vertex (ties:
            # lowest landmark index); everyone else moves on (thesis 3.4).
            keeper = group[int(np.argmax(nxt))]
            for i, d in zip(group, nxt, strict=True):
                if i != keeper and np.isfinite(d):
                    pointer[i] += 1
                    moved = True
        if not moved:  # more landmarks than vertices: give up on the remainder
            break
    vertex = np.array([cand[i][0][pointer[i]] for i in range(n)], dtype=np.int64)
    distance = np.array([cand[i][1][pointer[i]] for i in range(n)])
    # One triangle corner using each vertex, for a uniform (triangle, weights) record.
    corner_of_vertex = np.full(mesh.n_points, -1, dtype=np.int64)
    corner_of_vertex[mesh.triangles.ravel()[::-1]] = np.arange(mesh.triangles.size)[::-1]
    flat = corner_of_vertex[vertex]
    weights = np.zeros((n, 3))
    weights[np.arange(n), flat % 3] = 1.0
    return mesh.points[vertex], vertex, flat // 3, weights, distance


def texture_to_mesh(
    mesh: TexturedMesh,
    landmarks: Landmarks,
    *,
    method: Mapping = "barycentric",
    image_size: tuple[int, int] | None = None,
    snap_tolerance_px: float = SNAP_TOLERANCE_PX,
    snap_tolerance_mm: float = SNAP_TOLERANCE_MM,
) -> TextureMapping:
    """Map texture landmarks onto the mesh surface (thesis 3.4).

    Parameters
    ----------
    mesh : TexturedMesh
        With texture coordinates (per vertex or per corner).
    landmarks : Landmarks
        ``space="image"``: (l, 2) pixel positions in the texture image (x right, y down,
        pixel centres at integers).
    method : {"barycentric", "nearest"}, keyword-only
        See the module docstring.
    image_size : (width, height), keyword-only, optional
        Texture image size in pixels; defaults to the mesh's texture.
    snap_tolerance_px : float, keyword-only
        ``"barycentric"``: a landmark inside no UV triangle and at most this many texture
        pixels from the nearest one is snapped onto it (status ``"snapped"``); farther
        off it is ``"off_surface"`` (missing). 0 snaps nothing, ``inf`` every point.
    snap_tolerance_mm : float, keyword-only
        And at most this many mm: the snapping step measured on the surface, through
        the nearest triangle's own texture-to-3D map (``distance_mm``). A rim triangle
        seen at a grazing angle (the silhouette of a turned head) spans many mm per
        texture pixel: a point a pixel beyond it is not snapped.

    Returns
    -------
    TextureMapping

    Raises
    ------
    ValueError
        The mesh has no texture coordinates, no size is known, the landmarks are not
        image landmarks, or the method is unknown.

    Examples
    --------
    A unit square textured with the whole 4 x 4 image, the pixel centre (1.5, 1.5)
    being the image's middle:

    >>> square = TexturedMesh(points=[[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0]],
    ...                       triangles=[[0, 1, 2], [0, 2, 3]],
    ...                       uv=[[0, 0], [1, 0], [1, 1], [0, 1]])
    >>> mapped = texture_to_mesh(square, Landmarks(np.array([[1.5, 1.5]])), image_size=(4, 4))
    >>> mapped.landmarks.points, mapped.status
    (array([[5., 5., 0.]]), ('ok',))
    """
    if method not in MAPPINGS:
        raise ValueError(f"method must be one of {MAPPINGS}, got {method!r}")
    if landmarks.space != "image":
        raise ValueError(f"texture landmarks must have space='image', got {landmarks.space!r}")
    if mesh.n_triangles == 0:
        raise ValueError("mesh has no triangles")
    for name, value in (("snap_tolerance_px", snap_tolerance_px),
                        ("snap_tolerance_mm", snap_tolerance_mm)):
        if not value >= 0:  # NaN too
            raise ValueError(f"{name} must be >= 0, got {value!r}")
    corners = texture_corner_pixels(mesh, image_size)
    pixels = landmarks.points
    if method == "barycentric":
        points, triangle, weights, status, distance, distance_mm = _barycentric(
            mesh, pixels, corners, snap_tolerance_px, snap_tolerance_mm
        )
        lm = Landmarks(points, "mesh", landmarks.groups)
    else:
        points, vertex, triangle, weights, distance = _nearest(mesh, pixels, corners)
        status = (STATUS_OK,) * len(points)
        distance_mm = np.zeros(len(points))
        lm = Landmarks(points, "mesh", landmarks.groups, vertex_indices=vertex)
    return TextureMapping(
        landmarks=lm,
        method=method,
        triangle=np.asarray(triangle, dtype=np.int64),
        barycentric=weights,
        status=status,
        distance_px=np.asarray(distance, dtype=np.float64),
        distance_mm=distance_mm,
    )

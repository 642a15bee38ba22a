"""Software z-buffer rasteriser: triangle-id, barycentric and depth buffers.

The rasteriser turns triangles given in screen space into three per-pixel buffers —
which triangle is visible, the barycentric weights of its corners at the pixel centre,
and the depth of the surface there — from which any per-vertex or per-corner attribute
is interpolated (:func:`interpolate`). It stands in for the thesis's bespoke OpenGL
renderer (thesis 1.1). The synthetic scanner renders depth and colour images with it;
the landmark stage renders a textured mesh frontally and maps 2D detections back onto
the surface through the triangle and barycentric buffers (thesis 3.4 does this through
the texture coordinates); dense correspondence rasterises each warped, flattened mesh
into a *coordinate buffer* of its unwarped 3D coordinates, interpolated linearly like
colour (thesis 5.3.1).

Screen space (:mod:`morphable.geometry.conventions`)
    Points are ``(x, y, depth)``: x right and y down in pixels with pixel centres at
    integers from 0, depth increasing away from the camera (smaller is nearer).

Coverage
    Pixel ``(i, j)`` (column i, row j) is covered by a triangle when its centre
    ``(i, j)`` lies inside the triangle's ``(x, y)`` projection. A centre exactly on an
    edge belongs to the triangle on the edge's lower side (larger y), or to the one on
    its right side when the edge is vertical — a top-left fill rule — so that an edge
    shared by two triangles covers each pixel centre on it exactly once: no gaps, no
    double coverage. The edge functions are evaluated from the edge's endpoints in a
    canonical order, so both triangles sharing an edge get exactly opposite values and
    the rule holds in floating point, not only in exact arithmetic. (Around a vertex
    shared by several triangles the sides of a pixel centre within rounding error of
    the vertex are decided edge by edge; for coordinates on a binary grid such as
    integers or quarter pixels all tests are exact.) Coordinates beyond about 1e150
    overflow the edge functions and such triangles are skipped.

Facing
    A triangle counter-clockwise seen from outside (the conventions' winding), viewed
    from outside by a camera whose image has x right and y down, has a *negative*
    signed area ``(b - a) x (c - a)`` in pixel space: the y flip from the world's y-up
    to the image's y-down turns counter-clockwise into clockwise. Take the world
    triangle ``a = (0, 0), b = (1, 0), c = (0, 1)`` (counter-clockwise, normal +z, towards
    a viewer on +z): in pixels ``c`` lands at ``y = -1``, and
    ``(bx - ax)(cy - ay) - (by - ay)(cx - ax) = 1 * -1 - 0 = -1``. With
    ``cull_backfaces=True`` triangles with positive signed area (facing away) are
    dropped. A projection that mirrors the image (x left, or y up) reverses this.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["RasterBuffers", "interpolate", "rasterise"]


@dataclass(frozen=True, eq=False)
class RasterBuffers:
    """The per-pixel output of :func:`rasterise`.

    Parameters
    ----------
    triangle : (h, w) int32
        Index of the visible triangle, -1 where no triangle covers the pixel.
    barycentric : (h, w, 3) float64
        Weights of the visible triangle's corners ``(a, b, c)`` (in the order of the
        ``triangles`` array) at the pixel centre, summing to 1 (each >= 0 up to
        rounding, about 1e-16); perspective-correct
        when rasterised with ``perspective=True``. 0 where empty.
    depth : (h, w) float64
        Depth of the visible surface in the units of the screen points' depth, +inf
        where empty.
    """

    triangle: np.ndarray
    barycentric: np.ndarray
    depth: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(h, w) bool: True where a triangle is visible."""
        return self.triangle >= 0

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)`` of the buffers in pixels."""
        return self.triangle.shape


@numba.njit(cache=True, nogil=True, inline="always")
def _edge_frame(px, py, qx, qy):
    """Canonical origin, direction and sign of the directed edge p -> q.

    The edge function ``sign * (dx * (y - oy) - dy * (x - ox))`` is computed from the
    lexicographically smaller endpoint, so the reversed edge q -> p gives exactly the
    negated value.
    """
    if px < qx or (px == qx and py < qy):
        return px, py, qx - px, qy - py, 1.0
    return qx, qy, px - qx, py - qy, -1.0


@numba.njit(cache=True, nogil=True, inline="always")
def _before(px, py, qx, qy):
    """Lexicographic order of points by (x, y)."""
    return px < qx or (px == qx and py < qy)


@numba.njit(cache=True, nogil=True, inline="always")
def _owns_ties(px, py, qx, qy):
    """Tie rule for the directed edge p -> q of a positively oriented triangle.

    The inward normal is ``(-(qy - py), qx - px)``; a pixel centre on the edge belongs to
    this triangle when the normal points down (+y), or right for a vertical edge. The
    neighbour across the edge traverses it the other way and gets the opposite answer.
    """
    dx = qx - px
    return dx > 0.0 or (dx == 0.0 and qy - py < 0.0)


@numba.njit(cache=True, nogil=True)
def _rasterise_kernel(screen, triangles, perspective, cull, tri_buf, bary_buf, depth_buf):
    height, width = tri_buf.shape
    for t in range(triangles.shape[0]):
        ia = triangles[t, 0]
        ib = triangles[t, 1]
        ic = triangles[t, 2]
        ax, ay, az = screen[ia, 0], screen[ia, 1], screen[ia, 2]
        bx, by, bz = screen[ib, 0], screen[ib, 1], screen[ib, 2]
        cx, cy, cz = screen[ic, 0], screen[ic, 1], screen[ic, 2]
        if not (
            np.isfinite(ax)
            and np.isfinite(ay)
            and np.isfinite(az)
            and np.isfinite(bx)
            and np.isfinite(by)
            and np.isfinite(bz)
            and np.isfinite(cx)
            and np.isfinite(cy)
            and np.isfinite(cz)
        ):
            continue
        if perspective and (az <= 0.0 or bz <= 0.0 or cz <= 0.0):
            continue
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if area == 0.0:
            continue
        if cull and area > 0.0:
            continue
        # Canonical corner order, independent of how the triangle lists its corners
        # (so duplicated faces give bit-identical depths and z-ties go to the lower
        # index): sort lexicographically by (x, y), then orient positively by swapping
        # the last two. sa, sb, sc remember which output slot each corner's weight
        # goes to.
        sa, sb, sc = 0, 1, 2
        if _before(bx, by, ax, ay):
            ax, ay, az, sa, bx, by, bz, sb = bx, by, bz, sb, ax, ay, az, sa
        if _before(cx, cy, bx, by):
            bx, by, bz, sb, cx, cy, cz, sc = cx, cy, cz, sc, bx, by, bz, sb
        if _before(bx, by, ax, ay):
            ax, ay, az, sa, bx, by, bz, sb = bx, by, bz, sb, ax, ay, az, sa
        if (bx - ax) * (cy - ay) - (by - ay) * (cx - ax) < 0.0:
            bx, by, bz, sb, cx, cy, cz, sc = cx, cy, cz, sc, bx, by, bz, sb

        # Pixel bounding box, clamped to the image (in float first: no int overflow).
        fx0 = max(min(ax, bx, cx), 0.0)
        fx1 = min(max(ax, bx, cx), width - 1.0)
        fy0 = max(min(ay, by, cy), 0.0)
        fy1 = min(max(ay, by, cy), height - 1.0)
        if fx0 > fx1 or fy0 > fy1:
            continue
        x0 = int(np.ceil(fx0))
        x1 = int(np.floor(fx1))
        y0 = int(np.ceil(fy0))
        y1 = int(np.floor(fy1))

        # Edge k is opposite corner k; its function is the (doubled) weight of corner k.
        o0x, o0y, d0x, d0y, s0 = _edge_frame(bx, by, cx, cy)
        o1x, o1y, d1x, d1y, s1 = _edge_frame(cx, cy, ax, ay)
        o2x, o2y, d2x, d2y, s2 = _edge_frame(ax, ay, bx, by)
        tie0 = _owns_ties(bx, by, cx, cy)
        tie1 = _owns_ties(cx, cy, ax, ay)
        tie2 = _owns_ties(ax, ay, bx, by)
        qa = 1.0 / az if perspective else 0.0
        qb = 1.0 / bz if perspective else 0.0
        qc = 1.0 / cz if perspective else 0.0

        for j in range(y0, y1 + 1):
            fj = float(j)
            for i in range(x0, x1 + 1):
                fi = float(i)
                e0 = s0 * (d0x * (fj - o0y) - d0y * (fi - o0x))
                if e0 < 0.0 or (e0 == 0.0 and not tie0):
                    continue
                e1 = s1 * (d1x * (fj - o1y) - d1y * (fi - o1x))
                if e1 < 0.0 or (e1 == 0.0 and not tie1):
                    continue
                e2 = s2 * (d2x * (fj - o2y) - d2y * (fi - o2x))
                if e2 < 0.0 or (e2 == 0.0 and not tie2):
                    continue
                total = e0 + e1 + e2
                if not total > 0.0:  # a sliver whose rounding disagrees with its area
                    continue
                wb = e1 / total
                wc = e2 / total
                wa = 1.0 - wb - wc
                if perspective:
                    # 1/z is affine in screen space; the 3D weights are b_k / z_k.
                    inv = qa + wb * (qb - qa) + wc * (qc - qa)
                    z = 1.0 / inv
                    wb = wb * qb * z
                    wc = wc * qc * z
                    wa = 1.0 - wb - wc
                else:
                    # Plane form: exact for a constant depth.
                    z = az + wb * (bz - az) + wc * (cz - az)
                if z < depth_buf[j, i]:  # strict: the lower triangle index wins ties
                    depth_buf[j, i] = z
                    tri_buf[j, i] = t
                    bary_buf[j, i, sa] = wa
                    bary_buf[j, i, sb] = wb
                    bary_buf[j, i, sc] = wc


@numba.njit(cache=True, nogil=True)
def _interpolate_kernel(tri_buf, bary_buf, rows, values, out):
    """out[j, i] = sum_k bary[j, i, k] * values[rows[tri[j, i], k]]; NaN where empty."""
    height, width = tri_buf.shape
    channels = values.shape[1]
    for j in range(height):
        for i in range(width):
            t = tri_buf[j, i]
            if t < 0:
                for c in range(channels):
                    out[j, i, c] = np.nan
                continue
            ra = rows[t, 0]
            rb = rows[t, 1]
            rc = rows[t, 2]
            wa = bary_buf[j, i, 0]
            wb = bary_buf[j, i, 1]
            wc = bary_buf[j, i, 2]
            for c in range(channels):
                out[j, i, c] = wa * values[ra, c] + wb * values[rb, c] + wc * values[rc, c]


def _check_size(value: int, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _check_triangles(triangles: np.ndarray, n_points: int) -> np.ndarray:
    triangles = np.asarray(triangles)
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError(f"triangles must have shape (m, 3), got {triangles.shape}")
    if triangles.size and not np.issubdtype(triangles.dtype, np.integer):
        raise ValueError(f"triangles must be integer indices, got dtype {triangles.dtype}")
    triangles = np.ascontiguousarray(triangles, dtype=np.int64)
    if triangles.size and (triangles.min() < 0 or triangles.max() >= n_points):
        raise ValueError(
            f"triangles index vertices outside [0, {n_points}): "
            f"range [{triangles.min()}, {triangles.max()}]"
        )
    return triangles


def rasterise(
    screen: np.ndarray,
    triangles: np.ndarray,
    width: int,
    height: int,
    *,
    perspective: bool = False,
    cull_backfaces: bool = False,
) -> RasterBuffers:
    """Rasterise triangles into triangle-id, barycentric and depth buffers.

    A z-buffer over the triangles in index order; conventions and the fill rule are in
    the module docstring.

    Parameters
    ----------
    screen : (n, 3) float
        Vertex positions in screen space: ``(x, y, depth)``, x and y in pixels (centres
        at integers, x right, y down), depth increasing away from the camera. With
        ``perspective=True`` depth is the camera-space distance ``z > 0`` along the
        viewing axis.
    triangles : (m, 3) int
        Vertex indices into ``screen``.
    width, height : int
        Size of the buffers in pixels.
    perspective : bool, optional
        False (default): barycentrics and depth are affine in screen space (an
        orthographic or already-linearised projection). True: the screen points are a
        pinhole projection; the returned barycentrics are those of the 3D triangle
        (``w_k ∝ b_k / z_k``) and depth is interpolated with ``1/z`` linear in screen
        space. Triangles with a corner at ``z <= 0`` are skipped (no near-plane
        clipping).
    cull_backfaces : bool, optional
        Drop triangles facing away from the camera: those with positive signed area in
        ``(x, y-down)`` pixel space (see the module docstring for why that is "away"
        for the conventions' counter-clockwise-outwards winding).

    Returns
    -------
    RasterBuffers
        ``triangle`` (h, w) int32, ``barycentric`` (h, w, 3) float64 and ``depth``
        (h, w) float64. Nearest surface wins; exactly equal depths go to the lower
        triangle index. Degenerate triangles (zero screen area) and triangles with a
        non-finite corner are skipped; triangles reaching outside the image are
        clipped to it.

    Raises
    ------
    ValueError
        If shapes are wrong, indices are out of range or the size is not positive.

    Examples
    --------
    >>> screen = np.array([[0.0, 0.0, 1.0], [4.0, 0.0, 1.0], [0.0, 4.0, 1.0]])
    >>> buffers = rasterise(screen, np.array([[0, 1, 2]]), 5, 5)
    >>> buffers.mask.astype(int)
    array([[1, 1, 1, 1, 0],
           [1, 1, 1, 0, 0],
           [1, 1, 0, 0, 0],
           [1, 0, 0, 0, 0],
           [0, 0, 0, 0, 0]])
    >>> buffers.barycentric[1, 2]  # pixel (x=2, y=1)
    array([0.25, 0.5 , 0.25])
    """
    width = _check_size(width, "width")
    height = _check_size(height, "height")
    screen = np.ascontiguousarray(screen, dtype=np.float64)
    if screen.ndim != 2 or screen.shape[1] != 3:
        raise ValueError(f"screen must have shape (n, 3), got {screen.shape}")
    triangles = _check_triangles(triangles, len(screen))

    tri_buf = np.full((height, width), -1, dtype=np.int32)
    bary_buf = np.zeros((height, width, 3), dtype=np.float64)
    depth_buf = np.full((height, width), np.inf, dtype=np.float64)
    if len(triangles):
        _rasterise_kernel(
            screen,
            triangles,
            bool(perspective),
            bool(cull_backfaces),
            tri_buf,
            bary_buf,
            depth_buf,
        )
    return RasterBuffers(triangle=tri_buf, barycentric=bary_buf, depth=depth_buf)


def interpolate(
    buffers: RasterBuffers, attributes: np.ndarray, triangles: np.ndarray
) -> np.ndarray:
    """Interpolate per-vertex or per-corner attributes over the rasterised pixels.

    Parameters
    ----------
    buffers : RasterBuffers
        From :func:`rasterise` with the same ``triangles``.
    attributes : (n, c) or (m, 3, c) float
        Per-vertex values (indexed through ``triangles``), or per-triangle-corner values
        (for attributes with seams, such as texture coordinates).
    triangles : (m, 3) int
        The triangles passed to :func:`rasterise`.

    Returns
    -------
    (h, w, c) float64
        ``sum_k barycentric[..., k] * attribute(corner k)`` of the visible triangle; NaN
        where no triangle is visible.

    Raises
    ------
    ValueError
        If the attributes do not match the triangles.

    Examples
    --------
    >>> screen = np.array([[0.0, 0.0, 1.0], [4.0, 0.0, 1.0], [0.0, 4.0, 1.0]])
    >>> tris = np.array([[0, 1, 2]])
    >>> values = interpolate(rasterise(screen, tris, 5, 5), screen[:, :2], tris)
    >>> values[1, 2]
    array([2., 1.])
    >>> bool(np.isnan(values[4, 4]).all())
    True
    """
    attributes = np.asarray(attributes, dtype=np.float64)
    triangles = np.asarray(triangles)
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError(f"triangles must have shape (m, 3), got {triangles.shape}")
    m = len(triangles)
    tri = buffers.triangle
    top = int(tri.max()) if tri.size else -1
    if top >= m:
        raise ValueError(f"buffers reference triangle {top} but only {m} triangles were given")
    if attributes.ndim == 2:
        n_used = int(triangles.max()) + 1 if triangles.size else 0
        if len(attributes) < n_used:
            raise ValueError(
                f"per-vertex attributes have {len(attributes)} rows but triangles index "
                f"vertex {n_used - 1}"
            )
        rows = np.ascontiguousarray(triangles, dtype=np.int64)
        values = np.ascontiguousarray(attributes)
    elif attributes.ndim == 3:
        if attributes.shape[:2] != (m, 3):
            raise ValueError(
                f"per-corner attributes must have shape ({m}, 3, c), got {attributes.shape}"
            )
        rows = np.arange(3 * m, dtype=np.int64).reshape(m, 3)
        values = np.ascontiguousarray(attributes.reshape(3 * m, attributes.shape[2]))
    else:
        raise ValueError(f"attributes must have shape (n, c) or (m, 3, c), got {attributes.shape}")
    out = np.empty((*tri.shape, values.shape[1]), dtype=np.float64)
    _interpolate_kernel(
        np.ascontiguousarray(tri),
        np.ascontiguousarray(buffers.barycentric, dtype=np.float64),
        rows,
        values,
        out,
    )
    return out

"""The reference topology: a regular grid over the mean face in the flattened space.

Thesis 5.3: every face is warped so that its landmarks sit on the mean landmarks in the
flattened ``(u, v)`` space (:class:`morphable.transforms.cylindrical.CylindricalUnwrap`,
millimetres); a regular grid over that space, inside the face mask, is then the common
topology of every registered face. Vertex ``k`` of the grid is the same point of the
face on every subject.

Layout
    Grid vertex ``(i, j)`` (column i, row j) sits at ``u = u0 + i * step``,
    ``v = v0 - j * step``: row 0 at the top, like an image, so the grid *is* a pixel
    buffer whose pixel centres are the vertices. The reference texture spans the grid's
    bounding box ``[u0, u0 + (cols - 1) step] x [v0 - (rows - 1) step, v0]``; texture
    coordinates are the normalised ``(u, v)`` in that box (origin bottom-left).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse

from morphable.geometry.topology import graph_laplacian

__all__ = ["ReferenceGrid", "build_reference", "face_mask_polygon", "points_in_polygon"]

#: iBUG indices of the face outline used as mask: the jaw line (0-16), then the brows
#: from the subject's left outer end back to the right outer end (26-17).
IBUG_MASK_OUTLINE = np.concatenate([np.arange(0, 17), np.arange(26, 16, -1)])


def face_mask_polygon(landmarks_uv: np.ndarray, *, margin: float = 0.0) -> np.ndarray:
    """The face mask: polygon of the perimeter landmarks (jaw line and brows).

    Parameters
    ----------
    landmarks_uv : (l, 2) float64
        Mean landmarks in the flattened space, mm; the first 68 follow iBUG.
    margin : float
        Push every polygon vertex this many mm away from the polygon's centroid
        (positive grows the mask; the warp then extrapolates beyond the landmarks).

    Returns
    -------
    (27, 2) float64
        Polygon vertices in order (not repeated at the end).
    """
    landmarks_uv = np.asarray(landmarks_uv, dtype=np.float64)
    if len(landmarks_uv) < 68:
        raise ValueError(f"the face mask needs the 68 iBUG landmarks, got {len(landmarks_uv)}")
    polygon = landmarks_uv[IBUG_MASK_OUTLINE]
    if margin:
        centre = polygon.mean(axis=0)
        offset = polygon - centre
        polygon = polygon + margin * offset / np.linalg.norm(offset, axis=1, keepdims=True)
    return polygon


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test, vectorised over points.

    Parameters
    ----------
    points : (p, 2) float
    polygon : (q, 2) float
        Vertices in order; the last connects back to the first.

    Returns
    -------
    (p,) bool

    Examples
    --------
    >>> square = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    >>> points_in_polygon(np.array([[1, 1], [3, 1]], float), square).tolist()
    [True, False]
    """
    x, y = points[:, 0][:, None], points[:, 1][:, None]
    x0, y0 = polygon[:, 0][None], polygon[:, 1][None]
    x1, y1 = np.roll(polygon[:, 0], -1)[None], np.roll(polygon[:, 1], -1)[None]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (crosses & (x < x_at)).sum(axis=1) % 2 == 1


@dataclass(frozen=True, eq=False)
class ReferenceGrid:
    """The reference topology (a triangulated grid) in the flattened space.

    Attributes
    ----------
    uv_mm : (N, 2) float64
        Flattened ``(u, v)`` position of every reference vertex, mm.
    grid_index : (N, 2) int64
        ``(column, row)`` of every vertex in the full grid.
    triangles : (M, 3) int64
        Two triangles per grid cell whose four corners are inside the mask,
        counter-clockwise in ``(u, v)`` (outward normals once mapped back to 3D).
    origin : (2,) float64
        ``(u0, v0)``: the position of grid column 0, row 0 (top-left), mm.
    step : float
        Grid spacing, mm.
    shape : (rows, cols)
        Size of the full grid.
    polygon : (q, 2) float64
        The face mask, mm.
    """

    uv_mm: np.ndarray
    grid_index: np.ndarray
    triangles: np.ndarray
    origin: np.ndarray
    step: float
    shape: tuple[int, int]
    polygon: np.ndarray

    @property
    def n_points(self) -> int:
        return len(self.uv_mm)

    @property
    def extent(self) -> np.ndarray:
        """(2, 2) float64: ``[[u_min, v_min], [u_max, v_max]]`` of the grid, mm."""
        rows, cols = self.shape
        u0, v0 = self.origin
        return np.array([[u0, v0 - (rows - 1) * self.step], [u0 + (cols - 1) * self.step, v0]])

    @cached_property
    def texture_uv(self) -> np.ndarray:
        """(N, 2) float64 texture coordinates: normalised ``(u, v)`` over the grid box."""
        (u_min, v_min), (u_max, v_max) = self.extent
        return (self.uv_mm - [u_min, v_min]) / [u_max - u_min, v_max - v_min]

    def texture_size(self, width: int) -> tuple[int, int]:
        """``(width, height)`` in pixels of a reference texture ``width`` pixels wide."""
        (u_min, v_min), (u_max, v_max) = self.extent
        return int(width), max(1, round(width * (v_max - v_min) / (u_max - u_min)))

    def to_texture_pixels(self, uv_mm: np.ndarray, width: int) -> np.ndarray:
        """Flattened ``(u, v)`` mm to reference-texture pixel ``(x, y)`` coordinates."""
        w, h = self.texture_size(width)
        (u_min, v_min), (u_max, v_max) = self.extent
        x = (uv_mm[:, 0] - u_min) / (u_max - u_min) * w - 0.5
        y = (v_max - uv_mm[:, 1]) / (v_max - v_min) * h - 0.5
        return np.stack([x, y], axis=1)

    def to_grid_pixels(self, uv_mm: np.ndarray) -> np.ndarray:
        """Flattened ``(u, v)`` mm to grid pixel ``(column, row)`` coordinates."""
        u0, v0 = self.origin
        return np.stack([(uv_mm[:, 0] - u0) / self.step, (v0 - uv_mm[:, 1]) / self.step], 1)

    def texture_mask(self, width: int) -> np.ndarray:
        """(H, W) bool: reference-texture pixels whose centre is inside the face mask."""
        cache = self.__dict__.setdefault("_texture_masks", {})
        if width not in cache:
            w, h = self.texture_size(width)
            (u_min, v_min), (u_max, v_max) = self.extent
            x, y = np.meshgrid(np.arange(w), np.arange(h))
            centres = np.column_stack(
                [
                    u_min + (x.ravel() + 0.5) / w * (u_max - u_min),
                    v_max - (y.ravel() + 0.5) / h * (v_max - v_min),
                ]
            )
            mask = points_in_polygon(centres, self.polygon).reshape(h, w)
            mask.flags.writeable = False
            cache[width] = mask
        return cache[width]

    @cached_property
    def laplacian(self) -> scipy.sparse.csr_matrix:
        """(N, N) graph Laplacian (degree minus adjacency) of the triangle edges."""
        return graph_laplacian(self.triangles, self.n_points)

    def to_dict(self) -> dict:
        """JSON-able description (the vertex positions follow from it)."""
        return {
            "origin_uv_mm": self.origin.tolist(),
            "step_mm": self.step,
            "shape_rows_cols": list(self.shape),
            "polygon_uv_mm": self.polygon.tolist(),
            "n_points": self.n_points,
            "n_triangles": len(self.triangles),
        }

    @classmethod
    def from_dict(cls, data: dict) -> ReferenceGrid:
        """The grid :meth:`to_dict` described (``reference.json``'s ``grid``), rebuilt.

        Raises
        ------
        ValueError
            A key is missing, or the rebuilt grid's size differs from the one recorded.
        """
        try:
            polygon = np.asarray(data["polygon_uv_mm"], dtype=np.float64)
            step = float(data["step_mm"])
            expected = (int(data["n_points"]), int(data["n_triangles"]))
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"bad reference grid description ({error})") from None
        grid = _grid_in_polygon(polygon, step)
        if (grid.n_points, len(grid.triangles)) != expected:
            raise ValueError(
                f"reference grid rebuilt with {grid.n_points} vertices and"
                f" {len(grid.triangles)} triangles, the description says {expected}"
            )
        return grid


def build_reference(
    mean_landmarks_uv: np.ndarray, *, step: float = 1.0, margin: float = 0.0
) -> ReferenceGrid:
    """Grid the face mask of the mean landmarks (thesis 5.3).

    Parameters
    ----------
    mean_landmarks_uv : (l, 2) float64
        Mean landmarks in the flattened space, mm (first 68 iBUG).
    step : float
        Grid spacing in mm: 1 mm gives ~25k vertices on an adult face; larger steps give
        low-poly models (the texture keeps its own resolution).
    margin : float
        Grow the mask by this many mm (see :func:`face_mask_polygon`).

    Returns
    -------
    ReferenceGrid
    """
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"grid step must be positive, got {step}")
    return _grid_in_polygon(face_mask_polygon(mean_landmarks_uv, margin=margin), step)


def _grid_in_polygon(polygon: np.ndarray, step: float) -> ReferenceGrid:
    """The grid cells of spacing ``step`` (mm) inside the face mask ``polygon``."""
    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    cols = int(np.floor((hi[0] - lo[0]) / step)) + 1
    rows = int(np.floor((hi[1] - lo[1]) / step)) + 1
    origin = np.array([lo[0], hi[1]])
    i, j = np.meshgrid(np.arange(cols), np.arange(rows))
    uv = np.stack([origin[0] + i.ravel() * step, origin[1] - j.ravel() * step], axis=1)
    inside = points_in_polygon(uv, polygon).reshape(rows, cols)
    cell = inside[:-1, :-1] & inside[1:, :-1] & inside[1:, 1:] & inside[:-1, 1:]
    jj, ii = np.nonzero(cell)
    full = np.arange(rows * cols).reshape(rows, cols)
    a, b = full[jj, ii], full[jj + 1, ii]  # a top-left, b below it
    c, d = full[jj + 1, ii + 1], full[jj, ii + 1]
    triangles = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    used = np.unique(triangles)
    remap = np.full(rows * cols, -1)
    remap[used] = np.arange(len(used))
    grid_index = np.stack([used % cols, used // cols], axis=1)
    if len(used) < 3:
        raise ValueError(f"grid step {step} mm leaves no cell inside the face mask")
    return ReferenceGrid(
        uv_mm=uv[used],
        grid_index=grid_index,
        triangles=remap[triangles],
        origin=origin,
        step=float(step),
        shape=(rows, cols),
        polygon=polygon,
    )

"""TexturedMesh: the immutable triangle mesh every stage reads and returns."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from morphable.geometry import ops
from morphable.geometry.landmarks import Landmarks
from morphable.geometry.validation import as_frozen, check_indices

__all__ = ["TexturedMesh"]


@dataclass(frozen=True, eq=False)
class TexturedMesh:
    """A triangle mesh with optional texture, colours, normals and landmarks.

    Arrays are stored read-only; methods that change geometry return a new mesh that
    shares the unchanged arrays (triangles, UVs, texture) with this one. Vertex order is
    never changed by any reader, writer or method: a vertex index is a correspondence.
    Conventions (axes, pixel and UV origins): :mod:`morphable.geometry.conventions`.

    Parameters
    ----------
    points : (n, 3) float64
        Vertex positions, millimetres.
    triangles : (m, 3) int64
        Vertex indices, counter-clockwise seen from outside.
    uv : (k, 2) float64, optional
        Texture coordinates, origin bottom-left, in [0, 1] (values outside are allowed
        and wrap as the texture's sampler decides).
    triangles_uv : (m, 3) int64, optional
        Index into ``uv`` of each triangle corner, so a vertex on a UV seam can have a
        different texture coordinate in each triangle. When ``uv`` is given without
        ``triangles_uv`` it must be per vertex (``k == n``) and ``triangles`` is used.
    texture : (h, w, 3) uint8, optional
        RGB texture image, row 0 at the top.
    colours : (n, 3) uint8, optional
        Per-vertex RGB colour.
    normals : (n, 3) float64, optional
        Per-vertex unit normals as read from a file; :attr:`vertex_normals` computes them
        from the geometry when absent.
    landmarks : Landmarks, optional
        3D landmarks (``space="mesh"``) in this mesh's frame; they move with the mesh.
    texture_path : Path, optional
        Where the texture was read from (informative; writers choose their own name).

    Examples
    --------
    >>> square = TexturedMesh(
    ...     points=[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],
    ...     triangles=[[0, 1, 2], [0, 2, 3]])
    >>> square.n_points, square.n_triangles
    (4, 2)
    >>> float(square.surface_area)
    1.0
    """

    points: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray | None = None
    triangles_uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    colours: np.ndarray | None = None
    normals: np.ndarray | None = None
    landmarks: Landmarks | None = None
    texture_path: Path | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        points = as_frozen(self.points, "points", dtype=np.float64, shape=(None, 3), finite=True)
        set_(self, "points", points)
        n = len(points)
        shares_triangles = self.triangles_uv is self.triangles  # per-vertex uv: keep sharing
        triangles = as_frozen(self.triangles, "triangles", dtype=np.int64, shape=(None, 3))
        check_indices(triangles, n, "triangle vertex", "vertices")
        set_(self, "triangles", triangles)
        if self.uv is None:
            if self.triangles_uv is not None:
                raise ValueError("triangles_uv given without uv")
        else:
            uv = as_frozen(self.uv, "uv", dtype=np.float64, shape=(None, 2), finite=True)
            set_(self, "uv", uv)
            if self.triangles_uv is None or shares_triangles:
                if len(uv) != n:
                    raise ValueError(
                        f"per-vertex uv needs one row per vertex ({n}), got {len(uv)};"
                        " pass triangles_uv for per-corner texture coordinates"
                    )
                set_(self, "triangles_uv", triangles)
            else:
                tuv = as_frozen(
                    self.triangles_uv, "triangles_uv", dtype=np.int64, shape=(len(triangles), 3)
                )
                check_indices(tuv, len(uv), "triangle texture-coordinate", "texture coordinates")
                set_(self, "triangles_uv", tuv)
        if self.texture is not None:
            texture = np.asarray(self.texture)
            if texture.dtype != np.uint8:
                raise ValueError(f"texture must be uint8 RGB, got {texture.dtype}")
            set_(
                self,
                "texture",
                as_frozen(texture, "texture", dtype=np.uint8, shape=(None, None, 3)),
            )
        if self.colours is not None:
            colours = np.asarray(self.colours)
            if colours.dtype != np.uint8:
                raise ValueError(f"colours must be uint8 RGB, got {colours.dtype}")
            set_(self, "colours", as_frozen(colours, "colours", dtype=np.uint8, shape=(n, 3)))
        if self.normals is not None:
            normals = as_frozen(
                self.normals, "normals", dtype=np.float64, shape=(n, 3), finite=True
            )
            set_(self, "normals", normals)
        if self.landmarks is not None and self.landmarks.space != "mesh":
            raise ValueError("mesh landmarks must have space='mesh'")
        if self.texture_path is not None:
            set_(self, "texture_path", Path(self.texture_path))

    # -- sizes -------------------------------------------------------------------------
    @property
    def n_points(self) -> int:
        """Number of vertices ``n``."""
        return len(self.points)

    @property
    def n_triangles(self) -> int:
        """Number of triangles ``m``."""
        return len(self.triangles)

    @property
    def has_texture(self) -> bool:
        """True when the mesh has both texture coordinates and a texture image."""
        return self.uv is not None and self.texture is not None

    # -- derived geometry (cached: the object is immutable) ------------------------------
    @cached_property
    def triangle_normals(self) -> np.ndarray:
        """(m, 3) float64 unit normals of the triangles (zero for degenerate ones)."""
        return ops.triangle_normals(self.points, self.triangles)

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """(n, 3) float64 unit vertex normals: the file's, or area-weighted from faces."""
        if self.normals is not None:
            return self.normals
        return ops.vertex_normals(self.points, self.triangles)

    @cached_property
    def surface_area(self) -> float:
        """Total area, mm²."""
        return float(ops.triangle_areas(self.points, self.triangles).sum())

    @property
    def corner_uv(self) -> np.ndarray | None:
        """(m, 3, 2) float64 texture coordinates of each triangle corner, or None."""
        if self.uv is None:
            return None
        return self.uv[self.triangles_uv]

    @cached_property
    def has_per_vertex_uv(self) -> bool:
        """True when each vertex has one texture coordinate (no UV seams)."""
        if self.uv is None:
            return False
        if self.triangles_uv is self.triangles:
            return True
        return (
            ops.per_vertex_values(self.triangles, self.triangles_uv, self.uv, self.n_points)
            is not None
        )

    def per_vertex_uv(self) -> np.ndarray | None:
        """(n, 2) texture coordinate of each vertex when there are no seams, else None.

        Vertices used by no triangle get NaN.
        """
        if self.uv is None:
            return None
        if self.triangles_uv is self.triangles:
            return self.uv
        return ops.per_vertex_values(self.triangles, self.triangles_uv, self.uv, self.n_points)

    def bounds(self) -> np.ndarray:
        """(2, 3) float64: minimum and maximum corner of the bounding box, mm."""
        return np.stack([self.points.min(axis=0), self.points.max(axis=0)])

    # -- new meshes --------------------------------------------------------------------
    def with_points(
        self, points: np.ndarray, *, landmarks: Landmarks | None = None
    ) -> TexturedMesh:
        """The same topology, texture and colours on new vertex positions.

        File normals are dropped (they no longer match); landmarks are replaced by
        ``landmarks`` when given, else dropped unless anchored on vertices, in which
        case they follow their vertices.
        """
        points = np.asarray(points, dtype=np.float64)
        if points.shape != self.points.shape:
            raise ValueError(f"points must have shape {self.points.shape}, got {points.shape}")
        if (
            landmarks is None
            and self.landmarks is not None
            and self.landmarks.vertex_indices is not None
        ):
            landmarks = self.landmarks.with_points(points[self.landmarks.vertex_indices])
        return replace(self, points=points, normals=None, landmarks=landmarks)

    def transformed(self, transform) -> TexturedMesh:
        """Apply an object with ``apply(points) -> points`` to the vertices and landmarks."""
        landmarks = None if self.landmarks is None else self.landmarks.transformed(transform)
        return self.with_points(transform.apply(self.points), landmarks=landmarks)

    def with_landmarks(self, landmarks: Landmarks | None) -> TexturedMesh:
        """This mesh carrying ``landmarks`` (space ``"mesh"``)."""
        return replace(self, landmarks=landmarks)

    def with_texture(self, texture: np.ndarray | None, uv=None, triangles_uv=None) -> TexturedMesh:
        """This mesh with a new texture image (and optionally new texture coordinates)."""
        if uv is None:
            uv, triangles_uv = self.uv, self.triangles_uv
        return replace(self, texture=texture, uv=uv, triangles_uv=triangles_uv)

    def with_colours(self, colours: np.ndarray | None) -> TexturedMesh:
        """This mesh with per-vertex colours ``(n, 3)`` uint8."""
        return replace(self, colours=colours)

    def __repr__(self) -> str:
        extras = [
            name
            for name, present in (
                ("uv", self.uv is not None),
                ("texture", self.texture is not None),
                ("colours", self.colours is not None),
                ("normals", self.normals is not None),
                ("landmarks", self.landmarks is not None),
            )
            if present
        ]
        tex = "" if self.texture is None else f" {self.texture.shape[1]}x{self.texture.shape[0]}"
        return (
            f"TexturedMesh({self.n_points} points, {self.n_triangles} triangles"
            f"{', ' + ', '.join(extras) if extras else ''}{tex})"
        )

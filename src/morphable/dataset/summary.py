"""Per-scan summary figures: sizes, extent, texture, open boundary, read errors."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from morphable.dataset.discovery import Dataset, Scan
from morphable.errors import MorphableError
from morphable.geometry import TexturedMesh
from morphable.geometry.topology import boundary_edge_count

__all__ = ["ScanSummary", "summarise", "summarise_scan"]


@dataclass(frozen=True)
class ScanSummary:
    """What one scan holds, or why it could not be read (``error`` set, figures None)."""

    scan: Scan
    n_points: int | None = None
    n_triangles: int | None = None
    texture_size: tuple[int, int] | None = None  # (width, height) pixels
    extent_mm: tuple[float, float, float] | None = None  # bounding-box size along x, y, z
    surface_area_mm2: float | None = None
    boundary_edges: int | None = None  # edges used by one triangle: rim and holes
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def summarise_scan(scan: Scan, mesh: TexturedMesh | None = None) -> ScanSummary:
    """Summarise one scan, reading it unless ``mesh`` is given; read errors are recorded."""
    if mesh is None:
        try:
            mesh = scan.load()
        except MorphableError as error:
            return ScanSummary(scan, error=str(error))
    lo, hi = mesh.bounds()
    texture = None if mesh.texture is None else (mesh.texture.shape[1], mesh.texture.shape[0])
    return ScanSummary(
        scan,
        n_points=mesh.n_points,
        n_triangles=mesh.n_triangles,
        texture_size=texture,
        extent_mm=tuple(float(v) for v in hi - lo),
        surface_area_mm2=mesh.surface_area,
        boundary_edges=boundary_edge_count(mesh.triangles),
    )


def summarise(
    dataset: Dataset, *, progress: Callable[[int, int], None] | None = None
) -> list[ScanSummary]:
    """Summarise every scan; a bad scan becomes a summary with ``error`` set, never a crash.

    ``progress(done, total)`` is called after each scan.
    """
    summaries = []
    for done, scan in enumerate(dataset, start=1):
        summaries.append(summarise_scan(scan))
        if progress is not None:
            progress(done, len(dataset))
    return summaries

"""The typed items the correspondence stage's tasks pass between them (picklable values).

A scan is parsed once per stage: the landmark task keeps its arrays on disk
(:func:`keep_mesh`), and every later task of the stage reads them back
(:meth:`ScanRef.mesh`) instead of parsing the scan file again.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from morphable.correspond.dense import Registration
from morphable.dataset import Scan
from morphable.geometry import TexturedMesh
from morphable.io.atomic import atomic_write
from morphable.transforms.similarity import Similarity

if TYPE_CHECKING:
    from morphable.landmarks.texture_camera import TextureCamera

__all__ = [
    "LandmarkResult",
    "RecolourItem",
    "RefineItem",
    "RegisterItem",
    "ScanRef",
    "SubjectItem",
    "keep_mesh",
    "mesh_content",
    "scaled_mesh",
]

#: The arrays of a parsed scan kept for the later tasks of the stage
_MESH_ARRAYS = ("points", "triangles", "uv", "triangles_uv", "texture", "colours", "normals")


@dataclass(frozen=True)
class ScanRef:
    """What a task needs of a scan (``Scan.extra`` is a mapping proxy, not picklable),
    and where its parsed arrays wait.

    Attributes
    ----------
    id, path, subject, emotion, texture_path
        As :class:`~morphable.dataset.Scan`.
    kept : str or None
        Folder of the stage's parsed scans (:func:`keep_mesh`); None: parse the file.
    content : str or None
        Digest of the parsed scan's arrays (:func:`mesh_content`), for cache keys; set
        by the landmark task when the stage caches.
    scale : float
        Millimetres per unit of the scan's file (the landmark stage's ``.frame.json``;
        set by the landmark task): :meth:`mesh` gives the scan in mm.
    """

    id: str
    path: Path
    subject: str
    emotion: str
    texture_path: Path | None = None
    kept: str | None = None
    content: str | None = None
    scale: float = 1.0

    @classmethod
    def of(cls, scan: Scan, kept: str | None = None) -> ScanRef:
        return cls(scan.id, scan.path, scan.subject, scan.emotion, scan.texture_path, kept)

    def scan(self) -> Scan:
        return Scan(self.id, self.path, self.subject, self.emotion, self.texture_path)

    def kept_file(self) -> Path | None:
        if self.kept is None:
            return None
        return Path(self.kept) / f"{hashlib.sha1(self.id.encode()).hexdigest()}.mesh.npz"

    def mesh(self) -> TexturedMesh:
        """The scan in mm as the landmark task parsed it (:func:`keep_mesh`), else parsed
        now and scaled by :attr:`scale`."""
        path = self.kept_file()
        if path is not None:
            try:
                with np.load(path, allow_pickle=False) as data:
                    arrays = {name: data[name] for name in data.files}
            except (OSError, ValueError, EOFError):  # absent or torn: parse the scan again
                pass
            else:
                texture_path = arrays.pop("texture_path", None)
                return TexturedMesh(
                    **arrays,
                    texture_path=None if texture_path is None else Path(str(texture_path)),
                )
        return scaled_mesh(self.scan().load(), self.scale)


def scaled_mesh(mesh: TexturedMesh, scale: float) -> TexturedMesh:
    """``mesh`` with its points times ``scale`` (mm per file unit); itself when 1."""
    return mesh if scale == 1.0 else mesh.with_points(mesh.points * scale)


def keep_mesh(ref: ScanRef, mesh: TexturedMesh) -> None:
    """Store the parsed scan for the stage's later tasks (parsing an OBJ costs far more).

    A mesh with landmarks of its own is not kept (:meth:`ScanRef.mesh` parses it again).
    """
    path = ref.kept_file()
    if path is None or mesh.landmarks is not None:
        return
    arrays = {name: getattr(mesh, name) for name in _MESH_ARRAYS if getattr(mesh, name) is not None}
    if mesh.texture_path is not None:
        arrays["texture_path"] = np.array(str(mesh.texture_path))
    with atomic_write(path, "wb") as handle:
        np.savez(handle, **arrays)


def mesh_content(mesh: TexturedMesh) -> tuple:
    """The arrays of ``mesh`` a registration depends on, for a cache key."""
    return tuple(
        np.asarray(a) if a is not None else None
        for a in (
            mesh.points,
            mesh.triangles,
            mesh.uv,
            mesh.triangles_uv,
            mesh.texture,
            mesh.colours,
        )
    )


@dataclass(frozen=True, eq=False)
class LandmarkResult:
    """What the landmark task found of one scan.

    Attributes
    ----------
    points : (l, 3) float64
        mm, scan frame.
    valid : (l,) bool
    summary : dict
        :meth:`~morphable.correspond.inputs.ScanLandmarks.summary`.
    content : str or None
        Digest of the parsed scan's arrays (:func:`mesh_content`) when the stage caches.
    status : tuple of str
        :attr:`~morphable.correspond.inputs.ScanLandmarks.status`.
    scale : float
        Millimetres per unit of the scan's file
        (:func:`~morphable.correspond.inputs.scan_unit_scale`).
    pixels : (l, 2) float64 or None
        :attr:`~morphable.correspond.inputs.ScanLandmarks.pixels`.
    camera : TextureCamera or None
        The scan's texture camera
        (:func:`~morphable.landmarks.texture_camera.fit_texture_camera`), when some
        texture landmark is off the surface and the texture is one camera's view.
    """

    points: np.ndarray
    valid: np.ndarray
    summary: dict
    content: str | None = None
    status: tuple[str, ...] = ()
    scale: float = 1.0
    pixels: np.ndarray | None = None
    camera: TextureCamera | None = None


@dataclass(frozen=True, eq=False)
class RegisterItem:
    """One scan to register: its landmarks (mm, scan frame), which are present, and its
    similarity to the aligned frame; which landmarks slide, and the warp's smoothing
    (:func:`~morphable.correspond.dense.register_scan`)."""

    scan: ScanRef
    points: np.ndarray
    valid: np.ndarray
    to_aligned: Similarity
    sliding: np.ndarray | None = None
    smoothing: float | np.ndarray = 0.0


@dataclass(frozen=True, eq=False)
class RefineItem:
    """One registration to refine onto its scan, with the scan's landmarks."""

    scan: ScanRef
    registration: Registration
    points: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True, eq=False)
class SubjectItem:
    """One subject's scans and registrations (in the same order), and the hub: the index
    of the scan the others are matched to."""

    scans: tuple[ScanRef, ...]
    registrations: tuple[Registration, ...]
    hub: int


@dataclass(frozen=True, eq=False)
class RecolourItem:
    """A registration to move to ``points`` (N, 3, mm, scan frame), its colours resampled
    from its scan there."""

    scan: ScanRef
    registration: Registration
    points: np.ndarray

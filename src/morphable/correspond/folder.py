"""The correspondence output folder: its one reader and writer.

``morphable correspond`` writes, under ``OUT``:

``reference.ply``
    The reference topology with the mean registered shape (aligned frame, mm) and the
    reference texture coordinates (normalised flattened ``(u, v)``).
``reference.json``
    Grid, cylinder, mean landmarks (aligned mm and flattened mm), the reference vertex
    nearest to each mean landmark, warp, and the scans used (:class:`ReferenceRecord`).
``registered/<scan id>.ply`` (+ ``.png`` texture beside it)
    The registered mesh in the scan's own coordinates (overlays the raw scan), with
    per-vertex colours and the texture in the reference UV layout.
``registered/<scan id>.json``
    The scan's similarity transform to the aligned frame, coverage, Procrustes distance,
    its unobserved vertices (:class:`RegisteredRecord`).
``correspond.json``
    Per-scan summary and the scans that failed, with the reason (:class:`CorrespondSummary`).

Every consumer (model building, evaluation, the server, the report) reads these files
through the functions here; the paths come from :class:`CorrespondFolder`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from morphable.errors import MorphableError
from morphable.geometry import TexturedMesh
from morphable.io import read_mesh, write_mesh
from morphable.io.atomic import atomic_write
from morphable.transforms.similarity import Similarity

__all__ = [
    "REFERENCE_FORMAT",
    "CorrespondFolder",
    "CorrespondSummary",
    "ReferenceRecord",
    "RegisteredRecord",
    "find_correspond_folder",
    "is_correspond_folder",
    "read_reference",
    "read_reference_mesh",
    "read_registered",
    "read_registered_mesh",
    "read_summary",
    "registered_holds",
    "write_reference",
    "write_registered",
    "write_summary",
]

#: ``reference.json``'s ``format``
REFERENCE_FORMAT = "morphable-reference/1"


@dataclass(frozen=True)
class CorrespondFolder:
    """The paths of a correspondence output folder.

    Examples
    --------
    >>> CorrespondFolder(Path("out")).registered_mesh("S1/Neutral/000").as_posix()
    'out/registered/S1/Neutral/000.ply'
    """

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def reference_json(self) -> Path:
        return self.root / "reference.json"

    @property
    def reference_mesh(self) -> Path:
        return self.root / "reference.ply"

    @property
    def summary(self) -> Path:
        """``correspond.json``"""
        return self.root / "correspond.json"

    @property
    def registered_dir(self) -> Path:
        return self.root / "registered"

    def registered_mesh(self, scan_id: str) -> Path:
        """``registered/<scan id>.ply``"""
        return self.registered_dir / f"{scan_id}.ply"

    def registered_record(self, scan_id: str) -> Path:
        """``registered/<scan id>.json``"""
        return self.registered_mesh(scan_id).with_suffix(".json")

    def registered_texture(self, scan_id: str) -> Path:
        """``registered/<scan id>.png`` (present when the registration has a texture)"""
        return self.registered_mesh(scan_id).with_suffix(".png")


@dataclass(frozen=True, eq=False)
class ReferenceRecord:
    """``reference.json``: the reference and how the registrations were made.

    Attributes
    ----------
    warp, refine : str
    subject_flow, landmark_prior : bool
        Whether those refinement steps ran.
    grid : mapping
        :meth:`~morphable.correspond.reference.ReferenceGrid.to_dict`.
    texture_width : int
        Registered textures' width, pixels.
    cylinder : mapping
        :meth:`~morphable.transforms.cylindrical.CylindricalUnwrap.to_dict`.
    mean_landmarks_aligned_mm : (l, 3) float64
        mm, aligned frame.
    mean_landmarks_uv_mm : (l, 2) float64
        mm, flattened frame.
    landmark_vertices : (l,) int64
        The reference vertex nearest to each mean landmark.
    gpa : mapping
        ``converged`` and ``n_iter`` of the landmarks' alignment.
    scans : tuple of str
        The registered scans, sorted.
    contour : str
        :attr:`~morphable.correspond.config.CorrespondConfig.contour`: whether the cheek
        contour of 2D landmarks slid (``"slide"``) or was taken as clicked (``"fixed"``,
        also for files written before the option existed).
    landmark_smoothing : float
        The warp's smoothing of 2D landmarks (0: interpolated).
    contour_smoothing : float
        That of their cheek contour points.
    format : str
    """

    warp: str
    refine: str
    subject_flow: bool
    landmark_prior: bool
    grid: Mapping
    texture_width: int
    cylinder: Mapping
    mean_landmarks_aligned_mm: np.ndarray
    mean_landmarks_uv_mm: np.ndarray
    landmark_vertices: np.ndarray
    gpa: Mapping
    scans: tuple[str, ...]
    contour: str = "fixed"
    landmark_smoothing: float = 0.0
    contour_smoothing: float = 0.0
    format: str = REFERENCE_FORMAT

    def as_dict(self) -> dict:
        """JSON-ready, in the file's key order."""
        return {
            "format": self.format,
            "warp": self.warp,
            "refine": self.refine,
            "subject_flow": self.subject_flow,
            "landmark_prior": self.landmark_prior,
            "contour": self.contour,
            "landmark_smoothing": self.landmark_smoothing,
            "contour_smoothing": self.contour_smoothing,
            "grid": dict(self.grid),
            "texture_width": self.texture_width,
            "cylinder": dict(self.cylinder),
            "mean_landmarks_aligned_mm": np.asarray(self.mean_landmarks_aligned_mm).tolist(),
            "mean_landmarks_uv_mm": np.asarray(self.mean_landmarks_uv_mm).tolist(),
            "landmark_vertices": np.asarray(self.landmark_vertices).tolist(),
            "gpa": dict(self.gpa),
            "scans": list(self.scans),
        }

    @classmethod
    def from_dict(cls, data: Mapping, path: Path) -> ReferenceRecord:
        """Parse ``data`` read from ``path``; ``landmark_vertices`` is required."""
        try:
            vertices = np.asarray(data["landmark_vertices"], dtype=np.int64)
            if vertices.ndim != 1:
                raise ValueError(f"landmark_vertices of shape {vertices.shape}")
            return cls(
                warp=str(data.get("warp", "")),
                refine=str(data.get("refine", "none")),
                subject_flow=bool(data.get("subject_flow", False)),
                landmark_prior=bool(data.get("landmark_prior", False)),
                grid=MappingProxyType(dict(data.get("grid", {}))),
                texture_width=int(data.get("texture_width", 0)),
                cylinder=MappingProxyType(dict(data.get("cylinder", {}))),
                mean_landmarks_aligned_mm=np.asarray(
                    data.get("mean_landmarks_aligned_mm", []), dtype=np.float64
                ),
                mean_landmarks_uv_mm=np.asarray(
                    data.get("mean_landmarks_uv_mm", []), dtype=np.float64
                ),
                landmark_vertices=vertices,
                gpa=MappingProxyType(dict(data.get("gpa", {}))),
                scans=tuple(str(s) for s in data.get("scans", [])),
                contour=str(data.get("contour", "fixed")),
                landmark_smoothing=float(data.get("landmark_smoothing", 0.0)),
                contour_smoothing=float(
                    data.get("contour_smoothing", data.get("landmark_smoothing", 0.0))
                ),
                format=str(data.get("format", REFERENCE_FORMAT)),
            )
        except (KeyError, TypeError, ValueError) as error:
            raise MorphableError(f"{path}: bad reference record ({error})") from None


@dataclass(frozen=True, eq=False)
class RegisteredRecord:
    """``registered/<scan id>.json``: one registered scan.

    Attributes
    ----------
    scan, subject, emotion : str
    source : str
        The scan file.
    to_aligned : Similarity
        Scan frame -> aligned frame (mm): the model's shape is
        ``to_aligned.apply(registered mesh points)``.
    procrustes_distance_mm : float
    vertex_coverage, texture_coverage : float
        Fractions of reference vertices / face-mask texels that had scan data.
    missing_landmarks : tuple of int
        Landmarks treated as missing.
    landmarks : mapping
        The landmark input (:meth:`~morphable.correspond.inputs.ScanLandmarks.summary`).
    unobserved_method : str
        How the unobserved vertices were filled.
    subject_flow, landmark_prior : bool
        Whether those refinement steps moved this registration.
    plausibility : mapping
        :meth:`~morphable.geometry.plausibility.Plausibility.as_dict`.
    filled_vertices : (u,) int64
        The unobserved vertices (they hold a fill or a prediction).
    content_sha256 : str
        Digest of the mesh arrays written (a re-run leaves unchanged files alone).
    """

    scan: str
    subject: str
    emotion: str
    source: str
    to_aligned: Similarity
    procrustes_distance_mm: float = float("nan")
    vertex_coverage: float = float("nan")
    texture_coverage: float = float("nan")
    missing_landmarks: tuple[int, ...] = ()
    landmarks: Mapping = field(default_factory=dict)
    unobserved_method: str = "none"
    subject_flow: bool = False
    landmark_prior: bool = False
    plausibility: Mapping = field(default_factory=dict)
    filled_vertices: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    content_sha256: str = ""

    def summary(self) -> dict:
        """JSON-ready, without the vertex list and digest: ``correspond.json``'s entry."""
        return {
            "scan": self.scan,
            "subject": self.subject,
            "emotion": self.emotion,
            "source": self.source,
            "to_aligned": self.to_aligned.to_dict(),
            "procrustes_distance_mm": self.procrustes_distance_mm,
            "vertex_coverage": self.vertex_coverage,
            "texture_coverage": self.texture_coverage,
            "missing_landmarks": list(self.missing_landmarks),
            "landmarks": _plain(self.landmarks),
            "unobserved": {
                "count": len(self.filled_vertices),
                "method": self.unobserved_method,
                "vertices": "filled_vertices",
            },
            "subject_flow": self.subject_flow,
            "landmark_prior": self.landmark_prior,
            "plausibility": _plain(self.plausibility),
        }

    def as_dict(self) -> dict:
        """JSON-ready, in the file's key order."""
        return {
            **self.summary(),
            "filled_vertices": np.asarray(self.filled_vertices).tolist(),
            "content_sha256": self.content_sha256,
        }

    @classmethod
    def from_dict(cls, data: Mapping, path: Path) -> RegisteredRecord:
        """Parse ``data`` read from ``path``; ``to_aligned`` is required, the rest default."""
        try:
            to_aligned = Similarity.from_dict(data["to_aligned"])
        except (KeyError, TypeError, ValueError) as error:
            raise MorphableError(f"{path}: bad to_aligned ({error})") from None
        try:
            filled = np.asarray(data.get("filled_vertices", []), dtype=np.int64)
        except (TypeError, ValueError) as error:
            raise MorphableError(f"{path}: bad filled_vertices ({error})") from None
        unobserved = data.get("unobserved")
        try:
            return cls(
                scan=str(data.get("scan", "")),
                subject=str(data.get("subject", "unknown")),
                emotion=str(data.get("emotion", "unknown")),
                source=str(data.get("source", "")),
                to_aligned=to_aligned,
                procrustes_distance_mm=float(data.get("procrustes_distance_mm", float("nan"))),
                vertex_coverage=float(data.get("vertex_coverage", float("nan"))),
                texture_coverage=float(data.get("texture_coverage", float("nan"))),
                missing_landmarks=tuple(int(i) for i in data.get("missing_landmarks", [])),
                landmarks=MappingProxyType(dict(data.get("landmarks", {}))),
                unobserved_method=str(
                    unobserved.get("method", "none") if isinstance(unobserved, dict) else "none"
                ),
                subject_flow=bool(data.get("subject_flow", False)),
                landmark_prior=bool(data.get("landmark_prior", False)),
                plausibility=MappingProxyType(dict(data.get("plausibility", {}))),
                filled_vertices=filled.reshape(-1),
                content_sha256=str(data.get("content_sha256", "")),
            )
        except (TypeError, ValueError) as error:
            raise MorphableError(f"{path}: bad registered record ({error})") from None


@dataclass(frozen=True)
class CorrespondSummary:
    """``correspond.json``.

    Attributes
    ----------
    registered : tuple of dict
        :meth:`RegisteredRecord.summary` per registered scan, sorted by scan id.
    failed : mapping of str to str
        Scan id -> why it was not registered.
    implausible : mapping of str to str
        Scan id -> why its registered face is implausible (it is registered all the same).
    """

    registered: tuple[Mapping, ...] = ()
    failed: Mapping[str, str] = field(default_factory=dict)
    implausible: Mapping[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict:
        """JSON-ready, in the file's key order (entries sorted by scan id)."""
        return {
            "registered": [dict(r) for r in self.registered],
            "failed": [{"scan": k, "reason": v} for k, v in sorted(self.failed.items())],
            "implausible": [{"scan": k, "reason": v} for k, v in sorted(self.implausible.items())],
        }

    @classmethod
    def from_dict(cls, data: Mapping, path: Path) -> CorrespondSummary:
        try:
            registered = tuple(dict(r) for r in data["registered"])
            for entry in registered:
                entry["scan"] = str(entry["scan"])
            failed = {str(r["scan"]): str(r["reason"]) for r in data.get("failed", [])}
            implausible = {str(r["scan"]): str(r["reason"]) for r in data.get("implausible", [])}
        except (KeyError, TypeError, ValueError) as error:
            raise MorphableError(f"{path}: bad correspondence summary ({error})") from None
        return cls(registered, MappingProxyType(failed), MappingProxyType(implausible))

    @property
    def scans(self) -> tuple[str, ...]:
        """The registered scan ids, in the file's order."""
        return tuple(r["scan"] for r in self.registered)


def _plain(value):
    """Mappings (also read-only ones) as dicts, for JSON."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _write_json(path: Path, data: dict) -> None:
    with atomic_write(path, "w") as handle:
        json.dump(data, handle, indent=1)


def _read_json(path: Path) -> dict:
    """The JSON object in ``path``.

    Raises
    ------
    MorphableError
        The file is missing or not JSON, naming it.
    """
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise MorphableError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise MorphableError(f"{path}: unreadable JSON ({error})") from None


def _folder(root: str | os.PathLike | CorrespondFolder) -> CorrespondFolder:
    return root if isinstance(root, CorrespondFolder) else CorrespondFolder(Path(root))


def write_reference(
    root: str | os.PathLike | CorrespondFolder, record: ReferenceRecord, mesh: TexturedMesh
) -> None:
    """Write ``reference.ply`` (``mesh``: the mean shape on the reference topology, with the
    reference texture coordinates) and ``reference.json`` (``record``)."""
    folder = _folder(root)
    write_mesh(folder.reference_mesh, mesh)
    _write_json(folder.reference_json, record.as_dict())


def read_reference(root: str | os.PathLike | CorrespondFolder) -> ReferenceRecord:
    """``reference.json``.

    Raises
    ------
    MorphableError
        Missing, not JSON, or without a valid ``landmark_vertices``.
    """
    path = _folder(root).reference_json
    return ReferenceRecord.from_dict(_read_json(path), path)


def read_reference_mesh(root: str | os.PathLike | CorrespondFolder) -> TexturedMesh:
    """``reference.ply``: the mean shape (aligned frame, mm) on the reference topology."""
    return read_mesh(_folder(root).reference_mesh)


def registered_holds(
    root: str | os.PathLike | CorrespondFolder, scan_id: str, content: str, *, textured: bool
) -> bool:
    """Whether ``registered/<scan id>.ply`` (and its texture) were written from mesh arrays
    of digest ``content`` (its JSON says so)."""
    folder = _folder(root)
    target, record = folder.registered_mesh(scan_id), folder.registered_record(scan_id)
    if not target.is_file() or not record.is_file():
        return False
    if textured and not folder.registered_texture(scan_id).is_file():
        return False
    try:
        return json.loads(record.read_text()).get("content_sha256") == content
    except (OSError, ValueError):
        return False


def write_registered(
    root: str | os.PathLike | CorrespondFolder, record: RegisteredRecord, mesh: TexturedMesh
) -> None:
    """Write ``registered/<id>.ply`` (+ texture) and ``.json``.

    The mesh files are left alone when they already hold mesh arrays of digest
    ``record.content_sha256`` (:func:`registered_holds`): a cached re-run then skips the
    texture's PNG encoding, the costliest part of writing.
    """
    folder = _folder(root)
    textured = mesh.texture is not None
    if not record.content_sha256 or not registered_holds(
        folder, record.scan, record.content_sha256, textured=textured
    ):
        write_mesh(folder.registered_mesh(record.scan), mesh)
    _write_json(folder.registered_record(record.scan), record.as_dict())


def read_registered(root: str | os.PathLike | CorrespondFolder, scan_id: str) -> RegisteredRecord:
    """``registered/<scan id>.json``.

    Raises
    ------
    MorphableError
        Missing, not JSON, or a bad ``to_aligned`` or ``filled_vertices``, naming the file.
    """
    path = _folder(root).registered_record(scan_id)
    return RegisteredRecord.from_dict(_read_json(path), path)


def read_registered_mesh(root: str | os.PathLike | CorrespondFolder, scan_id: str) -> TexturedMesh:
    """``registered/<scan id>.ply``: the registered face in its scan's frame (mm)."""
    return read_mesh(_folder(root).registered_mesh(scan_id))


def write_summary(root: str | os.PathLike | CorrespondFolder, summary: CorrespondSummary) -> None:
    """Write ``correspond.json``."""
    _write_json(_folder(root).summary, summary.as_dict())


def read_summary(root: str | os.PathLike | CorrespondFolder) -> CorrespondSummary:
    """``correspond.json``.

    Raises
    ------
    MorphableError
        Missing, not JSON, or without a ``registered`` list, naming the file.
    """
    path = _folder(root).summary
    return CorrespondSummary.from_dict(_read_json(path), path)


def is_correspond_folder(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a correspondence output folder (it holds ``correspond.json``)."""
    return CorrespondFolder(Path(path)).summary.is_file()


def find_correspond_folder(path: str | os.PathLike) -> CorrespondFolder | None:
    """The correspondence folder a file of it belongs to: ``reference.*`` or a file below
    ``registered/``; None for other files."""
    path = Path(path)
    if path.stem == "reference":
        return CorrespondFolder(path.parent)
    below = [p for p in path.parents if p.name == "registered"]
    return CorrespondFolder(below[0].parent) if below else None

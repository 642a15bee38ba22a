"""Scan discovery.

Three layouts are recognised, in this order:

``manifest``
    A ``manifest.csv`` at the root with columns ``path`` (relative to the root),
    ``subject``, ``emotion`` and any extra columns, kept in :attr:`Scan.extra`. The
    manifest gives metadata, it does not select: meshes under the root that it does not
    list are found too (labelled from their paths as below) and named in
    :attr:`Dataset.warnings`.
``bu4dfe``
    ``F001/Happy/000.wrl`` (+ ``000.bmp``): subject folder, emotion folder, frame.
``bu3dfe``
    ``F0001/F0001_HA01WH_F3D.wrl`` (+ ``..._F2D.bmp``): subject, two-letter emotion code
    (AN DI FE HA NE SA SU), intensity 00-04, ethnicity code.

Any other folder of meshes is the ``folder`` layout: the subject is the mesh's first
folder (or its stem for files at the root) and the emotion ``"unknown"``.

A mesh is a file of any format in the registry :mod:`morphable.io.formats` (suffix in any
case). A scan's id is its path relative to the root, without the suffix, with ``/``
separators: stable across machines and runs. Files whose stem ends in ``.gt`` (synthetic
ground truth) and hidden files are never scans.
"""

from __future__ import annotations

import csv
import os
import re
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from types import MappingProxyType

from morphable.errors import DatasetError
from morphable.geometry import TexturedMesh
from morphable.io.formats import is_mesh_file, mesh_formats

__all__ = ["EMOTIONS", "TEXTURE_SUFFIXES", "Dataset", "Scan", "find_scans", "sibling_image"]

#: Canonical emotion labels (the six basic emotions of BU-3DFE/BU-4DFE, and neutral).
EMOTIONS = ("neutral", "angry", "disgust", "fear", "happy", "sad", "surprise")

_BU3DFE_CODES = {
    "NE": "neutral",
    "AN": "angry",
    "DI": "disgust",
    "FE": "fear",
    "HA": "happy",
    "SA": "sad",
    "SU": "surprise",
}
_BU3DFE_NAME = re.compile(
    r"^(?P<subject>[FM]\d{4})_(?P<code>[A-Z]{2})(?P<intensity>\d{2})(?P<ethnicity>[A-Z]{2})_F3D$"
)
_BU4DFE_EMOTIONS = {
    "neutral": "neutral",
    "angry": "angry",
    "anger": "angry",
    "disgust": "disgust",
    "fear": "fear",
    "happy": "happy",
    "happiness": "happy",
    "sad": "sad",
    "sadness": "sad",
    "surprise": "surprise",
}
#: Suffixes of a texture image found beside a mesh, in the order they are tried (each
#: also in upper case). Mesh files are those of :mod:`morphable.io.formats`.
TEXTURE_SUFFIXES = (".png", ".bmp", ".jpg", ".jpeg")
MANIFEST = "manifest.csv"
#: Scans named in a warning before "and N more".
_MAX_NAMED = 5


@dataclass(frozen=True)
class Scan:
    """One raw scan of a dataset.

    Attributes
    ----------
    id : str
        Relative path without suffix, ``/``-separated (e.g. ``"F001/Happy/000"``).
    path : Path
        The mesh file.
    subject : str
    emotion : str
        One of :data:`EMOTIONS`, or ``"unknown"``.
    texture_path : Path or None
        An image beside the mesh to use when the mesh file names no texture of its own
        (``000.bmp`` beside ``000.wrl``; BU-3DFE's ``_F2D`` image beside ``_F3D``).
    extra : mapping of str to str
        Layout-specific fields (BU-3DFE intensity and ethnicity, manifest columns).
    """

    id: str
    path: Path
    subject: str
    emotion: str
    texture_path: Path | None = None
    extra: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))

    def load(self) -> TexturedMesh:
        """Read the mesh; attach :attr:`texture_path` when the file names no texture.

        Raises
        ------
        morphable.errors.FormatError
            The mesh or its texture is unreadable (the message names the file).
        """
        from morphable.io import read_mesh
        from morphable.io.images import read_image

        mesh = read_mesh(self.path)
        if mesh.texture is None and mesh.uv is not None and self.texture_path is not None:
            mesh = mesh.with_texture(read_image(self.texture_path))
        return mesh


@dataclass(frozen=True)
class Dataset:
    """The scans found under a root folder, sorted by id.

    Attributes
    ----------
    root : Path
    layout : str
    scans : tuple of Scan
    warnings : tuple of str
        What a user should know about how the scans were found (meshes a manifest does
        not list ...); empty when nothing is odd.
    """

    root: Path
    layout: str
    scans: tuple[Scan, ...]
    warnings: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.scans)

    def __iter__(self) -> Iterator[Scan]:
        return iter(self.scans)

    def __getitem__(self, scan_id: str) -> Scan:
        for scan in self.scans:
            if scan.id == scan_id:
                return scan
        raise KeyError(f"no scan {scan_id!r} in {self.root}")

    @property
    def subjects(self) -> tuple[str, ...]:
        """Sorted distinct subjects."""
        return tuple(sorted({s.subject for s in self.scans}))

    @property
    def emotions(self) -> tuple[str, ...]:
        """Distinct emotions, in :data:`EMOTIONS` order, then others sorted."""
        found = {s.emotion for s in self.scans}
        return tuple(e for e in EMOTIONS if e in found) + tuple(sorted(found - set(EMOTIONS)))

    def select(self, *, subjects=None, emotions=None) -> Dataset:
        """The sub-dataset of the given subjects and/or emotions."""
        keep = tuple(
            s
            for s in self.scans
            if (subjects is None or s.subject in subjects)
            and (emotions is None or s.emotion in emotions)
        )
        return Dataset(self.root, self.layout, keep, self.warnings)


def _scan_id(root: Path, path: Path) -> str:
    return str(PurePosixPath(path.relative_to(root).with_suffix("").as_posix()))


def sibling_image(path: Path, stem: str | None = None) -> Path | None:
    """The texture image beside mesh file ``path``: ``<stem><suffix>``, or None.

    ``stem`` defaults to the mesh's own stem; :data:`TEXTURE_SUFFIXES` are tried in
    order, each in lower then upper case.
    """
    stem = path.stem if stem is None else stem
    for suffix in TEXTURE_SUFFIXES:
        for candidate in (path.with_name(stem + suffix), path.with_name(stem + suffix.upper())):
            if candidate.is_file():
                return candidate
    return None


def _mesh_files(root: Path) -> list[Path]:
    found = []
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in sorted(files):
            path = Path(folder) / name
            if (
                not name.startswith(".")
                and is_mesh_file(path)
                and not path.stem.endswith(".gt")
            ):
                found.append(path)
    return found


def _classify(root: Path, path: Path) -> tuple[str, Scan]:
    rel = path.relative_to(root)
    scan_id = _scan_id(root, path)
    match = _BU3DFE_NAME.match(path.stem)
    if match and match["code"] in _BU3DFE_CODES:
        texture = sibling_image(path, path.stem[: -len("_F3D")] + "_F2D")
        extra = {"intensity": match["intensity"], "ethnicity": match["ethnicity"]}
        scan = Scan(
            scan_id,
            path,
            match["subject"],
            _BU3DFE_CODES[match["code"]],
            texture,
            MappingProxyType(extra),
        )
        return "bu3dfe", scan
    parts = rel.parts
    if len(parts) >= 3 and parts[-2].lower() in _BU4DFE_EMOTIONS:
        extra = {"frame": path.stem}
        scan = Scan(
            scan_id,
            path,
            parts[-3],
            _BU4DFE_EMOTIONS[parts[-2].lower()],
            sibling_image(path, path.stem),
            MappingProxyType(extra),
        )
        return "bu4dfe", scan
    subject = parts[0] if len(parts) > 1 else path.stem
    return "folder", Scan(scan_id, path, subject, "unknown", sibling_image(path, path.stem))


def _read_manifest(root: Path, manifest: Path) -> tuple[Scan, ...]:
    try:
        with manifest.open(newline="", encoding="utf-8") as handle:
            rows = list(csv.DictReader(handle))
            columns = rows[0].keys() if rows else []
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise DatasetError(f"{manifest}: unreadable manifest ({error})") from None
    if not rows:
        raise DatasetError(f"{manifest}: manifest has no rows")
    missing = {"path", "subject", "emotion"} - set(columns)
    if missing:
        raise DatasetError(f"{manifest}: manifest lacks column(s) {', '.join(sorted(missing))}")
    scans = []
    seen = set()
    for line, row in enumerate(rows, start=2):
        if any(value is None for value in row.values()):
            raise DatasetError(f"{manifest}:{line}: too few columns")
        path = root / row["path"]
        if not path.is_file():
            raise DatasetError(f"{manifest}:{line}: scan file not found: {row['path']}")
        scan_id = _scan_id(root, path)
        if scan_id in seen:
            raise DatasetError(f"{manifest}:{line}: scan {scan_id!r} listed twice")
        seen.add(scan_id)
        emotion = row["emotion"].strip().lower() or "unknown"
        emotion = _BU4DFE_EMOTIONS.get(emotion, _BU3DFE_CODES.get(emotion.upper(), emotion))
        extra = {k: v for k, v in row.items() if k not in ("path", "subject", "emotion")}
        scans.append(
            Scan(
                scan_id,
                path,
                row["subject"].strip(),
                emotion,
                sibling_image(path, path.stem),
                MappingProxyType(extra),
            )
        )
    return tuple(sorted(scans, key=lambda s: s.id))


def find_scans(root: str | os.PathLike) -> Dataset:
    """Find every scan under ``root`` and label it with subject and emotion.

    Parameters
    ----------
    root : path-like
        Dataset folder.

    Returns
    -------
    Dataset
        Scans sorted by id; ``layout`` is ``"manifest"``, ``"bu4dfe"``, ``"bu3dfe"``,
        ``"folder"`` or, when files follow different layouts, the most common one.

    Raises
    ------
    DatasetError
        ``root`` is not a folder, holds no meshes, or its manifest is malformed.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: not a folder")
    manifest = root / MANIFEST
    if manifest.is_file():
        listed = _read_manifest(root, manifest)
        known = {s.path.resolve() for s in listed}
        extra = [_classify(root, p)[1] for p in _mesh_files(root) if p.resolve() not in known]
        warnings = ()
        if extra:
            names = ", ".join(s.id for s in extra[:_MAX_NAMED])
            more = f" and {len(extra) - _MAX_NAMED} more" if len(extra) > _MAX_NAMED else ""
            warnings = (
                f"{manifest}: {len(extra)} mesh file(s) not listed were found too, labelled"
                f" from their paths: {names}{more}",
            )
        scans = tuple(sorted(listed + tuple(extra), key=lambda s: s.id))
        return Dataset(root, "manifest", scans, warnings)
    classified = [_classify(root, path) for path in _mesh_files(root)]
    if not classified:
        raise DatasetError(f"{root}: no mesh files ({', '.join(mesh_formats())}) found")
    layout = Counter(kind for kind, _ in classified).most_common(1)[0][0]
    return Dataset(root, layout, tuple(sorted((s for _, s in classified), key=lambda s: s.id)))

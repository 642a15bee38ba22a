"""The served folder, as the review, viewer and explorer handlers share it.

:class:`ServedFolder` holds the served folder and the optional landmark folder
(``morphable serve PATH --landmarks DIR``), finds requested files in them
(:mod:`morphable.serve.paths` refuses any path leading out), names files in answers
without sending real paths, walks the folder for files of given suffixes, finds its
dataset of scans (less pipeline outputs) and their landmark files, and caches what was
read (:class:`FileCache`).
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import numpy as np

from morphable.errors import MorphableError
from morphable.geometry import Landmarks, TexturedMesh
from morphable.serve import artefacts
from morphable.serve.answers import request_field
from morphable.serve.paths import (
    LANDMARKS_LABEL,
    PathRefused,
    labelled_name,
    relative_name,
    resolve_under,
)

__all__ = ["MAX_LISTED", "FileCache", "ServedFolder"]

#: Most files listed by the mesh and model lists.
MAX_LISTED = 5000


class FileCache:
    """A small thread-safe LRU cache keyed by (path, mtime, size) of the source file.

    Requests for the same key at the same time (a page asking for a mesh and its texture
    at once) load it once: the later ones wait for the first.
    """

    def __init__(self, capacity: int):
        self._items: OrderedDict = OrderedDict()
        self._capacity = capacity
        self._lock = threading.Lock()
        self._loading: dict = {}

    def get(self, path: Path, load: Callable[[], object], extra=()):
        """The cached value for ``path`` (and ``extra``), loaded by ``load()`` if absent."""
        stat = path.stat()
        key = (str(path), stat.st_mtime_ns, stat.st_size, *extra)
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
            key_lock = self._loading.setdefault(key, threading.Lock())
        with key_lock:
            with self._lock:
                if key in self._items:
                    return self._items[key]
            try:
                value = load()
                with self._lock:
                    self._items[key] = value
                    while len(self._items) > self._capacity:
                        self._items.popitem(last=False)
            finally:
                with self._lock:
                    self._loading.pop(key, None)
        return value


class ServedFolder:
    """The served folder, its landmark folder, its dataset and the caches of what was read.

    Parameters
    ----------
    root : path-like
        The served folder: a dataset of scans (``morphable info`` lists them), build
        outputs, model files, or any mix. Only paths under it (and ``landmarks``) are
        read; only landmark files of its scans are written.
    landmarks : path-like, keyword-only, optional
        The folder of the scans' landmark files and QA report, as written by
        ``morphable landmark ROOT --out landmarks``: ``landmarks/<scan id>.pts``,
        ``.pts.manual``, ``.mesh.csv`` and ``landmarks/landmarks_qa.csv``. It may lie
        outside ``root``; nothing outside it is read or written for landmarks (symbolic
        links leading out are refused). Default: beside each scan, QA report in ``root``.

    Raises
    ------
    morphable.errors.MorphableError
        ``root`` or ``landmarks`` is not a folder.
    """

    def __init__(self, root: str | os.PathLike, *, landmarks: str | os.PathLike | None = None):
        root = Path(root)
        if not root.is_dir():
            raise MorphableError(f"{root}: not a folder")
        self.root = root.resolve()
        self.landmarks: Path | None = None
        if landmarks is not None:
            folder = Path(landmarks)
            if not folder.is_dir():
                raise MorphableError(f"{folder}: landmark folder is not a folder")
            self.landmarks = folder.resolve()
        self.meshes = FileCache(4)
        self.models = FileCache(4)
        self.textures = FileCache(4)
        self.bodies = FileCache(4)  # packed typed-array answers
        self._dataset = None
        self._dataset_lock = threading.Lock()

    # -- names and paths ------------------------------------------------------------------
    def relative(self, message: str) -> str:
        """``message`` with the served and landmark folders' real paths replaced.

        The longer path first (a file under both is named from the deeper folder; a
        sibling ``/data/s-lm`` is not taken for ``/data/s``); the landmark folder wins a tie.
        """
        bases = [(self.root, "", ".")]
        if self.landmarks is not None:
            bases.insert(0, (self.landmarks, LANDMARKS_LABEL + "/", LANDMARKS_LABEL))
        for base, inside, itself in sorted(bases, key=lambda b: -len(str(b[0]))):
            message = message.replace(str(base) + os.sep, inside).replace(str(base), itself)
        return message

    def path(self, data: dict, key: str = "path") -> Path:
        """The file under the served folder that request field ``key`` names."""
        return resolve_under(self.root, request_field(data, key, str))

    def name(self, path: Path) -> str:
        """``path`` as answers name it: relative to the served folder."""
        return relative_name(self.root, path)

    def file_name(self, path: Path) -> str:
        """A landmark file's name in answers: under the served folder, or labelled."""
        if self.landmarks is not None and Path(path).is_relative_to(self.landmarks):
            return labelled_name(LANDMARKS_LABEL, self.landmarks, path)
        return self.name(path)

    def landmark_folder_file(self, name: str) -> Path:
        """``name`` (a file of the landmark folder or, without one, the served folder)."""
        if self.landmarks is None:
            return resolve_under(self.root, name, must_exist=False)
        return resolve_under(self.landmarks, name, must_exist=False, folder="the landmark folder")

    def walk(self, suffixes: tuple[str, ...]) -> list[Path]:
        """Files under the folder with one of ``suffixes`` (any case), sorted, no hidden.

        At most :data:`MAX_LISTED`.
        """
        found = []
        for folder, dirs, files in os.walk(self.root):
            dirs[:] = sorted(d for d in dirs if not d.startswith("."))
            for name in sorted(files):
                if not name.startswith(".") and Path(name).suffix.lower() in suffixes:
                    found.append(Path(folder) / name)
                    if len(found) >= MAX_LISTED:
                        return found
        return found

    # -- the dataset ------------------------------------------------------------------------
    def find_dataset(self, refresh: bool = False):
        """The folder's :class:`~morphable.dataset.Dataset`, less pipeline outputs.

        Found once and kept (``refresh`` finds it again).
        """
        from morphable.dataset import find_scans

        with self._dataset_lock:
            if self._dataset is None or refresh:
                self._dataset = self._without_outputs(find_scans(self.root))
            return self._dataset

    def _without_outputs(self, dataset):
        """The dataset less the meshes of ``morphable correspond`` / ``build`` outputs.

        Registered faces, references and model previews are not scans to landmark: a
        folder holding ``correspond.json`` or ``build.json`` (and all below it) is left
        out of the review list (the mesh viewer still lists them).
        """
        from morphable.dataset import Dataset

        outputs: dict[Path, bool] = {}

        def is_output(folder: Path) -> bool:
            if folder not in outputs:
                here = artefacts.is_stage_output(folder)
                up = folder != self.root and folder.parent != folder and is_output(folder.parent)
                outputs[folder] = here or up
            return outputs[folder]

        keep = tuple(scan for scan in dataset if not is_output(scan.path.parent))
        return Dataset(dataset.root, dataset.layout, keep)

    def scan(self, data: dict):
        """The scan whose id request field ``id`` names (KeyError: 404)."""
        scan_id = request_field(data, "id", str)
        resolve_under(self.root, scan_id, must_exist=False)  # refuses '..' etc. early
        try:
            scan = self.find_dataset()[scan_id]
        except KeyError:
            scan = self.find_dataset(refresh=True)[scan_id]
        resolve_under(self.root, self.name(scan.path))  # a link out of the folder
        return scan

    def scan_at(self, path: Path):
        """The scan of the dataset whose mesh file is ``path`` (resolved), or None."""
        from morphable.errors import DatasetError

        try:
            dataset = self.find_dataset()
        except DatasetError:
            return None
        return next((scan for scan in dataset if scan.path.resolve() == path), None)

    def landmark_files(self, scan) -> dict[str, Path]:
        """A scan's landmark files (:func:`morphable.landmarks.run.landmark_paths`), guarded."""
        from morphable.landmarks.run import landmark_paths

        paths = landmark_paths(self.find_dataset(), scan, self.landmarks)
        # each must stay under its folder, links resolved (a linked folder pointing out)
        base = self.root if self.landmarks is None else self.landmarks
        return {
            key: self.landmark_folder_file(relative_name(base, path)) for key, path in paths.items()
        }

    def load_scan_mesh(self, scan) -> TexturedMesh:
        """A scan's mesh (cached); a texture outside the served folder is refused."""

        def load():
            mesh = scan.load()
            texture_path = getattr(mesh, "texture_path", None)
            if texture_path is not None:
                real = Path(texture_path).resolve()
                if not real.is_relative_to(self.root):
                    raise PathRefused(
                        f"{self.name(scan.path)}: texture lies outside the served folder"
                    )
            return mesh

        return self.meshes.get(scan.path.resolve(), load, ("scan",))


def texture_to_mesh(mesh: TexturedMesh, points: np.ndarray) -> np.ndarray | None:
    """Texture pixels onto the mesh, as ``morphable landmark`` maps them.

    Parameters
    ----------
    mesh : TexturedMesh
    points : (l, 2) float
        Texture pixels.

    Returns
    -------
    (l, 3) float64 or None
        Mesh-frame points, mm, NaN rows for points off the textured surface; None for a
        mesh without texture coordinates.
    """
    from morphable.landmarks.texture_to_mesh import STATUS_OFF_SURFACE
    from morphable.landmarks.texture_to_mesh import texture_to_mesh as map_points

    if mesh.uv is None:
        return None
    mapped = map_points(mesh, Landmarks(points, "image"))
    out = np.array(mapped.landmarks.points, dtype=np.float64)
    out[[s == STATUS_OFF_SURFACE for s in mapped.status]] = np.nan
    return out

"""The JSON API of ``morphable serve``: what the pages ask for, answered from the served folder.

Every handler takes the request's decoded query (``GET``) or JSON body (``POST``) and
returns a :class:`Response`; every failure is an :class:`ApiError` turned into a JSON
``{"error": "..."}`` answer with an HTTP status, so the page can show the message and
the server goes on:

===  ===================================================================  ==========
403  a path outside the served folder (:mod:`morphable.serve.paths`)     PathRefused
404  no such file, scan or route                                          not found
400  a malformed request (missing field, wrong type, out of range)       bad request
422  a file that cannot be read (the reader's one-line message)          bad file
500  anything else (a bug): the message, and the server keeps serving    server
===  ===================================================================  ==========

Meshes and model bases are sent as typed arrays (:mod:`morphable.serve.binary`,
:func:`mesh_arrays`, :meth:`Api.model_data`): the pages draw and morph them with WebGL2.
The PNG render routes stay for scripts and the benchmark.

Messages name files relative to the served folder, and files of the landmark folder
(``landmarks``, the ``--landmarks DIR`` of ``morphable serve``) as
``<landmarks>/<scan id>.pts`` (:data:`morphable.serve.paths.LANDMARKS_LABEL`): that
folder's real path is never sent.

Landmark files
    Without a landmark folder a scan's landmark files lie beside it (``<scan>.pts``,
    where ``morphable landmark SCANS/`` writes them) and the QA report is
    ``<served folder>/landmarks_qa.csv``. With one, ``DIR/<scan id>.pts`` etc. and
    ``DIR/landmarks_qa.csv``: the names ``morphable landmark PATH --out DIR`` writes and
    reads back (:func:`morphable.landmarks.run.landmark_paths`), for the scan ids of the
    served folder — so serve the folder that was landmarked.

Writes
    Only :meth:`Api.save_landmarks` writes, and only landmark files of a scan of the
    dataset, where they are read from (above): ``<scan>.pts`` (iBUG, 1-based texture
    pixels, :func:`morphable.io.landmarks.write_landmarks`), the hand-correction marker
    ``<scan>.pts.manual`` (:data:`morphable.landmarks.run.MANUAL_SUFFIX`; ``morphable
    landmark`` then never overwrites the ``.pts``) and ``<scan>.mesh.csv`` re-derived from
    the corrected points (as ``morphable landmark`` would), each atomically
    (:mod:`morphable.io.atomic`). Exports of model faces are built in a temporary folder
    outside the served one and sent as a download.

Emotion directions (model explorer)
    A model file stores its training faces' emotion labels but not their coefficients.
    Where it has two or more labels and single-emotion models of the same topology lie
    beside it (``morphable build`` writes ``model.h5`` and ``models/<emotion>.h5``), the
    direction of emotion ``e`` is the mean of ``e``'s model minus the mean of the
    ``neutral`` model (or, without one, minus this model's mean), projected onto this
    model's components (sigma units, shape and colour separately). A slider weight
    ``w`` adds ``w`` times that direction to the face. Without labels or such models the
    sliders are hidden and the reason is given.
"""

from __future__ import annotations

import base64
import csv
import datetime
import json
import os
import re
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import numpy as np

from morphable.errors import MorphableError
from morphable.geometry import Landmarks, TexturedMesh
from morphable.serve.binary import CONTENT_TYPE, pack_arrays
from morphable.serve.paths import (
    LANDMARKS_LABEL,
    PathRefused,
    labelled_name,
    relative_name,
    resolve_under,
)
from morphable.serve.scene import (
    GROUP_COLOURS,
    Camera,
    encode_png,
    group_colour,
    point_groups,
    render_view,
)

__all__ = ["Api", "ApiError", "Response"]

_MESH_SUFFIXES = (".obj", ".ply", ".wrl", ".vrml", ".off", ".stl")
_IMAGE_SUFFIXES = (".png", ".bmp", ".jpg", ".jpeg")
_MODEL_SUFFIXES = (".h5",)
#: Most files listed by the mesh and model lists.
MAX_LISTED = 5000
#: Sliders shown per sub-model, and their range in sigma units.
N_SLIDERS = 10
SIGMA_RANGE = 3.0
#: Largest |coefficient| accepted from a request, sigma units.
MAX_COEFFICIENT = 10.0
EMOTION_RANGE = (-1.0, 2.0)
QA_CSV = "landmarks_qa.csv"
#: Most bytes of one sub-model's basis sent to the model explorer (float32): the leading
#: components that fit are sent (all of them for models of ordinary size: at 25k vertices
#: 32 MiB holds 111 components).
MAX_BASIS_BYTES = 32 * 1024 * 1024
_MODEL_PARTS = ("all", "mean", "basis")


class ApiError(Exception):
    """A request that cannot be answered: HTTP ``status`` and a one-line ``message``."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


@dataclass(frozen=True)
class Response:
    """An HTTP answer: status, content type, body bytes and extra headers."""

    status: int
    content_type: str
    body: bytes
    headers: dict[str, str] = field(default_factory=dict)

    @classmethod
    def json(cls, data, status: int = 200) -> Response:
        """A JSON answer (NaN and inf become null)."""
        text = json.dumps(_clean(data), allow_nan=False)
        return cls(status, "application/json; charset=utf-8", text.encode("utf-8"))


def _clean(value):
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, np.generic):
        return _clean(value.item())
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


class _Cache:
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


# -- request fields -----------------------------------------------------------------------
def _field(data: dict, key: str, kind, default=...):
    if key not in data or data[key] is None:
        if default is ...:
            raise ApiError(400, f"missing field {key!r}")
        return default
    value = data[key]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ApiError(400, f"{key} must be a number")
        return float(value)
    if kind is bool:
        if not isinstance(value, bool):
            raise ApiError(400, f"{key} must be true or false")
        return value
    if not isinstance(value, kind):
        raise ApiError(400, f"{key} must be a {kind.__name__}")
    return value


def _camera(data: dict) -> Camera:
    try:
        return Camera.from_request(data)
    except ValueError as error:
        raise ApiError(400, str(error)) from None


def _points(data: dict, key: str = "points") -> np.ndarray:
    raw = _field(data, key, list)
    try:
        points = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise ApiError(400, f"{key} must be a list of [x, y] numbers") from None
    if points.ndim != 2 or points.shape[1] != 2 or not len(points):
        raise ApiError(400, f"{key} must be a list of [x, y] pairs, got shape {points.shape}")
    if not np.isfinite(points).all():
        raise ApiError(400, f"{key} must be finite numbers")
    return points


def _coefficients(data: dict, key: str, n_max: int) -> np.ndarray:
    raw = _field(data, key, list, [])
    try:
        values = np.asarray(raw, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ApiError(400, f"{key} must be a list of numbers") from None
    if len(values) > n_max:
        raise ApiError(400, f"{key} has {len(values)} coefficients, the model {n_max}")
    if not np.isfinite(values).all() or (len(values) and np.abs(values).max() > MAX_COEFFICIENT):
        raise ApiError(400, f"{key} must be finite, within ±{MAX_COEFFICIENT:g} sigma")
    out = np.zeros(n_max)
    out[: len(values)] = values
    return out


def _data_url(image: np.ndarray) -> str:
    return "data:image/png;base64," + base64.b64encode(encode_png(image)).decode("ascii")


def mesh_arrays(mesh: TexturedMesh, landmarks: np.ndarray | None = None) -> tuple[dict, dict]:
    """The typed arrays and meta of a mesh answer (``/api/mesh/data``, ``/api/scan/mesh``).

    Parameters
    ----------
    mesh : TexturedMesh
    landmarks : (l, 3) float, optional
        Mesh-frame landmarks, mm; NaN rows (not on the surface) are kept as NaN.

    Returns
    -------
    arrays : dict
        ``positions`` (n, 3) float32 mm; ``triangles`` (m, 3) uint32; ``uv`` (n, 2)
        float32 when each vertex has one texture coordinate, else ``corner_uv`` (m, 3, 2)
        float32 per triangle corner (UV seams); ``colours`` (n, 3) uint8 when the mesh has
        vertex colours; ``landmarks`` (l, 3) float32 when given, with ``landmark_colours``
        (l, 3) uint8 (each point's group colour, :func:`~morphable.serve.scene.point_groups`).
    meta : dict
        ``n_points, n_triangles, textured`` (a texture image exists), ``texture_size``
        ``[width, height]`` or None, ``centre`` and ``radius`` (mm) of the framing the
        server's renderer uses (:func:`morphable.viz.render.framing_for`).
    """
    from morphable.viz.render import framing_for

    arrays = {
        "positions": mesh.points.astype(np.float32),
        "triangles": mesh.triangles.astype(np.uint32),
    }
    if mesh.uv is not None:
        per_vertex = mesh.per_vertex_uv() if mesh.has_per_vertex_uv else None
        if per_vertex is not None:
            arrays["uv"] = per_vertex.astype(np.float32)
        else:
            arrays["corner_uv"] = mesh.corner_uv.astype(np.float32)
    if mesh.colours is not None:
        arrays["colours"] = np.asarray(mesh.colours, dtype=np.uint8)
    if landmarks is not None:
        arrays["landmarks"] = np.asarray(landmarks, dtype=np.float32).reshape(-1, 3)
        groups = point_groups(len(arrays["landmarks"]))
        arrays["landmark_colours"] = np.array([group_colour(g) for g in groups], np.uint8)
    framing = framing_for(mesh)
    texture = mesh.texture
    meta = {
        "n_points": mesh.n_points,
        "n_triangles": mesh.n_triangles,
        "textured": texture is not None and mesh.uv is not None,
        "texture_size": None if texture is None else [texture.shape[1], texture.shape[0]],
        "centre": list(framing.centre),
        "radius": framing.radius,
    }
    return arrays, meta


def _sibling_image(path: Path) -> Path | None:
    for suffix in _IMAGE_SUFFIXES:
        for name in (path.stem + suffix, path.stem + suffix.upper()):
            candidate = path.with_name(name)
            if candidate.is_file():
                return candidate
    return None


@dataclass(frozen=True, eq=False)
class _LoadedModel:
    model: object  # MorphableModel
    emotions: dict  # name -> (shape direction (K,), colour direction (K,) or None)
    emotion_note: str


class Api:
    """The handlers of ``morphable serve`` for one served folder.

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
        self._meshes = _Cache(4)
        self._models = _Cache(4)
        self._textures = _Cache(4)
        self._bodies = _Cache(4)  # packed typed-array answers
        self._dataset = None
        self._dataset_lock = threading.Lock()
        self.routes: dict[tuple[str, str], Callable[[dict], Response]] = {
            ("GET", "/api/info"): self.info,
            ("GET", "/api/scans"): self.scans,
            ("GET", "/api/scan"): self.scan,
            ("GET", "/api/scan/texture"): self.scan_texture,
            ("GET", "/api/scan/mesh"): self.scan_mesh,
            ("POST", "/api/scan/render"): self.scan_render,
            ("POST", "/api/scan/save"): self.save_landmarks,
            ("GET", "/api/meshes"): self.meshes,
            ("GET", "/api/mesh/data"): self.mesh_data,
            ("GET", "/api/mesh/texture"): self.mesh_texture,
            ("POST", "/api/mesh/render"): self.mesh_render,
            ("GET", "/api/models"): self.models,
            ("GET", "/api/model"): self.model_info,
            ("GET", "/api/model/data"): self.model_data,
            ("POST", "/api/model/face"): self.model_face,
            ("POST", "/api/model/sample"): self.model_sample,
            ("POST", "/api/model/export"): self.model_export,
        }

    # -- dispatch ---------------------------------------------------------------------------
    def handle(self, method: str, route: str, data: dict) -> Response:
        """Answer one API request; never raises (errors become JSON answers)."""
        handler = self.routes.get((method, route))
        if handler is None:
            known = any(r == route for _, r in self.routes)
            status, message = (405, f"{method} not allowed here") if known else (404, "no such API")
            return Response.json({"error": f"{route}: {message}"}, status)
        try:
            return handler(data)
        except ApiError as error:
            return Response.json({"error": self._relative(error.message)}, error.status)
        except PathRefused as error:
            return Response.json({"error": self._relative(str(error))}, 403)
        except (FileNotFoundError, KeyError) as error:
            text = error.args[0] if isinstance(error, KeyError) and error.args else str(error)
            if isinstance(error, FileNotFoundError) and error.filename:
                text = f"{error.filename}: no such file"
            return Response.json({"error": self._relative(str(text))}, 404)
        except (MorphableError, OSError) as error:
            return Response.json({"error": self._relative(str(error))}, 422)
        except Exception as error:  # a bug: say so, keep serving
            message = f"internal error ({type(error).__name__}: {error})"
            return Response.json({"error": self._relative(message)}, 500)

    def _relative(self, message: str) -> str:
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

    def _path(self, data: dict, key: str = "path") -> Path:
        return resolve_under(self.root, _field(data, key, str))

    def _name(self, path: Path) -> str:
        return relative_name(self.root, path)

    def _file_name(self, path: Path) -> str:
        """A landmark file's name in answers: under the served folder, or labelled."""
        if self.landmarks is not None and Path(path).is_relative_to(self.landmarks):
            return labelled_name(LANDMARKS_LABEL, self.landmarks, path)
        return self._name(path)

    def _landmark_folder_file(self, name: str) -> Path:
        """``name`` (a file of the landmark folder or, without one, the served folder)."""
        if self.landmarks is None:
            return resolve_under(self.root, name, must_exist=False)
        return resolve_under(self.landmarks, name, must_exist=False, folder="the landmark folder")

    # -- dataset ----------------------------------------------------------------------------
    def _find_dataset(self, refresh: bool = False):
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
                here = (folder / "correspond.json").is_file() or (folder / "build.json").is_file()
                up = folder != self.root and folder.parent != folder and is_output(folder.parent)
                outputs[folder] = here or up
            return outputs[folder]

        keep = tuple(scan for scan in dataset if not is_output(scan.path.parent))
        return Dataset(dataset.root, dataset.layout, keep)

    def _scan(self, data: dict):
        scan_id = _field(data, "id", str)
        resolve_under(self.root, scan_id, must_exist=False)  # refuses '..' etc. early
        try:
            scan = self._find_dataset()[scan_id]
        except KeyError:
            scan = self._find_dataset(refresh=True)[scan_id]
        resolve_under(self.root, self._name(scan.path))  # a link out of the folder
        return scan

    def _landmark_files(self, scan) -> dict[str, Path]:
        from morphable.landmarks.run import landmark_paths

        paths = landmark_paths(self._find_dataset(), scan, self.landmarks)
        # each must stay under its folder, links resolved (a linked folder pointing out)
        base = self.root if self.landmarks is None else self.landmarks
        return {
            key: self._landmark_folder_file(relative_name(base, path))
            for key, path in paths.items()
        }

    def _load_scan_mesh(self, scan) -> TexturedMesh:
        def load():
            mesh = scan.load()
            texture_path = getattr(mesh, "texture_path", None)
            if texture_path is not None:
                real = Path(texture_path).resolve()
                if not real.is_relative_to(self.root):
                    raise PathRefused(f"{self._name(scan.path)}: texture lies outside the served "
                                      "folder")
            return mesh

        return self._meshes.get(scan.path.resolve(), load, ("scan",))

    def info(self, data: dict) -> Response:
        """The served folder's name and what the pages can show."""
        from morphable.errors import DatasetError

        n_scans, layout, problem = 0, None, ""
        try:
            dataset = self._find_dataset(refresh=True)
            n_scans, layout = len(dataset), dataset.layout
        except DatasetError as error:
            problem = self._relative(str(error))
        return Response.json(
            {
                "root": self.root.name,
                "n_scans": n_scans,
                "layout": layout,
                "problem": problem,
                # the landmark folder's name only, never its path (None: beside the scans)
                "landmarks": None if self.landmarks is None else self.landmarks.name,
            }
        )

    def _qa(self, dataset) -> tuple[list[dict], str]:
        """QA entries worst first: ``landmarks_qa.csv`` if present, else computed."""
        qa_file, refused = self.root / QA_CSV, False
        if self.landmarks is not None:
            qa_file = self.landmarks / QA_CSV
            try:
                resolve_under(self.landmarks, QA_CSV, must_exist=False)
            except PathRefused:
                refused = True
        qa_name = self._file_name(qa_file)
        if refused:
            note = f"{qa_name} leads outside the landmark folder (not read); ranked from .pts"
        elif qa_file.is_file():
            try:
                with qa_file.open(newline="", encoding="utf-8") as handle:
                    rows = list(csv.DictReader(handle))
                if rows and not {"scan_id", "flagged", "reasons"} <= set(rows[0]):
                    raise ValueError("lacks the scan_id, flagged and reasons columns")
                entries = [
                    {
                        "id": row["scan_id"],
                        "flagged": row["flagged"].strip().lower() == "true",
                        "reasons": [r for r in (row["reasons"] or "").split("; ") if r],
                    }
                    for row in rows
                ]
                return entries, qa_name
            except (OSError, UnicodeDecodeError, csv.Error, ValueError, KeyError) as error:
                note = f"{qa_name} unreadable ({error}); ranked from the .pts files instead"
        elif self.landmarks is None:
            note = f"no {QA_CSV} (run `morphable landmark`); ranked from the .pts files"
        else:
            note = (f"no {qa_name} (run `morphable landmark PATH --out DIR`); ranked from the "
                    ".pts files")
        from morphable.io.landmarks import read_landmarks
        from morphable.landmarks.qa import ScanLandmarks, qa_report

        results = []
        for scan in dataset:
            pts = self._landmark_files(scan)["pts"]
            if not pts.is_file():
                results.append(ScanLandmarks(scan.id, error="no landmark file"))
                continue
            try:
                lm = read_landmarks(pts)
            except MorphableError as error:
                results.append(ScanLandmarks(scan.id, error=self._relative(str(error))))
                continue
            results.append(ScanLandmarks(scan.id, texture_landmarks=lm, source="texture"))
        entries = [
            {"id": e.scan_id, "flagged": e.flagged, "reasons": list(e.reasons)}
            for e in qa_report(results)
        ]
        return entries, note

    def scans(self, data: dict) -> Response:
        """The dataset's scans, QA-flagged first (the QA report's order)."""
        from morphable.landmarks.run import is_manual

        dataset = self._find_dataset(refresh=True)
        entries, source = self._qa(dataset)
        known = {scan.id: scan for scan in dataset}
        order = [e for e in entries if e["id"] in known]
        listed = {e["id"] for e in order}
        order += [
            {"id": s.id, "flagged": False, "reasons": []} for s in dataset if s.id not in listed
        ]
        rows = []
        for entry in order:
            scan = known[entry["id"]]
            files = self._landmark_files(scan)
            rows.append(
                {
                    **entry,
                    "subject": scan.subject,
                    "emotion": scan.emotion,
                    "has_pts": files["pts"].is_file(),
                    "manual": is_manual(files["pts"]),
                }
            )
        if self.landmarks is not None and rows and not any(row["has_pts"] for row in rows):
            source += (f"; no {LANDMARKS_LABEL}/<scan id>.pts for any scan: serve the folder "
                       "given to `morphable landmark ... --out DIR`")
        return Response.json({"scans": rows, "qa_source": source, "layout": dataset.layout})

    def scan(self, data: dict) -> Response:
        """One scan for review: texture size, landmarks (texture pixels), groups, QA."""
        from morphable.io.landmarks import read_landmarks
        from morphable.landmarks.run import is_manual
        from morphable.landmarks.schemes import landmark_names

        scan = self._scan(data)
        mesh = self._load_scan_mesh(scan)
        if mesh.texture is None:
            raise ApiError(422, f"{self._name(scan.path)}: the scan has no texture image")
        h, w = mesh.texture.shape[:2]
        files = self._landmark_files(scan)
        points, problem = None, ""
        if files["pts"].is_file():
            try:
                lm = read_landmarks(files["pts"])
                if lm.space != "image":
                    raise MorphableError(f"{files['pts']}: not 2D texture landmarks")
                points = lm.points
            except MorphableError as error:
                problem = self._relative(str(error))
        else:
            problem = (f"{self._file_name(files['pts'])}: no landmark file yet (run "
                       f"`morphable landmark{'' if self.landmarks is None else ' --out DIR'}`)")
        n = 0 if points is None else len(points)
        groups = point_groups(n)
        names = list(landmark_names(n)) if n in (68, 112) else [f"p{i}" for i in range(n)]
        return Response.json(
            {
                "id": scan.id,
                "mesh": self._name(scan.path),
                "width": w,
                "height": h,
                "points": points,
                "groups": groups,
                "names": names,
                "colours": {g: list(GROUP_COLOURS.get(g.removesuffix("_extra"), (250,) * 3))
                            for g in set(groups)},
                "pts": self._file_name(files["pts"]),
                "manual": is_manual(files["pts"]),
                "problem": problem,
                "has_uv": mesh.uv is not None,
            }
        )

    def scan_texture(self, data: dict) -> Response:
        """The scan's texture image as PNG (its pixels are the ``.pts`` coordinates)."""
        scan = self._scan(data)
        mesh = self._load_scan_mesh(scan)
        if mesh.texture is None:
            raise ApiError(422, f"{self._name(scan.path)}: the scan has no texture image")
        body = self._textures.get(scan.path.resolve(), lambda: encode_png(mesh.texture))
        return Response(200, "image/png", body, {"Cache-Control": "no-cache"})

    def scan_mesh(self, data: dict) -> Response:
        """The scan's mesh as typed arrays (:func:`mesh_arrays`), for the review's 3D view.

        No landmarks: the page maps its current texture points through the texture
        coordinates itself, and picks on the surface back into texture pixels.
        """
        scan = self._scan(data)
        mesh = self._load_scan_mesh(scan)

        def pack():
            arrays, meta = mesh_arrays(mesh)
            meta["path"] = self._name(scan.path)
            return pack_arrays(arrays, _clean(meta))

        body = self._bodies.get(scan.path.resolve(), pack, ("scan",))
        return Response(200, CONTENT_TYPE, body, {"Cache-Control": "no-cache"})

    def _texture_to_mesh(self, mesh: TexturedMesh, points: np.ndarray) -> np.ndarray | None:
        from morphable.landmarks.texture_to_mesh import STATUS_OFF_SURFACE, texture_to_mesh

        if mesh.uv is None:
            return None
        mapped = texture_to_mesh(mesh, Landmarks(points, "image"))
        out = np.array(mapped.landmarks.points, dtype=np.float64)
        out[[s == STATUS_OFF_SURFACE for s in mapped.status]] = np.nan
        return out

    def scan_render(self, data: dict) -> Response:
        """The scan's mesh from an orbit camera, with the given (or saved) landmarks."""
        from morphable.io.landmarks import read_landmarks

        scan = self._scan(data)
        camera = _camera(data)
        mesh = self._load_scan_mesh(scan)
        points = _points(data) if data.get("points") is not None else None
        if points is None:
            pts = self._landmark_files(scan)["pts"]
            if pts.is_file():
                points = read_landmarks(pts).points
        mesh_points = None
        if points is not None and _field(data, "landmarks", bool, True):
            mesh_points = self._texture_to_mesh(mesh, points)
        image = render_view(
            mesh,
            camera,
            wireframe=_field(data, "wireframe", bool, False),
            textured=_field(data, "textured", bool, True),
            landmarks=mesh_points,
            landmark_groups=None if mesh_points is None else point_groups(len(mesh_points)),
        )
        off = 0 if mesh_points is None else int(np.isnan(mesh_points[:, 0]).sum())
        return Response.json({"image": _data_url(image), "n_off_surface": off})

    def save_landmarks(self, data: dict) -> Response:
        """Write the corrected ``.pts``, its ``.manual`` marker and the ``.mesh.csv``."""
        from morphable.io.atomic import atomic_write
        from morphable.io.landmarks import read_landmarks, write_landmarks
        from morphable.landmarks.run import landmark_mesh, write_mesh_landmarks
        from morphable.landmarks.schemes import SCHEME_112_GROUPS

        scan = self._scan(data)
        points = _points(data)
        mesh = self._load_scan_mesh(scan)
        if mesh.texture is None:
            raise ApiError(422, f"{self._name(scan.path)}: the scan has no texture image")
        h, w = mesh.texture.shape[:2]
        files = self._landmark_files(scan)
        if files["pts"].is_file():
            try:
                expected = read_landmarks(files["pts"]).n_points
            except MorphableError:
                expected = None
            if expected is not None and len(points) != expected:
                raise ApiError(400, f"{len(points)} points given; {self._file_name(files['pts'])} "
                                    f"holds {expected}")
        elif len(points) not in (68, 112):
            raise ApiError(400, f"{len(points)} points given; a new file needs 68 or 112")
        inside = (points >= -0.5).all() and (points[:, 0] <= w - 0.5).all() and (
            points[:, 1] <= h - 0.5
        ).all()
        if not inside:
            raise ApiError(400, f"points must lie on the {w} x {h} texture image")
        groups = SCHEME_112_GROUPS if len(points) == 112 else {}
        landmarks = Landmarks(points, "image", groups) if len(points) in (68, 112) else Landmarks(
            points, "image"
        )
        write_landmarks(files["pts"], landmarks)
        stamp = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
        with atomic_write(files["manual"], "w") as handle:
            handle.write(f"corrected by hand in `morphable serve`, {stamp}\n")
        written = [self._file_name(files["pts"]), self._file_name(files["manual"])]
        mesh_note = ""
        if mesh.uv is not None:
            mapping = "barycentric"
            if files["mesh"].is_file():
                with files["mesh"].open(encoding="utf-8") as handle:
                    header = handle.readline().strip().split(",")
                mapping = "nearest" if "vertex" in header else "barycentric"
            try:
                result = landmark_mesh(mesh, mapping=mapping, texture_landmarks=landmarks)
                write_mesh_landmarks(files["mesh"], result)
                written.append(self._file_name(files["mesh"]))
            except (MorphableError, ValueError) as error:
                mesh_note = f"mesh landmarks not updated: {self._relative(str(error))}"
        return Response.json({"written": written, "n_points": len(points), "note": mesh_note})

    # -- meshes -----------------------------------------------------------------------------
    def _walk(self, suffixes: tuple[str, ...]) -> list[Path]:
        found = []
        for folder, dirs, files in os.walk(self.root):
            dirs[:] = sorted(d for d in dirs if not d.startswith("."))
            for name in sorted(files):
                if not name.startswith(".") and Path(name).suffix.lower() in suffixes:
                    found.append(Path(folder) / name)
                    if len(found) >= MAX_LISTED:
                        return found
        return found

    def meshes(self, data: dict) -> Response:
        """Every mesh file under the folder: raw scans, registered faces, others."""
        rows = []
        for path in self._walk(_MESH_SUFFIXES):
            name = self._name(path)
            parts = Path(name).parts
            kind = (
                "truth" if path.stem.endswith(".gt")
                else "registered" if "registered" in parts
                else "reference" if path.stem == "reference"
                else "preview" if "faces" in parts
                else "raw"
            )  # fmt: skip
            rows.append({"path": name, "kind": kind})
        return Response.json({"meshes": rows, "truncated": len(rows) >= MAX_LISTED})

    def _load_mesh(self, path: Path) -> tuple[TexturedMesh, np.ndarray | None, str]:
        from morphable.io import read_mesh
        from morphable.io.images import read_image
        from morphable.io.landmarks import read_landmarks
        from morphable.landmarks.run import read_mesh_landmarks

        def load():
            mesh = read_mesh(path)
            texture_path = getattr(mesh, "texture_path", None)
            if texture_path is not None and not Path(texture_path).resolve().is_relative_to(
                self.root
            ):
                raise PathRefused(f"{self._name(path)}: texture lies outside the served folder")
            if mesh.texture is None and mesh.uv is not None:
                image = _sibling_image(path)
                if image is not None and image.resolve().is_relative_to(self.root):
                    mesh = mesh.with_texture(read_image(image))
            landmarks, source = None, ""
            if mesh.landmarks is not None:
                landmarks, source = mesh.landmarks.points, "mesh file"
            base = path.with_name(path.name[: -len(path.suffix)])
            csv_path = base.with_name(base.name + ".mesh.csv")
            pts_path = base.with_name(base.name + ".pts")
            scan = self._scan_at(path) if self.landmarks is not None else None
            if scan is not None:  # a scan's files are in the landmark folder
                files = self._landmark_files(scan)
                csv_path, pts_path = files["mesh"], files["pts"]
            if landmarks is None and csv_path.is_file():
                landmarks = read_mesh_landmarks(csv_path).points
                source = self._file_name(csv_path)
            if landmarks is None and pts_path.is_file() and mesh.uv is not None:
                landmarks = self._texture_to_mesh(mesh, read_landmarks(pts_path).points)
                source = self._file_name(pts_path)
            if landmarks is None:
                landmarks, source = self._reference_landmarks(path, mesh)
            return mesh, landmarks, source

        return self._meshes.get(path, load, ("mesh",))

    def _scan_at(self, path: Path):
        """The scan of the dataset whose mesh file is ``path`` (resolved), or None."""
        from morphable.errors import DatasetError

        try:
            dataset = self._find_dataset()
        except DatasetError:
            return None
        return next((scan for scan in dataset if scan.path.resolve() == path), None)

    def _reference_landmarks(self, path: Path, mesh: TexturedMesh) -> tuple:
        """Landmarks of a registered face: the reference's landmark vertices.

        ``morphable correspond`` writes ``reference.json`` (with ``landmark_vertices``)
        beside ``reference.ply`` and ``registered/``; every registered face shares the
        reference's vertex order.
        """
        if path.stem == "reference":
            corr = path.parent
        else:
            below = [p for p in path.parents if p.name == "registered" and p != self.root]
            if not below or not below[0].is_relative_to(self.root):
                return None, ""
            corr = below[0].parent
        reference = corr / "reference.json"
        if not reference.is_file() or not reference.resolve().is_relative_to(self.root):
            return None, ""
        try:
            indices = np.asarray(json.loads(reference.read_text())["landmark_vertices"], int)
        except (OSError, ValueError, KeyError, TypeError):
            return None, ""
        if indices.ndim != 1 or not len(indices) or indices.min() < 0:
            return None, ""
        if indices.max() >= mesh.n_points:
            return None, ""
        return mesh.points[indices], self._name(reference)

    def _mesh_path(self, data: dict) -> Path:
        path = self._path(data)
        if path.suffix.lower() not in _MESH_SUFFIXES:
            kinds = ", ".join(_MESH_SUFFIXES)
            raise ApiError(400, f"{self._name(path)}: not a mesh file ({kinds})")
        return path

    def mesh_data(self, data: dict) -> Response:
        """Any mesh under the folder as typed arrays, with its landmarks (:func:`mesh_arrays`).

        Raw scans, registered faces, the reference, model previews and truth alike; the
        landmarks are found as for :meth:`mesh_render` (``meta.landmarks_source``).
        """
        path = self._mesh_path(data)

        def pack():
            mesh, landmarks, source = self._load_mesh(path)
            arrays, meta = mesh_arrays(mesh, landmarks)
            meta.update(path=self._name(path), landmarks_source=source,
                        colours=mesh.colours is not None)  # fmt: skip
            return pack_arrays(arrays, _clean(meta))

        body = self._bodies.get(path, pack, ("mesh",))
        return Response(200, CONTENT_TYPE, body, {"Cache-Control": "no-cache"})

    def mesh_texture(self, data: dict) -> Response:
        """The texture image of any mesh under the folder, as PNG."""
        path = self._mesh_path(data)
        mesh, _, _ = self._load_mesh(path)
        if mesh.texture is None:
            raise ApiError(404, f"{self._name(path)}: the mesh has no texture image")
        body = self._textures.get(path, lambda: encode_png(mesh.texture), ("mesh",))
        return Response(200, "image/png", body, {"Cache-Control": "no-cache"})

    def mesh_render(self, data: dict) -> Response:
        """Any mesh under the folder from an orbit camera, as a PNG (the server's renderer)."""
        path = self._mesh_path(data)
        camera = _camera(data)
        mesh, landmarks, source = self._load_mesh(path)
        show = _field(data, "landmarks", bool, True) and landmarks is not None
        image = render_view(
            mesh,
            camera,
            wireframe=_field(data, "wireframe", bool, False),
            textured=_field(data, "textured", bool, True),
            landmarks=landmarks if show else None,
        )
        return Response.json(
            {
                "image": _data_url(image),
                "n_points": mesh.n_points,
                "n_triangles": len(mesh.triangles),
                "textured": mesh.texture is not None,
                "colours": mesh.colours is not None,
                "landmarks": 0 if landmarks is None else len(landmarks),
                "landmarks_source": source,
            }
        )

    # -- models -----------------------------------------------------------------------------
    def models(self, data: dict) -> Response:
        """Every model file (``.h5``) under the folder."""
        rows = [{"path": self._name(p)} for p in self._walk(_MODEL_SUFFIXES)]
        return Response.json({"models": rows})

    def _read_model(self, path: Path):
        from morphable.model.h5 import read_model_h5

        return self._models.get(path, lambda: read_model_h5(path), ("raw",))

    def _emotion_models(self, path: Path, model) -> tuple[dict, str]:
        from morphable.model.h5 import read_model_h5

        labels = sorted({e for e in model.sample_emotions if e and e != "unknown"})
        if len(labels) < 2:
            why = "no emotion labels" if not labels else f"one emotion label ({labels[0]})"
            return {}, f"the model file has {why}: no emotion directions"
        folder = path.parent
        candidates = sorted(folder.glob("*.h5")) + sorted((folder / "models").glob("*.h5"))
        if folder.name == "models":
            candidates.append(folder.parent / "model.h5")
        means = {}
        for candidate in candidates:
            try:
                real = candidate.resolve(strict=True)
            except OSError:
                continue
            if real == path or not real.is_relative_to(self.root):
                continue
            try:  # read once for the directions, not kept: models can be large
                other = read_model_h5(real)
            except MorphableError:
                continue
            emotions = set(other.sample_emotions)
            if other.n_points != model.n_points or len(emotions) != 1:
                continue
            (emotion,) = emotions
            if emotion in labels and emotion not in means:
                means[emotion] = other
        if not means:
            return {}, (
                f"labels {', '.join(labels)} but no single-emotion models beside the file "
                "(models/<emotion>.h5): no emotion directions"
            )
        reference = means.get("neutral")
        ref_name = "the neutral model's mean" if reference is not None else "this model's mean"

        def coefficients(sub_self, sub_other):
            return sub_self.project(sub_other.mean)

        zero_s = np.zeros(model.shape.n_components)
        ref_s = coefficients(model.shape, reference.shape) if reference is not None else zero_s
        ref_c = None
        if model.colour is not None:
            ref_c = (
                coefficients(model.colour, reference.colour)
                if reference is not None and reference.colour is not None
                else np.zeros(model.colour.n_components)
            )
        directions = {}
        for emotion, other in sorted(means.items()):
            if other is reference:
                continue
            d_s = coefficients(model.shape, other.shape) - ref_s
            d_c = None
            if model.colour is not None and other.colour is not None:
                d_c = coefficients(model.colour, other.colour) - ref_c
            directions[emotion] = (d_s, d_c)
        names = ", ".join(directions) or "none"
        return directions, f"directions ({names}): each emotion model's mean minus {ref_name}"

    def _model(self, data: dict) -> tuple[Path, _LoadedModel]:
        path = self._path(data)
        if path.suffix.lower() not in _MODEL_SUFFIXES:
            raise ApiError(400, f"{self._name(path)}: not a model file (.h5)")

        def load():
            model = self._read_model(path)
            directions, note = self._emotion_models(path, model)
            return _LoadedModel(model, directions, note)

        return path, self._models.get(path, load, ("explorer",))

    def model_info(self, data: dict) -> Response:
        """A model's size, the sliders' sigmas and its emotion directions."""
        path, loaded = self._model(data)
        model = loaded.model
        colour = model.colour
        return Response.json(
            {
                "path": self._name(path),
                "n_points": model.n_points,
                "n_triangles": len(model.triangles),
                "n_samples": model.n_samples,
                "shape_components": model.shape.n_components,
                "colour_components": 0 if colour is None else colour.n_components,
                # one sigma along a unit component over 3N values, as RMS per vertex
                "shape_sigma_mm": model.shape.stddevs[:N_SLIDERS] / np.sqrt(model.n_points),
                "colour_sigma": []
                if colour is None
                else colour.stddevs[:N_SLIDERS] / np.sqrt(model.n_points) * 255.0,
                "sliders": N_SLIDERS,
                "sigma_range": SIGMA_RANGE,
                "emotions": list(loaded.emotions),
                # sigma-unit coefficients of each direction (the page adds w times them)
                "emotion_directions": {
                    name: {"shape": d_s, "colour": d_c}
                    for name, (d_s, d_c) in loaded.emotions.items()
                },
                "emotion_range": EMOTION_RANGE,
                "emotion_note": loaded.emotion_note,
                "landmarks": 0 if model.landmark_indices is None else len(model.landmark_indices),
            }
        )

    def model_data(self, data: dict) -> Response:
        """The model as typed arrays, sent once: the explorer morphs it in the browser.

        Arrays: ``triangles`` (M, 3) uint32; ``shape_mean`` (N, 3) float32 mm;
        ``shape_basis`` (K, N, 3) float32, component ``i`` times its sigma (mm), so the
        face of sigma-unit coefficients ``c`` is ``shape_mean + sum_i c_i shape_basis[i]``
        (:meth:`~morphable.model.model.SubModel.vector`); ``colour_mean`` and
        ``colour_basis`` likewise in RGB [0, 1] (clip to [0, 1] to draw), when the model
        has colour; ``landmark_indices`` (L,) uint32 when it has landmarks. ``K`` is every
        component, or the leading ones whose basis fits :data:`MAX_BASIS_BYTES`
        (``meta.shape_components`` / ``colour_components`` against the model's
        ``shape_total`` / ``colour_total``).

        ``part=mean`` sends all but the two bases, ``part=basis`` only the bases (same
        meta), so that a page draws the mean face before the larger basis has arrived;
        default both.
        """
        from morphable.viz.render import framing_for

        path, loaded = self._model(data)
        model = loaded.model
        part = _field(data, "part", str, "all")
        if part not in _MODEL_PARTS:
            raise ApiError(400, f"part must be one of {', '.join(_MODEL_PARTS)}, got {part!r}")

        def sub_arrays(sub):
            n = model.n_points
            k = min(sub.n_components, MAX_BASIS_BYTES // max(1, n * 3 * 4))
            basis = (sub.basis[:, :k] * sub.stddevs[:k]).T.reshape(k, n, 3)
            return sub.mean.reshape(n, 3).astype(np.float32), basis.astype(np.float32), k

        def pack():
            mean, basis, k_shape = sub_arrays(model.shape)
            arrays = {"triangles": model.triangles.astype(np.uint32), "shape_mean": mean,
                      "shape_basis": basis}  # fmt: skip
            k_colour = 0
            if model.colour is not None:
                arrays["colour_mean"], arrays["colour_basis"], k_colour = sub_arrays(model.colour)
            if model.landmark_indices is not None and len(model.landmark_indices):
                arrays["landmark_indices"] = model.landmark_indices.astype(np.uint32)
            framing = framing_for(model.mean_mesh())
            if part != "all":
                bases = ("shape_basis", "colour_basis")
                arrays = {k: v for k, v in arrays.items() if (k in bases) == (part == "basis")}
            meta = {
                "path": self._name(path),
                "n_points": model.n_points,
                "shape_components": k_shape,
                "shape_total": model.shape.n_components,
                "colour_components": k_colour,
                "colour_total": 0 if model.colour is None else model.colour.n_components,
                "centre": list(framing.centre),
                "radius": framing.radius,
            }
            return pack_arrays(arrays, _clean(meta))

        body = self._bodies.get(path, pack, ("model", part))
        return Response(200, CONTENT_TYPE, body, {"Cache-Control": "no-cache"})

    def _face(self, data: dict) -> tuple[Path, object, np.ndarray, np.ndarray | None]:
        path, loaded = self._model(data)
        model = loaded.model
        alpha = _coefficients(data, "shape", model.shape.n_components)
        beta = None
        if model.colour is not None:
            beta = _coefficients(data, "colour", model.colour.n_components)
        weights = _field(data, "emotions", dict, {})
        for emotion, weight in weights.items():
            if emotion not in loaded.emotions:
                raise ApiError(400, f"the model has no emotion direction {emotion!r}")
            if isinstance(weight, bool) or not isinstance(weight, int | float) or not (
                EMOTION_RANGE[0] <= weight <= EMOTION_RANGE[1]
            ):
                raise ApiError(400, f"emotion weight must be a number in {list(EMOTION_RANGE)}")
            d_s, d_c = loaded.emotions[emotion]
            alpha = alpha + weight * d_s
            if beta is not None and d_c is not None:
                beta = beta + weight * d_c
        return path, model, alpha, beta

    def model_face(self, data: dict) -> Response:
        """Render the face of the given coefficients, with its Mahalanobis distance."""
        _, model, alpha, beta = self._face(data)
        mesh = model.instance(alpha, beta)
        show = _field(data, "landmarks", bool, False) and mesh.landmarks is not None
        image = render_view(
            mesh,
            _camera(data),
            wireframe=_field(data, "wireframe", bool, False),
            textured=_field(data, "textured", bool, True),
            landmarks=mesh.landmarks.points if show else None,
        )
        stats = {}
        for name, c in (("shape", alpha), ("colour", beta)):
            if c is not None:
                d, p = model.mahalanobis(c)
                stats[name] = {"distance": float(d), "probability": float(p), "k": len(c)}
        if beta is not None:
            d, p = model.mahalanobis(np.concatenate([alpha, beta]))
            stats["joint"] = {"distance": float(d), "probability": float(p),
                              "k": len(alpha) + len(beta)}
        return Response.json({"image": _data_url(image), "mahalanobis": stats})

    def model_sample(self, data: dict) -> Response:
        """Random coefficients from the model's Gaussian, within ±3 sigma (thesis 6.5)."""
        from morphable.model.model import BoxRegion

        _, loaded = self._model(data)
        seed = _field(data, "seed", float, None)
        rng = np.random.default_rng(None if seed is None else int(abs(seed)))
        alpha, beta = loaded.model.sample_coefficients(rng, clip=BoxRegion(SIGMA_RANGE))
        return Response.json({"shape": alpha, "colour": beta})

    def model_export(self, data: dict) -> Response:
        """The current face as a PLY or OBJ download (nothing is written under the folder)."""
        from morphable.io import write_mesh

        path, model, alpha, beta = self._face(data)
        kind = _field(data, "format", str, "ply").lower()
        if kind not in ("ply", "obj"):
            raise ApiError(400, f"format must be ply or obj, got {kind!r}")
        mesh = model.instance(alpha, beta)
        with tempfile.TemporaryDirectory(prefix="morphable-serve-") as tmp:
            target = Path(tmp) / f"face.{kind}"
            write_mesh(target, mesh)
            body = target.read_bytes()
        stem = re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem)
        filename = f"{stem}_face.{kind}"
        return Response(
            200,
            "text/plain; charset=utf-8" if kind == "obj" else "application/octet-stream",
            body,
            {"Content-Disposition": f"attachment; filename=\"{filename}\"; "
                                    f"filename*=UTF-8''{quote(filename)}"},
        )

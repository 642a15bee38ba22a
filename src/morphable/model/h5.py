"""Morphable models as statismo / Basel Face Model HDF5 files (format 0.9).

The layout is the one scalismo-faces' ``MoMoIO`` and the BFM 2017/2019 files use, so those
tools read our models and we read theirs; it is documented in ``docs/model-file-format.md``.
Units: millimetres for shape, RGB in [0, 1] for colour. Arrays are float32 on disk (read
back as float64). Writing is atomic; reading is strict and raises
:class:`~morphable.errors.FormatError` naming the file and the problem.
"""

from __future__ import annotations

import datetime
import json
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io.atomic import atomic_write
from morphable.model.model import MorphableModel, SubModel

__all__ = ["write_model_h5", "read_model_h5", "read_model_mean_h5", "ModelMean",
           "BASIS_TOLERANCE"]  # fmt: skip

#: largest ``|B^T B - I|`` entry accepted for a float32 basis read from a file
BASIS_TOLERANCE = 1e-3
_MAJOR, _MINOR = 0, 9
_SHAPE_REPRESENTER = "gravis::MeshShapeRepresenter"
_COLOUR_REPRESENTER = "gravis::MeshColorRepresenter"
_EXPRESSION_REPRESENTER = "gravis::MeshExpressionRepresenter"
_EXTRA = "metadata/morphable"  # our own additions; other tools ignore them


def _string(value: str) -> np.bytes_:
    """Fixed-length ASCII string, as statismo's C++ writer stores strings."""
    return np.bytes_(value.encode("utf-8"))


def _write_submodel(group: h5py.Group, sub: SubModel, name: str, build_time: str) -> None:
    version = group.create_group("version")
    version["majorVersion"] = np.int32(_MAJOR)
    version["minorVersion"] = np.int32(_MINOR)
    model = group.create_group("model")
    model["mean"] = sub.mean.astype(np.float32)
    model["pcaBasis"] = sub.basis.astype(np.float32)
    model["pcaVariance"] = sub.variances.astype(np.float32)
    model["noiseVariance"] = np.array([sub.noise_variance], dtype=np.float32)
    info = group.create_group("modelinfo")
    info["build-time"] = _string(build_time)
    info["scores"] = np.zeros((1, 1), dtype=np.float32)
    rep = group.create_group("representer")
    rep.attrs["name"] = _string(name)
    rep.attrs["datasetType"] = _string("POLYGON_MESH")
    if name == _COLOUR_REPRESENTER:
        rep["colorspace"] = _string("RGB\0")  # statismo stores the C string terminator


def write_model_h5(
    path: str | os.PathLike, model: MorphableModel, *, build_time: str | None = None
) -> None:
    """Write ``model`` as a statismo 0.9 / BFM-layout HDF5 file, atomically.

    Parameters
    ----------
    path : path-like
        Destination (conventionally ``.h5``).
    model : MorphableModel
        Written in float32. Shape-only models have no ``/color`` group (scalismo-faces
        needs one; BFM tooling reading shape only does not).
    build_time : str, optional
        Stored in ``modelinfo/build-time``; default: now, ISO 8601 UTC. It is the only
        part that differs between two writes of the same model, so pass a fixed value
        for byte-identical, reproducible files (no HDF5 timestamps are stored).
    """
    if build_time is None:
        build_time = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    path = Path(path)
    points = model.shape.mean.reshape(-1, 3)
    # the file is built in memory (HDF5 "core" driver, faster than h5py through a Python
    # file object: docs/benchmarks.md) and its image written in one piece through atomic_write
    with h5py.File(
        f"{path.name}.in-memory", "w", driver="core", backing_store=False, track_order=True
    ) as f:
        version = f.create_group("version")
        version["majorVersion"] = np.int32(_MAJOR)
        version["minorVersion"] = np.int32(_MINOR)
        catalog = f.create_group("catalog")
        entries = [
            ("MorphableModel", "CUSTOM_MODEL", "/"),
            ("MorphableModel.shape", "POLYGON_MESH_MODEL", "/shape"),
        ]
        if model.colour is not None:
            entries.append(("MorphableModel.color", "POLYGON_MESH_DATA_MODEL", "/color"))
        if model.expression is not None:  # as scalismo-faces writes a MoMoExpress
            entries.append(
                ("MorphableModel.expression", "POLYGON_MESH_DATA_MODEL", "/expression")
            )
        for entry, kind, where in entries:
            g = catalog.create_group(entry)
            g["modelType"] = _string(kind)
            g["modelPath"] = _string(where)
        parts = [("shape", model.shape, _SHAPE_REPRESENTER)]
        if model.colour is not None:
            parts.append(("color", model.colour, _COLOUR_REPRESENTER))
        if model.expression is not None:
            parts.append(("expression", model.expression, _EXPRESSION_REPRESENTER))
        for group_name, sub, rep_name in parts:
            group = f.create_group(group_name)
            _write_submodel(group, sub, rep_name, build_time)
            rep = group["representer"]
            rep["points"] = points.T.astype(np.float32)  # (3, N)
            rep["cells"] = model.triangles.T.astype(np.int32)  # (3, M)
        meta = f.create_group("metadata")
        landmarks = meta.create_group("landmarks")
        entries_json = []
        if model.landmark_indices is not None:
            for name, index in zip(model.landmark_names, model.landmark_indices, strict=True):
                entries_json.append({"id": name, "coordinates": points[index].tolist()})
        landmarks["json"] = _string(json.dumps(entries_json))
        extra = f.create_group(_EXTRA)
        info = {
            "n_samples": model.n_samples,
            "sample_ids": list(model.sample_ids),
            "sample_subjects": list(model.sample_subjects),
            "sample_emotions": list(model.sample_emotions),
            "landmark_vertex_indices": None
            if model.landmark_indices is None
            else model.landmark_indices.tolist(),
        }
        if model.expression is not None:
            info["expression_alignment"] = model.expression_alignment
        if model.blendshapes is not None:
            info["blendshape_names"] = list(model.blendshape_names)
            # (B, 3N), vertex-interleaved like every model vector, mm
            extra["expressionBlendshapes"] = model.blendshapes.reshape(
                len(model.blendshapes), -1
            ).astype(np.float32)
        extra["json"] = _string(json.dumps(info))
        for group_name, sub, _ in parts:
            if sub.tangent_normal is not None:
                extra[f"{group_name}TangentNormal"] = sub.tangent_normal  # float64: exact
        f.flush()
        image = f.id.get_file_image()
    with atomic_write(path, "wb") as handle:
        handle.write(image)


# -- reading ---------------------------------------------------------------------------------
def _read_string(path: Path, obj) -> str:
    value = obj[()] if isinstance(obj, h5py.Dataset) else obj
    if isinstance(value, np.ndarray):
        value = value.reshape(-1)[0] if value.size else b""
    if isinstance(value, bytes | np.bytes_):
        value = bytes(value).decode("utf-8", errors="replace")
    if not isinstance(value, str):
        raise FormatError(path, f"expected a string, found {type(value).__name__}")
    return value.rstrip("\0")


def _dataset(path: Path, f: h5py.File, name: str, *, ndim: int) -> np.ndarray:
    if name not in f or not isinstance(f[name], h5py.Dataset):
        raise FormatError(path, f"missing dataset /{name}")
    data = f[name][()]
    data = np.asarray(data)
    if data.dtype.kind not in "fiu":
        raise FormatError(path, f"/{name} must be numeric, found dtype {data.dtype}")
    if data.ndim != ndim:
        raise FormatError(path, f"/{name} must be {ndim}-dimensional, found shape {data.shape}")
    if data.dtype.kind == "f" and not np.isfinite(data).all():
        raise FormatError(path, f"/{name} holds NaN or inf")
    return data


def _version(path: Path, f: h5py.File, prefix: str) -> tuple[int, int]:
    major = f.get(f"{prefix}version/majorVersion")
    minor = f.get(f"{prefix}version/minorVersion")
    if major is None or minor is None:
        return (0, 8) if prefix else (_MAJOR, _MINOR)  # statismo's default for old files
    return int(np.asarray(major[()]).reshape(-1)[0]), int(np.asarray(minor[()]).reshape(-1)[0])


def _group_mean(path: Path, f: h5py.File, group: str) -> tuple[np.ndarray, tuple[int, int]]:
    """A statismo group's mean ((3N,) float64) and version, after checking both."""
    if group not in f:
        raise FormatError(path, f"missing group /{group}")
    major, minor = _version(path, f, f"{group}/")
    if (major, minor) not in ((0, 8), (0, 9)) and major != 1:
        raise FormatError(path, f"/{group}: unsupported statismo version {major}.{minor}")
    return _dataset(path, f, f"{group}/model/mean", ndim=1).astype(np.float64), (major, minor)


def _checked_cells(
    path: Path, group: str, cells: np.ndarray, mean: np.ndarray, basis_shape: tuple, n: int
) -> np.ndarray:
    """(3, M) int64 ``cells`` of a group of ``n`` points, after checking them, the mean's
    length and the basis's rows against ``n``."""
    if cells.shape[0] != 3:
        raise FormatError(path, f"/{group}/representer/cells must be (3, M), found {cells.shape}")
    if cells.dtype.kind not in "iu":
        raise FormatError(path, f"/{group}/representer/cells must hold integers")
    if mean.shape != (3 * n,):
        raise FormatError(path, f"/{group}/model/mean must have {3 * n} values, found {mean.size}")
    if basis_shape[0] != 3 * n:
        raise FormatError(
            path, f"/{group}/model/pcaBasis must be ({3 * n}, K), found {tuple(basis_shape)}"
        )
    cells = cells.astype(np.int64)
    if cells.size and (cells.min() < 0 or cells.max() >= n):
        raise FormatError(
            path, f"/{group}/representer/cells: vertex index out of range ({n} points)"
        )
    return cells


def _read_submodel(path: Path, f: h5py.File, group: str) -> tuple[SubModel, np.ndarray, np.ndarray]:
    mean, (major, minor) = _group_mean(path, f, group)
    basis = _dataset(path, f, f"{group}/model/pcaBasis", ndim=2).astype(np.float64)
    variances = _dataset(path, f, f"{group}/model/pcaVariance", ndim=1).astype(np.float64)
    noise = _dataset(path, f, f"{group}/model/noiseVariance", ndim=1).astype(np.float64)
    points = _dataset(path, f, f"{group}/representer/points", ndim=2).astype(np.float64)
    cells = _dataset(path, f, f"{group}/representer/cells", ndim=2)
    if points.shape[0] != 3:
        raise FormatError(path, f"/{group}/representer/points must be (3, N), found {points.shape}")
    n = points.shape[1]
    cells = _checked_cells(path, group, cells, mean, basis.shape, n)
    k = basis.shape[1]
    if variances.shape != (k,):
        raise FormatError(
            path, f"/{group}/model/pcaVariance must have {k} values, found {variances.size}"
        )
    if np.any(variances < 0):
        raise FormatError(path, f"/{group}/model/pcaVariance holds negative variances")
    if noise.size != 1 or noise[0] < 0:
        raise FormatError(path, f"/{group}/model/noiseVariance must be one value >= 0")
    if (major, minor) == (0, 8):  # old statismo: columns are U sqrt(lambda)
        norms = np.linalg.norm(basis, axis=0)
        basis = basis / np.where(norms > 0, norms, 1.0)
    error = float(np.abs(basis.T @ basis - np.eye(k)).max()) if k else 0.0
    if error > BASIS_TOLERANCE:
        raise FormatError(
            path, f"/{group}/model/pcaBasis is not orthonormal (|B^T B - I| = {error:.3g})"
        )
    if k:  # re-orthonormalise the float32 columns so the in-memory model is exact
        q, r = np.linalg.qr(basis)
        basis = q * np.sign(np.diag(r))
    normal_name = f"{_EXTRA}/{group}TangentNormal"
    normal = None
    if normal_name in f:
        normal = _dataset(path, f, normal_name, ndim=1).astype(np.float64)
        if normal.shape != (3 * n,):
            raise FormatError(path, f"/{normal_name} must have {3 * n} values")
    sub = SubModel(mean, basis, variances, float(noise[0]), normal)
    return sub, points.T, cells.T


def _read_info(path: Path, f: h5py.File) -> dict:
    """Our metadata (``/metadata/morphable/json``), or {} where the file has none."""
    if f"{_EXTRA}/json" not in f:
        return {}
    try:
        return json.loads(_read_string(path, f[f"{_EXTRA}/json"]))
    except json.JSONDecodeError as error:
        raise FormatError(path, f"/{_EXTRA}/json is not JSON ({error})") from None


def _read_landmarks(path: Path, f: h5py.File, info: dict, shape_mean: np.ndarray):
    """``(indices (L,) int64 or None, names)``: our vertex indices where stored, else the
    landmark list's coordinates snapped to the nearest vertex of ``shape_mean`` (3N,)."""
    indices, names = None, ()
    if "metadata/landmarks/json" not in f:
        return indices, names
    try:
        entries = json.loads(_read_string(path, f["metadata/landmarks/json"]) or "[]")
        names = tuple(str(e["id"]) for e in entries)
        coords = np.array([e["coordinates"] for e in entries], dtype=np.float64)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise FormatError(
            path, f"/metadata/landmarks/json: bad landmark list ({error})"
        ) from None
    stored = info.get("landmark_vertex_indices")
    if stored is not None and len(stored) == len(names):
        indices = np.asarray(stored, dtype=np.int64)
    elif names:
        if coords.shape != (len(names), 3):
            raise FormatError(path, "/metadata/landmarks/json: coordinates must be 3D")
        mean_points = shape_mean.reshape(-1, 3)
        d = ((coords[:, None, :] - mean_points[None]) ** 2).sum(axis=2)
        indices = np.argmin(d, axis=1)
    return indices, names


def _open_h5(path: Path) -> h5py.File:
    """The model file at ``path``, open for reading; FormatError naming it otherwise."""
    if not path.is_file():
        raise FormatError(path, "no such file" if not path.exists() else "not a file")
    try:
        return h5py.File(path, "r")
    except OSError as error:
        raise FormatError(path, f"not an HDF5 file ({error})") from None


def read_model_h5(path: str | os.PathLike) -> MorphableModel:
    """Read a statismo / BFM-layout morphable model file.

    Reads ``/shape`` and, where present, ``/color`` and ``/expression`` (BFM 2017's
    expression model: offsets from the neutral face, mm) with our named blendshapes
    (``/metadata/morphable/expressionBlendshapes``). Landmarks come from our vertex indices
    where the file has them,
    else from ``/metadata/landmarks/json`` snapped to the nearest mean-shape vertex.

    Raises
    ------
    FormatError
        Missing dataset or group, wrong shapes, non-orthonormal basis (beyond
        :data:`BASIS_TOLERANCE`), a file that is not HDF5.
    """
    path = Path(path)
    with _open_h5(path) as f:
        shape, points, cells = _read_submodel(path, f, "shape")
        colour = None
        if "color" in f:
            colour, colour_points, _ = _read_submodel(path, f, "color")
            if colour_points.shape != points.shape:
                raise FormatError(path, "/color and /shape representers differ in point count")
        expression = None
        if "expression" in f:
            expression, expression_points, _ = _read_submodel(path, f, "expression")
            if expression_points.shape != points.shape:
                raise FormatError(
                    path, "/expression and /shape representers differ in point count"
                )
        info = _read_info(path, f)
        indices, names = _read_landmarks(path, f, info, shape.mean)
        blendshapes, blendshape_names = _read_blendshapes(path, f, info, points.size, expression)
        try:
            return MorphableModel(
                shape=shape,
                colour=colour,
                triangles=cells,
                landmark_indices=indices,
                landmark_names=names if indices is not None else (),
                sample_ids=tuple(info.get("sample_ids", ())),
                sample_subjects=tuple(info.get("sample_subjects", ())),
                sample_emotions=tuple(info.get("sample_emotions", ())),
                n_samples=int(info.get("n_samples", 0)),
                expression=expression,
                blendshape_names=blendshape_names,
                blendshapes=blendshapes,
                expression_alignment=str(info.get("expression_alignment", "none"))
                if expression is not None
                else "none",
            )
        except ValueError as error:
            raise FormatError(path, str(error)) from None


@dataclass(frozen=True, eq=False)
class ModelMean:
    """A model file's mean face, read without its bases (:func:`read_model_mean_h5`).

    Attributes
    ----------
    shape_mean : (N, 3) float64
        The mean shape, mm (the values of :attr:`SubModel.mean` of ``read_model_h5``).
    colour_mean : (N, 3) float64 or None
        The mean colour, RGB in [0, 1] as stored (not clipped); None for shape-only models.
    triangles : (M, 3) int64
    landmark_indices : (L,) int64 or None
        As :attr:`MorphableModel.landmark_indices` of ``read_model_h5``.
    shape_components, colour_components : int
        Columns of the stored bases (0 without colour).
    expression_mean : (N, 3) float64 or None
        The expression model's mean offset from the neutral face, mm (``/expression``);
        None for a model without one.
    expression_components : int
        Columns of the expression basis (0 without one).
    blendshape_names : tuple of str
    blendshapes : (B, N, 3) float64 or None
        The named blendshapes (offsets from the neutral face, mm), as ``read_model_h5``.
    """

    shape_mean: np.ndarray
    colour_mean: np.ndarray | None
    triangles: np.ndarray
    landmark_indices: np.ndarray | None
    shape_components: int
    colour_components: int
    expression_mean: np.ndarray | None = None
    expression_components: int = 0
    blendshape_names: tuple[str, ...] = ()
    blendshapes: np.ndarray | None = None

    @property
    def n_points(self) -> int:
        return len(self.shape_mean)

    def mesh(self) -> TexturedMesh:
        """The mean shape as a mesh (no colour), for
        :func:`~morphable.viz.render.framing_for`."""
        return TexturedMesh(self.shape_mean, self.triangles)


def _read_mean(path: Path, f: h5py.File, group: str) -> tuple[np.ndarray, int, np.ndarray, int]:
    """``(mean (3N,) float64, K, cells (3, M), N)`` of a sub-model, its basis left unread.

    The checks of :func:`_read_submodel` that do not need the basis's values.
    """
    mean, _ = _group_mean(path, f, group)
    shapes = {}
    for name in ("model/pcaBasis", "representer/points"):
        node = f.get(f"{group}/{name}")
        if not isinstance(node, h5py.Dataset):
            raise FormatError(path, f"missing dataset /{group}/{name}")
        if node.dtype.kind not in "fiu" or node.ndim != 2:
            raise FormatError(path, f"/{group}/{name} must be a 2-dimensional numeric array")
        shapes[name] = node.shape
    if shapes["representer/points"][0] != 3:
        raise FormatError(path, f"/{group}/representer/points must be (3, N), "
                          f"found {shapes['representer/points']}")  # fmt: skip
    n = shapes["representer/points"][1]
    cells = _dataset(path, f, f"{group}/representer/cells", ndim=2)
    cells = _checked_cells(path, group, cells, mean, shapes["model/pcaBasis"], n)
    return mean, shapes["model/pcaBasis"][1], cells, n


def _read_blendshapes(
    path: Path, f: h5py.File, info: dict, size: int, expression
) -> tuple[np.ndarray | None, tuple[str, ...]]:
    """``(blendshapes (B, N, 3) or None, names)``: ours, stored beside an expression part
    (``size`` = 3N values each)."""
    name = f"{_EXTRA}/expressionBlendshapes"
    if name not in f or expression is None:
        return None, ()
    flat = _dataset(path, f, name, ndim=2).astype(np.float64)
    names = tuple(str(v) for v in info.get("blendshape_names", ()))
    if flat.shape[1] != size or len(names) != len(flat):
        raise FormatError(
            path,
            f"/{name} must be ({len(names)}, {size}) for the blendshape names stored, "
            f"found {flat.shape}",
        )
    return flat.reshape(len(flat), -1, 3), names


def read_model_mean_h5(path: str | os.PathLike) -> ModelMean:
    """The mean face of a model file (:func:`read_model_h5`'s layout), without its bases.

    Reads the shape and colour means (and the expression model's mean and the named
    blendshapes, where the file has them), the triangles and the landmarks, and of each
    basis only its size: about a tenth of a 20 + 20 component model's bytes, and none of the
    basis checks and re-orthonormalisation of :func:`read_model_h5` (whose means,
    triangles and landmark indices these equal). For a first view of a model (the
    model explorer draws the mean face while the bases are on their way); a file whose
    basis :func:`read_model_h5` refuses is not refused here.

    Raises
    ------
    FormatError
        Missing dataset or group, wrong shapes, bad landmarks, a file that is not HDF5.
    """
    path = Path(path)
    with _open_h5(path) as f:
        shape_mean, k_shape, cells, n = _read_mean(path, f, "shape")
        colour_mean, k_colour = None, 0
        if "color" in f:
            colour_mean, k_colour, _, n_colour = _read_mean(path, f, "color")
            if n_colour != n:
                raise FormatError(path, "/color and /shape representers differ in point count")
        expression_mean, k_expression = None, 0
        if "expression" in f:
            expression_mean, k_expression, _, n_expression = _read_mean(path, f, "expression")
            if n_expression != n:
                raise FormatError(
                    path, "/expression and /shape representers differ in point count"
                )
        info = _read_info(path, f)
        indices, _ = _read_landmarks(path, f, info, shape_mean)
        blendshapes, blendshape_names = _read_blendshapes(path, f, info, 3 * n, expression_mean)
    if indices is not None:
        indices = np.asarray(indices)
        if indices.size and not np.issubdtype(indices.dtype, np.integer):
            raise FormatError(path, "landmark_indices must hold integers")
        indices = indices.astype(np.int64)
        if indices.ndim != 1 or (indices.size and (indices.min() < 0 or indices.max() >= n)):
            raise FormatError(path, f"landmark_indices must be (L,) vertex indices in [0, {n})")
    return ModelMean(
        shape_mean=shape_mean.reshape(n, 3),
        colour_mean=None if colour_mean is None else colour_mean.reshape(n, 3),
        triangles=cells.T,
        landmark_indices=indices,
        shape_components=int(k_shape),
        colour_components=int(k_colour),
        expression_mean=None if expression_mean is None else expression_mean.reshape(n, 3),
        expression_components=int(k_expression),
        blendshape_names=blendshape_names,
        blendshapes=blendshapes,
    )

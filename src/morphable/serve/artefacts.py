"""Every file of another stage that ``morphable serve`` reads or marks: one function each.

The server shows what the pipeline wrote; it owns none of those files. Each artefact is
read here, and only here, so that switching to the owning stage's reader is an edit of
one function:

Landmark stage (``landmarks/run.py``, ``landmarks/qa.py``)
    :func:`qa_report_path`, :func:`read_qa_order`: ``landmarks_qa.csv``, worst first;
    :func:`landmark_files_beside`: the ``.mesh.csv`` and ``.pts`` beside any mesh;
    :func:`mesh_landmarks_mapping`: the mapping a ``<scan>.mesh.csv`` was made with;
    :func:`mark_manual`: the ``<scan>.pts.manual`` hand-correction marker.
Correspondence and build (``morphable correspond``, ``morphable build``)
    :func:`is_stage_output`: ``correspond.json`` / ``build.json``, a folder of outputs;
    :func:`mesh_kind`: how a mesh came about (registered, reference, preview, truth);
    :func:`correspondence_folder`, :func:`reference_record`,
    :func:`read_reference_landmarks`: ``reference.json`` and its ``landmark_vertices``;
    :func:`emotion_model_files`: ``model.h5`` and ``models/<emotion>.h5``.

Readers here return None (or raise ``ValueError``) for an unreadable file; the server
then shows the reason and goes on.
"""

from __future__ import annotations

import datetime
from pathlib import Path, PurePosixPath

import numpy as np

from morphable.correspond.folder import (
    CorrespondFolder,
    find_correspond_folder,
    is_correspond_folder,
    read_reference,
)
from morphable.errors import MorphableError
from morphable.landmarks.qa import QA_CSV, read_qa_report
from morphable.model.build_files import BUILD_JSON

__all__ = [
    "correspondence_folder",
    "emotion_model_files",
    "is_stage_output",
    "landmark_files_beside",
    "mark_manual",
    "mesh_kind",
    "mesh_landmarks_mapping",
    "qa_report_path",
    "read_qa_order",
    "read_reference_landmarks",
    "reference_record",
]



# -- landmark stage ------------------------------------------------------------------------
def qa_report_path(folder: Path) -> Path:
    """The landmark QA report ``morphable landmark`` writes in ``folder``."""
    return folder / QA_CSV


def read_qa_order(path: Path) -> list[dict]:
    """The rows of a ``landmarks_qa.csv``, in file order (worst first).

    Returns
    -------
    list of dict
        ``{"id": scan id (relative to the landmarked folder), "flagged": bool,
        "reasons": list of str}`` per row.

    Raises
    ------
    ValueError
        :class:`~morphable.errors.FormatError` from
        :func:`~morphable.landmarks.qa.read_qa_report`: unreadable, or a required column
        missing or of the wrong kind (the message says which).
    """
    return [
        {"id": e.scan_id, "flagged": e.flagged, "reasons": list(e.reasons)}
        for e in read_qa_report(path)  # FormatError is a ValueError
    ]


def landmark_files_beside(path: Path) -> tuple[Path, Path]:
    """The ``.mesh.csv`` and ``.pts`` landmark files beside any mesh file ``path``.

    ``<stem>.mesh.csv`` and ``<stem>.pts``, where ``morphable landmark`` writes them for
    a scan without ``--out`` (a scan's own are :func:`morphable.landmarks.run.landmark_paths`).
    """
    base = path.with_name(path.name[: -len(path.suffix)])
    return base.with_name(base.name + ".mesh.csv"), base.with_name(base.name + ".pts")


def mesh_landmarks_mapping(path: Path) -> str:
    """How the ``.mesh.csv`` at ``path`` mapped texture points onto the mesh.

    ``"nearest"`` when it has a ``vertex`` column (nearest-vertex landmarks),
    ``"barycentric"`` otherwise and when there is no such file.
    """
    if not path.is_file():
        return "barycentric"
    with path.open(encoding="utf-8") as handle:
        header = handle.readline().strip().split(",")
    return "nearest" if "vertex" in header else "barycentric"


def mark_manual(path: Path) -> None:
    """Write the hand-correction marker ``path`` (``<scan>.pts.manual``), atomically.

    ``morphable landmark`` never overwrites a ``.pts`` that has one.
    """
    from morphable.io.atomic import atomic_write

    stamp = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    with atomic_write(path, "w") as handle:
        handle.write(f"corrected by hand in `morphable serve`, {stamp}\n")


# -- correspondence and build --------------------------------------------------------------
def is_stage_output(folder: Path) -> bool:
    """True when ``folder`` holds ``morphable correspond`` or ``build`` outputs (its record)."""
    return is_correspond_folder(folder) or (folder / BUILD_JSON).is_file()


def mesh_kind(name: str) -> str:
    """What the mesh file ``name`` (``/``-separated, under the served folder) is.

    ``"truth"`` (synthetic ground truth, ``*.gt.*``), ``"registered"`` (a face of
    ``morphable correspond``, under ``registered/``), ``"reference"``, ``"preview"``
    (model faces of ``morphable build``, under ``faces/``) or ``"raw"``.
    """
    path = PurePosixPath(name)
    parts = path.parts
    return (
        "truth" if path.stem.endswith(".gt")
        else "registered" if "registered" in parts
        else "reference" if path.stem == "reference"
        else "preview" if "faces" in parts
        else "raw"
    )  # fmt: skip


def correspondence_folder(path: Path, root: Path) -> Path | None:
    """The ``morphable correspond`` output folder of a reference or registered mesh.

    ``reference.*`` lies in it, registered faces under its ``registered/``
    (:func:`~morphable.correspond.folder.find_correspond_folder`); None for any other
    mesh, or a folder outside ``root``.
    """
    found = find_correspond_folder(path)
    if found is None or path.stem == "reference":
        return None if found is None else found.root
    registered = found.registered_dir
    if registered == root or not registered.is_relative_to(root):
        return None
    return found.root


def reference_record(folder: Path) -> Path:
    """The reference's record (``reference.json``) in a correspondence folder."""
    return CorrespondFolder(folder).reference_json


def read_reference_landmarks(record: Path) -> np.ndarray | None:
    """The reference's landmark vertex indices, ``(l,)`` int, or None when unreadable.

    Every registered face shares the reference's vertex order, so these are its
    landmarks too. None also for an empty list or a negative index.
    """
    try:
        indices = read_reference(CorrespondFolder(record.parent)).landmark_vertices
    except MorphableError:
        return None
    if not len(indices) or indices.min() < 0:
        return None
    return indices


def emotion_model_files(path: Path) -> list[Path]:
    """The model files that may be single-emotion models of the model file ``path``.

    ``morphable build`` writes ``model.h5`` and ``models/<emotion>.h5``: the ``.h5``
    files beside ``path`` and in ``models/`` below it, sorted, and ``../model.h5`` for a
    file in a ``models`` folder. ``path`` itself may be among them.
    """
    folder = path.parent
    candidates = sorted(folder.glob("*.h5")) + sorted((folder / "models").glob("*.h5"))
    if folder.name == "models":
        candidates.append(folder.parent / "model.h5")
    return candidates

"""``morphable export``: a model file (.h5) in another tool's format.

One table, :data:`EXPORT_FORMATS`, answers "which formats?": each entry names the
default destination beside the model and the writer of
:mod:`morphable.model.export` it calls.

* ``eos`` — eos's cereal ``.bin`` (shape and colour; needs ``pip install eos-py``).
* ``lsfm`` — LSFM's MATLAB ``.mat`` of the shape model, and of the colour model beside it
  (``<name>_colour.mat``) when the model has one.
* ``ply`` — the mean face and the ``±3 sigma`` faces of the leading components
  (thesis eq. 7.1) as coloured PLY meshes in a folder.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from morphable.errors import MorphableError
from morphable.model.export import write_eos_model, write_lsfm_mat, write_mean_and_extremes
from morphable.model.h5 import read_model_h5
from morphable.model.model import MorphableModel

__all__ = ["EXPORT_FORMATS", "ExportFormat", "export_model"]


def _eos(model: MorphableModel, out: Path, n_components: int) -> list[Path]:
    write_eos_model(out, model)
    return [out]


def _lsfm(model: MorphableModel, out: Path, n_components: int) -> list[Path]:
    write_lsfm_mat(out, model, part="shape")
    written = [out]
    if model.colour is not None:
        colour = out.with_name(f"{out.stem}_colour{out.suffix}")
        write_lsfm_mat(colour, model, part="colour")
        written.append(colour)
    return written


def _ply(model: MorphableModel, out: Path, n_components: int) -> list[Path]:
    return write_mean_and_extremes(out, model, n_components=n_components)


@dataclass(frozen=True)
class ExportFormat:
    """One export format.

    Attributes
    ----------
    suffix : str
        Default destination: ``<model stem><suffix>`` beside the model (a folder for
        ``ply``).
    write : callable
        ``write(model, out, n_components) -> list of Path`` (the files written).
    folder : bool
        Whether the destination is a folder.
    """

    suffix: str
    write: Callable[[MorphableModel, Path, int], list[Path]]
    folder: bool = False


#: format name -> how it is written
EXPORT_FORMATS: dict[str, ExportFormat] = {
    "eos": ExportFormat(".bin", _eos),
    "lsfm": ExportFormat("_lsfm.mat", _lsfm),
    "ply": ExportFormat("_ply", _ply, folder=True),
}


def export_model(
    model_path: str | os.PathLike,
    format: str,
    out: str | os.PathLike | None = None,
    *,
    n_components: int = 3,
) -> list[Path]:
    """Write the model at ``model_path`` in ``format`` (:data:`EXPORT_FORMATS`).

    Parameters
    ----------
    model_path : path-like
        A model file (.h5, :func:`~morphable.model.h5.read_model_h5`).
    format : {"eos", "lsfm", "ply"}
    out : path-like, optional
        Destination file (a folder for ``ply``); default beside the model, named by the
        format's suffix (``model.bin``, ``model_lsfm.mat``, ``model_ply/``).
    n_components : int
        ``ply`` only: the leading components drawn at ``±3 sigma``.

    Returns
    -------
    list of Path
        The files written, each atomically.

    Raises
    ------
    MorphableError
        Unknown format, unreadable model, a destination that is a folder where a file is
        written (or the reverse), or eos missing for ``eos``.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import numpy as np
    >>> from morphable.model.h5 import write_model_h5
    >>> from morphable.model import build_model
    >>> rng = np.random.default_rng(0)
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> write_model_h5(folder / "m.h5", build_model(rng.normal(size=(5, 4, 3)), None,
    ...                [[0, 1, 2]], tangent=False))
    >>> [p.name for p in export_model(folder / "m.h5", "lsfm")]
    ['m_lsfm.mat']
    """
    if format not in EXPORT_FORMATS:
        names = ", ".join(EXPORT_FORMATS)
        raise MorphableError(f"--format must be one of {names}, got {format!r}")
    if n_components < 0:
        raise MorphableError(f"--components must be >= 0, got {n_components}")
    kind = EXPORT_FORMATS[format]
    model_path = Path(model_path)
    target = Path(out) if out is not None else model_path.with_name(model_path.stem + kind.suffix)
    if not kind.folder and target.is_dir():
        raise MorphableError(f"{target}: is a folder; give the file to write (-o FILE)")
    if kind.folder and target.exists() and not target.is_dir():
        raise MorphableError(f"{target}: is a file; {format} writes a folder of meshes")
    model = read_model_h5(model_path)
    return kind.write(model, target, n_components)

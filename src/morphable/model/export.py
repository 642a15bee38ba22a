"""Export of morphable models to other tools' formats, and preview meshes.

* :func:`write_lsfm_mat` — the MATLAB ``.mat`` layout of LSFM (Booth et al.), which
  menpo3d's ``lsfm_model_importer`` reads: ``mean`` (1, 3N), ``components`` (3N, K)
  (orthonormal columns; the importer transposes them), ``eigenvalues`` (1, K),
  ``n_training_samples``, ``trilist`` (M, 3) 0-based.
* :func:`write_eos_model` — eos's cereal ``.bin`` through the ``eos-py`` bindings
  (``eos.morphablemodel.PcaModel`` / ``MorphableModel`` / ``save_model``), with the
  expression PCA model where the model has one.
* :func:`write_eos_blendshapes` — the named blendshapes as an eos blendshapes ``.bin``
  (``eos.morphablemodel.Blendshape`` / ``save_blendshapes``).
* :func:`write_blendshape_meshes` — one mesh per named blendshape (the mean identity face
  showing it), PLY or OBJ.
* :func:`write_mean_and_extremes` — the mean face and ``mean ± 3 sigma_i P_i`` faces of
  thesis eq. 7.1 as coloured PLY meshes.

Every file is written atomically.
"""

from __future__ import annotations

import importlib
import os
import re
import tempfile
from pathlib import Path

import numpy as np
from scipy import io as sio

from morphable.errors import MorphableError
from morphable.io import write_mesh
from morphable.io.atomic import atomic_write
from morphable.model.model import MorphableModel, SubModel

__all__ = [
    "write_blendshape_meshes",
    "write_eos_blendshapes",
    "write_eos_model",
    "write_lsfm_mat",
    "write_mean_and_extremes",
]

#: the thesis's extreme faces (eq. 7.1)
EXTREME_SIGMA = 3.0


def write_lsfm_mat(
    path: str | os.PathLike, model: MorphableModel, *, part: str = "shape"
) -> None:
    """Write one sub-model in LSFM's ``.mat`` layout (float64, MATLAB 5 format).

    Parameters
    ----------
    path : path-like
        Destination ``.mat`` file.
    model : MorphableModel
    part : {"shape", "colour"}
        Which sub-model (LSFM itself is shape-only; the colour model uses the same fields).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from scipy.io import loadmat
    >>> from morphable.model import build_model
    >>> rng = np.random.default_rng(0)
    >>> m = build_model(rng.normal(size=(5, 4, 3)) + 9, None, [[0, 1, 2]], tangent=False)
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "lsfm.mat"
    >>> write_lsfm_mat(out, m)
    >>> loadmat(out)["components"].shape
    (12, 4)
    """
    sub = _part(model, part)
    content = {
        "mean": sub.mean.reshape(1, -1),
        "components": sub.basis,
        "eigenvalues": sub.variances.reshape(1, -1),
        "n_training_samples": np.array([[model.n_samples]], dtype=np.float64),
        "trilist": model.triangles.astype(np.float64),
    }
    with atomic_write(path, "wb") as handle:
        sio.savemat(handle, content, do_compression=True, oned_as="row")


def _part(model: MorphableModel, part: str) -> SubModel:
    if part == "shape":
        return model.shape
    if part == "colour":
        if model.colour is None:
            raise MorphableError("the model has no colour sub-model to export")
        return model.colour
    raise ValueError(f"part must be 'shape' or 'colour', got {part!r}")


def _eos():
    try:
        return importlib.import_module("eos")
    except ImportError:
        raise MorphableError(
            "writing an eos model needs the eos Python bindings: pip install eos-py"
        ) from None


def write_eos_model(path: str | os.PathLike, model: MorphableModel) -> None:
    """Write ``model`` as an eos ``.bin`` (cereal) file via ``eos-py``.

    Shape and colour become ``eos.morphablemodel.PcaModel(mean, orthonormal_pca_basis,
    eigenvalues, triangle_list)`` (float32), combined in ``MorphableModel`` and saved with
    ``save_model``. A shape-only model gets an empty colour model. A model with an
    expression part gets it as eos's expression ``PcaModel`` (eos then draws
    ``shape(c_s) + expression(c_e)``, the expression mean included, as our
    :meth:`~morphable.model.model.MorphableModel.instance`); eos holds either an
    expression PCA model or blendshapes, so the named blendshapes go to their own file
    (:func:`write_eos_blendshapes`).

    Raises
    ------
    MorphableError
        When ``eos`` is not importable (``pip install eos-py``).
    """
    eos = _eos()
    mm = eos.morphablemodel
    triangles = model.triangles.astype(np.int32).tolist()

    def pca(sub: SubModel):
        return mm.PcaModel(
            sub.mean.astype(np.float32),
            sub.basis.astype(np.float32),
            sub.variances.astype(np.float32),
            triangles,
        )

    colour = pca(model.colour) if model.colour is not None else mm.PcaModel()
    if model.expression is None:
        eos_model = mm.MorphableModel(shape_model=pca(model.shape), color_model=colour)
    else:
        eos_model = mm.MorphableModel(
            shape_model=pca(model.shape),
            expression_model=pca(model.expression),
            color_model=colour,
        )
    _save_through_eos(path, lambda target: mm.save_model(eos_model, target))


def _save_through_eos(path, save) -> None:
    # eos writes by file name: save into a private temporary folder, then copy the bytes
    # through atomic_write so ``path`` never holds a half-written file
    with tempfile.TemporaryDirectory(prefix="morphable-eos-") as scratch:
        scratch_file = Path(scratch) / "model.bin"
        save(str(scratch_file))
        data = scratch_file.read_bytes()
    with atomic_write(path, "wb") as handle:
        handle.write(data)


def write_eos_blendshapes(path: str | os.PathLike, model: MorphableModel) -> None:
    """Write the model's named blendshapes as an eos blendshapes ``.bin`` file.

    Each becomes ``eos.morphablemodel.Blendshape(name, deformation)`` with the
    vertex-interleaved offset in mm (float32), saved with ``save_blendshapes``; eos reads
    them with ``load_blendshapes`` and can build a ``MorphableModel`` of the identity
    model and them.

    Raises
    ------
    MorphableError
        The model has no named blendshapes, or ``eos`` is not importable.
    """
    if model.blendshapes is None or not len(model.blendshapes):
        raise MorphableError("the model has no named blendshapes to export")
    mm = _eos().morphablemodel
    shapes = [
        mm.Blendshape(name, offset.reshape(-1).astype(np.float32))
        for name, offset in zip(model.blendshape_names, model.blendshapes, strict=True)
    ]
    _save_through_eos(path, lambda target: mm.save_blendshapes(shapes, target))


def write_blendshape_meshes(
    out_dir: str | os.PathLike, model: MorphableModel, *, suffix: str = ".ply"
) -> list[Path]:
    """Write one mesh per named blendshape: the mean identity face plus the blendshape.

    Files are ``<out_dir>/<name><suffix>`` (names made file-safe), with the mean colour;
    ``suffix`` is any mesh format :func:`morphable.io.write_mesh` writes (``.ply``,
    ``.obj``).

    Returns
    -------
    list of Path
        In the order of ``model.blendshape_names``.
    """
    if model.blendshapes is None:
        raise MorphableError("the model has no named blendshapes to export")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name in model.blendshape_names:
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "unnamed"
        target = out / f"{safe}{suffix}"
        write_mesh(target, model.instance(blendshape_weights={name: 1.0}))
        written.append(target)
    return written


def write_mean_and_extremes(
    out_dir: str | os.PathLike, model: MorphableModel, n_components: int = 3
) -> list[Path]:
    """Write the mean face and the ``±3 sigma`` faces of the leading components as PLY.

    Files (thesis eq. 7.1, figs. 7.1-7.4): ``mean.ply``; for ``i = 1 .. n_components``
    ``shape_pc{i:02d}_plus3sd.ply`` / ``_minus3sd.ply`` (shape varied, mean colour) and, for
    models with colour, ``colour_pc{i:02d}_plus3sd.ply`` / ``_minus3sd.ply`` (colour varied
    on the mean shape), and for models with an expression part
    ``expression_pc{i:02d}_plus3sd.ply`` / ``_minus3sd.ply`` (the mean identity with the
    mean expression offset and ±3 sigma of component ``i``). Meshes carry per-vertex
    colours.

    Returns
    -------
    list of Path
        The files written, in the order above.
    """
    if n_components < 0:
        raise ValueError(f"n_components must be >= 0, got {n_components}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "mean.ply"]
    write_mesh(written[0], model.instance())
    parts = [("shape", model.shape)]
    if model.colour is not None:
        parts.append(("colour", model.colour))
    if model.expression is not None:
        parts.append(("expression", model.expression))
    for name, sub in parts:
        for i in range(min(n_components, sub.n_components)):
            for sign, label in ((1.0, "plus3sd"), (-1.0, "minus3sd")):
                c = np.zeros(i + 1)
                c[i] = sign * EXTREME_SIGMA
                if name == "shape":
                    face = model.instance(c, None)
                elif name == "colour":
                    face = model.instance(None, c)
                else:  # on the mean identity, around the mean expression offset
                    face = model.instance(expression=c)
                target = out / f"{name}_pc{i + 1:02d}_{label}.ply"
                write_mesh(target, face)
                written.append(target)
    return written

"""The ICT-FaceKit prior: a learnt identity model and ARKit-style blendshapes.

Reads the compact ``ict_face_model.npz`` (see ``shared/data/ict-facekit/README.md``; it is
read from wherever it lies, never copied). Its frame and units are the canonical ones
(mm; x to the subject's left ear, y up, z out of the face). The prior keeps the skin
(``face`` and ``head_neck`` regions) and the eyeballs, so that eyes are visible, and drops
the mouth interior (mouth socket, gums, tongue, teeth), the eye sockets behind the
eyeballs, and overlay materials; vertices are renumbered compactly, in their original
order, and ``prior.source_vertices`` maps back to the file's indices.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from morphable.errors import FormatError
from morphable.synth.priors import ExpressionTerm, FaceTopology, LinearFacePrior

__all__ = ["ICT_RECIPES", "ict_prior"]

_KEEP_REGIONS = ("face", "head_neck", "eyeball_left", "eyeball_right")
_KEEP_MATERIALS = (
    "M_Face",
    "M_BackHead",
    "M_IrisLeft",
    "M_IrisRight",
    "M_ScleraLeft",
    "M_ScleraRight",
)
_REQUIRED = (
    "neutral",
    "identity",
    "expression",
    "expression_names",
    "triangles",
    "triangle_material",
    "material_names",
    "vertex_region",
    "region_names",
    "landmarks68",
)

#: Emotion recipes on the ICT blendshapes (intensities in [0, 1]).
ICT_RECIPES: dict[str, tuple[ExpressionTerm, ...]] = {
    "happy": (
        ExpressionTerm(("mouthSmile_L", "mouthSmile_R"), 0.6, 1.0),
        ExpressionTerm(("cheekSquint_L", "cheekSquint_R"), 0.3, 0.8),
        ExpressionTerm(("jawOpen",), 0.05, 0.2, probability=0.5),
    ),
    "sad": (
        ExpressionTerm(("mouthFrown_L", "mouthFrown_R"), 0.6, 1.0),
        ExpressionTerm(("browInnerUp_L", "browInnerUp_R"), 0.6, 1.0),
        ExpressionTerm(("mouthShrugLower",), 0.3, 0.8),
    ),
    "surprise": (
        ExpressionTerm(("browInnerUp_L", "browInnerUp_R"), 0.7, 1.0),
        ExpressionTerm(("browOuterUp_L", "browOuterUp_R"), 0.7, 1.0),
        ExpressionTerm(("eyeWide_L", "eyeWide_R"), 0.5, 1.0),
        ExpressionTerm(("jawOpen",), 0.3, 0.6),
    ),
    "angry": (
        ExpressionTerm(("browDown_L", "browDown_R"), 0.7, 1.0),
        ExpressionTerm(("noseSneer_L", "noseSneer_R"), 0.3, 0.6),
        ExpressionTerm(("mouthPress_L", "mouthPress_R"), 0.3, 0.6),
        ExpressionTerm(("eyeSquint_L", "eyeSquint_R"), 0.2, 0.5),
    ),
}


def _load(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise FormatError(path, "no such file" if not path.exists() else "not a file")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in _REQUIRED if k not in data.files]
            if missing:
                raise FormatError(path, f"not an ICT-FaceKit model: missing {', '.join(missing)}")
            return {k: data[k] for k in _REQUIRED}
    except (zipfile.BadZipFile, OSError, ValueError) as error:
        raise FormatError(path, f"cannot read as .npz: {error}") from None


def ict_prior(path: str | Path, *, n_identity: int = 60) -> LinearFacePrior:
    """The ICT-FaceKit prior from ``path``.

    Parameters
    ----------
    path : path-like
        ``ict_face_model.npz``.
    n_identity : int
        Number of leading identity modes to use (the file has 100).

    Returns
    -------
    LinearFacePrior
        Named ``"ict-facekit"``; identity ``neutral + Σ w_i identity_i`` with
        ``w ~ N(0, 1)``; expressions from the blendshapes by :data:`ICT_RECIPES`. The
        face mask is the file's ``face`` region; landmarks are its ``landmarks68``.
        ``prior.source_vertices`` maps its vertices to the file's.

    Raises
    ------
    FormatError
        If the file is missing, unreadable or lacks an expected array, or its arrays
        disagree in shape.
    """
    path = Path(path)
    data = _load(path)
    neutral = np.asarray(data["neutral"], dtype=np.float64)
    n = len(neutral)
    if neutral.ndim != 2 or neutral.shape[1] != 3:
        raise FormatError(path, f"neutral must have shape (n, 3), got {neutral.shape}")
    identity, expression = data["identity"], data["expression"]
    if identity.shape[1:] != (n, 3) or expression.shape[1:] != (n, 3):
        raise FormatError(path, "identity/expression modes do not match the neutral mesh")
    if not 1 <= n_identity <= len(identity):
        raise ValueError(f"n_identity must be in [1, {len(identity)}], got {n_identity}")
    regions = [str(s) for s in data["region_names"]]
    materials = [str(s) for s in data["material_names"]]
    region_ids = [regions.index(r) for r in _KEEP_REGIONS if r in regions]
    material_ids = [materials.index(m) for m in _KEEP_MATERIALS if m in materials]
    vertex_region = np.asarray(data["vertex_region"])
    triangles = np.asarray(data["triangles"], dtype=np.int64)
    if vertex_region.shape != (n,) or triangles.ndim != 2 or triangles.shape[1] != 3:
        raise FormatError(path, "vertex_region or triangles have the wrong shape")
    if triangles.size and (triangles.min() < 0 or triangles.max() >= n):
        raise FormatError(path, "triangle vertex index out of range")

    keep_vertex = np.isin(vertex_region, region_ids)
    keep_triangle = np.isin(np.asarray(data["triangle_material"]), material_ids)
    keep_triangle &= keep_vertex[triangles].all(axis=1)
    kept = np.flatnonzero(keep_vertex)
    remap = np.full(n, -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    landmarks = remap[np.asarray(data["landmarks68"], dtype=np.int64)]
    if (landmarks < 0).any():
        raise FormatError(path, "a landmark lies outside the kept face/head regions")

    topology = FaceTopology(
        points=neutral[kept],
        triangles=remap[triangles[keep_triangle]],
        face_mask=vertex_region[kept] == regions.index("face"),
        landmarks=landmarks,
    )
    prior = LinearFacePrior(
        name="ict-facekit",
        topology=topology,
        identity_basis=identity[:n_identity][:, kept].astype(np.float32),
        expression_basis=expression[:, kept].astype(np.float32),
        expression_names=tuple(str(s) for s in data["expression_names"]),
        recipes=ICT_RECIPES,
        source=str(path),
        source_vertices=kept,
    )
    return prior

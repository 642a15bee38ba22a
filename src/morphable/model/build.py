"""``morphable build``: registered faces -> morphable models, previews and quality figures.

Reads a ``morphable correspond`` output folder (:mod:`morphable.correspond.folder`, read by
:func:`~morphable.model.training.load_training_set`) and
builds, in the **aligned frame** of the correspondence (mm), the mixed model of all faces
(thesis 7: "mixed") and one model per group (by default per emotion: thesis's "neutral",
"happy", "sad" models). Each registered face is ``registered/<id>.ply`` (points in the
scan's own frame, per-vertex colours, texture in the reference UV layout as
``<id>.png``) with ``registered/<id>.json`` holding ``to_aligned``; the model's shape is
``Similarity.from_dict(json["to_aligned"]).apply(ply.points)``, its colour the per-vertex
colours / 255.

Artefacts under ``OUT``
-----------------------
``model.h5``, ``models/<group>.h5``
    statismo / BFM HDF5 (:func:`~morphable.model.h5.write_model_h5`) with the
    reference landmark vertices; build time fixed to :data:`REPRODUCIBLE_BUILD_TIME` so
    that a rebuild from the same inputs is byte-identical.
``faces/<model>/``
    Mean and ±3 sigma faces of the first three components as PLY (thesis eq. 7.1,
    :func:`~morphable.model.export.write_mean_and_extremes`).
``mean_texture.png``, ``models/<group>_mean_texture.png``
    Mean of the registered textures in the reference UV layout.
``outliers.csv``
    Every face ranked by its whitened shape (and colour) coefficient norm in the mixed
    model's leading subspace (:mod:`morphable.model.outliers`), with ``dropped``.
``quality.json``
    Compactness, generalisation and specificity curves per model, shape and colour
    (:mod:`morphable.model.metrics`).
``experiments.json``, ``projection.npz``
    The projection test of thesis 7.2 and the emotion separation of the mixed model's
    components (:mod:`morphable.model.experiments`); the npz holds each model's held-out
    faces and their reconstructions for figures 7.8-7.11 (float32).
``model.h5`` with an expression part, ``models/mixed.h5``, ``coefficients.csv``, ...
    Whenever subjects have a neutral scan and another one (and ``expression=True``),
    ``model.h5`` is the BFM 2017-style model of :mod:`morphable.model.expression`:
    identity shape and colour (neutral faces) with ``/expression``; the mixed model then
    goes to ``models/mixed.h5``. With it come ``coefficients.csv`` (each scan's identity
    and expression coefficients and residual, :mod:`morphable.model.coefficients`),
    ``blendshapes/<emotion>.{ply,obj}``, ``faces/expression/`` and, where ``eos-py`` is
    installed, ``model.bin`` and ``blendshapes.bin`` for eos
    (:func:`_write_expression`).
``build.json``
    What went in (scans, subjects, emotions), how many scans of how many went into the
    model (``n_faces`` of ``n_scans``), what was skipped and why, dropped outliers,
    ``implausible_faces`` (training faces with too many folds or spikes,
    :mod:`morphable.geometry.plausibility`), and each model's size and the plausibility
    of its mean and mean ± 3 sigma faces (:func:`~morphable.model.plausibility.model_plausibility`).
``failures.csv``
    One row per scan that did not go into the model: ``scan, stage, reason`` with stage
    ``correspond``, ``build`` or ``outlier`` (and ``landmark`` when the build stage,
    :func:`morphable.pipeline.build.build_dataset`, landmarked the scans); the reason
    names the file and the problem.

``build.json``, ``outliers.csv`` and ``failures.csv`` are read and written by
:mod:`morphable.model.build_files`.

Everything is deterministic: inputs are read in sorted id order, PCA sums in a canonical
order, every random choice comes from ``seed``; no timestamps or output paths are stored.
"""

from __future__ import annotations

import io
import json
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from morphable.errors import MorphableError
from morphable.geometry.plausibility import PlausibilityCheck
from morphable.io.atomic import atomic_write
from morphable.io.images import read_image, write_image
from morphable.model.build_files import (
    BUILD_FORMAT,
    OutlierRow,
    write_build_summary,
    write_failures,
    write_outliers,
)
from morphable.model.coefficients import write_coefficients_csv
from morphable.model.experiments import emotion_separation, projection_experiment
from morphable.model.export import (
    write_blendshape_meshes,
    write_eos_blendshapes,
    write_eos_model,
    write_mean_and_extremes,
)
from morphable.model.expression import (
    ALIGNMENTS,
    build_expression_model,
    can_build_expression,
    identity_consistency,
    training_coefficients,
)
from morphable.model.h5 import write_model_h5
from morphable.model.metrics import compactness, generalisation, specificity
from morphable.model.model import MorphableModel, build_model, submodel_from_pca
from morphable.model.outliers import OutlierRanking, _default_components, screen_outliers
from morphable.model.pca import fit_pca
from morphable.model.plausibility import model_plausibility
from morphable.model.training import (
    CORRESPONDENCE_FAILED,
    FACE_DTYPES,
    TrainingSet,
    load_training_set,
)

__all__ = [
    "DTYPES",
    "GROUP_BY",
    "MISSING",
    "BuildConfig",
    "BuildResult",
    "TrainingSet",
    "build_models",
    "component_grid",
    "failure_rows",
    "load_training_set",
]

#: ``modelinfo/build-time`` of every model we write: a fixed value, so rebuilds are
#: byte-identical (the real time is of no use to a reproducible artefact).
REPRODUCIBLE_BUILD_TIME = "1970-01-01T00:00:00+00:00"
#: Name of the model of all faces.
MIXED = "mixed"
#: Leave-one-out generalisation uses at most this many faces per model (a deterministic
#: subsample beyond it): each left-out face costs one PCA of O(k^2 D).
GENERALISATION_MAX_FACES = 60
#: Random model faces per specificity curve (each is compared with every training face).
SPECIFICITY_SAMPLES = 50
#: Component counts of the specificity curve (its cost grows with each point), and K.
SPECIFICITY_COMPONENTS = (1, 2, 3, 5, 10, 20, 50, 100, 200)
#: Components shown in the mean/±3 sigma previews (thesis figs. 7.1-7.4).
PREVIEW_COMPONENTS = 3
#: sigma^2 per coordinate (mm^2) and per colour channel of the missing-data estimate of
#: unobserved vertices (:mod:`morphable.model.missing`): registration error and noise.
MISSING_SHAPE_NOISE_MM2 = 1.0
MISSING_COLOUR_NOISE = 1e-3
#: What ``group_by`` may be: one extra model per emotion, per subject, or none.
GROUP_BY = ("emotion", "subject", "none")
#: What the faces' unobserved vertices hold in the PCA (:class:`BuildConfig`).
MISSING = ("keep", "reestimate")
#: Precisions of the faces held for the build (``morphable build --dtype``).
DTYPES = FACE_DTYPES


@dataclass(frozen=True)
class BuildConfig:
    """Options of the build stage (:func:`build_models`), validated when made.

    Attributes
    ----------
    group_by : {"emotion", "subject", "none"}
        One extra model per distinct value (groups of fewer than 2 faces are skipped and
        recorded); ``"none"``: the mixed model only.
    tangent : bool
        Tangent-space PCA (thesis 6.4.1), else plain PCA in mm.
    n_components : int or None
        Keep at most this many components per sub-model (None: all, ``k - 1``).
    outlier_fraction : float in [0, 1)
        Drop this share of the worst-ranked faces (by shape score) before building; the
        ranking is always written to ``outliers.csv``.
    evaluate : bool
        Compute ``quality.json``, ``experiments.json`` and ``projection.npz``.
    seed : int
        Seeds every random choice (held-out faces, specificity samples, subsamples).
    dtype : {"float64", "float32"}
        Precision in which the faces are held and the PCA's matrix products run
        (:func:`~morphable.model.pca.fit_pca`); float32 halves the memory of the faces.
        The eigendecomposition, the components and the model files are the same
        precision either way (float64 in memory, float32 on disk), and float32 changes
        the leading components by about 1e-5 relative.
    expression : bool
        Also build identity and expression apart (module docstring) when the faces allow
        it (:func:`~morphable.model.expression.can_build_expression`).
    expression_align : {"none", "rigid", "similarity"}
        Map each scan onto its subject's neutral before its expression offset is taken
        (:func:`~morphable.model.expression.build_expression_model`'s ``align``); recorded
        in ``model.h5`` and ``build.json``. Default ``"none"``: offsets in the aligned frame
        of the correspondence (docs/expression.md says what the alignment changes).
    missing : {"keep", "reestimate"}
        What the faces' unobserved vertices (``filled_vertices`` of each registration)
        hold in the PCA: the correspondence stage's prediction as it is (``"keep"``: a
        leave-one-out posterior of the other registrations,
        :mod:`morphable.correspond.completion`), or re-estimated here from the observed
        entries (``"reestimate"``: :mod:`morphable.model.missing`). ``"keep"`` is the
        default: on the demo's faces the re-estimate made training faces and the
        ±3 sd faces implausible (docs/correspondence.md). ``build.json`` records which.

    Raises
    ------
    ValueError
        An option out of its range or of the wrong type; the message names the option.

    Examples
    --------
    >>> BuildConfig(group_by="subject", n_components=10).tangent
    True
    >>> BuildConfig(outlier_fraction=1.5)
    Traceback (most recent call last):
    ...
    ValueError: outlier_fraction must lie in [0, 1), got 1.5
    """

    group_by: str = "emotion"
    tangent: bool = True
    n_components: int | None = None
    outlier_fraction: float = 0.0
    evaluate: bool = True
    seed: int = 0
    dtype: str = "float64"
    expression: bool = True
    missing: str = "keep"
    expression_align: str = "none"

    def __post_init__(self) -> None:
        if self.group_by not in GROUP_BY:
            raise ValueError(f"group_by must be one of {GROUP_BY}, got {self.group_by!r}")
        for name in ("tangent", "evaluate", "expression"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.expression_align not in ALIGNMENTS:
            raise ValueError(
                f"expression_align must be one of {ALIGNMENTS}, got {self.expression_align!r}"
            )
        if self.n_components is not None and (
            isinstance(self.n_components, bool)
            or not isinstance(self.n_components, int)
            or self.n_components < 1
        ):
            raise ValueError(
                f"n_components must be a whole number >= 1 or None, got {self.n_components!r}"
            )
        fraction = self.outlier_fraction
        if isinstance(fraction, bool) or not isinstance(fraction, int | float):
            raise ValueError(f"outlier_fraction must be a number, got {fraction!r}")
        if not 0.0 <= fraction < 1.0:
            raise ValueError(f"outlier_fraction must lie in [0, 1), got {fraction}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed must be a whole number, got {self.seed!r}")
        if str(self.dtype) not in DTYPES:
            raise ValueError(f"dtype must be one of {DTYPES}, got {self.dtype!r}")
        if self.missing not in MISSING:
            raise ValueError(f"missing must be 'keep' or 'reestimate', got {self.missing!r}")

    @property
    def groups(self) -> str | None:
        """``group_by`` as :func:`build_models` groups by: None for ``"none"``."""
        return None if self.group_by == "none" else self.group_by


@dataclass(frozen=True)
class BuildResult:
    """What :func:`build_models` wrote.

    Attributes
    ----------
    out : Path
    models : mapping of str to Path
        ``"mixed"`` and each group name -> its ``.h5`` file.
    n_faces : int
        Faces in the mixed model.
    skipped : mapping of str to str
        Scan id -> why it was not used (unreadable files, failed correspondence).
    dropped : tuple of str
        Scan ids dropped as outliers.
    groups : mapping of str to int
        Faces per group model.
    n_scans : int
        Scans the correspondence was given (registered and failed): ``n_faces`` of
        ``n_scans`` went into the mixed model.
    failures : tuple of (str, str, str)
        ``(scan, stage, reason)`` per scan that is not in the model, sorted by scan
        (``failures.csv``; :func:`morphable.pipeline.build.build_dataset` adds the
        landmarking failures).
    expression_model : Path or None
        The identity + expression model (``model.h5``) where one was built; the mixed
        model is then ``models/mixed.h5``.
    """

    out: Path
    models: Mapping[str, Path]
    n_faces: int
    skipped: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))
    dropped: tuple[str, ...] = ()
    groups: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))
    n_scans: int = 0
    failures: tuple[tuple[str, str, str], ...] = ()
    expression_model: Path | None = None


def _fit_model(data: TrainingSet, *, tangent: bool, n_components: int | None) -> MorphableModel:
    """:func:`~morphable.model.model.build_model` of ``data`` (shape and colour), with the
    PCA's products in the faces' own precision and no float64 copy of float32 faces."""
    k = len(data)
    dtype = data.shapes.dtype
    shape, colour = (
        submodel_from_pca(
            fit_pca(faces.reshape(k, -1), tangent=tangent, n_components=n_components, dtype=dtype)
        )
        for faces in (data.shapes, data.colours)
    )
    return MorphableModel(
        shape=shape,
        colour=colour,
        triangles=np.asarray(data.triangles),
        landmark_indices=np.asarray(data.landmark_indices),
        sample_ids=data.ids,
        sample_subjects=data.subjects,
        sample_emotions=data.emotions,
        n_samples=k,
    )


#: Faces projected at a time when ranking outliers (bounds the projection's temporaries)
OUTLIER_BLOCK_FACES = 64


def _rank(model, faces: np.ndarray, n_components: int | None = None) -> OutlierRanking:
    """:func:`~morphable.model.outliers.rank_outliers`, projecting a block of faces at a
    time (each face's coefficients do not depend on the others)."""
    k = len(faces)
    kk = _default_components(model, k) if n_components is None else n_components
    if not 1 <= kk <= model.n_components:
        raise ValueError(f"n_components must lie in [1, {model.n_components}], got {kk}")
    flat = faces.reshape(k, -1)
    scores = np.empty(k)
    for start in range(0, k, OUTLIER_BLOCK_FACES):
        block = flat[start : start + OUTLIER_BLOCK_FACES]
        scores[start : start + len(block)] = np.linalg.norm(
            model.project(block, n_components=kk), axis=1
        )
    order = np.argsort(-scores, kind="stable").astype(np.int64)
    return OutlierRanking(order, scores, int(kk))


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "unnamed"


def _mean_texture(paths) -> tuple[np.ndarray | None, int]:
    """Mean of the texture images (uint8), over those of the most common size.

    One image is read at a time (a running sum per size), in the given order.
    """
    sums: dict[tuple, list] = {}  # image shape -> [float64 total (H, W, 3), count]
    shapes = []
    for path in paths:
        if path is None:
            continue
        im = read_image(path)
        shapes.append(im.shape)
        entry = sums.setdefault(im.shape, [np.zeros((*im.shape[:2], 3)), 0])
        entry[0] += im[..., :3] if im.ndim == 3 else np.repeat(im[..., None], 3, axis=2)
        entry[1] += 1
    if not shapes:
        return None, 0
    common = max(sorted(set(shapes)), key=shapes.count)
    total, count = sums[common]
    return np.clip(np.rint(total / count), 0, 255).astype(np.uint8), count


def component_grid(n_max: int) -> list[int]:
    """Component counts at which curves are evaluated: 1-5, then ~log spaced, and ``n_max``.

    Examples
    --------
    >>> component_grid(12)
    [1, 2, 3, 4, 5, 7, 10, 12]
    """
    steps = [1, 2, 3, 4, 5, 7, 10, 15, 20, 30, 40, 50, 70, 100, 150, 200, 300, 500]
    return sorted({k for k in steps if k <= n_max} | ({n_max} if n_max >= 1 else set()))


def _curve(result) -> dict:
    return {
        "n_components": result.n_components.tolist(),
        "values": result.values.tolist(),
        "standard_errors": [None if np.isnan(e) else float(e) for e in result.standard_errors],
        "units": result.units,
    }


def _quality(model: MorphableModel, data: TrainingSet, rng: np.random.Generator, tangent: bool):
    """Compactness, generalisation and specificity of one model, shape and colour."""
    k = len(data)
    out = {"n_faces": k}
    loo = np.arange(k)
    if k > GENERALISATION_MAX_FACES:
        loo = np.sort(rng.choice(k, GENERALISATION_MAX_FACES, replace=False))
    out["generalisation_faces"] = int(len(loo))
    parts = [("shape", model.shape, data.shapes, "mm")]
    if model.colour is not None:
        parts.append(("colour", model.colour, data.colours, "rgb"))
    for name, sub, arrays, units in parts:
        entry = {"compactness": _curve(compactness(sub, n_samples=k))}
        if len(loo) >= 3:
            ks = component_grid(min(sub.n_components, len(loo) - 2))
            g = generalisation(arrays[loo], tangent=tangent, n_components=ks)
            entry["generalisation"] = {**_curve(g), "units": units}
        ks = sorted(
            {k for k in SPECIFICITY_COMPONENTS if k < sub.n_components} | {sub.n_components}
        )
        s = specificity(sub, arrays, rng=rng, n_samples=SPECIFICITY_SAMPLES, n_components=ks)
        entry["specificity"] = {**_curve(s), "units": units}
        out[name] = entry
    return out


def _implausible_faces(data: TrainingSet) -> dict[str, str]:
    """Training faces with too many folds or spikes, and why (scan id -> reason)."""
    check = PlausibilityCheck(data.triangles)
    found = {}
    for scan_id, shape in zip(data.ids, data.shapes, strict=True):
        result = check.of(shape)
        if not result.plausible:
            found[scan_id] = result.reason()
    return found


def _write_json(path: Path, data) -> None:
    with atomic_write(path, "w") as handle:
        json.dump(data, handle, indent=1, allow_nan=True)
        handle.write("\n")


def _outlier_rows(data: TrainingSet, ranking, colour_scores, dropped) -> list[OutlierRow]:
    """``outliers.csv``'s rows: every face, most outlying first."""
    return [
        OutlierRow(
            rank,
            data.ids[i],
            data.subjects[i],
            data.emotions[i],
            float(ranking.scores[i]),
            None if colour_scores is None else float(colour_scores[i]),
            data.ids[i] in dropped,
        )
        for rank, i in enumerate(ranking.order, start=1)
    ]


def build_models(
    correspond_dir: Path,
    out: Path,
    config: BuildConfig | None = None,
    *,
    progress: Callable[[str, int, int], None] | None = None,
) -> BuildResult:
    """Build the mixed and per-group morphable models of a correspondence folder.

    Parameters
    ----------
    correspond_dir : Path
        Output of ``morphable correspond``
        (:func:`~morphable.pipeline.correspond.correspond_dataset`).
    out : Path
        Output folder (artefacts in the module docstring).
    config : BuildConfig, optional
        The options (default ``BuildConfig()``: per-emotion models, tangent-space PCA,
        every component, no outliers dropped, evaluated, float64, with the expression
        model, unobserved vertices kept).
    progress : callable, keyword-only, optional
        ``progress(stage, done, total)``.

    Memory: the faces are held once (``2 k N 3`` values of ``config.dtype``); the PCA
    works through them in blocks (no copy), the mixed model is built once (it doubles as
    the outlier-screening model when nothing is dropped), every other model is evaluated
    and let go as soon as it is written.

    Returns
    -------
    BuildResult

    Raises
    ------
    MorphableError
        The folder cannot be read or holds fewer than 2 usable faces.
    """
    config = BuildConfig() if config is None else config
    if not isinstance(config, BuildConfig):
        raise TypeError(f"config must be a BuildConfig, got {type(config).__name__}")
    group_by = config.groups
    tangent, n_components = config.tangent, config.n_components
    outlier_fraction, evaluate, seed = config.outlier_fraction, config.evaluate, config.seed
    dtype, expression, missing = config.dtype, config.expression, config.missing
    out = Path(out)
    data, skipped = load_training_set(correspond_dir, progress=progress, dtype=dtype)
    # correspond.json lists every scan once, registered or failed
    n_scans = len(data) + len(skipped)
    rng = np.random.default_rng(seed)
    missing_data = _complete_missing(data) if missing == "reestimate" else _kept_missing(data)
    implausible = _implausible_faces(data)

    # outlier screening on shape (LSFM), colour ranked on the same subspace size for reference
    dropped: tuple[str, ...] = ()
    mixed: MorphableModel | None = None
    if len(data) >= 4:
        if outlier_fraction == 0.0 and n_components is None:
            # nothing is dropped, so the screening model (all faces, all components) is
            # the mixed model itself: built once, the same bytes as building it twice
            mixed = _fit_model(data, tangent=tangent, n_components=None)
            ranking = _rank(mixed.shape, data.shapes)
            colour_model = mixed.colour
            kept = np.arange(len(data))
        else:
            screen = screen_outliers(data.shapes, fraction=outlier_fraction, tangent=tangent)
            ranking, kept = screen.ranking, screen.kept
            colour_model = build_model(data.colours, None, data.triangles, tangent=tangent).shape
        colour_scores = _rank(
            colour_model,
            data.colours,
            n_components=min(ranking.n_components, colour_model.n_components),
        ).scores
        del colour_model
        dropped = tuple(data.ids[i] for i in np.setdiff1d(np.arange(len(data)), kept))
        write_outliers(
            out / "outliers.csv", _outlier_rows(data, ranking, colour_scores, set(dropped))
        )
        if dropped:
            data = data.subset(kept)

    groups: dict[str, np.ndarray] = {MIXED: np.arange(len(data))}
    group_skipped: dict[str, str] = {}
    if group_by is not None:
        labels = data.emotions if group_by == "emotion" else data.subjects
        for value in sorted(set(labels)):
            name = _safe_name(value)
            if name == MIXED:
                name = f"{MIXED}_{group_by}"
            members = np.flatnonzero(np.asarray(labels) == value)
            if len(members) < 2:
                group_skipped[value] = f"only {len(members)} face"
                continue
            groups[name] = members

    with_expression = expression and can_build_expression(data.subjects, data.emotions)
    written: dict[str, Path] = {}
    summaries: dict[str, dict] = {}
    quality: dict[str, dict] = {}
    for done, (name, members) in enumerate(groups.items(), start=1):
        part = data if name == MIXED else data.subset(members)
        if name == MIXED and mixed is not None:
            model = mixed
        else:
            model = _fit_model(part, tangent=tangent, n_components=n_components)
        if name == MIXED:
            mixed = model
        target = out / "model.h5" if name == MIXED else out / "models" / f"{name}.h5"
        if name == MIXED and with_expression:  # model.h5 holds identity + expression
            target = out / "models" / f"{MIXED}.h5"
        write_model_h5(target, model, build_time=REPRODUCIBLE_BUILD_TIME)
        write_mean_and_extremes(out / "faces" / name, model, PREVIEW_COMPONENTS)
        texture, n_textures = _mean_texture(part.texture_paths)
        texture_file = None
        if texture is not None:
            texture_file = (
                "mean_texture.png" if name == MIXED else f"models/{name}_mean_texture.png"
            )
            write_image(out / texture_file, texture)
        written[name] = target
        summaries[name] = {
            "file": str(target.relative_to(out)),
            "n_faces": len(part),
            "n_subjects": len(set(part.subjects)),
            "emotions": {e: part.emotions.count(e) for e in sorted(set(part.emotions))},
            "n_points": model.n_points,
            "n_triangles": int(len(model.triangles)),
            "shape_components": model.shape.n_components,
            "colour_components": model.colour.n_components if model.colour else 0,
            "shape_total_variance_mm2": model.shape.total_variance,
            "colour_total_variance": model.colour.total_variance if model.colour else None,
            "mean_texture": texture_file,
            "textures_averaged": n_textures,
            "faces_preview": f"faces/{name}",
            "plausibility": {
                face: check.as_dict() for face, check in model_plausibility(model).items()
            },
        }
        if progress is not None:
            progress("models", done, len(groups))
        if evaluate:
            # each model is evaluated as soon as it is built and then let go (only the
            # mixed one is kept): the random draws come in the same group order as before
            quality[name] = _quality(model, part, rng, tangent)
            if progress is not None:
                progress("quality", done, len(groups))
        del model, part

    expression_summary = None
    if with_expression:
        expression_summary = _write_expression(
            out,
            data,
            tangent=tangent,
            n_components=n_components,
            dtype=dtype,
            align=config.expression_align,
        )

    if evaluate:
        _evaluate(out, data, groups, mixed, quality, rng, tangent)

    write_build_summary(
        out / "build.json",
        {
            "format": BUILD_FORMAT,
            "correspond_dir": str(correspond_dir),
            "options": {
                "group_by": group_by,
                "tangent": tangent,
                "n_components": n_components,
                "outlier_fraction": outlier_fraction,
                "seed": seed,
                **({} if dtype == "float64" else {"dtype": dtype}),
                **({} if expression else {"expression": False}),
                "frame": "aligned (correspondence GPA frame), mm",
            },
            "n_faces": len(data),
            "n_scans": n_scans,
            "n_subjects": len(set(data.subjects)),
            "emotions": {e: data.emotions.count(e) for e in sorted(set(data.emotions))},
            "n_points": int(data.shapes.shape[1]),
            "scans": [
                {"scan": i, "subject": s, "emotion": e}
                for i, s, e in zip(data.ids, data.subjects, data.emotions, strict=True)
            ],
            "skipped": [{"scan": k, "reason": v} for k, v in skipped.items()],
            "dropped_outliers": list(dropped),
            "implausible_faces": [{"scan": k, "reason": v} for k, v in implausible.items()],
            "groups_skipped": group_skipped,
            "models": summaries,
            "expression": expression_summary,
            **({} if missing_data is None else {"missing_data": missing_data}),
            "evaluated": evaluate,
        },
    )
    failures = failure_rows(skipped, dropped)
    write_failures(out / "failures.csv", failures)
    return BuildResult(
        out=out,
        models=MappingProxyType(written),
        n_faces=len(data),
        skipped=MappingProxyType(skipped),
        dropped=dropped,
        groups=MappingProxyType({k: len(v) for k, v in groups.items() if k != MIXED}),
        n_scans=n_scans,
        failures=failures,
        expression_model=out / "model.h5" if with_expression else None,
    )


def _write_expression(
    out: Path,
    data: TrainingSet,
    *,
    tangent: bool,
    n_components: int | None,
    dtype: str,
    align: str = "none",
) -> dict:
    """Build identity and expression apart and write ``model.h5``, ``coefficients.csv``,
    the blendshape meshes, the expression previews and (with ``eos-py``) the eos files.

    Returns the ``build.json`` summary of what was written.
    """
    built = build_expression_model(
        data.shapes,
        data.colours,
        data.triangles,
        data.subjects,
        data.emotions,
        tangent=tangent,
        n_identity=n_components,
        n_expression=n_components,
        landmark_indices=data.landmark_indices,
        sample_ids=data.ids,
        dtype=dtype,
        align=align,
    )
    model = built.model
    write_model_h5(out / "model.h5", model, build_time=REPRODUCIBLE_BUILD_TIME)
    write_mean_and_extremes(out / "faces" / "expression", model, PREVIEW_COMPONENTS)
    for suffix in (".ply", ".obj"):
        write_blendshape_meshes(out / "blendshapes", model, suffix=suffix)
    table = training_coefficients(model, data.shapes, data.ids, data.subjects, data.emotions)
    write_coefficients_csv(out / "coefficients.csv", table)
    eos_files: list[str] | str
    try:
        write_eos_model(out / "model.bin", model)
        write_eos_blendshapes(out / "blendshapes.bin", model)
        eos_files = ["model.bin", "blendshapes.bin"]
    except MorphableError as error:  # eos-py is optional
        eos_files = str(error)
    split = built.split
    return {
        "file": "model.h5",
        "mixed_file": f"models/{MIXED}.h5",
        "identity_faces": int(len(split.neutral)),
        "expression_faces": int(
            len(split.expression) + (len(split.estimated) if built.estimated_neutrals else 0)
        ),
        "expression_offsets": int(
            len(split.neutral)
            + len(split.expression)
            + (len(split.estimated) if built.estimated_neutrals else 0)
        ),
        "subjects_with_estimated_neutral": list(split.subjects_without_neutral),
        "identity_shape_components": model.shape.n_components,
        "identity_colour_components": model.colour.n_components,
        "expression_components": model.expression.n_components,
        "offset_alignment": model.expression_alignment,
        "expression_total_variance_mm2": model.expression.total_variance,
        "colour_expression": "not modelled: the colour model is the neutral faces'",
        "blendshapes": list(model.blendshape_names),
        "coefficients": "coefficients.csv",
        "identity_consistency_in_sample": identity_consistency(table.identity, table.subjects)
        if len(set(table.subjects)) >= 2
        else None,
        "residual_mm_mean": float(table.residual_mm.mean()),
        "eos": eos_files,
    }


def _kept_missing(data: TrainingSet) -> dict | None:
    """The ``build.json`` record of faces whose unobserved vertices keep the correspondence
    stage's prediction; None when every vertex was observed."""
    if data.observed is None:
        return None
    return {
        "method": "kept: the correspondence stage's prediction (leave-one-out Gaussian "
        "posterior of the other registrations, morphable.correspond.completion)",
        "unobserved_vertex_fraction": float(1.0 - data.observed.mean()),
    }


def _complete_missing(data: TrainingSet) -> dict | None:
    """Re-estimate the faces' unobserved vertices by missing-data PCA, in place (shape and
    colour; :mod:`morphable.model.missing`), and say what was done; None when every vertex
    was observed (the build is then the plain one, byte for byte)."""
    from morphable.model.missing import METHOD, complete_missing

    if data.observed is None:
        return None
    k = len(data)
    observed = np.repeat(data.observed, 3, axis=1)  # (k, 3N), vertex-interleaved
    record = {"method": METHOD, "unobserved_vertex_fraction": float(1.0 - data.observed.mean())}
    for name, faces, noise in (
        ("shape", data.shapes, MISSING_SHAPE_NOISE_MM2),
        ("colour", data.colours, MISSING_COLOUR_NOISE),
    ):
        result = complete_missing(
            faces.reshape(k, -1), observed, noise=noise, triangles=data.triangles
        )
        faces[...] = result.faces.reshape(faces.shape)
        record[name] = {
            "noise": noise,
            "n_iter": result.n_iter,
            "converged": result.converged,
            "last_change": result.change,
        }
    np.clip(data.colours, 0.0, 1.0, out=data.colours)
    return record


def failure_rows(
    skipped: Mapping[str, str],
    dropped: tuple[str, ...],
    landmark_failed: Mapping[str, str] | None = None,
) -> tuple[tuple[str, str, str], ...]:
    """``failures.csv``'s rows: ``(scan, stage, reason)`` per scan not in the model, sorted
    by scan.

    Parameters
    ----------
    skipped : mapping of str to str
        :attr:`BuildResult.skipped`.
    dropped : tuple of str
        :attr:`BuildResult.dropped`.
    landmark_failed : mapping of str to str, optional
        Scan id -> why the landmark stage found no landmarks.

    A scan gets one row, for the earliest stage it failed in: a landmarking failure
    supersedes the correspondence stage's "landmark file not found" that follows it.
    """
    rows: dict[str, tuple[str, str]] = {}
    for scan_id, reason in skipped.items():
        if reason.startswith(CORRESPONDENCE_FAILED):
            rows[scan_id] = ("correspond", reason[len(CORRESPONDENCE_FAILED) :])
        else:
            rows[scan_id] = ("build", reason)
    for scan_id in dropped:
        rows[scan_id] = ("outlier", "dropped as a shape outlier (outliers.csv)")
    for scan_id, reason in (landmark_failed or {}).items():
        if scan_id in rows:
            rows[scan_id] = ("landmark", reason)
    return tuple((k, *rows[k]) for k in sorted(rows))


def _evaluate(out, data: TrainingSet, groups, mixed, quality, rng, tangent) -> None:
    """Write ``quality.json`` (figures computed per model) and the thesis's experiments."""
    _write_json(out / "quality.json", quality)

    experiment = projection_experiment(
        data.shapes, data.colours, data.emotions, groups, rng=rng, tangent=tangent
    )
    separation = None
    if len(set(data.emotions)) >= 2:
        coefficients = mixed.shape.project(data.shapes.reshape(len(data), -1))
        shape_sep = emotion_separation(coefficients, data.emotions)
        colour_sep = emotion_separation(
            mixed.colour.project(data.colours.reshape(len(data), -1)), data.emotions
        )
        separation = {"shape": shape_sep.table(), "colour": colour_sep.table()}
    _write_json(
        out / "experiments.json",
        {
            "projection": {
                "table": experiment.table(),
                "held_out": {k: [data.ids[i] for i in v] for k, v in experiment.held_out.items()},
                "cases": [
                    {**case.__dict__, "face": data.ids[case.face]} for case in experiment.cases
                ],
            },
            "emotion_separation": separation,
        },
    )
    arrays = {}
    index = []
    for j, ex in enumerate(experiment.examples):
        arrays[f"points_{j}"] = ex.points.astype(np.float32)
        arrays[f"reconstruction_{j}"] = ex.reconstruction.astype(np.float32)
        if ex.colours is not None:
            arrays[f"colours_{j}"] = ex.colours.astype(np.float32)
            arrays[f"colour_reconstruction_{j}"] = ex.colour_reconstruction.astype(np.float32)
        index.append({"model": ex.model, "scan": data.ids[ex.face], "emotion": ex.emotion})
    arrays["index"] = np.array(json.dumps(index))
    arrays["triangles"] = data.triangles.astype(np.int64)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # entries carry zipfile's fixed 1980 date: reproducible bytes
    with atomic_write(out / "projection.npz", "wb") as handle:
        handle.write(buffer.getvalue())

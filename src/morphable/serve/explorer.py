"""Model explorer: a model's sliders, its basis for the browser, faces and exports.

Routes ``/api/models``, ``/api/model``, ``/api/model/data``, ``/api/model/face``,
``/api/model/sample`` and ``/api/model/export`` (:class:`Explorer`). Exports of model
faces are built in a temporary folder outside the served one and sent as a download.

Identity and expression
    A model with an expression part (``model.h5`` of ``morphable build``,
    :mod:`morphable.model.expression`) is explored as
    ``identity(shape) + expression.vector(expression) + sum_b w_b blendshape_b``, the face
    of :meth:`~morphable.model.model.MorphableModel.instance` with ``expression=`` and
    ``blendshape_weights=``: requests carry ``expression`` (sigma-unit coefficients of the
    expression model, its mean included, as BFM 2017 and eos count them) and
    ``blendshapes`` (``{name: weight}``, :data:`BLENDSHAPE_RANGE`). The neutral face (no
    offset from the identity) has the expression coefficients
    ``expression.project(0)`` (``expression_neutral`` of ``/api/model``); the page's
    sliders move from there. The training scans' identity and expression coefficients,
    for expression transfer, come from ``coefficients.csv`` beside the model
    (:func:`~morphable.model.coefficients.read_coefficients_csv`) when its column counts
    are the model's.

Emotion directions (models without an expression part)
    A model file stores its training faces' emotion labels but not their coefficients.
    Where it has two or more labels and single-emotion models of the same topology lie
    beside it (``morphable build`` writes ``model.h5`` and ``models/<emotion>.h5``;
    :func:`~morphable.serve.artefacts.emotion_model_files`), the directions are those of
    :func:`morphable.model.directions.emotion_directions`: the mean of ``e``'s model
    minus the mean of the ``neutral`` model (or, without one, minus this model's mean),
    projected onto this model's components (sigma units, shape and colour separately).
    A slider weight ``w`` adds ``w`` times that direction to the face
    (:func:`~morphable.model.directions.apply_emotions`). Without labels or such models
    the sliders are hidden and the reason is given. A model with an expression part gets
    none: its shape is the identity of neutral faces, onto which the emotion models'
    means would project as arbitrary identity changes; its named blendshapes are the
    emotions.
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import numpy as np

from morphable.errors import MorphableError
from morphable.model.directions import (
    NEUTRAL,
    EmotionDirections,
    apply_emotions,
    emotion_directions,
    emotion_labels,
    single_emotion,
)
from morphable.serve import artefacts
from morphable.serve.answers import (
    ApiError,
    Response,
    clean_json,
    png_data_url,
    request_camera,
    request_field,
)
from morphable.serve.binary import CONTENT_TYPE, pack_arrays
from morphable.serve.folder import ServedFolder
from morphable.serve.scene import render_view

__all__ = ["BLENDSHAPE_RANGE", "EMOTION_RANGE", "MAX_BASIS_BYTES", "MAX_COEFFICIENT",
           "MAX_SCANS", "N_SLIDERS", "SIGMA_RANGE", "Explorer"]  # fmt: skip

_MODEL_SUFFIXES = (".h5",)
#: Sliders shown per sub-model, and their range in sigma units.
N_SLIDERS = 10
SIGMA_RANGE = 3.0
#: Largest ``|coefficient|`` accepted from a request, sigma units.
MAX_COEFFICIENT = 10.0
#: Range of an emotion slider's weight.
EMOTION_RANGE = (-1.0, 2.0)
#: Range of a named blendshape's weight (1: the emotion's mean offset from neutral).
BLENDSHAPE_RANGE = (-1.0, 1.0)
#: Training scans of ``coefficients.csv`` offered for expression transfer, at most.
MAX_SCANS = 1000
#: ``coefficients.csv`` beside a model with an expression part (``morphable build``).
COEFFICIENTS_CSV = "coefficients.csv"
#: Most bytes of one sub-model's basis sent to the model explorer (float32): the leading
#: components that fit are sent (all of them for models of ordinary size: at 25k vertices
#: 32 MiB holds 111 components).
MAX_BASIS_BYTES = 32 * 1024 * 1024
_MODEL_PARTS = ("all", "mean", "basis")


def _coefficients(data: dict, key: str, n_max: int) -> np.ndarray:
    raw = request_field(data, key, list, [])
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


def _weights(data: dict, key: str, names, bounds: tuple[float, float], what: str) -> dict:
    weights = request_field(data, key, dict, {})
    for name, weight in weights.items():
        if name not in names:
            raise ApiError(400, f"the model has no {what} {name!r}")
        if (
            isinstance(weight, bool)
            or not isinstance(weight, int | float)
            or not (bounds[0] <= weight <= bounds[1])
        ):
            raise ApiError(400, f"{what} weight must be a number in {list(bounds)}")
    return weights


def _model_mean(model):
    """A model's means as a :class:`~morphable.model.h5.ModelMean`, as
    :func:`~morphable.model.h5.read_model_mean_h5` reads them from its file."""
    from morphable.model.h5 import ModelMean

    n = model.n_points

    def mean_of(sub):
        return None if sub is None else sub.mean.reshape(n, 3)

    return ModelMean(
        shape_mean=mean_of(model.shape),
        colour_mean=mean_of(model.colour),
        triangles=model.triangles,
        landmark_indices=model.landmark_indices,
        shape_components=model.shape.n_components,
        colour_components=0 if model.colour is None else model.colour.n_components,
        expression_mean=mean_of(model.expression),
        expression_components=0 if model.expression is None else model.expression.n_components,
        blendshape_names=tuple(model.blendshape_names),
        blendshapes=model.blendshapes,
    )


@dataclass(frozen=True, eq=False)
class _LoadedModel:
    model: object  # MorphableModel
    emotions: EmotionDirections
    emotion_note: str
    scans: list  # training scans' coefficients for expression transfer (dicts)
    scans_note: str


@dataclass(frozen=True, eq=False)
class _Face:
    """A face request: sigma-unit coefficients and blendshape weights."""

    path: Path
    model: object  # MorphableModel
    shape: np.ndarray
    colour: np.ndarray | None
    expression: np.ndarray | None
    blendshapes: dict

    def mesh(self):
        return self.model.instance(
            self.shape,
            self.colour,
            expression=self.expression,
            blendshape_weights=self.blendshapes or None,
        )


class Explorer:
    """The model explorer's handlers for one served folder."""

    def __init__(self, folder: ServedFolder):
        self.folder = folder

    def routes(self) -> dict[tuple[str, str], Callable[[dict], Response]]:
        """``(method, route) -> handler``."""
        return {
            ("GET", "/api/models"): self.models,
            ("GET", "/api/model"): self.model_info,
            ("GET", "/api/model/data"): self.model_data,
            ("POST", "/api/model/face"): self.model_face,
            ("POST", "/api/model/sample"): self.model_sample,
            ("POST", "/api/model/export"): self.model_export,
        }

    def models(self, data: dict) -> Response:
        """Every model file (``.h5``) under the folder."""
        rows = [{"path": self.folder.name(p)} for p in self.folder.walk(_MODEL_SUFFIXES)]
        return Response.json({"models": rows})

    def _read_model(self, path: Path):
        from morphable.model.h5 import read_model_h5

        return self.folder.models.get(path, lambda: read_model_h5(path), ("raw",))

    def _emotion_models(self, path: Path, model) -> tuple[EmotionDirections, str]:
        """The emotion directions of the model at ``path``, and what the sliders say of them."""
        from morphable.model.h5 import read_model_h5

        if model.has_expression:
            names = ", ".join(model.blendshape_names) or "none"
            return EmotionDirections(), (
                "the model has an expression part: its expression components and named "
                f"blendshapes ({names}) are the emotions, not directions of the "
                "per-emotion models (their means would project onto the identity model)"
            )
        labels = emotion_labels(model)
        if len(labels) < 2:
            why = "no emotion labels" if not labels else f"one emotion label ({labels[0]})"
            return EmotionDirections(), f"the model file has {why}: no emotion directions"
        means = {}
        for candidate in artefacts.emotion_model_files(path):
            try:
                real = candidate.resolve(strict=True)
            except OSError:
                continue
            if real == path or not real.is_relative_to(self.folder.root):
                continue
            try:  # read once for the directions, not kept: models can be large
                other = read_model_h5(real)
            except MorphableError:
                continue
            emotion = single_emotion(model, other)
            if emotion in labels and emotion not in means:
                means[emotion] = other
        if not means:
            return EmotionDirections(), (
                f"labels {', '.join(labels)} but no single-emotion models beside the file "
                "(models/<emotion>.h5): no emotion directions"
            )
        found = emotion_directions(model, means)
        ref_name = "the neutral model's mean" if found.reference == NEUTRAL else "this model's mean"
        names = ", ".join(found.directions) or "none"
        return found, f"directions ({names}): each emotion model's mean minus {ref_name}"

    def _training_scans(self, path: Path, model) -> tuple[list, str]:
        """The training scans' coefficients beside a model with an expression part."""
        from morphable.model.coefficients import read_coefficients_csv

        if not model.has_expression:
            return [], "the model has no expression part"
        csv = path.parent / COEFFICIENTS_CSV
        if not csv.is_file():
            return [], f"no {COEFFICIENTS_CSV} beside the model: random faces only"
        try:
            real = csv.resolve(strict=True)
        except OSError:
            return [], f"{COEFFICIENTS_CSV} beside the model cannot be read"
        if not real.is_relative_to(self.folder.root):  # a link out of the served folder
            return [], f"{COEFFICIENTS_CSV} beside the model points outside the folder: not read"
        csv = real
        name = self.folder.name(csv)
        try:
            table = read_coefficients_csv(csv)
        except MorphableError as error:
            return [], f"{name} is not readable: {error}"
        k, m = table.identity.shape[1], table.expression.shape[1]
        if k != model.shape.n_components or m != model.expression.n_components:
            return [], (
                f"{name} has {k} identity and {m} expression coefficients, the model "
                f"{model.shape.n_components} and {model.expression.n_components}: not used"
            )
        rows = [
            {
                "scan": table.ids[j],
                "subject": table.subjects[j],
                "emotion": table.emotions[j],
                "identity": table.identity[j],
                "expression": table.expression[j],
                "residual_mm": float(table.residual_mm[j]),
            }
            for j in range(min(len(table), MAX_SCANS))
        ]
        more = f" (the first {MAX_SCANS} of {len(table)})" if len(table) > MAX_SCANS else ""
        return rows, f"{len(rows)} training scans from {name}{more}"

    def _model_path(self, data: dict) -> Path:
        path = self.folder.path(data)
        if path.suffix.lower() not in _MODEL_SUFFIXES:
            raise ApiError(400, f"{self.folder.name(path)}: not a model file (.h5)")
        return path

    def _model(self, data: dict) -> tuple[Path, _LoadedModel]:
        path = self._model_path(data)

        def load():
            model = self._read_model(path)
            directions, note = self._emotion_models(path, model)
            scans, scans_note = self._training_scans(path, model)
            return _LoadedModel(model, directions, note, scans, scans_note)

        return path, self.folder.models.get(path, load, ("explorer",))

    def model_info(self, data: dict) -> Response:
        """A model's size, the sliders' sigmas and its emotion directions."""
        path, loaded = self._model(data)
        model = loaded.model
        colour = model.colour
        directions = loaded.emotions.directions
        expression = model.expression
        expression_info = {"expression_components": 0}
        if expression is not None:
            expression_info = {
                "expression_components": expression.n_components,
                "expression_sigma_mm": expression.stddevs[:N_SLIDERS] / np.sqrt(model.n_points),
                # the coefficients of the neutral face (zero offset from the identity)
                "expression_neutral": expression.project(np.zeros(3 * model.n_points)),
                "blendshapes": list(model.blendshape_names),
                "blendshape_range": BLENDSHAPE_RANGE,
                "scans": loaded.scans,
                "scans_note": loaded.scans_note,
            }
        return Response.json(
            {
                "path": self.folder.name(path),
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
                "emotions": list(directions),
                # sigma-unit coefficients of each direction (the page adds w times them)
                "emotion_directions": {
                    name: {"shape": d.shape, "colour": d.colour} for name, d in directions.items()
                },
                "emotion_range": EMOTION_RANGE,
                "emotion_note": loaded.emotion_note,
                "landmarks": 0 if model.landmark_indices is None else len(model.landmark_indices),
                **expression_info,
            }
        )

    def model_data(self, data: dict) -> Response:
        """The model as typed arrays, sent once: the explorer morphs it in the browser.

        Arrays: ``triangles`` (M, 3) uint32; ``shape_mean`` (N, 3) float32 mm;
        ``shape_basis`` (K, N, 3) float32, component ``i`` times its sigma (mm), so the
        face of sigma-unit coefficients ``c`` is ``shape_mean + sum_i c_i shape_basis[i]``
        (:meth:`~morphable.model.model.SubModel.vector`); ``colour_mean`` and
        ``colour_basis`` likewise in RGB [0, 1] (clip to [0, 1] to draw), when the model
        has colour; ``expression_mean`` (N, 3) and ``expression_basis`` (M, N, 3) float32
        mm likewise (the offset ``expression.vector(e)`` is added to the identity face) and
        ``blendshapes`` (B, N, 3) float32 mm (``meta.blendshapes`` names them), when the
        model has an expression part; ``landmark_indices`` (L,) uint32 when it has
        landmarks. ``K`` is every
        component, or the leading ones whose basis fits :data:`MAX_BASIS_BYTES`
        (``meta.shape_components`` / ``colour_components`` against the model's
        ``shape_total`` / ``colour_total``; ``expression_components`` /
        ``expression_total``).

        ``part=mean`` sends all but the bases, ``part=basis`` only the bases (same
        meta), so that a page draws the mean face before the larger basis has arrived;
        default both. ``part=mean`` is read with
        :func:`~morphable.model.h5.read_model_mean_h5` (the means, triangles and
        landmarks, not the bases), so its answer does not wait for the whole model to be
        read and checked; its bytes are those the whole model gives.
        """
        from morphable.model.h5 import read_model_mean_h5
        from morphable.viz.render import framing_for

        path = self._model_path(data)
        part = request_field(data, "part", str, "all")
        if part not in _MODEL_PARTS:
            raise ApiError(400, f"part must be one of {', '.join(_MODEL_PARTS)}, got {part!r}")

        def sent(n_points: int, n_components: int) -> int:
            return min(n_components, MAX_BASIS_BYTES // max(1, n_points * 3 * 4))

        def mean_arrays(mean) -> dict:
            """Every array but the bases, float32 / uint32, from a ModelMean."""
            arrays = {"triangles": mean.triangles.astype(np.uint32),
                      "shape_mean": mean.shape_mean.astype(np.float32)}  # fmt: skip
            if mean.colour_mean is not None:
                arrays["colour_mean"] = mean.colour_mean.astype(np.float32)
            if mean.expression_mean is not None:
                arrays["expression_mean"] = mean.expression_mean.astype(np.float32)
                if mean.blendshapes is not None:
                    arrays["blendshapes"] = mean.blendshapes.astype(np.float32)
            if mean.landmark_indices is not None and len(mean.landmark_indices):
                arrays["landmark_indices"] = mean.landmark_indices.astype(np.uint32)
            return arrays

        def meta_for(mean, framing) -> dict:
            n = mean.n_points
            return {
                "path": self.folder.name(path),
                "n_points": n,
                "shape_components": sent(n, mean.shape_components),
                "shape_total": mean.shape_components,
                "colour_components": sent(n, mean.colour_components),
                "colour_total": mean.colour_components,
                "expression_components": sent(n, mean.expression_components),
                "expression_total": mean.expression_components,
                "blendshapes": list(mean.blendshape_names),
                "centre": list(framing.centre),
                "radius": framing.radius,
            }

        def pack_mean() -> bytes:
            mean = read_model_mean_h5(path)
            meta = meta_for(mean, framing_for(mean.mesh()))
            return pack_arrays(mean_arrays(mean), clean_json(meta))

        def pack() -> bytes:
            model = self._model(data)[1].model
            n = model.n_points
            parts = (("shape", model.shape), ("colour", model.colour),
                     ("expression", model.expression))  # fmt: skip
            bases = {}
            for name, sub in parts:
                if sub is not None:
                    k = sent(n, sub.n_components)
                    basis = (sub.basis[:, :k] * sub.stddevs[:k]).T.reshape(k, n, 3)
                    bases[f"{name}_basis"] = basis.astype(np.float32)
            mean = _model_mean(model)
            arrays = bases
            if part == "all":  # the order of the arrays in the answer: each mean, its basis
                means = mean_arrays(mean)
                order = ("triangles", "shape_mean", "shape_basis", "colour_mean",
                         "colour_basis", "expression_mean", "expression_basis",
                         "blendshapes", "landmark_indices")  # fmt: skip
                arrays = {key: {**means, **bases}[key] for key in order
                          if key in means or key in bases}  # fmt: skip
            meta = meta_for(mean, framing_for(model.mean_mesh()))
            return pack_arrays(arrays, clean_json(meta))

        body = self.folder.bodies.get(path, pack_mean if part == "mean" else pack,
                                      ("model", part))  # fmt: skip
        return Response(200, CONTENT_TYPE, body, {"Cache-Control": "no-cache"})

    def _face(self, data: dict) -> _Face:
        path, loaded = self._model(data)
        model = loaded.model
        alpha = _coefficients(data, "shape", model.shape.n_components)
        beta = None
        if model.colour is not None:
            beta = _coefficients(data, "colour", model.colour.n_components)
        weights = _weights(
            data, "emotions", loaded.emotions.directions, EMOTION_RANGE, "emotion direction"
        )
        alpha, beta = apply_emotions(loaded.emotions, weights, alpha, beta)
        expression, blendshapes = None, {}
        if model.expression is not None:
            expression = _coefficients(data, "expression", model.expression.n_components)
            blendshapes = _weights(
                data, "blendshapes", model.blendshape_names, BLENDSHAPE_RANGE, "blendshape"
            )
        elif data.get("expression") or data.get("blendshapes"):
            raise ApiError(400, "the model has no expression part")
        return _Face(path, model, alpha, beta, expression, blendshapes)

    def model_face(self, data: dict) -> Response:
        """Render the face of the given coefficients, with its Mahalanobis distance.

        ``mahalanobis`` has ``shape`` (the identity, for a model with an expression
        part), ``colour``, ``expression`` and ``joint`` (all of them together: the parts
        are independent ``N(0, I)``); blendshape weights are not counted (they lie
        outside the Gaussian).
        """
        face = self._face(data)
        mesh = face.mesh()
        show = request_field(data, "landmarks", bool, False) and mesh.landmarks is not None
        image = render_view(
            mesh,
            request_camera(data),
            wireframe=request_field(data, "wireframe", bool, False),
            textured=request_field(data, "textured", bool, True),
            landmarks=mesh.landmarks.points if show else None,
        )
        parts = [("shape", face.shape), ("colour", face.colour), ("expression", face.expression)]
        parts = [(name, c) for name, c in parts if c is not None]
        stats = {}
        for name, c in parts:
            d, p = face.model.mahalanobis(c)
            stats[name] = {"distance": float(d), "probability": float(p), "k": len(c)}
        if len(parts) > 1:
            joint = np.concatenate([c for _, c in parts])
            d, p = face.model.mahalanobis(joint)
            stats["joint"] = {"distance": float(d), "probability": float(p), "k": len(joint)}
        return Response.json({"image": png_data_url(image), "mahalanobis": stats})

    def model_sample(self, data: dict) -> Response:
        """Random coefficients from the model's Gaussian, within ±3 sigma (thesis 6.5).

        ``shape``, ``colour`` and, for a model with an expression part, ``expression``
        (:meth:`~morphable.model.model.MorphableModel.sample_face_coefficients`).
        """
        from morphable.model.model import BoxRegion

        _, loaded = self._model(data)
        seed = request_field(data, "seed", float, None)
        rng = np.random.default_rng(None if seed is None else int(abs(seed)))
        c = loaded.model.sample_face_coefficients(rng, clip=BoxRegion(SIGMA_RANGE))
        answer = {"shape": c.identity, "colour": c.colour}
        if c.expression is not None:
            answer["expression"] = c.expression
        return Response.json(answer)

    def model_export(self, data: dict) -> Response:
        """The current face as a PLY or OBJ download (nothing is written under the folder)."""
        from morphable.io import write_mesh

        face = self._face(data)
        path = face.path
        kind = request_field(data, "format", str, "ply").lower()
        if kind not in ("ply", "obj"):
            raise ApiError(400, f"format must be ply or obj, got {kind!r}")
        mesh = face.mesh()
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
            {
                "Content-Disposition": f'attachment; filename="{filename}"; '
                f"filename*=UTF-8''{quote(filename)}"
            },
        )

"""Model explorer: a model's sliders, its basis for the browser, faces and exports.

Routes ``/api/models``, ``/api/model``, ``/api/model/data``, ``/api/model/face``,
``/api/model/sample`` and ``/api/model/export`` (:class:`Explorer`). Exports of model
faces are built in a temporary folder outside the served one and sent as a download.

Emotion directions
    A model file stores its training faces' emotion labels but not their coefficients.
    Where it has two or more labels and single-emotion models of the same topology lie
    beside it (``morphable build`` writes ``model.h5`` and ``models/<emotion>.h5``;
    :func:`~morphable.serve.artefacts.emotion_model_files`), the directions are those of
    :func:`morphable.model.directions.emotion_directions`: the mean of ``e``'s model
    minus the mean of the ``neutral`` model (or, without one, minus this model's mean),
    projected onto this model's components (sigma units, shape and colour separately).
    A slider weight ``w`` adds ``w`` times that direction to the face
    (:func:`~morphable.model.directions.apply_emotions`). Without labels or such models
    the sliders are hidden and the reason is given.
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

__all__ = ["EMOTION_RANGE", "MAX_BASIS_BYTES", "MAX_COEFFICIENT", "N_SLIDERS", "SIGMA_RANGE",
           "Explorer"]  # fmt: skip

_MODEL_SUFFIXES = (".h5",)
#: Sliders shown per sub-model, and their range in sigma units.
N_SLIDERS = 10
SIGMA_RANGE = 3.0
#: Largest |coefficient| accepted from a request, sigma units.
MAX_COEFFICIENT = 10.0
#: Range of an emotion slider's weight.
EMOTION_RANGE = (-1.0, 2.0)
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


@dataclass(frozen=True, eq=False)
class _LoadedModel:
    model: object  # MorphableModel
    emotions: EmotionDirections
    emotion_note: str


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
            return _LoadedModel(model, directions, note)

        return path, self.folder.models.get(path, load, ("explorer",))

    def model_info(self, data: dict) -> Response:
        """A model's size, the sliders' sigmas and its emotion directions."""
        path, loaded = self._model(data)
        model = loaded.model
        colour = model.colour
        directions = loaded.emotions.directions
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

        def mean_arrays(triangles, shape_mean, colour_mean, landmark_indices) -> dict:
            arrays = {"triangles": triangles.astype(np.uint32),
                      "shape_mean": shape_mean.astype(np.float32)}  # fmt: skip
            if colour_mean is not None:
                arrays["colour_mean"] = colour_mean.astype(np.float32)
            if landmark_indices is not None and len(landmark_indices):
                arrays["landmark_indices"] = landmark_indices.astype(np.uint32)
            return arrays

        def meta_for(n_points: int, k_shape: int, k_colour: int, framing) -> dict:
            return {
                "path": self.folder.name(path),
                "n_points": n_points,
                "shape_components": sent(n_points, k_shape),
                "shape_total": k_shape,
                "colour_components": sent(n_points, k_colour),
                "colour_total": k_colour,
                "centre": list(framing.centre),
                "radius": framing.radius,
            }

        def pack_mean() -> bytes:
            mean = read_model_mean_h5(path)
            arrays = mean_arrays(mean.triangles, mean.shape_mean, mean.colour_mean,
                                 mean.landmark_indices)  # fmt: skip
            meta = meta_for(mean.n_points, mean.shape_components, mean.colour_components,
                            framing_for(mean.mesh()))  # fmt: skip
            return pack_arrays(arrays, clean_json(meta))

        def pack() -> bytes:
            model = self._model(data)[1].model
            n = model.n_points
            colour = model.colour
            bases = {}
            for name, sub in (("shape", model.shape), ("colour", colour)):
                if sub is not None:
                    k = sent(n, sub.n_components)
                    basis = (sub.basis[:, :k] * sub.stddevs[:k]).T.reshape(k, n, 3)
                    bases[f"{name}_basis"] = basis.astype(np.float32)
            arrays = bases
            if part == "all":  # the order of the arrays in the answer: each mean, its basis
                arrays = mean_arrays(model.triangles, model.shape.mean.reshape(n, 3),
                                     None if colour is None else colour.mean.reshape(n, 3),
                                     model.landmark_indices)  # fmt: skip
                order = ("triangles", "shape_mean", "shape_basis", "colour_mean",
                         "colour_basis", "landmark_indices")  # fmt: skip
                arrays = {key: {**arrays, **bases}[key] for key in order
                          if key in arrays or key in bases}  # fmt: skip
            meta = meta_for(n, model.shape.n_components,
                            0 if colour is None else colour.n_components,
                            framing_for(model.mean_mesh()))  # fmt: skip
            return pack_arrays(arrays, clean_json(meta))

        body = self.folder.bodies.get(path, pack_mean if part == "mean" else pack,
                                      ("model", part))  # fmt: skip
        return Response(200, CONTENT_TYPE, body, {"Cache-Control": "no-cache"})

    def _face(self, data: dict) -> tuple[Path, object, np.ndarray, np.ndarray | None]:
        path, loaded = self._model(data)
        model = loaded.model
        alpha = _coefficients(data, "shape", model.shape.n_components)
        beta = None
        if model.colour is not None:
            beta = _coefficients(data, "colour", model.colour.n_components)
        weights = request_field(data, "emotions", dict, {})
        for emotion, weight in weights.items():
            if emotion not in loaded.emotions.directions:
                raise ApiError(400, f"the model has no emotion direction {emotion!r}")
            if (
                isinstance(weight, bool)
                or not isinstance(weight, int | float)
                or not (EMOTION_RANGE[0] <= weight <= EMOTION_RANGE[1])
            ):
                raise ApiError(400, f"emotion weight must be a number in {list(EMOTION_RANGE)}")
        alpha, beta = apply_emotions(loaded.emotions, weights, alpha, beta)
        return path, model, alpha, beta

    def model_face(self, data: dict) -> Response:
        """Render the face of the given coefficients, with its Mahalanobis distance."""
        _, model, alpha, beta = self._face(data)
        mesh = model.instance(alpha, beta)
        show = request_field(data, "landmarks", bool, False) and mesh.landmarks is not None
        image = render_view(
            mesh,
            request_camera(data),
            wireframe=request_field(data, "wireframe", bool, False),
            textured=request_field(data, "textured", bool, True),
            landmarks=mesh.landmarks.points if show else None,
        )
        stats = {}
        for name, c in (("shape", alpha), ("colour", beta)):
            if c is not None:
                d, p = model.mahalanobis(c)
                stats[name] = {"distance": float(d), "probability": float(p), "k": len(c)}
        if beta is not None:
            d, p = model.mahalanobis(np.concatenate([alpha, beta]))
            stats["joint"] = {
                "distance": float(d),
                "probability": float(p),
                "k": len(alpha) + len(beta),
            }
        return Response.json({"image": png_data_url(image), "mahalanobis": stats})

    def model_sample(self, data: dict) -> Response:
        """Random coefficients from the model's Gaussian, within ±3 sigma (thesis 6.5)."""
        from morphable.model.model import BoxRegion

        _, loaded = self._model(data)
        seed = request_field(data, "seed", float, None)
        rng = np.random.default_rng(None if seed is None else int(abs(seed)))
        alpha, beta = loaded.model.sample_coefficients(rng, clip=BoxRegion(SIGMA_RANGE))
        return Response.json({"shape": alpha, "colour": beta})

    def model_export(self, data: dict) -> Response:
        """The current face as a PLY or OBJ download (nothing is written under the folder)."""
        from morphable.io import write_mesh

        path, model, alpha, beta = self._face(data)
        kind = request_field(data, "format", str, "ply").lower()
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
            {
                "Content-Disposition": f'attachment; filename="{filename}"; '
                f"filename*=UTF-8''{quote(filename)}"
            },
        )

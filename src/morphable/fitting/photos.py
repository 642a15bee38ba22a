"""Synthetic photographs drawn from a model's own distribution, with known truth.

:func:`synthesise_photos` renders faces ``F(alpha, beta)`` of a :class:`MorphableModel`
(coefficients ``N(0, I)`` in sigma units) under a random pose and random SH lighting
over a random background, so a fit (:func:`morphable.fitting.fit.fit_image`) can be
scored against the exact shape, texture, pose, light and 2D landmarks
(:mod:`morphable.fitting.evaluate`). :func:`model_from_prior` builds a small colour
model from a synthetic face prior (:mod:`morphable.synth`) for tests and benchmarks.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from morphable.fitting.fit import FitState, _joint_model, render_state
from morphable.imaging.camera import OrthographicCamera, PerspectiveCamera, camera_from_dict
from morphable.imaging.lighting import SHLighting, sh_from_directional
from morphable.io.atomic import atomic_write
from morphable.io.images import write_image
from morphable.model.model import BoxRegion, MorphableModel, build_model

__all__ = ["PhotoTruth", "face_part", "model_from_prior", "read_truth", "synthesise_photos"]

#: ranges of the random pose, radians: |pitch|, |yaw|, |roll|
_POSE_RANGE = (np.radians(12.0), np.radians(30.0), np.radians(8.0))
#: share of the image height the face's height spans
_FACE_HEIGHT = (0.5, 0.7)
#: per-pixel Gaussian noise of the photographs, RGB units
_NOISE = 2.0 / 255.0


def face_part(topology) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The face of a prior's topology: its face mask and landmark vertices.

    Parameters
    ----------
    topology : FaceTopology
        ``face_mask`` (n,) bool, ``landmarks`` (68,) int, ``triangles`` (m, 3) int.

    Returns
    -------
    kept : (k,) int64
        Prior vertices of the face part, in prior order.
    triangles : (t, 3) int64
        The triangles with every corner kept, indexing ``kept``.
    landmark_indices : (68,) int64
        The landmark vertices, indexing ``kept``.
    """
    keep = np.asarray(topology.face_mask).copy()
    keep[topology.landmarks] = True
    kept = np.flatnonzero(keep)
    remap = np.full(topology.n_points, -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    triangles = remap[topology.triangles[keep[topology.triangles].all(axis=1)]]
    return kept, triangles, remap[topology.landmarks]


def model_from_prior(
    prior,
    *,
    n_faces: int,
    rng: np.random.Generator,
    tangent: bool = False,
    n_components: int | None = None,
) -> MorphableModel:
    """A colour morphable model of ``n_faces`` random neutral subjects of a face prior.

    The model covers the prior's face region (plus any landmark vertex outside it) with
    the triangles among those vertices, and keeps the 68 iBUG landmarks as
    ``landmark_indices``. Colours are each subject's solid albedo at the template
    positions (:meth:`~morphable.synth.albedo.SkinAlbedo.vertex_colours`).

    Parameters
    ----------
    prior : FacePrior or str or path
        Anything :func:`morphable.synth.registry.load_prior` accepts.
    n_faces : int
        Training faces (>= 2).
    rng : numpy.random.Generator
    tangent : bool
        Tangent-space PCA (:func:`~morphable.model.model.build_model`).
    n_components : int, optional
        Truncation.
    """
    from morphable.synth.registry import load_prior

    prior = load_prior(prior)
    topo = prior.topology
    kept, triangles, landmark_indices = face_part(topo)
    no_expression = np.zeros(len(prior.expression("neutral", rng)))
    shapes = np.empty((n_faces, len(kept), 3))
    colours = np.empty((n_faces, len(kept), 3))
    template = topo.points[kept]
    for i in range(n_faces):
        shapes[i] = prior.shape(prior.sample_identity(rng), no_expression)[kept]
        colours[i] = prior.albedo(rng).vertex_colours(template) / 255.0
    return build_model(
        shapes,
        colours,
        triangles,
        tangent=tangent,
        n_components=n_components,
        landmark_indices=landmark_indices,
        landmark_names=[str(i) for i in range(68)],
    )


@dataclass(frozen=True, eq=False)
class PhotoTruth:
    """Ground truth of one synthetic photograph.

    Attributes
    ----------
    alpha, beta : (K_s,), (K_c,) float64
        Shape and colour coefficients, sigma units.
    camera : OrthographicCamera or PerspectiveCamera
    lighting : SHLighting
    landmarks : (68, 2) float64
        True 2D landmarks (projected landmark vertices), pixels.
    landmarks_visible : (68,) bool
    size : (width, height)
    expression : (M,) float64 or None
        Expression coefficients, sigma units, for photographs of a model with an
        expression part (the face is ``instance(alpha, expression=expression)``).
    """

    alpha: np.ndarray
    beta: np.ndarray
    camera: OrthographicCamera | PerspectiveCamera
    lighting: SHLighting
    landmarks: np.ndarray
    landmarks_visible: np.ndarray
    size: tuple[int, int]
    expression: np.ndarray | None = None


def _background(width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """Random gradient plus smooth noise, (h, w, 3) float in [0, 1]."""
    from scipy import ndimage

    y, x = np.mgrid[0:height, 0:width] / max(width, height)
    a, b = rng.uniform(0.1, 0.9, size=(2, 3))
    angle = rng.uniform(0, 2 * np.pi)
    t = (np.cos(angle) * x + np.sin(angle) * y)[..., None]
    t = (t - t.min()) / max(np.ptp(t), 1e-9)
    grad = a + (b - a) * t
    noise = ndimage.gaussian_filter(rng.standard_normal((height, width, 3)), (6, 6, 0))
    noise /= max(noise.std(), 1e-9)
    return np.clip(grad + 0.08 * noise, 0.0, 1.0)


def _random_view(
    model: MorphableModel,
    width: int,
    height: int,
    rng: np.random.Generator,
    kind: str,
    alpha: np.ndarray,
):
    angles = tuple(rng.uniform(-r, r) for r in _POSE_RANGE)
    points = model.shape.vector(alpha).reshape(-1, 3)
    span = np.ptp(points[:, 1])
    scale = rng.uniform(*_FACE_HEIGHT) * height / span
    centre = np.array([width, height]) / 2.0 + rng.uniform(-0.08, 0.08, 2) * [width, height]
    ortho = OrthographicCamera(angles, scale, (0.0, 0.0))
    offset = centre - ortho.project(points.mean(axis=0, keepdims=True))[0]
    ortho = OrthographicCamera(angles, scale, tuple(offset))
    if kind == "orthographic":
        return ortho
    focal = 1.5 * max(width, height)
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    depth = focal / scale
    t = ((offset[0] - cx) / scale, -(offset[1] - cy) / scale, -depth)
    return PerspectiveCamera(angles, t, focal, (cx, cy))


def _random_light(rng: np.random.Generator) -> SHLighting:
    direction = np.array([rng.uniform(-0.7, 0.7), rng.uniform(-0.2, 0.7), 1.0])
    tint = rng.uniform(0.9, 1.1, size=3)
    ambient = rng.uniform(0.35, 0.6) * tint
    diffuse = rng.uniform(0.5, 0.8) * tint
    return sh_from_directional(ambient, diffuse, direction)


def _save_npz(path: Path, arrays: dict) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    with atomic_write(path, "wb") as handle:
        handle.write(buffer.getbuffer())


def synthesise_photos(
    model: MorphableModel,
    out: Path,
    *,
    n: int,
    seed: int,
    size: tuple[int, int] = (640, 480),
    camera: Literal["orthographic", "perspective"] = "orthographic",
) -> list[Path]:
    """Render ``n`` photographs of random faces of ``model`` with known truth.

    Writes ``OUT/<i>.png`` (RGB), ``OUT/<i>.truth.json`` (camera, lighting, size, seed)
    and ``OUT/<i>.truth.npz`` (``alpha``, ``beta``, ``sh`` (3, 9), ``landmarks`` (68, 2)
    pixels, ``landmarks_visible`` (68,)), every file atomically; ``<i>`` is zero-padded.
    Coefficients are ``N(0, I)`` clipped to ±3 sigma; pose within ±12° pitch, ±30° yaw,
    ±8° roll; SH light from an ambient plus directional light; a random gradient and
    noise background; Gaussian pixel noise of 2/255.

    Parameters
    ----------
    model : MorphableModel
        With a colour model and 68 landmark vertices.
    out : path
        Output folder (created).
    n : int
        Number of photographs.
    seed : int
        Photo ``i`` uses ``numpy.random.default_rng([seed, i])``.
    size : (width, height)
    camera : {"orthographic", "perspective"}

    Returns
    -------
    list of Path
        The PNG files, in order.
    """
    from morphable.imaging.render import visible_vertices

    if model.colour is None or model.landmark_indices is None or len(model.landmark_indices) != 68:
        raise ValueError("the model needs a colour model and 68 landmark vertices")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    width, height = (int(v) for v in size)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    digits = max(3, len(str(max(n - 1, 0))))
    paths = []
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        alpha = BoxRegion(3.0).clip(rng.standard_normal(model.shape.n_components))
        beta = BoxRegion(3.0).clip(rng.standard_normal(model.colour.n_components))
        shown, shown_alpha, gamma = model, alpha, None
        if model.expression is not None:  # a random expression too, rendered as the sum
            gamma = BoxRegion(3.0).clip(rng.standard_normal(model.expression.n_components))
            shown = _joint_model(model)
            face = model.shape.vector(alpha) + model.expression.vector(gamma)
            shown_alpha = shown.shape.project(face)  # exact: the face is in the joint span
        cam = _random_view(shown, width, height, rng, camera, shown_alpha)
        light = _random_light(rng)
        state = FitState(cam, shown_alpha, beta, light)
        background = _background(width, height, rng)
        rendering = render_state(shown, state, width, height, background=background)
        image = rendering.image + rng.normal(0.0, _NOISE, rendering.image.shape)
        photo = np.round(np.clip(image, 0, 1) * 255).astype(np.uint8)
        points = shown.shape.vector(shown_alpha).reshape(-1, 3)
        lm = cam.project(points[model.landmark_indices])
        visible = visible_vertices(
            cam.screen(points), model.triangles, width, height, perspective=cam.perspective
        )[model.landmark_indices]
        stem = f"{i:0{digits}d}"
        png = out / f"{stem}.png"
        _save_npz(
            out / f"{stem}.truth.npz",
            {
                "alpha": alpha,
                "beta": beta,
                "sh": light.coefficients,
                "landmarks": lm,
                "landmarks_visible": visible,
                **({} if gamma is None else {"expression": gamma}),
            },
        )
        with atomic_write(out / f"{stem}.truth.json", "w", encoding="utf-8") as handle:
            json.dump(
                {
                    "image": png.name,
                    "size": [width, height],
                    "seed": [seed, i],
                    "camera": cam.to_dict(),
                    "lighting": light.to_dict(),
                    "n_alpha": len(alpha),
                    "n_beta": len(beta),
                },
                handle,
                indent=2,
            )
        write_image(png, photo)
        paths.append(png)
    return paths


def read_truth(png: Path) -> PhotoTruth:
    """The :class:`PhotoTruth` written beside ``png`` by :func:`synthesise_photos`."""
    png = Path(png)
    stem = png.with_suffix("")
    meta_path = stem.with_name(stem.name + ".truth.json")
    npz_path = stem.with_name(stem.name + ".truth.npz")
    from morphable.errors import FormatError

    for p in (meta_path, npz_path):
        if not p.is_file():
            raise FormatError(p, "missing ground truth file")
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    with np.load(npz_path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    return PhotoTruth(
        alpha=arrays["alpha"],
        beta=arrays["beta"],
        camera=camera_from_dict(meta["camera"]),
        lighting=SHLighting(arrays["sh"]),
        landmarks=arrays["landmarks"],
        landmarks_visible=arrays["landmarks_visible"].astype(bool),
        size=tuple(meta["size"]),
        expression=arrays.get("expression"),
    )

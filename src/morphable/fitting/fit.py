"""Fitting a morphable model to one photograph: landmarks, then five stages (thesis 7.2.1).

Stages (the free parameters of each; energy terms in :mod:`morphable.fitting.stages`):

1. **pose** from the landmark correspondences: a closed-form affine camera projected onto
   the nearest scaled-orthographic one (a Procrustes step), then Levenberg–Marquardt on the
   landmark reprojection error — for a pinhole camera a small Gauss–Newton PnP started from
   that weak-perspective solution;
2. pose **plus the first shape components** from the landmarks, with the Gaussian prior;
3. **lighting** (SH, 27 coefficients) with the mean texture, from the image colours of
   the visible vertices;
4. pose, lighting and **the first shape and texture components** photometrically, with
   the landmark term and both priors;
5. as 4 with **more components**.

Every stage reports its energy per accepted iteration; within a stage it decreases
monotonically (LM with step rejection on a fixed set of visible vertices).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np

from morphable.fitting.camera import Camera, OrthographicCamera, PerspectiveCamera
from morphable.fitting.lighting import PhongLighting, SHLighting, estimate_phong
from morphable.fitting.render import Rendering, render_image, shaded_normals, visible_vertices
from morphable.fitting.stages import (
    N_POSE,
    Layout,
    LMResult,
    Problem,
    levenberg_marquardt,
    prepare_image,
)
from morphable.geometry import Landmarks, TexturedMesh
from morphable.model.model import MorphableModel
from morphable.transforms.rotation import rotation_to_euler

__all__ = [
    "FitConfig",
    "FitProgress",
    "FitState",
    "StageRecord",
    "FitResult",
    "fit_image",
    "initial_pose",
    "render_state",
    "STAGE_NAMES",
]

#: short name of each stage, for progress lines and JSON
STAGE_NAMES = {
    1: "pose",
    2: "pose+shape (landmarks)",
    3: "lighting",
    4: "shape+texture",
    5: "more components",
}
#: iBUG-68 jaw-line points: on the silhouette, not on fixed vertices, in a turned face
JAW = np.arange(17)


@dataclass(frozen=True)
class FitConfig:
    """Options of :func:`fit_image`.

    Parameters
    ----------
    sigma_landmarks : float
        Landmark noise, pixels.
    sigma_image : float
        Colour noise of the photometric term, RGB units in [0, 1].
    max_sigma : float or None
        Shape and colour coefficients are kept within ``±max_sigma`` standard deviations
        (the sensible-face box of thesis 6.5); None leaves them free.
    lighting : {"sh", "phong"}
        ``"sh"``: 9 spherical-harmonics coefficients per channel, refined with shape and
        colour in stages 4-5. ``"phong"``: ambient + directional light with Lambert and
        Phong terms, fitted in stage 3 (non-linear least squares) and held there.
    contour_weight : float
        Weight of the 17 jaw-line landmarks relative to the others.
    landmark_components : int
        Shape components of stage 2.
    photo_components : int
        Shape and texture components of stage 4.
    max_components : int or None
        Components of stage 5 (None: all the model has).
    iterations : (5,) tuple of int
        Maximum accepted LM iterations per stage.
    tol : float
        Relative energy decrease below which a stage stops.
    blur : float
        Gaussian blur of the photograph (pixels) before sampling and differentiating.
    depth_tolerance : float
        Visibility depth tolerance, mm (:func:`~morphable.fitting.render.visible_vertices`).
    min_cos : float
        Vertices whose normal makes ``cos < min_cos`` with the view direction are left
        out of the photometric term (grazing, near the silhouette).
    max_vertices : int
        At most this many visible vertices (an even random subset) in the photometric term.
    outlier_factor : float
        In stages 4 and 5, vertices whose colour residual at the stage's start exceeds
        this times the median are left out (hair, occluders); 0 keeps all.
    focal : float or None
        Pinhole focal length, pixels (None: ``1.5 * max(width, height)``).
    seed : int
        Seed of the vertex subset.
    """

    sigma_landmarks: float = 3.0
    sigma_image: float = 0.3
    max_sigma: float | None = 3.0
    lighting: str = "sh"
    contour_weight: float = 0.5
    landmark_components: int = 10
    photo_components: int = 10
    max_components: int | None = None
    iterations: tuple[int, int, int, int, int] = (30, 30, 5, 15, 15)
    tol: float = 1e-5
    blur: float = 1.0
    depth_tolerance: float = 2.0
    min_cos: float = 0.2
    max_vertices: int = 6000
    outlier_factor: float = 4.0
    focal: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("sigma_landmarks", "sigma_image"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        if len(self.iterations) != 5 or min(self.iterations) < 0:
            raise ValueError("iterations must hold 5 non-negative counts")
        if self.lighting not in ("sh", "phong"):
            raise ValueError(f"lighting must be 'sh' or 'phong', got {self.lighting!r}")
        if self.max_vertices < 1:
            raise ValueError("max_vertices must be >= 1")


class FitProgress(NamedTuple):
    """One progress report: ``stage`` (1-5), ``iteration`` (0 = stage start), ``energy``."""

    stage: int
    iteration: int
    energy: float
    done: bool


@dataclass(frozen=True, eq=False)
class FitState:
    """All fitted parameters at one moment.

    Attributes
    ----------
    camera : OrthographicCamera or PerspectiveCamera
    alpha : (K_s,) float64
        Shape coefficients, sigma units (zeros beyond the fitted ones).
    beta : (K_c,) float64
        Colour coefficients, sigma units.
    lighting : SHLighting or PhongLighting
    """

    camera: Camera
    alpha: np.ndarray
    beta: np.ndarray
    lighting: SHLighting | PhongLighting


@dataclass(frozen=True, eq=False)
class StageRecord:
    """What one stage did.

    Attributes
    ----------
    stage : int
    name : str
    energies : tuple of float
        Energy at the start and after every accepted iteration (decreasing).
    n_alpha, n_beta : int
        Free shape / colour components.
    n_vertices : int
        Vertices in the photometric term (0 for landmark-only stages).
    converged : bool
    seconds : float
    state : FitState
        The parameters at the end of the stage.
    """

    stage: int
    name: str
    energies: tuple[float, ...]
    n_alpha: int
    n_beta: int
    n_vertices: int
    converged: bool
    seconds: float
    state: FitState


@dataclass(frozen=True, eq=False)
class FitResult:
    """The outcome of :func:`fit_image`.

    Attributes
    ----------
    model : MorphableModel
        The model fitted (not copied).
    image : (h, w, 3) uint8
        The photograph.
    landmarks : (68, 2) float64
        The landmarks used, image pixels.
    landmark_source : str
        ``"given"`` or ``"dlib"``.
    stages : tuple of StageRecord
    final : FitState
    fitted_landmarks : (68, 2) float64
        The model's landmark vertices projected by the final camera.
    landmark_error_px : float
        Mean distance between ``fitted_landmarks`` and ``landmarks``, pixels.
    rendering : (h, w, 3) uint8
        The final model rendered (shaded) over black.
    mask : (h, w) bool
        Where the model covers the image.
    mesh_model : TexturedMesh
        The fitted face, model frame (mm), albedo colours.
    mesh_camera : TexturedMesh
        The same in the camera's view frame (mm; :mod:`morphable.fitting.camera`).
    seconds : float
        Wall time of the whole fit.
    extra : dict
        For a model with an expression part (fitted as identity + expression in one,
        :meth:`~morphable.model.model.MorphableModel.joint_shape`; ``model`` and
        ``alpha`` are then that joint model's): ``identity`` (K,) and ``expression``
        (M,) sigma-unit coefficients of the fitted face and its ``neutral`` (N, 3) mm,
        model frame (the identity part alone).
    """

    model: MorphableModel
    image: np.ndarray
    landmarks: np.ndarray
    landmark_source: str
    stages: tuple[StageRecord, ...]
    final: FitState
    fitted_landmarks: np.ndarray
    landmark_error_px: float
    rendering: np.ndarray
    mask: np.ndarray
    mesh_model: TexturedMesh
    mesh_camera: TexturedMesh
    seconds: float
    extra: dict = field(default_factory=dict)

    @property
    def alpha(self) -> np.ndarray:
        """(K_s,) fitted shape coefficients, sigma units."""
        return self.final.alpha

    @property
    def beta(self) -> np.ndarray:
        """(K_c,) fitted colour coefficients, sigma units."""
        return self.final.beta

    @property
    def camera(self) -> Camera:
        return self.final.camera

    @property
    def lighting(self) -> SHLighting:
        return self.final.lighting

    @property
    def energies(self) -> list[list[float]]:
        """Per stage, the energy at its start and after each accepted iteration."""
        return [list(s.energies) for s in self.stages]

    def stage(self, number: int) -> StageRecord:
        """The record of stage ``number`` (``KeyError`` if it did not run)."""
        for s in self.stages:
            if s.stage == number:
                return s
        raise KeyError(f"stage {number} did not run; ran {[s.stage for s in self.stages]}")

    def to_dict(self) -> dict:
        """JSON-ready parameters and diagnostics (with ``identity`` and ``expression``
        coefficients for a model with an expression part)."""
        split = {
            key: np.asarray(self.extra[key]).tolist()
            for key in ("identity", "expression")
            if key in self.extra
        }
        return {
            **split,
            "alpha": self.alpha.tolist(),
            "beta": self.beta.tolist(),
            "camera": self.camera.to_dict(),
            "lighting": self.lighting.to_dict(),
            "landmark_source": self.landmark_source,
            "landmark_error_px": self.landmark_error_px,
            "landmarks": self.landmarks.tolist(),
            "fitted_landmarks": self.fitted_landmarks.tolist(),
            "image_size": [int(self.image.shape[1]), int(self.image.shape[0])],
            "seconds": self.seconds,
            "stages": [
                {
                    "stage": s.stage,
                    "name": s.name,
                    "energies": list(s.energies),
                    "n_alpha": s.n_alpha,
                    "n_beta": s.n_beta,
                    "n_vertices": s.n_vertices,
                    "converged": s.converged,
                    "seconds": s.seconds,
                }
                for s in self.stages
            ],
        }


# -- stage 1: closed-form pose -----------------------------------------------------------
def initial_pose(
    points: np.ndarray,
    targets: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    kind: Literal["orthographic", "perspective"] = "orthographic",
    focal: float = 1000.0,
    principal_point: tuple[float, float] = (0.0, 0.0),
) -> Camera:
    """Closed-form camera from 3D-2D landmark correspondences (start of stage 1).

    Fits an affine camera ``x = A p + b`` by weighted least squares and takes the
    nearest scaled rotation (SVD of ``A``'s rows, the Procrustes step); for a pinhole
    camera, the weak-perspective equivalent at depth ``focal / scale``.

    Parameters
    ----------
    points : (L, 3) float64
        Model landmarks, mm, model frame.
    targets : (L, 2) float64
        Image landmarks, pixels.
    weights : (L,) float64, optional
    kind : {"orthographic", "perspective"}
    focal, principal_point
        Pinhole intrinsics (pixels).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> p = rng.normal(size=(20, 3)) * 40
    >>> true = OrthographicCamera((0.1, -0.3, 0.05), 2.5, (300.0, 200.0))
    >>> cam = initial_pose(p, true.project(p))
    >>> bool(np.allclose(cam.params, true.params))
    True
    """
    p = np.asarray(points, dtype=np.float64)
    x = np.asarray(targets, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or x.shape != (len(p), 2) or len(p) < 4:
        raise ValueError(f"need (L>=4, 3) points and (L, 2) targets, got {p.shape}, {x.shape}")
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    design = np.column_stack([p, np.ones(len(p))]) * np.sqrt(w)[:, None]
    solution, *_ = np.linalg.lstsq(design, x * np.sqrt(w)[:, None], rcond=None)
    a = solution[:3].T  # (2, 3): u = a0 . p + b0, v = a1 . p + b1
    b = solution[3]
    m = np.stack([a[0], -a[1]])  # ~ s [R0; R1]
    u, s, vt = np.linalg.svd(m, full_matrices=False)
    rows = u @ vt
    rotation = np.vstack([rows, np.cross(rows[0], rows[1])])
    scale = float(s.mean())
    angles = rotation_to_euler(rotation)
    ortho = OrthographicCamera(angles, scale, tuple(b))
    if kind == "orthographic":
        return ortho
    if kind != "perspective":
        raise ValueError(f"camera must be 'orthographic' or 'perspective', got {kind!r}")
    depth = focal / scale
    cx, cy = principal_point
    t = ((b[0] - cx) / scale, -(b[1] - cy) / scale, -depth)
    return PerspectiveCamera(angles, t, focal, principal_point)


# -- helpers -----------------------------------------------------------------------------
def _landmark_inputs(model: MorphableModel, landmarks) -> tuple[np.ndarray, np.ndarray]:
    if model.landmark_indices is None or len(model.landmark_indices) != 68:
        raise ValueError(
            "the model needs the 68 iBUG landmark vertices (landmark_indices of length 68) "
            "to be fitted to image landmarks"
        )
    pts = landmarks.points if isinstance(landmarks, Landmarks) else np.asarray(landmarks)
    pts = np.asarray(pts, dtype=np.float64)
    if pts.shape != (68, 2) or not np.isfinite(pts).all():
        raise ValueError(f"landmarks must be 68 finite image points (68, 2), got {pts.shape}")
    return np.asarray(model.landmark_indices), pts


def render_state(
    model: MorphableModel,
    state: FitState,
    width: int,
    height: int,
    *,
    background: np.ndarray | None = None,
) -> Rendering:
    """Render the shaded model instance of ``state`` through its camera."""
    points = model.shape.vector(state.alpha).reshape(-1, 3)
    cam = state.camera
    albedo = model.colour.vector(state.beta).reshape(-1, 3)
    normals = shaded_normals(points, model.triangles, cam.rotation)
    colours = state.lighting.shade(albedo, normals)
    return render_image(
        cam.screen(points),
        model.triangles,
        colours,
        width,
        height,
        perspective=cam.perspective,
        background=background,
    )


def _photo_vertices(
    model: MorphableModel,
    state: FitState,
    width: int,
    height: int,
    config: FitConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    points = model.shape.vector(state.alpha).reshape(-1, 3)
    cam = state.camera
    screen = cam.screen(points)
    visible = visible_vertices(
        screen,
        model.triangles,
        width,
        height,
        perspective=cam.perspective,
        tolerance=config.depth_tolerance,
    )
    normals = shaded_normals(points, model.triangles, cam.rotation)
    cos = np.sum(normals * cam.view_directions(points), axis=1)
    idx = np.flatnonzero(visible & (cos >= config.min_cos))
    if len(idx) > config.max_vertices:
        idx = np.sort(rng.choice(idx, config.max_vertices, replace=False))
    return idx


def _box_projection(layout: Layout, max_sigma: float | None):
    """Clip shape and colour coefficients to ``±max_sigma`` (thesis 6.5), or None."""
    if max_sigma is None:
        return None

    def project(theta: np.ndarray) -> np.ndarray:
        for part in (layout.shape_slice, layout.colour_slice):
            np.clip(theta[part], -max_sigma, max_sigma, out=theta[part])
        return theta

    return project


#: The Phong light before stage 3: the albedo as it is (like ``SHLighting.ambient(1)``).
AMBIENT_PHONG = PhongLighting(np.ones(3), np.zeros(3), np.array([0.0, 0.0, 1.0]))


def _fit_phong(problem: Problem, theta: np.ndarray, energy: float):
    """Stage 3 with Phong lighting: least-squares ambient, diffuse, direction, specular.

    The new light is kept only if it lowers the stage's energy, so the stage's energies
    decrease like those of the Levenberg-Marquardt stages.
    """
    albedo, normals, observed, weights = problem.photometric_samples(theta)
    start = PhongLighting(np.full(3, 0.6), np.full(3, 0.4), np.array([0.0, 0.0, 1.0]))
    light = estimate_phong(albedo, normals, observed, weights=weights, initial=start)
    trial = replace(problem, phong=light)
    e_trial = trial.energy(theta)
    if e_trial < energy:
        return trial, LMResult(theta, (energy, e_trial), True)
    return problem, LMResult(theta, (energy,), True)


def _theta(layout: Layout, state: FitState) -> np.ndarray:
    theta = np.zeros(layout.size)
    theta[:N_POSE] = state.camera.params
    theta[layout.shape_slice] = state.alpha
    theta[layout.colour_slice] = state.beta
    if isinstance(state.lighting, SHLighting):
        theta[layout.light_slice] = state.lighting.params
    return theta


def _state(problem: Problem, theta: np.ndarray) -> FitState:
    cam, alpha, beta, light = problem.split(theta)
    return FitState(cam, alpha.copy(), beta.copy(), light)


def fit_image(
    model: MorphableModel,
    image: np.ndarray,
    *,
    landmarks: Landmarks | np.ndarray | None = None,
    stages: Sequence[int] = (1, 2, 3, 4, 5),
    camera: Literal["orthographic", "perspective"] = "orthographic",
    config: FitConfig | None = None,
    progress: Callable[[FitProgress], None] | None = None,
) -> FitResult:
    """Fit ``model`` to a photograph in up to five stages (thesis 7.2.1).

    Parameters
    ----------
    model : MorphableModel
        With a colour model and the 68 iBUG landmark vertices.
    image : (h, w, 3) uint8
        RGB photograph, row 0 at the top.
    landmarks : Landmarks or (68, 2) float, optional
        iBUG-68 image landmarks (pixels, x right, y down). None: detected with dlib
        (:func:`morphable.landmarks.detect.detect_landmarks`).
    stages : sequence of int
        Stages to run, a sorted subset of 1..5 that contains 1.
    camera : {"orthographic", "perspective"}
    config : FitConfig, optional
    progress : callable, optional
        Called with a :class:`FitProgress` at the start of every stage, after every
        accepted iteration and at the end of every stage (``done=True``).

    Returns
    -------
    FitResult

    Raises
    ------
    ValueError
        Bad image, landmarks, stages or model; or no face found by the detector.
    """
    t_start = time.perf_counter()
    config = config or FitConfig()
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image must be (h, w, 3) uint8, got {img.shape} {img.dtype}")
    if model.colour is None:
        raise ValueError("the model has no colour model: photometric fitting needs one")
    parts = None
    if model.expression is not None:
        # identity + expression: fit their sum as one shape model, split the fitted face
        parts, model = model, _joint_model(model)
    stages = tuple(int(s) for s in stages)
    if not stages or stages != tuple(sorted(set(stages))) or stages[0] != 1 or stages[-1] > 5:
        raise ValueError(f"stages must be a sorted subset of 1..5 containing 1, got {stages}")
    if camera not in ("orthographic", "perspective"):
        raise ValueError(f"camera must be 'orthographic' or 'perspective', got {camera!r}")
    source = "given"
    if landmarks is None:
        from morphable.landmarks.detect import detect_landmarks

        detection = detect_landmarks(img)
        if not detection.found:
            raise ValueError(f"no landmarks given and dlib found none: {detection.reason}")
        landmarks = detection.landmarks
        source = "dlib"
    lm_vertices, lm_targets = _landmark_inputs(model, landmarks)
    height, width = img.shape[:2]
    lm_weights = np.ones(68)
    lm_weights[JAW] = config.contour_weight

    layout = Layout(model.shape.n_components, model.colour.n_components)
    prepared = prepare_image(img, blur=config.blur)
    focal = config.focal or 1.5 * max(width, height)
    mean = model.shape.vector().reshape(-1, 3)
    cam0 = initial_pose(
        mean[lm_vertices],
        lm_targets,
        weights=lm_weights,
        kind=camera,
        focal=focal,
        principal_point=((width - 1) / 2.0, (height - 1) / 2.0),
    )
    state = FitState(
        cam0, np.zeros(layout.n_shape), np.zeros(layout.n_colour), SHLighting.ambient(1.0)
    )
    rng = np.random.default_rng(config.seed)
    k_all = config.max_components
    empty = np.zeros(0, dtype=np.int64)
    records = []
    for number in stages:
        t0 = time.perf_counter()
        pose, light, use_lm = True, False, True
        n_alpha = n_beta = 0
        photometric = False
        if number == 2:
            n_alpha = config.landmark_components
        elif number == 3:
            pose, light, use_lm, photometric = False, True, False, True
        elif number in (4, 5):
            k = (
                config.photo_components
                if number == 4
                else (k_all or max(layout.n_shape, layout.n_colour))
            )
            n_alpha, n_beta = k, k
            light, photometric = True, True
        phong = config.lighting == "phong"
        if phong:
            light = False  # the Phong light is fitted in closed form in stage 3
        n_alpha = min(n_alpha, layout.n_shape)
        n_beta = min(n_beta, layout.n_colour)
        if number in (4, 5):  # keep what earlier stages fitted free
            n_alpha = max(n_alpha, int(np.count_nonzero(state.alpha)))
        vertices = (
            _photo_vertices(model, state, width, height, config, rng) if photometric else empty
        )
        weights = np.ones(len(vertices))
        problem = Problem(
            model=model,
            camera=state.camera,
            layout=layout,
            free=layout.free(pose=pose, n_alpha=n_alpha, n_beta=n_beta, light=light),
            prepared=prepared,
            landmark_vertices=lm_vertices,
            landmark_targets=lm_targets,
            landmark_weights=lm_weights,
            sigma_landmarks=config.sigma_landmarks,
            photo_vertices=vertices,
            photo_weights=weights,
            sigma_image=config.sigma_image,
            use_landmarks=use_lm,
            phong=state.lighting if isinstance(state.lighting, PhongLighting) else None,
        )
        if phong and problem.phong is None:
            problem = replace(problem, phong=AMBIENT_PHONG)
        theta = _theta(layout, state)
        if photometric and number >= 4 and config.outlier_factor > 0 and len(vertices):
            r = problem.residuals(theta)
            n_lm = 2 * len(lm_vertices) if use_lm else 0
            per_vertex = np.linalg.norm(r[n_lm : n_lm + 3 * len(vertices)].reshape(-1, 3), axis=1)
            keep = per_vertex <= config.outlier_factor * max(np.median(per_vertex), 1e-12)
            vertices = vertices[keep]
            problem = replace(problem, photo_vertices=vertices, photo_weights=weights[keep])
        e0 = problem.energy(theta)
        if progress is not None:
            progress(FitProgress(number, 0, e0, False))
        callback = None
        if progress is not None:

            def callback(it, e, _n=number):
                progress(FitProgress(_n, it, e, False))

        if phong and number == 3:
            problem, result = _fit_phong(problem, theta, e0)
            if callback is not None:
                callback(len(result.energies) - 1, result.energies[-1])
        else:
            result = levenberg_marquardt(
                problem,
                theta,
                max_iter=config.iterations[number - 1],
                tol=config.tol,
                callback=callback,
                project=_box_projection(layout, config.max_sigma),
            )
        state = _state(problem, result.theta)
        records.append(
            StageRecord(
                stage=number,
                name=STAGE_NAMES[number],
                energies=result.energies,
                n_alpha=n_alpha,
                n_beta=n_beta,
                n_vertices=len(vertices),
                converged=result.converged,
                seconds=time.perf_counter() - t0,
                state=state,
            )
        )
        if progress is not None:
            progress(FitProgress(number, len(result.energies) - 1, result.energies[-1], True))

    points = model.shape.vector(state.alpha).reshape(-1, 3)
    albedo = model.colour.vector(state.beta).reshape(-1, 3)
    colours = np.round(np.clip(albedo, 0, 1) * 255).astype(np.uint8)
    fitted_lm = state.camera.project(points[lm_vertices])
    rendering = render_state(model, state, width, height)
    mesh_model = TexturedMesh(points, model.triangles, colours=colours)
    mesh_camera = TexturedMesh(state.camera.view(points), model.triangles, colours=colours)
    return FitResult(
        model=model,
        image=img,
        landmarks=lm_targets,
        landmark_source=source,
        stages=tuple(records),
        final=state,
        fitted_landmarks=fitted_lm,
        landmark_error_px=float(np.linalg.norm(fitted_lm - lm_targets, axis=1).mean()),
        rendering=rendering.as_uint8(),
        mask=rendering.mask,
        mesh_model=mesh_model,
        mesh_camera=mesh_camera,
        seconds=time.perf_counter() - t_start,
        extra={} if parts is None else _split_expression(parts, points),
    )


def _joint_model(model: MorphableModel) -> MorphableModel:
    """The model with its identity and expression parts as one shape model
    (:meth:`~morphable.model.model.MorphableModel.joint_shape`): ``alpha`` of the fit
    is then in that model's sigma units."""
    return replace(
        model, shape=model.joint_shape(), expression=None, blendshapes=None, blendshape_names=()
    )


def _split_expression(model: MorphableModel, points: np.ndarray) -> dict:
    """``identity``, ``expression`` (sigma units) and the ``neutral`` face (mm, model
    frame) of a face fitted with the joint shape model."""
    split = model.project_joint(points)
    return {
        "identity": split.coefficients.identity,
        "expression": split.coefficients.expression,
        "neutral": split.neutral,
    }


# -- outputs -----------------------------------------------------------------------------
#: files written by :func:`write_fit`
FIT_JSON, MESH_MODEL, MESH_CAMERA, OVERLAY, FIGURE = (
    "fit.json",
    "fitted_model.ply",
    "fitted_camera.ply",
    "overlay.png",
    "figure.png",
)
#: gain of the per-pixel error images (mean absolute RGB error times this, clipped)
_ERROR_GAIN = 4.0
#: opacity of the fitted face over the photograph in the overlay
_OVERLAY_ALPHA = 0.7
#: colour map of the per-pixel error images (black: no error)
_ERROR_CMAP = "inferno"
#: landmark colours of the overlay: observed (the photograph's), fitted (the model's)
_OBSERVED, _FITTED = (0, 255, 0), (255, 0, 0)
#: yaw of the result renderings in the figure's bottom row, radians
_VIEW_YAWS = (np.radians(-35.0), 0.0, np.radians(35.0))


def _composite(image: np.ndarray, rendering: Rendering) -> np.ndarray:
    out = image.astype(np.float64) / 255.0
    out[rendering.mask] = rendering.image[rendering.mask]
    return np.round(np.clip(out, 0, 1) * 255).astype(np.uint8)


def _error_image(image: np.ndarray, rendering: Rendering) -> np.ndarray:
    """Mean absolute RGB error per pixel through :data:`_ERROR_CMAP` on [0, 1 / gain];
    black off the face."""
    from matplotlib import colormaps

    diff = np.abs(rendering.image - image.astype(np.float64) / 255.0).mean(axis=2)
    level = np.clip(diff * _ERROR_GAIN, 0.0, 1.0)
    rgb = colormaps[_ERROR_CMAP](level)[..., :3]
    rgb[~rendering.mask] = 0.0
    return np.round(rgb * 255).astype(np.uint8)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: one bitmap size
        return ImageFont.load_default()


def _error_scale(draw, box: tuple[int, int, int, int], font) -> None:
    """The error tiles' colour scale, drawn inside ``box`` (x0, y0, x1, y1) of a tile."""
    from matplotlib import colormaps

    x0, y0, x1, y1 = box
    bar_top = y1 - 14
    ramp = colormaps[_ERROR_CMAP](np.linspace(0.0, 1.0, max(x1 - x0, 2)))[:, :3]
    for i, colour in enumerate(np.round(ramp * 255).astype(int)):
        draw.line((x0 + i, bar_top, x0 + i, y1), fill=tuple(colour.tolist()))
    draw.rectangle((x0, bar_top, x1, y1), outline=(255, 255, 255))
    top = 1.0 / _ERROR_GAIN
    draw.text((x0, bar_top - 15), "0", fill=(255, 255, 255), font=font)
    label = f"{top:g}+  mean |RGB error|"
    width = draw.textlength(label, font=font)
    draw.text((x1 - width, bar_top - 15), label, fill=(255, 255, 255), font=font)


def _views(result: FitResult, width: int, height: int) -> list[np.ndarray]:
    """The fitted face (albedo under a fixed light) at three yaws, on grey."""
    from morphable.fitting.lighting import sh_from_directional

    model = result.model
    points = model.shape.vector(result.alpha).reshape(-1, 3)
    light = sh_from_directional(np.full(3, 0.45), np.full(3, 0.65), np.array([0.3, 0.4, 1.0]))
    span = max(np.ptp(points[:, 1]), np.ptp(points[:, 0]), 1e-9)
    scale = 0.85 * min(width, height) / span
    out = []
    for yaw in _VIEW_YAWS:
        cam = OrthographicCamera((0.0, yaw, 0.0), scale, (0.0, 0.0))
        centre = cam.project(points.mean(axis=0, keepdims=True))[0]
        cam = OrthographicCamera(
            (0.0, yaw, 0.0), scale, tuple(np.array([width, height]) / 2 - centre)
        )
        state = FitState(cam, result.alpha, result.beta, light)
        rendering = render_state(
            model, state, width, height, background=np.full((height, width, 3), 0.2)
        )
        out.append(rendering.as_uint8())
    return out


def fit_figure(result: FitResult, *, tile_width: int = 320) -> np.ndarray:
    """(H, W, 3) uint8 figure laid out as thesis figure 7.13.

    Rows: the target, the state after stage 1 and its per-pixel error (black: perfect);
    the target, the final state and its error; three renderings of the fitted face
    (yaw -35°, 0°, +35°). Each tile is the photograph scaled to ``tile_width`` pixels.
    Each error tile carries its colour scale (mean absolute RGB error in [0, 1], from 0
    to ``1 / _ERROR_GAIN`` and above).
    """
    from PIL import Image, ImageDraw

    image = result.image
    h, w = image.shape[:2]
    first = render_state(result.model, result.stages[0].state, w, h)
    final = render_state(result.model, result.final, w, h)
    th = max(1, round(h * tile_width / w))
    rows = [
        [image, _composite(image, first), _error_image(image, first)],
        [image, _composite(image, final), _error_image(image, final)],
        _views(result, w, h),
    ]
    labels = [
        ["target", f"after stage {result.stages[0].stage}", "error"],
        ["target", f"after stage {result.stages[-1].stage}", "error"],
        ["result", "", ""],
    ]
    canvas = Image.new("RGB", (3 * tile_width, 3 * th), (0, 0, 0))
    draw = ImageDraw.Draw(canvas)
    font = _font(max(10, tile_width // 24))
    for r, row in enumerate(rows):
        for c, tile in enumerate(row):
            im = Image.fromarray(tile).resize((tile_width, th), Image.Resampling.BILINEAR)
            canvas.paste(im, (c * tile_width, r * th))
            if labels[r][c]:
                draw.text(
                    (c * tile_width + 6, r * th + 4), labels[r][c], fill=(255, 255, 0), font=font
                )
            if labels[r][c] == "error":
                margin = max(4, tile_width // 40)
                box = (
                    c * tile_width + margin,
                    (r + 1) * th - margin - 14,
                    (c + 1) * tile_width - margin,
                    (r + 1) * th - margin,
                )
                _error_scale(draw, box, font)
    return np.asarray(canvas)


def overlay_image(result: FitResult) -> np.ndarray:
    """(h, w, 3) uint8: the final rendering over the photograph, landmarks marked
    (observed green, fitted red) and a legend saying so in the top-left corner."""
    from PIL import Image, ImageDraw

    final = render_state(result.model, result.final, result.image.shape[1], result.image.shape[0])
    blend = result.image.astype(np.float64) / 255.0
    blend[final.mask] = (1 - _OVERLAY_ALPHA) * blend[final.mask] + _OVERLAY_ALPHA * final.image[
        final.mask
    ]
    canvas = Image.fromarray(np.round(np.clip(blend, 0, 1) * 255).astype(np.uint8))
    draw = ImageDraw.Draw(canvas)
    for points, colour in ((result.landmarks, _OBSERVED), (result.fitted_landmarks, _FITTED)):
        for x, y in points:
            draw.ellipse((x - 2, y - 2, x + 2, y + 2), outline=colour)
    font = _font(max(10, canvas.width // 45))
    entries = (
        (_OBSERVED, "observed landmarks"),
        (_FITTED, "fitted model's landmarks"),
        (None, f"face: fitted model, {_OVERLAY_ALPHA:.0%} over the photo"),
    )
    step = int(font.size * 1.4) if hasattr(font, "size") else 14
    width = max(draw.textlength(text, font=font) for _, text in entries) + 3 * step // 2 + 8
    draw.rectangle((2, 2, 2 + width, 6 + step * len(entries)), fill=(0, 0, 0))
    for k, (colour, text) in enumerate(entries):
        y = 4 + k * step + step // 2
        if colour is not None:
            r = max(2, step // 5)
            draw.ellipse((8 - r, y - r, 8 + r, y + r), outline=colour, width=2)
        draw.text((8 + step, y), text, fill=(255, 255, 255), font=font, anchor="lm")
    return np.asarray(canvas)


def write_fit(result: FitResult, out_dir) -> dict[str, Path]:
    """Write a fit's outputs into ``out_dir`` (created), every file atomically.

    Files: ``fit.json`` (parameters, energies per stage, landmark error),
    ``fitted_model.ply`` (model frame, mm, albedo colours), ``fitted_camera.ply`` (the
    camera's view frame, mm), ``overlay.png`` and ``figure.png`` (:func:`fit_figure`).

    Returns
    -------
    dict of str to Path
        ``"json"``, ``"mesh_model"``, ``"mesh_camera"``, ``"overlay"``, ``"figure"``.
    """
    import json

    from morphable.io import write_mesh
    from morphable.io.atomic import atomic_write
    from morphable.io.images import write_image

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "json": out / FIT_JSON,
        "mesh_model": out / MESH_MODEL,
        "mesh_camera": out / MESH_CAMERA,
        "overlay": out / OVERLAY,
        "figure": out / FIGURE,
    }
    write_mesh(paths["mesh_model"], result.mesh_model)
    write_mesh(paths["mesh_camera"], result.mesh_camera)
    write_image(paths["overlay"], overlay_image(result))
    write_image(paths["figure"], fit_figure(result))
    with atomic_write(paths["json"], "w", encoding="utf-8") as handle:
        json.dump(result.to_dict(), handle, indent=2)
    return paths


__all__ += ["fit_figure", "overlay_image", "write_fit"]

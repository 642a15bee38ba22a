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

The schedule is a table, :data:`FIT_STAGES` (one :class:`StageSpec` per stage: what
moves, which energy terms, how many iterations), that the fitting loop runs. Every stage
reports its energy per accepted iteration; within a stage it decreases monotonically (LM
with step rejection on a fixed set of visible vertices). Cameras, lighting and rendering
are :mod:`morphable.imaging`'s; the fit's figures :mod:`morphable.viz.fit`'s.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np

from morphable.fitting.stages import (
    N_POSE,
    Layout,
    LMResult,
    Problem,
    levenberg_marquardt,
    prepare_image,
)
from morphable.geometry import Landmarks, TexturedMesh
from morphable.imaging.camera import Camera, OrthographicCamera, PerspectiveCamera
from morphable.imaging.lighting import PhongLighting, SHLighting, estimate_phong
from morphable.imaging.render import Rendering, render, shaded_normals, visible_vertices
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
    "FIT_STAGES",
    "StageSpec",
    "fit_schedule",
]


@dataclass(frozen=True)
class StageSpec:
    """One stage of :func:`fit_image`'s schedule: what moves, which terms, how long.

    Parameters
    ----------
    number : int
        1-5, the thesis's order.
    name : str
        Short name, for progress lines and JSON.
    pose : bool
        The camera's six pose parameters move.
    components : {None, "landmark", "photo", "all"}
        How many leading shape components move: none, ``FitConfig.landmark_components``,
        ``FitConfig.photo_components`` or ``FitConfig.max_components`` (None: all the
        model has); at most the model's.
    colour : bool
        As many colour components move as shape components.
    light : bool
        The 27 SH coefficients move (never with Phong lighting).
    landmarks : bool
        The landmark term is in the energy.
    photometric : bool
        The photometric term, over the vertices visible at the stage's start.
    keep_fitted : bool
        Shape components that earlier stages moved stay free.
    drop_outliers : bool
        Vertices whose colour residual at the start exceeds ``FitConfig.outlier_factor``
        times the median leave the photometric term.
    phong_estimate : bool
        With Phong lighting, the stage fits the light in closed form instead of running
        Levenberg–Marquardt.
    iterations : int
        Accepted LM iterations at most (:func:`fit_schedule` takes them from
        ``FitConfig.iterations``).
    """

    number: int
    name: str
    pose: bool = True
    components: str | None = None
    colour: bool = False
    light: bool = False
    landmarks: bool = True
    photometric: bool = False
    keep_fitted: bool = False
    drop_outliers: bool = False
    phong_estimate: bool = False
    iterations: int = 0


#: The five stages of thesis 7.2.1 (iterations from the config: :func:`fit_schedule`).
FIT_STAGES: tuple[StageSpec, ...] = (
    StageSpec(1, "pose"),
    StageSpec(2, "pose+shape (landmarks)", components="landmark"),
    StageSpec(
        3,
        "lighting",
        pose=False,
        light=True,
        landmarks=False,
        photometric=True,
        phong_estimate=True,
    ),
    StageSpec(
        4,
        "shape+texture",
        components="photo",
        colour=True,
        light=True,
        photometric=True,
        keep_fitted=True,
        drop_outliers=True,
    ),
    StageSpec(
        5,
        "more components",
        components="all",
        colour=True,
        light=True,
        photometric=True,
        keep_fitted=True,
        drop_outliers=True,
    ),
)
#: short name of each stage, for progress lines and JSON
STAGE_NAMES = {spec.number: spec.name for spec in FIT_STAGES}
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
        Visibility depth tolerance, mm (:func:`~morphable.imaging.render.visible_vertices`).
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


def fit_schedule(config: FitConfig) -> tuple[StageSpec, ...]:
    """:data:`FIT_STAGES` with the iteration counts of ``config``."""
    return tuple(
        replace(spec, iterations=config.iterations[spec.number - 1]) for spec in FIT_STAGES
    )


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
        The same in the camera's view frame (mm; :mod:`morphable.imaging.camera`).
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
    """Render the shaded model instance of ``state`` through its camera
    (:func:`morphable.imaging.render.render`, Gouraud shading of the albedo)."""
    points = model.shape.vector(state.alpha).reshape(-1, 3)
    albedo = model.colour.vector(state.beta).reshape(-1, 3)
    return render(
        TexturedMesh(points, model.triangles),
        state.camera,
        (width, height),
        lighting=state.lighting,
        colours=albedo,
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


def _components(spec: StageSpec, config: FitConfig, layout: Layout) -> int:
    """The number of leading shape (and colour) components ``spec`` frees."""
    if spec.components is None:
        return 0
    if spec.components == "landmark":
        return config.landmark_components
    if spec.components == "photo":
        return config.photo_components
    return config.max_components or max(layout.n_shape, layout.n_colour)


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
    empty = np.zeros(0, dtype=np.int64)
    records = []
    phong = config.lighting == "phong"
    for spec in fit_schedule(config):
        if spec.number not in stages:
            continue
        number = spec.number
        t0 = time.perf_counter()
        pose, use_lm, photometric = spec.pose, spec.landmarks, spec.photometric
        light = spec.light and not phong  # the Phong light is fitted in closed form
        k = _components(spec, config, layout)
        n_alpha = min(k, layout.n_shape)
        n_beta = min(k if spec.colour else 0, layout.n_colour)
        if spec.keep_fitted:  # keep what earlier stages fitted free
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
        if spec.drop_outliers and config.outlier_factor > 0 and len(vertices):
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

        if phong and spec.phong_estimate:
            problem, result = _fit_phong(problem, theta, e0)
            if callback is not None:
                callback(len(result.energies) - 1, result.energies[-1])
        else:
            result = levenberg_marquardt(
                problem,
                theta,
                max_iter=spec.iterations,
                tol=config.tol,
                callback=callback,
                project=_box_projection(layout, config.max_sigma),
            )
        state = _state(problem, result.theta)
        records.append(
            StageRecord(
                stage=number,
                name=spec.name,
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
#: files written by :func:`write_fit` (the figures, ``overlay.png`` and ``figure.png``,
#: by :func:`morphable.viz.fit.write_fit_figures`)
FIT_JSON, MESH_MODEL, MESH_CAMERA = ("fit.json", "fitted_model.ply", "fitted_camera.ply")


def write_fit(result: FitResult, out_dir) -> dict[str, Path]:
    """Write a fit's data outputs into ``out_dir`` (created), every file atomically.

    Files: ``fit.json`` (parameters, energies per stage, landmark error),
    ``fitted_model.ply`` (model frame, mm, albedo colours) and ``fitted_camera.ply``
    (the camera's view frame, mm). The figures are
    :func:`morphable.viz.fit.write_fit_figures`'.

    Returns
    -------
    dict of str to Path
        ``"json"``, ``"mesh_model"``, ``"mesh_camera"``.
    """
    import json

    from morphable.io import write_mesh
    from morphable.io.atomic import atomic_write

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "json": out / FIT_JSON,
        "mesh_model": out / MESH_MODEL,
        "mesh_camera": out / MESH_CAMERA,
    }
    write_mesh(paths["mesh_model"], result.mesh_model)
    write_mesh(paths["mesh_camera"], result.mesh_camera)
    with atomic_write(paths["json"], "w", encoding="utf-8") as handle:
        json.dump(result.to_dict(), handle, indent=2)
    return paths


__all__ += ["write_fit"]

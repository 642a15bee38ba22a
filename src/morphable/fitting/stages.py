"""The energy of a model-to-image fit and the Levenberg–Marquardt solver of its stages.

Thesis 7.2.1 fits the model in five stages, each freeing a different set of parameters
and minimising a different sum of cost terms. Here every stage minimises::

    E(theta) = sum_landmarks w_l |pi(S_l) - x_l|^2 / sigma_lm^2          (landmarks)
             + sum_{visible v, channel c} (I_c(v) - I(pi(S_v))_c)^2 / sigma_I^2  (photometric)
             + |alpha_free|^2 + |beta_free|^2                            (Gaussian prior)

over its free parameters, where ``S = mean + B diag(sigma) alpha`` is the shape
(eq. 6.35, sigma units: the prior is ``|alpha|^2``, eq. 6.37), ``pi`` the camera, ``I``
the (slightly blurred) photograph sampled bilinearly at the projected vertex, and
``I_c(v) = T_c(beta)_v * irradiance_c(n_v)`` the shaded model colour (SH lighting,
:mod:`morphable.imaging.lighting`). The photometric term is sampled at the model's
visible vertices (fixed for the duration of a stage, from the z-buffer at its start,
so that E is one fixed function per stage), not at pixels: a forward-additive
Gauss–Newton on a vertex-sampled residual (Blanz & Vetter 1999 sample triangles the same
way), with Levenberg–Marquardt damping and step rejection so the energy never rises.

The Jacobian is analytic: image gradients times the camera's point and pose Jacobians for
shape and pose, the shading for colour and lighting. The dependence of the normals on
shape and rotation is left out of the Jacobian (the energy itself is exact; LM's step
control absorbs the approximation).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from morphable.geometry.ops import vertex_normals
from morphable.imaging.camera import Camera
from morphable.imaging.lighting import SH_COEFFICIENTS, PhongLighting, SHLighting, sh_basis
from morphable.model.model import MorphableModel
from morphable.raster import sample_image

__all__ = [
    "Layout",
    "Problem",
    "LMResult",
    "levenberg_marquardt",
    "prepare_image",
]

N_POSE = 6
N_LIGHT = 3 * SH_COEFFICIENTS


@dataclass(frozen=True)
class Layout:
    """Where pose, shape, colour and light sit in the full parameter vector.

    ``theta = [pose (6), alpha (K_s), beta (K_c), light (27)]``.
    """

    n_shape: int
    n_colour: int

    @property
    def size(self) -> int:
        return N_POSE + self.n_shape + self.n_colour + N_LIGHT

    @property
    def shape_slice(self) -> slice:
        return slice(N_POSE, N_POSE + self.n_shape)

    @property
    def colour_slice(self) -> slice:
        return slice(N_POSE + self.n_shape, N_POSE + self.n_shape + self.n_colour)

    @property
    def light_slice(self) -> slice:
        start = N_POSE + self.n_shape + self.n_colour
        return slice(start, start + N_LIGHT)

    def free(self, *, pose: bool, n_alpha: int, n_beta: int, light: bool) -> np.ndarray:
        """Indices of the free parameters of a stage."""
        parts = [np.arange(N_POSE)] if pose else []
        parts.append(np.arange(self.shape_slice.start, self.shape_slice.start + n_alpha))
        parts.append(np.arange(self.colour_slice.start, self.colour_slice.start + n_beta))
        if light:
            parts.append(np.arange(self.light_slice.start, self.light_slice.stop))
        return np.concatenate(parts).astype(np.int64)


def prepare_image(image: np.ndarray, *, blur: float) -> np.ndarray:
    """(h, w, 9) float64: RGB in [0, 1], blurred, then its x and y gradients per channel.

    Channels ``0:3`` the blurred image, ``3:6`` d/dx (per pixel), ``6:9`` d/dy.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image must have shape (h, w, 3), got {img.shape}")
    f = img.astype(np.float64) / 255.0 if img.dtype == np.uint8 else img.astype(np.float64)
    if blur > 0:
        f = ndimage.gaussian_filter(f, sigma=(blur, blur, 0.0))
    gy, gx = np.gradient(f, axis=(0, 1))
    return np.concatenate([f, gx, gy], axis=2)


@dataclass(frozen=True, eq=False)
class Problem:
    """One stage's energy as a function of the full parameter vector.

    Parameters
    ----------
    model : MorphableModel
    camera : Camera
        Template camera (its fixed intrinsics); pose comes from ``theta``.
    layout : Layout
    free : (p,) int64
        Indices into ``theta`` that this stage varies.
    prepared : (h, w, 9) float64
        :func:`prepare_image` output.
    landmark_vertices : (L,) int64
        Model vertices of the observed landmarks.
    landmark_targets : (L, 2) float64
        Observed landmark pixels.
    landmark_weights : (L,) float64
        Per-landmark weight ``w_l``.
    sigma_landmarks : float
        Pixels.
    photo_vertices : (V,) int64
        Vertices in the photometric term (empty: no photometric term).
    photo_weights : (V,) float64
        Per-vertex weights of the photometric term.
    sigma_image : float
        Colour noise (RGB units).
    use_landmarks : bool
    phong : PhongLighting, optional
        A fixed ambient + directional Phong light used instead of the SH coefficients
        in ``theta`` (whose columns must then not be free).
    """

    model: MorphableModel
    camera: Camera
    layout: Layout
    free: np.ndarray
    prepared: np.ndarray
    landmark_vertices: np.ndarray
    landmark_targets: np.ndarray
    landmark_weights: np.ndarray
    sigma_landmarks: float
    photo_vertices: np.ndarray
    photo_weights: np.ndarray
    sigma_image: float
    use_landmarks: bool = True
    phong: PhongLighting | None = None

    # -- pieces ---------------------------------------------------------------------------
    def split(self, theta: np.ndarray):
        lay = self.layout
        cam = self.camera.with_params(theta[:N_POSE])
        alpha = theta[lay.shape_slice]
        beta = theta[lay.colour_slice]
        if self.phong is not None:
            return cam, alpha, beta, self.phong
        light = SHLighting(theta[lay.light_slice].reshape(3, SH_COEFFICIENTS))
        return cam, alpha, beta, light

    def _n_free(self, sl: slice) -> int:
        return int(np.count_nonzero((self.free >= sl.start) & (self.free < sl.stop)))

    def shape_points(self, alpha: np.ndarray) -> np.ndarray:
        return self.model.shape.vector(alpha).reshape(-1, 3)

    def _shape_rows(self, vertices: np.ndarray, k: int) -> np.ndarray:
        """(n, 3, k) d(points)/d(alpha) for the leading ``k`` components."""
        sub = self.model.shape
        rows = (3 * vertices[:, None] + np.arange(3)).reshape(-1)
        return (sub.basis[rows, :k] * sub.stddevs[:k]).reshape(len(vertices), 3, k)

    def _colour_rows(self, vertices: np.ndarray, k: int) -> np.ndarray:
        sub = self.model.colour
        rows = (3 * vertices[:, None] + np.arange(3)).reshape(-1)
        return (sub.basis[rows, :k] * sub.stddevs[:k]).reshape(len(vertices), 3, k)

    def _albedo(self, beta: np.ndarray, vertices: np.ndarray) -> np.ndarray:
        sub = self.model.colour
        rows = (3 * vertices[:, None] + np.arange(3)).reshape(-1)
        k = len(beta)
        return (sub.mean[rows] + sub.basis[rows, :k] @ (sub.stddevs[:k] * beta)).reshape(-1, 3)

    def residuals(self, theta: np.ndarray, *, jacobian: bool = False):
        """Residual vector (and, with ``jacobian``, its Jacobian on the free columns)."""
        cam, alpha, beta, light = self.split(theta)
        lay = self.layout
        free_alpha = self._n_free(lay.shape_slice)
        free_beta = self._n_free(lay.colour_slice)
        points = self.shape_points(alpha)
        blocks, jblocks = [], []
        pose_free = bool(np.any(self.free < N_POSE))

        if self.use_landmarks and len(self.landmark_vertices):
            lv = self.landmark_vertices
            scale = np.sqrt(self.landmark_weights)[:, None] / self.sigma_landmarks
            r = (cam.project(points[lv]) - self.landmark_targets) * scale
            blocks.append(r.ravel())
            if jacobian:
                j = np.zeros((len(lv), 2, lay.size))
                if pose_free:
                    j[:, :, :N_POSE] = cam.jacobian_params(points[lv])
                if free_alpha:
                    jp = cam.jacobian_points(points[lv])
                    sl = slice(lay.shape_slice.start, lay.shape_slice.start + free_alpha)
                    j[:, :, sl] = jp @ self._shape_rows(lv, free_alpha)
                jblocks.append((j * scale[:, :, None]).reshape(-1, lay.size)[:, self.free])

        if len(self.photo_vertices):
            pv = self.photo_vertices
            normals = vertex_normals(points, self.model.triangles)[pv] @ cam.rotation.T
            albedo = self._albedo(beta, pv)
            if self.phong is None:
                basis = sh_basis(normals)
                irradiance = basis @ light.coefficients.T
                rendered = albedo * irradiance
            else:  # colour = albedo * (ambient + diffuse max(0, n.l)) + specular
                irradiance = self.phong.shade(np.ones_like(albedo), normals)
                specular = self.phong.shade(np.zeros_like(albedo), normals)
                irradiance = irradiance - specular
                rendered = albedo * irradiance + specular
            pixels = cam.project(points[pv])
            sampled = sample_image(self.prepared, pixels)
            scale = np.sqrt(self.photo_weights)[:, None] / self.sigma_image
            r = (rendered - sampled[:, :3]) * scale
            blocks.append(r.ravel())
            if jacobian:
                j = np.zeros((len(pv), 3, lay.size))
                grad = np.stack([sampled[:, 3:6], sampled[:, 6:9]], axis=2)  # (V, 3, 2)
                if pose_free:
                    j[:, :, :N_POSE] = -np.einsum(
                        "ncx,nxk->nck", grad, cam.jacobian_params(points[pv])
                    )
                if free_alpha:
                    jp = cam.jacobian_points(points[pv])
                    du = jp @ self._shape_rows(pv, free_alpha)  # (V, 2, k)
                    sl = slice(lay.shape_slice.start, lay.shape_slice.start + free_alpha)
                    j[:, :, sl] = -np.einsum("ncx,nxk->nck", grad, du)
                if free_beta:
                    sl = slice(lay.colour_slice.start, lay.colour_slice.start + free_beta)
                    j[:, :, sl] = irradiance[:, :, None] * self._colour_rows(pv, free_beta)
                if np.any(self.free >= lay.light_slice.start):
                    for c in range(3):
                        start = lay.light_slice.start + c * SH_COEFFICIENTS
                        j[:, c, start : start + SH_COEFFICIENTS] = albedo[:, c : c + 1] * basis
                jblocks.append((j * scale[:, :, None]).reshape(-1, lay.size)[:, self.free])

        prior = np.concatenate([alpha[:free_alpha], beta[:free_beta]])
        blocks.append(prior)
        if jacobian:
            j = np.zeros((len(prior), lay.size))
            j[np.arange(free_alpha), lay.shape_slice.start + np.arange(free_alpha)] = 1.0
            j[free_alpha + np.arange(free_beta), lay.colour_slice.start + np.arange(free_beta)] = (
                1.0
            )
            jblocks.append(j[:, self.free])
        r = np.concatenate(blocks)
        if not jacobian:
            return r
        return r, np.vstack(jblocks)

    def photometric_samples(self, theta: np.ndarray):
        """At the photometric vertices: albedo (V, 3), view-frame normals (V, 3), the
        image colour (V, 3) and the weights (V,) — the inputs of a lighting estimate."""
        cam, alpha, beta, _ = self.split(theta)
        points = self.shape_points(alpha)
        pv = self.photo_vertices
        normals = vertex_normals(points, self.model.triangles)[pv] @ cam.rotation.T
        sampled = sample_image(self.prepared, cam.project(points[pv]))[:, :3]
        return self._albedo(beta, pv), normals, sampled, self.photo_weights

    def energy(self, theta: np.ndarray) -> float:
        """``E(theta) = |r|^2``."""
        r = self.residuals(theta)
        return float(r @ r)


@dataclass(frozen=True)
class LMResult:
    """Outcome of :func:`levenberg_marquardt`.

    Attributes
    ----------
    theta : (P,) float64
        Final full parameter vector.
    energies : tuple of float
        Energy at the start and after every accepted iteration (strictly decreasing).
    converged : bool
        True when the relative decrease fell below the tolerance (or no step could
        lower the energy); False when ``max_iter`` ran out first.
    """

    theta: np.ndarray
    energies: tuple[float, ...]
    converged: bool


#: factor by which the damping grows after a rejected step and shrinks after an accepted one
_DAMPING_UP, _DAMPING_DOWN = 10.0, 3.0
#: rejected steps in a row after which the solver stops
_MAX_REJECTS = 8


def levenberg_marquardt(
    problem: Problem,
    theta: np.ndarray,
    *,
    max_iter: int,
    tol: float = 1e-5,
    damping: float = 1e-3,
    callback: Callable[[int, float], None] | None = None,
    project: Callable[[np.ndarray], np.ndarray] | None = None,
) -> LMResult:
    """Minimise ``problem.energy`` over ``problem.free`` by Levenberg–Marquardt.

    Marquardt's scaled damping ``(J^T J + lambda diag(J^T J)) delta = -J^T r``; a step is
    taken only if it lowers the energy, so the energies returned decrease monotonically.

    Parameters
    ----------
    problem : Problem
    theta : (P,) float64
        Start (all parameters; only the free ones change).
    max_iter : int
        Accepted iterations at most.
    tol : float
        Stop when an accepted step lowers the energy by less than ``tol`` relatively.
    damping : float
        Initial ``lambda``.
    callback : callable, optional
        ``callback(iteration, energy)`` after every accepted iteration.
    project : callable, optional
        Maps a trial ``theta`` into the feasible set (e.g. coefficients clipped to the
        sensible-face box, thesis 6.5) before its energy is tested: projected LM, still
        monotone.
    """
    theta = np.array(theta, dtype=np.float64, copy=True)
    free = problem.free
    r, jac = problem.residuals(theta, jacobian=True)
    energy = float(r @ r)
    energies = [energy]
    lam = damping
    converged = False
    for iteration in range(1, max_iter + 1):
        jtj = jac.T @ jac
        g = jac.T @ r
        diag = np.maximum(np.diag(jtj), 1e-12)
        accepted = False
        for _ in range(_MAX_REJECTS):
            try:
                delta = np.linalg.solve(jtj + lam * np.diag(diag), -g)
            except np.linalg.LinAlgError:
                lam *= _DAMPING_UP
                continue
            trial = theta.copy()
            trial[free] += delta
            if project is not None:
                trial = project(trial)
            e_trial = problem.energy(trial)
            if np.isfinite(e_trial) and e_trial < energy:
                accepted = True
                break
            lam *= _DAMPING_UP
        if not accepted:
            converged = True
            break
        decrease = (energy - e_trial) / max(energy, 1e-300)
        theta, energy = trial, e_trial
        energies.append(energy)
        lam = max(lam / _DAMPING_DOWN, 1e-9)
        if callback is not None:
            callback(iteration, energy)
        if decrease < tol:
            converged = True
            break
        r, jac = problem.residuals(theta, jacobian=True)
    return LMResult(theta, tuple(energies), converged)

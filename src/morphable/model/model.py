"""The immutable 3D Morphable Model: a shape and a colour PCA model on one topology.

Coefficients
------------
Throughout this module coefficients are in **standard-deviation units**: coefficient
``c_i`` stands for ``alpha_i = c_i * sigma_i`` along unit component ``|P_i>`` of eq. 6.35::

    face = mean + sum_i c_i sigma_i |P_i>,

so ``c ~ N(0, I)`` under the Gaussian of eq. 6.36, the Mahalanobis length of eq. 6.37 is
``sum_i c_i**2``, and the thesis's "±3 sigma" faces (eq. 7.1) are ``c_i = ±3``.
Shape is in millimetres; colour is linear RGB in [0, 1] (meshes carry it as uint8).

Identity and expression
-----------------------
A model may carry an **expression** part beside its shape (BFM 2017's layout): then
``shape`` is the *identity* model (built from neutral faces) and ``expression`` a linear
Gaussian model of offsets from a subject's own neutral face, in mm,

    face = shape.mean + B_s diag(sigma_s) c_s + expression.mean + B_e diag(sigma_e) c_e,

with ``c_s, c_e ~ N(0, I)`` independent (see :mod:`morphable.model.expression`). Named
blendshapes (one mean offset per emotion) may come with it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import stats

from morphable.alignment.procrustes import procrustes as _procrustes
from morphable.geometry import Landmarks, TexturedMesh
from morphable.geometry.validation import frozen_copy
from morphable.model.pca import PCAResult, fit_pca, normalise_signs, to_tangent

__all__ = [
    "SubModel",
    "MorphableModel",
    "Coefficients",
    "FaceCoefficients",
    "JointProjection",
    "BoxRegion",
    "MahalanobisBall",
    "build_model",
    "mahalanobis",
    "submodel_from_pca",
]

#: values of :attr:`MorphableModel.expression_alignment`
EXPRESSION_ALIGNMENTS = ("none", "rigid", "similarity")
#: most pose / coefficient alternations of :meth:`MorphableModel.project_joint` with
#: ``pose``; it stops earlier once no vertex of the fitted face moves by POSE_TOLERANCE_MM
POSE_ITERATIONS = 30
POSE_TOLERANCE_MM = 1e-3

#: tolerance on |B^T B - I| when a basis is accepted as orthonormal (float64 inputs)
ORTHONORMAL_TOLERANCE = 1e-6


def mahalanobis(coefficients: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mahalanobis distance of coefficients from the mean, and its chi-squared tail.

    Parameters
    ----------
    coefficients : (K,) or (n, K) float
        Coefficients in standard-deviation units (module docstring).

    Returns
    -------
    distance : () or (n,) float64
        ``d = sqrt(sum_i c_i**2)``, the square root of the length of eq. 6.37.
    probability : () or (n,) float64
        ``P(chi2_K >= d**2)`` (``scipy.stats.chi2.sf`` with ``K`` degrees of freedom):
        the chance that a face drawn from the model (eq. 6.36) lies at least as far from
        the mean. 1 at the mean, small for implausible faces.

    Examples
    --------
    >>> d, p = mahalanobis(np.zeros(5))
    >>> float(d), float(p)
    (0.0, 1.0)
    >>> d, p = mahalanobis(np.array([3.0, 4.0]))
    >>> float(d), round(float(p), 8) == round(float(np.exp(-12.5)), 8)
    (5.0, True)
    """
    c = np.asarray(coefficients, dtype=np.float64)
    if c.ndim not in (1, 2) or c.shape[-1] == 0:
        raise ValueError(f"coefficients must have shape (K,) or (n, K), got {c.shape}")
    squared = np.sum(c * c, axis=-1)
    return np.sqrt(squared), stats.chi2.sf(squared, df=c.shape[-1])


@dataclass(frozen=True)
class BoxRegion:
    """Sensible-face box of thesis 6.5: every coefficient within ``±n_sigma``.

    Examples
    --------
    >>> BoxRegion().clip(np.array([4.0, -0.5, -7.0])).tolist()
    [3.0, -0.5, -3.0]
    """

    n_sigma: float = 3.0

    def __post_init__(self) -> None:
        if not self.n_sigma > 0:
            raise ValueError(f"n_sigma must be positive, got {self.n_sigma}")

    def clip(self, coefficients: np.ndarray) -> np.ndarray:
        """Coefficients ``(..., K)`` clamped into the box (a new array)."""
        return np.clip(np.asarray(coefficients, dtype=np.float64), -self.n_sigma, self.n_sigma)


@dataclass(frozen=True)
class MahalanobisBall:
    """Sensible-face ball (Patel's view, thesis 6.5): ``sum c_i**2 <= chi2_K.ppf(p)``.

    Points outside are pulled radially onto the sphere, so the clipped face keeps its
    direction in face space. ``probability`` is the share of model faces inside the ball.

    Examples
    --------
    >>> ball = MahalanobisBall(0.5)
    >>> c = ball.clip(np.array([10.0, 0.0]))
    >>> round(float(c[0] ** 2), 6) == round(float(stats.chi2.ppf(0.5, 2)), 6)
    True
    """

    probability: float = 0.99

    def __post_init__(self) -> None:
        if not 0.0 < self.probability < 1.0:
            raise ValueError(f"probability must lie in (0, 1), got {self.probability}")

    def radius(self, n_components: int) -> float:
        """Ball radius in sigma units for ``n_components`` dimensions."""
        return float(np.sqrt(stats.chi2.ppf(self.probability, df=n_components)))

    def clip(self, coefficients: np.ndarray) -> np.ndarray:
        """Coefficients ``(..., K)`` projected into the ball (a new array)."""
        c = np.array(coefficients, dtype=np.float64, copy=True)
        if c.shape[-1] == 0:
            return c
        r = self.radius(c.shape[-1])
        norm = np.linalg.norm(c, axis=-1, keepdims=True)
        factor = np.where(norm > r, r / np.where(norm > 0, norm, 1.0), 1.0)
        return c * factor


ClipRegion = BoxRegion | MahalanobisBall


@dataclass(frozen=True)
class SubModel:
    """One linear Gaussian attribute model (shape or colour), statismo style.

    Parameters
    ----------
    mean : (D,) float64
        Mean attribute vector, vertex-interleaved (``D = 3N``); mm or [0, 1] RGB.
    basis : (D, K) float64
        Orthonormal principal components as **columns** (statismo's ``pcaBasis``), sorted
        by decreasing variance.
    variances : (K,) float64
        ``sigma_i**2`` per column (squared mm, or squared RGB units), non-increasing.
    noise_variance : float
        Isotropic variance of what the basis leaves out (statismo's ``noiseVariance``).
        :func:`build_model` sets it to the probabilistic-PCA estimate: the discarded
        variance per remaining dimension, ``sum_{i>K} lambda_i / (D - K)``.
    tangent_normal : (D,) float64, optional
        For tangent-space models (:mod:`morphable.model.pca`): faces are mapped into the
        model's tangent plane as ``x / <n|x>`` before projection.
    """

    mean: np.ndarray
    basis: np.ndarray
    variances: np.ndarray
    noise_variance: float = 0.0
    tangent_normal: np.ndarray | None = None

    def __post_init__(self) -> None:
        mean = frozen_copy(self.mean)
        basis = frozen_copy(self.basis)
        variances = frozen_copy(self.variances)
        if mean.ndim != 1 or mean.size == 0 or mean.size % 3:
            raise ValueError(f"mean must have shape (3N,), got {mean.shape}")
        d = mean.size
        if basis.ndim != 2 or basis.shape[0] != d:
            raise ValueError(f"basis must have shape ({d}, K), got {basis.shape}")
        k = basis.shape[1]
        if variances.shape != (k,):
            raise ValueError(f"variances must have shape ({k},), got {variances.shape}")
        for name, a in (("mean", mean), ("basis", basis), ("variances", variances)):
            if not np.isfinite(a).all():
                raise ValueError(f"{name} holds NaN or inf")
        if np.any(variances < 0):
            raise ValueError("variances must be non-negative")
        gram_error = float(np.abs(basis.T @ basis - np.eye(k)).max()) if k else 0.0
        if gram_error > ORTHONORMAL_TOLERANCE:
            raise ValueError(f"basis columns are not orthonormal (|B^T B - I| = {gram_error:.3g})")
        noise = float(self.noise_variance)
        if not (np.isfinite(noise) and noise >= 0):
            raise ValueError(f"noise_variance must be finite and >= 0, got {noise}")
        normal = None
        if self.tangent_normal is not None:
            normal = frozen_copy(self.tangent_normal)
            if normal.shape != (d,) or not np.isfinite(normal).all():
                raise ValueError(f"tangent_normal must be a finite ({d},) vector")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "basis", basis)
        object.__setattr__(self, "variances", variances)
        object.__setattr__(self, "noise_variance", noise)
        object.__setattr__(self, "tangent_normal", normal)

    @property
    def n_components(self) -> int:
        """Number of principal components ``K``."""
        return int(self.basis.shape[1])

    @property
    def n_points(self) -> int:
        """Number of vertices ``N``."""
        return self.mean.size // 3

    @property
    def stddevs(self) -> np.ndarray:
        """(K,) float64: ``sigma_i``."""
        return np.sqrt(self.variances)

    @property
    def total_variance(self) -> float:
        """Variance of the whole model: ``sum(variances) + noise_variance * (D - K)``."""
        return float(self.variances.sum()) + self.noise_variance * (
            self.mean.size - self.n_components
        )

    def _coefficients(self, coefficients, name: str) -> np.ndarray:
        if coefficients is None:
            return np.zeros(self.n_components)
        c = np.asarray(coefficients, dtype=np.float64)
        if c.ndim not in (1, 2) or c.shape[-1] > self.n_components:
            raise ValueError(
                f"{name} must have shape (K,) or (n, K) with K <= {self.n_components}, "
                f"got {c.shape}"
            )
        if not np.isfinite(c).all():
            raise ValueError(f"{name} holds NaN or inf")
        return c

    def vector(self, coefficients: np.ndarray | None = None) -> np.ndarray:
        """Attribute vector(s) ``mean + B diag(sigma) c`` for sigma-unit coefficients.

        Parameters
        ----------
        coefficients : (K',) or (n, K') float, optional
            ``K' <= K`` leading coefficients (the rest are 0). None: the mean.

        Returns
        -------
        (D,) or (n, D) float64
        """
        c = self._coefficients(coefficients, "coefficients")
        kk = c.shape[-1]
        return self.mean + (c * self.stddevs[:kk]) @ self.basis[:, :kk].T

    def project(
        self,
        vector: np.ndarray,
        *,
        n_components: int | None = None,
        regularisation: float = 0.0,
        tangent: bool = True,
    ) -> np.ndarray:
        """Sigma-unit coefficients of the closest model face (eq. 7.15).

        ``alpha_i = <P_i|x - m>`` (eq. 7.15: least squares on the orthonormal basis), then
        ``c_i = sigma_i alpha_i / (sigma_i**2 + regularisation)``: with
        ``regularisation = 0`` exactly ``alpha_i / sigma_i``; with
        ``regularisation = noise_variance`` the probabilistic-PCA posterior mean.

        Parameters
        ----------
        vector : (D,) or (n, D) float
            Face attribute vector(s).
        n_components : int, optional
            Use only the leading components.
        regularisation : float
            Tikhonov weight ``lambda >= 0`` (squared units) on ``|c|**2``.
        tangent : bool
            For tangent-space models, map the face into the model's tangent plane first
            (thesis 7.2). Ignored for plain models.

        Returns
        -------
        (K',) or (n, K') float64
        """
        x = np.asarray(vector, dtype=np.float64)
        if x.shape[-1] != self.mean.size or x.ndim not in (1, 2):
            raise ValueError(f"face vector must have shape ({self.mean.size},), got {x.shape}")
        if regularisation < 0:
            raise ValueError(f"regularisation must be >= 0, got {regularisation}")
        if tangent and self.tangent_normal is not None:
            x, _ = to_tangent(x, self.tangent_normal)
        kk = self._n(n_components)
        alpha = (x - self.mean) @ self.basis[:, :kk]  # eq. 7.15
        sigma = self.stddevs[:kk]
        denominator = sigma * sigma + regularisation
        safe = np.where(denominator > 0, denominator, 1.0)
        return np.where(denominator > 0, alpha * sigma / safe, 0.0)

    def reconstruct(
        self, vector: np.ndarray, *, n_components: int | None = None, regularisation: float = 0.0
    ) -> np.ndarray:
        """The model's closest face to ``vector`` (eq. 7.2), same shape as the input.

        For tangent-space models the face is reconstructed in the tangent plane and
        scaled back by its own factor ``<n|x>``, so only the face's shape (not its overall
        scale, which the tangent projection removed) is approximated.
        """
        x = np.asarray(vector, dtype=np.float64)
        c = self.project(x, n_components=n_components, regularisation=regularisation)
        out = self.vector(c)
        if self.tangent_normal is not None:
            _, factors = to_tangent(x, self.tangent_normal)
            out = out * np.expand_dims(factors, -1)
        return out

    def sample_coefficients(
        self, rng: np.random.Generator, *, n: int | None = None, clip: ClipRegion | None = None
    ) -> np.ndarray:
        """Coefficients drawn from ``N(0, I)`` (eq. 6.36 in sigma units), optionally clipped.

        Returns ``(K,)`` for ``n=None``, else ``(n, K)``.
        """
        shape = (self.n_components,) if n is None else (n, self.n_components)
        c = rng.standard_normal(shape)
        return c if clip is None else clip.clip(c)

    def _n(self, n_components: int | None) -> int:
        if n_components is None:
            return self.n_components
        if not 0 <= n_components <= self.n_components:
            raise ValueError(
                f"n_components must lie in [0, {self.n_components}], got {n_components}"
            )
        return int(n_components)

    def truncated(self, n_components: int) -> SubModel:
        """The model on its leading ``n_components`` components (noise variance kept)."""
        kk = self._n(n_components)
        return SubModel(
            self.mean,
            self.basis[:, :kk],
            self.variances[:kk],
            self.noise_variance,
            self.tangent_normal,
        )


def submodel_from_pca(pca: PCAResult) -> SubModel:
    """A :class:`SubModel` from a :class:`~morphable.model.pca.PCAResult`.

    The noise variance is the probabilistic-PCA estimate of what truncation discarded:
    ``(total_variance - sum(variances)) / (D - K)`` (0 when nothing was discarded).
    """
    d, kk = pca.mean.size, pca.n_components
    discarded = max(pca.total_variance - float(pca.variances.sum()), 0.0)
    noise = discarded / (d - kk) if d > kk and discarded > 0 else 0.0
    return SubModel(pca.mean, pca.components.T, pca.variances, noise, pca.tangent_normal)


class Coefficients(NamedTuple):
    """Sigma-unit coefficients of a face: ``alpha`` (shape) and ``beta`` (colour or None)."""

    alpha: np.ndarray
    beta: np.ndarray | None


class FaceCoefficients(NamedTuple):
    """Sigma-unit coefficients of a face of a model with an expression part.

    ``identity`` (K,), ``expression`` (M,) or None, ``colour`` (K'',) or None.
    """

    identity: np.ndarray
    expression: np.ndarray | None
    colour: np.ndarray | None


@dataclass(frozen=True, eq=False)
class JointProjection:
    """Result of :meth:`MorphableModel.project_joint`.

    Attributes
    ----------
    coefficients : FaceCoefficients
        ``identity`` (K,) and ``expression`` (M,) sigma-unit coefficients (``(n, K)`` and
        ``(n, M)`` for a batch of faces); ``colour`` as :meth:`MorphableModel.project`.
    points : (N, 3) or (n, N, 3) float64
        The model face of those coefficients, mm.
    neutral : (N, 3) or (n, N, 3) float64
        The same face without its expression (identity part only), mm.
    residual_mm : float or (n,) float64
        Mean per-vertex distance between the face and ``points``, mm.
    """

    coefficients: FaceCoefficients
    points: np.ndarray
    neutral: np.ndarray
    residual_mm: float | np.ndarray


def _strings(values, name: str, count: int | None) -> tuple[str, ...]:
    if values is None:
        return ()
    out = tuple(str(v) for v in values)
    if count is not None and out and len(out) != count:
        raise ValueError(f"{name} must hold {count} entries, got {len(out)}")
    return out


@dataclass(frozen=True)
class MorphableModel:
    """An immutable 3D Morphable Model (thesis chapter 6): shape + colour on one mesh.

    Parameters
    ----------
    shape : SubModel
        Shape model, millimetres (mesh frame of the training data).
    colour : SubModel or None
        Per-vertex colour model, linear RGB in [0, 1]; None for a shape-only model.
    triangles : (M, 3) int64
        Shared topology, vertex indices into the ``N`` model vertices.
    landmark_indices : (L,) int64, optional
        Vertex index of each landmark.
    landmark_names : tuple of str, optional
        Name of each landmark (``L`` names); default ``"0", "1", ...``.
    sample_ids, sample_subjects, sample_emotions : tuple of str
        Optional per-training-face metadata (each empty or of length ``n_samples``).
    n_samples : int
        Number of training faces (0 if unknown).
    expression : SubModel, optional
        Expression model (module docstring): offsets from a subject's neutral face, mm,
        vertex-interleaved. With it, ``shape`` is the identity model.
    blendshape_names : tuple of str
        Name of each named blendshape (e.g. an emotion).
    blendshapes : (B, N, 3) float64, optional
        Named offsets from the neutral face, mm (e.g. each emotion's mean offset); only
        with an expression model.
    expression_alignment : {"none", "rigid", "similarity"}
        How each training scan was mapped onto its subject's neutral before its offset
        was taken (:func:`~morphable.model.expression.build_expression_model`'s
        ``align``). Other than ``"none"``, the model's faces lie in the neutral's frame
        and :meth:`project_joint` fits a face's pose by default.
    """

    shape: SubModel
    colour: SubModel | None
    triangles: np.ndarray
    landmark_indices: np.ndarray | None = None
    landmark_names: tuple[str, ...] = ()
    sample_ids: tuple[str, ...] = ()
    sample_subjects: tuple[str, ...] = ()
    sample_emotions: tuple[str, ...] = ()
    n_samples: int = 0
    expression: SubModel | None = None
    blendshape_names: tuple[str, ...] = ()
    blendshapes: np.ndarray | None = None
    expression_alignment: str = "none"

    def __post_init__(self) -> None:
        if not isinstance(self.shape, SubModel):
            raise ValueError("shape must be a SubModel")
        n = self.shape.n_points
        self._check_expression(n)
        if self.colour is not None:
            if not isinstance(self.colour, SubModel):
                raise ValueError("colour must be a SubModel or None")
            if self.colour.n_points != n:
                raise ValueError(
                    f"colour model has {self.colour.n_points} vertices, shape model {n}"
                )
        tri = np.asarray(self.triangles)
        if tri.size and not np.issubdtype(tri.dtype, np.integer):
            raise ValueError(f"triangles must hold integers, got {tri.dtype}")
        tri = frozen_copy(tri.reshape(-1, 3) if tri.size == 0 else tri, np.int64)
        if tri.ndim != 2 or tri.shape[1] != 3:
            raise ValueError(f"triangles must have shape (M, 3), got {tri.shape}")
        if tri.size and (tri.min() < 0 or tri.max() >= n):
            raise ValueError(f"triangle vertex index out of range ({n} vertices)")
        object.__setattr__(self, "triangles", tri)
        if self.landmark_indices is not None:
            idx = np.asarray(self.landmark_indices)
            if idx.size and not np.issubdtype(idx.dtype, np.integer):
                raise ValueError("landmark_indices must hold integers")
            idx = frozen_copy(idx, np.int64)
            if idx.ndim != 1 or (idx.size and (idx.min() < 0 or idx.max() >= n)):
                raise ValueError(f"landmark_indices must be (L,) vertex indices in [0, {n})")
            object.__setattr__(self, "landmark_indices", idx)
            names = _strings(self.landmark_names, "landmark_names", len(idx))
            object.__setattr__(self, "landmark_names", names or tuple(map(str, range(len(idx)))))
        elif self.landmark_names:
            raise ValueError("landmark_names given without landmark_indices")
        count = int(self.n_samples) or None
        for name in ("sample_ids", "sample_subjects", "sample_emotions"):
            object.__setattr__(self, name, _strings(getattr(self, name), name, count))

    def _check_expression(self, n: int) -> None:
        if self.expression is not None:
            if not isinstance(self.expression, SubModel):
                raise ValueError("expression must be a SubModel or None")
            if self.expression.n_points != n:
                raise ValueError(
                    f"expression model has {self.expression.n_points} vertices, shape model {n}"
                )
            if self.expression.tangent_normal is not None:
                raise ValueError("the expression model is a plain (mm) model: no tangent_normal")
        names = tuple(str(v) for v in self.blendshape_names)
        if self.blendshapes is None:
            if names:
                raise ValueError("blendshape_names given without blendshapes")
        else:
            if self.expression is None:
                raise ValueError("blendshapes need an expression model")
            shapes = frozen_copy(self.blendshapes)
            if shapes.ndim != 3 or shapes.shape[1:] != (n, 3):
                raise ValueError(f"blendshapes must have shape (B, {n}, 3), got {shapes.shape}")
            if not np.isfinite(shapes).all():
                raise ValueError("blendshapes hold NaN or inf")
            if len(names) != len(shapes) or len(set(names)) != len(names):
                raise ValueError(
                    f"blendshape_names must be {len(shapes)} distinct names, got {names}"
                )
            object.__setattr__(self, "blendshapes", shapes)
        object.__setattr__(self, "blendshape_names", names)
        alignment = str(self.expression_alignment)
        if alignment not in EXPRESSION_ALIGNMENTS:
            raise ValueError(
                f"expression_alignment must be one of {EXPRESSION_ALIGNMENTS}, got {alignment!r}"
            )
        if alignment != "none" and self.expression is None:
            raise ValueError(f"expression_alignment {alignment!r} needs an expression model")
        object.__setattr__(self, "expression_alignment", alignment)

    # -- properties ----------------------------------------------------------------------
    @property
    def has_expression(self) -> bool:
        """Whether the model has an expression part (then ``shape`` is identity only)."""
        return self.expression is not None

    @property
    def n_points(self) -> int:
        """Number of model vertices ``N``."""
        return self.shape.n_points

    @property
    def has_colour(self) -> bool:
        """Whether the model has a colour sub-model."""
        return self.colour is not None

    # -- faces ----------------------------------------------------------------------------
    def instance(
        self,
        alpha: np.ndarray | None = None,
        beta: np.ndarray | None = None,
        *,
        expression: np.ndarray | None = None,
        blendshape_weights: Mapping[str, float] | None = None,
    ) -> TexturedMesh:
        """The face ``F(alpha, beta)`` of eq. 6.35 as a mesh.

        Parameters
        ----------
        alpha : (K',) float, optional
            Leading shape (identity) coefficients in sigma units (module docstring); None:
            the mean.
        beta : (K'',) float, optional
            Leading colour coefficients in sigma units; None: the mean colour.
        expression : (M',) float, optional
            Leading expression coefficients in sigma units: adds
            ``expression.vector(expression)`` (its mean included, as BFM 2017 and eos do)
            to the shape. None: no expression (the neutral identity face).
        blendshape_weights : mapping of str to float, optional
            Named blendshapes added with these weights (1: the full blendshape).

        Returns
        -------
        TexturedMesh
            ``points (N, 3)`` mm, the model's triangles, per-vertex ``colours (N, 3)``
            uint8 (RGB clipped to [0, 1], times 255, rounded; None for shape-only models)
            and vertex-anchored landmarks if the model has them.
        """
        if alpha is not None and np.ndim(alpha) != 1:
            raise ValueError("alpha must be one coefficient vector (K,)")
        points = self.shape.vector(alpha).reshape(-1, 3)
        if expression is not None:
            if self.expression is None:
                raise ValueError("expression coefficients given but the model has no expression")
            if np.ndim(expression) != 1:
                raise ValueError("expression must be one coefficient vector (M,)")
            points = points + self.expression.vector(expression).reshape(-1, 3)
        if blendshape_weights:
            points = points + self.blendshape_offset(blendshape_weights)
        colours = None
        if self.colour is not None:
            if beta is not None and np.ndim(beta) != 1:
                raise ValueError("beta must be one coefficient vector (K,)")
            rgb = self.colour.vector(beta).reshape(-1, 3)
            colours = np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
        elif beta is not None:
            raise ValueError("beta given but the model has no colour model")
        return TexturedMesh(
            points, self.triangles, colours=colours, landmarks=self._landmarks(points)
        )

    def _landmarks(self, points: np.ndarray) -> Landmarks | None:
        if self.landmark_indices is None or not len(self.landmark_indices):
            return None
        return Landmarks(
            points[self.landmark_indices], space="mesh", vertex_indices=self.landmark_indices
        )

    def blendshape_offset(self, weights: Mapping[str, float]) -> np.ndarray:
        """``(N, 3)`` mm: the sum of named blendshapes times their weights.

        Raises
        ------
        ValueError
            An unknown name (the message lists the known ones) or a non-finite weight.
        """
        offset = np.zeros((self.n_points, 3))
        index = {name: i for i, name in enumerate(self.blendshape_names)}
        for name, weight in weights.items():
            if name not in index:
                known = ", ".join(self.blendshape_names) or "none"
                raise ValueError(f"unknown blendshape {name!r}; known: {known}")
            w = float(weight)
            if not np.isfinite(w):
                raise ValueError(f"blendshape weight of {name!r} is not finite")
            offset += w * self.blendshapes[index[name]]
        return offset

    def mean_mesh(self) -> TexturedMesh:
        """The mean face (eq. 6.1)."""
        return self.instance()

    def sample_coefficients(
        self, rng: np.random.Generator, *, clip: ClipRegion | None = None
    ) -> Coefficients:
        """Random coefficients from the Gaussian of eq. 6.36, optionally clipped.

        ``clip`` is a :class:`BoxRegion` (±3 sigma per component, thesis 6.5) or a
        :class:`MahalanobisBall`, applied to shape and colour separately.
        """
        alpha = self.shape.sample_coefficients(rng, clip=clip)
        beta = None if self.colour is None else self.colour.sample_coefficients(rng, clip=clip)
        return Coefficients(alpha, beta)

    def sample(
        self, rng: np.random.Generator, *, clip: ClipRegion | None = None
    ) -> TexturedMesh:
        """A random face: :meth:`sample_coefficients` then :meth:`instance`."""
        alpha, beta = self.sample_coefficients(rng, clip=clip)
        return self.instance(alpha, beta)

    def sample_face_coefficients(
        self, rng: np.random.Generator, *, clip: ClipRegion | None = None
    ) -> FaceCoefficients:
        """Identity, expression and colour coefficients drawn from their Gaussians.

        Identity, expression and colour are independent ``N(0, I)`` in sigma units
        (``expression`` is None for a model without one); ``clip`` is applied to each
        part separately. The draws come in the order identity, colour, expression, so
        the first two equal :meth:`sample_coefficients` with the same ``rng`` state.
        """
        alpha, beta = self.sample_coefficients(rng, clip=clip)
        gamma = (
            None
            if self.expression is None
            else self.expression.sample_coefficients(rng, clip=clip)
        )
        return FaceCoefficients(alpha, gamma, beta)

    def sample_face(
        self, rng: np.random.Generator, *, clip: ClipRegion | None = None
    ) -> TexturedMesh:
        """A random face with a random expression: :meth:`sample_face_coefficients`, then
        :meth:`instance` (without an expression model: the same as :meth:`sample`)."""
        c = self.sample_face_coefficients(rng, clip=clip)
        return self.instance(c.identity, c.colour, expression=c.expression)

    def joint_shape(self) -> SubModel:
        """Identity and expression as one shape model: the same Gaussian of faces.

        The sum of the two independent parts is ``N(m_s + m_e, A_s A_s^T + A_e A_e^T)``
        (``A = B diag(sigma)``); its eigendecomposition (thin QR of ``[A_s, A_e]``, then
        the small ``R R^T``) gives an orthonormal basis of at most ``K + M`` components
        with their variances. A fitter that knows one shape model (``mean + B sigma c``)
        fits identity and expression together with it; :meth:`project_joint` of the
        fitted face then splits it into identity and expression coefficients (for a face
        in the joint span, with ``regularisation = 0``, the posterior mean of the two
        parts given the face).

        Returns
        -------
        SubModel
            Plain (no tangent normal), mm; noise variance: the identity model's.

        Raises
        ------
        ValueError
            The model has no expression part.
        """
        if self.expression is None:
            raise ValueError("joint_shape needs a model with an expression part")
        a = np.hstack(
            [self.shape.basis * self.shape.stddevs, self.expression.basis * self.expression.stddevs]
        )
        q, r = np.linalg.qr(a)
        variances, u = np.linalg.eigh(r @ r.T)
        order = np.argsort(variances)[::-1]
        variances, u = np.clip(variances[order], 0.0, None), u[:, order]
        keep = variances > variances[0] * 1e-12 if variances.size else variances > 0
        basis = normalise_signs((q @ u[:, keep]).T).T
        return SubModel(
            self.shape.mean + self.expression.mean,
            basis,
            variances[keep],
            self.shape.noise_variance,
        )

    def mahalanobis_parts(
        self, coefficients: FaceCoefficients
    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """:func:`mahalanobis` of each part: ``{"identity": (d, p), "expression": ...,
        "colour": ...}``, for the parts that are not None.

        Each part is its own Gaussian, so each distance has its own chi-squared tail
        (degrees of freedom: that part's coefficient count).
        """
        parts = {"identity": coefficients.identity}
        if coefficients.expression is not None:
            parts["expression"] = coefficients.expression
        if coefficients.colour is not None:
            parts["colour"] = coefficients.colour
        return {name: mahalanobis(c) for name, c in parts.items()}

    def project_joint(
        self,
        face: TexturedMesh | np.ndarray,
        colours: np.ndarray | None = None,
        *,
        regularisation: float = 0.0,
        n_identity: int | None = None,
        n_expression: int | None = None,
        pose: bool | None = None,
    ) -> JointProjection:
        """Identity and expression coefficients of a face, fitted together.

        Minimises ``|x - m_s - m_e - A_s c_s - A_e c_e|**2 + lambda (|c_s|**2 + |c_e|**2)``
        with ``A = B diag(sigma)`` (sigma-unit coefficients), i.e. the maximum a
        posteriori coefficients of the model with isotropic noise of variance ``lambda``
        (the two subspaces need not be orthogonal, so one projection per part would
        not do). A tangent-space identity model removes each face's overall scale, so for
        it the identity part gets a free scale ``f`` (unregularised):
        ``face = f identity(c_s) + expression(c_e)``; the identity penalty is then
        ``lambda |f c_s|**2 / <n|x>**2``.

        Parameters
        ----------
        face : TexturedMesh, (N, 3) or (n, N, 3) float
            Points in mm in the model's frame and vertex order (a batch: one solve each).
        colours : (N, 3) float in [0, 1] or uint8, optional
            For ``colour`` coefficients (single faces only; a mesh's own colours are used
            when not given), projected on the colour model alone.
        regularisation : float
            ``lambda >= 0``, mm². 0: least squares (minimum-norm where the two subspaces
            overlap).
        n_identity, n_expression : int, optional
            Use only the leading components of each part.
        pose : bool, optional
            Also fit a rigid motion (a similarity with ``expression_alignment ==
            "similarity"``) from the model's frame to the face's: alternately the face
            is mapped into the model's frame and projected, and the model face is
            Procrustes-aligned onto the face (until the fitted face stops moving, at
            most :data:`POSE_ITERATIONS` rounds). ``points``,
            ``neutral`` and ``residual_mm`` are then in the face's frame. Default: where
            the model's expression offsets were aligned (``expression_alignment`` other
            than ``"none"``), whose faces lie in their neutral's frame, not the scan's.

        Returns
        -------
        JointProjection

        Raises
        ------
        ValueError
            The model has no expression part, or the face has the wrong shape.
        """
        if self.expression is None:
            raise ValueError("project_joint needs a model with an expression part")
        if regularisation < 0 or not np.isfinite(regularisation):
            raise ValueError(f"regularisation must be finite and >= 0, got {regularisation}")
        rgb = None
        if isinstance(face, TexturedMesh) or np.ndim(face) == 2:
            points, rgb = self._face_arrays(face, colours)
            vectors = points[None]
            single = True
        else:
            vectors = np.asarray(face, dtype=np.float64)
            if vectors.ndim != 3 or vectors.shape[1:] != (self.n_points, 3):
                raise ValueError(
                    f"faces must have shape (n, {self.n_points}, 3), got {vectors.shape}"
                )
            if not np.isfinite(vectors).all():
                raise ValueError("faces hold NaN or inf")
            vectors = vectors.reshape(len(vectors), -1)
            single = False
        ks = self.shape._n(n_identity)
        ke = self.expression._n(n_expression)
        system = _JointSystem.of(self.shape, self.expression, ks, ke)
        shared, per_scan = system.projections(system.residual_base(vectors))
        f0 = system.expected_scale(vectors)
        cs, ce = np.empty((len(vectors), ks)), np.empty((len(vectors), ke))
        neutral, fitted = np.empty_like(vectors), np.empty_like(vectors)
        if pose is None:
            pose = self.expression_alignment != "none"

        def solve_one(x: np.ndarray, j: int) -> None:
            sh, ps = system.projections(system.residual_base(x[None]))
            f, cs[j], e = system.solve(
                sh, ps, regularisation, float(system.expected_scale(x[None])[0])
            )
            ce[j] = e[0]
            neutral[j], face_j = system.face(f, cs[j], e)
            fitted[j] = face_j[0]

        for j in range(len(vectors)):
            if not pose:
                one = slice(j, j + 1)
                f, cs[j], e = system.solve(shared[one], per_scan[one], regularisation, f0[j])
                ce[j] = e[0]
                neutral[j], face_j = system.face(f, cs[j], e)
                fitted[j] = face_j[0]
                continue
            scan = vectors[j].reshape(-1, 3)
            to_scan = None  # model frame -> the face's frame
            x, previous = vectors[j], None
            for _ in range(POSE_ITERATIONS):
                solve_one(x, j)
                to_scan = _procrustes(
                    fitted[j].reshape(-1, 3),
                    scan,
                    scaling=self.expression_alignment == "similarity",
                ).transform
                x = to_scan.inverse().apply(scan).ravel()
                placed = to_scan.apply(fitted[j].reshape(-1, 3))
                if previous is not None and np.abs(placed - previous).max() < POSE_TOLERANCE_MM:
                    break
                previous = placed
            solve_one(x, j)
            fitted[j] = to_scan.apply(fitted[j].reshape(-1, 3)).ravel()
            neutral[j] = to_scan.apply(neutral[j].reshape(-1, 3)).ravel()
        residual = np.linalg.norm((vectors - fitted).reshape(len(vectors), -1, 3), axis=2)
        residual = residual.mean(axis=1)
        beta = None
        if single and self.colour is not None and rgb is not None:
            beta = self.colour.project(rgb)
        n = self.n_points
        if single:
            return JointProjection(
                FaceCoefficients(cs[0], ce[0], beta),
                fitted[0].reshape(n, 3),
                neutral[0].reshape(n, 3),
                float(residual[0]),
            )
        return JointProjection(
            FaceCoefficients(cs, ce, None),
            fitted.reshape(-1, n, 3),
            neutral.reshape(-1, n, 3),
            residual,
        )

    def _face_arrays(self, face, colours) -> tuple[np.ndarray, np.ndarray | None]:
        if isinstance(face, TexturedMesh):
            points = face.points
            if colours is None and face.colours is not None:
                colours = face.colours.astype(np.float64) / 255.0
        else:
            points = np.asarray(face, dtype=np.float64)
        if points.shape != (self.n_points, 3):
            raise ValueError(
                f"face must have {self.n_points} vertices in model correspondence, "
                f"got points of shape {points.shape}"
            )
        if colours is not None:
            colours = np.asarray(colours)
            if colours.dtype == np.uint8:
                colours = colours.astype(np.float64) / 255.0
            colours = np.asarray(colours, dtype=np.float64)
            if colours.shape != (self.n_points, 3):
                raise ValueError(f"colours must have shape ({self.n_points}, 3)")
        return points.reshape(-1), None if colours is None else colours.reshape(-1)

    def project(
        self,
        face: TexturedMesh | np.ndarray,
        colours: np.ndarray | None = None,
        *,
        n_components: int | None = None,
        regularisation: float = 0.0,
    ) -> Coefficients:
        """Sigma-unit coefficients of a face in correspondence (eq. 7.15).

        Parameters
        ----------
        face : TexturedMesh or (N, 3) float
            Points in mm in the model's frame and vertex order. A mesh's uint8 colours are
            used for ``beta`` unless ``colours`` is given.
        colours : (N, 3) float in [0, 1] or uint8, optional
        n_components : int, optional
            Leading components to use (for both sub-models, capped at each one's K).
        regularisation : float
            See :meth:`SubModel.project` (squared mm for shape; the same number is used for
            colour, so prefer 0 or call the sub-models directly).

        Returns
        -------
        Coefficients
            ``beta`` is None when the model or the face has no colour.
        """
        points, rgb = self._face_arrays(face, colours)
        ks = None if n_components is None else min(n_components, self.shape.n_components)
        alpha = self.shape.project(points, n_components=ks, regularisation=regularisation)
        beta = None
        if self.colour is not None and rgb is not None:
            kc = None if n_components is None else min(n_components, self.colour.n_components)
            beta = self.colour.project(rgb, n_components=kc, regularisation=regularisation)
        return Coefficients(alpha, beta)

    def reconstruct(
        self,
        face: TexturedMesh | np.ndarray,
        colours: np.ndarray | None = None,
        *,
        n_components: int | None = None,
        regularisation: float = 0.0,
    ) -> TexturedMesh:
        """The closest model face (eq. 7.2) to ``face``, on the model's topology."""
        points, rgb = self._face_arrays(face, colours)
        ks = None if n_components is None else min(n_components, self.shape.n_components)
        new_points = self.shape.reconstruct(
            points, n_components=ks, regularisation=regularisation
        ).reshape(-1, 3)
        new_colours = None
        if self.colour is not None:
            if rgb is None:
                new_rgb = self.colour.mean
            else:
                kc = None if n_components is None else min(n_components, self.colour.n_components)
                new_rgb = self.colour.reconstruct(
                    rgb, n_components=kc, regularisation=regularisation
                )
            new_colours = np.round(np.clip(new_rgb.reshape(-1, 3), 0, 1) * 255).astype(np.uint8)
        return TexturedMesh(
            new_points, self.triangles, colours=new_colours, landmarks=self._landmarks(new_points)
        )

    def mahalanobis(self, coefficients: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`mahalanobis` of sigma-unit coefficients (eq. 6.37)."""
        return mahalanobis(coefficients)


@dataclass(frozen=True, eq=False)
class _JointSystem:
    """Normal equations of identity + expression fits (the parts that do not depend on
    the faces): columns ``[m_s] + B_s diag(s_s)`` shared by a subject's scans (``m_s``
    only with ``scale``: a tangent-space identity model gives each face its own scale
    ``f``, ``face = f (m_s + A_s c_s) + m_e + A_e c_e``) and ``B_e diag(s_e)`` per scan."""

    shape: SubModel
    expression: SubModel
    ks: int
    ke: int
    scale: bool
    g_shared: np.ndarray  # (p, p)
    g_cross: np.ndarray  # (p, q)
    g_expression: np.ndarray  # (q, q)

    @classmethod
    def of(cls, shape: SubModel, expression: SubModel, ks: int, ke: int) -> _JointSystem:
        scale = shape.tangent_normal is not None
        bs, be = shape.basis[:, :ks], expression.basis[:, :ke]
        ss, se = shape.stddevs[:ks], expression.stddevs[:ke]
        cross = (bs.T @ be) * ss[:, None] * se[None, :]  # orthonormal bases: diagonal blocks
        g_shared, g_cross = np.diag(ss * ss), cross
        if scale:
            m = shape.mean
            ms = (m @ bs) * ss
            g_shared = np.block([[np.array([[m @ m]]), ms[None]], [ms[:, None], g_shared]])
            g_cross = np.vstack([((m @ be) * se)[None], cross])
        return cls(shape, expression, ks, ke, scale, g_shared, g_cross, np.diag(se * se))

    def residual_base(self, x: np.ndarray) -> np.ndarray:
        """``x - m_e`` (with scale) or ``x - m_s - m_e``: what the columns must explain."""
        r = x - self.expression.mean
        return r if self.scale else r - self.shape.mean

    def projections(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(n, p)`` and ``(n, q)`` inner products of residuals with the columns."""
        bs, be = self.shape.basis[:, : self.ks], self.expression.basis[:, : self.ke]
        shared = (r @ bs) * self.shape.stddevs[: self.ks]
        if self.scale:
            shared = np.hstack([(r @ self.shape.mean)[:, None], shared])
        return shared, (r @ be) * self.expression.stddevs[: self.ke]

    def solve(
        self, shared: np.ndarray, per_scan: np.ndarray, regularisation: float, f0: float
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """Scale ``f``, identity ``(ks,)`` and expression ``(s, ke)`` sigma-unit
        coefficients of one subject's ``s`` scans (one shared identity and scale).

        ``shared (s, p)`` and ``per_scan (s, q)`` are :meth:`projections`; ``f0`` is the
        expected scale (weights the identity penalty ``lambda |f c_s|**2 / f0**2``)."""
        s = len(per_scan)
        p, q = self.g_shared.shape[0], self.ke
        size = p + s * q
        gram = np.zeros((size, size))
        rhs = np.zeros(size)
        gram[:p, :p] = s * self.g_shared
        rhs[:p] = shared.sum(axis=0)
        off = 1 if self.scale else 0
        gram[off:p, off:p] += (regularisation / (f0 * f0)) * np.eye(p - off)
        for j in range(s):
            block = slice(p + j * q, p + (j + 1) * q)
            gram[:p, block] = self.g_cross
            gram[block, :p] = self.g_cross.T
            gram[block, block] = self.g_expression + regularisation * np.eye(q)
            rhs[block] = per_scan[j]
        solution = np.linalg.lstsq(gram, rhs, rcond=None)[0]
        f = float(solution[0]) if self.scale else 1.0
        if self.scale and not f > 0:
            raise ValueError(f"the fitted face scale is not positive ({f:.3g})")
        return f, solution[off:p] / f, solution[p:].reshape(s, q)

    def face(self, f: float, identity: np.ndarray, expression: np.ndarray):
        """``(neutral (D,), faces (s, D))`` mm of a solution of :meth:`solve`."""
        neutral = f * self.shape.vector(identity)
        return neutral, neutral + self.expression.vector(expression)

    def expected_scale(self, x: np.ndarray) -> np.ndarray:
        """``(n,)`` each face's tangent factor ``<n|x>`` (1 without scale)."""
        if not self.scale:
            return np.ones(len(x))
        return x @ self.shape.tangent_normal


def _as_faces(array, name: str) -> np.ndarray:
    a = np.asarray(array, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] < 2 or a.shape[1] == 0:
        raise ValueError(f"{name} must have shape (k >= 2, N, 3), got {a.shape}")
    if not np.isfinite(a).all():
        bad = int(np.flatnonzero(~np.isfinite(a).all(axis=(1, 2)))[0])
        raise ValueError(f"{name} holds NaN or inf (face {bad})")
    return a


def build_model(
    shapes: np.ndarray,
    colours: np.ndarray | None,
    triangles: np.ndarray,
    *,
    tangent: bool = True,
    n_components: int | None = None,
    variance_fraction: float | None = None,
    landmark_indices: np.ndarray | None = None,
    landmark_names: Sequence[str] | None = None,
    sample_ids: Sequence[str] | None = None,
    sample_subjects: Sequence[str] | None = None,
    sample_emotions: Sequence[str] | None = None,
) -> MorphableModel:
    """Build a morphable model from faces in dense correspondence (thesis chapter 6).

    Parameters
    ----------
    shapes : (k, N, 3) float
        Registered shapes, mm, one shared vertex order.
    colours : (k, N, 3) float in [0, 1], optional
        Per-vertex RGB of each face; None for a shape-only model.
    triangles : (M, 3) int
        The shared topology.
    tangent : bool
        Tangent-space PCA (thesis 6.4.1) for shape and colour; False: plain PCA in mm and
        RGB units. Either way the model is in mm / [0, 1] RGB
        (see :mod:`morphable.model.pca`).
    n_components, variance_fraction
        Truncation, per sub-model (see :func:`~morphable.model.pca.fit_pca`).
    landmark_indices, landmark_names
        Landmark vertices and their names.
    sample_ids, sample_subjects, sample_emotions : sequences of str, optional
        Per-face metadata, stored with the model.

    Returns
    -------
    MorphableModel

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> base = rng.normal(size=(30, 3)) * 50
    >>> shapes = base + rng.normal(size=(8, 30, 3))
    >>> model = build_model(shapes, None, [[0, 1, 2]], tangent=False)
    >>> model.shape.n_components, model.instance().points.shape
    (7, (30, 3))
    """
    s = _as_faces(shapes, "shapes")
    k, n, _ = s.shape
    shape_pca = fit_pca(
        s.reshape(k, -1),
        tangent=tangent,
        n_components=n_components,
        variance_fraction=variance_fraction,
    )
    colour_model = None
    if colours is not None:
        c = _as_faces(colours, "colours")
        if c.shape != s.shape:
            raise ValueError(f"colours must have shape {s.shape}, got {c.shape}")
        colour_pca = fit_pca(
            c.reshape(k, -1),
            tangent=tangent,
            n_components=n_components,
            variance_fraction=variance_fraction,
        )
        colour_model = submodel_from_pca(colour_pca)
    return MorphableModel(
        shape=submodel_from_pca(shape_pca),
        colour=colour_model,
        triangles=np.asarray(triangles),
        landmark_indices=None if landmark_indices is None else np.asarray(landmark_indices),
        landmark_names=tuple(landmark_names or ()),
        sample_ids=tuple(sample_ids or ()),
        sample_subjects=tuple(sample_subjects or ()),
        sample_emotions=tuple(sample_emotions or ()),
        n_samples=k,
    )

"""Face priors: the population models that synthetic subjects and expressions are drawn from.

A prior fixes a topology (template points, triangles, a face-region mask and the 68 iBUG
landmarks as vertex indices) and maps identity and expression coefficients to a shape in
the canonical frame of :mod:`morphable.geometry.conventions` (mm; x to the subject's left
ear, y up, z out of the face; origin roughly at the centre of the head).

Both built-in priors are *linear*: ``shape = mean + Σ w_i identity_i + Σ e_j expression_j``
(the form of a 3D morphable model, thesis 2.3), so a model built from scans of them has a
known true shape space. The albedo of a subject is a solid texture
(:class:`~morphable.synth.albedo.SkinAlbedo`) evaluated at *template-frame* positions of
surface points: a colour is a function of where a point sits on the neutral mean face, so
the texture moves with the skin under any identity or expression.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Protocol, runtime_checkable

import numpy as np

from morphable.geometry.validation import as_frozen, check_indices
from morphable.synth.albedo import SkinAlbedo, sample_albedo

__all__ = [
    "EMOTIONS",
    "ExpressionTerm",
    "FaceInstance",
    "FacePrior",
    "FaceTopology",
    "LinearFacePrior",
]

#: Emotions the priors can make, in a fixed order (the order seeds per-scan randomness,
#: so a subset of emotions reproduces the same scans).
EMOTIONS: tuple[str, ...] = ("neutral", "happy", "sad", "surprise", "angry")


@dataclass(frozen=True, eq=False)
class FaceTopology:
    """The fixed mesh structure of a prior.

    Parameters
    ----------
    points : (n, 3) float64
        Template (mean identity, neutral expression) vertex positions, mm, canonical frame.
    triangles : (m, 3) int64
        Vertex indices, counter-clockwise seen from outside.
    face_mask : (n,) bool
        True on the face region (the part a frontal scanner sees and a model keeps).
    landmarks : (68,) int64
        Vertex index of each iBUG-68 landmark, in iBUG order.
    """

    points: np.ndarray
    triangles: np.ndarray
    face_mask: np.ndarray
    landmarks: np.ndarray

    def __post_init__(self) -> None:
        points = as_frozen(self.points, "points", dtype=np.float64, shape=(None, 3), finite=True)
        n = len(points)
        triangles = as_frozen(self.triangles, "triangles", dtype=np.int64, shape=(None, 3))
        check_indices(triangles, n, "triangle vertex", "vertices")
        mask = as_frozen(self.face_mask, "face_mask", dtype=bool, shape=(n,))
        landmarks = as_frozen(self.landmarks, "landmarks", dtype=np.int64, shape=(68,))
        check_indices(landmarks, n, "landmark vertex", "vertices")
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "triangles", triangles)
        object.__setattr__(self, "face_mask", mask)
        object.__setattr__(self, "landmarks", landmarks)

    @property
    def n_points(self) -> int:
        """Number of vertices ``n``."""
        return len(self.points)


@dataclass(frozen=True)
class ExpressionTerm:
    """One ingredient of an emotion: expression modes sharing a random intensity.

    Parameters
    ----------
    names : tuple of str
        Expression-mode names (e.g. ``("mouthSmile_L", "mouthSmile_R")``).
    low, high : float
        The shared intensity is drawn uniformly from ``[low, high]``.
    probability : float
        Chance that the term is present at all (else its intensity is 0).
    asymmetry : float
        Each name's intensity is the shared one times ``1 + U(-asymmetry, asymmetry)``.
    """

    names: tuple[str, ...]
    low: float
    high: float
    probability: float = 1.0
    asymmetry: float = 0.1


@dataclass(frozen=True, eq=False)
class FaceInstance:
    """One synthetic face: coefficients, shape and albedo.

    Parameters
    ----------
    identity : (k,) float64
        Identity coefficients (standard-normal units).
    expression : (j,) float64
        Expression intensities.
    emotion : str
        The emotion the expression was drawn for.
    points : (n, 3) float64
        The shape, mm, canonical frame, on the prior's topology.
    albedo : SkinAlbedo
        The subject's skin colour (a function of template-frame position).
    """

    identity: np.ndarray
    expression: np.ndarray
    emotion: str
    points: np.ndarray
    albedo: SkinAlbedo


@runtime_checkable
class FacePrior(Protocol):
    """What the scanner simulation needs from a population model of faces."""

    name: str
    topology: FaceTopology

    def sample_identity(self, rng: np.random.Generator) -> np.ndarray:
        """Identity coefficients ``(k,)`` of a random subject."""
        ...

    def expression(self, emotion: str, rng: np.random.Generator) -> np.ndarray:
        """Expression coefficients ``(j,)`` of a random instance of ``emotion``."""
        ...

    def shape(self, identity: np.ndarray, expression: np.ndarray) -> np.ndarray:
        """``(n, 3)`` float64 vertex positions, mm, canonical frame."""
        ...

    def albedo(self, rng: np.random.Generator) -> SkinAlbedo:
        """A random subject's albedo, a function of template-frame position."""
        ...


@dataclass(frozen=True, eq=False)
class LinearFacePrior:
    """A linear face model: ``mean + Σ w_i identity_i + Σ e_j expression_j``.

    Parameters
    ----------
    name : str
        Human-readable name recorded in ground truth (``"procedural"``, ``"ict-facekit"``).
    topology : FaceTopology
        ``topology.points`` is the mean shape.
    identity_basis : (k, n, 3) float32
        Identity modes as offsets, mm, already scaled by their standard deviation:
        identity coefficients are ``N(0, 1)``.
    expression_basis : (j, n, 3) float32
        Expression modes as offsets, mm, at intensity 1.
    expression_names : tuple of str
        Name of each expression mode.
    recipes : mapping of str to tuple of ExpressionTerm
        How each emotion is composed from the expression modes.
    identity_scale : float
        Identity coefficients are drawn as ``N(0, identity_scale²)`` (1 = the model's
        own population spread).
    source : str, optional
        Where the model was read from (a file path), if anywhere.
    source_vertices : (n,) int64, optional
        For a prior cut from a larger mesh: each vertex's index in the source mesh.

    Examples
    --------
    >>> from morphable.synth.procedural import procedural_prior
    >>> prior = procedural_prior()
    >>> rng = np.random.default_rng(0)
    >>> shape = prior.shape(prior.sample_identity(rng), prior.expression("happy", rng))
    >>> shape.shape == prior.topology.points.shape
    True
    """

    name: str
    topology: FaceTopology
    identity_basis: np.ndarray
    expression_basis: np.ndarray
    expression_names: tuple[str, ...]
    recipes: Mapping[str, tuple[ExpressionTerm, ...]] = field(default_factory=dict)
    identity_scale: float = 1.0
    source: str | None = None
    source_vertices: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = self.topology.n_points
        if self.source_vertices is not None:
            sv = as_frozen(self.source_vertices, "source_vertices", dtype=np.int64, shape=(n,))
            object.__setattr__(self, "source_vertices", sv)
        ib = as_frozen(self.identity_basis, "identity_basis", dtype=np.float32, shape=(None, n, 3))
        eb = as_frozen(
            self.expression_basis, "expression_basis", dtype=np.float32, shape=(None, n, 3)
        )
        names = tuple(str(s) for s in self.expression_names)
        if len(names) != len(eb):
            raise ValueError(f"{len(names)} expression names for {len(eb)} expression modes")
        known = set(names)
        for emotion, terms in self.recipes.items():
            for term in terms:
                missing = [s for s in term.names if s not in known]
                if missing:
                    raise ValueError(f"emotion {emotion!r} uses unknown expression modes {missing}")
        object.__setattr__(self, "identity_basis", ib)
        object.__setattr__(self, "expression_basis", eb)
        object.__setattr__(self, "expression_names", names)
        object.__setattr__(self, "recipes", MappingProxyType(dict(self.recipes)))
        # flattened views for one matrix product per shape
        object.__setattr__(self, "_ib_flat", ib.reshape(len(ib), -1))
        object.__setattr__(self, "_eb_flat", eb.reshape(len(eb), -1))

    @property
    def n_identity(self) -> int:
        """Number of identity modes ``k``."""
        return len(self.identity_basis)

    @property
    def emotions(self) -> tuple[str, ...]:
        """Emotions this prior can make (neutral always)."""
        return tuple(e for e in EMOTIONS if e == "neutral" or e in self.recipes)

    def sample_identity(self, rng: np.random.Generator) -> np.ndarray:
        """``(k,)`` float64 identity coefficients, ``N(0, identity_scale²)``."""
        return rng.standard_normal(self.n_identity) * self.identity_scale

    def expression(self, emotion: str, rng: np.random.Generator) -> np.ndarray:
        """``(j,)`` float64 expression intensities for a random instance of ``emotion``.

        Raises
        ------
        ValueError
            If the prior has no recipe for ``emotion``.
        """
        coefficients = np.zeros(len(self.expression_names))
        if emotion == "neutral":
            return coefficients
        try:
            terms = self.recipes[emotion]
        except KeyError:
            raise ValueError(
                f"prior {self.name!r} cannot make emotion {emotion!r}; known: {self.emotions}"
            ) from None
        index = {name: i for i, name in enumerate(self.expression_names)}
        for term in terms:
            # draw every number whether or not the term is present: the stream stays aligned
            present = rng.random() < term.probability
            level = rng.uniform(term.low, term.high)
            jitter = rng.uniform(-term.asymmetry, term.asymmetry, size=len(term.names))
            if present:
                for name, j in zip(term.names, jitter, strict=True):
                    coefficients[index[name]] += level * (1.0 + j)
        return coefficients

    def shape(self, identity: np.ndarray, expression: np.ndarray) -> np.ndarray:
        """``(n, 3)`` float64 vertex positions, mm, canonical frame."""
        identity = np.asarray(identity, dtype=np.float64)
        expression = np.asarray(expression, dtype=np.float64)
        if identity.shape != (self.n_identity,):
            raise ValueError(f"identity must have shape ({self.n_identity},), got {identity.shape}")
        if expression.shape != (len(self.expression_names),):
            raise ValueError(
                f"expression must have shape ({len(self.expression_names)},),"
                f" got {expression.shape}"
            )
        offset = identity.astype(np.float32) @ self._ib_flat
        offset += expression.astype(np.float32) @ self._eb_flat
        return self.topology.points + offset.reshape(-1, 3).astype(np.float64)

    def albedo(self, rng: np.random.Generator) -> SkinAlbedo:
        """A random subject's albedo, laid out by the template's landmarks."""
        return sample_albedo(self.topology.points[self.topology.landmarks], rng)

    def instance(
        self, emotion: str, identity: np.ndarray, albedo: SkinAlbedo, rng: np.random.Generator
    ) -> FaceInstance:
        """A :class:`FaceInstance` of a subject (identity, albedo) showing ``emotion``."""
        expression = self.expression(emotion, rng)
        return FaceInstance(
            identity=np.asarray(identity, dtype=np.float64),
            expression=expression,
            emotion=emotion,
            points=self.shape(identity, expression),
            albedo=albedo,
        )


def emotion_code(emotion: str) -> int:
    """Position of ``emotion`` in :data:`EMOTIONS` (seeds per-scan randomness)."""
    try:
        return EMOTIONS.index(emotion)
    except ValueError:
        raise ValueError(f"unknown emotion {emotion!r}; known: {', '.join(EMOTIONS)}") from None


def check_emotions(emotions: Sequence[str]) -> tuple[str, ...]:
    """Lower-cased, validated emotion names (``ValueError`` names an unknown one)."""
    names = tuple(str(e).strip().lower() for e in emotions)
    for e in names:
        emotion_code(e)
    if len(set(names)) != len(names):
        raise ValueError(f"emotions repeat: {names}")
    return names

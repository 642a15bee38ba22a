"""Emotion directions in a mixed-emotion model's coefficient space.

A model file stores its training faces' emotion labels (``sample_emotions``) but not
their coefficients. Given single-emotion models of the same topology (``morphable
build`` writes ``model.h5`` and ``models/<emotion>.h5``), the direction of emotion ``e``
is the mean face of ``e``'s model minus the mean face of the ``neutral`` model (or,
without one, minus the mixed model's own mean), projected onto the mixed model's
components (:meth:`~morphable.model.model.SubModel.project`, thesis 7.2, eq. 7.15),
shape and colour separately. Adding ``w`` times a direction to a face's coefficients
moves it ``w`` of the way from neutral towards that emotion's mean, within the mixed
model's span (thesis 7.1, "the role of emotion and identity in a mixed model's
principal components": a mixed model holds emotion modes beside identity ones).

Pure functions on :class:`~morphable.model.model.MorphableModel` values; finding the
single-emotion models (files) is the caller's.

Examples
--------
>>> import numpy as np
>>> from morphable.model.model import build_model
>>> rng = np.random.default_rng(0)
>>> base = rng.normal(size=(5, 3))
>>> neutral = [base + 0.1 * rng.normal(size=(5, 3)) for _ in range(3)]
>>> happy = [base + [0.0, 0.0, 2.0] + 0.1 * rng.normal(size=(5, 3)) for _ in range(3)]
>>> triangles = np.array([[0, 1, 2], [2, 3, 4]])
>>> mixed = build_model(np.stack(neutral + happy), None, triangles, tangent=False,
...                     sample_emotions=["neutral"] * 3 + ["happy"] * 3)
>>> emotion_labels(mixed)
('happy', 'neutral')
>>> models = {e: build_model(np.stack(f), None, triangles, tangent=False,
...                          sample_emotions=[e] * 3)
...           for e, f in (("neutral", neutral), ("happy", happy))}
>>> found = emotion_directions(mixed, models)
>>> list(found.directions), found.reference
(['happy'], 'neutral')
>>> alpha, _ = apply_emotions(found, {"happy": 1.0}, np.zeros(mixed.shape.n_components))
>>> moved = mixed.shape.vector(alpha).reshape(5, 3) - mixed.shape.vector().reshape(5, 3)
>>> bool(np.allclose(moved, models["happy"].shape.mean.reshape(5, 3)
...                  - models["neutral"].shape.mean.reshape(5, 3), atol=1e-9))
True
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from morphable.model.model import MorphableModel

__all__ = [
    "NEUTRAL",
    "EmotionDirection",
    "EmotionDirections",
    "apply_emotions",
    "emotion_directions",
    "emotion_labels",
    "single_emotion",
]

#: The label whose model mean is the origin of the directions, when such a model is given.
NEUTRAL = "neutral"
#: Labels that name no emotion.
_NOT_EMOTIONS = ("", "unknown")


@dataclass(frozen=True, eq=False)
class EmotionDirection:
    """One emotion's direction, in the mixed model's sigma units.

    Attributes
    ----------
    shape : (K_shape,) float64
        Shape coefficients of the direction (sigma units of the shape components).
    colour : (K_colour,) float64 or None
        Colour coefficients, or None when either model has no colour.
    """

    shape: np.ndarray
    colour: np.ndarray | None


@dataclass(frozen=True)
class EmotionDirections:
    """The emotion directions of one mixed model.

    Attributes
    ----------
    directions : mapping of str to EmotionDirection
        By emotion, sorted by name; the reference emotion has none.
    reference : str or None
        :data:`NEUTRAL` when the neutral model's mean is the origin, None when the mixed
        model's own mean is.
    """

    directions: Mapping[str, EmotionDirection] = field(default_factory=lambda: MappingProxyType({}))
    reference: str | None = None


def emotion_labels(model: MorphableModel) -> tuple[str, ...]:
    """The distinct emotion labels of a model's training faces, sorted.

    Empty and ``"unknown"`` labels name no emotion and are left out.
    """
    return tuple(sorted({e for e in model.sample_emotions if e not in _NOT_EMOTIONS}))


def single_emotion(model: MorphableModel, other: MorphableModel) -> str | None:
    """The emotion ``other`` is a single-emotion model of, for ``model``, or None.

    ``other`` qualifies when it has ``model``'s number of points and every one of its
    training faces carries the same label (any label, ``"unknown"`` included: the caller
    matches it against :func:`emotion_labels`).
    """
    emotions = set(other.sample_emotions)
    if other.n_points != model.n_points or len(emotions) != 1:
        return None
    (emotion,) = emotions
    return emotion


def emotion_directions(
    model: MorphableModel, emotion_models: Mapping[str, MorphableModel]
) -> EmotionDirections:
    """The direction of each emotion of ``emotion_models`` in ``model``'s coefficients.

    Parameters
    ----------
    model : MorphableModel
        The mixed-emotion model whose coefficient space the directions live in.
    emotion_models : mapping of str to MorphableModel
        A single-emotion model per emotion label, each with ``model``'s topology. The
        one labelled :data:`NEUTRAL`, when present, is the origin; otherwise ``model``'s
        own mean is.

    Returns
    -------
    EmotionDirections
        Direction of emotion ``e``: ``project(mean_e) - project(mean_neutral)`` per
        sub-model (zero in place of the second term without a neutral model), sigma
        units; colour only when ``model`` and ``e``'s model both have colour.
    """
    reference = emotion_models.get(NEUTRAL)

    def coefficients(sub_self, sub_other):
        return sub_self.project(sub_other.mean)

    zero_s = np.zeros(model.shape.n_components)
    ref_s = coefficients(model.shape, reference.shape) if reference is not None else zero_s
    ref_c = None
    if model.colour is not None:
        ref_c = (
            coefficients(model.colour, reference.colour)
            if reference is not None and reference.colour is not None
            else np.zeros(model.colour.n_components)
        )
    directions = {}
    for emotion, other in sorted(emotion_models.items()):
        if other is reference:
            continue
        d_s = coefficients(model.shape, other.shape) - ref_s
        d_c = None
        if model.colour is not None and other.colour is not None:
            d_c = coefficients(model.colour, other.colour) - ref_c
        directions[emotion] = EmotionDirection(d_s, d_c)
    return EmotionDirections(
        MappingProxyType(directions), NEUTRAL if reference is not None else None
    )


def apply_emotions(
    directions: EmotionDirections,
    weights: Mapping[str, float],
    shape: np.ndarray,
    colour: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Coefficients moved by ``weights[e]`` times each emotion's direction.

    Parameters
    ----------
    directions : EmotionDirections
    weights : mapping of str to float
        Weight per emotion, applied in the mapping's order.
    shape : (K_shape,) float
        Sigma-unit shape coefficients (not changed).
    colour : (K_colour,) float, optional
        Sigma-unit colour coefficients (not changed); a direction without colour leaves
        them as they are.

    Returns
    -------
    shape, colour : (K_shape,) float64, (K_colour,) float64 or None
        New arrays.

    Raises
    ------
    KeyError
        A weight names an emotion without a direction.
    """
    for emotion, weight in weights.items():
        if emotion not in directions.directions:
            raise KeyError(f"no emotion direction {emotion!r}")
        direction = directions.directions[emotion]
        shape = shape + weight * direction.shape
        if colour is not None and direction.colour is not None:
            colour = colour + weight * direction.colour
    return shape, colour

"""Statistical completion: unobserved vertices predicted from the other registrations.

A registered vertex whose resampled point had no trustworthy scan surface behind it
(:func:`morphable.correspond.dense.register_scan` marks it *unobserved*: no surface, a
grazing rim triangle, a triangle spanning a hole, beyond the scan's boundary, an open
mouth's lip gap) has no data of its own. Here its position and colour are *predicted*
from the observed part of the same face, with a Gaussian model of faces learnt from the
other registrations, as the Basel pipeline completes its scans (Luethi et al., "Gaussian
Process Morphable Models", 2018, posterior shape models):

1. The training faces ``X`` (``k x 3N``, aligned frame, mm; colours ``k x 3N`` RGB in
   [0, 1]) have the sample covariance ``S = A^T A / (k - 1)`` of their centred rows
   ``A = X - mean``, plus isotropic noise ``sigma^2`` per coordinate.
2. For a face ``x`` observed on the coordinates ``o``, the posterior mean of the whole
   face given ``x_o`` is (by the Woodbury identity, in the ``k x k`` space of the
   training faces)::

       x_hat = mean + A^T w,   w = (A_o A_o^T + (k - 1) sigma^2 I)^(-1) A_o (x_o - mean_o)

   the face's own registration is never among the training faces (leave one out).
3. The prediction does not meet the observed part exactly (the model has ``k - 1``
   dimensions and noise); the unobserved vertices take the prediction plus the
   harmonic interpolation of the observed residual ``x - x_hat``
   (:func:`~morphable.correspond.dense.fill_from_template` with ``x_hat`` as the
   template), so the face is continuous at the edge of what the scanner saw and equals
   the scan wherever it was observed. A few rounds of umbrella smoothing of the
   unobserved vertices (observed ones fixed) then remove the scanner noise the
   prediction inherits from the training faces (on a 1 mm grid it folds the surface).
4. The training faces' own unobserved vertices start from the mean-template fill and are
   replaced by their predictions; this is repeated ``iterations`` times (an EM-like
   missing-data estimate of the population).

With fewer than ``min_training`` other faces the covariance is not worth estimating and
the unobserved vertices take the mean-template fill instead; :meth:`Completion.method_for`
says which one each face got.

The ``k x k`` Gram matrix of the training faces is formed once per iteration; each face
then only subtracts the Gram of its *unobserved* coordinates, so one face costs
``O(k N_unobserved + k N)`` rather than ``O(k^2 N)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg

from morphable.correspond.dense import Registration, fill_from_template, harmonic_fill
from morphable.correspond.reference import ReferenceGrid
from morphable.transforms.similarity import Similarity

__all__ = [
    "METHOD_POSTERIOR",
    "METHOD_TEMPLATE",
    "Completion",
    "CompletionConfig",
    "fit_completion",
    "posterior_mean",
    "smooth_unobserved",
    "training_rows",
]

#: The unobserved vertices were predicted by the posterior of the population model.
METHOD_POSTERIOR = "posterior"
#: Too few other registrations: the unobserved vertices took the mean-template fill.
METHOD_TEMPLATE = "template"
#: Nothing was unobserved.
METHOD_NONE = "none"


@dataclass(frozen=True)
class CompletionConfig:
    """Options of :func:`fit_completion`.

    Attributes
    ----------
    min_training : int
        Fewest other registrations a posterior prediction needs; with fewer the
        unobserved vertices take the mean-template fill.
    shape_noise_mm2 : float
        ``sigma^2`` of the shape model, mm^2 per coordinate: how far the observed
        vertices may lie from the span of the training faces (registration error and
        scanner noise; about 1 mm).
    colour_noise : float
        ``sigma^2`` of the colour model, (RGB in [0, 1])^2 per channel.
    iterations : int
        Rounds of predicting the training faces' own unobserved vertices (0: they keep
        the mean-template fill).
    smoothing : int
        Rounds of umbrella smoothing of the unobserved vertices' offsets from the
        population mean (:func:`smooth_unobserved`), observed ones fixed: the prediction
        combines the training faces' scanner noise, which on a 1 mm grid folds the
        surface.
    max_training : int
        At most this many registrations (evenly spaced in the given order) form the
        population model; memory is ``2 x max_training x 3N`` floats.
    """

    min_training: int = 4
    shape_noise_mm2: float = 1.0
    colour_noise: float = 1e-3
    iterations: int = 2
    max_training: int = 200
    smoothing: int = 10

    def __post_init__(self) -> None:
        if self.min_training < 2:
            raise ValueError(f"min_training must be at least 2, got {self.min_training}")
        if not (self.shape_noise_mm2 > 0 and self.colour_noise > 0):
            raise ValueError("shape_noise_mm2 and colour_noise must be positive")
        if self.iterations < 0 or self.max_training < 2 or self.smoothing < 0:
            raise ValueError("iterations must be >= 0 and max_training >= 2")


def posterior_mean(
    training: np.ndarray,
    x: np.ndarray,
    observed: np.ndarray,
    *,
    noise: float,
    gram: np.ndarray | None = None,
) -> np.ndarray:
    """Posterior mean of a whole face given its observed coordinates (module docstring).

    Parameters
    ----------
    training : (k, D) float64
        Training faces (not including ``x``), any units.
    x : (D,) float64
        The face; only ``x[observed]`` is used.
    observed : (D,) bool
        Coordinates observed.
    noise : float
        ``sigma^2`` per coordinate, squared units of ``x``.
    gram : (k, k) float64, optional
        ``C C^T`` of ``C = training - training.mean(0)`` over *all* coordinates, if
        known (saves ``O(k^2 D)``).

    Returns
    -------
    (D,) float64
        ``mean + A^T w`` for every coordinate, observed ones included.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> basis = rng.normal(size=(2, 30))
    >>> faces = rng.normal(size=(20, 2)) @ basis
    >>> truth = np.array([0.5, -1.0]) @ basis
    >>> seen = np.arange(30) < 20
    >>> guess = posterior_mean(faces, np.where(seen, truth, 0.0), seen, noise=1e-9)
    >>> bool(np.allclose(guess[~seen], truth[~seen], atol=1e-5))
    True
    """
    training = np.asarray(training, dtype=np.float64)
    observed = np.asarray(observed, dtype=bool)
    k = len(training)
    mean = training.mean(axis=0)
    centred = training - mean
    missing = ~observed
    if gram is None:
        gram = centred @ centred.T
    gram_o = gram - centred[:, missing] @ centred[:, missing].T
    rhs = centred[:, observed] @ (x[observed] - mean[observed])
    system = gram_o + (k - 1) * noise * np.eye(k)
    w = scipy.linalg.solve(system, rhs, assume_a="pos")
    return mean + centred.T @ w


@dataclass(frozen=True, eq=False)
class Completion:
    """A population model of completed faces, to predict a registration's unobserved part.

    Attributes
    ----------
    ids : tuple of str
        Scans of the training faces, in order.
    shapes : (k, 3N) float64
        Completed training shapes, aligned frame, mm.
    colours : (k, 3N) float64
        Completed training colours, RGB in [0, 1].
    config : CompletionConfig
    iterations : int
        Rounds of re-predicting the training faces that were run.
    gram_shape, gram_colour : (k, k) float64
        Gram matrices of the centred training shapes and colours.
    """

    ids: tuple[str, ...]
    shapes: np.ndarray
    colours: np.ndarray
    config: CompletionConfig
    iterations: int
    gram_shape: np.ndarray
    gram_colour: np.ndarray

    def method_for(self, scan_id: str, registration: Registration) -> str:
        """Which method :meth:`complete` uses for this registration."""
        if registration.covered.all():
            return METHOD_NONE
        others = len(self.ids) - (scan_id in self.ids)
        return METHOD_POSTERIOR if others >= self.config.min_training else METHOD_TEMPLATE

    def complete(
        self,
        scan_id: str,
        registration: Registration,
        template: np.ndarray,
        reference: ReferenceGrid,
    ) -> tuple[Registration, str]:
        """The registration with its unobserved vertices predicted, and the method used.

        Parameters
        ----------
        scan_id : str
            Left out of the training faces when it is one of them.
        registration : Registration
            Observed where ``covered``; scan frame.
        template : (N, 3) float64
            Mean face (aligned frame, mm) for the fallback fill.
        reference : ReferenceGrid

        Returns
        -------
        registration : Registration
            Same observed vertices (bit for bit); predicted points and colours elsewhere.
        method : {"posterior", "template", "none"}
        """
        method = self.method_for(scan_id, registration)
        if method == METHOD_NONE:
            return registration, method
        if method == METHOD_TEMPLATE:
            filled = fill_from_template(registration, template, reference)
            points = smooth_unobserved(
                filled.points,
                registration.covered,
                reference,
                self.config.smoothing,
                base=registration.to_aligned.inverse().apply(template),
            )
            return replace(filled, points=points), method
        keep = np.array([i != scan_id for i in self.ids])
        points, colours = _predict(
            registration,
            self.shapes[keep],
            self.colours[keep],
            reference,
            self.config,
            gram_shape=_left_out_gram(self.gram_shape, keep),
            gram_colour=_left_out_gram(self.gram_colour, keep),
        )
        return replace(registration, points=points, colours=colours), method


def _observed_coordinates(covered: np.ndarray) -> np.ndarray:
    """(3N,) bool: the vertex mask repeated for x, y, z (vertex-interleaved)."""
    return np.repeat(np.asarray(covered, dtype=bool), 3)


def _predict(
    registration: Registration,
    shapes: np.ndarray,
    colours: np.ndarray,
    reference: ReferenceGrid,
    config: CompletionConfig,
    *,
    gram_shape: np.ndarray | None = None,
    gram_colour: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Points (scan frame) and colours of ``registration`` with its unobserved vertices
    predicted from the training ``shapes`` / ``colours`` (steps 2-3 of the module)."""
    covered = np.asarray(registration.covered, dtype=bool)
    observed = _observed_coordinates(covered)
    aligned = registration.to_aligned.apply(registration.points)
    n = len(covered)
    shape_hat = posterior_mean(
        shapes, aligned.ravel(), observed, noise=config.shape_noise_mm2, gram=gram_shape
    ).reshape(n, 3)
    colour_hat = posterior_mean(
        colours,
        np.asarray(registration.colours, dtype=np.float64).ravel(),
        observed,
        noise=config.colour_noise,
        gram=gram_colour,
    ).reshape(n, 3)
    # observed residual carried harmonically across the unobserved part
    shape_done = fill_from_template(registration, shape_hat, reference)
    points = smooth_unobserved(
        shape_done.points,
        covered,
        reference,
        config.smoothing,
        base=registration.to_aligned.inverse().apply(shapes.mean(axis=0).reshape(n, 3)),
    )
    return points, _fill_colours(registration, colour_hat, reference)


def smooth_unobserved(
    points: np.ndarray,
    covered: np.ndarray,
    reference: ReferenceGrid,
    iterations: int,
    *,
    base: np.ndarray | None = None,
) -> np.ndarray:
    """Umbrella smoothing of the unobserved vertices' offsets from ``base``, observed ones
    fixed.

    Each round moves the offset ``points - base`` of every unobserved vertex half-way to
    the mean of its neighbours' offsets on the reference mesh. Smoothing the offsets from
    a smooth face (the population mean) rather than the points themselves keeps the
    face's curvature and its border (umbrella smoothing of the points would shrink both).
    Linear in the points, so the same in any similar frame.

    Parameters
    ----------
    points : (N, 3) float64
    covered : (N,) bool
        Observed vertices (never moved).
    reference : ReferenceGrid
    iterations : int
    base : (N, 3) float64, optional
        A smooth face in the frame of ``points`` (default: zero, the points themselves).

    Returns
    -------
    (N, 3) float64
    """
    unobserved = ~np.asarray(covered, dtype=bool)
    if iterations == 0 or not unobserved.any():
        return points
    laplacian = reference.laplacian
    degree = np.maximum(laplacian.diagonal(), 1.0)[:, None]
    offset = np.array(points, dtype=np.float64, copy=True)
    if base is not None:
        offset -= base
    for _ in range(iterations):
        # (D - L) x / deg is the neighbours' mean
        mean = offset - (laplacian @ offset) / degree
        offset[unobserved] += 0.5 * (mean[unobserved] - offset[unobserved])
    if base is None:
        return offset
    smoothed = np.array(points, dtype=np.float64, copy=True)
    smoothed[unobserved] = offset[unobserved] + base[unobserved]
    return smoothed


def _fill_colours(
    registration: Registration, template: np.ndarray, reference: ReferenceGrid
) -> np.ndarray:
    """(N, 3) colours: observed ones kept, the rest ``template`` plus the harmonic
    interpolation of the observed difference from it, clipped to [0, 1]."""
    colour_reg = replace(
        registration,
        points=np.asarray(registration.colours, dtype=np.float64),
        to_aligned=Similarity.identity(),
    )
    return np.clip(fill_from_template(colour_reg, template, reference).points, 0.0, 1.0)


def _mean_observed(values: Sequence[np.ndarray], observed: Sequence[np.ndarray]) -> np.ndarray:
    """(N, 3) mean of ``values`` over the faces observing each vertex; NaN where none."""
    total = np.zeros_like(np.asarray(values[0], dtype=np.float64))
    count = np.zeros(len(total))
    for value, seen in zip(values, observed, strict=True):
        seen = np.asarray(seen, dtype=bool)
        total[seen] += np.asarray(value, dtype=np.float64)[seen]
        count += seen
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / count[:, None]


def _centred_gram(faces: np.ndarray) -> np.ndarray:
    """(k, k) Gram matrix of the rows of ``faces`` centred on their mean."""
    centred = faces - faces.mean(axis=0)
    return centred @ centred.T


def _left_out_gram(gram: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Gram matrix of the ``keep`` rows centred on *their* mean, from the Gram matrix
    ``gram`` of all rows centred on the mean of all: ``H G_S H``, ``H = I - 11^T / m``."""
    g = gram[np.ix_(keep, keep)]
    row = g.mean(axis=0)
    return g - row[:, None] - row[None, :] + row.mean()


def training_rows(n: int, max_training: int) -> np.ndarray:
    """Indices of at most ``max_training`` of ``n`` items, evenly spaced, in order."""
    if n <= max_training:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, max_training).round().astype(np.int64))


def fit_completion(
    ids: Sequence[str],
    registrations: Sequence[Registration],
    template: np.ndarray,
    reference: ReferenceGrid,
    config: CompletionConfig = CompletionConfig(),
) -> Completion:
    """The population model of :class:`Completion` from registrations (module docstring).

    Parameters
    ----------
    ids : sequence of str
        Scan id of each registration.
    registrations : sequence of Registration
        Observed where ``covered`` (scan frame); only :attr:`CompletionConfig.max_training`
        of them (evenly spaced) are used.
    template : (N, 3) float64
        Mean face, aligned frame, mm: the first fill of the training faces.
    reference : ReferenceGrid

    Returns
    -------
    Completion
    """
    if len(ids) != len(registrations):
        raise ValueError(f"{len(ids)} ids for {len(registrations)} registrations")
    rows = training_rows(len(ids), config.max_training)
    chosen = [registrations[i] for i in rows]
    train_ids = tuple(ids[i] for i in rows)
    filled = [fill_from_template(r, template, reference) for r in chosen]
    shapes = np.stack([r.to_aligned.apply(r.points).ravel() for r in filled])
    # colours start from the mean observed colour of each vertex (the same fill)
    colour_template = _mean_observed([r.colours for r in chosen], [r.covered for r in chosen])
    colour_template = harmonic_fill(
        reference.laplacian, colour_template, np.isfinite(colour_template).all(axis=1)
    )
    colours = np.stack([_fill_colours(r, colour_template, reference).ravel() for r in chosen])
    k = len(chosen)
    rounds = config.iterations if k - 1 >= config.min_training else 0
    for _ in range(rounds):
        new_shapes, new_colours = shapes.copy(), colours.copy()
        gram_shape, gram_colour = _centred_gram(shapes), _centred_gram(colours)
        for i, registration in enumerate(chosen):
            if registration.covered.all():
                continue
            keep = np.arange(k) != i
            points, rgb = _predict(
                registration,
                shapes[keep],
                colours[keep],
                reference,
                config,
                gram_shape=_left_out_gram(gram_shape, keep),
                gram_colour=_left_out_gram(gram_colour, keep),
            )
            new_shapes[i] = registration.to_aligned.apply(points).ravel()
            new_colours[i] = rgb.ravel()
        shapes, colours = new_shapes, new_colours
    grams = _centred_gram(shapes), _centred_gram(colours)
    for a in (shapes, colours, *grams):
        a.flags.writeable = False
    return Completion(train_ids, shapes, colours, config, rounds, *grams)

"""The table of 2D warps that take a scan's flattened landmarks onto the reference's.

One registry (:data:`WARPS`, after scikit-image's ``TRANSFORMS`` /
``estimate_transform``) answers "which warps are there?" for :func:`fit_warp`, the
correspondence config's validation and the command line's ``--warp`` choices. Adding a
warp is one entry here plus its transform module.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

import numpy as np

from morphable.transforms.piecewise_affine import PiecewiseAffine
from morphable.transforms.tps import ThinPlateSpline

__all__ = ["WARPS", "Warp", "WarpSpec", "fit_warp", "warp_names"]

#: A warp's name: a key of :data:`WARPS`.
Warp = Literal["tps", "pwa"]


@dataclass(frozen=True)
class WarpSpec:
    """One warp of :data:`WARPS`.

    Attributes
    ----------
    fit : callable
        ``fit(source (l, 2), target (l, 2), smoothing) -> transform`` with
        ``apply((p, 2))``; mm, flattened frame.
    description : str
        A few words for help texts.
    smooths : bool
        Whether the warp can approximate its landmarks (``smoothing > 0``) rather than
        interpolate them.
    """

    fit: Callable[[np.ndarray, np.ndarray, float], object]
    description: str
    smooths: bool = False


def _fit_tps(source: np.ndarray, target: np.ndarray, smoothing: float) -> ThinPlateSpline:
    """Thin-plate spline; ``smoothing`` is its ``lambda`` (0 interpolates exactly)."""
    return ThinPlateSpline.fit(source, target, regularisation=smoothing)


def _fit_pwa(source: np.ndarray, target: np.ndarray, smoothing: float) -> PiecewiseAffine:
    """Piecewise affine on the landmarks' Delaunay triangles; NaN outside them."""
    return PiecewiseAffine.fit(source, target, extrapolate=False)


#: Warp name -> :class:`WarpSpec`, in the order help texts list them.
WARPS = MappingProxyType(
    {
        "tps": WarpSpec(_fit_tps, "thin-plate spline", smooths=True),
        "pwa": WarpSpec(_fit_pwa, "piecewise affine"),
    }
)


def warp_names() -> tuple[str, ...]:
    """The names of :data:`WARPS`, in order.

    Examples
    --------
    >>> warp_names()
    ('tps', 'pwa')
    """
    return tuple(WARPS)


def fit_warp(
    source: np.ndarray,
    target: np.ndarray,
    kind: Warp = "tps",
    *,
    smoothing: float | np.ndarray = 0.0,
):
    """The 2D warp taking ``source`` (l, 2) landmarks to ``target`` (l, 2), in mm.

    ``smoothing > 0`` approximates the landmarks instead of interpolating them, for a
    warp that can (:attr:`WarpSpec.smooths`; the thin-plate spline's ``lambda``, in its
    normalised frame); an (l,) array gives each landmark its own.

    Raises
    ------
    ValueError
        ``kind`` is not a key of :data:`WARPS`, or ``smoothing > 0`` for a warp that
        cannot smooth.
    """
    spec = WARPS.get(kind)
    if spec is None:
        raise ValueError(f"warp must be {_choices()}, got {kind!r}")
    if np.any(smoothing) and not spec.smooths:
        raise ValueError(f"the {kind!r} warp interpolates its landmarks: it cannot smooth")
    return spec.fit(source, target, smoothing)


def _choices() -> str:
    """``'tps' or 'pwa'``: the names for a message."""
    names = [repr(name) for name in WARPS]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]

"""TV-L1 optical flow, compiled: the flow the subject-consensus stage is made of.

The method of Zach, Pock and Bischof (*A Duality Based Approach for Realtime TV-L1 Optical
Flow*, DAGM 2007) as refined by Wedel et al. (2009) and laid out by Sánchez, Meinhardt-
Llopis and Facciolo (*TV-L1 Optical Flow Estimation*, IPOL 2013), with the parameters and
pyramid of :func:`skimage.registration.optical_flow_tvl1`: an image pyramid (factor 2),
and at each level ``num_warp`` warps of the moving image, each followed by ``num_iter``
alternations of the point-wise data step (the L1 term, thresholded) and two Chambolle
projections of the total-variation step per flow component.

scikit-image writes each step as whole-array NumPy operations; here one numba loop does
each, without temporaries, and gives the same flow as scikit-image in less time
(``benchmarks/bench_optical_flow.py`` compares the two; docs/refinement.md).

Conventions are scikit-image's: images are ``(rows, cols)``, the flow is
``(2, rows, cols)`` in pixels (row component first), and ``moving`` sampled at ``(r +
flow[0], c + flow[1])`` matches ``reference`` at ``(r, c)``.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy import ndimage
from skimage.transform import pyramid_reduce

__all__ = ["tvl1"]

#: The pyramid's smallest side, pixels, and its most levels (scikit-image's defaults).
MIN_SIZE, MAX_LEVELS = 16, 10
#: Chambolle projections of the total-variation step per data step.
REGULARISATION_STEPS = 2


@numba.njit(cache=True)
def _warp_and_gradient(moving, flow, warped, grad_r, grad_c):
    """Bilinear ``moving`` at ``(r + flow[0], c + flow[1])`` (edge values outside), and
    its gradient by central differences (one-sided at the border, as np.gradient)."""
    h, w = moving.shape
    for i in range(h):
        for j in range(w):
            r = min(max(i + flow[0, i, j], 0.0), h - 1.0)
            c = min(max(j + flow[1, i, j], 0.0), w - 1.0)
            r0, c0 = min(int(r), h - 2) if h > 1 else 0, min(int(c), w - 2) if w > 1 else 0
            fr, fc = r - r0, c - c0
            r1, c1 = min(r0 + 1, h - 1), min(c0 + 1, w - 1)
            top = moving[r0, c0] * (1.0 - fc) + moving[r0, c1] * fc
            bottom = moving[r1, c0] * (1.0 - fc) + moving[r1, c1] * fc
            warped[i, j] = top * (1.0 - fr) + bottom * fr
    for i in range(h):
        for j in range(w):
            if h == 1:
                grad_r[i, j] = 0.0
            elif i == 0:
                grad_r[i, j] = warped[1, j] - warped[0, j]
            elif i == h - 1:
                grad_r[i, j] = warped[h - 1, j] - warped[h - 2, j]
            else:
                grad_r[i, j] = 0.5 * (warped[i + 1, j] - warped[i - 1, j])
            if w == 1:
                grad_c[i, j] = 0.0
            elif j == 0:
                grad_c[i, j] = warped[i, 1] - warped[i, 0]
            elif j == w - 1:
                grad_c[i, j] = warped[i, w - 1] - warped[i, w - 2]
            else:
                grad_c[i, j] = 0.5 * (warped[i, j + 1] - warped[i, j - 1])


@numba.njit(cache=True)
def _level(reference, moving, flow, attachment, tightness, num_warp, num_iter, tol):
    """TV-L1 at one pyramid level; ``flow`` (2, h, w) float64 is updated in place."""
    h, w = reference.shape
    dt = 0.25  # the time step of the dual (projection) update, 0.5 / ndim
    f0 = attachment * tightness
    f1 = dt / tightness
    warped = np.empty((h, w))
    grad_r = np.empty((h, w))
    grad_c = np.empty((h, w))
    rho0 = np.empty((h, w))
    norm2 = np.empty((h, w))
    auxiliary = np.empty((2, h, w))
    dual = np.zeros((2, 2, h, w))  # per flow component, per axis
    previous = flow.copy()
    for _ in range(num_warp):
        _warp_and_gradient(moving, flow, warped, grad_r, grad_c)
        for i in range(h):
            for j in range(w):
                n2 = grad_r[i, j] ** 2 + grad_c[i, j] ** 2
                norm2[i, j] = n2 if n2 > 0.0 else 1.0
                rho0[i, j] = (
                    warped[i, j]
                    - reference[i, j]
                    - grad_r[i, j] * flow[0, i, j]
                    - grad_c[i, j] * flow[1, i, j]
                )
        for _ in range(num_iter):
            # data step: the L1 term, thresholded point by point
            for i in range(h):
                for j in range(w):
                    gr, gc = grad_r[i, j], grad_c[i, j]
                    rho = rho0[i, j] + gr * flow[0, i, j] + gc * flow[1, i, j]
                    if abs(rho) <= f0 * norm2[i, j]:
                        step = rho / norm2[i, j]
                    else:
                        step = f0 if rho > 0.0 else -f0
                    auxiliary[0, i, j] = flow[0, i, j] - step * gr
                    auxiliary[1, i, j] = flow[1, i, j] - step * gc
            # total-variation step: Chambolle's projection, per flow component
            for k in range(2):
                for i in range(h):
                    for j in range(w):
                        flow[k, i, j] = auxiliary[k, i, j]
                for _ in range(REGULARISATION_STEPS):
                    for i in range(h):
                        for j in range(w):
                            g_r = flow[k, i + 1, j] - flow[k, i, j] if i < h - 1 else 0.0
                            g_c = flow[k, i, j + 1] - flow[k, i, j] if j < w - 1 else 0.0
                            scale = 1.0 + f1 * np.sqrt(g_r * g_r + g_c * g_c)
                            dual[k, 0, i, j] = (dual[k, 0, i, j] - dt * g_r) / scale
                            dual[k, 1, i, j] = (dual[k, 1, i, j] - dt * g_c) / scale
                    for i in range(h):
                        for j in range(w):
                            divergence = -(dual[k, 0, i, j] + dual[k, 1, i, j])
                            if i > 0:
                                divergence += dual[k, 0, i - 1, j]
                            if j > 0:
                                divergence += dual[k, 1, i, j - 1]
                            flow[k, i, j] = auxiliary[k, i, j] + divergence
        change = 0.0
        for k in range(2):
            for i in range(h):
                for j in range(w):
                    change += (flow[k, i, j] - previous[k, i, j]) ** 2
                    previous[k, i, j] = flow[k, i, j]
        if change < tol * h * w:
            break


def _pyramid(image: np.ndarray) -> list[np.ndarray]:
    """Coarse-to-fine levels of ``image``, halved until a side would drop below 2 x 16."""
    levels = [image]
    while len(levels) < MAX_LEVELS and min(levels[-1].shape) > 2 * MIN_SIZE:
        levels.append(pyramid_reduce(levels[-1], 2, channel_axis=None))
    return levels[::-1]


def tvl1(
    reference: np.ndarray,
    moving: np.ndarray,
    *,
    attachment: float = 15.0,
    tightness: float = 0.3,
    num_warp: int = 5,
    num_iter: int = 10,
    tol: float = 1e-4,
) -> np.ndarray:
    """TV-L1 optical flow from ``reference`` to ``moving`` (module docstring).

    Parameters
    ----------
    reference, moving : (h, w) float
        Grey images of one shape.
    attachment : float
        Data weight: larger follows the images more closely, smaller is smoother.
    tightness : float
        Coupling of the data and total-variation steps.
    num_warp : int
        Warps of ``moving`` per pyramid level.
    num_iter : int
        Data / total-variation alternations per warp.
    tol : float
        A level stops warping once the flow changed by less than this (mean square,
        pixels squared) over one warp.

    Returns
    -------
    (2, h, w) float32
        Row and column flow, pixels.

    Examples
    --------
    A blurred pattern moved down by half a pixel:

    >>> from scipy import ndimage
    >>> rng = np.random.default_rng(0)
    >>> image = ndimage.gaussian_filter(rng.standard_normal((64, 64)), 2.0)
    >>> moved = ndimage.shift(image, (0.5, 0.0), order=3)
    >>> flow = tvl1(image, moved, attachment=50.0)
    >>> bool(abs(np.median(flow[0, 16:48, 16:48]) - 0.5) < 0.05)
    True
    """
    reference = np.asarray(reference, dtype=np.float64)
    moving = np.asarray(moving, dtype=np.float64)
    if reference.ndim != 2 or reference.shape != moving.shape:
        raise ValueError(
            f"need two 2-D images of one shape, got {reference.shape} and {moving.shape}"
        )
    levels = list(zip(_pyramid(reference), _pyramid(moving), strict=True))
    flow = np.zeros((2, *levels[0][0].shape))
    for index, (fixed, moved) in enumerate(levels):
        if index:
            scale = [n / o for n, o in zip(fixed.shape, flow.shape[1:], strict=True)]
            flow = np.asarray(scale)[:, None, None] * ndimage.zoom(
                flow, [1, *scale], order=0, mode="nearest", prefilter=False
            )
        _level(
            np.ascontiguousarray(fixed),
            np.ascontiguousarray(moved),
            flow,
            float(attachment),
            float(tightness),
            int(num_warp),
            int(num_iter),
            float(tol),
        )
    return flow.astype(np.float32)

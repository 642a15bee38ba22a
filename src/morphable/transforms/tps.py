"""Thin-plate-spline warps in 2D and 3D (Bookstein 1989; thesis 5.1.2–5.1.3).

The warp is ``Phi(p) = a + A p + sum_i w_i U(|p - S_i|)`` with the kernel
``U(r) = r^2 log r^2`` (``U(0) = 0``, thesis eq. 5.3), fitted so that ``Phi(S_i) = T_i``
by solving the ``(n + d + 1)``-square system of thesis eqs. 5.16–5.21

    [[K + lambda I, P], [P^T, 0]] [[W], [a; A^T]] = [[T], [0]]

with ``K_ij = U(|S_i - S_j|)`` and ``P = [1, S]``. In 3D the same kernel is used (as
scipy's ``thin_plate_spline`` RBF and menpo do), not the 3D biharmonic Green's function.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.linalg

from morphable.geometry.validation import frozen_copy
from morphable.transforms.base import as_points, find_coincident_pair

__all__ = ["ThinPlateSpline", "tps_system"]

#: Singular values of the centred source below this fraction of the largest mean the
#: landmarks are collinear (2D) / coplanar (3D): the affine part is then undetermined.
AFFINE_RANK_RTOL = 1e-10


def _kernel(d2: np.ndarray) -> np.ndarray:
    """``U = r^2 log r^2`` from squared distances ``d2`` (``U(0) = 0``)."""
    out = np.zeros_like(d2)
    positive = d2 > 0
    out[positive] = d2[positive] * np.log(d2[positive])
    return out


def _describe(regularisation) -> str:
    if np.ndim(regularisation) == 0:
        return f"{regularisation:g}"
    return f"{np.min(regularisation):g}..{np.max(regularisation):g} per landmark"


def tps_system(q: np.ndarray, regularisation: float | np.ndarray = 0.0) -> np.ndarray:
    """The ``(n + d + 1)``-square TPS system ``[[K + Lambda, P], [P^T, 0]]`` (module
    docstring) of landmarks ``q`` (n, d), in the normalised frame they are given in;
    ``Lambda`` is ``regularisation`` on the diagonal (one value, or one per landmark)."""
    n, d = q.shape
    d2 = ((q[:, None, :] - q[None, :, :]) ** 2).sum(axis=-1)
    system = np.zeros((n + d + 1, n + d + 1))
    system[:n, :n] = _kernel(d2) + np.diag(np.broadcast_to(regularisation, (n,)))
    system[:n, n] = 1.0
    system[:n, n + 1 :] = q
    system[n, :n] = 1.0
    system[n + 1 :, :n] = q.T
    return system


@numba.njit(cache=True, parallel=True, nogil=True)
def _evaluate(points, shift, inv_scale, centres, weights, affine, out):  # pragma: no cover
    # points (p, d) in the caller's frame -> q = (points - shift) * inv_scale, the
    # normalised frame the spline was solved in; out (p, e) = affine + sum_i w_i U.
    p, d = points.shape
    n = centres.shape[0]
    e = weights.shape[1]
    for k in numba.prange(p):
        q = np.empty(d)
        for a in range(d):
            q[a] = (points[k, a] - shift[a]) * inv_scale
        acc = np.empty(e)
        for c in range(e):
            value = affine[0, c]
            for a in range(d):
                value += affine[a + 1, c] * q[a]
            acc[c] = value
        for i in range(n):
            d2 = 0.0
            for a in range(d):
                diff = q[a] - centres[i, a]
                d2 += diff * diff
            if d2 > 0.0:
                u = d2 * np.log(d2)
                for c in range(e):
                    acc[c] += weights[i, c] * u
        for c in range(e):
            out[k, c] = acc[c]


@dataclass(frozen=True, eq=False)
class ThinPlateSpline:
    """A fitted thin-plate-spline warp ``R^d -> R^d`` (d = 2 or 3). Build with :meth:`fit`.

    Attributes
    ----------
    source, target : (n, d) float64
        The landmarks it was fitted to (caller's frame and units).
    regularisation : float or (n,) float64
        ``lambda`` added to the kernel diagonal (0: exact interpolation), or one per
        landmark.
    shift : (d,) float64, scale : float
        The normalisation ``q = (p - shift) / scale`` under which the system was solved
        (centroid and RMS radius of the source), for conditioning. It changes only
        rounding: ``U(r / s) = (U(r) - r^2 log s^2) / s^2`` and the ``r^2`` term is affine
        in ``p`` given the side conditions ``P^T W = 0``, so the interpolant is the same.
    weights : (n, d) float64
        Kernel weights ``W`` in the normalised frame.
    affine : (d + 1, d) float64
        Rows ``[a; A^T]``: constant then linear coefficients, normalised frame.

    Examples
    --------
    >>> source = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.5, 0.5]])
    >>> target = source + np.array([[0, 0], [0, 0], [0, 0], [0, 0], [0.1, 0.0]])
    >>> tps = ThinPlateSpline.fit(source, target)
    >>> bool(np.allclose(tps.apply(source), target, atol=1e-12))
    True
    """

    source: np.ndarray
    target: np.ndarray
    regularisation: float | np.ndarray
    shift: np.ndarray
    scale: float
    weights: np.ndarray
    affine: np.ndarray

    @classmethod
    def fit(
        cls,
        source: np.ndarray,
        target: np.ndarray,
        *,
        regularisation: float | np.ndarray = 0.0,
    ) -> ThinPlateSpline:
        """Fit the warp taking ``source`` landmarks to ``target`` landmarks.

        Parameters
        ----------
        source, target : (n, d) float
            Corresponding landmarks, d = 2 or 3, same units; ``n >= d + 1`` and the source
            must not be collinear (2D) / coplanar (3D).
        regularisation : float or (n,) float, keyword-only
            ``lambda >= 0`` added to the kernel diagonal (in the normalised frame, see the
            class notes): 0 interpolates exactly; larger values smooth (approximate) the
            landmarks. One value per landmark weighs each by how well it is known (an
            approximating spline with per-landmark variances, Rohr et al., *IEEE TMI*
            20(6), 2001): a landmark with a large ``lambda`` pulls the warp only weakly.
            Coincident source landmarks are allowed when not both have ``lambda == 0``.

        Returns
        -------
        ThinPlateSpline

        Raises
        ------
        ValueError
            Wrong shapes, NaN/inf, negative ``regularisation``, too few or affinely
            dependent source landmarks, or (``lambda == 0``) two coincident source
            landmarks (their indices are named).

        Notes
        -----
        The system is symmetric indefinite and solved in float64 by
        ``scipy.linalg.solve(..., assume_a="sym")`` (LAPACK ``?sysv``, a Bunch–Kaufman
        LDL^T factorisation).
        """
        source = as_points(source, "source landmarks")
        d = source.shape[1]
        target = as_points(target, "target landmarks", dims=(d,))
        n = len(source)
        if len(target) != n:
            raise ValueError(f"source has {n} landmarks but target has {len(target)}")
        lam = np.asarray(regularisation, dtype=np.float64)
        if lam.ndim == 0:
            regularisation = float(lam)
        elif lam.shape != (n,):
            raise ValueError(f"regularisation must be a number or ({n},), got {lam.shape}")
        else:
            regularisation = frozen_copy(lam.copy())
        if not (np.isfinite(lam).all() and (lam >= 0).all()):
            raise ValueError(f"regularisation must be >= 0, got {regularisation}")
        if n < d + 1:
            raise ValueError(f"a {d}D thin-plate spline needs at least {d + 1} landmarks, got {n}")
        shift = source.mean(axis=0)
        centred = source - shift
        scale = float(np.sqrt((centred**2).sum(axis=1).mean()))
        singular = np.linalg.svd(centred, compute_uv=False)
        if scale == 0 or singular[-1] <= AFFINE_RANK_RTOL * singular[0]:
            shape = "collinear" if d == 2 else "coplanar (or collinear)"
            raise ValueError(f"source landmarks are {shape}: the affine part is undetermined")
        exact = np.flatnonzero(np.broadcast_to(lam == 0, (n,)))
        if len(exact):
            pair = find_coincident_pair(source[exact])
            if pair is not None:
                i, j = exact[list(pair)]
                raise ValueError(
                    f"source landmarks {i} and {j} coincide ({source[i].tolist()}): "
                    "a thin-plate spline needs distinct landmarks (or regularisation > 0)"
                )
        q = centred / scale
        system = tps_system(q, regularisation)
        rhs = np.zeros((n + d + 1, d))
        rhs[:n] = target
        try:
            solution = scipy.linalg.solve(system, rhs, assume_a="sym", check_finite=False)
        except (np.linalg.LinAlgError, scipy.linalg.LinAlgError) as error:
            raise ValueError(f"thin-plate spline system is singular: {error}") from None
        if not np.isfinite(solution).all():
            raise ValueError("thin-plate spline system is singular (non-finite solution)")
        weights, affine = solution[:n], solution[n:]
        frozen = [frozen_copy(a) for a in (source, target, shift, weights, affine)]
        return cls(frozen[0], frozen[1], regularisation, frozen[2], scale, frozen[3], frozen[4])

    @property
    def dim(self) -> int:
        """Dimension ``d``."""
        return self.source.shape[1]

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Warp ``(p, d)`` points; returns a new ``(p, d)`` float64 array.

        Evaluated by a parallel numba loop, ``O(p n)`` time and ``O(p)`` memory (no
        ``(p, n)`` kernel matrix is built).
        """
        points = as_points(points, "points", dims=(self.dim,))
        out = np.empty((len(points), self.dim))
        if len(points):
            centres = (self.source - self.shift) / self.scale
            _evaluate(
                np.ascontiguousarray(points),
                np.ascontiguousarray(self.shift),
                1.0 / self.scale,
                centres,
                np.ascontiguousarray(self.weights),
                np.ascontiguousarray(self.affine),
                out,
            )
        return out

    def inverse(self) -> ThinPlateSpline:
        """An **approximate** inverse: the spline fitted from ``target`` back to ``source``.

        A thin-plate spline has no closed-form inverse. This one maps the target landmarks
        exactly onto the source landmarks (for ``regularisation == 0``) and approximates
        the true inverse between them — closely for gentle warps, poorly where the warp
        folds. Raises ``ValueError`` like :meth:`fit` if the targets are degenerate.
        """
        return ThinPlateSpline.fit(self.target, self.source, regularisation=self.regularisation)

    def bending_energy(self) -> float:
        """``trace(W^T K W)`` in the normalised frame: 0 exactly when the warp is affine."""
        q = (self.source - self.shift) / self.scale
        d2 = ((q[:, None, :] - q[None, :, :]) ** 2).sum(axis=-1)
        return float(np.trace(self.weights.T @ _kernel(d2) @ self.weights))

    def __repr__(self) -> str:
        return (
            f"ThinPlateSpline(dim={self.dim}, n_landmarks={len(self.source)}, "
            f"regularisation={_describe(self.regularisation)})"
        )

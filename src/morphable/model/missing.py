"""Missing data in the model builder: faces whose vertices are partly unobserved.

Correspondence marks the vertices of each registered face that had no trustworthy scan
surface (:func:`morphable.correspond.dense.observed_vertices`; ``filled_vertices`` in
``registered/<id>.json``) and fills them with a prediction. A model built from the filled
faces as if they were measured would let a face's fill support itself. Here, before the
PCA, every face's unobserved entries are re-estimated from its **observed entries only**
by the other faces' statistics, and this is iterated (an EM-like missing-data estimate):

1. The faces ``X`` (``k x D``) have the sample covariance of their centred rows plus
   isotropic noise ``sigma^2`` per entry: a Gaussian model of faces (probabilistic PCA
   with every component).
2. For face ``i`` observed on the entries ``o``, the posterior mean given ``x_o`` under
   the model of the *other* faces (leave one out: its own guess never supports itself) is
   ``mean + A^T (A_o A_o^T + (k - 2) sigma^2 I)^(-1) A_o (x_o - mean_o)``
   (:func:`morphable.correspond.completion.posterior_mean` does the same on
   registrations); its unobserved entries take it, and, with ``triangles``, the observed
   residual ``x - x_hat`` interpolated harmonically over the mesh so the face stays
   continuous at the edge of what was observed.
3. Repeat until the unobserved entries change by less than ``tol`` (relative RMS) or for
   ``max_iter`` rounds.

The observed entries are never changed, and a build in which every vertex was observed
is exactly the plain build (:func:`~morphable.model.pca.fit_pca` of the same faces).
The ``k x k`` Gram matrix is formed once per round; a face costs ``O(k D + k^2 D_u)``
with ``D_u`` its unobserved entries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from morphable.geometry.topology import graph_laplacian

__all__ = ["METHOD", "MissingDataResult", "complete_missing"]

#: How the model builder names this method in ``build.json``.
METHOD = "leave-one-out Gaussian posterior of the observed entries, iterated"


@dataclass(frozen=True)
class MissingDataResult:
    """The result of :func:`complete_missing`.

    Attributes
    ----------
    faces : (k, D) float64
        The faces with their unobserved entries re-estimated (observed ones unchanged).
    n_iter : int
    converged : bool
    change : float
        Last relative RMS change of the unobserved entries.
    unobserved_fraction : float
        Share of the entries that were unobserved.
    """

    faces: np.ndarray
    n_iter: int
    converged: bool
    change: float
    unobserved_fraction: float


def _harmonic(laplacian, values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """``values`` (n, c) with the unknown rows solved from the Laplace equation."""
    unknown = ~known
    if not unknown.any() or not known.any():
        return values
    l_uu = laplacian[unknown][:, unknown].tocsc()
    l_uu = l_uu + scipy.sparse.identity(l_uu.shape[0], format="csc") * 1e-9
    rhs = -(laplacian[unknown][:, known] @ values[known])
    out = values.copy()
    out[unknown] = scipy.sparse.linalg.spsolve(l_uu, rhs).reshape(-1, values.shape[1])
    return out


def complete_missing(
    faces: np.ndarray,
    observed: np.ndarray,
    *,
    noise: float,
    triangles: np.ndarray | None = None,
    tol: float = 1e-4,
    max_iter: int = 10,
) -> MissingDataResult:
    """Re-estimate the unobserved entries of ``faces`` (module docstring).

    Parameters
    ----------
    faces : (k, D) float
        Faces, vertex-interleaved (``D = 3 N``), any units (mm for shape); the unobserved
        entries hold a first guess (e.g. correspondence's prediction). Not modified.
    observed : (k, D) bool
        True where an entry was measured.
    noise : float
        ``sigma^2`` per entry, squared units of ``faces`` (about 1 mm^2 for shape).
    triangles : (M, 3) int, optional
        The mesh of the ``N`` vertices: carry the observed residual across the
        unobserved part harmonically (continuity); None: the posterior mean alone.
    tol : float
        Stop when the unobserved entries change by less than this, relative RMS.
    max_iter : int

    Returns
    -------
    MissingDataResult

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> faces = rng.normal(size=(30, 2)) @ rng.normal(size=(2, 40))
    >>> seen = rng.random(faces.shape) > 0.1
    >>> result = complete_missing(np.where(seen, faces, 0.0), seen, noise=1e-8)
    >>> bool(np.abs(result.faces - faces).max() < 1e-3)
    True
    """
    x = np.array(faces, dtype=np.float64, copy=True)
    observed = np.asarray(observed, dtype=bool)
    if x.ndim != 2 or observed.shape != x.shape:
        raise ValueError(f"faces {x.shape} and observed {observed.shape} must be one (k, D) shape")
    if not np.isfinite(x).all():
        raise ValueError("faces hold NaN or inf (fill the unobserved entries first)")
    if not noise > 0:
        raise ValueError(f"noise must be positive, got {noise}")
    k, d = x.shape
    missing = ~observed
    fraction = float(missing.mean()) if missing.size else 0.0
    if not missing.any() or k < 3:
        return MissingDataResult(x, 0, not missing.any(), 0.0, fraction)
    laplacian = None
    if triangles is not None:
        if d % 3:
            raise ValueError(f"faces with a mesh need 3 values per vertex, D = {d}")
        laplacian = graph_laplacian(triangles, d // 3)
    rows = np.flatnonzero(missing.any(axis=1))
    change, converged, n_iter = np.inf, False, 0
    for _ in range(max_iter):
        n_iter += 1
        centred_all = x - x.mean(axis=0)
        gram = centred_all @ centred_all.T
        before = x[missing]
        new = x.copy()
        for i in rows:
            keep = np.arange(k) != i
            others = x[keep]
            mean = others.mean(axis=0)
            centred = others - mean
            g = gram[np.ix_(keep, keep)]
            row_mean = g.mean(axis=0)
            g = g - row_mean[:, None] - row_mean[None, :] + row_mean.mean()
            m, o = missing[i], observed[i]
            g_o = g - centred[:, m] @ centred[:, m].T
            rhs = centred[:, o] @ (x[i, o] - mean[o])
            w = scipy.linalg.solve(g_o + (k - 2) * noise * np.eye(k - 1), rhs, assume_a="pos")
            guess = mean + centred.T @ w
            if laplacian is not None:
                residual = np.where(o, x[i] - guess, 0.0).reshape(-1, 3)
                known = o.reshape(-1, 3).all(axis=1)
                guess = guess + _harmonic(laplacian, residual, known).ravel()
            new[i, m] = guess[m]
        x = new
        after = x[missing]
        change = float(
            np.sqrt(np.mean((after - before) ** 2)) / max(np.sqrt(np.mean(after**2)), 1e-300)
        )
        if change < tol:
            converged = True
            break
    return MissingDataResult(x, n_iter, converged, change, fraction)

"""PCA at model scale: our ``fit_pca`` against scikit-learn's ``PCA`` (issue 5).

Two synthetic low-rank-plus-noise matrices of the sizes a real build meets: 200 faces x
50,000 vertices (shape, D = 150,000) and 200 faces x a 512 x 512 RGB texture
(D = 786,432). Each is decomposed by :func:`morphable.model.pca.fit_pca` (plain PCA,
``tangent=False``, the Gram route it picks for k << D) and by
``sklearn.decomposition.PCA(svd_solver="full")`` on the same matrix in the same run.
Prints both times and their ratio, and the largest absolute difference of the components
(after aligning each scikit-learn component's sign to ours) and of the variances
(relative). Exits non-zero if a component differs by more than 1e-6. Also times the
float32 option (``dtype="float32"``: the Gram and component products in float32) and
prints how far its leading components are from the float64 ones.

scikit-learn is a benchmark-only peer (``pip install scikit-learn``).

Usage: ``python benchmarks/bench_pca.py [--faces 200] [--rank 40]``
"""

from __future__ import annotations

import argparse
import gc
import sys
import time

import numpy as np

from morphable.model.pca import fit_pca

#: largest accepted |component difference| after sign alignment
TOLERANCE = 1e-6


def synthetic(k: int, dim: int, rank: int, rng: np.random.Generator) -> np.ndarray:
    """``mean + Z diag(s) B + noise``: ``rank`` strong directions over isotropic noise."""
    mean = rng.normal(size=dim) * 50.0
    strengths = 20.0 * 0.85 ** np.arange(rank)  # decaying spectrum, as faces have
    basis = rng.normal(size=(rank, dim)) / np.sqrt(dim)
    data = (rng.normal(size=(k, rank)) * strengths) @ basis
    data += rng.normal(scale=0.2 / np.sqrt(dim), size=(k, dim))  # noise floor
    data += mean
    return data


def compare(name: str, data: np.ndarray) -> float:
    from sklearn.decomposition import PCA

    start = time.perf_counter()
    ours = fit_pca(data, tangent=False)
    t_ours = time.perf_counter() - start
    ours_components = np.array(ours.components)
    ours_variances = np.array(ours.variances)
    route = ours.route
    del ours
    gc.collect()

    start = time.perf_counter()
    low = fit_pca(data, tangent=False, dtype="float32")
    t_low = time.perf_counter() - start
    lead = min(10, low.n_components)
    low_diff = float(np.abs(low.components[:lead] - ours_components[:lead]).max())
    del low
    gc.collect()

    start = time.perf_counter()
    peer = PCA(svd_solver="full").fit(data)
    t_peer = time.perf_counter() - start
    count = len(ours_variances)
    theirs = peer.components_[:count]
    theirs_variances = peer.explained_variance_[:count]
    del peer
    gc.collect()

    signs = np.sign(np.einsum("ij,ij->i", ours_components, theirs))
    signs[signs == 0] = 1.0
    diff = float(np.abs(ours_components - theirs * signs[:, None]).max())
    var_diff = float(np.max(np.abs(ours_variances - theirs_variances) / theirs_variances[0]))
    k, dim = data.shape
    print(
        f"{name:8} k={k} D={dim:>7}: fit_pca ({route}) {t_ours:7.2f} s, "
        f"sklearn PCA(full) {t_peer:7.2f} s, ratio ours/sklearn {t_ours / t_peer:5.2f}; "
        f"{count} components, max |component diff| {diff:.2e}, "
        f"max variance diff / largest {var_diff:.2e}"
    )
    print(
        f"{'':8} fit_pca(dtype=float32) {t_low:7.2f} s (ratio to float64 {t_low / t_ours:4.2f}), "
        f"max |diff| of the first {lead} components from float64 {low_diff:.1e}"
    )
    return diff, t_ours, t_peer


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--faces", type=int, default=200)
    parser.add_argument("--rank", type=int, default=40)
    parser.add_argument("--vertices", type=int, default=50_000)
    parser.add_argument("--texture", type=int, default=512)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    try:
        import sklearn
    except ImportError:
        print("scikit-learn is not installed (pip install scikit-learn): no peer to compare")
        return 2
    print(f"numpy {np.__version__}, scikit-learn {sklearn.__version__}")
    rng = np.random.default_rng(args.seed)
    worst, ours, theirs = 0.0, 0.0, 0.0
    for name, dim in (("shape", 3 * args.vertices), ("texture", 3 * args.texture**2)):
        data = synthetic(args.faces, dim, args.rank, rng)
        diff, t_ours, t_peer = compare(name, data)
        worst, ours, theirs = max(worst, diff), ours + t_ours, theirs + t_peer
        del data
        gc.collect()
    ok = worst <= TOLERANCE and ours < theirs
    print(
        f"shape + texture: fit_pca {ours:.2f} s, sklearn {theirs:.2f} s (ratio {ours / theirs:.2f})"
        f"; target (faster than sklearn, components agree to <= {TOLERANCE:g}): "
        f"{'met' if ok else 'MISSED'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Thin-plate-spline fit + evaluation: morphable vs scipy's RBFInterpolator.

112 face-like 2D landmarks (the flattened-space case) warped to perturbed targets; both
fit and evaluate 100k query points in the same run, best of several repeats. Prints the
times, the ratio scipy / ours (> 1: ours is faster) and the largest difference. Exits
non-zero if ours is slower or differs by more than 1e-9.

    .venv/bin/python benchmarks/bench_tps.py [--points 100000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from scipy.interpolate import RBFInterpolator

from morphable.transforms import ThinPlateSpline

TOLERANCE = 1e-9


def face_like_landmarks(rng: np.random.Generator, n: int = 112) -> np.ndarray:
    """A face outline plus interior features, in flattened-space millimetres."""
    k = n // 3
    angles = np.linspace(0, 2 * np.pi, k, endpoint=False)
    rim = np.stack([75 * np.sin(angles), 90 * np.cos(angles)], axis=1)
    inner = rng.uniform([-50, -60], [50, 60], (n - k, 2))
    return np.concatenate([rim, inner]) + rng.normal(0, 1.0, (n, 2))


def best_of(repeats: int, function) -> tuple[float, np.ndarray]:
    best, result = np.inf, None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return best, result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--landmarks", type=int, default=112)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()

    rng = np.random.default_rng(2012)
    source = face_like_landmarks(rng, args.landmarks)
    target = source + rng.normal(0, 3.0, source.shape)
    query = rng.uniform([-90, -100], [90, 100], (args.points, 2))

    # Warm-up: numba compilation (cached on disk after the first run) is not timed.
    ThinPlateSpline.fit(source, target).apply(query[:10])

    ours_time, ours = best_of(
        args.repeats, lambda: ThinPlateSpline.fit(source, target).apply(query)
    )
    scipy_time, theirs = best_of(
        args.repeats,
        lambda: RBFInterpolator(source, target, kernel="thin_plate_spline")(query),
    )
    fit_time, tps = best_of(args.repeats, lambda: ThinPlateSpline.fit(source, target))
    eval_time, _ = best_of(args.repeats, lambda: tps.apply(query))
    difference = float(np.abs(ours - theirs).max())
    ratio = scipy_time / ours_time

    print(f"landmarks {args.landmarks}, query points {args.points}, best of {args.repeats}")
    print(f"morphable ThinPlateSpline fit+apply : {ours_time * 1e3:9.2f} ms")
    print(f"  (fit {fit_time * 1e3:.2f} ms, apply {eval_time * 1e3:.2f} ms)")
    print(f"scipy RBFInterpolator fit+call      : {scipy_time * 1e3:9.2f} ms")
    print(f"ratio scipy / morphable             : {ratio:9.2f}x")
    print(f"max |difference|                    : {difference:9.3g} (tolerance {TOLERANCE:g})")
    failed = False
    if difference > TOLERANCE:
        print("FAIL: results differ by more than the tolerance")
        failed = True
    if ratio < 1.0:
        print("FAIL: morphable is slower than scipy")
        failed = True
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

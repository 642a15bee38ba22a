"""Our compiled TV-L1 (:func:`morphable.correspond.optical_flow.tvl1`) against
scikit-image's :func:`~skimage.registration.optical_flow_tvl1`, side by side.

A face-sized image (335 x 220 pixels: the subject-consensus stage's layout at 0.6 mm)
of band-passed noise, deformed by a smooth known field of about 1.5 pixels; both flows
with the stage's parameters (attachment 5, 5 warps). Prints the median time of each over
``--repeats`` runs, the ratio, the mean difference between the two flows and each one's
mean error against the known field (pixels).

Usage::

    NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 python benchmarks/bench_optical_flow.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy import ndimage
from skimage.registration import optical_flow_tvl1

from morphable.correspond.optical_flow import tvl1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    shape = (220, 335)
    noise = rng.standard_normal(shape)
    image = ndimage.gaussian_filter(noise, 1.0) - ndimage.gaussian_filter(noise, 3.0)
    image = (image / image.std()).astype(np.float32)
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    true = np.stack([1.5 * np.sin(cols / 40.0), 1.2 * np.cos(rows / 30.0)])
    moved = ndimage.map_coordinates(image, [rows - true[0], cols - true[1]], order=3)
    moved = (moved + 0.2 * rng.standard_normal(shape)).astype(np.float32)
    options = {"attachment": 5.0, "num_warp": 5}
    tvl1(image, moved, **options)  # compile
    results = {}
    for name, solver in (("scikit-image", optical_flow_tvl1), ("morphable", tvl1)):
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            flow = solver(image, moved, **options)
            times.append(time.perf_counter() - start)
        results[name] = (statistics.median(times), flow)
    inner = (slice(10, -10), slice(10, -10))
    print(f"TV-L1 on {shape[0]} x {shape[1]} pixels, {args.repeats} runs each, median seconds")
    for name, (seconds, flow) in results.items():
        error = np.hypot(*(flow - true))[inner].mean()
        print(f"  {name:13} {seconds:7.3f} s   error against the known field {error:.3f} px")
    (ours, flow_ours), (theirs, flow_theirs) = results["morphable"], results["scikit-image"]
    gap = np.hypot(*(flow_ours - flow_theirs))[inner].mean()
    print(f"morphable / scikit-image time: {ours / theirs:.2f}; flows differ by {gap:.4f} px")


if __name__ == "__main__":
    main()

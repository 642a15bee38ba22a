"""Model-based landmark refinement on automatic landmarks (issue 18, deliverable 3).

For each ``--sets`` entry ``prior:subjects:seed`` this synthesises ``subjects`` x
(neutral, happy, sad) scans with ``morphable synth`` (under ``--work``, reused when
present), landmarks them with dlib (``morphable landmark``: texture, render fallback),
registers them (``correspond``, the defaults), then runs ``--rounds`` rounds of
refinement (:func:`morphable.pipeline.refine_landmarks.refine_dataset_landmarks`: each
scan's image landmarks checked against a shape model of the other subjects fitted to its
surface by closest points, those over ``--threshold`` mm replaced, registered again), as
``morphable build --refine-landmarks N`` does. Each registration is measured against the
synthetic truth (``evaluate correspondence``): mean, p95, max (mm), the landmarks
replaced, and the ratio of the mean to the unrefined run's. Rows are printed worst
(highest refined mean) set first.

Usage::

    NUMBA_NUM_THREADS=1 python benchmarks/bench_landmark_refine.py --work DIR \\
        [--sets procedural:4:0,procedural:4:1,varied:6:2] [--rounds 2] [--threshold 10]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from morphable.correspond.config import CorrespondConfig
from morphable.correspond.model_landmarks import DEFAULT_THRESHOLD_MM
from morphable.dataset import find_scans
from morphable.evaluate.correspondence import evaluate_correspondence
from morphable.pipeline.correspond import correspond_dataset
from morphable.pipeline.landmark import landmark_dataset
from morphable.pipeline.refine_landmarks import refine_dataset_landmarks, refined_config
from morphable.synth import synthesise_dataset

DEFAULT_SETS = "procedural:4:0,procedural:4:1,varied:6:2"


def _figures(out: Path, data: Path) -> tuple[float, float, float]:
    c = evaluate_correspondence(out, data).correspondence
    return c.mean, c.p95, c.max


def run_set(prior: str, subjects: int, seed: int, work: Path, rounds: int, threshold: float):
    """Rows ``(label, mean, p95, max, replaced, seconds)`` of one set, unrefined first."""
    data = work / f"{prior}-{subjects}-{seed}"
    if not data.is_dir():
        synthesise_dataset(
            data, subjects=subjects, emotions=("neutral", "happy", "sad"), seed=seed,
            prior=prior, format="mixed",
        )
        landmark_dataset(find_scans(data))
    dataset = find_scans(data)
    config = CorrespondConfig()
    start = time.perf_counter()
    out = work / f"{data.name}-round0"
    correspond_dataset(dataset, out, config)
    rows = [("dlib", *_figures(out, data), 0, time.perf_counter() - start)]
    current = config
    for r in range(1, rounds + 1):
        start = time.perf_counter()
        refined = refine_dataset_landmarks(
            dataset, out, work / f"{data.name}-landmarks{r}", config, threshold_mm=threshold
        )
        current = refined_config(config, refined)
        out = work / f"{data.name}-round{r}"
        correspond_dataset(dataset, out, current)
        rows.append(
            (f"refined x{r}", *_figures(out, data), refined.n_replaced,
             time.perf_counter() - start)
        )
    return data.name, rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--sets", default=DEFAULT_SETS, help="prior:subjects:seed,...")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--threshold", type=float, default=DEFAULT_THRESHOLD_MM, help="mm")
    args = parser.parse_args(argv)
    results = []
    for entry in args.sets.split(","):
        prior, subjects, seed = entry.split(":")
        name, rows = run_set(prior, int(subjects), int(seed), args.work, args.rounds,
                             args.threshold)
        results.append((name, rows))
        print(f"done {name}", flush=True)
    results.sort(key=lambda item: -item[1][-1][1])
    print(f"\ncorrespondence error against the truth, mm (threshold {args.threshold} mm), "
          "worst set first")
    print(f"{'set':24s} {'landmarks':12s} {'mean':>7s} {'p95':>7s} {'max':>7s} "
          f"{'x dlib':>7s} {'replaced':>9s} {'s':>6s}")
    for name, rows in results:
        base = rows[0][1]
        for label, mean, p95, worst, replaced, seconds in rows:
            print(f"{name:24s} {label:12s} {mean:7.3f} {p95:7.2f} {worst:7.1f} "
                  f"{mean / base:7.3f} {replaced:9d} {seconds:6.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

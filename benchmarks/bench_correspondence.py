"""Dense correspondence accuracy and speed against synthetic ground truth (issue 4).

Synthesises ``--subjects`` x 3 emotions with ``morphable synth`` (the ICT-FaceKit prior
when ../shared holds it, else the built-in procedural head), registers them with the
thin-plate spline and the piecewise-affine warp, and measures with
``morphable.evaluate.correspondence``:

* with ground-truth **3D** landmarks (the synthetic truth's ``landmarks_3d``, written as
  mesh-landmark CSVs), and
* with ground-truth **2D** texture landmarks (``.gt.pts``) mapped onto each scan's
  surface as the pipeline does for detected landmarks.

Also times :func:`morphable.correspond.dense.register_scan` alone (file I/O excluded) on
one core per scan. Prints every figure; exits non-zero if the TPS targets are missed
(mean <= 2.0 mm, 95th percentile <= 5 mm, surface distance <= 0.3 mm with 3D truth).

Usage: ``NUMBA_NUM_THREADS=1 python benchmarks/bench_correspondence.py [--subjects 30]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from morphable.alignment.incomplete import gpa_incomplete
from morphable.correspond.dense import register_scan
from morphable.correspond.inputs import scan_landmarks
from morphable.correspond.reference import build_reference
from morphable.dataset import find_scans
from morphable.evaluate.correspondence import evaluate_correspondence
from morphable.flatten.unwrap import fit_cylindrical_unwrap
from morphable.pipeline.correspond import CorrespondConfig, correspond_dataset
from morphable.synth import synthesise_dataset, write_truth_landmarks

ICT = Path(__file__).resolve().parents[2] / "shared/data/ict-facekit/ict_face_model.npz"


def time_registration(dataset, config: CorrespondConfig) -> list[float]:
    """Seconds per scan of register_scan alone (meshes loaded beforehand)."""
    meshes = {scan.id: scan.load() for scan in dataset}
    marks = {s.id: scan_landmarks(s, meshes[s.id], config) for s in dataset}  # all valid
    ids = list(marks)
    completion = gpa_incomplete(
        np.stack([marks[i].points for i in ids]),
        np.stack([marks[i].valid for i in ids]),
        post_align=True,
        rescale_to_input=True,
    )
    unwrap = fit_cylindrical_unwrap(completion.result.mean)
    mean_uv = unwrap.apply(completion.result.mean)[:, :2]
    reference = build_reference(mean_uv, step=config.grid_step)
    times = []
    for scan_id, transform in zip(ids, completion.result.transforms, strict=True):
        start = time.perf_counter()
        register_scan(
            meshes[scan_id],
            marks[scan_id].points,
            valid=marks[scan_id].valid,
            to_aligned=transform,
            unwrap=unwrap,
            mean_landmarks_uv=mean_uv,
            reference=reference,
            warp=config.warp,
            texture_width=config.texture_width,
        )
        times.append(time.perf_counter() - start)
    return times[1:]  # the first includes numba compilation


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=30)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    prior = str(ICT) if ICT.exists() else "procedural"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = tmp / "scans"
        start = time.perf_counter()
        synthesise_dataset(data, subjects=args.subjects, seed=args.seed, prior=prior)
        print(
            f"prior: {Path(prior).name}; synthesised {args.subjects} x 3 scans in "
            f"{time.perf_counter() - start:.1f} s"
        )
        dataset = find_scans(data)
        sizes = [scan.load().n_points for scan in list(dataset)[:5]]
        print(f"scan vertices (first 5): {sizes}")
        write_truth_landmarks(dataset, tmp / "truth3d")
        runs = {
            "tps, 3D truth landmarks": CorrespondConfig(
                warp="tps", landmarks_dir=tmp / "truth3d", landmark_suffix=".csv"
            ),
            "pwa, 3D truth landmarks": CorrespondConfig(
                warp="pwa", landmarks_dir=tmp / "truth3d", landmark_suffix=".csv"
            ),
            "tps, 2D truth landmarks": CorrespondConfig(warp="tps", landmark_suffix=".gt.pts"),
            "pwa, 2D truth landmarks": CorrespondConfig(warp="pwa", landmark_suffix=".gt.pts"),
        }
        results = {}
        header = (
            f"{'run':26} {'corr mean':>9} {'median':>7} {'p95':>7} {'surf mean':>9} "
            f"{'surf p95':>8} {'coverage':>8} {'failed':>6}"
        )
        print(header)
        for name, config in runs.items():
            out = tmp / name.replace(" ", "_").replace(",", "")
            run = correspond_dataset(dataset, out, config)
            ev = evaluate_correspondence(out, data)
            results[name] = ev
            coverage = np.mean([r["vertex_coverage"] for r in run.registered.values()])
            c, sd = ev.correspondence, ev.surface
            print(
                f"{name:26} {c.mean:9.3f} {c.median:7.3f} {c.p95:7.3f} {sd.mean:9.3f} "
                f"{sd.p95:8.3f} {coverage:8.3f} {len(run.failed):6d}"
            )
        best = results["tps, 3D truth landmarks"]
        print("TPS (3D truth) correspondence error by region, mm (mean / p95):")
        for region, summary in best.by_region.items():
            print(f"  {region:22} {summary.mean:6.3f} / {summary.p95:6.3f}")
        print("TPS (3D truth) correspondence error by emotion, mm (mean / p95):")
        for emotion, summary in best.by_emotion.items():
            print(f"  {emotion:22} {summary.mean:6.3f} / {summary.p95:6.3f}")
        times = time_registration(dataset, runs["tps, 3D truth landmarks"])
        print(
            f"register_scan per scan (I/O excluded): median {statistics.median(times):.3f} s,"
            f" max {max(times):.3f} s over {len(times)} scans"
        )
    ok = (
        best.correspondence.mean <= 2.0
        and best.correspondence.p95 <= 5.0
        and best.surface.mean <= 0.3
        and statistics.median(times) <= 0.5
    )
    print(
        "targets (TPS 3D truth: mean <= 2.0, p95 <= 5.0, surface <= 0.3 mm; "
        f"<= 0.5 s per scan): {'met' if ok else 'MISSED'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

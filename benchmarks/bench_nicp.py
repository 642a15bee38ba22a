"""NICP refinement of the TPS dense correspondence against synthetic truth (issue 9).

Synthesises ``--subjects`` x 3 emotions from the ICT-FaceKit prior (procedural head when
../shared lacks it), registers them with ``correspond_dataset`` (TPS, ground-truth 3D
landmarks written as mesh-landmark CSVs), then refines every registered mesh with
:func:`morphable.correspond.nicp.refine_registration`: the rest shape is the mean
registered face (``reference.ply``, aligned frame) mapped into each scan's frame, the
first correspondences are the TPS result, landmarks are ``reference.json``'s
``landmark_vertices`` against the scan's 3D landmarks, and the TPS fill
(``filled_vertices``) gets no data term. The refined meshes are written to a second
run folder with the same layout and both runs are measured with
:func:`morphable.evaluate.correspondence.evaluate_correspondence`.

Prints a table (TPS alone, TPS + NICP) and NICP's CPU seconds per scan (scan already in
memory, one thread). Exits non-zero if a target is missed: NICP correspondence error mean
<= 1.0 mm and >= 40 % below TPS, surface distance mean <= 0.3 mm, <= 5 s per scan.

Usage::

    NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \\
        python benchmarks/bench_nicp.py [--subjects 10] [--work DIR]

``--work DIR`` keeps (and on a second run reuses) the synthetic scans and the TPS run.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from morphable.correspond.nicp import NICPConfig, refine_registration
from morphable.correspond.run import CorrespondConfig, correspond_dataset
from morphable.dataset import find_scans
from morphable.evaluate.correspondence import evaluate_correspondence
from morphable.geometry import TexturedMesh
from morphable.io import read_mesh, write_mesh
from morphable.synth import synthesise_dataset, write_truth_landmarks
from morphable.transforms.similarity import Similarity

ICT = Path(__file__).resolve().parents[2] / "shared/data/ict-facekit/ict_face_model.npz"


def prepare(work: Path, subjects: int, seed: int) -> tuple[Path, Path]:
    """Synthetic scans and their TPS registration (reused when already in ``work``)."""
    data, tps = work / "scans", work / "tps"
    if not (data / "prior.npz").is_file():
        prior = str(ICT) if ICT.exists() else "procedural"
        start = time.perf_counter()
        synthesise_dataset(data, subjects=subjects, seed=seed, prior=prior)
        print(
            f"prior {Path(prior).name}: {subjects} x 3 scans in {time.perf_counter() - start:.0f} s"
        )
    dataset = find_scans(data)
    if not (tps / "correspond.json").is_file():
        folder = work / "truth3d"
        write_truth_landmarks(dataset, folder)
        config = CorrespondConfig(landmarks_dir=folder, landmark_suffix=".csv")
        start = time.perf_counter()
        correspond_dataset(dataset, tps, config)
        print(f"correspond_dataset (TPS): {time.perf_counter() - start:.0f} s")
    return data, tps


def refine_run(
    data: Path, tps: Path, out: Path, config: NICPConfig, *, template: str = "mean"
) -> list[float]:
    """Refine every registered mesh of ``tps`` into ``out``; CPU seconds per scan."""
    dataset = find_scans(data)
    reference = json.loads((tps / "reference.json").read_text())
    landmark_vertices = np.asarray(reference["landmark_vertices"], dtype=np.int64)
    mean_aligned = read_mesh(tps / "reference.ply").points
    (out / "registered").mkdir(parents=True, exist_ok=True)
    shutil.copy(tps / "correspond.json", out / "correspond.json")
    shutil.copy(tps / "reference.json", out / "reference.json")
    times = []
    for entry in json.loads((tps / "correspond.json").read_text())["registered"]:
        scan_id = entry["scan"]
        summary = json.loads((tps / "registered" / f"{scan_id}.json").read_text())
        registered = read_mesh(tps / "registered" / f"{scan_id}.ply")
        scan = dataset[scan_id].load()
        source = dataset[scan_id].path
        with np.load(source.with_name(source.stem + ".gt.npz")) as truth:
            scan_landmarks = truth["landmarks_3d"].astype(np.float64)
        filled = np.zeros(registered.n_points, dtype=bool)
        filled[np.asarray(summary["filled_vertices"], dtype=np.int64)] = True
        rest = None
        if template == "mean":
            rest = Similarity.from_dict(summary["to_aligned"]).inverse().apply(mean_aligned)
        start = time.process_time()  # CPU seconds: fair on a shared machine
        points, colours = refine_registration(
            registered.points,
            registered.triangles,
            scan,
            landmark_vertices=landmark_vertices,
            scan_landmarks=scan_landmarks,
            template_points=rest,
            filled=filled,
            config=config,
        )
        times.append(time.process_time() - start)
        rgb = np.clip(np.rint(colours * 255), 0, 255).astype(np.uint8)
        write_mesh(
            out / "registered" / f"{scan_id}.ply",
            TexturedMesh(points, registered.triangles, colours=rgb),
        )
        shutil.copy(tps / "registered" / f"{scan_id}.json", out / "registered" / f"{scan_id}.json")
    return times


def row(name: str, ev, times=None) -> str:
    c, s, sc = ev.correspondence, ev.surface, ev.surface_covered
    t = "" if times is None else f" {statistics.median(times):8.2f} {max(times):6.2f}"
    return (
        f"{name:12} {c.mean:9.3f} {c.median:7.3f} {c.p95:7.3f} {s.mean:9.3f} {s.p95:8.3f}"
        f" {sc.mean:9.3f}{t}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=10)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--work", type=Path, default=None)
    parser.add_argument("--node-spacing", type=float, default=NICPConfig().node_spacing)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp) if args.work is None else args.work
        data, tps = prepare(work, args.subjects, args.seed)
        config = NICPConfig(node_spacing=args.node_spacing)
        out = Path(tmp) / "nicp"
        times = refine_run(data, tps, out, config)
        times = times[1:] if len(times) > 1 else times  # the first includes numba compilation
        ev_tps = evaluate_correspondence(tps, data)
        ev_nicp = evaluate_correspondence(out, data)
    print(f"{ev_tps.n_scans} scans; NICP {config}")
    print(
        f"{'run':12} {'corr mean':>9} {'median':>7} {'p95':>7} {'surf mean':>9} {'surf p95':>8}"
        f" {'surf cov':>9} {'cpu s':>8} {'max':>6}"
    )
    print(row("TPS", ev_tps))
    print(row("TPS + NICP", ev_nicp, times))
    ratio = ev_nicp.correspondence.mean / ev_tps.correspondence.mean
    print(f"NICP / TPS correspondence error mean: {ratio:.3f}")
    print("correspondence error by region, mm (TPS mean -> NICP mean):")
    for region, summary in ev_nicp.by_region.items():
        print(f"  {region:22} {ev_tps.by_region[region].mean:6.3f} -> {summary.mean:6.3f}")
    print("by emotion (TPS mean -> NICP mean):")
    for emotion, summary in ev_nicp.by_emotion.items():
        print(f"  {emotion:22} {ev_tps.by_emotion[emotion].mean:6.3f} -> {summary.mean:6.3f}")
    ok = (
        ev_nicp.correspondence.mean <= 1.0
        and ratio <= 0.6
        and ev_nicp.surface.mean <= 0.3
        and statistics.median(times) <= 5.0
    )
    print(
        "targets (corr mean <= 1.0 mm and <= 0.6 x TPS, surface mean <= 0.3 mm, <= 5 s/scan):"
        f" {'met' if ok else 'MISSED'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

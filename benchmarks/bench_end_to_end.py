"""End-to-end build throughput (scans/s) and peak memory, projected to 10,000 scans (issue 8).

For each size ``n`` in ``--sizes`` the first ``n`` synthetic scans of ``--data`` (about
40k vertices each, procedural prior; made with ``morphable synth`` when the folder does
not hold enough, outside the timing) are built with landmarks given (the synthetic
truth's 3D landmarks, :func:`~morphable.synth.write_truth_landmarks`): the same call
``morphable build DATA -o OUT --landmarks TRUTH --landmark-suffix .csv --workers 2``
makes with ``--no-evaluate`` (:func:`~morphable.pipeline.build.build_dataset`: correspond,
GPA, PCA, the mixed and per-emotion models; ``--evaluate`` adds the quality figures and
experiments, ``morphable build``'s default), run in a child process
whose whole process tree (the build and its Dask workers) is sampled for resident
memory every 0.2 s. Each run starts from an empty output folder (no cache hits).

The child reports when each stage's first and last scan finished, so the parts are
timed separately and the projection to 10,000 scans is honest about how each scales:

* per-scan stages (read + landmarks, registration, writing the registered meshes,
  reading them back for the build) are linear in ``n``;
* the model stage (PCA and model files) is dominated by the Gram matrix, ``O(n^2 D)``,
  so it is projected quadratically from the largest measured size (the ``n^3``
  eigendecomposition and the ``n`` x ``D`` component products are smaller terms at
  these sizes; that is an assumption, stated in the output);
* GPA of the landmarks and the quality figures (subsampled to fixed sizes) are taken
  as linear too.

The machine is shared with other jobs while this runs, so the times are pessimistic.

Usage::

    NUMBA_NUM_THREADS=1 python benchmarks/bench_end_to_end.py            # 50 scans
    python benchmarks/bench_end_to_end.py --data /work/scratch/scans1000 --sizes 50,200,1000
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

#: Targets of issue 8 for 1,000 scans on a 2-core machine.
TARGET_SECONDS_1000 = 15 * 60
TARGET_PEAK_BYTES = 4 * 1024**3
PROJECT_TO = 10_000
#: How each part scales with the number of scans in the projection.
SCALING = {
    "landmarks": 1,
    "gpa+reference": 1,
    "registration": 1,
    "fill+write": 1,
    "read": 1,
    "models": 2,
    "quality": 1,
}


def _tree_rss(pid: int) -> int:
    """Resident bytes of ``pid`` and all its descendants (0 once it has gone)."""
    import psutil

    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.Error:
        return 0
    total = 0
    for proc in procs:
        try:
            total += proc.memory_info().rss
        except psutil.Error:
            pass
    return total


def _subset(data: Path, n: int, into: Path) -> list[str]:
    """A folder of symlinks to the first ``n`` scans of ``data`` (sorted ids)."""
    from morphable.dataset import find_scans

    scans = sorted(find_scans(data), key=lambda s: s.id)[:n]
    if len(scans) < n:
        raise SystemExit(f"{data}: only {len(scans)} scans, need {n}")
    for scan in scans:
        rel = scan.path.parent.relative_to(data)
        target = into / rel
        target.mkdir(parents=True, exist_ok=True)
        stem = scan.path.stem
        for source in scan.path.parent.iterdir():
            if source.name.startswith(stem + ".") or source.suffix in (".mtl", ".png"):
                link = target / source.name
                if not link.exists():
                    link.symlink_to(source.resolve())
    return [s.id for s in scans]


def _ensure_data(data: Path, n: int, seed: int) -> None:
    from morphable.dataset import find_scans
    from morphable.synth import synthesise_dataset

    have = len(find_scans(data)) if data.is_dir() else 0
    if have >= n:
        return
    subjects = -(-n // 3)
    print(f"synthesising {subjects} subjects x 3 emotions into {data} (not timed) ...", flush=True)
    start = time.perf_counter()
    synthesise_dataset(data, subjects=subjects, seed=seed, prior="procedural")
    print(f"  done in {time.perf_counter() - start:.0f} s", flush=True)


def _child(
    subset: Path, out: Path, truth: Path, workers: int, evaluate: bool, dtype: str
) -> None:
    """Run the build (as ``morphable build`` does) and print the time per part as JSON.

    Each gap between two progress reports is charged to the part of the later report;
    the gap before a stage's first report is the global step before it (GPA and the
    reference before the registrations, the template fill and writing before the
    build reads the faces back).
    """
    from morphable.correspond.config import CorrespondConfig
    from morphable.model.build import BuildConfig
    from morphable.pipeline.build import build_dataset

    start = time.perf_counter()
    parts = dict.fromkeys(SCALING, 0.0)
    first = {"registration": "gpa+reference", "read": "fill+write", "writing": "fill+write"}
    alias = {"writing": "fill+write"}
    seen: set[str] = set()
    last = [0.0]

    def progress(stage: str, done: int, total: int) -> None:
        now = time.perf_counter() - start
        part = alias.get(stage, stage) if stage in seen or stage not in first else first[stage]
        if stage not in seen:
            print(f"STAGE {stage}", file=sys.stderr, flush=True)  # the parent's memory log
            seen.add(stage)
        parts[part] += now - last[0]
        last[0] = now
        if stage == "read" and done == total:
            print("STAGE models", file=sys.stderr, flush=True)

    config = CorrespondConfig(landmarks_dir=truth, landmark_suffix=".csv")
    result = build_dataset(
        subset,
        out,
        BuildConfig(evaluate=evaluate, dtype=dtype),
        correspond_config=config,
        workers=workers,
        cache=out / "cache",
        progress=progress,
    )
    total = time.perf_counter() - start
    parts["quality"] += total - last[0]  # the experiments after the last report
    n_points = json.loads((out / "build.json").read_text())["n_points"]
    print(
        json.dumps(
            {
                "parts": parts,
                "total": total,
                "n_faces": result.n_faces,
                "n_scans": result.n_scans,
                "n_points": n_points,
            }
        )
    )


def run_size(
    data: Path, n: int, work: Path, truth: Path, workers: int, evaluate: bool, dtype: str
) -> dict:
    subset = work / f"scans{n}"
    _subset(data, n, subset)
    out = work / f"build{n}"
    command = [
        sys.executable,
        __file__,
        "--child",
        str(subset),
        str(out),
        str(truth),
        str(workers),
        str(int(evaluate)),
        dtype,
    ]
    env = {**os.environ, "NUMBA_NUM_THREADS": os.environ.get("NUMBA_NUM_THREADS", "1")}
    start = time.perf_counter()
    proc = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    peak = [0]
    stage = ["start"]
    stage_peak: dict[str, int] = {}
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            rss = _tree_rss(proc.pid)
            peak[0] = max(peak[0], rss)
            stage_peak[stage[0]] = max(stage_peak.get(stage[0], 0), rss)
            stop.wait(0.2)

    def follow() -> None:
        for line in proc.stderr:
            if line.startswith("STAGE "):
                stage[0] = line.split()[1]
            elif "Warning" not in line:
                sys.stderr.write(line)

    sampler = threading.Thread(target=sample, daemon=True)
    reader = threading.Thread(target=follow, daemon=True)
    sampler.start()
    reader.start()
    stdout = proc.stdout.read()
    proc.wait()
    wall = time.perf_counter() - start
    stop.set()
    sampler.join()
    reader.join()
    if proc.returncode != 0:
        raise SystemExit(f"build of {n} scans failed (exit {proc.returncode})")
    report = json.loads(stdout.strip().splitlines()[-1])
    return {
        "n": n,
        "wall": wall,
        "build": report["total"],
        "n_faces": report["n_faces"],
        "parts": report["parts"],
        "n_points": report["n_points"],
        "peak_rss": peak[0],
        "stage_peak": stage_peak,
    }


def project(rows: list[dict], n_to: int) -> dict[str, float]:
    """Seconds per part for ``n_to`` scans.

    Linear parts scale the largest run by ``n_to / n``. The model stage is fitted as
    ``a n + b n^2`` (least squares, both >= 0) when two or more sizes were run, else
    scaled quadratically from the largest run.
    """
    largest = rows[-1]
    ratio = n_to / largest["n"]
    out = {}
    for name, t in largest["parts"].items():
        if SCALING[name] == 1:
            out[name] = t * ratio
        elif len(rows) >= 2:
            import numpy as np
            from scipy.optimize import nnls

            n = np.array([r["n"] for r in rows], dtype=float)
            times = np.array([r["parts"][name] for r in rows])
            (a, b), _ = nnls(np.column_stack([n, n**2]), times)
            out[name] = a * n_to + b * n_to**2
        else:
            out[name] = t * ratio**2
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, help="folder of synthetic scans (made if short)")
    parser.add_argument("--sizes", default="50", help="comma-separated scan counts")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--evaluate",
        action="store_true",
        help="also compute the quality figures and experiments (morphable build's default; "
        "their specificity curves cost O(k D) per model and dominate at scale)",
    )
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--work", type=Path, help="where outputs go (default: a temp folder)")
    parser.add_argument(
        "--results",
        type=Path,
        help="JSON file of earlier runs: rows of the same size are replaced, the table and "
        "the projection use all rows (lets the 1,000-scan run be made separately)",
    )
    parser.add_argument("--dtype", default="float64", help="morphable build --dtype")
    parser.add_argument("--child", nargs=6, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        subset, out, truth, workers, evaluate, dtype = args.child
        _child(Path(subset), Path(out), Path(truth), int(workers), bool(int(evaluate)), dtype)
        return 0

    from morphable.dataset import find_scans
    from morphable.synth import write_truth_landmarks

    sizes = sorted(int(s) for s in args.sizes.split(","))
    with tempfile.TemporaryDirectory(dir=args.work) as tmp:
        work = Path(tmp)
        data = args.data or work / "data"
        _ensure_data(data, max(sizes), args.seed)
        scans = sorted(find_scans(data), key=lambda s: s.id)[: max(sizes)]
        truth = write_truth_landmarks(scans, work / "truth3d")
        print(
            f"data: {data} ({len(scans)} scans used); {args.workers} Dask workers; "
            f"evaluate={args.evaluate}; dtype {args.dtype}; machine shared with other jobs: "
            "times are pessimistic",
            flush=True,
        )
        rows = []
        for n in sizes:
            row = run_size(data, n, work, truth, args.workers, args.evaluate, args.dtype)
            rows.append(row)
            parts = "  ".join(f"{k} {v:.1f}" for k, v in row["parts"].items())
            memory = "  ".join(f"{k} {v / 1024**3:.2f}" for k, v in row["stage_peak"].items())
            print(
                f"n={n} ({row['n_faces']} faces of {row['n_points']} vertices in the model): "
                f"{row['wall']:.1f} s wall, {n / row['wall']:.3f} scans/s, "
                f"peak RSS {row['peak_rss'] / 1024**3:.2f} GiB\n  parts (s): {parts}\n"
                f"  peak RSS by stage (GiB): {memory}",
                flush=True,
            )
    if args.results is not None:
        earlier = json.loads(args.results.read_text()) if args.results.is_file() else []
        merged = {row["n"]: row for row in earlier} | {row["n"]: row for row in rows}
        rows = [merged[n] for n in sorted(merged)]
        args.results.write_text(json.dumps(rows, indent=1))
    print()
    print(f"{'scans':>7} {'wall s':>8} {'scans/s':>8} {'peak GiB':>9} {'models s':>9}")
    for row in rows:
        print(
            f"{row['n']:7d} {row['wall']:8.1f} {row['n'] / row['wall']:8.3f} "
            f"{row['peak_rss'] / 1024**3:9.2f} {row['parts']['models']:9.1f}"
        )
    parts = project(rows, PROJECT_TO)
    projected = sum(parts.values())
    print(
        f"{PROJECT_TO:7d} {projected:8.0f} {PROJECT_TO / projected:8.3f} {'?':>9} "
        f"{parts['models']:9.0f}  (projected)"
    )
    print(
        f"projection to {PROJECT_TO} scans from n={rows[-1]['n']}: "
        + ", ".join(f"{k} {v / 60:.1f} min" for k, v in parts.items())
        + f" = {projected / 3600:.2f} h. Assumes the per-scan parts (and GPA, quality) "
        "linear in n and the model stage a*n + b*n^2 (the Gram matrix), fitted over the "
        "sizes run; memory is not projected (the registration stage is bounded in n, the "
        "model stage holds the k x D faces and k x D components)."
    )
    dim = 3 * rows[-1]["n_points"]
    k = PROJECT_TO
    print(
        f"caveat at {k} scans: with all k - 1 components the mixed model's components alone "
        f"take 2 (shape, colour) x k x 3N x 8 B = {2 * k * dim * 8 / 1024**3:.1f} GiB and its "
        f"PCA about 2 x 8 k^2 3N = {2 * 8 * k**2 * dim / 1e12:.0f} TFLOP (Gram matrix, "
        "components, re-orthonormalisation, orthonormality check), terms that the sizes run "
        "here barely show: such a build needs n_components (LSFM kept 158) or more memory."
    )
    status = 0
    for row in rows:
        if row["n"] == 1000:
            ok_time = row["wall"] <= TARGET_SECONDS_1000
            ok_mem = row["peak_rss"] <= TARGET_PEAK_BYTES
            print(
                f"target, 1,000 scans: <= {TARGET_SECONDS_1000 / 60:.0f} min "
                f"({'met' if ok_time else 'MISSED'}), peak <= 4 GiB "
                f"({'met' if ok_mem else 'MISSED'})"
            )
            status = 0 if ok_time and ok_mem else 1
    return status


if __name__ == "__main__":
    sys.exit(main())

"""Correspondence on faces, scanners and annotations it was not tuned on: every
population and condition, worst first.

For each face population (the built-in procedural head, the ICT-FaceKit prior when
../shared holds it, and the third, ``varied`` population of ``morphable synth``) and each
scanner condition (``none``: the plain scanner; ``hard``: open mouths with a lip gap, eyes
left as holes, flyaway rim triangles, hair and shoulders, annotator clicks — see
docs/synthetic-data.md), this synthesises ``--subjects`` x (neutral, happy, sad), registers
them and measures against the synthetic truth:

* TPS with the true **3D** landmarks;
* TPS with the **annotator's 2D** clicks (``<scan>.annot.pts``; hard condition only);
* with ``--nicp``, also ``--refine nicp`` with the true 3D landmarks.

Each row gives the correspondence error (mean, p95, p99, max, share over 5 mm), the
surface distance, the worst region's mean, the share of folded edges beside the true
surface's (the floor), the worst face's fold share, and scans registered of scans given.
Rows are printed worst (highest mean error) first, then the targets of issue 17 are
checked on every row; the script exits non-zero if any is missed.

Targets (issue 17):

* TPS, 3D landmarks: mean <= 2.0 mm, p95 <= 5.0 mm, surface <= 0.3 mm, every region's
  mean <= 2.5 mm;
* annotator 2D landmarks: every scan registered, mean within 15 % of the 3D run;
* NICP: mean <= 1.0 mm and >= 40 % below TPS;
* folds: pooled share <= 1.5 x the truth's + 0.1 percentage point, no face over 1 %.

Usage::

    NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 python benchmarks/bench_robustness.py \\
        [--subjects 30] [--seed 7] [--populations procedural,ict,varied] \\
        [--conditions none,hard] [--nicp] [--work DIR]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from morphable.dataset import find_scans
from morphable.errors import MorphableError
from morphable.evaluate.correspondence import CorrespondenceEvaluation, evaluate_correspondence
from morphable.geometry.plausibility import MAX_FOLD_SHARE
from morphable.pipeline.correspond import CorrespondConfig, correspond_dataset
from morphable.synth import synthesise_dataset, write_truth_landmarks
from morphable.synth.conditions import ScanConditions

ICT = Path(__file__).resolve().parents[2] / "shared/data/ict-facekit/ict_face_model.npz"
POPULATIONS = {"procedural": "procedural", "ict": str(ICT), "varied": "varied"}


@dataclass(frozen=True)
class Row:
    population: str
    condition: str
    method: str
    evaluation: CorrespondenceEvaluation | None  # None: the whole run failed
    registered: int
    given: int
    seconds_per_scan: float


def _run(data: Path, out: Path, config: CorrespondConfig):
    """(evaluation, scans registered); (None, 0) when the run as a whole fails."""
    dataset = find_scans(data)
    try:
        result = correspond_dataset(dataset, out, config)
    except MorphableError as error:
        print(f"  run failed: {str(error)[:300]}")
        return None, 0
    return evaluate_correspondence(out, data), len(result.registered)


def measure(population: str, condition: str, args, work: Path) -> list[Row]:
    """Synthesise one population under one condition and run every method on it."""
    data = work / f"{population}-{condition}"
    prior = POPULATIONS[population]
    if not (data / "prior.npz").is_file():
        synthesise_dataset(
            data,
            subjects=args.subjects,
            seed=args.seed,
            prior=prior,
            conditions=ScanConditions.preset(condition),
        )
    dataset = find_scans(data)
    given = len(dataset)
    truth3d = write_truth_landmarks(dataset, work / f"{population}-{condition}-truth3d")
    methods = {"tps, 3D truth": CorrespondConfig(landmarks_dir=truth3d, landmark_suffix=".csv")}
    if condition != "none":
        methods["tps, annotator 2D"] = CorrespondConfig(landmark_suffix=".annot.pts")
    if args.nicp:
        methods["nicp, 3D truth"] = CorrespondConfig(
            landmarks_dir=truth3d, landmark_suffix=".csv", refine="nicp"
        )
    rows = []
    for method, config in methods.items():
        out = work / f"{population}-{condition}-{method.replace(' ', '_').replace(',', '')}"
        start = time.perf_counter()
        evaluation, registered = _run(data, out, config)
        seconds = (time.perf_counter() - start) / given
        rows.append(Row(population, condition, method, evaluation, registered, given, seconds))
        print(f"  done {population} / {condition} / {method}", flush=True)
    return rows


def _print(rows: list[Row]) -> None:
    header = (
        f"{'population':10} {'condition':9} {'method':18} {'mean':>6} {'p95':>6} {'p99':>6} "
        f"{'max':>6} {'>5mm':>6} {'surf':>5} {'worst region':>22} {'folds':>6} {'floor':>6} "
        f"{'worst':>6} {'reg':>7} {'s/scan':>6}"
    )
    print(header)
    failed = [r for r in rows if r.evaluation is None]
    done = sorted(
        (r for r in rows if r.evaluation), key=lambda r: -r.evaluation.correspondence.mean
    )
    for row in failed:
        print(f"{row.population:10} {row.condition:9} {row.method:18} FAILED: 0/{row.given}")
    for row in done:
        e = row.evaluation
        c = e.correspondence
        region, worst = max(e.by_region.items(), key=lambda kv: kv[1].mean)
        folds, floor = e.plausibility, e.truth_plausibility
        print(
            f"{row.population:10} {row.condition:9} {row.method:18} {c.mean:6.3f} {c.p95:6.2f} "
            f"{c.p99:6.2f} {c.max:6.1f} {100 * c.over_5mm:5.1f}% {e.surface.mean:5.3f} "
            f"{region + ' ' + format(worst.mean, '.2f'):>22} "
            f"{100 * folds.fold_share:5.2f}% {100 * floor.fold_share:5.2f}% "
            f"{100 * folds.worst_fold_share:5.2f}% "
            f"{row.registered:3d}/{row.given:<3d} {row.seconds_per_scan:6.2f}"
        )


def check(rows: list[Row]) -> list[str]:
    """The targets of issue 17 that a row misses, in words."""
    missed = []
    by_key = {(r.population, r.condition, r.method): r for r in rows}
    for row in rows:
        e, name = row.evaluation, f"{row.population}/{row.condition}/{row.method}"
        if e is None:
            missed.append(f"{name}: the run failed (0 of {row.given} registered)")
            continue
        folds, floor = e.plausibility.fold_share, e.truth_plausibility.fold_share
        if folds > 1.5 * floor + 0.001:
            missed.append(f"{name}: folds {100 * folds:.2f} % > 1.5 x {100 * floor:.2f} % + 0.1")
        if e.plausibility.worst_fold_share > MAX_FOLD_SHARE:
            missed.append(
                f"{name}: a face with {100 * e.plausibility.worst_fold_share:.2f} % folds"
            )
        tps = by_key.get((row.population, row.condition, "tps, 3D truth"))
        if row.method == "tps, 3D truth":
            c = e.correspondence
            if c.mean > 2.0 or c.p95 > 5.0 or e.surface.mean > 0.3:
                missed.append(
                    f"{name}: mean {c.mean:.2f} / p95 {c.p95:.2f} / surface {e.surface.mean:.3f}"
                )
            region, worst = max(e.by_region.items(), key=lambda kv: kv[1].mean)
            if worst.mean > 2.5:
                missed.append(f"{name}: {region} mean {worst.mean:.2f} mm > 2.5")
        elif row.method == "tps, annotator 2D":
            if row.registered < row.given:
                missed.append(f"{name}: {row.registered} of {row.given} registered")
            if (
                tps
                and tps.evaluation
                and e.correspondence.mean > 1.15 * tps.evaluation.correspondence.mean
            ):
                missed.append(f"{name}: mean {e.correspondence.mean:.2f} > 1.15 x 3D run")
        elif row.method == "nicp, 3D truth" and tps and tps.evaluation:
            base = tps.evaluation.correspondence.mean
            if e.correspondence.mean > 1.0 or e.correspondence.mean > 0.6 * base:
                missed.append(f"{name}: mean {e.correspondence.mean:.3f} (TPS {base:.3f})")
    return missed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=6)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--populations", default="procedural,ict,varied")
    parser.add_argument("--conditions", default="none,hard")
    parser.add_argument("--nicp", action="store_true", help="also run --refine nicp (slow)")
    parser.add_argument("--work", type=Path, help="keep data and outputs here (reused)")
    args = parser.parse_args()
    populations = [p for p in args.populations.split(",") if p != "ict" or ICT.exists()]
    conditions = args.conditions.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        print(f"{args.subjects} subjects x 3 emotions, seed {args.seed}; work folder {work}")
        rows = [row for p in populations for c in conditions for row in measure(p, c, args, work)]
        _print(rows)
    missed = check(rows)
    for line in missed:
        print(f"MISSED {line}")
    print(f"targets: {'met on every row' if not missed else f'{len(missed)} missed'}")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())

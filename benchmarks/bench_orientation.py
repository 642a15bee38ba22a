"""Unit and orientation estimation on turned and rescaled synthetic scans (issue 18.1).

Each of ``--scans`` synthetic scans (``morphable synth``: +y up, +z towards the viewer,
millimetres) is turned into each of the 24 axis-aligned orientations (the proper
rotations that permute the axes) and written in each of 4 units (mm, cm, m, inches),
and :func:`morphable.landmarks.orientation.estimate_frame` is asked for its unit, up and
forward. A case is correct when the unit is right and the estimated up and forward lie
within 45 degrees of the truth (so they snap to the right axes). Target: 100 %.

Printed: correct cases per unit and overall, the angle error of up and forward (mean,
p95, max, degrees; the estimate is continuous, from the landmarks, so it differs from
the axis by the head's own pitch and roll), renders scored per case, and seconds per case.

Usage::

    .venv/bin/python benchmarks/bench_orientation.py [--scans 10] [--data DIR]
        [--start 0] [--seed 0] [--work /tmp/bench_orientation]
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

from morphable.dataset import find_scans
from morphable.landmarks.orientation import UNITS, estimate_frame

#: Largest angle between estimate and truth that still snaps to the right axis, degrees.
CORRECT_DEG = 45.0


def axis_rotations() -> list[np.ndarray]:
    """The 24 proper rotations that map the coordinate axes onto coordinate axes."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            r = np.zeros((3, 3))
            for i, (p, s) in enumerate(zip(perm, signs, strict=True)):
                r[i, p] = s
            if np.linalg.det(r) > 0:
                out.append(r)
    return out


def angle(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def stats(values) -> str:
    v = np.asarray(values, float)
    return (
        f"mean {v.mean():.1f}, p95 {np.percentile(v, 95):.1f}, max {v.max():.1f}"
        if len(v)
        else "-"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=10)
    parser.add_argument("--start", type=int, default=0, help="skip the first N scans")
    parser.add_argument("--data", type=Path, help="a `morphable synth` folder (default: made)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=Path("/tmp/bench_orientation"))
    parser.add_argument("--verbose", action="store_true", help="print every wrong case")
    args = parser.parse_args()
    data = args.data
    if data is None:
        from morphable.synth import synthesise_dataset

        data = args.work / "scans"
        if not data.is_dir():
            subjects = max(1, -(-args.scans // 3))
            synthesise_dataset(data, subjects=subjects, emotions=("neutral", "happy", "sad"),
                               seed=args.seed)
    scans = list(find_scans(data))[args.start : args.start + args.scans]
    rotations = axis_rotations()
    correct = {u: 0 for u in UNITS}
    total = {u: 0 for u in UNITS}
    up_err, fwd_err, tried, seconds = [], [], [], []
    for scan in scans:
        mesh = scan.load()
        for r, (unit, mm) in itertools.product(rotations, UNITS.items()):
            moved = mesh.with_points(mesh.points @ r.T / mm)
            start = time.perf_counter()
            search = estimate_frame(moved)
            seconds.append(time.perf_counter() - start)
            frame = search.frame
            e_up, e_fwd = angle(frame.up, r @ [0, 1, 0]), angle(frame.forward, r @ [0, 0, 1])
            ok = frame.unit == unit and e_up < CORRECT_DEG and e_fwd < CORRECT_DEG
            total[unit] += 1
            correct[unit] += ok
            up_err.append(e_up)
            fwd_err.append(e_fwd)
            tried.append(search.n_tried)
            if not ok and args.verbose:
                print(f"  wrong: {scan.id} {unit} up {frame.up_label} ({e_up:.0f} deg) forward"
                      f" {e_fwd:.0f} deg, unit {frame.unit} ({frame.unit_source})", flush=True)
        if args.verbose:
            done = sum(total.values())
            print(f"  {scan.id}: {sum(correct.values())}/{done} correct so far", flush=True)
    n = sum(total.values())
    print(f"{len(scans)} scans x 24 orientations x {len(UNITS)} units = {n} cases")
    for unit in UNITS:
        print(f"  {unit:>2}: {correct[unit]}/{total[unit]} correct")
    print(f"correct: {sum(correct.values())}/{n} ({100 * sum(correct.values()) / n:.1f} %)"
          " (target 100 %)")
    print(f"up error, deg: {stats(up_err)}")
    print(f"forward error, deg: {stats(fwd_err)}")
    print(f"renders scored per case: mean {np.mean(tried):.1f}, max {max(tried)}")
    print(f"seconds per case: mean {np.mean(seconds):.2f}, max {max(seconds):.2f}")


if __name__ == "__main__":
    main()

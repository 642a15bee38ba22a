"""Landmark QA: flagged rate on clean landmark files, catch rate on corrupted ones (issue 18.4).

Synthetic scans (``morphable synth``) come with their true landmarks: the iBUG
annotation in 3D (``<scan>.gt.npz`` ``annotation_3d``, mm, scan frame). Each scan's
true 3D landmarks are taken as its landmark file (a ``.mesh.csv`` as ``morphable
landmark`` writes, with the scan's unit and up as the landmark stage records them and
each point's distance from the scan surface) and judged by
:func:`morphable.landmarks.qa.qa_report`:

* **clean**: the batch of true files; the share of scans flagged (target <= 10 %);
* **corrupted**: each scan's file in turn replaced by a corrupted copy, judged in the
  batch of the others' clean files; a corruption is caught when its scan is flagged or
  fails (target >= 95 % over all kinds). Kinds, in mm:

  - ``random``: 68 points uniform over the box of the true points;
  - ``shifted 10 mm``: every point moved 10 mm in a random direction;
  - ``upside down``: the points mirrored top to bottom (along the scan's up) about
    their centre;
  - ``wrong count``: 5 to 67 of the points kept (a scheme has 68 or 112);
  - ``jaw on the ear``: one end of the jaw (point 0 or 16) moved onto the scan's ear:
    the vertex farthest out on that side within 20 mm of the eyes' height;
  - ``mouth 12 mm high``: the lips (48-67) lifted 12 mm along up and put back on the
    surface (a detector's shape prior on a long lower face; not one of issue 18's five
    kinds, so the total is printed with and without it).

Printed: flagged clean scans (and their reasons), caught corruptions per kind and overall.

``--detected DIR`` measures instead what the QA of a real landmarking run misses (issue 18's
"0 points over 15 mm unflagged"): ``DIR`` is the output of ``morphable landmark`` on the
``--data`` scans (``<scan id>.mesh.csv`` and ``landmarks_qa.json``). Each point is
compared with the truth ``annotation_3d`` (the convention dlib is trained on; ``--truth
landmarks_3d`` takes the anatomical points instead, which differ on the cheek contour
of a turned head: the annotation marches its points to the outline, up to the front of
the ears); of the
points more than :data:`GROSS_MM` off, jaw (0-16) and inner (17-67) apart, it counts those
the landmark file marks off the surface (correspondence treats them as missing), those
on the surface that the QA flags as gross (farther from their model-predicted position
than :func:`~morphable.landmarks.qa.gross_thresholds`), and those on the surface that
it does not flag: the target is 0 of the last. It also counts the points that are on the
surface, off by more than the limit, and in a scan the QA flags at all (any reason).

Usage::

    .venv/bin/python benchmarks/bench_landmark_qa.py [--subjects 10] [--data DIR]
        [--seed 0] [--work /tmp/bench_landmark_qa]
    .venv/bin/python benchmarks/bench_landmark_qa.py --data DIR --detected LANDMARKS
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np

from morphable.dataset import find_scans
from morphable.geometry.closest import closest_points_on_mesh
from morphable.geometry.landmarks import Landmarks
from morphable.io.landmarks import read_mesh_csv
from morphable.landmarks.profile import chin_depth, mouth_offset
from morphable.landmarks.qa import (
    NOSE_TIP_MM,
    QA_JSON,
    VALID_COUNTS,
    ScanLandmarks,
    gross_thresholds,
    nose_tip_offset,
    qa_report,
    read_qa_report,
)
from morphable.landmarks.render import view_direction

KINDS = (
    "random", "shifted 10 mm", "upside down", "wrong count", "jaw on the ear", "mouth 12 mm high"
)  # fmt: skip
#: How far the ``mouth 12 mm high`` corruption lifts the lips (48-67), mm.
MOUTH_MM = 12.0
SHIFT_MM = 10.0
#: A detected point farther than this from the truth is a gross error (issue 18), mm.
GROSS_MM = 15.0


def record(scan_id, mesh, points: np.ndarray) -> ScanLandmarks:
    """The QA record of a mesh-landmark file holding ``points`` (mm, scan frame)."""
    if len(points) not in VALID_COUNTS:  # as `morphable landmark` treats such a file
        return ScanLandmarks(scan_id, error=f"landmark file has {len(points)} points")
    surface = closest_points_on_mesh(mesh.points, mesh.triangles, points)
    forward = view_direction(mesh)
    nose = nose_tip_offset(mesh.points, points, forward)
    mouth = chin = float("nan")  # as the landmark stage measures them: from a nose that passes
    if nose <= NOSE_TIP_MM:
        up = np.array([0.0, 1.0, 0.0])
        mouth = mouth_offset(mesh.points, points, up, forward)
        chin = chin_depth(mesh.points, points, up, forward)
    return ScanLandmarks(
        scan_id,
        mesh_landmarks=Landmarks(points, "mesh"),
        source="manual",
        surface_mm=tuple(float(v) for v in surface.distances),
        nose_tip_mm=nose,
        mouth_mm=mouth,
        chin_mm=chin,
        up=(0.0, 1.0, 0.0),
        unit="mm",
        manual=True,
    )


def corrupt(kind: str, truth: np.ndarray, mesh, rng) -> np.ndarray:
    lo, hi = truth.min(axis=0), truth.max(axis=0)
    up = np.array([0.0, 1.0, 0.0])
    if kind == "random":
        return rng.uniform(lo, hi, size=truth.shape)
    if kind == "shifted 10 mm":
        direction = rng.normal(size=3)
        return truth + SHIFT_MM * direction / np.linalg.norm(direction)
    if kind == "upside down":
        height = truth @ up
        return truth + np.outer(2 * (height.mean() - height), up)
    if kind == "wrong count":
        keep = np.sort(rng.choice(len(truth), size=int(rng.integers(5, 68)), replace=False))
        return truth[keep]
    if kind == "mouth 12 mm high":
        out = truth.copy()
        out[48:68] += MOUTH_MM * up
        surface = closest_points_on_mesh(mesh.points, mesh.triangles, out[48:68])
        out[48:68] = surface.points  # a detector's points lie on the surface
        return out
    if kind == "jaw on the ear":
        side = int(rng.choice([0, 16]))
        right = np.cross(up, view_direction(mesh))
        right /= np.linalg.norm(right)
        eye_height = truth[[36, 45]].mean(axis=0) @ up
        outward = np.sign((truth[side] - truth[27]) @ right) * right
        near = np.flatnonzero(np.abs(mesh.points @ up - eye_height) < 20.0)
        out = truth.copy()
        out[side] = mesh.points[near[int(np.argmax(mesh.points[near] @ outward))]]
        return out
    raise ValueError(kind)


def detected(data: Path, landmarks: Path, truth_key: str = "annotation_3d") -> None:
    """Print what the QA of ``morphable landmark``'s run in ``landmarks`` misses, against
    the truth ``truth_key`` of each ``.gt.npz``."""
    entries = read_qa_report(landmarks / QA_JSON)
    groups = {"jaw": np.arange(0, 17), "inner": np.arange(17, 68)}
    counts = {g: Counter() for g in groups}
    worst = []
    for entry in entries:
        if not entry.point_error_mm:
            continue  # a failed scan: no landmarks, nothing used
        found = read_mesh_csv(landmarks / f"{entry.scan_id}.mesh.csv")
        points = np.asarray(found.landmarks.points)[:68]
        truth_path = data / f"{entry.scan_id}.gt.npz"
        with np.load(truth_path) as truth:
            error = np.linalg.norm(points - truth[truth_key], axis=1)
        on = np.array([s != "off_surface" for s in found.status[:68]])
        model = np.array(entry.point_error_mm[:68], dtype=np.float64)
        gross = np.nan_to_num(model, nan=0.0) > gross_thresholds(len(model))
        for name, index in groups.items():
            bad = index[error[index] > GROSS_MM]
            c = counts[name]
            c["points"] += len(index)
            c["over"] += len(bad)
            c["off surface"] += int((~on[bad]).sum())
            c["flagged gross"] += int((on[bad] & gross[bad]).sum())
            c["unflagged"] += int((on[bad] & ~gross[bad]).sum())
            c["in a flagged scan"] += int(on[bad].sum()) if entry.flagged else 0
        worst.append((int((on & (error > GROSS_MM) & ~gross).sum()), entry.scan_id))
    n = sum(1 for e in entries if e.point_error_mm)
    print(f"{n} landmarked scans under {landmarks} (truth: {truth_key} under {data})")
    print(f"points over {GROSS_MM:.0f} mm from the truth, and what the landmark files and QA say:")
    for name, c in counts.items():
        print(
            f"  {name:5s}: {c['over']} of {c['points']} over; {c['off surface']} marked off the "
            f"surface (missing downstream), {c['flagged gross']} on it and flagged gross, "
            f"**{c['unflagged']} on it and unflagged** (target 0); "
            f"{c['in a flagged scan']} on it in a scan the QA flags"
        )
    print("scans with the most unflagged gross points:",
          ", ".join(f"{sid} {k}" for k, sid in sorted(worst, reverse=True)[:5] if k))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=10)
    parser.add_argument("--data", type=Path, help="a `morphable synth` folder (default: made)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=Path("/tmp/bench_landmark_qa"))
    parser.add_argument("--detected", type=Path, metavar="LANDMARKS",
                        help="measure the QA of this `morphable landmark` output on --data")
    parser.add_argument("--truth", choices=("annotation_3d", "landmarks_3d"),
                        default="annotation_3d",
                        help="with --detected: the iBUG annotation (outline points on the "
                        "visible outline) or the anatomical points")
    args = parser.parse_args()
    if args.detected is not None:
        if args.data is None:
            parser.error("--detected needs --data (the synthetic scans and their truth)")
        detected(args.data, args.detected, args.truth)
        return
    data = args.data
    if data is None:
        from morphable.synth import synthesise_dataset

        data = args.work / "scans"
        if not data.is_dir():
            synthesise_dataset(data, subjects=args.subjects,
                               emotions=("neutral", "happy", "sad"), seed=args.seed)
    rng = np.random.default_rng(args.seed)
    scans = list(find_scans(data))
    meshes, truths, clean = {}, {}, {}
    for scan in scans:
        mesh = scan.load()
        truth = np.load(scan.path.with_name(scan.path.stem + ".gt.npz"))["annotation_3d"]
        meshes[scan.id], truths[scan.id] = mesh, truth
        clean[scan.id] = record(scan.id, mesh, truth)
    report = qa_report(list(clean.values()))
    flagged = [e for e in report if e.flagged]
    print(f"{len(scans)} scans under {data}")
    print(f"clean: {len(flagged)} of {len(report)} flagged "
          f"({100 * len(flagged) / len(report):.1f} %, target <= 10 %)")
    for e in flagged:
        print(f"  {e.scan_id}: {'; '.join(e.reasons)}")
    caught, total = Counter(), Counter()
    missed = []
    for scan in scans:
        others = [r for sid, r in clean.items() if sid != scan.id]
        for kind in KINDS:
            points = corrupt(kind, truths[scan.id], meshes[scan.id], rng)
            bad = record(scan.id, meshes[scan.id], points)
            entry = next(e for e in qa_report(others + [bad]) if e.scan_id == scan.id)
            total[kind] += 1
            caught[kind] += entry.flagged
            if not entry.flagged:
                missed.append(f"{scan.id} {kind}")
    for kind in KINDS:
        print(f"  {kind}: {caught[kind]}/{total[kind]} caught")
    issue = KINDS[:5]  # issue 18's five kinds; the target is stated over them
    n, c = sum(total[k] for k in issue), sum(caught[k] for k in issue)
    print(f"corrupted (issue 18's five kinds): {c}/{n} caught ({100 * c / n:.1f} %,"
          " target >= 95 %)")
    n, c = sum(total.values()), sum(caught.values())
    print(f"corrupted (all {len(KINDS)} kinds): {c}/{n} caught ({100 * c / n:.1f} %)")
    for line in missed:
        print(f"  missed: {line}")


if __name__ == "__main__":
    main()

"""Landmarks as an annotator gives them: snapping tolerance, and correspondence (issue 17).

From a ``morphable synth`` dataset ``DATA`` this writes, under ``OUT/scans``, the same
scans with **holes** over the eyes and in the lip gap (the triangles whose texture-space
centroid lies inside, or within ``--hole-margin`` pixels of, the polygon of the true eye
points 36-41 / 42-47 and inner-lip points 60-67: the eye and inner-lip landmarks then sit
on or just inside a hole's rim, as on a real scanner's mesh) unless ``--no-holes``, and
beside each scan ``<id>.annot.pts``: annotator-style 2D landmarks, the true texture
points plus Gaussian noise of ``--noise`` pixels (per axis). Vertices are kept (only
triangles are removed), so the ground truth stays valid; ``OUT/truth/<id>.csv`` holds
the true 3D landmarks.

Then it prints:

1. **Snapping error against distance.** Each eye and inner-lip annotation is mapped with
   no tolerance (always snapped), and its 3D error against the true 3D landmark is
   binned by its texture distance from the textured surface (0: on the surface), for
   annotation noise of 2, 4 and 6 px (the larger noises only populate the far bins).
2. **Correspondence** (``--run``): ``correspond`` with the true 3D landmarks, with the
   noise-free true texture points (``.gt.pts``) and with the annotations at the default
   snapping tolerance and at 0; scans registered and the correspondence error (mean,
   p95) of each, and the ratio to the 3D-landmark run.

Usage::

    morphable synth DATA --subjects 10 --seed 3
    NUMBA_NUM_THREADS=1 python benchmarks/bench_landmark_input.py DATA OUT --run
"""

from __future__ import annotations

import argparse
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from morphable.dataset import find_scans
from morphable.evaluate.correspondence import evaluate_correspondence
from morphable.geometry import Landmarks
from morphable.io import write_mesh
from morphable.io.landmarks import write_landmarks
from morphable.landmarks.texture_to_mesh import SNAP_TOLERANCE_PX, texture_to_mesh
from morphable.pipeline.correspond import CorrespondConfig, correspond_dataset
from morphable.synth import write_truth_landmarks

#: Landmarks that lie on a hole's rim here: both eyes and the inner lips (iBUG 68).
RIM_POINTS = np.r_[36:48, 60:68]
HOLES = (np.arange(36, 42), np.arange(42, 48), np.arange(60, 68))
#: Distance bins, texture pixels (0 alone: on the surface).
BINS = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 10.0, np.inf)
#: Displacements of the controlled sweep, texture pixels.
SWEEP = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0)


def _inside(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(n,) bool: even-odd rule."""
    x, y = points[:, 0], points[:, 1]
    inside = np.zeros(len(points), bool)
    for (x0, y0), (x1, y1) in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        crosses = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (x < at)
    return inside


def _distance_to_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    best = np.full(len(points), np.inf)
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        e = b - a
        t = np.clip(((points - a) @ e) / max(float(e @ e), 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * e), axis=1))
    return best


def cut_holes(mesh, landmarks_2d: np.ndarray, margin: float):
    """The mesh without the triangles over the eyes and the lip gap (texture space)."""
    from morphable.geometry.conventions import uv_to_pixel

    height, width = mesh.texture.shape[:2]
    centroids = uv_to_pixel(mesh.corner_uv, width, height).mean(axis=1)
    drop = np.zeros(len(centroids), bool)
    for index in HOLES:
        polygon = landmarks_2d[index]
        drop |= _inside(centroids, polygon) | (_distance_to_polygon(centroids, polygon) < margin)
    return replace(
        mesh,
        triangles=mesh.triangles[~drop],
        triangles_uv=None if mesh.triangles_uv is None else mesh.triangles_uv[~drop],
    )


def prepare(data: Path, out: Path, *, noise: float, margin: float, holes: bool, seed: int):
    """Write the holed scans, their annotations and the 3D truth; return the dataset.

    An ``OUT`` already prepared (``OUT/truth`` exists) is reused as it is.
    """
    scans = out / "scans"
    if (out / "truth").is_dir():
        return find_scans(scans)
    dataset = find_scans(data)
    rng = np.random.default_rng(seed)
    for name in ("prior.npz", "manifest.csv", "synth.json"):
        if (data / name).is_file():
            scans.mkdir(parents=True, exist_ok=True)
            shutil.copy(data / name, scans / name)
    for scan in dataset:
        rel = scan.path.relative_to(data)
        target = scans / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        gt = scan.path.with_name(scan.path.stem + ".gt.npz")
        for suffix in (".gt.npz", ".gt.pts"):  # the truth, and its noise-free 2D points
            shutil.copy(scan.path.with_name(scan.path.stem + suffix), target.with_name(
                target.stem + suffix))
        with np.load(gt) as truth:
            landmarks_2d = np.array(truth["landmarks_2d"])
        mesh = scan.load()
        if holes:
            mesh = cut_holes(mesh, landmarks_2d, margin)
        write_mesh(target.with_suffix(".obj"), mesh)
        clicks = landmarks_2d + rng.normal(scale=noise, size=landmarks_2d.shape)
        write_landmarks(target.with_name(target.stem + ".annot.pts"), Landmarks(clicks))
    holed = find_scans(scans)
    write_truth_landmarks(holed, out / "truth")
    return holed


def snapping_table(dataset, *, seed: int) -> None:
    """Print the 3D error of snapped rim annotations against their texture distance."""
    rows = {}
    sweep: dict[float, tuple[list, list, list]] = {}
    scale = []
    for scan in dataset:
        mesh = scan.load()
        with np.load(scan.path.with_name(scan.path.stem + ".gt.npz")) as truth:
            true_2d, true_3d = np.array(truth["landmarks_2d"]), np.array(truth["landmarks_3d"])
        rng = np.random.default_rng([seed, len(scale)])
        for noise in (2.0, 4.0, 6.0):
            clicks = true_2d + rng.normal(scale=noise, size=true_2d.shape)
            mapped = texture_to_mesh(mesh, Landmarks(clicks), snap_tolerance_px=np.inf)
            error = np.linalg.norm(mapped.landmarks.points - true_3d, axis=1)[RIM_POINTS]
            distance = mapped.distance_px[RIM_POINTS]
            for d, e in zip(distance, error, strict=True):
                k = 0 if d == 0.0 else int(np.searchsorted(BINS, d, side="left"))
                rows.setdefault((noise, k), []).append(e)
        angle = rng.uniform(0, 2 * np.pi, size=len(true_2d))
        direction = np.column_stack([np.cos(angle), np.sin(angle)])
        for d in SWEEP:
            mapped = texture_to_mesh(
                mesh, Landmarks(true_2d + d * direction), snap_tolerance_px=np.inf
            )
            error = np.linalg.norm(mapped.landmarks.points - true_3d, axis=1)
            on, off, gap = sweep.setdefault(d, ([], [], []))
            surface = mapped.distance_px == 0.0
            on.extend(error[surface])
            off.extend(error[~surface])
            gap.extend(mapped.distance_px[~surface])
        # mm per texture pixel on the face: 3D over texture edge lengths
        from morphable.geometry.conventions import uv_to_pixel

        height, width = mesh.texture.shape[:2]
        px = uv_to_pixel(mesh.corner_uv, width, height)
        xyz = mesh.points[mesh.triangles]
        scale.append(
            np.median(
                np.linalg.norm(xyz[:, 1] - xyz[:, 0], axis=1)
                / np.maximum(np.linalg.norm(px[:, 1] - px[:, 0], axis=1), 1e-9)
            )
        )
    print(f"median mm per texture pixel: {np.median(scale):.3f}")
    print("every landmark, moved exactly D px from its true texture point (random direction):")
    print("3D error (mm) vs the true 3D landmark, on the surface / off it and snapped")
    print(f"{'D px':>5} {'n on':>5} {'on mean':>8} {'on p95':>7} {'n off':>6} {'off dist':>9}"
          f" {'snap mean':>10} {'snap p95':>9}")
    for d, (on, off, gap) in sorted(sweep.items()):
        on, off = np.asarray(on), np.asarray(off)
        cells = [f"{d:5g}", f"{len(on):5d}"]
        cells += [f"{on.mean():8.2f}", f"{np.percentile(on, 95):7.2f}"] if len(on) else ["", ""]
        cells += [f"{len(off):6d}"]
        if len(off):
            cells += [f"{np.mean(gap):9.2f}", f"{off.mean():10.2f}",
                      f"{np.percentile(off, 95):9.2f}"]
        print(" ".join(cells))
    print("eye and inner-lip annotations, 3D error (mm) of the snapped point vs the truth")
    print(f"{'noise px':>8} {'distance px':>12} {'n':>5} {'mean':>6} {'p95':>6}")
    for (noise, k), errors in sorted(rows.items()):
        label = "0 (on)" if k == 0 else f"({BINS[k - 1]:g}, {BINS[k]:g}]"
        errors = np.asarray(errors)
        print(f"{noise:8.0f} {label:>12} {len(errors):5d} {errors.mean():6.2f} "
              f"{np.percentile(errors, 95):6.2f}")


def correspondence(dataset, scans: Path, out: Path, grid_step: float) -> None:
    """Print registered scans and correspondence error: 3D truth vs annotations."""
    base = CorrespondConfig(grid_step=grid_step, texture_width=128, refine="none")
    runs = {
        "3D true landmarks": replace(base, landmarks_dir=out / "truth", landmark_suffix=".csv"),
        "2D true points (.gt.pts)": replace(base, landmark_suffix=".gt.pts"),
        f"2D annotations, snap {SNAP_TOLERANCE_PX:g} px": replace(
            base, landmark_suffix=".annot.pts"
        ),
        "2D annotations, snap 0 px": replace(
            base, landmark_suffix=".annot.pts", snap_tolerance_px=0.0
        ),
    }
    reference = None
    for name, config in runs.items():
        run = out / ("run-" + "".join(c if c.isalnum() else "-" for c in name))
        try:
            result = correspond_dataset(dataset, run, config)
        except Exception as error:  # noqa: BLE001 - a benchmark reports every outcome
            print(f"{name}: failed: {error}")
            continue
        evaluation = evaluate_correspondence(run, scans)
        c = evaluation.correspondence
        reference = reference or c.mean
        print(
            f"{name:32} registered {len(result.registered):3d} of {len(dataset):3d}  "
            f"error mean {c.mean:.3f} mm p95 {c.p95:.3f} mm  x{c.mean / reference:.3f}"
        )
        for scan_id, reason in sorted(result.failed.items())[:5]:
            print(f"    failed {scan_id}: {reason}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("data", type=Path, help="a `morphable synth` dataset")
    parser.add_argument("out", type=Path, help="scratch folder for the holed scans and runs")
    parser.add_argument("--noise", type=float, default=2.0, help="annotation noise, px")
    parser.add_argument("--hole-margin", type=float, default=1.0, help="px beyond the contours")
    parser.add_argument("--no-holes", action="store_true", help="keep the scans as they are")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--grid-step", type=float, default=1.0, help="reference grid, mm")
    parser.add_argument("--run", action="store_true", help="also run the correspondence")
    args = parser.parse_args()
    dataset = prepare(
        args.data,
        args.out,
        noise=args.noise,
        margin=args.hole_margin,
        holes=not args.no_holes,
        seed=args.seed,
    )
    print(f"{len(dataset)} scans under {args.out / 'scans'}")
    snapping_table(dataset, seed=args.seed)
    if args.run:
        correspondence(dataset, args.out / "scans", args.out, args.grid_step)


if __name__ == "__main__":
    main()

"""Automatic landmarking on synthetic scans with ground truth (issue 3 targets).

Measures, per prior (the built-in procedural prior and, where
``../shared/data/ict-facekit/ict_face_model.npz`` exists, the ICT-FaceKit prior):

* detection rate of :func:`morphable.landmarks.run.landmark_mesh` (texture first, frontal
  render fallback) — target >= 98 %;
* normalised mean error (NME) of the automatic 68 texture points against the
  ground-truth ``.gt.npz`` ``annotation_2d`` (the points where an iBUG / 300-W annotator
  marks them: the anatomical ``landmarks_2d`` except the jaw contour 0-16, which lies on
  the visible face outline; data written before that key existed fall back to
  ``landmarks_2d``): mean point distance over the visible points divided by the distance
  between the outer eye corners 36 and 45 — targets <= 0.05 for near-frontal scans
  (|yaw| < 10 deg) and <= 0.08 over all poses; also per iBUG group;
* 3D error (mm) of both texture-to-mesh mappings fed the ground-truth 2D points, against
  the ground-truth 3D points under them (``annotation_3d``; visible points) — target
  <= 0.3 mm mean for ``barycentric``. Reported over all visible points, and separately
  for those with scanned surface under them (the rest fall in holes of the scan: the
  face outline itself, where the scanner sees the surface at a grazing angle, and blob
  holes), with the counts, and how far the scan's surface is from the truth of the
  latter (a lower bound for any mapping onto the scan); and, for comparison, for the
  anatomical ``landmarks_2d`` -> ``landmarks_3d``.

Usage::

    .venv/bin/python benchmarks/bench_landmarks.py [--subjects 10] [--emotions neutral,happy,sad]
        [--seed 0] [--work /tmp/bench_landmarks]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from morphable.dataset import find_scans
from morphable.geometry.closest import closest_points_on_mesh
from morphable.geometry.landmarks import Landmarks
from morphable.landmarks.detect import default_landmarker
from morphable.landmarks.run import landmark_mesh
from morphable.landmarks.texture_to_mesh import texture_to_mesh
from morphable.synth.generate import synthesise_dataset

ICT = Path(__file__).resolve().parents[2] / "shared" / "data" / "ict-facekit" / "ict_face_model.npz"
NEAR_FRONTAL_DEG = 10.0
TARGETS = {"detection": 0.98, "nme_frontal": 0.05, "nme_all": 0.08, "bary_mm": 0.3}
GROUPS = {
    "jaw": range(0, 17),
    "brows": range(17, 27),
    "nose": range(27, 36),
    "eyes": range(36, 48),
    "mouth": range(48, 68),
}


def evaluate(root: Path) -> dict:
    dataset = find_scans(root)
    landmarker = default_landmarker()
    rows = []
    for scan in dataset:
        truth = np.load(scan.path.with_name(scan.path.stem + ".gt.npz"))
        mesh = scan.load()
        if "annotation_2d" in truth:
            visible = truth["annotation_visible"].astype(bool)
            gt2d, gt3d = truth["annotation_2d"], truth["annotation_3d"]
        else:
            visible = truth["landmarks_visible"].astype(bool)
            gt2d, gt3d = truth["landmarks_2d"], truth["landmarks_3d"]
        anatomical = (
            truth["landmarks_2d"],
            truth["landmarks_3d"],
            truth["landmarks_visible"].astype(bool),
        )
        yaw = float(truth["euler_deg"][1])
        start = time.perf_counter()
        result = landmark_mesh(mesh, landmarker=landmarker)
        seconds = time.perf_counter() - start
        nme = np.nan
        groups = {g: np.full(len(ix), np.nan) for g, ix in GROUPS.items()}
        if result.texture_landmarks is not None:
            iod = np.linalg.norm(gt2d[36] - gt2d[45])
            err = np.linalg.norm(result.texture_landmarks.points - gt2d, axis=1) / iod
            nme = float(err[visible].mean())
            err[~visible] = np.nan
            groups = {g: err[list(ix)] for g, ix in GROUPS.items()}
        mapped = {}
        for method in ("barycentric", "nearest"):
            m = texture_to_mesh(mesh, Landmarks(gt2d), method=method)
            mapped[method] = np.linalg.norm(m.landmarks.points - gt3d, axis=1)[visible]
            mapped[method + "_off"] = int(m.off_surface[visible].sum())
            if method == "barycentric":
                on = ~m.off_surface[visible]
                mapped["bary_on"] = mapped[method][on]
                # how far the scan's surface is from the truth of the points it has
                # no surface under: a lower bound for any mapping onto the scan
                off_truth = gt3d[visible][~on]
                mapped["floor_off"] = (
                    closest_points_on_mesh(mesh.points, mesh.triangles, off_truth).distances
                    if len(off_truth)
                    else np.zeros(0)
                )
                # Interior points: not the jaw outline (17-67), on the surface.
                mapped["bary_inner"] = mapped[method][on & (np.flatnonzero(visible) >= 17)]
        a2d, a3d, avis = anatomical
        m = texture_to_mesh(mesh, Landmarks(a2d), method="barycentric")
        err3 = np.linalg.norm(m.landmarks.points - a3d, axis=1)
        mapped["anat"] = err3[avis]
        mapped["anat_on"] = err3[avis & ~m.off_surface]
        rows.append(
            dict(
                id=scan.id,
                yaw=yaw,
                found=result.mesh_landmarks is not None,
                source=result.source,
                nme=nme,
                groups=groups,
                seconds=seconds,
                **mapped,
            )
        )
    return rows


def summarise(name: str, rows: list[dict]) -> dict:
    found = np.array([r["found"] for r in rows])
    frontal = np.array([abs(r["yaw"]) < NEAR_FRONTAL_DEG for r in rows])
    nme = np.array([r["nme"] for r in rows])
    sources = [r["source"] for r in rows if r["found"]]
    bary = np.concatenate([r["barycentric"] for r in rows])
    near = np.concatenate([r["nearest"] for r in rows])
    out = {
        "detection": found.mean(),
        "nme_frontal": np.nanmean(nme[frontal & found]) if (frontal & found).any() else np.nan,
        "nme_all": np.nanmean(nme[found]) if found.any() else np.nan,
        "bary_mm": bary.mean(),
    }
    print(f"\n== {name}: {len(rows)} scans ({frontal.sum()} near-frontal |yaw| < 10 deg)")
    print(
        f"detection rate        {out['detection']:.3f}  (target >= {TARGETS['detection']})"
        f"  sources: texture {sources.count('texture')}, render {sources.count('render')}"
    )
    print(
        f"NME near-frontal      {out['nme_frontal']:.4f}  (target <= {TARGETS['nme_frontal']})"
        f"  median {np.nanmedian(nme[frontal]) if frontal.any() else np.nan:.4f}"
    )
    print(
        f"NME all poses         {out['nme_all']:.4f}  (target <= {TARGETS['nme_all']})"
        f"  median {np.nanmedian(nme):.4f}  worst {np.nanmax(nme):.4f}"
    )
    per_group = {g: np.concatenate([r["groups"][g] for r in rows if r["found"]]) for g in GROUPS}
    print(
        "NME by group (all)    "
        + ", ".join(f"{g} {np.nanmean(v):.4f}" for g, v in per_group.items())
    )
    print(
        f"3D error barycentric  mean {bary.mean():.3f} mm over all {len(bary)} visible points,"
        f" median {np.median(bary):.3f}, p95 {np.percentile(bary, 95):.3f}"
        f"  (target mean <= {TARGETS['bary_mm']})"
    )
    on = np.concatenate([r["bary_on"] for r in rows])
    inner = np.concatenate([r["bary_inner"] for r in rows])
    off = sum(r["barycentric_off"] for r in rows)
    print(
        f"  {len(on)} with scanned surface under them: mean {on.mean():.3f} mm;"
        f" {off} without (in a hole of the scan: outline, grazing, blobs);"
        f" interior points 17-67 on the surface: mean {inner.mean():.3f} mm,"
        f" median {np.median(inner):.3f} ({len(inner)} pts)"
    )
    floor = np.concatenate([r["floor_off"] for r in rows])
    if len(floor):
        print(
            f"  the {len(floor)} without: the scan's surface is {floor.mean():.3f} mm from"
            f" their truth on average (no mapping onto the scan can do better), median"
            f" {np.median(floor):.3f}"
        )
    anat = np.concatenate([r["anat"] for r in rows])
    anat_on = np.concatenate([r["anat_on"] for r in rows])
    print(
        f"  anatomical truth (landmarks_2d -> landmarks_3d): mean {anat.mean():.3f} mm"
        f" ({len(anat)} pts), on the surface {anat_on.mean():.3f} mm ({len(anat_on)} pts)"
    )
    print(
        f"3D error nearest      mean {near.mean():.3f} mm, median {np.median(near):.3f},"
        f" p95 {np.percentile(near, 95):.3f}"
    )
    print(f"time per scan (detect + map)  {np.mean([r['seconds'] for r in rows]):.2f} s")
    verdict = [
        k for k, v in out.items() if not (v >= TARGETS[k] if k == "detection" else v <= TARGETS[k])
    ]
    print("targets missed: " + (", ".join(verdict) if verdict else "none"))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=10)
    parser.add_argument("--emotions", default="neutral,happy,sad")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=Path("/tmp/bench_landmarks"))
    parser.add_argument("--verbose", action="store_true", help="print every scan")
    args = parser.parse_args()
    emotions = tuple(args.emotions.split(","))
    priors = [("procedural", "procedural")]
    if ICT.is_file():
        priors.append(("ict", str(ICT)))
    else:
        print(f"(ICT prior skipped: {ICT} not found)")
    for name, prior in priors:
        root = args.work / f"{name}-s{args.subjects}-seed{args.seed}-{'-'.join(emotions)}"
        if not (root / "manifest.csv").is_file():
            start = time.perf_counter()
            synthesise_dataset(
                root, subjects=args.subjects, emotions=emotions, seed=args.seed, prior=prior
            )
            print(f"synthesised {root} in {time.perf_counter() - start:.0f} s")
        rows = evaluate(root)
        if args.verbose:
            for r in rows:
                print(
                    f"  {r['id']:<22} yaw {r['yaw']:6.1f}  {r['source'] or 'FAILED':<8}"
                    f" NME {r['nme']:.4f}  bary {r['barycentric'].mean():.3f} mm"
                    f"  nearest {r['nearest'].mean():.3f} mm"
                )
        summarise(name, rows)


if __name__ == "__main__":
    main()

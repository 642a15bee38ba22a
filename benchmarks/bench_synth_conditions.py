"""What a hard synthetic set holds: the conditions per scan, read back from the truth files.

For each ``morphable synth --conditions hard`` folder given: scans, vertices per scan and
their share on the face / hair and shoulders / flying pixels (``.gt.npz`` ``source``),
expressive scans with an opened mouth (the mouth-opening mode at its open intensity) and
scans with a lip gap, the annotator's points off the textured surface per scan, the share
of those within 3 texture pixels of it and how many of them are eye or inner-lip points,
and the population's width / height and asymmetry (``face_proportions`` of the true
landmarks, canonical frame). The figures of ``docs/synthetic-data.md`` come from it.

Usage::

    .venv/bin/python benchmarks/bench_synth_conditions.py DATASET [DATASET ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from morphable.synth.conditions import MOUTH_OPENING
from morphable.synth.varied import face_proportions

_RIMS = np.r_[36:48, 60:68]  # eye corners and lids, inner lips
_NEAR_PX = 3.0


def _scan_row(path: Path) -> dict:
    with np.load(path) as gt:
        if "source" not in gt:
            raise SystemExit(f"{path}: not a hard set (no 'source' array)")
        source, on = gt["source"], gt["annotator_on_surface"]
        offset = gt["annotator_offset_px"]
        canonical = (gt["landmarks_3d"] - gt["translation"]) @ gt["rotation"]
        opened = any(
            float(v) >= MOUTH_OPENING[str(n)][0]
            for n, v in zip(gt["expression_names"], gt["expression"], strict=True)
            if str(n) in MOUTH_OPENING
        )
        return {
            "expressive": str(gt["emotion"]) != "neutral",
            "opened": opened,
            "gap": bool(gt["absent_triangles"].any()),
            "vertices": len(source),
            "shares": np.bincount(source, minlength=3) / len(source),
            "flying": int((source == 2).sum()),
            "off": int((~on).sum()),
            "near": int(((~on) & (offset <= _NEAR_PX)).sum()),
            "rims_off": int((~on)[_RIMS].sum()),
            "proportions": face_proportions(canonical),
        }


def summarise(folder: Path) -> str:
    rows = [_scan_row(p) for p in sorted(folder.rglob("*.gt.npz"))]
    if not rows:
        raise SystemExit(f"{folder}: no .gt.npz files")
    expressive = [r for r in rows if r["expressive"]]
    shares = np.mean([r["shares"] for r in rows], axis=0)
    off = np.array([r["off"] for r in rows])
    proportions = np.array([r["proportions"] for r in rows])
    return "\n".join(
        [
            f"{folder.name}: {len(rows)} scans, {np.mean([r['vertices'] for r in rows]):.0f}"
            f" vertices per scan: face {shares[0]:.0%}, hair and shoulders {shares[1]:.0%},"
            f" flying {np.mean([r['flying'] for r in rows]):.0f}",
            f"  open mouths {sum(r['opened'] for r in expressive)} of {len(expressive)}"
            f" expressive scans; a lip gap in {sum(r['gap'] for r in rows)} of {len(rows)}",
            f"  annotator points off the surface per scan {off.min()}-{off.max()}"
            f" (mean {off.mean():.1f}), {sum(r['near'] for r in rows) / max(off.sum(), 1):.0%}"
            f" of them within {_NEAR_PX:.0f} px; eye and inner-lip points off"
            f" {np.mean([r['rims_off'] for r in rows]):.1f} per scan",
            f"  width / height {proportions[:, 0].min():.2f}-{proportions[:, 0].max():.2f},"
            f" asymmetry mean {proportions[:, 1].mean():.1f} mm"
            f" (max {proportions[:, 1].max():.1f})",
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="+", type=Path)
    for folder in parser.parse_args().datasets:
        print(summarise(folder))


if __name__ == "__main__":
    main()

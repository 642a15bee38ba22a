"""The scan's midline profile (issue 18): its lip line and chin against the truth, and a
detector's mouth and chin against them.

On ``morphable synth`` scans (``<scan>.gt.npz`` ``annotation_3d``: the true iBUG points,
mm, scan frame) and a ``morphable landmark`` output folder of the same scans (each scan's
``frame.json`` gives the frame the landmark stage estimated; its ``.mesh.csv`` the
detected points), per scan:

* **the lip line found**: :func:`morphable.landmarks.profile.mouth_offset` of the *true*
  points, i.e. how far the truth's lip line (inner-lip midpoints 62, 66) lies from the
  one the scan's midline profile shows, in the frame the stage estimated: the error of
  the profile itself (NaN when it finds no confirmed lip line);
* **the detector's mouth**: its true vertical error (its lip line minus the truth's,
  along the face's up) and what the profile measures of it (``mouth_offset`` of the
  detected points, computed as the stage does: only when the nose tip passes its test).
  For a folder written by the current landmark stage the moved mouths are already on the
  lip line, so pass the folder of a run without the move (an earlier commit) to see the
  detector's own error; the script also counts the moves each ``frame.json`` records.

* **the chin**: how far the true chin point (iBUG 8) lies behind the front of the scan's
  chin (:func:`~morphable.landmarks.profile.chin_depth`), how far the detector's lies,
  split by whether it is within :data:`GROSS_MM` of the truth, so the separation at
  :data:`~morphable.landmarks.qa.CHIN_NECK_MM` shows; and how far the scan's menton
  (:func:`~morphable.landmarks.profile.menton`, the stand-in for a chin on the neck)
  is from the true chin point.

Printed: the found rate and the error (mean, p95, max) of the lip line, the detector's
vertical error and how closely the profile measures it, how many scans a move at
:data:`~morphable.landmarks.run.MOUTH_MOVE_MM` would touch and get right; then the
chin's figures.

Usage::

    .venv/bin/python benchmarks/bench_midline_profile.py DATA LANDMARKS
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from morphable.dataset import find_scans
from morphable.io.landmarks import read_mesh_csv
from morphable.landmarks.profile import midline_frame, read_midline
from morphable.landmarks.qa import CHIN_NECK_MM, NOSE_TIP_MM, nose_tip_offset
from morphable.landmarks.run import MOUTH_MOVE_MM

INNER_LIPS = [62, 66]
#: A measured offset within this of the true error is a right measurement, mm.
RIGHT_MM = 3.0
#: A detected chin point farther than this from the truth is a gross error, mm.
GROSS_MM = 15.0


def _summary(values: np.ndarray) -> str:
    v = np.abs(values[np.isfinite(values)])
    if not len(v):
        return "none"
    return f"mean {v.mean():.2f} / p95 {np.percentile(v, 95):.2f} / max {v.max():.2f} mm"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path, help="morphable synth folder")
    parser.add_argument("landmarks", type=Path, help="morphable landmark --out folder")
    args = parser.parse_args()
    found, true_error, measured, moves = [], [], [], []
    chin_truth, chin_detected, chin_error, menton_error = [], [], [], []
    for scan in find_scans(args.data):
        frame_path = args.landmarks / f"{scan.id}.frame.json"
        mesh_path = args.landmarks / f"{scan.id}.mesh.csv"
        if not frame_path.is_file() or not mesh_path.is_file():
            continue
        record = json.loads(frame_path.read_text())
        frame = record["frame"]
        if record.get("mouth_note"):
            moves.append(scan.id)
        up, forward = np.asarray(frame["up"]), np.asarray(frame["forward"])
        points = scan.load().points * float(frame.get("scale_to_mm", 1.0))
        with np.load(scan.path.with_name(scan.path.stem + ".gt.npz")) as gt:
            truth = gt["annotation_3d"]
        detected = np.asarray(read_mesh_csv(mesh_path).landmarks.points)
        # one reading per landmark set: it depends on their nose and eye corners only
        true_reading = read_midline(points, truth, up, forward)
        found.append(true_reading.mouth_offset(truth))
        if len(detected) < 68:
            continue
        face_up = midline_frame(detected, up, forward)[0]
        lips = (detected[INNER_LIPS].mean(axis=0) - truth[INNER_LIPS].mean(axis=0)) @ face_up
        true_error.append(float(lips))
        nose_ok = nose_tip_offset(points, detected, forward) <= NOSE_TIP_MM
        reading = read_midline(points, detected, up, forward) if nose_ok else None
        measured.append(np.nan if reading is None else reading.mouth_offset(detected))
        chin_truth.append(true_reading.chin_depth(truth))
        chin_detected.append(np.nan if reading is None else reading.chin_depth(detected))
        chin_error.append(float(np.linalg.norm(detected[8] - truth[8])))
        end = true_reading.menton
        menton_error.append(np.nan if end is None else float(np.linalg.norm(end - truth[8])))
    found, true_error, measured = map(np.asarray, (found, true_error, measured))
    n = len(found)
    print(f"{n} scans under {args.data}, landmarks and frames from {args.landmarks}")
    print(f"lip line found (confirmed) on {int(np.isfinite(found).sum())} of {n}; "
          f"its distance from the truth's: {_summary(found)}")
    print(f"detector's vertical mouth error (truth): {_summary(true_error)}")
    both = np.isfinite(measured)
    print(f"measured by the profile on {int(both.sum())} of {len(measured)} scans "
          f"(nose tip passing); measured minus true: {_summary(measured - true_error)}")
    move = both & (np.abs(measured) > MOUTH_MOVE_MM)
    right = move & (np.abs(measured - true_error) <= RIGHT_MM)
    need = np.abs(true_error) > MOUTH_MOVE_MM
    print(f"a move at {MOUTH_MOVE_MM:g} mm: {int(move.sum())} scans, {int(right.sum())} of them "
          f"measured within {RIGHT_MM:g} mm; scans truly > {MOUTH_MOVE_MM:g} mm off: "
          f"{int(need.sum())}")
    print(f"moves recorded in the folder's frame.json files: {len(moves)}")
    chin_truth, chin_detected, chin_error, menton_error = map(
        np.asarray, (chin_truth, chin_detected, chin_error, menton_error)
    )
    good, bad = chin_error <= GROSS_MM, chin_error > GROSS_MM
    print(f"chin point behind the chin's front: truth {_summary(chin_truth)}; detected, within "
          f"{GROSS_MM:g} mm of the truth ({int(good.sum())}): {_summary(chin_detected[good])}")
    caught = bad & (chin_detected > CHIN_NECK_MM)
    false = good & (chin_detected > CHIN_NECK_MM)
    print(f"detected chins over {GROSS_MM:g} mm off: {int(bad.sum())}, of them more than "
          f"{CHIN_NECK_MM:g} mm behind (on the neck): {int(caught.sum())}; good ones that far "
          f"behind: {int(false.sum())}; truth that far behind: "
          f"{int((chin_truth > CHIN_NECK_MM).sum())}")
    print(f"the scan's menton from the true chin point: {_summary(menton_error)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

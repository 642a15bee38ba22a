"""Identity and expression apart (issue 19) on faces as the pipeline registers them.

``bench_expression.py``'s figures (held-out reconstruction, ours against the mixed model at
``T`` = 10 / 20 / 40 components with the whole-span figure and the known-expression bound;
identity consistency; principal angles to the true offsets' leading directions; emotion
from expression, leaving each subject out) computed by its
:func:`bench_expression.evaluate` on the registered faces of a ``morphable correspond``
output folder instead of on faces in the prior's own topology:

* **models** are built, as ``morphable build`` builds them, from the registered faces in
  the aligned frame of the correspondence
  (:func:`~morphable.model.training.load_training_set`: ``to_aligned`` of each
  ``registered/<id>.ply``), tangent-space, on the reference topology;
* **errors** are scored, given ``--truth DATA`` (the ``morphable synth`` folder), against
  the **true surface in correspondence**: each reference vertex's true point on each scan
  (:func:`~morphable.evaluate.correspondence.true_surface_in_correspondence`, the truth
  ``morphable evaluate correspondence`` measures the correspondence error against),
  mapped into the aligned frame by the scan's own ``to_aligned``. The registration error
  thus plays the part of ``bench_expression.py``'s added noise (no noise is added here).
  Without ``--truth`` the errors are against the registrations themselves (printed as
  such), and the true-offset subspace figure is against the registrations' offsets.

Only subjects with exactly one registered neutral face and at least one other go in (the
benchmark's bound and identity figures need the subject's neutral); the others are
listed and left out.

Making the registered faces (the figures in docs/expression.md)::

    morphable synth DATA --subjects 30 --prior varied        # or --prior ICT.npz
    morphable correspond DATA -o CORR --landmark-suffix .gt.pts          # true landmarks
    morphable landmark DATA --out LM                                     # or dlib's ...
    morphable correspond DATA -o CORR --landmarks LM --landmark-suffix .pts

Usage: ``python benchmarks/bench_expression_pipeline.py CORR [--truth DATA]
[--align none|rigid|similarity]``; exits 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_expression import add_align_argument, evaluate, verdict  # noqa: E402

from morphable.correspond.folder import CorrespondFolder, read_registered  # noqa: E402
from morphable.evaluate.correspondence import true_surface_in_correspondence  # noqa: E402
from morphable.model.training import load_training_set  # noqa: E402


def usable(subjects, emotions) -> tuple[np.ndarray, dict[str, str]]:
    """Indices of the faces whose subject has exactly one neutral face and another one,
    and the subjects left out with the reason."""
    subjects, emotions = np.asarray(subjects), np.asarray(emotions)
    keep, left_out = [], {}
    for subject in sorted(set(subjects)):
        faces = np.flatnonzero(subjects == subject)
        n_neutral = int(np.sum(emotions[faces] == "neutral"))
        if n_neutral != 1 or n_neutral == len(faces):
            left_out[subject] = f"{n_neutral} neutral of {len(faces)} registered faces"
        else:
            keep.extend(faces)
    return np.array(sorted(keep), dtype=np.int64), left_out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("correspond", type=Path, help="a morphable correspond output folder")
    parser.add_argument(
        "--truth", type=Path, help="the morphable synth folder: score against the true surface"
    )
    add_align_argument(parser)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    data, skipped = load_training_set(args.correspond)
    keep, left_out = usable(data.subjects, data.emotions)
    faces = np.ascontiguousarray(data.shapes[keep], dtype=np.float64)
    ids = [data.ids[i] for i in keep]
    subjects = [data.subjects[i] for i in keep]
    emotions = [data.emotions[i] for i in keep]
    if args.truth is not None:
        folder = CorrespondFolder(args.correspond)
        surface = true_surface_in_correspondence(args.correspond, args.truth)
        truth = np.stack(
            [read_registered(folder, scan_id).to_aligned.apply(surface[scan_id]) for scan_id in ids]
        )
        against = "the true surface in correspondence"
        registration = np.linalg.norm(faces - truth, axis=2)
        print(
            f"registration error (registered face vs its true surface in correspondence, "
            f"aligned frame): mean {registration.mean():.3f} mm, "
            f"p95 {np.percentile(registration, 95):.3f} mm"
        )
    else:
        truth = faces.copy()
        against = "the registrations (no --truth)"
    counts = {e: emotions.count(e) for e in sorted(set(emotions))}
    print(
        f"{args.correspond}: {len(faces)} registered faces of {len(set(subjects))} subjects "
        f"({', '.join(f'{n} {e}' for e, n in counts.items())}), {faces.shape[1]} reference "
        f"vertices; errors against {against}; offsets aligned: {args.align}"
    )
    if skipped:
        print(f"  not read ({len(skipped)}): " + "; ".join(f"{k}: {v}" for k, v in skipped.items()))
    if left_out:
        print(
            f"  subjects left out ({len(left_out)}): "
            + "; ".join(f"{k}: {v}" for k, v in left_out.items())
        )
    failed = evaluate(
        faces,
        truth,
        subjects,
        emotions,
        data.triangles,
        None,
        align=args.align,
        against_faces=args.truth is not None,
    )
    return verdict(failed, start)


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark of the five-stage fit (issue 6 targets), one core.

On N synthetic photographs of a 30-face ICT-FaceKit colour model (640x480, true 2D
landmarks as input) it prints the 3D shape error (mm, after similarity alignment, over
all model vertices) of the mean face, the landmark-only fit (stage 2) and the full fit
(stage 5), their ratio, and the time per image; then fits ``skimage.data.astronaut()``
with dlib's landmarks (if scikit-image is installed) and says whether every stage's
energy decreased, writing the figure to OUT/astronaut/.

Run: ``.venv/bin/python benchmarks/bench_fitting.py [--n 20] [--out /tmp/bench_fitting]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from morphable.fitting.evaluate import evaluate_fits  # noqa: E402
from morphable.fitting.fit import fit_image  # noqa: E402
from morphable.fitting.photos import model_from_prior, synthesise_photos  # noqa: E402
from morphable.viz.fit import write_fit_figures  # noqa: E402

ICT = Path(__file__).resolve().parents[2] / "shared/data/ict-facekit/ict_face_model.npz"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench_fitting"))
    parser.add_argument("--camera", default="orthographic")
    args = parser.parse_args()
    if not ICT.is_file():
        print(f"skipped: {ICT} missing")
        return
    t = time.perf_counter()
    model = model_from_prior(ICT, n_faces=30, rng=np.random.default_rng(0))
    print(
        f"model: {model.n_points} vertices, {model.shape.n_components} shape / "
        f"{model.colour.n_components} colour components ({time.perf_counter() - t:.1f} s)"
    )
    photos = synthesise_photos(model, args.out / "photos", n=args.n, seed=2024, camera=args.camera)
    print(f"{len(photos)} photographs in {args.out / 'photos'}")

    def line(name, s):
        print(
            f"  {name}: mean face {s.error_mean_mm:.2f} mm,"
            f" landmarks {s.error_landmarks_mm:.2f} mm,"
            f" full {s.error_full_mm:.2f} mm, 2D {s.landmark_error_px:.2f} px, {s.seconds:.1f} s"
        )

    evaluation = evaluate_fits(args.out / "photos", model, progress=line)
    s = evaluation.summary()
    print(
        f"SUMMARY n={s['n']}: mean-face {s['mean_face_mm']:.2f} mm | landmark-only (stage 2) "
        f"{s['landmark_only_mm']:.2f} mm | full (stage 5) {s['full_mm']:.2f} mm | full/landmark "
        f"= {s['full_mm'] / s['landmark_only_mm']:.2f} (reduction {100 * s['reduction']:.0f}%, "
        f"target >= 30%) | 2D landmark error {s['landmark_error_px']:.2f} px | "
        f"{s['seconds_mean']:.1f} s/image mean, {s['seconds_max']:.1f} s max (target < 10 s) | "
        f"energies decrease in every stage: {s['all_energies_decrease']}"
    )

    try:
        from skimage import data
    except ImportError:
        print("astronaut: scikit-image not installed (pip install scikit-image)")
        return
    from morphable.landmarks.detect import detect_landmarks

    image = data.astronaut()
    detection = detect_landmarks(image)
    print(f"astronaut: dlib found a face: {detection.found} (score {detection.score:.2f})")
    if not detection.found:
        return
    result = fit_image(model, image, landmarks=detection.landmarks)
    for st in result.stages:
        e = np.asarray(st.energies)
        print(
            f"  stage {st.stage} ({st.name}): {len(e) - 1} iterations, energy {e[0]:.4g} -> "
            f"{e[-1]:.4g}, monotone {bool(np.all(np.diff(e) < 0))}"
        )
    print(f"  landmark error {result.landmark_error_px:.2f} px, {result.seconds:.1f} s")
    paths = write_fit_figures(result, args.out / "astronaut")
    print(f"  figure: {paths['figure']}")


if __name__ == "__main__":
    main()

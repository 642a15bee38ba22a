"""Model quality from our correspondence against a model of the true correspondence (issue 5).

Synthesises ``--subjects`` x 3 emotions (neutral, happy, sad) from the ICT-FaceKit prior
(skips, exit 0, where ../shared lacks it), registers them with ground-truth 3D landmarks
(each scan's ``landmarks_3d`` written as a mesh-landmark CSV) and builds the mixed model
with :func:`morphable.model.build.build_models`. The peer is a model of the **true**
correspondence: each scan's true mesh from its ``.gt.npz`` (prior topology, scan frame)
brought to the prior's canonical frame with the true pose, ``p = R^T (q - t)``, face-region
vertices only (``prior.npz`` ``face_mask``). Both are tangent-space models; their
leave-one-out generalisation curves (mean per-vertex error, mm,
:func:`morphable.model.metrics.generalisation`) are printed for K = 1 .. 20 and compared at
K = 20. Target: ours within 20 % of the truth's (``|ours / truth - 1| <= 0.2``); exits
non-zero otherwise. Also prints the build times.

Expression subspace (beyond the thesis), method
-----------------------------------------------
*Truth on the prior topology*: per subject, true canonical emotional minus true canonical
neutral shape (face region) -> the leading 2 directions (uncentred SVD,
:func:`morphable.model.experiments.expression_basis`; 2 = the non-neutral emotions) ->
principal angles with the truth model's first K components.

*Truth mapped onto the reference topology through our correspondence*: for each subject,
every reference vertex of the registered **neutral** face (scan frame) is located on the
neutral scan's true mesh by its closest point (prior triangle + barycentric). The true
expression displacement there is the barycentric blend of the true canonical emotional
minus neutral vertex positions, rotated and scaled into the aligned frame of the neutral
scan: ``d = s_n Q_n R_n (C_e(b) - C_n(b))``, with ``R_n`` the true pose rotation and
``(s_n, Q_n)`` the correspondence's ``to_aligned`` similarity of the neutral scan. These
displacement fields (one per emotional scan) give the true expression subspace on the
reference topology (leading 2 directions), compared by principal angles with (a) the
first K components of our mixed model and (b) the subspace of our registered
differences (registered emotional minus registered neutral face, aligned frame).

Usage: ``python benchmarks/bench_model_quality.py [--subjects 30]``
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ICT = Path(__file__).resolve().parents[2] / "shared/data/ict-facekit/ict_face_model.npz"
#: K at which the two generalisation curves are compared
COMPARE_AT = 20
#: accepted relative difference of our generalisation error from the truth's
TARGET = 0.20


def truth_shapes(dataset, prior: Path) -> tuple[np.ndarray, list[str], list[str], dict]:
    """True canonical face-region shapes ``(k, Nf, 3)``, subjects, emotions, per-scan truth."""
    with np.load(prior) as p:
        face = p["face_mask"].astype(bool)
    shapes, subjects, emotions, truth = [], [], [], {}
    for scan in dataset:
        with np.load(scan.path.with_name(scan.path.stem + ".gt.npz")) as gt:
            rotation, translation, points = gt["rotation"], gt["translation"], gt["points"]
        canonical = (points - translation) @ rotation  # R^T (q - t), row vectors
        truth[scan.id] = {"rotation": rotation, "translation": translation, "points": points}
        truth[scan.id]["canonical"] = canonical
        shapes.append(canonical[face])
        subjects.append(scan.subject)
        emotions.append(scan.emotion)
    return np.stack(shapes), subjects, emotions, truth


def mapped_truth_differences(corr: Path, data, truth: dict, triangles: np.ndarray) -> np.ndarray:
    """True expression displacements on the reference topology (module docstring)."""
    from morphable.geometry.closest import closest_points_on_mesh
    from morphable.io import read_mesh
    from morphable.transforms.similarity import Similarity

    rows = []
    by_subject: dict[str, dict[str, str]] = {}
    for scan_id, subject, emotion in zip(data.ids, data.subjects, data.emotions, strict=True):
        by_subject.setdefault(subject, {})[emotion] = scan_id
    for faces in by_subject.values():
        neutral = faces.get("neutral")
        if neutral is None:
            continue
        ply = corr / "registered" / f"{neutral}.ply"
        registered = read_mesh(ply).points  # scan frame
        to_aligned = Similarity.from_dict(
            json.loads(ply.with_suffix(".json").read_text())["to_aligned"]
        )
        gt_n = truth[neutral]
        where = closest_points_on_mesh(gt_n["points"], triangles, registered)
        corners = triangles[where.triangles]  # (N, 3) prior vertex ids
        linear = to_aligned.scale * to_aligned.rotation @ gt_n["rotation"]
        for emotion, scan_id in faces.items():
            if emotion == "neutral":
                continue
            delta = truth[scan_id]["canonical"] - gt_n["canonical"]  # (n_prior, 3)
            d = np.einsum("nk,nkc->nc", where.barycentric, delta[corners])
            rows.append((d @ linear.T).reshape(-1))
    return np.stack(rows)


def angles_deg(basis: np.ndarray, components: np.ndarray, ks) -> list[str]:
    from morphable.model.experiments import principal_angles

    out = []
    for k in sorted({min(k, components.shape[1]) for k in ks}):
        angles = np.degrees(principal_angles(basis, components[:, :k]))
        out.append(f"K={k}: " + "/".join(f"{a:.1f}" for a in angles) + "°")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=30)
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args()
    if not ICT.exists():
        print(f"skipped: ICT-FaceKit model not found at {ICT}")
        return 0

    from morphable.dataset import find_scans
    from morphable.model.build import BuildConfig, build_models
    from morphable.model.experiments import expression_basis, expression_differences
    from morphable.model.metrics import generalisation
    from morphable.model.pca import fit_pca
    from morphable.model.training import load_training_set
    from morphable.pipeline.correspond import CorrespondConfig, correspond_dataset
    from morphable.synth import synthesise_dataset, write_truth_landmarks

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        start = time.perf_counter()
        synthesise_dataset(tmp / "scans", subjects=args.subjects, seed=args.seed, prior=str(ICT))
        print(f"synthesised {args.subjects} x 3 ICT scans in {time.perf_counter() - start:.0f} s")
        dataset = find_scans(tmp / "scans")
        write_truth_landmarks(dataset, tmp / "truth3d")
        config = CorrespondConfig(landmarks_dir=tmp / "truth3d", landmark_suffix=".csv")
        start = time.perf_counter()
        run = correspond_dataset(dataset, tmp / "corr", config)
        print(
            f"correspondence: {len(run.registered)} registered, {len(run.failed)} failed, "
            f"{run.reference.n_points} reference vertices, {time.perf_counter() - start:.0f} s"
        )
        start = time.perf_counter()
        build_models(tmp / "corr", tmp / "mixed_only", BuildConfig(group_by="none", evaluate=False))
        t_mixed = time.perf_counter() - start
        start = time.perf_counter()
        build_models(tmp / "corr", tmp / "full")
        t_full = time.perf_counter() - start
        print(
            f"build time: mixed model only {t_mixed:.1f} s; default build (mixed + 3 emotion "
            f"models, previews, quality curves, experiments) {t_full:.1f} s"
        )

        data, skipped = load_training_set(tmp / "corr")
        ks = list(range(1, min(COMPARE_AT, len(data) - 2) + 1))
        start = time.perf_counter()
        ours = generalisation(data.shapes, n_components=ks)
        t_gen = time.perf_counter() - start
        true_shapes, subjects, emotions, truth = truth_shapes(dataset, tmp / "scans" / "prior.npz")
        keep = [i for i, s in enumerate(dataset) if s.id in set(data.ids)]
        true_shapes = true_shapes[keep]
        theirs = generalisation(true_shapes, n_components=ks)
        print(
            f"generalisation (leave-one-out, {len(data)} faces, {t_gen:.0f} s for ours): "
            f"ours {data.shapes.shape[1]} reference vertices, truth {true_shapes.shape[1]} "
            "face-region prior vertices"
        )
        print(f"{'K':>3} {'ours mm':>8} {'truth mm':>9} {'ratio':>6}")
        for k, a, b in zip(ours.n_components, ours.values, theirs.values, strict=True):
            print(f"{k:3d} {a:8.3f} {b:9.3f} {a / b:6.3f}")
        ratio = float(ours.values[-1] / theirs.values[-1])

        # expression subspace
        with np.load(tmp / "scans" / "prior.npz") as p:
            prior_triangles = p["triangles"]
            face = p["face_mask"].astype(bool)
        probe = [1, 2, 3, 5, 10, 20]
        true_diffs, _ = expression_differences(
            true_shapes, [subjects[i] for i in keep], [emotions[i] for i in keep]
        )
        true_basis = expression_basis(true_diffs, n_dims=2)
        truth_model = fit_pca(true_shapes.reshape(len(true_shapes), -1), n_components=20)
        print(
            "principal angles (degrees), true expression subspace (2 dims) vs leading components:"
        )
        print(
            "  truth model, prior topology:  "
            + ", ".join(angles_deg(true_basis, truth_model.components.T, probe))
        )
        mapped = mapped_truth_differences(tmp / "corr", data, truth, prior_triangles)
        mapped_basis = expression_basis(mapped, n_dims=2)
        our_model = fit_pca(data.shapes.reshape(len(data), -1), n_components=20)
        print(
            "  our model, reference topology: "
            + ", ".join(angles_deg(mapped_basis, our_model.components.T, probe))
        )
        reg_diffs, _ = expression_differences(data.shapes, data.subjects, data.emotions)
        reg_basis = expression_basis(reg_diffs, n_dims=2)
        assert reg_diffs.shape == mapped.shape  # same (subject, emotion) order
        size = np.linalg.norm(mapped.reshape(len(mapped), -1, 3), axis=2).mean()
        gap = np.linalg.norm((reg_diffs - mapped).reshape(len(mapped), -1, 3), axis=2).mean()
        print(
            f"  mean per-vertex true expression displacement {size:.2f} mm; registered "
            f"difference minus true displacement {gap:.2f} mm (correspondence + alignment)"
        )
        print(
            "  registered vs mapped true expression subspace: "
            + ", ".join(angles_deg(mapped_basis, reg_basis, [2]))
        )
        del face
    ok = abs(ratio - 1.0) <= TARGET and ks[-1] == COMPARE_AT
    print(
        f"target: generalisation at K={COMPARE_AT} within {TARGET:.0%} of the truth's: "
        f"ratio {ratio:.3f} -> {'met' if ok else 'MISSED'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

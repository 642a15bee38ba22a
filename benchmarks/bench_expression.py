"""Identity and expression apart (issue 19) against the mixed model, on synthetic faces.

Data: ``--subjects`` subjects x (neutral, happy, sad) drawn from a prior (the
ICT-FaceKit model in ../shared, the procedural prior, or ``varied``: issue 11's third
population, the procedural prior's heads deformed by a smooth random warp per subject,
whose expression modes are thus bent by each subject's warp: the "true expression modes"
below are then the base prior's, unwarped), face-region vertices only, in
the **true correspondence** (the prior's topology: the landmarks and correspondence are
the truth, so the figures measure the models, not the registration), plus isotropic
Gaussian noise of ``--noise`` mm per coordinate on every scan (a registration error; the
errors below are against the noise-free truth). Both models are tangent-space, as
``morphable build`` builds them.

Figures
-------
* **Held-out expressions**: leave each subject out; build the identity + expression model
  (:func:`morphable.model.expression.build_expression_model`) and the mixed model
  (:func:`morphable.model.model.build_model`, thesis 7) from the others; reconstruct the
  subject's happy and sad scans with ``T`` components in all: ours ``K = T - M`` identity
  + ``M`` expression (``M``: the expression components whose variance is over 3 x the
  median, i.e. above the noise floor, or more where the identity model has fewer than
  ``T - M`` components) by joint projection
  (:meth:`~morphable.model.model.MorphableModel.project_joint`), the mixed model's ``T``
  leading ones by projection (eq. 7.15). Per-vertex error against the truth, mm: mean,
  p95, p99, max. Target: ours <= 0.85 x mixed (mean) at every ``T``.
* **Identity consistency** (:func:`~morphable.model.expression.identity_consistency`):
  variance of a subject's identity coefficients across its 3 scans over the variance
  across subjects. In-sample: the full model's coefficients of every scan
  (``coefficients.csv``'s). Held out: each left-out scan's neutral, estimated by its
  joint projection on the model without its subject, projected on the full model's
  leading 10 identity components (one common basis). Reference: the same ratio for the
  mixed model's leading 10 coefficients. Target: <= 0.1.
* **Subspace**: principal angles between the leading ``d`` expression components (full
  model) and the true expression subspace (the span of the prior's expression modes that
  the happy and sad recipes use; ``d`` = their number); the same for the mixed model's
  leading ``d`` components as reference.
* **Emotion from expression**: nearest class mean (sigma units) of the expression
  coefficients, leaving each subject out (model and class means from the others),
  3 classes; the mixed model's ``T`` coefficients likewise as reference; and the
  thesis-style best-component Fisher ratio and AUC (:func:`~morphable.model.experiments.
  emotion_separation`) of the in-sample expression and mixed coefficients. Target: >= 95 %.

* **Fitting** (``--fit N``, N > 0): an identity + expression colour model of the same
  subjects (face region and the 68 landmark vertices, albedo colours, no noise) renders N
  synthetic photographs with a random identity *and expression*
  (:func:`~morphable.fitting.photos.synthesise_photos`, true 2D landmarks); each is fitted
  (five stages) with the model (identity + expression, ``joint_shape``) and with its
  identity part alone. 3D error (mm, after similarity alignment) of the fitted face
  against the true expressive face, of the fitted face's identity part against the true
  neutral, and seconds per fit. Target: with expression >= 20 % lower 3D error, <= 10 s.

* **Bound** (printed with the held-out figures): the error of ours were each left-out
  scan's expression known exactly: the true neutral reconstructed with ``T - 1`` identity
  components (at most all of them). No split of ``T`` between the identity model and any
  expression model gets below it, so where it exceeds 0.85 x mixed the target cannot be
  met by modelling expression better.

Frames and alignment: ``--frame aligned`` maps every scan (noisy and truth alike) by the
similarity that aligns it onto the mean of all scans (three generalised-Procrustes
rounds on all vertices), as the pipeline's aligned frame does, so an expressive scan is
moved and scaled against its neutral; ``--align rigid|similarity`` builds our model with
each scan aligned onto its subject's neutral before its offset is taken
(:func:`~morphable.model.expression.align_to_neutral`), whose faces are then in the
neutral's frame: both models then reconstruct each scan with a fitted pose (the same
alternation for both; ``project_joint(pose=True)``), so that neither gets freedoms the
other lacks; the held-out emotion classification is then skipped (it would need a pose
fit of every training scan per held-out subject). With ``--frame aligned`` the
blendshapes and expression transfer (:func:`transfer_figures`) are scored against the
truth with and without aligned offsets.

:func:`evaluate` computes all but the fitting and transfer figures from any faces and
their truth; ``bench_expression_pipeline.py`` calls it on registered faces.

Usage: ``python benchmarks/bench_expression.py [--prior ict|procedural|varied] [--subjects 30]
[--noise 0.3] [--seed 0] [--fit 0] [--frame true|aligned] [--align none|rigid|similarity]``;
exits 1 when a target is missed, 0 (skipping) where the ICT file is absent.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg

from morphable.model.experiments import emotion_separation
from morphable.model.expression import (
    build_expression_model,
    identity_consistency,
    nearest_mean_labels,
    training_coefficients,
)
from morphable.model.model import build_model

ICT = Path(__file__).resolve().parents[2] / "shared/data/ict-facekit/ict_face_model.npz"
EMOTIONS = ("neutral", "happy", "sad")
#: total component budgets compared
BUDGETS = (10, 20, 40)
#: an expression component is signal when its variance exceeds this many times the
#: median expression variance (the noise floor: most components of the offsets are noise)
SIGNAL_OVER_NOISE = 3.0
#: leading identity (or mixed) components the consistency ratio is computed on: with all
#: components of a full-rank PCA the ratio of the training faces' whitened scores is a
#: constant of the design (3 scans per subject), whatever the data
CONSISTENCY_COMPONENTS = 10
TARGET_RECONSTRUCTION = 0.85
TARGET_CONSISTENCY = 0.1
TARGET_ACCURACY = 0.95


def synthesise(prior, n_subjects: int, noise: float, seed: int):
    """Face-region faces ``(3 S, Nf, 3)`` (noisy and true), subjects, emotions, triangles,
    and the true expression subspace ``(3 Nf, d)`` (orthonormal)."""
    rng = np.random.default_rng(seed)
    face = prior.topology.face_mask
    keep = np.flatnonzero(face)
    remap = -np.ones(len(face), dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    tri = remap[prior.topology.triangles]
    tri = tri[(tri >= 0).all(axis=1)]
    truth, subjects, emotions = [], [], []
    for s in range(n_subjects):
        identity = prior.sample_identity(rng)
        for emotion in EMOTIONS:
            truth.append(prior.shape(identity, prior.expression(emotion, rng))[keep])
            subjects.append(f"S{s:03d}")
            emotions.append(emotion)
    truth = np.array(truth)
    noisy = truth + rng.normal(scale=noise, size=truth.shape)
    # the varied population (issue 11) warps its base prior's faces, expression and all:
    # its expression modes are the base's, bent by each subject's warp
    linear = getattr(prior, "base", prior)
    used = sorted({n for e in EMOTIONS[1:] for term in linear.recipes[e] for n in term.names})
    index = {n: i for i, n in enumerate(linear.expression_names)}
    modes = np.stack(
        [linear.expression_basis[index[n]][keep].astype(np.float64).ravel() for n in used], axis=1
    )
    q, _ = np.linalg.qr(modes)
    return noisy, truth, subjects, emotions, tri, q


def aligned_frame(noisy: np.ndarray, truth: np.ndarray, rounds: int = 3) -> list:
    """Map each scan (and its truth, by the same similarity) onto the mean of all scans,
    in place: the pipeline's aligned frame (generalised Procrustes on all vertices).
    Returns each scan's similarity (prior frame -> aligned frame)."""
    from morphable.alignment.procrustes import procrustes

    moved = [None] * len(noisy)
    for _ in range(rounds):
        mean = noisy.mean(axis=0)
        for i in range(len(noisy)):
            transform = procrustes(noisy[i], mean).transform
            noisy[i], truth[i] = transform.apply(noisy[i]), transform.apply(truth[i])
            moved[i] = transform if moved[i] is None else moved[i].compose(transform)
    return moved


def transfer_figures(noisy, prior_truth, moved, tri, subjects, emotions, seed) -> None:
    """In the aligned frame, with and without the offsets aligned onto the neutrals: each
    blendshape against the true mean offset, and expression transfer (a scan's expression
    coefficients on 5 other subjects' neutral identities) against the other subject's true
    neutral plus the scan's true offset, mm (both in the prior's frame)."""
    neutral_of = {
        s: i for i, (s, e) in enumerate(zip(subjects, emotions, strict=True)) if e == "neutral"
    }
    expressive = [i for i, e in enumerate(emotions) if e != "neutral"]
    true_offset = {i: prior_truth[i] - prior_truth[neutral_of[subjects[i]]] for i in expressive}
    size = [moved[i].scale / moved[neutral_of[subjects[i]]].scale for i in expressive]
    print(
        "\nexpression transfer in the aligned frame (each expressive scan's size against its "
        f"neutral's: {min(size):.3f}-{max(size):.3f})"
    )
    for align in ("none", "similarity"):
        model = build_expression_model(
            noisy, None, tri, subjects, emotions, tangent=True, align=align
        ).model
        fits = model.project_joint(noisy)
        parts = []
        for k, name in enumerate(model.blendshape_names):
            mean = np.mean([true_offset[i] for i in expressive if emotions[i] == name], axis=0)
            parts.append(f"{name} {errors_mm(model.blendshapes[k], mean).mean():.3f}")
        rng = np.random.default_rng(seed)
        errs = []
        others = sorted(neutral_of)
        for i in expressive:
            pool = [s for s in others if s != subjects[i]]
            for o in rng.choice(pool, min(5, len(pool)), replace=False):
                n = neutral_of[o]
                face = model.instance(
                    fits.coefficients.identity[n], expression=fits.coefficients.expression[i]
                ).points
                back = moved[n].inverse().apply(face)
                errs.append(errors_mm(back, prior_truth[n] + true_offset[i]).mean())
        print(
            f"  offsets aligned {align:10s}: blendshape vs true mean offset, mean per vertex "
            f"{', '.join(parts)} mm; transfer {np.mean(errs):.3f} mm "
            f"(p95 {np.percentile(errs, 95):.3f}, max {np.max(errs):.3f})"
        )


def with_pose(reconstruct, scan: np.ndarray, *, scaling: bool) -> np.ndarray:
    """``reconstruct`` (a function of an ``(N, 3)`` face in the model's frame) with a fitted
    pose: the same alternation as ``project_joint(pose=True)``, for the mixed model."""
    from morphable.alignment.procrustes import procrustes
    from morphable.model.model import POSE_ITERATIONS, POSE_TOLERANCE_MM

    x, previous = scan, None
    for _ in range(POSE_ITERATIONS):
        to_scan = procrustes(reconstruct(x), scan, scaling=scaling).transform
        x = to_scan.inverse().apply(scan)
        placed = to_scan.apply(reconstruct(x))
        if previous is not None and np.abs(placed - previous).max() < POSE_TOLERANCE_MM:
            break
        previous = placed
    return to_scan.apply(reconstruct(x))


def errors_mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1).ravel()


def stats(e: np.ndarray) -> str:
    return (
        f"mean {e.mean():.3f}  p95 {np.percentile(e, 95):.3f}  "
        f"p99 {np.percentile(e, 99):.3f}  max {e.max():.3f}"
    )


def split_budget(model, budget: int) -> tuple[int, int]:
    """``(K, M)`` with ``K + M = budget``: ``M`` the expression components above the noise
    floor (at least 1), more where the identity model has fewer than ``budget - M``."""
    v = model.expression.variances
    signal = max(1, int(np.sum(v > SIGNAL_OVER_NOISE * np.median(v))))
    k_max, m_max = model.shape.n_components, model.expression.n_components
    m = min(max(signal, budget - k_max), m_max, budget - 1)
    return min(budget - m, k_max), m


def truncated(model, k: int, m: int):
    return dataclasses.replace(
        model, shape=model.shape.truncated(k), expression=model.expression.truncated(m)
    )


def fitting(prior, n_subjects: int, n_photos: int, seed: int) -> list[str]:
    """Fit synthetic expressive photographs with and without the expression part."""
    import tempfile

    from morphable.fitting.evaluate import points_error
    from morphable.fitting.fit import fit_image
    from morphable.fitting.photos import face_part, read_truth, synthesise_photos
    from morphable.model.model import MorphableModel

    rng = np.random.default_rng(seed + 1)
    topo = prior.topology
    kept, tri, landmark_indices = face_part(topo)
    shapes, colours, subjects, emotions = [], [], [], []
    for s in range(n_subjects):
        identity = prior.sample_identity(rng)
        albedo = prior.albedo(rng).vertex_colours(topo.points[kept]) / 255.0
        for emotion in EMOTIONS:
            shapes.append(prior.shape(identity, prior.expression(emotion, rng))[kept])
            colours.append(albedo)
            subjects.append(f"S{s:03d}")
            emotions.append(emotion)
    model = build_expression_model(
        np.array(shapes),
        np.array(colours),
        tri,
        subjects,
        emotions,
        tangent=False,
        landmark_indices=landmark_indices,
    ).model
    identity_only = MorphableModel(
        model.shape, model.colour, model.triangles, model.landmark_indices
    )
    print(
        f"\nfitting {n_photos} synthetic expressive photographs (640x480, true landmarks): "
        f"{model.n_points} vertices, {model.shape.n_components} identity + "
        f"{model.expression.n_components} expression components"
    )
    rows = {"with expression": [], "identity only": []}
    with tempfile.TemporaryDirectory(prefix="bench-expression-") as scratch:
        for png in synthesise_photos(model, Path(scratch), n=n_photos, seed=seed + 2):
            truth = read_truth(png)
            from morphable.io.images import read_image

            image = read_image(png)
            face = model.instance(truth.alpha, expression=truth.expression).points
            neutral = model.instance(truth.alpha).points
            for name, m in (("with expression", model), ("identity only", identity_only)):
                result = fit_image(m, image, landmarks=truth.landmarks)
                fitted_neutral = result.extra.get("neutral", result.mesh_model.points)
                rows[name].append(
                    (
                        points_error(result.mesh_model.points, face),
                        points_error(fitted_neutral, neutral),
                        result.seconds,
                    )
                )
    means = {k: np.mean(v, axis=0) for k, v in rows.items()}
    for name, (full, ident, seconds) in means.items():
        print(
            f"  {name:16s}: 3D error {full:.3f} mm, identity part vs true neutral "
            f"{ident:.3f} mm, {seconds:.1f} s per photograph"
        )
    gain = 1.0 - means["with expression"][0] / means["identity only"][0]
    print(f"  3D error with expression is {100 * gain:.1f} % lower (target >= 20 %)")
    failed = []
    if gain < 0.2:
        failed.append(f"fitting gain {gain:.3f}")
    if means["with expression"][2] > 10.0:
        failed.append(f"fitting time {means['with expression'][2]:.1f} s")
    return failed


def evaluate(
    noisy: np.ndarray,
    truth: np.ndarray,
    subjects: list[str],
    emotions: list[str],
    tri: np.ndarray,
    true_space: np.ndarray | None,
    *,
    align: str = "none",
    against_faces: bool = False,
) -> list[str]:
    """Print the figures of the module docstring for faces ``noisy`` ``(S, N, 3)`` (what
    the models are built from, mm) scored against ``truth`` (same shape, same frame);
    every subject must have exactly one neutral face. ``true_space`` ``(3 N, d)``
    (orthonormal) or None (then only the leading directions of the true offsets).
    ``against_faces``: also print the held-out errors against ``noisy`` itself (for
    registered faces: what the models are given, beside the truth). Returns the targets
    missed."""
    pose = align != "none"
    n_faces, n_points = noisy.shape[:2]
    subjects_arr, emotions_arr = np.asarray(subjects), np.asarray(emotions)
    ids = [f"{s}_{e}" for s, e in zip(subjects, emotions, strict=True)]
    full = build_expression_model(
        noisy, None, tri, subjects, emotions, tangent=True, align=align
    ).model
    mixed_full = build_model(noisy, None, tri, tangent=True)

    errors = {
        t: {"ours": [], "mixed": [], "bound": [], "ours_faces": [], "mixed_faces": []}
        for t in BUDGETS
    }
    # every component of the mixed model: the whole span of the training faces, which no
    # model of the same faces (ours included: its identity and expression parts lie in it)
    # gets below, whatever its component count
    span_errors = []
    splits = {t: [] for t in BUDGETS}
    held_neutrals = {t: np.empty_like(noisy) for t in BUDGETS}
    predicted = {t: {"ours": [None] * n_faces, "mixed": [None] * n_faces} for t in BUDGETS}
    for subject in sorted(set(subjects)):
        test = np.flatnonzero(subjects_arr == subject)
        train = np.flatnonzero(subjects_arr != subject)
        tr_subjects = [subjects[i] for i in train]
        tr_emotions = [emotions[i] for i in train]
        model = build_expression_model(
            noisy[train], None, tri, tr_subjects, tr_emotions, tangent=True, align=align
        ).model
        mixed = build_model(noisy[train], None, tri, tangent=True)
        expressive = test[emotions_arr[test] != "neutral"]
        if not pose:
            rec = mixed.shape.reconstruct(noisy[expressive].reshape(len(expressive), -1))
            span_errors.append(errors_mm(rec.reshape(-1, n_points, 3), truth[expressive]))
        for t in BUDGETS:
            k, m = split_budget(model, t)
            splits[t].append((k, m))
            ours = truncated(model, k, m)
            fit = ours.project_joint(noisy[test])
            for j, i in enumerate(test):
                held_neutrals[t][i] = fit.neutral[j]
            local = {i: j for j, i in enumerate(test)}
            placed = fit.points[[local[i] for i in expressive]]
            errors[t]["ours"].append(errors_mm(placed, truth[expressive]))
            errors[t]["ours_faces"].append(errors_mm(placed, noisy[expressive]))
            sub = mixed.shape.truncated(min(t, mixed.shape.n_components))
            if pose:
                rec = np.stack(
                    [
                        with_pose(
                            lambda y, sub=sub: sub.reconstruct(y.ravel()).reshape(-1, 3),
                            noisy[i],
                            scaling=align == "similarity",
                        )
                        for i in expressive
                    ]
                )
            else:
                rec = sub.reconstruct(noisy[expressive].reshape(len(expressive), -1))
            rec = rec.reshape(-1, n_points, 3)
            errors[t]["mixed"].append(errors_mm(rec, truth[expressive]))
            errors[t]["mixed_faces"].append(errors_mm(rec, noisy[expressive]))
            # the bound: the expression known exactly, T - 1 identity components
            identity = model.shape.truncated(min(t - 1, model.shape.n_components))
            true_neutral = truth[test[emotions_arr[test] == "neutral"][0]]
            rebuilt = identity.reconstruct(true_neutral.ravel()).reshape(-1, 3)
            bound = errors_mm(rebuilt, true_neutral)
            errors[t]["bound"].append(np.tile(bound, len(expressive)))
            if pose:  # a pose fit of every training scan per held-out subject: too slow
                continue
            # emotion from coefficients, class means from the other subjects
            table = training_coefficients(
                ours, noisy[train], [ids[i] for i in train], tr_subjects, tr_emotions
            )
            labels = nearest_mean_labels(table.expression, tr_emotions, fit.coefficients.expression)
            train_mixed = sub.project(noisy[train].reshape(len(train), -1))
            test_mixed = sub.project(noisy[test].reshape(len(test), -1))
            mixed_labels = nearest_mean_labels(train_mixed, tr_emotions, test_mixed)
            for j, i in enumerate(test):
                predicted[t]["ours"][i] = labels[j]
                predicted[t]["mixed"][i] = mixed_labels[j]

    failed = []
    print("\nheld-out happy + sad reconstruction, per-vertex error vs truth, mm")
    if span_errors:
        span = np.concatenate(span_errors)
        print(f"  the whole training span (mixed, all components): {stats(span)}")
    for t in BUDGETS:
        ours, mix = np.concatenate(errors[t]["ours"]), np.concatenate(errors[t]["mixed"])
        ratio = ours.mean() / mix.mean()
        bound = np.concatenate(errors[t]["bound"])
        k, m = np.round(np.mean(splits[t], axis=0)).astype(int)
        print(f"  T = {t:3d}  ours (K~{k} + M~{m}): {stats(ours)}")
        print(f"          mixed ({t}):        {stats(mix)}")
        print(f"          ratio ours / mixed (mean): {ratio:.3f}  (<= {TARGET_RECONSTRUCTION})")
        print(
            f"          bound (true expression, {t - 1} identity comp. at most): "
            f"{stats(bound)}; / mixed {bound.mean() / mix.mean():.3f}"
        )
        if against_faces:
            ours_f = np.concatenate(errors[t]["ours_faces"])
            mix_f = np.concatenate(errors[t]["mixed_faces"])
            print(
                f"          against the faces themselves: ours mean {ours_f.mean():.3f}, "
                f"mixed {mix_f.mean():.3f}; ratio {ours_f.mean() / mix_f.mean():.3f}"
            )
        if ratio > TARGET_RECONSTRUCTION:
            failed.append(f"reconstruction at T={t}: {ratio:.3f}")

    print("\nidentity consistency (identity coefficients' within- / between-subject variance)")
    table = training_coefficients(full, noisy, ids, subjects, emotions)
    in_sample = identity_consistency(table.identity, subjects)
    print(f"  ours, in-sample (full model, coefficients.csv):   {in_sample:.4f}")
    kc = min(CONSISTENCY_COMPONENTS, full.shape.n_components)
    for t in BUDGETS:
        common = full.shape.project(held_neutrals[t].reshape(n_faces, -1), n_components=kc)
        held = identity_consistency(common, subjects)
        print(f"  ours, held out (T = {t:3d} split; full identity model, {kc} comp.): {held:.4f}")
        if t == max(BUDGETS) and held > TARGET_CONSISTENCY:
            failed.append(f"held-out identity consistency {held:.4f}")
    mixed_coefficients = mixed_full.shape.project(noisy.reshape(n_faces, -1))
    print(
        f"  mixed model's leading {kc} coefficients, in-sample (reference): "
        f"{identity_consistency(mixed_coefficients[:, :kc], subjects):.4f}"
    )
    if in_sample > TARGET_CONSISTENCY:
        failed.append(f"in-sample identity consistency {in_sample:.4f}")

    # the recipes move paired modes (left/right) together up to a small asymmetry, so the
    # data excite fewer directions than the modes span: also compare with the leading
    # directions of the true offsets themselves (noise-free truth minus true neutral)
    neutral_of = {
        s: i for i, (s, e) in enumerate(zip(subjects, emotions, strict=True)) if e == "neutral"
    }
    offsets = np.stack(
        [
            (truth[i] - truth[neutral_of[subjects[i]]]).ravel()
            for i in range(n_faces)
            if emotions[i] != "neutral"
        ]
    )
    u, sv, vt = np.linalg.svd(offsets, full_matrices=False)
    energy = np.cumsum(sv**2) / np.sum(sv**2)
    d_eff = int(np.searchsorted(energy, 0.99) + 1)
    effective = vt[:d_eff].T
    spaces = (
        []
        if true_space is None
        else [(f"the span of the {true_space.shape[1]} true expression modes", true_space)]
    )
    spaces.append(
        (f"the {d_eff} leading directions of the true offsets (99 % of their energy)", effective)
    )
    for label, space in spaces:
        d = space.shape[1]
        print(f"\nprincipal angles to {label}, degrees")
        for name, basis in (
            (f"ours, expression components 1..{d}", full.expression.basis[:, :d]),
            (f"mixed, components 1..{d} (reference)", mixed_full.shape.basis[:, :d]),
        ):
            angles = np.sort(np.degrees(scipy.linalg.subspace_angles(basis, space)))
            print(f"  {name}: " + " ".join(f"{a:.1f}" for a in angles))

    print("\nemotion classification, leave one subject out (3 classes, nearest class mean)")
    if pose:
        print("  held out: not computed with --align (a pose fit of every training scan)")
    for t in BUDGETS if not pose else ():
        acc = {
            who: float(np.mean([p == e for p, e in zip(predicted[t][who], emotions, strict=True)]))
            for who in ("ours", "mixed")
        }
        print(
            f"  T = {t:3d}: ours (expression coefficients) {100 * acc['ours']:.1f} %, "
            f"mixed ({t} coefficients) {100 * acc['mixed']:.1f} %"
        )
        if t == max(BUDGETS) and acc["ours"] < TARGET_ACCURACY:
            failed.append(f"emotion accuracy {acc['ours']:.3f}")
    for name, c in (
        ("ours, expression", table.expression),
        ("mixed", mixed_coefficients),
    ):
        sep = emotion_separation(c, emotions)
        best = int(np.argmax(sep.fisher))
        aucs = ", ".join(f"{e} {max(sep.separation[:, j]):.3f}" for j, e in enumerate(sep.emotions))
        print(
            f"  thesis-style, in-sample {name}: best Fisher ratio {sep.fisher[best]:.2f} "
            f"(component {best + 1}); best one-vs-rest AUC per emotion: {aucs}"
        )
    return failed


def add_align_argument(parser: argparse.ArgumentParser) -> None:
    """``--align none|rigid|similarity`` (the offsets of ours aligned onto the neutral)."""
    parser.add_argument(
        "--align",
        choices=("none", "rigid", "similarity"),
        default="none",
        help="align each scan onto its subject's neutral before the offset (ours)",
    )


def verdict(failed: list[str], start: float) -> int:
    """Print the time since ``start`` and the targets missed; the exit status."""
    print(f"\ntime {time.perf_counter() - start:.1f} s")
    if failed:
        print("targets missed: " + "; ".join(failed))
        return 1
    print("all targets met")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--prior", choices=("ict", "procedural", "varied"), default="ict")
    parser.add_argument("--subjects", type=int, default=30)
    parser.add_argument("--noise", type=float, default=0.3, help="mm per coordinate")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fit", type=int, default=0, help="synthetic photographs to fit")
    parser.add_argument(
        "--frame",
        choices=("true", "aligned"),
        default="true",
        help="the prior's frame, or each scan aligned onto the mean (the pipeline's)",
    )
    add_align_argument(parser)
    args = parser.parse_args(argv)
    from morphable.synth.registry import load_prior

    if args.prior == "ict":
        if not ICT.is_file():
            print(f"skipped: {ICT} not found")
            return 0
        prior = load_prior(ICT)
    else:
        prior = load_prior(args.prior)  # varied: issue 11's population over the procedural
    start = time.perf_counter()
    noisy, truth, subjects, emotions, tri, true_space = synthesise(
        prior, args.subjects, args.noise, args.seed
    )
    n_points = noisy.shape[1]
    prior_truth, moved = truth.copy(), None
    if args.frame == "aligned":
        moved = aligned_frame(noisy, truth)
    print(
        f"prior {args.prior}: {args.subjects} subjects x {len(EMOTIONS)} emotions, "
        f"{n_points} face vertices, noise {args.noise} mm/coordinate, seed {args.seed}; "
        f"true expression subspace: {true_space.shape[1]} modes; frame {args.frame}, "
        f"offsets aligned: {args.align}"
    )
    failed = evaluate(noisy, truth, subjects, emotions, tri, true_space, align=args.align)
    if moved is not None:
        transfer_figures(noisy, prior_truth, moved, tri, subjects, emotions, args.seed)
    if args.fit > 0:
        failed += fitting(prior, args.subjects, args.fit, args.seed)
    return verdict(failed, start)


if __name__ == "__main__":
    sys.exit(main())

"""NICP refinement of the TPS dense correspondence against synthetic truth (issue 9).

Synthesises ``--subjects`` x 3 emotions from the ICT-FaceKit prior (procedural head when
../shared lacks it), registers them with ``correspond_dataset`` (TPS, ground-truth 3D
landmarks written as mesh-landmark CSVs), then refines every registered mesh with
:func:`morphable.correspond.nicp.refine_registration`: the rest shape is the mean
registered face (``reference.ply``, aligned frame) mapped into each scan's frame, the
first correspondences are the TPS result, landmarks are ``reference.json``'s
``landmark_vertices`` against the scan's 3D landmarks, and the TPS fill
(``filled_vertices``) gets no data term. The refined meshes are written to a second
run folder with the same layout. Then each subject's refined meshes are moved onto the
same skin by texture flow (:func:`morphable.correspond.texture_flow.subject_consensus`,
hub the neutral scan), into a third folder, and all of them pulled along the surface
towards their landmark prediction (:func:`morphable.correspond.landmark_prior.landmark_prior`)
into a fourth: the four runs are what ``morphable correspond`` writes with ``--refine
none``, ``--refine nicp --no-subject-flow --no-landmark-prior``, ``--refine nicp
--no-landmark-prior`` and ``--refine nicp`` (the default), and each is measured with
:func:`morphable.evaluate.correspondence.evaluate_correspondence`.

Prints a table (TPS alone, TPS + NICP, + subject flow, + landmark prior) with CPU
seconds per scan (scan already in memory, one thread; each row adds its stage to the
one above), the correspondence error split into vertices with scan data (covered) and
vertices TPS filled over holes, into the part a subject's scans share (identity) and
the part that varies between them (expression), by region and by emotion. Exits
non-zero if a target is missed by the final run: correspondence error mean <= 1.0 mm
and >= 40 % below TPS, surface distance mean <= 0.3 mm (scan noise 0.2 mm + 0.1 mm),
<= 5 s per scan.

``--generalisation`` also builds tangent-space PCA models from the TPS and the final
correspondences (the aligned-frame shapes :func:`morphable.model.training.load_training_set`
reads) and prints both leave-one-subject-out generalisation curves
(:func:`subject_generalisation`: every face of a held-out subject rebuilt by a model of
the other subjects' faces, mean per-vertex error in mm against K); the final one must be
below TPS at every K (exit non-zero otherwise).

Usage::

    NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \\
        python benchmarks/bench_nicp.py [--subjects 10] [--work DIR] [--generalisation]

``--work DIR`` keeps (and on a second run reuses) the synthetic scans and the TPS run.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from morphable.correspond.nicp import NICPConfig, refine_registration
from morphable.dataset import find_scans
from morphable.evaluate.correspondence import evaluate_correspondence
from morphable.geometry import TexturedMesh
from morphable.io import read_mesh, write_mesh
from morphable.pipeline.correspond import CorrespondConfig, correspond_dataset
from morphable.synth import synthesise_dataset, write_truth_landmarks
from morphable.transforms.similarity import Similarity

ICT = Path(__file__).resolve().parents[2] / "shared/data/ict-facekit/ict_face_model.npz"


def prepare(work: Path, subjects: int, seed: int) -> tuple[Path, Path]:
    """Synthetic scans and their TPS registration (reused when already in ``work``)."""
    data, tps = work / "scans", work / "tps"
    if not (data / "prior.npz").is_file():
        prior = str(ICT) if ICT.exists() else "procedural"
        start = time.perf_counter()
        synthesise_dataset(data, subjects=subjects, seed=seed, prior=prior)
        print(
            f"prior {Path(prior).name}: {subjects} x 3 scans in {time.perf_counter() - start:.0f} s"
        )
    dataset = find_scans(data)
    if not (tps / "correspond.json").is_file():
        folder = work / "truth3d"
        write_truth_landmarks(dataset, folder)
        config = CorrespondConfig(landmarks_dir=folder, landmark_suffix=".csv")
        start = time.perf_counter()
        correspond_dataset(dataset, tps, config)
        print(f"correspond_dataset (TPS): {time.perf_counter() - start:.0f} s")
    return data, tps


def refine_run(
    data: Path, tps: Path, out: Path, config: NICPConfig, *, template: str = "mean"
) -> list[float]:
    """Refine every registered mesh of ``tps`` into ``out``; CPU seconds per scan."""
    dataset = find_scans(data)
    reference = json.loads((tps / "reference.json").read_text())
    landmark_vertices = np.asarray(reference["landmark_vertices"], dtype=np.int64)
    mean_aligned = read_mesh(tps / "reference.ply").points
    (out / "registered").mkdir(parents=True, exist_ok=True)
    shutil.copy(tps / "correspond.json", out / "correspond.json")
    shutil.copy(tps / "reference.json", out / "reference.json")
    shutil.copy(tps / "reference.ply", out / "reference.ply")
    times = []
    for entry in json.loads((tps / "correspond.json").read_text())["registered"]:
        scan_id = entry["scan"]
        summary = json.loads((tps / "registered" / f"{scan_id}.json").read_text())
        registered = read_mesh(tps / "registered" / f"{scan_id}.ply")
        scan = dataset[scan_id].load()
        source = dataset[scan_id].path
        with np.load(source.with_name(source.stem + ".gt.npz")) as truth:
            scan_landmarks = truth["landmarks_3d"].astype(np.float64)
        filled = np.zeros(registered.n_points, dtype=bool)
        filled[np.asarray(summary["filled_vertices"], dtype=np.int64)] = True
        rest = None
        if template == "mean":
            rest = Similarity.from_dict(summary["to_aligned"]).inverse().apply(mean_aligned)
        start = time.process_time()  # CPU seconds: fair on a shared machine
        points, colours = refine_registration(
            registered.points,
            registered.triangles,
            scan,
            landmark_vertices=landmark_vertices,
            scan_landmarks=scan_landmarks,
            template_points=rest,
            filled=filled,
            config=config,
        )
        times.append(time.process_time() - start)
        rgb = np.clip(np.rint(colours * 255), 0, 255).astype(np.uint8)
        write_mesh(
            out / "registered" / f"{scan_id}.ply",
            TexturedMesh(points, registered.triangles, colours=rgb),
        )
        shutil.copy(tps / "registered" / f"{scan_id}.json", out / "registered" / f"{scan_id}.json")
    return times


def flow_run(data: Path, tps: Path, nicp: Path, out: Path) -> dict[str, float]:
    """Subject flow over the refined meshes of ``nicp`` into ``out``; CPU seconds per scan
    (a subject's time shared among its scans), by scan id.

    Each subject's meshes (hub: its neutral scan) go through
    :func:`~morphable.correspond.texture_flow.subject_consensus`; colours are resampled
    from the scans at the moved vertices, as ``morphable correspond`` does.
    """
    from morphable.correspond.reference import ReferenceGrid
    from morphable.correspond.texture_flow import subject_consensus
    from morphable.geometry.closest import closest_points_on_mesh
    from morphable.raster.texture import sample_surface_colours

    dataset = find_scans(data)
    reference = ReferenceGrid.from_dict(json.loads((tps / "reference.json").read_text())["grid"])
    (out / "registered").mkdir(parents=True, exist_ok=True)
    for name in ("correspond.json", "reference.json", "reference.ply"):
        shutil.copy(nicp / name, out / name)
    entries = json.loads((nicp / "correspond.json").read_text())["registered"]
    by_subject: dict[str, list[str]] = {}
    for entry in entries:
        by_subject.setdefault(entry["subject"], []).append(entry["scan"])
    times = {}
    for members in by_subject.values():
        meshes = [read_mesh(nicp / "registered" / f"{k}.ply") for k in members]
        scans = [dataset[k].load() for k in members]
        neutral = [k for k, m in enumerate(members) if dataset[m].emotion == "neutral"]
        start = time.process_time()
        moved = subject_consensus(
            scans,
            [m.points for m in meshes],
            reference,
            hub=neutral[0] if neutral else 0,
        )
        colours = [
            sample_surface_colours(scan, closest_points_on_mesh(scan.points, scan.triangles, p))
            for scan, p in zip(scans, moved, strict=True)
        ]
        times.update(dict.fromkeys(members, (time.process_time() - start) / len(members)))
        for scan_id, mesh, points, rgb in zip(members, meshes, moved, colours, strict=True):
            write_moved(nicp, out, scan_id, TexturedMesh(points, mesh.triangles), rgb)
    return times


def write_moved(source: Path, out: Path, scan_id: str, mesh: TexturedMesh, rgb) -> None:
    """Write ``out/registered/<scan_id>.ply`` (``mesh`` with colours ``rgb``, (N, 3) in
    [0, 1]) and copy the scan's summary ``.json`` from the run ``source``."""
    rgb = np.clip(np.rint(np.asarray(rgb) * 255), 0, 255).astype(np.uint8)
    target = out / "registered" / f"{scan_id}.ply"
    target.parent.mkdir(parents=True, exist_ok=True)
    write_mesh(target, TexturedMesh(mesh.points, mesh.triangles, colours=rgb))
    shutil.copy(source / "registered" / f"{scan_id}.json", target.with_suffix(".json"))


def prior_run(data: Path, tps: Path, flow: Path, out: Path) -> dict[str, float]:
    """Landmark prior over the meshes of ``flow`` into ``out``; CPU seconds per scan (the
    population's regression shared among the scans, plus each scan's colour resampling),
    by scan id.

    All meshes go through :func:`~morphable.correspond.landmark_prior.landmark_prior`
    (subjects as groups, ``reference.json``'s ``landmark_vertices``); colours are
    resampled from the scans at the moved vertices, as ``morphable correspond`` does.
    """
    from morphable.correspond.landmark_prior import landmark_prior
    from morphable.geometry.closest import closest_points_on_mesh
    from morphable.raster.texture import sample_surface_colours

    dataset = find_scans(data)
    reference = json.loads((tps / "reference.json").read_text())
    landmark_vertices = np.asarray(reference["landmark_vertices"], dtype=np.int64)
    (out / "registered").mkdir(parents=True, exist_ok=True)
    for name in ("correspond.json", "reference.json", "reference.ply"):
        shutil.copy(flow / name, out / name)
    entries = json.loads((flow / "correspond.json").read_text())["registered"]
    ids = [entry["scan"] for entry in entries]
    meshes = [read_mesh(flow / "registered" / f"{k}.ply") for k in ids]
    start = time.process_time()
    moved, _ = landmark_prior(
        [m.points for m in meshes],
        meshes[0].triangles,
        landmark_vertices,
        [entry["subject"] for entry in entries],
    )
    shared = (time.process_time() - start) / len(ids)
    times = {}
    for scan_id, mesh, points in zip(ids, meshes, moved, strict=True):
        scan = dataset[scan_id].load()
        start = time.process_time()
        rgb = sample_surface_colours(
            scan, closest_points_on_mesh(scan.points, scan.triangles, points)
        )
        times[scan_id] = shared + time.process_time() - start
        write_moved(flow, out, scan_id, TexturedMesh(points, mesh.triangles), rgb)
    return times


def subject_generalisation(
    shapes: np.ndarray, subjects: list[str], ks: list[int]
) -> tuple[np.ndarray, np.ndarray]:
    """Leave-one-subject-out generalisation curve of tangent-space PCA models.

    Parameters
    ----------
    shapes : (k, N, 3) float
        Faces in correspondence, mm (aligned frame).
    subjects : list of str
        Subject of each face; all faces of a subject are held out together (a subject's
        other emotions would otherwise be in the model that rebuilds it).
    ks : list of int
        Numbers of components.

    Returns
    -------
    mean, standard_error : (len(ks),) float64
        Mean per-vertex distance between each held-out face and its rebuild with its
        first K components (eq. 7.2), mm, over all faces; standard error over subjects.
    """
    from morphable.model.model import submodel_from_pca
    from morphable.model.pca import fit_pca

    x = shapes.reshape(len(shapes), -1)
    labels = np.asarray(subjects)
    per_subject = []
    for subject in sorted(set(subjects)):
        held = labels == subject
        pca = fit_pca(x[~held], tangent=True, n_components=max(ks), route="gram")
        model = submodel_from_pca(pca)
        errors = np.empty((int(held.sum()), len(ks)))
        for i, face in enumerate(x[held]):
            for j, k in enumerate(ks):
                rebuilt = model.reconstruct(face, n_components=min(k, model.n_components))
                errors[i, j] = np.linalg.norm((rebuilt - face).reshape(-1, 3), axis=1).mean()
        per_subject.append(errors.mean(axis=0))
    per_subject = np.stack(per_subject)
    return per_subject.mean(axis=0), per_subject.std(axis=0, ddof=1) / np.sqrt(len(per_subject))


def generalisation_table(runs: dict[str, Path]) -> bool:
    """Print the runs' leave-one-subject-out curves side by side (the first is TPS, the
    last the final correspondence); True when the last is below the first at every K."""
    from morphable.model.training import load_training_set

    data = {name: load_training_set(run)[0] for name, run in runs.items()}
    first = next(iter(data.values()))
    if any(d.ids != first.ids for d in data.values()):
        raise SystemExit("the runs hold different scans")
    n_subjects = len(set(first.subjects))
    # a model of the other subjects has at most (faces - faces of one subject - 1) modes
    most = len(first.ids) - len(first.ids) // n_subjects - 1
    ks = [k for k in (1, 2, 3, 5, 10, 15, 20, 30, 40, 60, 80) if k <= most]
    ks = ks if ks and ks[-1] == most else [*ks, most]
    start = time.perf_counter()
    curves = {n: subject_generalisation(d.shapes, list(d.subjects), ks) for n, d in data.items()}
    print(
        f"generalisation, leave-one-subject-out ({n_subjects} subjects, {len(first.ids)}"
        f" faces, tangent-space PCA, {time.perf_counter() - start:.0f} s):"
        " mean per-vertex error of held-out faces, mm (+- standard error over subjects);"
        " ratio: last / first"
    )
    print(f"{'K':>4} " + " ".join(f"{name:>15}" for name in curves) + f" {'ratio':>6}")
    means = np.stack([mean for mean, _ in curves.values()])
    errors = np.stack([se for _, se in curves.values()])
    for j, k in enumerate(ks):
        pairs = zip(means[:, j], errors[:, j], strict=True)
        cells = " ".join(f"{m:9.3f} +-{e:4.2f}" for m, e in pairs)
        print(f"{k:4d} {cells} {means[-1, j] / means[0, j]:6.3f}")
    return bool(np.all(means[-1] < means[0]))


def row(name: str, ev, times=None) -> str:
    c, s, sc = ev.correspondence, ev.surface, ev.surface_covered
    t = "" if times is None else f" {statistics.median(times):8.2f} {max(times):6.2f}"
    return (
        f"{name:16} {c.mean:9.3f} {c.median:7.3f} {c.p95:7.3f} {s.mean:9.3f} {s.p95:8.3f}"
        f" {sc.mean:9.3f}{t}"
    )


def error_vectors(run: Path, data: Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Per-vertex correspondence error vectors of a run, canonical frame.

    The same errors as :func:`evaluate_correspondence`, recomputed from its per-vertex
    definition: registered vertex minus the true surface point at its prior location.

    Returns
    -------
    diff : (k, N, 3) float64
        Error vectors, mm.
    covered : (k, N) bool
        Vertices with scan data (not filled by TPS).
    subjects : list of str
        Subject of each scan.
    """
    from morphable.geometry.closest import closest_points_on_mesh

    entries = json.loads((run / "correspond.json").read_text())["registered"]
    with np.load(data / "prior.npz") as prior:
        triangles = prior["triangles"].astype(np.int64)
    reg, tru, covered = [], [], []
    for entry in entries:
        source = Path(entry["source"])
        with np.load(source.with_name(source.stem + ".gt.npz")) as truth:
            points, rotation, translation = truth["points"], truth["rotation"], truth["translation"]
        mesh = read_mesh(run / "registered" / f"{entry['scan']}.ply")
        summary = json.loads((run / "registered" / f"{entry['scan']}.json").read_text())
        mask = np.ones(mesh.n_points, dtype=bool)
        mask[np.asarray(summary["filled_vertices"], dtype=np.int64)] = False
        reg.append((mesh.points - translation) @ rotation)
        tru.append((points - translation) @ rotation)
        covered.append(mask)
    reg, tru, covered = np.stack(reg), np.stack(tru), np.stack(covered)
    location = closest_points_on_mesh(tru.mean(axis=0), triangles, reg.mean(axis=0))
    true_at = np.einsum("nc,kncd->knd", location.barycentric, tru[:, triangles[location.triangles]])
    return reg - true_at, covered, [str(entry.get("subject", "")) for entry in entries]


def covered_split(diff: np.ndarray, covered: np.ndarray) -> tuple[float, float, float]:
    """Correspondence error mean on covered and on filled vertices, and the filled fraction."""
    errors = np.linalg.norm(diff, axis=2)
    filled = errors[~covered]
    return (
        float(errors[covered].mean()),
        float(filled.mean()) if filled.size else np.nan,
        float((~covered).mean()),
    )


def subject_parts(diff: np.ndarray, subjects: list[str]) -> tuple[float, float]:
    """Split the error into what a subject's scans share and what varies between them.

    Returns
    -------
    shared, within : float
        Mean length, mm, of each subject's mean error vector (per vertex, over its scans:
        the part identity causes, which a subject's expressions all inherit) and of each
        scan's deviation from it (the part expression causes). A registration that put
        every scan of a subject on the same skin points would leave only ``shared``.
    """
    labels = np.asarray(subjects)
    shared = np.empty_like(diff)
    for subject in set(subjects):
        rows = labels == subject
        shared[rows] = diff[rows].mean(axis=0)
    return (
        float(np.linalg.norm(shared, axis=2).mean()),
        float(np.linalg.norm(diff - shared, axis=2).mean()),
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=10)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--work", type=Path, default=None)
    parser.add_argument("--node-spacing", type=float, default=NICPConfig().node_spacing)
    parser.add_argument(
        "--generalisation",
        action="store_true",
        help="also compare the generalisation of models built from both correspondences",
    )
    args = parser.parse_args()
    names = ("TPS", "TPS + NICP", "+ subject flow", "+ landmark prior")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp) if args.work is None else args.work
        data, tps = prepare(work, args.subjects, args.seed)
        config = NICPConfig(node_spacing=args.node_spacing)
        nicp, flow, final = (Path(tmp) / name for name in ("nicp", "flow", "prior"))
        nicp_times = refine_run(data, tps, nicp, config)
        flow_by_scan = flow_run(data, tps, nicp, flow)
        prior_by_scan = prior_run(data, tps, flow, final)
        entries = json.loads((nicp / "correspond.json").read_text())["registered"]
        order = [entry["scan"] for entry in entries]
        flow_times = [a + flow_by_scan[k] for a, k in zip(nicp_times, order, strict=True)]
        times = [a + prior_by_scan[k] for a, k in zip(flow_times, order, strict=True)]
        # the first NICP includes numba compilation
        nicp_times, flow_times, times = (
            t[1:] if len(t) > 1 else t for t in (nicp_times, flow_times, times)
        )
        runs = (tps, nicp, flow, final)
        evaluations = [evaluate_correspondence(run, data) for run in runs]
        vectors = [error_vectors(run, data) for run in runs]
        split = [covered_split(diff, covered) for diff, covered, _ in vectors]
        parts = [subject_parts(diff, subjects) for diff, _, subjects in vectors]
        general_ok = (
            generalisation_table(dict(zip(names, runs, strict=True)))
            if args.generalisation
            else True
        )
    ev_tps, ev_final = evaluations[0], evaluations[-1]
    print(f"{ev_tps.n_scans} scans; NICP {config}")
    print(
        f"{'run':16} {'corr mean':>9} {'median':>7} {'p95':>7} {'surf mean':>9} {'surf p95':>8}"
        f" {'surf cov':>9} {'cpu s':>8} {'max':>6}"
    )
    cpu = (None, nicp_times, flow_times, times)
    for name, evaluation, seconds in zip(names, evaluations, cpu, strict=True):
        print(row(name, evaluation, seconds))
    print(
        "correspondence error mean / TPS's: "
        + ", ".join(
            f"{n} {e.correspondence.mean / ev_tps.correspondence.mean:.3f}"
            for n, e in zip(names[1:], evaluations[1:], strict=True)
        )
        + " (CPU s per scan, median: subject flow"
        f" {statistics.median(flow_by_scan.values()):.2f}, landmark prior"
        f" {statistics.median(prior_by_scan.values()):.2f})"
    )
    print(
        "correspondence error mean, vertices with scan data / filled by TPS (fraction filled "
        f"{split[0][2]:.3f}): "
        + ", ".join(f"{n} {c:.3f} / {f:.3f}" for n, (c, f, _) in zip(names, split, strict=True))
    )
    print(
        "correspondence error shared by a subject's scans / varying between them, mm: "
        + ", ".join(f"{n} {a:.3f} / {b:.3f}" for n, (a, b) in zip(names, parts, strict=True))
    )
    print("correspondence error by region, mm (" + " -> ".join(names) + "):")
    for region in ev_final.by_region:
        values = " -> ".join(f"{e.by_region[region].mean:6.3f}" for e in evaluations)
        print(f"  {region:22} {values}")
    print("by emotion (" + " -> ".join(names) + "):")
    for emotion in ev_final.by_emotion:
        values = " -> ".join(f"{e.by_emotion[emotion].mean:6.3f}" for e in evaluations)
        print(f"  {emotion:22} {values}")
    ratio = ev_final.correspondence.mean / ev_tps.correspondence.mean
    checks = {
        "corr mean <= 1.0 mm": ev_final.correspondence.mean <= 1.0,
        "corr mean <= 0.6 x TPS": ratio <= 0.6,
        "surface mean <= 0.3 mm": ev_final.surface.mean <= 0.3,
        "<= 5 s/scan": statistics.median(times) <= 5.0,
    }
    if args.generalisation:
        checks["final model generalises better at every K"] = general_ok
    for name, met in checks.items():
        print(f"target {name}: {'met' if met else 'MISSED'}")
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())

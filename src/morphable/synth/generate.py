"""Synthesise a dataset of textured scans with ground truth, in the BU-4DFE layout.

Layout written under ``out`` (every file atomically)::

    F001/Neutral/000.obj  000.mtl  000.png     (or 000.wrl + 000.bmp)
    F001/Neutral/000.gt.npz  000.gt.pts  000.gt.json  000.gt.ply
    F001/Happy/...
    M001/...
    manifest.csv     path, subject, emotion (paths relative to ``out``, "/"-separated)
    synth.json       the parameters of the run
    prior.npz        the prior's topology: template points, triangles, face mask,
                     landmark vertex indices (and source_vertices for a cut-down prior)

Subjects alternate female / male and are numbered separately, as in BU-4DFE (subject
index 0 is F001, 1 is M001, 2 is F002, ...). Emotion folders are capitalised. Everything
is seeded: a subject's identity and albedo from ``default_rng([seed, subject, 0])``, a
scan's expression, pose, light and imperfections from
``default_rng([seed, subject, 1 + emotion code])`` (the emotion's position in
:data:`~morphable.synth.priors.EMOTIONS`), so any subset of subjects or emotions
reproduces the same files.

Ground truth (``<stem>.gt.*``, never read by the pipeline; discovery ignores stems ending
in ``.gt``): ``.gt.pts`` the 68 landmarks in texture pixels (the anatomical points,
``landmarks_2d``: the same prior vertices in every scan, as correspondence needs),
``.gt.json`` human-readable metadata, ``.gt.ply`` the true mesh (prior topology, scan
frame, albedo as vertex colours), and ``.gt.npz`` arrays:

======================  ===============  ==============================================
``points``              (n, 3) float64   true mesh on the prior topology, scan frame, mm
``triangle``            (p,) int32       true prior triangle of each scan vertex
``barycentric``         (p, 3) float64   its barycentric coordinates (before noise)
``noise``               (p,) float64     signed depth noise along the ray, mm
``pixel``               (p, 2) int32     photograph pixel (x, y) of each scan vertex
``landmarks_3d``        (68, 3) float64  iBUG landmarks, scan frame, mm
``landmarks_2d``        (68, 2) float64  in texture pixels (0-based, centres at integers)
``landmarks_visible``   (68,) bool       False where self-occluded or facing away
``annotation_2d``       (68, 2) float64  the 68 points as an iBUG / 300-W annotator
                                         marks them in the photograph, texture pixels:
                                         ``landmarks_2d`` except the cheek contour (0-4,
                                         12-16), on the visible face outline (landmark
                                         marching, ``scanner._outline_landmarks``)
``annotation_3d``       (68, 3) float64  the visible true-surface point under each, mm
``annotation_visible``  (68,) bool       ``landmarks_visible``; contour: outline seen
``landmark_vertices``   (68,) int64      prior vertex of each landmark
``identity``            (k,) float64     identity coefficients
``expression``          (j,) float64     expression intensities
``expression_names``    (j,) str
``rotation``            (3, 3) float64   ``p_scan = rotation @ p_canonical + translation``
``translation``         (3,) float64     mm
``euler_deg``           (3,) float64     pitch, yaw, roll (conventions' order)
``albedo``              (n, 3) uint8     the subject's albedo at the prior's vertices
``intrinsics``          (3, 3) float64   see :class:`~morphable.synth.scanner.ScannerConfig`
``camera_centre``       (3,) float64     scan frame, mm; the camera looks along -z
``image_size``          (2,) int64       width, height of the photograph
``emotion``             str
``subject``             str
``prior``               str
======================  ===============  ==============================================

With hard ``conditions`` (:mod:`~morphable.synth.conditions`), also ``<stem>.annot.pts``
(the annotator's 68 clicks, texture pixels, if ``annotator``) and in ``.gt.npz``:

==========================  ===========  ==============================================
``source``                  (p,) int8    0 face (``triangle``, ``barycentric`` exact),
                                         1 hair / shoulders, 2 flying pixel; for 1 and
                                         2 ``triangle`` is -1, ``barycentric`` and
                                         ``noise`` 0
``absent_triangles``        (m,) bool    prior triangles of the lip gap: no surface
``unscanned_triangles``     (m,) bool    prior triangles of the eye holes: surface the
                                         scanner did not return
``annotator_2d``            (68, 2)      the clicks, texture pixels
``annotator_on_surface``    (68,) bool   the click's pixel is in a scan triangle
``annotator_offset_px``     (68,)        its distance to the textured surface, pixels
==========================  ===========  ==============================================

and ``synth.json`` and each ``.gt.json`` record the conditions (``.gt.json`` also counts
the vertices by source, the gap and eye-hole triangles and the clicks off the surface).
"""

from __future__ import annotations

import csv
import io
import json
import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from morphable.geometry import Landmarks, TexturedMesh
from morphable.io import write_mesh
from morphable.io.atomic import atomic_write
from morphable.io.landmarks import write_landmarks
from morphable.synth.conditions import (
    CONDITIONS_STREAM,
    ScanConditions,
    imperfections,
    mouth_opens,
    open_mouth,
)
from morphable.synth.priors import (
    FaceInstance,
    FacePrior,
    check_emotions,
    emotion_code,
)
from morphable.synth.registry import load_prior, prior_spec
from morphable.synth.scanner import ScannerConfig, scan

__all__ = [
    "FORMATS",
    "subject_id",
    "synthesise_dataset",
    "synthesise_scan",
    "write_truth_landmarks",
]

#: Values of ``format``: every scan OBJ, every scan VRML, or alternating per scan
#: (``mixed``: OBJ where subject index + emotion code is even, else VRML).
FORMATS = ("obj", "wrl", "mixed")
_STEM = "000"  # one frame per emotion sequence


def write_truth_landmarks(scans: Iterable, folder: str | os.PathLike) -> Path:
    """Write each scan's true 3D landmarks as ``folder/<scan id>.csv`` (mesh landmarks).

    For correspondence with ground-truth landmarks:
    ``CorrespondConfig(landmarks_dir=folder, landmark_suffix=".csv")``.

    Parameters
    ----------
    scans : iterable of morphable.dataset.Scan
        Synthetic scans, each with its ``<stem>.gt.npz`` beside it.
    folder : path-like

    Returns
    -------
    Path
        ``folder``.
    """
    folder = Path(folder)
    for item in scans:
        with np.load(item.path.with_name(item.path.stem + ".gt.npz")) as truth:
            points = truth["landmarks_3d"]
        write_landmarks(folder / f"{item.id}.csv", Landmarks(points, space="mesh"))
    return folder


def subject_id(index: int) -> str:
    """BU-4DFE-style id of subject ``index``: F001, M001, F002, M002, ...

    Examples
    --------
    >>> [subject_id(i) for i in range(4)]
    ['F001', 'M001', 'F002', 'M002']
    """
    return f"{'FM'[index % 2]}{index // 2 + 1:03d}"


def _suffix(fmt: str, subject: int, emotion: str) -> str:
    if fmt == "mixed":
        return ("obj", "wrl")[(subject + emotion_code(emotion)) % 2]
    return fmt


@lru_cache(maxsize=2)
def _prior(spec: str) -> FacePrior:
    return load_prior(spec)


@dataclass(frozen=True)
class _Job:
    out: Path
    prior: str
    seed: int
    subject: int
    emotion: str
    suffix: str
    scanner: ScannerConfig = field(default_factory=ScannerConfig)
    conditions: ScanConditions = field(default_factory=ScanConditions)


@dataclass(frozen=True)
class _Written:
    path: Path
    subject: str
    emotion: str
    n_points: int
    n_triangles: int


def synthesise_scan(
    prior: FacePrior,
    *,
    seed: int,
    subject: int,
    emotion: str,
    scanner: ScannerConfig | None = None,
    conditions: ScanConditions | str | None = None,
):
    """One synthetic scan (in memory): ``(SyntheticScan, FaceInstance)``.

    The seeding is that of :func:`synthesise_dataset` (module docstring), so this returns
    exactly the scan that the dataset holds for ``subject`` and ``emotion``. With active
    ``conditions`` (:mod:`~morphable.synth.conditions`) their draws come from a stream of
    their own, ``default_rng([seed, subject, 1 + emotion code, CONDITIONS_STREAM])``.
    """
    code = emotion_code(emotion)
    subject_rng = np.random.default_rng([seed, subject, 0])
    identity = prior.sample_identity(subject_rng)
    albedo = prior.albedo(subject_rng)
    rng = np.random.default_rng([seed, subject, 1 + code])
    expression = prior.expression(emotion, rng)
    hard = None
    if isinstance(conditions, str):
        conditions = ScanConditions.preset(conditions)
    if conditions is not None and conditions.active:
        condition_rng = np.random.default_rng([seed, subject, 1 + code, CONDITIONS_STREAM])
        names = tuple(getattr(prior, "expression_names", ()))
        if mouth_opens(subject, code, conditions.open_mouths, seed=seed):
            expression = open_mouth(expression, names, condition_rng)
        points = prior.shape(identity, expression)
        closed = prior.shape(identity, np.zeros_like(expression))
        hard = imperfections(conditions, prior.topology, closed, points, albedo, condition_rng)
    else:
        points = prior.shape(identity, expression)
    result = scan(points, prior.topology, albedo, rng, config=scanner, imperfections=hard)
    instance = FaceInstance(identity, expression, emotion, points, albedo)
    return result, instance


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    with atomic_write(path, "wb") as handle:
        handle.write(buffer.getbuffer())


def _write_json(path: Path, data: dict) -> None:
    with atomic_write(path, "w") as handle:
        json.dump(data, handle, indent=2)
        handle.write("\n")


def _hard_summary(truth, conditions: ScanConditions) -> dict:
    """The ``.gt.json`` lines of a scan with conditions."""
    source = truth.source
    summary = {
        "conditions": asdict(conditions),
        "vertices_on_face": int((source == 0).sum()),
        "vertices_beyond_face": int((source == 1).sum()),
        "vertices_flying": int((source == 2).sum()),
        "lip_gap_triangles": int(truth.absent_triangles.sum()),
        "eye_hole_triangles": int(truth.unscanned_triangles.sum()),
    }
    if truth.annotator_2d is not None:
        summary["annotator_points_off_surface"] = int((~truth.annotator_on_surface).sum())
    return summary


def _run(job: _Job) -> _Written:
    prior = _prior(job.prior)
    result, instance = synthesise_scan(
        prior,
        seed=job.seed,
        subject=job.subject,
        emotion=job.emotion,
        scanner=job.scanner,
        conditions=job.conditions,
    )
    sid = subject_id(job.subject)
    folder = job.out / sid / job.emotion.capitalize()
    mesh_path = folder / f"{_STEM}.{job.suffix}"
    write_mesh(mesh_path, result.mesh)

    truth, config, pose = result.truth, job.scanner, result.truth.pose
    albedo = instance.albedo.vertex_colours(prior.topology.points)
    names = getattr(prior, "expression_names", ())
    hard = {}
    if truth.source is not None:
        hard = {
            "source": truth.source,
            "absent_triangles": truth.absent_triangles,
            "unscanned_triangles": truth.unscanned_triangles,
        }
    if truth.annotator_2d is not None:
        hard.update(
            annotator_2d=truth.annotator_2d,
            annotator_on_surface=truth.annotator_on_surface,
            annotator_offset_px=truth.annotator_offset_px,
        )
        write_landmarks(
            folder / f"{_STEM}.annot.pts", Landmarks(truth.annotator_2d, space="image")
        )
    _save_npz(
        folder / f"{_STEM}.gt.npz",
        {
            "points": truth.points,
            "triangle": truth.triangle.astype(np.int32),
            "barycentric": truth.barycentric,
            "noise": truth.noise,
            "pixel": truth.pixel.astype(np.int32),
            "landmarks_3d": truth.landmarks_3d,
            "landmarks_2d": truth.landmarks_2d,
            "landmarks_visible": truth.landmarks_visible,
            "annotation_2d": truth.annotation_2d,
            "annotation_3d": truth.annotation_3d,
            "annotation_visible": truth.annotation_visible,
            "landmark_vertices": prior.topology.landmarks,
            "identity": instance.identity,
            "expression": instance.expression,
            "expression_names": np.array(names, dtype=str),
            "rotation": pose.rotation,
            "translation": pose.translation,
            "euler_deg": np.array([pose.pitch, pose.yaw, pose.roll]),
            "albedo": albedo,
            "intrinsics": config.intrinsics,
            "camera_centre": np.asarray(config.camera_centre, dtype=np.float64),
            "image_size": np.array([config.width, config.height]),
            "emotion": np.array(job.emotion),
            "subject": np.array(sid),
            "prior": np.array(prior.name),
            **hard,
        },
    )
    write_landmarks(folder / f"{_STEM}.gt.pts", Landmarks(truth.landmarks_2d, space="image"))
    true_mesh = TexturedMesh(
        points=truth.points, triangles=prior.topology.triangles, colours=albedo
    )
    write_mesh(folder / f"{_STEM}.gt.ply", true_mesh)
    _write_json(
        folder / f"{_STEM}.gt.json",
        {
            "scan": mesh_path.name,
            "subject": sid,
            "sex": "female" if sid.startswith("F") else "male",
            "emotion": job.emotion,
            "prior": prior.name,
            "seed": job.seed,
            "pose": {
                "pitch_deg": pose.pitch,
                "yaw_deg": pose.yaw,
                "roll_deg": pose.roll,
                "translation_mm": pose.translation.tolist(),
                "rotation": pose.rotation.tolist(),
                "frame": "p_scan = rotation @ p_canonical + translation",
            },
            "camera": {
                "focal_px": config.focal,
                "principal_point_px": [(config.width - 1) / 2.0, (config.height - 1) / 2.0],
                "centre_mm": list(config.camera_centre),
                "looks_along": "-z",
                "image_size": [config.width, config.height],
            },
            "expression": {
                n: round(float(v), 4) for n, v in zip(names, instance.expression, strict=True) if v
            },
            "depth_noise_mm": config.depth_noise,
            "vertices": result.mesh.n_points,
            "triangles": result.mesh.n_triangles,
            "landmarks_visible": int(truth.landmarks_visible.sum()),
            **(_hard_summary(truth, job.conditions) if truth.source is not None else {}),
        },
    )
    return _Written(
        path=mesh_path.relative_to(job.out),
        subject=sid,
        emotion=job.emotion,
        n_points=result.mesh.n_points,
        n_triangles=result.mesh.n_triangles,
    )


def synthesise_dataset(
    out: str | os.PathLike,
    *,
    subjects: int,
    emotions: Sequence[str] = ("neutral", "happy", "sad"),
    seed: int = 0,
    prior: str | os.PathLike = "procedural",
    format: str = "obj",
    progress: Callable[[int, int], None] | None = None,
    workers: int | None = None,
    scanner: ScannerConfig | None = None,
    conditions: ScanConditions | str | None = None,
) -> list[Path]:
    """Write synthetic textured scans with ground truth in the BU-4DFE layout.

    Parameters
    ----------
    out : path-like
        Output folder (created; existing files of the same names are replaced).
    subjects : int
        Number of subjects (>= 1).
    emotions : sequence of str
        Emotions per subject, from :data:`~morphable.synth.priors.EMOTIONS`.
    seed : int
        Same seed, same files.
    prior : str or path-like
        ``"procedural"`` (built in), ``"varied"`` (smooth random deformations of it, a
        population outside the procedural and ICT range), the path of an ICT-FaceKit
        ``.npz``, or ``"varied:<path>"`` (the varied population over that model); see
        :func:`~morphable.synth.registry.load_prior`.
    format : {"obj", "wrl", "mixed"}
        Mesh format; ``"mixed"`` alternates per scan (deterministically).
    progress : callable, optional
        Called as ``progress(done, total)`` after each scan.
    workers : int, optional
        Processes to use (default: up to 2, as many as there are CPUs); 1 runs inline.
        Workers are spawned, so a script calling this with ``workers > 1`` needs the
        usual ``if __name__ == "__main__":`` guard. The files do not depend on it.
    scanner : ScannerConfig, optional
        Camera and imperfection settings.
    conditions : ScanConditions or str, optional
        Hard conditions (:mod:`~morphable.synth.conditions`) or the name of a preset
        (``"none"``, ``"hard"``). None or ``"none"``: the plain scanner, and the files
        are those of a run without the argument.

    Returns
    -------
    list of Path
        The scan files written, in subject-then-emotion order.

    Raises
    ------
    ValueError
        For a bad argument (unknown emotion or format, subjects < 1).
    morphable.errors.FormatError
        If the prior file cannot be read.

    Examples
    --------
    >>> import tempfile
    >>> out = Path(tempfile.mkdtemp())
    >>> paths = synthesise_dataset(out, subjects=1, emotions=["happy"], workers=1)
    >>> [p.relative_to(out).as_posix() for p in paths]
    ['F001/Happy/000.obj']
    >>> sorted(p.name for p in paths[0].parent.iterdir())  # doctest: +NORMALIZE_WHITESPACE
    ['000.gt.json', '000.gt.npz', '000.gt.ply', '000.gt.pts', '000.mtl', '000.obj',
     '000.png']
    """
    out = Path(out)
    if isinstance(subjects, bool) or not isinstance(subjects, int) or subjects < 1:
        raise ValueError(f"subjects must be a positive integer, got {subjects!r}")
    if format not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {format!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    names = check_emotions(emotions)
    if not names:
        raise ValueError("no emotions given")
    spec = prior_spec(prior)
    face_prior = _prior(spec)
    known = getattr(face_prior, "emotions", names)
    for e in names:
        if e not in known:
            raise ValueError(f"prior {face_prior.name!r} cannot make {e!r}; it makes {known}")
    config = scanner or ScannerConfig()
    seed = int(seed)
    if conditions is None or isinstance(conditions, str):
        conditions = ScanConditions.preset(conditions or "none")

    jobs = [
        _Job(out, spec, seed, s, e, _suffix(format, s, e), config, conditions)
        for s in range(subjects)
        for e in names
    ]
    if workers is None:
        workers = min(2, os.cpu_count() or 1, len(jobs))
    written: dict[int, _Written] = {}
    total = len(jobs)
    if progress:
        progress(0, total)
    if workers <= 1:
        for k, job in enumerate(jobs):
            written[k] = _run(job)
            if progress:
                progress(len(written), total)
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            futures = {pool.submit(_run, job): k for k, job in enumerate(jobs)}
            for future in as_completed(futures):
                written[futures[future]] = future.result()
                if progress:
                    progress(len(written), total)
    results = [written[k] for k in range(total)]

    topology = face_prior.topology
    extra = {}
    if getattr(face_prior, "source_vertices", None) is not None:
        extra["source_vertices"] = face_prior.source_vertices
    _save_npz(
        out / "prior.npz",
        {
            "name": np.array(face_prior.name),
            "points": topology.points,
            "triangles": topology.triangles,
            "face_mask": topology.face_mask,
            "landmarks": topology.landmarks,
            "expression_names": np.array(getattr(face_prior, "expression_names", ()), str),
            **extra,
        },
    )
    text = io.StringIO(newline="")
    table = csv.writer(text, lineterminator="\n")
    table.writerow(["path", "subject", "emotion"])
    for r in results:
        table.writerow([r.path.as_posix(), r.subject, r.emotion])
    with atomic_write(out / "manifest.csv", "w", newline="") as handle:
        handle.write(text.getvalue())
    _write_json(
        out / "synth.json",
        {
            "generator": "morphable.synth",
            "subjects": subjects,
            "emotions": list(names),
            "seed": seed,
            "prior": face_prior.name,
            "prior_source": None if spec == "procedural" else spec,
            "format": format,
            "scanner": asdict(config),
            **({"conditions": asdict(conditions)} if conditions.active else {}),
            "scans": total,
            "vertices": {
                "min": min(r.n_points for r in results),
                "max": max(r.n_points for r in results),
                "mean": round(float(np.mean([r.n_points for r in results])), 1),
            },
        },
    )
    return [out / r.path for r in results]

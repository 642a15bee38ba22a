"""``morphable correspond``: a dataset with landmarks -> registered meshes on one topology.

The stage driver: it runs the correspondence algorithms (:mod:`morphable.correspond`)
over a dataset, as a sequence of short stages, and writes the output folder through its
owner, :mod:`morphable.correspond.folder` (the artefacts are listed there).

1. **landmarks** (per scan, tasks): parse the scan once, check it, find its 3D landmarks
   (:func:`~morphable.correspond.inputs.scan_landmarks`); the parsed arrays wait on disk
   for the later tasks of the stage (:mod:`morphable.pipeline.items`).
2. **alignment**: GPA of the landmarks with missing points, outliers made missing; the
   cylindrical unwrap and the reference grid.
3. **registration** (per scan, tasks): flatten, warp, resample
   (:func:`~morphable.correspond.dense.register_scan`); each registration goes to disk as
   it finishes and its sums are added in scan order (:mod:`morphable.pipeline.spill`).
4. **fill**: the template and the prediction of unobserved vertices.
5. **refinement**: the steps of :func:`~morphable.pipeline.steps.refinement_steps`, in order.
6. **writing**: ``registered/``, ``reference.*``, ``correspond.json``.

Memory is bounded in the number of scans: only landmarks and per-vertex sums stay in
memory (a refinement still holds every filled registration for its tasks).
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from morphable.alignment.gpa import post_align
from morphable.alignment.incomplete import IncompleteGPAResult, gpa_incomplete
from morphable.alignment.symmetry import symmetric_mean
from morphable.correspond.checks import (
    check_landmarks,
    check_scan_mesh,
    landmark_outliers,
    landmark_shortfall,
    outliers_to_keep,
)
from morphable.correspond.completion import CompletionConfig, fit_completion, training_rows
from morphable.correspond.config import CorrespondConfig
from morphable.correspond.contour import march_contour
from morphable.correspond.dense import (
    ObservationConfig,
    Registration,
    fill_from_template,
    register_scan,
)
from morphable.correspond.folder import (
    CorrespondSummary,
    ReferenceRecord,
    RegisteredRecord,
    write_reference,
    write_registered,
    write_summary,
)
from morphable.correspond.inputs import (
    LIFT_MAX_MM,
    STATUS_GIVEN,
    STATUS_LIFTED,
    contour_semilandmarks,
    enclosed_by_texture,
    landmark_path,
    landmark_smoothing,
    liftable,
    scan_landmarks,
    scan_unit_scale,
)
from morphable.correspond.reference import ReferenceGrid, build_reference
from morphable.dataset import Dataset
from morphable.errors import MorphableError
from morphable.flatten.unwrap import fit_cylindrical_unwrap
from morphable.geometry import TexturedMesh
from morphable.geometry.landmarks import IBUG_68_MIRROR
from morphable.geometry.plausibility import PlausibilityCheck
from morphable.landmarks.texture_camera import fit_texture_camera
from morphable.pipeline.cache import Cached, digest
from morphable.pipeline.executor import iter_items, map_items
from morphable.pipeline.items import (
    LandmarkResult,
    RegisterItem,
    ScanRef,
    keep_mesh,
    mesh_content,
    scaled_mesh,
)
from morphable.pipeline.spill import (
    SPILL_PREFIX,
    OrderedSums,
    RegistrationSpill,
    mean_aligned,
    registration_arrays,
    registration_from_arrays,
)
from morphable.pipeline.steps import RefineContext, refinement_steps, stage_progress
from morphable.transforms.cylindrical import CylindricalUnwrap

__all__ = ["CorrespondConfig", "CorrespondResult", "correspond_dataset", "registered_content"]


#: :func:`correspond_dataset`'s default options
_DEFAULT_CONFIG = CorrespondConfig()


@dataclass
class CorrespondResult:
    """What :func:`correspond_dataset` did."""

    reference: ReferenceGrid
    registered: dict[str, dict] = field(default_factory=dict)  # scan id -> summary
    failed: dict[str, str] = field(default_factory=dict)  # scan id -> reason
    # registered faces with too many folds or spikes (geometry.plausibility) -> reason
    implausible: dict[str, str] = field(default_factory=dict)


def correspond_dataset(
    dataset: Dataset,
    out: Path,
    config: CorrespondConfig = _DEFAULT_CONFIG,
    *,
    progress: Callable[[str, int, int], None] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    cache: Path | None = None,
) -> CorrespondResult:
    """Register every scan of ``dataset`` onto one reference topology (thesis 4–5).

    A scan that cannot be read or landmarked is recorded in ``failed`` and skipped; the
    others go on. ``progress(stage, done, total)`` is called after each scan.

    The per-scan stages (reading and landmarks; registration; refinement) run through
    :func:`~morphable.pipeline.executor.map_items`: in this process for ``workers``
    None or 1, on a local Dask cluster of ``workers`` processes, or on the Dask
    scheduler at ``scheduler`` (``tcp://host:port``). GPA, the reference, the template
    fill and the writing stay in this process, in scan order: the outputs are the same
    bytes whatever the number of workers. Each scan is parsed once: its arrays wait
    under ``OUT`` (visible to the workers) until the stage ends.

    With ``cache`` (a folder; ``OUT/cache`` is a good choice, and on a remote cluster
    it must be visible to the workers) each registration and refinement is stored under
    the content hash of its inputs (the scan's mesh arrays, its landmarks, its transform
    to the aligned frame, the reference and the stage's options;
    :class:`~morphable.pipeline.cache.Cached`): a re-run, or a run after a crash, takes
    finished registrations from it and writes the same outputs as an uninterrupted run.

    Raises
    ------
    MorphableError
        Fewer than two scans could be landmarked.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(f"{SPILL_PREFIX}*"):  # left by a killed run
        shutil.rmtree(stale, ignore_errors=True)
    # parsed scans wait here for the stage's later tasks
    kept = tempfile.mkdtemp(prefix=SPILL_PREFIX, dir=out)
    try:
        return _correspond(dataset, out, config, progress, workers, scheduler, cache, kept)
    finally:
        shutil.rmtree(kept, ignore_errors=True)


# -- 1. landmarks --------------------------------------------------------------------------


def landmark_task(ref: ScanRef, *, config: CorrespondConfig, content: bool = False):
    """Parse one scan, check it and its landmarks; keep the parsed arrays (``ref.kept``).

    Returns its :class:`~morphable.pipeline.items.LandmarkResult`, with ``content`` the
    digest of the scan's arrays (for cache keys).
    """
    scan = ref.scan()
    # a scan the landmark stage found in cm, m or inches is registered in mm, as its
    # .mesh.csv landmarks are (ScanRef.mesh scales it again for the later tasks)
    scale = scan_unit_scale(landmark_path(scan, config))
    mesh = scaled_mesh(scan.load(), scale)
    check_scan_mesh(scan, mesh)
    found = scan_landmarks(scan, mesh, config)
    camera, lift = None, None
    if config.lift_along_rays:
        lift = liftable(found.status, found.valid, found.pixels)
        camera = fit_texture_camera(mesh) if lift.any() else None
        if camera is not None:
            lift &= enclosed_by_texture(mesh, found.pixels)
    # a point in a hole of the textured face that its texture camera can lift is not
    # missing (unless its ray then passes too far from the mean: see _placed_landmarks)
    check_landmarks(
        found.points, found.valid, found.path, liftable=lift if camera is not None else None
    )
    keep_mesh(ref, mesh)
    key = digest("scan-mesh", mesh_content(mesh)) if content else None
    summary = found.summary() if scale == 1.0 else {**found.summary(), "scale_to_mm": scale}
    if camera is not None:
        summary["texture_camera_px"] = camera.residual_px
    return LandmarkResult(
        found.points, found.valid, summary, key, found.status, scale, found.pixels, camera
    )


def _landmark_stage(dataset, config, refs, failed, progress, run, cache):
    """Scan id -> landmarks of the scans that could be read and landmarked (the others
    go to ``failed``); ``refs`` gain their content digests."""
    landmarks: dict[str, LandmarkResult] = {}
    scans = list(dataset)
    outcomes = map_items(
        landmark_task,
        [refs[scan.id] for scan in scans],
        shared={"config": config, "content": cache is not None},
        progress=stage_progress(progress, "landmarks"),
        **run,
    )
    for scan, outcome in zip(scans, outcomes, strict=True):
        if outcome.ok:
            landmarks[scan.id] = outcome.value
            refs[scan.id] = replace(
                refs[scan.id], content=outcome.value.content, scale=outcome.value.scale
            )
        else:
            failed[scan.id] = outcome.error
    _drop_other_schemes(landmarks, failed, dataset, config)
    if len(landmarks) < 2:
        reasons = "; ".join(f"{k}: {v}" for k, v in list(failed.items())[:3])
        raise MorphableError(f"need at least 2 landmarked scans, have {len(landmarks)} ({reasons})")
    return landmarks


def _drop_other_schemes(landmarks, failed, dataset, config) -> None:
    """Fail the scans whose landmark count is not the most common one (the larger on a
    tie): that is the scheme."""
    sizes = [len(v.points) for v in landmarks.values()]
    if len(set(sizes)) <= 1:
        return
    count = max(sorted(set(sizes)), key=lambda n: (sizes.count(n), n))
    for scan_id in [k for k, v in landmarks.items() if len(v.points) != count]:
        failed[scan_id] = (
            f"{landmark_path(dataset[scan_id], config)}: {len(landmarks[scan_id].points)} "
            f"landmarks, the other scans have {count}"
        )
        del landmarks[scan_id]


# -- 2. alignment and reference ------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Frame:
    """The aligned landmarks and the reference they give."""

    alignment: object  # GPAResult of the landmarks
    unwrap: CylindricalUnwrap
    mean_uv: np.ndarray  # (l, 2) mm, flattened
    reference: ReferenceGrid
    landmark_vertices: np.ndarray  # (l,) reference vertex of each mean landmark


def _align(landmarks: dict[str, LandmarkResult], config) -> tuple[IncompleteGPAResult, dict]:
    """GPA of the landmarks with missing points; returns it and scan id -> the landmarks
    with their final valid masks (outliers made missing)."""
    ids = list(landmarks)
    shapes = np.stack([landmarks[i].points for i in ids])
    mask = np.stack([landmarks[i].valid for i in ids])
    support = mask.sum(axis=0)
    # A landmark on the surface of fewer than two scans (the far cheek of heads the
    # scanner saw turned, the jaw outline of a scanner that misses grazing surfaces) has
    # no mean of its own. With its mirror partner seen, its mean is the partner's mirror
    # image and no scan uses it; otherwise it is taken at its nearest surface point on
    # every scan, so that the face mask and the warp keep that stretch of outline.
    mirrored = (support < 2) & _mirror_seen(support)
    rare = (support < 2) & ~mirrored
    mask[:, rare] = True
    completion = _symmetric_gpa(shapes, mask, mirrored)
    if config.outlier_z is not None:
        # A landmark far from where the others put it (e.g. a jaw point that a turned
        # head hides, mapped onto the cheek in front of it) is treated as missing.
        mask = completion.valid.copy()
        outliers = landmark_outliers(completion, z=config.outlier_z)
        # 3D landmark files are taken as given: a point there was measured on the
        # surface, and one far from the others is that face's own (a broad jaw)
        outliers &= ~np.stack([_from_3d_file(landmarks[i]) for i in ids])
        # never leave a landmark in fewer than two scans or a scan short of landmarks
        outliers[:, rare | mirrored | ((mask & ~outliers).sum(axis=0) < 2)] = False
        # a scan the outliers would leave short keeps the fewest, least deviant of them
        deviation = np.linalg.norm(completion.result.aligned - completion.result.mean, axis=2)
        for k in range(len(ids)):
            outliers[k] &= ~outliers_to_keep(mask[k], outliers[k], deviation[k])
        if outliers.any():
            completion = _symmetric_gpa(shapes, mask & ~outliers, mirrored)
    final = {i: replace(landmarks[i], valid=completion.valid[k]) for k, i in enumerate(ids)}
    return completion, final


def _from_3d_file(result: LandmarkResult) -> np.ndarray:
    """(l,) bool: the landmarks read from a 3D file (status ``given``)."""
    given = np.zeros(len(result.points), dtype=bool)
    if len(result.status) == len(given):
        given[:] = [s == STATUS_GIVEN for s in result.status]
    return given


def _march_contours(found, completion, refs, config) -> tuple[dict, bool]:
    """The landmarks with each 2D cheek contour re-placed where its scan turns from the
    front (:func:`~morphable.correspond.contour.march_contour`, in the frame of the first
    alignment), and whether any point changed; each scan's summary lists what moved."""
    out, changed = {}, False
    for k, (scan_id, result) in enumerate(found.items()):
        contour = contour_semilandmarks(result.status, config) & result.valid
        if not contour.any():
            out[scan_id] = result
            continue
        mesh = refs[scan_id].mesh()
        done = march_contour(
            mesh.points,
            mesh.vertex_normals,
            result.points,
            result.valid,
            contour,
            completion.result.transforms[k],
        )
        summary = {
            **result.summary,
            "contour_marched": np.flatnonzero(done.moved).tolist(),
            "contour_dropped": np.flatnonzero(done.dropped).tolist(),
        }
        out[scan_id] = replace(result, points=done.points, valid=done.valid, summary=summary)
        changed = True
    return out, changed


def _placed_landmarks(found: dict, refs, config: CorrespondConfig, failed: dict):
    """Align the landmarks, march their cheek contour and lift the clicks off the surface
    (:func:`_align`, :func:`_march_contours`, :func:`_lift_along_rays`). A scan short of
    landmarks after that (:func:`landmark_task` counted points it could lift whose rays
    then passed too far from the mean, or the march dropped its only jaw points) goes to
    ``failed``, and the others are placed again without it."""
    while True:
        completion, landmarks = _align(found, config)
        placed = found
        if config.contour == "march":
            placed, marched = _march_contours(found, completion, refs, config)
            if marched:  # align again: the mean's contour is the re-placed points'
                completion, landmarks = _align(placed, config)
        if not config.lift_along_rays:
            return completion, landmarks
        landmarks = _lift_along_rays(landmarks, completion)
        short = {k: landmark_shortfall(v.valid) for k, v in landmarks.items()}
        short = {k: why for k, why in short.items() if why}
        if not short:
            return completion, landmarks
        for k, why in short.items():
            failed[k] = (
                f"{found[k].summary.get('file', k)}: {why}, once the cheek contour was "
                f"marched and the points off the surface lifted (a ray passing over "
                f"{LIFT_MAX_MM:g} mm from the mean is not)"
            )
        found = {k: v for k, v in found.items() if k not in short}
        if len(found) < 2:
            raise MorphableError(
                f"need at least 2 landmarked scans, have {len(found)} "
                f"({'; '.join(f'{k}: {v}' for k, v in list(failed.items())[:3])})"
            )


def _lift_along_rays(landmarks: dict, completion: IncompleteGPAResult) -> dict:
    """The landmarks with each 2D point off the surface (:func:`liftable`) placed on its
    texture camera's ray, nearest to the aligned mean's point mapped into the scan
    (status ``lifted``, valid), where the ray passes within :data:`LIFT_MAX_MM` of it;
    each scan's summary lists the points lifted and those whose ray passed too far."""
    mean = completion.result.mean
    out = {}
    for k, (scan_id, result) in enumerate(landmarks.items()):
        lift = liftable(result.status, result.valid, result.pixels) & np.isfinite(mean).all(axis=1)
        if result.camera is None or not lift.any():
            out[scan_id] = result
            continue
        predicted = completion.result.transforms[k].inverse().apply(mean[lift])
        on_rays = result.camera.nearest_on_rays(result.pixels[lift], predicted)
        near = np.linalg.norm(on_rays - predicted, axis=1) <= LIFT_MAX_MM
        index = np.flatnonzero(lift)[near]
        points, valid, status = result.points.copy(), result.valid.copy(), list(result.status)
        points[index], valid[index] = on_rays[near], True
        for j in index:
            status[j] = STATUS_LIFTED
        summary = {
            **result.summary,
            "lifted": index.tolist(),
            "lift_too_far": np.flatnonzero(lift)[~near].tolist(),
        }
        out[scan_id] = replace(
            result, points=points, valid=valid, status=tuple(status), summary=summary
        )
    return out


def _mirror_seen(support: np.ndarray) -> np.ndarray:
    """(l,) bool: iBUG landmarks whose mirror partner is on at least two scans."""
    seen = np.zeros(len(support), dtype=bool)
    if len(support) in (68, 112):  # the first 68 follow iBUG
        seen[:68] = support[IBUG_68_MIRROR] >= 2
    return seen


def _symmetric_gpa(shapes: np.ndarray, mask: np.ndarray, unseen: np.ndarray) -> IncompleteGPAResult:
    """:func:`gpa_incomplete` of the landmarks but ``unseen`` (made missing on every scan),
    its mean pooled with its mirror image (:func:`~morphable.alignment.symmetry.symmetric_mean`,
    iBUG schemes only), which also gives the ``unseen`` landmarks their mean."""
    keep = ~unseen
    # oriented after the unseen landmarks are back: the face frame reads the iBUG indices
    part = gpa_incomplete(shapes[:, keep], mask[:, keep], rescale_to_input=True)
    result = part.result
    k, n, d = shapes.shape
    mean = np.full((n, d), np.nan)
    mean[keep] = result.mean
    valid = mask & keep
    if n in (68, 112):
        mean[:68] = symmetric_mean(mean[:68], valid[:, :68].sum(axis=0), IBUG_68_MIRROR)
    aligned = np.repeat(mean[None], k, axis=0)
    aligned[:, keep] = result.aligned
    result = post_align(replace(result, aligned=aligned, mean=mean))
    completed = np.stack([t.inverse().apply(result.mean) for t in result.transforms])
    completed[:, keep] = part.completed
    return replace(part, result=result, completed=completed, valid=valid)


def _frame(completion: IncompleteGPAResult, config: CorrespondConfig) -> _Frame:
    alignment = completion.result
    unwrap = fit_cylindrical_unwrap(alignment.mean)
    mean_uv = unwrap.apply(alignment.mean)[:, :2]
    reference = build_reference(mean_uv, step=config.grid_step, margin=config.mask_margin)
    landmark_vertices = cKDTree(reference.uv_mm).query(mean_uv)[1]
    return _Frame(alignment, unwrap, mean_uv, reference, landmark_vertices)


# -- 3. registration -----------------------------------------------------------------------


def register_task(item: RegisterItem, *, unwrap, mean_uv, reference, warp, texture_width):
    """Register one scan (:func:`~morphable.correspond.dense.register_scan`)."""
    return register_scan(
        item.scan.mesh(),
        item.points,
        valid=item.valid,
        to_aligned=item.to_aligned,
        unwrap=unwrap,
        mean_landmarks_uv=mean_uv,
        reference=reference,
        warp=warp,
        texture_width=texture_width,
        sliding=item.sliding,
        smoothing=item.smoothing,
    )


def _register_key(item: RegisterItem) -> tuple:
    """Everything of one registration's item its result depends on."""
    key = (
        item.scan.content,
        np.asarray(item.points, dtype=np.float64),
        np.asarray(item.valid, dtype=bool),
        item.to_aligned.to_dict(),
    )
    if item.sliding is None or not np.any(item.sliding):
        return key if not np.any(item.smoothing) else (*key, item.smoothing)
    return (*key, np.asarray(item.sliding, dtype=bool), item.smoothing)


def _registration_from(entry, item: RegisterItem) -> Registration:
    return registration_from_arrays(entry, item.to_aligned)


def _register_stage_key(frame: _Frame, config: CorrespondConfig) -> str:
    """Hash of what every registration of this run shares."""
    reference = frame.reference
    return digest(
        "register_scan",
        repr(ObservationConfig()),
        frame.unwrap.to_dict(),
        np.asarray(frame.mean_uv, dtype=np.float64),
        reference.to_dict(),
        np.asarray(reference.uv_mm),
        np.asarray(reference.triangles),
        config.warp,
        config.texture_width,
    )


def _register_stage(ids, refs, landmarks, frame, config, spill, failed, progress, run, cache):
    """Register the scans ``ids`` into ``spill``; their sums, added in scan order."""
    task = register_task
    if cache is not None:
        task = Cached(
            register_task,
            _register_key,
            registration_arrays,
            _registration_from,
            str(cache),
            _register_stage_key(frame, config),
        )
    shared = {
        "unwrap": frame.unwrap,
        "mean_uv": frame.mean_uv,
        "reference": frame.reference,
        "warp": config.warp,
        "texture_width": config.texture_width,
    }
    items = [
        RegisterItem(
            refs[k],
            landmarks[k].points,
            landmarks[k].valid,
            transform,
            contour_semilandmarks(landmarks[k].status, config),
            landmark_smoothing(landmarks[k].status, config),
        )
        for k, transform in zip(ids, frame.alignment.transforms, strict=True)
    ]
    sums = OrderedSums(frame.reference.n_points)
    for index, outcome in iter_items(
        task, items, shared=shared, progress=stage_progress(progress, "registration"), **run
    ):
        scan_id = ids[index]
        if outcome.ok:
            spill.save(scan_id, outcome.value)
            sums.add(index, outcome.value)
        else:
            failed[scan_id] = outcome.error
            sums.add(index, None)
        del outcome
    return sums


# -- 4. fill -------------------------------------------------------------------------------


class _Filler:
    """The spilled registrations with their unobserved vertices filled (config.fill)."""

    def __init__(self, spill, transforms, sums: OrderedSums, reference, registered, config):
        # Holes take the mean registered face's shape (see fill_from_template), or the
        # prediction of the other registrations (correspond.completion).
        self.spill, self.transforms, self.reference = spill, transforms, reference
        self.fill = config.fill
        self.supported = sums.supported()
        self.template = sums.template(reference, self.supported)
        self.methods: dict[str, str] = {}  # how each scan's unobserved vertices were filled
        self.completion = None
        if config.fill == "predict":
            self.completion = _fit_completion(registered, self.load, self.template, reference)

    def load(self, scan_id: str) -> Registration:
        """The spilled registration, unobserved where the population is not (above)."""
        registration = self.spill.load(scan_id, self.transforms[scan_id])
        if self.supported[registration.covered].all():
            return registration
        return replace(registration, covered=registration.covered & self.supported)

    def filled(self, scan_id: str) -> Registration:
        registration = self.load(scan_id)
        if self.completion is not None:
            registration, self.methods[scan_id] = self.completion.complete(
                scan_id, registration, self.template, self.reference
            )
        elif self.fill == "template":
            registration = fill_from_template(registration, self.template, self.reference)
        self.methods.setdefault(scan_id, self.fill if not registration.covered.all() else "none")
        return registration


def _fit_completion(registered, load, template, reference):
    """The population model predicting unobserved vertices (correspond.completion), from
    at most ``max_training`` of the spilled registrations, read one at a time by
    ``load(scan_id)``."""
    config = CompletionConfig()
    chosen = [registered[i] for i in training_rows(len(registered), config.max_training)]
    registrations = [load(k) for k in chosen]
    return fit_completion(chosen, registrations, template, reference, config)


# -- 6. writing ----------------------------------------------------------------------------


def registered_content(mesh: TexturedMesh) -> str:
    """Digest of a registered mesh's arrays (``content_sha256`` of its record)."""
    return digest(
        "registered-mesh",
        tuple(
            None if a is None else np.asarray(a)
            for a in (mesh.points, mesh.triangles, mesh.uv, mesh.texture, mesh.colours)
        ),
    )


def write_registration(
    out: Path, registration: Registration, reference: ReferenceGrid, fields: Mapping
) -> dict:
    """Write ``registered/<id>.ply`` (+ texture) and ``.json``
    (:func:`~morphable.correspond.folder.write_registered`; the mesh files are left alone
    when they already hold this registration); return the summary.

    ``fields`` holds the record's fields that are not the registration's (scan, subject,
    emotion, source, procrustes_distance_mm, missing_landmarks, landmarks,
    unobserved_method, subject_flow, landmark_prior, plausibility).
    """
    mesh = registration.mesh(reference)
    record = RegisteredRecord(
        to_aligned=registration.to_aligned,
        vertex_coverage=registration.coverage,
        texture_coverage=registration.texture_coverage,
        filled_vertices=np.flatnonzero(~registration.covered),
        content_sha256=registered_content(mesh),
        **fields,
    )
    write_registered(out, record, mesh)
    return record.summary()


class _Writer:
    """Writes each registered face with its record, noting the implausible ones."""

    def __init__(self, out, dataset, frame, landmarks, inputs, filler, config, result):
        self.out, self.dataset, self.reference = out, dataset, frame.reference
        self.distances = dict(zip(landmarks, frame.alignment.procrustes_distances, strict=True))
        self.landmarks, self.inputs, self.filler = landmarks, inputs, filler
        self.fill, self.result = config.fill, result
        self.check = PlausibilityCheck(frame.reference.triangles)
        self.moved: dict[str, frozenset[str]] = {}  # step name -> the scans it moved

    def fields(self, scan_id: str) -> dict:
        scan = self.dataset[scan_id]
        return {
            "scan": scan_id,
            "subject": scan.subject,
            "emotion": scan.emotion,
            "source": str(scan.path),
            "procrustes_distance_mm": float(self.distances[scan_id]),
            "missing_landmarks": tuple(np.flatnonzero(~self.landmarks[scan_id].valid).tolist()),
            "landmarks": self.inputs[scan_id],
            "unobserved_method": self.filler.methods.get(scan_id, self.fill),
            "subject_flow": scan_id in self.moved.get("subject_flow", ()),
            "landmark_prior": scan_id in self.moved.get("landmark_prior", ()),
        }

    def write(self, scan_id: str, registration: Registration) -> None:
        plausibility = self.check.of(registration.points)
        if not plausibility.plausible:
            self.result.implausible[scan_id] = plausibility.reason()
        self.result.registered[scan_id] = write_registration(
            self.out,
            registration,
            self.reference,
            {**self.fields(scan_id), "plausibility": plausibility.as_dict()},
        )


def _write_outputs(out, frame, config, mean_shape, result) -> None:
    """``reference.ply``, ``reference.json`` and ``correspond.json``."""
    steps = {step.name for step in refinement_steps(config)}
    alignment = frame.alignment
    write_reference(
        out,
        ReferenceRecord(
            warp=config.warp,
            refine=config.refine,
            subject_flow="subject_flow" in steps,
            landmark_prior="landmark_prior" in steps,
            grid=frame.reference.to_dict(),
            texture_width=config.texture_width,
            cylinder=frame.unwrap.to_dict(),
            mean_landmarks_aligned_mm=alignment.mean,
            mean_landmarks_uv_mm=frame.mean_uv,
            landmark_vertices=frame.landmark_vertices,
            gpa={"converged": alignment.converged, "n_iter": alignment.n_iter},
            scans=tuple(sorted(result.registered)),
            contour=config.contour,
            landmark_smoothing=config.landmark_smoothing,
            contour_smoothing=config.contour_smoothing,
        ),
        TexturedMesh(mean_shape, frame.reference.triangles, uv=frame.reference.texture_uv),
    )
    write_summary(
        out,
        CorrespondSummary(
            registered=tuple(result.registered[k] for k in sorted(result.registered)),
            failed=result.failed,
            implausible=result.implausible,
        ),
    )


# -- the stage -----------------------------------------------------------------------------


def _correspond(dataset, out, config, progress, workers, scheduler, cache, kept):
    """:func:`correspond_dataset` with a folder ``kept`` for the parsed scans."""
    failed: dict[str, str] = {}
    run = {"workers": workers, "scheduler": scheduler}
    refs = {scan.id: ScanRef.of(scan, kept) for scan in dataset}
    found = _landmark_stage(dataset, config, refs, failed, progress, run, cache)
    completion, landmarks = _placed_landmarks(found, refs, config, failed)
    inputs = {k: v.summary for k, v in landmarks.items()}  # scan id -> ScanLandmarks.summary()
    frame = _frame(completion, config)
    result = CorrespondResult(frame.reference, failed=failed)
    ids = list(landmarks)
    transforms = dict(zip(ids, frame.alignment.transforms, strict=True))
    steps = refinement_steps(config)
    with tempfile.TemporaryDirectory(prefix=SPILL_PREFIX, dir=out) as spill_dir:
        # Registrations stream to disk as they finish; the sums the template and the
        # mean shape need are added in scan order (the same bytes as summing a list).
        spill = RegistrationSpill(Path(spill_dir))
        sums = _register_stage(
            ids, refs, landmarks, frame, config, spill, failed, progress, run, cache
        )
        registered = [i for i in ids if i not in failed]
        if not registered:
            raise MorphableError("no scan could be registered")
        filler = _Filler(spill, transforms, sums, frame.reference, registered, config)
        mean_shape = sums.mean()
        writer = _Writer(out, dataset, frame, landmarks, inputs, filler, config, result)
        if not steps:
            # in this process: filling in a Dask worker changed the filled vertices by
            # 1e-14 mm on one test scan (not yet understood), which breaks 1 vs N bytes
            for done, scan_id in enumerate(registered, start=1):
                writer.write(scan_id, filler.filled(scan_id))
                if progress is not None:
                    progress("writing", done, len(registered))
        else:
            # per scan and the costliest stage: tasks like the registrations (their items
            # hold every filled registration in memory)
            final = {scan_id: filler.filled(scan_id) for scan_id in registered}
            context = RefineContext(
                scans=refs,
                landmarks=landmarks,
                reference=frame.reference,
                template=filler.template,
                landmark_vertices=frame.landmark_vertices,
                run=run,
                cache=None if cache is None else str(cache),
                progress=progress,
            )
            for step in steps:
                refined = step.apply(final, context)
                final = refined.registrations
                failed.update(refined.failed)
                writer.moved[step.name] = refined.moved
            if len(final) < len(registered):  # the mean shape is over the refined scans
                mean_shape = mean_aligned(spill.load(k, transforms[k]) for k in final)
            for scan_id, registration in final.items():
                writer.write(scan_id, registration)
    _write_outputs(out, frame, config, mean_shape, result)
    return result

"""The correspondence stage's refinement: a tuple of steps run in order.

Each step is a small value (:class:`RefineStep`): a ``name``, a cache ``key`` derived
from its own config, and ``apply``, which takes the registrations so far and returns the
ones it moved and the ones it lost. :data:`REFINEMENT` lists the steps in the order
``refine="nicp"`` runs them (non-rigid ICP, then the subject flow, then the landmark
prior); adding a step is one class here plus one entry there.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any, Protocol

import numpy as np

from morphable.correspond.config import CorrespondConfig
from morphable.correspond.dense import Registration
from morphable.correspond.landmark_prior import LandmarkPriorConfig, landmark_prior
from morphable.correspond.nicp import NICPConfig, refine_registration
from morphable.correspond.reference import ReferenceGrid
from morphable.correspond.texture_flow import (
    CLOSEST_NEIGHBOURS,
    FlowConfig,
    NoColourError,
    subject_consensus,
)
from morphable.errors import MorphableError
from morphable.geometry import TexturedMesh
from morphable.geometry.closest import closest_points_on_mesh
from morphable.pipeline.cache import Cached, digest
from morphable.pipeline.executor import map_items
from morphable.pipeline.items import LandmarkResult, RecolourItem, RefineItem, ScanRef, SubjectItem
from morphable.raster.texture import sample_surface_colours

__all__ = [
    "REFINEMENT",
    "LandmarkPriorStep",
    "NICPStep",
    "RefineContext",
    "RefineStep",
    "Refined",
    "SubjectFlowStep",
    "refinement_steps",
]


@dataclass(frozen=True, eq=False)
class RefineContext:
    """What every step of one run shares.

    Attributes
    ----------
    scans : mapping of str to ScanRef
        Scan id -> the scan (its parsed arrays kept for the stage).
    landmarks : mapping of str to LandmarkResult
        Scan id -> its landmarks (mm, scan frame) and which are present.
    reference : ReferenceGrid
    template : (N, 3) float64
        The template fill, mm, aligned frame.
    landmark_vertices : (l,) int64
        The reference vertex of each mean landmark.
    run : mapping
        ``workers`` and ``scheduler`` for :func:`~morphable.pipeline.executor.map_items`.
    cache : str or None
        Folder of the content-addressed cache (:class:`~morphable.pipeline.cache.Cached`).
    progress : callable or None
        ``progress(stage, done, total)``.
    """

    scans: Mapping[str, ScanRef]
    landmarks: Mapping[str, LandmarkResult]
    reference: ReferenceGrid
    template: np.ndarray
    landmark_vertices: np.ndarray
    run: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    cache: str | None = None
    progress: Callable[[str, int, int], None] | None = None

    def stage_progress(self, stage: str) -> Callable[[int, int], None] | None:
        """``progress`` for one stage's :func:`~morphable.pipeline.executor.map_items`."""
        return stage_progress(self.progress, stage)


@dataclass(frozen=True, eq=False)
class Refined:
    """What one step did.

    Attributes
    ----------
    registrations : dict of str to Registration
        Scan id -> registration, every one still in (moved or not), in the order given.
    moved : frozenset of str
        The scans this step moved.
    failed : dict of str to str
        Scan id -> why it dropped out at this step.
    """

    registrations: dict[str, Registration]
    moved: frozenset[str] = frozenset()
    failed: dict[str, str] = field(default_factory=dict)


class RefineStep(Protocol):
    """One refinement step (module docstring)."""

    #: Short name, as the registered records and ``reference.json`` spell it
    name: str

    def key(self) -> str:
        """Digest of the step's own config (part of every cache key it uses)."""
        ...

    def apply(self, registrations: dict[str, Registration], context: RefineContext) -> Refined:
        """The registrations after this step; never modifies ``registrations``."""
        ...


def stage_progress(progress, stage: str):
    """``progress(stage, done, total)`` as the ``progress(done, total)`` of one stage."""
    if progress is None:
        return None
    return lambda done, total: progress(stage, done, total)


# -- non-rigid ICP -------------------------------------------------------------------------


def refine_task(
    item: RefineItem, *, config: NICPConfig, template, reference, landmark_vertices
) -> Registration:
    """The registration refined by non-rigid ICP onto its raw scan (docs/refinement.md)."""
    registration = item.registration
    refined, colours = refine_registration(
        registration.points,
        reference.triangles,
        item.scan.mesh(),
        landmark_vertices=landmark_vertices,
        scan_landmarks=item.points,
        valid=item.valid,
        template_points=registration.to_aligned.inverse().apply(template),
        filled=~registration.covered,
        config=config,
    )
    return replace(registration, points=refined, colours=colours)


def _refine_key(item: RefineItem) -> tuple:
    """Everything of one refinement's item its result depends on."""
    registration = item.registration
    return (
        item.scan.content,
        np.asarray(registration.points, dtype=np.float64),
        np.asarray(registration.colours, dtype=np.float64),
        np.asarray(registration.covered, dtype=bool),
        registration.to_aligned.to_dict(),
        np.asarray(item.points, dtype=np.float64),
        np.asarray(item.valid, dtype=bool),
    )


def _refined_arrays(registration: Registration) -> dict[str, np.ndarray]:
    return {"points": np.asarray(registration.points), "colours": np.asarray(registration.colours)}


def _refined_from(entry, item: RefineItem) -> Registration:
    return replace(item.registration, points=entry["points"], colours=entry["colours"])


@dataclass(frozen=True)
class NICPStep:
    """Refine every registration by non-rigid ICP onto its raw scan
    (:func:`~morphable.correspond.nicp.refine_registration`; the reference-layout texture
    stays the warp's, the per-vertex colours are resampled). A scan it fails on drops out.
    """

    config: NICPConfig = NICPConfig()
    name: str = "nicp"

    def key(self) -> str:
        return repr(self.config)

    def apply(self, registrations: dict[str, Registration], context: RefineContext) -> Refined:
        reference = context.reference
        shared = {
            "config": self.config,
            "template": context.template,
            "reference": reference,
            "landmark_vertices": context.landmark_vertices,
        }
        task = refine_task
        if context.cache is not None:
            stage_key = digest(
                "refine_registration",
                self.key(),
                np.asarray(context.template, dtype=np.float64),
                np.asarray(reference.triangles),
                np.asarray(context.landmark_vertices, dtype=np.int64),
            )
            task = Cached(
                refine_task, _refine_key, _refined_arrays, _refined_from, context.cache, stage_key
            )
        items = [
            RefineItem(context.scans[k], r, context.landmarks[k].points, context.landmarks[k].valid)
            for k, r in registrations.items()
        ]
        outcomes = map_items(
            task,
            items,
            shared=shared,
            progress=context.stage_progress("refinement"),
            **context.run,
        )
        kept, failed = {}, {}
        for scan_id, outcome in zip(list(registrations), outcomes, strict=True):
            if outcome.ok:
                kept[scan_id] = outcome.value
            else:
                failed[scan_id] = f"non-rigid refinement failed: {outcome.error}"
        if not kept:
            raise MorphableError("no registration could be refined")
        return Refined(kept, frozenset(kept), failed)

    @classmethod
    def from_config(cls, config: CorrespondConfig) -> NICPStep:
        return cls(config.nicp)


# -- subject flow --------------------------------------------------------------------------


def _moved_to(registration: Registration, mesh: TexturedMesh, points) -> Registration:
    """``registration`` at ``points`` (N, 3, scan frame, mm), its colours resampled from
    its scan ``mesh`` at their closest surface points."""
    hit = closest_points_on_mesh(mesh.points, mesh.triangles, points, k=CLOSEST_NEIGHBOURS)
    return replace(registration, points=points, colours=sample_surface_colours(mesh, hit))


def consensus_task(item: SubjectItem, *, reference, config: FlowConfig) -> list:
    """One subject's registrations moved onto the same skin (texture_flow).

    Returns the registrations, moved ones with their colours resampled and ``None`` for
    scans left alone (no colour). Scans are read one at a time (a BU-4DFE subject has
    hundreds).
    """
    scans, registrations, hub = item.scans, item.registrations, item.hub
    usable = list(range(len(scans)))
    out: list = [None] * len(scans)
    while True:
        if len(usable) < 2:
            return out
        start = usable.index(hub) if hub in usable else 0
        try:
            moved = subject_consensus(
                [scans[k].mesh for k in usable],
                [registrations[k].points for k in usable],
                reference,
                hub=start,
                config=config,
            )
        except NoColourError as error:  # rare: leave that scan out and start again
            usable.pop(error.index)
        else:
            break
    for k, points in zip(usable, moved, strict=True):
        out[k] = _moved_to(registrations[k], scans[k].mesh(), points)
    return out


def _subject_groups(scan_ids, scans: Mapping[str, ScanRef]) -> list[tuple[list[str], int]]:
    """Scans of each subject with more than one (sorted), and the hub: the first neutral
    scan, else the first."""
    by_subject: dict[str, list[str]] = {}
    for scan_id in sorted(scan_ids):
        by_subject.setdefault(scans[scan_id].subject, []).append(scan_id)
    groups = []
    for members in by_subject.values():
        if len(members) > 1:
            neutral = [k for k, m in enumerate(members) if scans[m].emotion == "neutral"]
            groups.append((members, neutral[0] if neutral else 0))
    return groups


@dataclass(frozen=True)
class SubjectFlowStep:
    """Move each subject's registrations onto the same skin by optical flow between their
    textures (:mod:`morphable.correspond.texture_flow`). Subjects with one scan, and
    scans without a texture or vertex colours, are left as they were; a subject whose
    flow fails keeps its registrations."""

    config: FlowConfig = FlowConfig()
    name: str = "subject_flow"

    def key(self) -> str:
        return repr(self.config)

    def apply(self, registrations: dict[str, Registration], context: RefineContext) -> Refined:
        groups = _subject_groups(registrations, context.scans)
        outcomes = map_items(
            consensus_task,
            [
                SubjectItem(
                    tuple(context.scans[k] for k in members),
                    tuple(registrations[k] for k in members),
                    hub,
                )
                for members, hub in groups
            ],
            shared={"reference": context.reference, "config": self.config},
            progress=context.stage_progress("subject flow"),
            **context.run,
        )
        out, moved = dict(registrations), set()
        for (members, _), outcome in zip(groups, outcomes, strict=True):
            # a subject whose flow failed keeps its registrations
            flowed = outcome.value if outcome.ok else [None] * len(members)
            for scan_id, registration in zip(members, flowed, strict=True):
                if registration is not None:
                    out[scan_id] = registration
                    moved.add(scan_id)
        return Refined(out, frozenset(moved))

    @classmethod
    def from_config(cls, config: CorrespondConfig) -> SubjectFlowStep | None:
        return cls(config.flow) if config.subject_flow else None


# -- landmark prior ------------------------------------------------------------------------


def recolour_task(item: RecolourItem) -> Registration:
    """A registration at new points, its colours resampled from its scan there."""
    return _moved_to(item.registration, item.scan.mesh(), item.points)


@dataclass(frozen=True)
class LandmarkPriorStep:
    """Pull every registration along its surface towards the shape the other subjects'
    registrations predict from its landmarks (:mod:`morphable.correspond.landmark_prior`),
    its colours resampled. A subject with too few scans of other subjects
    (``min_training``) is left alone, so is a scan that cannot be read again."""

    config: LandmarkPriorConfig = LandmarkPriorConfig()
    name: str = "landmark_prior"

    def key(self) -> str:
        return repr(self.config)

    def apply(self, registrations: dict[str, Registration], context: RefineContext) -> Refined:
        ids = list(registrations)
        moved, predicted = landmark_prior(
            [registrations[k].points for k in ids],
            context.reference.triangles,
            context.landmark_vertices,
            [context.scans[k].subject for k in ids],
            self.config,
        )
        todo = [k for k, ok in enumerate(predicted) if ok]
        outcomes = map_items(
            recolour_task,
            [RecolourItem(context.scans[ids[k]], registrations[ids[k]], moved[k]) for k in todo],
            progress=context.stage_progress("landmark prior"),
            **context.run,
        )
        out, pulled = dict(registrations), set()
        for k, outcome in zip(todo, outcomes, strict=True):
            if outcome.ok:  # a scan that cannot be read again keeps its registration
                out[ids[k]] = outcome.value
                pulled.add(ids[k])
        return Refined(out, frozenset(pulled))

    @classmethod
    def from_config(cls, config: CorrespondConfig) -> LandmarkPriorStep | None:
        prior = config.landmark_prior
        return None if prior is None else cls(prior)


#: The refinement of ``refine="nicp"``, in order: each entry builds its step from the
#: stage's config, or None where the config turns it off.
REFINEMENT: tuple[Callable[[CorrespondConfig], RefineStep | None], ...] = (
    NICPStep.from_config,
    SubjectFlowStep.from_config,
    LandmarkPriorStep.from_config,
)


def refinement_steps(config: CorrespondConfig) -> tuple[RefineStep, ...]:
    """The steps ``config`` runs, in order (none for ``refine="none"``).

    Examples
    --------
    >>> [s.name for s in refinement_steps(CorrespondConfig(refine="nicp"))]
    ['nicp', 'subject_flow', 'landmark_prior']
    >>> refinement_steps(CorrespondConfig())
    ()
    """
    if config.refine == "none":
        return ()
    steps = (build(config) for build in REFINEMENT)
    return tuple(step for step in steps if step is not None)

"""Bounded memory for the correspondence stage: registrations wait on disk, sums add up
in scan order.

Each registration goes to disk as it finishes (:class:`RegistrationSpill`, under
``OUT/.registrations-*``, removed at the end, cleared by the next run after a crash) and
is written out from there one at a time; only the per-vertex sums of the template and the
mean shape stay in memory (:class:`OrderedSums`), added in scan order whatever order the
registrations arrive in, so 1 or N workers give the same bytes.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from morphable.correspond.dense import Registration, harmonic_fill
from morphable.correspond.reference import ReferenceGrid
from morphable.transforms.similarity import Similarity

__all__ = [
    "MIN_SUPPORT_FRACTION",
    "SPILL_PREFIX",
    "OrderedSums",
    "RegistrationSpill",
    "mean_aligned",
    "registration_arrays",
    "registration_from_arrays",
]

#: Registrations (and the parsed scans) wait on disk in ``OUT/<prefix>*`` during the stage
SPILL_PREFIX = ".registrations-"


def registration_arrays(registration: Registration) -> dict[str, np.ndarray]:
    """The arrays of ``registration`` for an npz file (:func:`registration_from_arrays`);
    ``to_aligned`` is not among them."""
    arrays = {
        "points": np.asarray(registration.points),
        "colours": np.asarray(registration.colours),
        "covered": np.asarray(registration.covered),
        "texture_coverage": np.float64(registration.texture_coverage),
    }
    if registration.texture is not None:
        arrays["texture"] = np.asarray(registration.texture)
    return arrays


def registration_from_arrays(arrays, to_aligned: Similarity) -> Registration:
    """The :class:`Registration` of :func:`registration_arrays`' ``arrays`` (a mapping or
    an open npz file), with ``to_aligned``."""
    names = arrays.files if hasattr(arrays, "files") else list(arrays)
    return Registration(
        points=arrays["points"],
        colours=arrays["colours"],
        texture=arrays["texture"] if "texture" in names else None,
        covered=arrays["covered"],
        texture_coverage=float(arrays["texture_coverage"]),
        to_aligned=to_aligned,
    )


class RegistrationSpill:
    """Registrations kept on disk between the registration and writing passes (npz)."""

    def __init__(self, folder: Path):
        self.folder = folder

    def _path(self, scan_id: str) -> Path:
        return self.folder / f"{hashlib.sha1(scan_id.encode()).hexdigest()}.npz"

    def save(self, scan_id: str, registration: Registration) -> None:
        np.savez(self._path(scan_id), **registration_arrays(registration))

    def load(self, scan_id: str, to_aligned: Similarity) -> Registration:
        with np.load(self._path(scan_id), allow_pickle=False) as data:
            return registration_from_arrays(data, to_aligned)


#: A reference vertex that fewer than this share of the registrations observed (or fewer
#: than two) is unobserved in every one of them. Where the face mask reaches beyond what
#: the population saw (landmarks that put the jaw on the ear widen it into hair and rim),
#: the one or two scans that "saw" a vertex there saw the wrong surface; taken as data,
#: their points became the template and the population model's prediction there, and
#: every face of the demo grew the same fin.
MIN_SUPPORT_FRACTION = 0.25


class OrderedSums:
    """Per-vertex sums over the registrations in scan order, fed in any order.

    The template (the mean aligned shape over the scans that had data at each vertex,
    vertices no scan covered filled harmonically from the rest) and the mean aligned
    shape, added up as
    the registrations arrive: the few that arrive before their predecessors wait (their
    aligned points and coverage only), so the sums are the same bytes as over a list.
    """

    def __init__(self, n_points: int):
        self.total = np.zeros((n_points, 3))
        self.count = np.zeros(n_points)
        self.shape_sum: np.ndarray | None = None
        self.n = 0
        self.next = 0
        self.waiting: dict[int, tuple[np.ndarray, np.ndarray] | None] = {}

    def add(self, index: int, registration: Registration | None) -> None:
        if registration is not None:
            aligned = registration.to_aligned.apply(registration.points)
            self.waiting[index] = (aligned, np.asarray(registration.covered))
        else:
            self.waiting[index] = None
        while self.next in self.waiting:
            entry = self.waiting.pop(self.next)
            self.next += 1
            if entry is None:
                continue
            aligned, covered = entry
            self.total[covered] += aligned[covered]
            self.count += covered
            self.shape_sum = aligned.copy() if self.shape_sum is None else self.shape_sum + aligned
            self.n += 1

    def supported(self) -> np.ndarray:
        """(N,) bool: vertices observed by enough of the registrations added to be trusted
        (:data:`MIN_SUPPORT_FRACTION` of them, and at least two)."""
        return self.count >= max(2.0, MIN_SUPPORT_FRACTION * self.n)

    def template(self, reference: ReferenceGrid, supported: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) template: mean covered aligned shape where ``supported`` (default: where
        any registration had data), harmonically filled elsewhere."""
        seen = self.count > 0 if supported is None else supported & (self.count > 0)
        mean = np.zeros_like(self.total)
        mean[seen] = self.total[seen] / self.count[seen, None]
        return harmonic_fill(reference.laplacian, mean, seen)

    def mean(self) -> np.ndarray:
        """(N, 3) mean aligned shape of the registrations added."""
        return self.shape_sum / self.n


def mean_aligned(registrations) -> np.ndarray:
    """(N, 3) mean of the registrations' aligned points, summed in the given order."""
    total, n = None, 0
    for registration in registrations:
        aligned = registration.to_aligned.apply(registration.points)
        total = aligned.copy() if total is None else total + aligned
        n += 1
    return total / n

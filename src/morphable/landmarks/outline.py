"""Jaw-contour landmarks that a texture maps onto a surface behind the face's outline.

In a photograph-like texture (each vertex's texture coordinate is its projection in the
scanner's camera) the jaw contour is the face's outline, and the pixels just outside it
show whatever lies behind: the neck under the chin, the ear or the side of the head
beyond the cheek. A detector's contour point a few pixels outside the outline is still
inside a textured triangle, so the texture-to-mesh mapping gives it status ``"ok"``, yet
it lies tens of millimetres behind the face (on a synthetic population, 69 of 804 jaw
points mapped onto the surface did, 39 mm from the truth on average).

The texture says so itself: walking from such a point towards the nose in the image, the
surface the pixels map to jumps *forward* where the path crosses the outline (the pixels
on the face's side map to the jaw, in front of the neck or the ear). Walking from a point
on the face, the path stays on the face and the surface moves smoothly.
:func:`behind_outline` walks that path and returns, for each point behind the outline,
the first point on the face's side of the jump: the outline at the detection's place.

Coordinates: texture pixels (x right, y down, pixel centres at integers,
:mod:`morphable.geometry.conventions`); surface points in mm, scan frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.geometry.landmarks import Landmarks
from morphable.geometry.mesh import TexturedMesh
from morphable.landmarks.texture_to_mesh import STATUS_OFF_SURFACE, texture_to_mesh

__all__ = ["JAW", "JUMP_MM", "REACH", "OutlineCrossing", "behind_outline"]

#: The iBUG jaw contour (0-16).
JAW = np.arange(17)
#: A step between neighbouring path samples that is longer than this and moves at least
#: this far forward crosses the outline, mm. A pixel on the face is ~0.5 mm of surface;
#: a crossing from the neck to the jaw or from the ear to the cheek is 15-60 mm. With
#: 10 mm no point within 15 mm of the truth was moved on 90 synthetic scans
#: (``benchmarks/bench_landmark_qa.py --detected``); 6 mm moved six.
JUMP_MM = 10.0
#: How far the path reaches towards the nose, as a fraction of the outer eye corners'
#: distance in the texture (~35 px on a 640 x 800 texture): beyond a detector's miss, not
#: as far as the nose or the mouth. Twice as far moved two good points and caught 26 more
#: gross ones, most of which stayed over 15 mm off.
REACH = 0.15
_NOSE_TIP = 30  # iBUG
_EYE_CORNERS = (36, 45)  # iBUG outer eye corners


@dataclass(frozen=True)
class OutlineCrossing:
    """Where a landmark's path to the nose crosses onto the face.

    Attributes
    ----------
    index : int
        The landmark.
    pixel : (2,) float64
        Texture pixel of the first path sample on the face's side of the jump.
    point : (3,) float64
        Its surface point, mm, scan frame.
    jump_mm : float
        How far the surface stepped forward there, mm.
    """

    index: int
    pixel: np.ndarray
    point: np.ndarray
    jump_mm: float


def behind_outline(
    mesh: TexturedMesh,
    pixels: np.ndarray,
    points: np.ndarray,
    status: tuple[str, ...],
    forward: np.ndarray,
    *,
    scale_to_mm: float = 1.0,
    indices: np.ndarray = JAW,
    jump_mm: float = JUMP_MM,
    reach: float = REACH,
) -> list[OutlineCrossing]:
    """The landmarks among ``indices`` that lie on a surface behind the face's outline.

    Parameters
    ----------
    mesh : TexturedMesh
        The scan, in its own unit, with a photograph-like texture.
    pixels : (l, 2) float64
        The landmarks' texture pixels (iBUG order, ``l`` 68 or 112).
    points : (l, 3) float64
        Their surface points, mm, scan frame.
    status : tuple of str
        Their mapping status; points off the surface are skipped (they are missing).
    forward : (3,) float64
        The scan's forward (towards the face's front), unit.
    scale_to_mm : float, keyword-only
        The scan's unit in mm.
    indices : (k,) int, keyword-only
        The landmarks tested (default the jaw contour).
    jump_mm : float, keyword-only
        :data:`JUMP_MM`.
    reach : float, keyword-only
        :data:`REACH`.

    Returns
    -------
    list of OutlineCrossing
        One per landmark behind the outline, in ``indices`` order.
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    forward = np.asarray(forward, dtype=np.float64)
    span = float(np.linalg.norm(pixels[_EYE_CORNERS[1]] - pixels[_EYE_CORNERS[0]]))
    n = int(np.ceil(reach * span))
    tested = [int(i) for i in indices if status[int(i)] != STATUS_OFF_SURFACE]
    if n < 1 or not tested:
        return []
    towards = pixels[_NOSE_TIP] - pixels[tested]  # (k, 2)
    length = np.linalg.norm(towards, axis=1, keepdims=True)
    unit = np.divide(towards, length, out=np.zeros_like(towards), where=length > 0)
    steps = np.arange(1, n + 1, dtype=np.float64)
    path = pixels[tested][:, None, :] + steps[None, :, None] * unit[:, None, :]  # (k, n, 2)
    # inside a textured triangle or nothing: a snapped sample would blur the jump
    mapped = texture_to_mesh(mesh, Landmarks(path.reshape(-1, 2)), snap_tolerance_px=0.0)
    on = np.array([s != STATUS_OFF_SURFACE for s in mapped.status]).reshape(len(tested), n)
    surface = scale_to_mm * mapped.landmarks.points.reshape(len(tested), n, 3)
    crossings = []
    for row, index in enumerate(tested):
        previous = points[index]
        for k in np.flatnonzero(on[row]):
            step = surface[row, k] - previous
            ahead = float(step @ forward)
            if ahead > jump_mm and np.linalg.norm(step) > jump_mm:
                crossings.append(
                    OutlineCrossing(index, path[row, k].copy(), surface[row, k].copy(), ahead)
                )
                break
            previous = surface[row, k]
    return crossings

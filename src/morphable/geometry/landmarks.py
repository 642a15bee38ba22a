"""Landmarks: named sets of sparse points on an image (pixels) or a surface (mm)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Literal

import numpy as np

from morphable.geometry.validation import as_frozen, check_indices, frozen

__all__ = ["BU3DFE_83_GROUPS", "IBUG_68_GROUPS", "IBUG_68_MIRROR", "Landmarks"]

Space = Literal["image", "mesh"]


def _ranges(spec: dict[str, tuple[int, int]]) -> dict[str, np.ndarray]:
    return {name: np.arange(a, b) for name, (a, b) in spec.items()}


#: The 68-point iBUG / Multi-PIE scheme (0-based, end exclusive), as 300-W defines it.
IBUG_68_GROUPS: Mapping[str, np.ndarray] = MappingProxyType(
    _ranges(
        {
            "jaw": (0, 17),
            "right_eyebrow": (17, 22),  # the subject's right: image left in a frontal view
            "left_eyebrow": (22, 27),
            "nose_bridge": (27, 31),
            "nose_base": (31, 36),
            "right_eye": (36, 42),
            "left_eye": (42, 48),
            "outer_lips": (48, 60),
            "inner_lips": (60, 68),
        }
    )
)


def _ibug_mirror() -> np.ndarray:
    pairs = [(j, 16 - j) for j in range(8)]  # jaw
    pairs += [(17 + j, 26 - j) for j in range(5)]  # brows
    pairs += [(31, 35), (32, 34)]  # nostrils
    pairs += [(36, 45), (37, 44), (38, 43), (39, 42), (40, 47), (41, 46)]  # eyes
    pairs += [(48, 54), (49, 53), (50, 52), (55, 59), (56, 58)]  # outer lips
    pairs += [(60, 64), (61, 63), (65, 67)]  # inner lips
    mirror = np.arange(68)
    for a, b in pairs:
        mirror[a], mirror[b] = b, a
    mirror.flags.writeable = False
    return mirror


#: ``IBUG_68_MIRROR[j]`` is the iBUG point that ``j`` becomes in the mirrored face (the
#: subject's left and right swapped); the midline points (8, 27-30, 33, 51, 57, 62, 66)
#: map to themselves.
IBUG_68_MIRROR: np.ndarray = _ibug_mirror()

#: The 83 feature points of BU-3DFE ``.bnd`` files (Yin et al., FG 2006), 0-based.
BU3DFE_83_GROUPS: Mapping[str, np.ndarray] = MappingProxyType(
    _ranges(
        {
            "left_eye": (0, 8),
            "right_eye": (8, 16),
            "left_eyebrow": (16, 26),
            "right_eyebrow": (26, 36),
            "nose": (36, 48),
            "mouth": (48, 68),
            "face_contour": (68, 83),
        }
    )
)

_SCHEME_GROUPS = {68: IBUG_68_GROUPS, 83: BU3DFE_83_GROUPS}


@dataclass(frozen=True, eq=False)
class Landmarks:
    """An ordered set of landmark points, with named groups.

    Parameters
    ----------
    points : (l, 2) or (l, 3) float64
        ``space="image"``: pixel coordinates ``(x, y)`` (x right, y down, pixel centres at
        integers from 0). ``space="mesh"``: 3D points in millimetres in the frame of the
        mesh they belong to.
    space : {"image", "mesh"}
        Where the points live; must agree with the number of columns.
    groups : mapping of str to (k,) int
        Named subsets, e.g. ``"left_eye"``. Defaults to the iBUG 68 or BU-3DFE 83 groups
        when ``l`` is 68 or 83, else a single group ``"all"``.
    vertex_indices : (l,) int64, optional
        For mesh landmarks sitting on vertices: the vertex of each point.

    Examples
    --------
    >>> lm = Landmarks(np.zeros((68, 2)))
    >>> lm.group("left_eye").shape
    (6, 2)
    """

    points: np.ndarray
    space: Space = "image"
    groups: Mapping[str, np.ndarray] = field(default_factory=dict)
    vertex_indices: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.space not in ("image", "mesh"):
            raise ValueError(f"space must be 'image' or 'mesh', got {self.space!r}")
        dim = 2 if self.space == "image" else 3
        points = as_frozen(
            self.points, "landmark points", dtype=np.float64, shape=(None, dim), finite=True
        )
        object.__setattr__(self, "points", points)
        n = len(points)
        groups = dict(self.groups) or dict(_SCHEME_GROUPS.get(n, {"all": np.arange(n)}))
        checked = {}
        for name, idx in groups.items():
            idx = as_frozen(idx, f"landmark group {name!r}", dtype=np.int64, shape=(None,))
            check_indices(idx, n, f"landmark group {name!r}", "points")
            checked[str(name)] = idx
        object.__setattr__(self, "groups", MappingProxyType(checked))
        if self.vertex_indices is not None:
            vi = as_frozen(self.vertex_indices, "vertex_indices", dtype=np.int64, shape=(n,))
            object.__setattr__(self, "vertex_indices", vi)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def n_points(self) -> int:
        """Number of landmarks ``l``."""
        return len(self.points)

    def group(self, name: str) -> np.ndarray:
        """Points of one named group, ``(k, d)``; ``KeyError`` names the known groups."""
        try:
            return self.points[self.groups[name]]
        except KeyError:
            raise KeyError(f"no landmark group {name!r}; have {sorted(self.groups)}") from None

    def with_points(self, points: np.ndarray) -> Landmarks:
        """The same landmarks (groups, space) at new positions; vertex anchors are kept."""
        return replace(self, points=points)

    def transformed(self, transform) -> Landmarks:
        """Apply an object with ``apply(points) -> points`` to the landmark positions."""
        return self.with_points(transform.apply(self.points))

    def subset(self, indices) -> Landmarks:
        """The landmarks at ``indices`` (in that order), groups re-indexed where whole."""
        indices = np.asarray(indices, dtype=np.int64)
        position = {int(i): k for k, i in enumerate(indices)}
        groups = {
            name: np.array([position[int(i)] for i in idx])
            for name, idx in self.groups.items()
            if all(int(i) in position for i in idx)
        }
        vi = None if self.vertex_indices is None else self.vertex_indices[indices]
        return Landmarks(
            frozen(self.points[indices]), self.space, groups or {"all": np.arange(len(indices))}, vi
        )

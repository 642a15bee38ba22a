"""Landmark schemes: the 68-point iBUG scheme and the 112-point eye/lip-dense scheme.

The thesis (3.3) finds the 68 iBUG points too sparse around the eyes and mouth — the
features that carry identity and change most with emotion — and adds 44 points there
(68 + 44 = 112). The exact placement of those 44 is not given in the thesis; this module
fixes one and documents it in ``docs/landmark-scheme.md``:

* each eye's six iBUG points form a closed contour of six segments (three along the
  upper lid, three along the lower); one extra point sits at the arc-length midpoint of
  every segment: 6 per eye, **12** in all (indices 68-79);
* the outer lip's twelve points form a closed contour of twelve segments; two extra
  points sit at one and two thirds of the arc length of every segment: **24**
  (indices 80-103);
* the inner lip's eight points form a closed contour of eight segments; one extra point
  at every segment's arc-length midpoint: **8** (indices 104-111).

Indices 0-67 are the iBUG points unchanged, so any 68-point code reads the first 68 of a
112-point set. The curves through the iBUG points are closed centripetal Catmull-Rom
splines (Yuksel, Schaefer & Keyser 2011): they interpolate the iBUG points, have no
cusps or self-intersections within a segment, and stay put when two neighbouring points
coincide (a closed mouth), which the uniform variant does not.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

import numpy as np

from morphable.geometry.landmarks import IBUG_68_GROUPS, Landmarks

__all__ = [
    "CONTOURS_112",
    "LANDMARK_NAMES_68",
    "LANDMARK_NAMES_112",
    "SCHEME_112_GROUPS",
    "catmull_rom_closed",
    "landmark_names",
    "propose_112",
]

#: Centripetal parameterisation exponent (0 uniform, 0.5 centripetal, 1 chordal).
_ALPHA = 0.5
#: Samples per segment for the arc-length inversion; the curve is smooth, so the
#: piecewise-linear length converges quickly (relative error ~1e-4 at 64 samples).
_ARC_SAMPLES = 64
#: Knot spacing floor, in the points' units to the power _ALPHA: keeps the spline
#: defined when consecutive points coincide.
_MIN_KNOT = 1e-9


def _contour(indices, per_segment: int) -> tuple[np.ndarray, int]:
    return np.asarray(indices, dtype=np.int64), per_segment


#: The closed contours the 44 extra points are placed on: iBUG indices in contour order
#: and the number of new points per segment, in the order the new points are numbered.
CONTOURS_112: Mapping[str, tuple[np.ndarray, int]] = MappingProxyType(
    {
        "right_eye": _contour(range(36, 42), 1),  # 36 outer corner .. 39 inner .. 41
        "left_eye": _contour(range(42, 48), 1),  # 42 inner corner .. 45 outer .. 47
        "outer_lips": _contour(range(48, 60), 2),  # 48 right corner .. 54 left .. 59
        "inner_lips": _contour(range(60, 68), 1),  # 60 right corner .. 64 left .. 67
    }
)


def _build_groups() -> tuple[dict[str, np.ndarray], list[str]]:
    names = _names_68()
    groups = {name: np.asarray(idx) for name, idx in IBUG_68_GROUPS.items()}
    next_index = 68
    for contour, (ibug, per_segment) in CONTOURS_112.items():
        n = len(ibug)
        extra = np.arange(next_index, next_index + n * per_segment)
        next_index += len(extra)
        dense = []
        for s in range(n):
            a, b = int(ibug[s]), int(ibug[(s + 1) % n])
            dense.append(a)
            for k in range(per_segment):
                dense.append(int(extra[s * per_segment + k]))
                names.append(f"{contour}_{a}_{b}" + (f"_{k + 1}" if per_segment > 1 else ""))
        groups[f"{contour}_extra"] = extra
        groups[f"{contour}_dense"] = np.asarray(dense)
    assert next_index == 112, next_index
    return groups, names


def _names_68() -> list[str]:
    names = [""] * 68
    for group, idx in IBUG_68_GROUPS.items():
        for k, i in enumerate(idx):
            names[int(i)] = f"{group}_{k}"
    return names


_GROUPS_112, _NAMES_112 = _build_groups()

#: Groups of the 112-point scheme: the iBUG groups (indices 0-67), plus for each of
#: ``right_eye``, ``left_eye``, ``outer_lips``, ``inner_lips`` a ``<name>_extra`` group
#: (its new points) and a ``<name>_dense`` group (iBUG and new points in contour order).
SCHEME_112_GROUPS: Mapping[str, np.ndarray] = MappingProxyType(_GROUPS_112)
#: One name per iBUG point: ``<group>_<k>`` with ``k`` the position within the group.
LANDMARK_NAMES_68: tuple[str, ...] = tuple(_names_68())
#: Names of the 112 points; a new point is ``<contour>_<a>_<b>[_<k>]``: between iBUG
#: points ``a`` and ``b`` (the k-th of several).
LANDMARK_NAMES_112: tuple[str, ...] = tuple(_NAMES_112)


def landmark_names(n_points: int) -> tuple[str, ...]:
    """Names of the points of a scheme of ``n_points`` (68 or 112).

    Examples
    --------
    >>> landmark_names(112)[36], landmark_names(112)[68], landmark_names(112)[80]
    ('right_eye_0', 'right_eye_36_37', 'outer_lips_48_49_1')
    """
    if n_points == 68:
        return LANDMARK_NAMES_68
    if n_points == 112:
        return LANDMARK_NAMES_112
    raise ValueError(f"no landmark scheme of {n_points} points (have 68, 112)")


def catmull_rom_closed(
    points: np.ndarray, fractions: np.ndarray, *, alpha: float = _ALPHA
) -> np.ndarray:
    """Points on a closed Catmull-Rom spline, at arc-length fractions of each segment.

    Segment ``s`` runs from ``points[s]`` to ``points[(s + 1) % n]``; its tangents come
    from the neighbours ``points[s - 1]`` and ``points[s + 2]`` (cyclically). The
    spline is evaluated in the Barry-Goldman pyramidal form with knot spacing
    ``|p_{i+1} - p_i| ** alpha``.

    Parameters
    ----------
    points : (n, d) float
        The contour's points in order, ``n >= 3``, any dimension ``d``.
    fractions : (k,) float
        Fractions of each segment's arc length, in [0, 1], at which to place points.
    alpha : float, keyword-only
        0.5 (default) centripetal, 0 uniform, 1 chordal.

    Returns
    -------
    (n, k, d) float64
        ``out[s, j]`` lies on segment ``s`` at arc-length fraction ``fractions[j]``.

    Examples
    --------
    A square's corners: by symmetry the midpoints lie on the axes, bulging outwards.

    >>> square = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    >>> mid = catmull_rom_closed(square, np.array([0.5]))[:, 0]
    >>> bool(np.allclose(mid[0, 0], mid[0, 1])), bool(np.hypot(*mid[0]) > np.sqrt(0.5))
    (True, True)
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or len(p) < 3:
        raise ValueError(f"points must have shape (n >= 3, d), got {p.shape}")
    fractions = np.asarray(fractions, dtype=np.float64).ravel()
    if fractions.size and (fractions.min() < 0.0 or fractions.max() > 1.0):
        raise ValueError("fractions must lie in [0, 1]")
    p0, p1, p2, p3 = (np.roll(p, -k, axis=0) for k in (-1, 0, 1, 2))  # (n, d) each
    dt = [
        np.maximum(np.linalg.norm(b - a, axis=1) ** alpha, _MIN_KNOT)
        for a, b in ((p0, p1), (p1, p2), (p2, p3))
    ]
    t0 = np.zeros(len(p))
    t1 = t0 + dt[0]
    t2 = t1 + dt[1]
    t3 = t2 + dt[2]

    def evaluate(u: np.ndarray) -> np.ndarray:  # u: (n, s) in [0, 1] -> (n, s, d)
        t = (t1[:, None] + u * (t2 - t1)[:, None])[..., None]  # (n, s, 1)

        def lerp(a, b, ta, tb):  # a, b: (n, d) or (n, s, d); ta, tb: (n,)
            a = a[:, None] if a.ndim == 2 else a
            b = b[:, None] if b.ndim == 2 else b
            ta, tb = ta[:, None, None], tb[:, None, None]
            return (tb - t) / (tb - ta) * a + (t - ta) / (tb - ta) * b

        a1, a2, a3 = lerp(p0, p1, t0, t1), lerp(p1, p2, t1, t2), lerp(p2, p3, t2, t3)
        b1, b2 = lerp(a1, a2, t0, t2), lerp(a2, a3, t1, t3)
        return lerp(b1, b2, t1, t2)

    u = np.broadcast_to(np.linspace(0.0, 1.0, _ARC_SAMPLES + 1), (len(p), _ARC_SAMPLES + 1))
    samples = evaluate(u)  # (n, S+1, d)
    steps = np.linalg.norm(np.diff(samples, axis=1), axis=2)
    arc = np.concatenate([np.zeros((len(p), 1)), np.cumsum(steps, axis=1)], axis=1)
    total = arc[:, -1:]
    # Parameter at each requested arc fraction: invert arc(u) per segment (monotone).
    target = fractions[None, :] * total  # (n, k)
    u_at = np.empty_like(target)
    for s in range(len(p)):
        if total[s, 0] <= 0.0:  # a degenerate segment: both ends coincide
            u_at[s] = fractions
        else:
            u_at[s] = np.interp(target[s], arc[s], u[s])
    return evaluate(u_at)


def propose_112(landmarks: Landmarks) -> Landmarks:
    """Extend 68 iBUG landmarks to the 112-point scheme (thesis 3.3).

    The 44 new points are placed on closed centripetal Catmull-Rom curves through each
    eye's and each lip contour's iBUG points (:data:`CONTOURS_112`), at equal arc-length
    fractions between consecutive iBUG points. They are proposals for a human to
    correct, like the 68 automatic points; no image evidence is used (edge refinement was
    not implemented).

    Parameters
    ----------
    landmarks : Landmarks
        68 points, image (pixels) or mesh (mm) space. For mesh landmarks the new points
        lie on the curve, not necessarily on the surface.

    Returns
    -------
    Landmarks
        112 points in the same space, groups :data:`SCHEME_112_GROUPS`; points 0-67 are
        the input's, bit for bit.

    Examples
    --------
    >>> theta = np.linspace(0, 2 * np.pi, 68, endpoint=False)
    >>> lm68 = Landmarks(np.stack([np.cos(theta), np.sin(theta)], axis=1) * 100)
    >>> lm112 = propose_112(lm68)
    >>> lm112.n_points, bool(np.array_equal(lm112.points[:68], lm68.points))
    (112, True)
    >>> len(lm112.groups["outer_lips_dense"])
    36
    """
    if landmarks.n_points != 68:
        raise ValueError(f"propose_112 needs 68 iBUG landmarks, got {landmarks.n_points}")
    base = landmarks.points
    extra = []
    for ibug, per_segment in CONTOURS_112.values():
        fractions = np.arange(1, per_segment + 1) / (per_segment + 1)
        curve = catmull_rom_closed(base[ibug], fractions)  # (n, k, d)
        extra.append(curve.reshape(-1, base.shape[1]))
    points = np.concatenate([base, *extra])
    return Landmarks(points, landmarks.space, SCHEME_112_GROUPS)

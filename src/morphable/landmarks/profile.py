"""The scan's midline profile below the nose, and the lip line found on it.

A detector can place a whole mouth too high or too low while every point lies on the
surface and the landmark shape looks like any other face (dlib's shape prior on a face
whose lower face is longer than its training faces'). The scan's geometry says where the
lips are: along the face's midline, walking down from the nose tip, the profile falls
back to the subnasale, rises to the upper lip, and falls into the stomion (the line where
the lips meet) before rising again to the lower lip; an open mouth leaves a gap there
instead. :func:`lip_line_height` finds that line and :func:`mouth_offset` compares the
landmarks' own lip line with it (the QA's mouth test, :mod:`morphable.landmarks.qa`).

Coordinates: mm, scan frame; heights are measured along the scan's up from the geometric
nose tip (negative below it), depths along its forward.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "MidlineReading",
    "geometric_nose_tip",
    "lip_line_height",
    "midline_frame",
    "chin_depth",
    "menton",
    "midline_profile",
    "mouth_offset",
    "read_midline",
]

#: Half-width of the midline strip, mm.
STRIP_MM = 2.5
#: The profile's extent below the nose tip, mm (heights ``-PROFILE_MM`` to ``-3``).
PROFILE_MM = 75.0
#: The chin's profile reaches this far below the nose tip, mm.
CHIN_PROFILE_MM = 110.0
#: The chin's front (pogonion) is looked for this far below the lip line, mm.
CHIN_SEARCH_MM = (5.0, 50.0)
#: The chin ends below where the profile falls this far behind the chin's front, mm.
MENTON_MM = 25.0
#: Where the subnasale is looked for: heights below the nose tip, mm.
SUBNASALE_MM = (-32.0, -6.0)
#: Radius about the nose-tip landmark searched for the geometric nose tip, mm (small: a
#: pitch error of ``up`` tilts forward, and a wide search would find the lips).
NOSE_RADIUS_MM = 10.0
#: Fewest filled bins for a profile to be read.
MIN_BINS = 15
#: Fewest empty bins in a row read as the open lip gap.
MIN_GAP_BINS = 2
#: Half-width of the chords a notch is measured from, mm.
HULL_MM = 8.0
#: Least depth of a notch below its chord, mm.
NOTCH_MM = 0.4
#: Least distance of the stomion below the subnasale, mm.
LIP_SPACING_MM = 6.0
#: Offset of the two strips beside the midline that must confirm its lip line, mm.
SIDE_MM = 5.0
#: How close a side strip's lip line must be to the midline's to confirm it, mm.
AGREE_MM = 2.5

_NOSE_TIP = 30
_MIDLINE_NOSE = (27, 28, 29, 30, 33)  # nose bridge, tip and subnasale: the midline's x
_INNER_LIPS = (62, 66)  # upper and lower inner-lip midpoints: the landmarks' stomion
_CHIN = 8
_EYE_CORNERS = (36, 45)


def midline_frame(
    landmarks: np.ndarray, up: np.ndarray, forward: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The face's (up, forward, lateral) unit vectors, (3,) each.

    Lateral runs along the outer eye corners (iBUG 36 to 45), so the midline plane it is
    the normal of does not depend on the scan's estimated forward, which a turned head
    can put 20-40° off; up is the scan's ``up`` made orthogonal to it, and forward
    completes the frame on ``forward``'s side. ``landmarks``: (l >= 46, 3) mm.
    """
    landmarks = np.asarray(landmarks, dtype=np.float64)
    lateral = landmarks[_EYE_CORNERS[1]] - landmarks[_EYE_CORNERS[0]]
    up = np.asarray(up, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):  # coincident corners: NaN
        lateral = lateral / np.linalg.norm(lateral)
        up = up - (up @ lateral) * lateral
        up = up / np.linalg.norm(up)
    ahead = np.cross(lateral, up)
    if ahead @ np.asarray(forward, dtype=np.float64) < 0:
        ahead = -ahead
    return up, ahead, lateral


def geometric_nose_tip(
    points: np.ndarray, landmark: np.ndarray, forward: np.ndarray, *, radius: float
) -> np.ndarray | None:
    """The scan's nose tip: the vertex most advanced along ``forward`` within ``radius``
    mm of the nose-tip ``landmark`` (iBUG 30), (3,) mm; None when no vertex is that near.

    Parameters
    ----------
    points : (n, 3) float
        Scan vertices, mm.
    landmark : (3,) float
        The nose-tip landmark, mm.
    forward : (3,) float
        Unit direction the face looks in (scan frame).
    radius : float, keyword-only
        Search radius, mm.
    """
    points = np.asarray(points, dtype=np.float64)
    near = points[np.linalg.norm(points - np.asarray(landmark, dtype=np.float64), axis=1) <= radius]
    return None if not len(near) else near[int(np.argmax(near @ np.asarray(forward)))]


def midline_profile(
    points: np.ndarray,
    landmarks: np.ndarray,
    up: np.ndarray,
    forward: np.ndarray,
    *,
    aside_mm: float = 0.0,
    below_mm: float = PROFILE_MM,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The surface's most forward depth in height bins along the face's midline.

    Parameters
    ----------
    points : (n, 3) float
        Scan vertices, mm.
    landmarks : (l >= 34, 3) float
        Mesh landmarks, mm, iBUG order: the nose (27-30, 33) places the midline strip
        (:data:`STRIP_MM` either side) and the nose tip its origin.
    up, forward : (3,) float
        The scan's up and the direction the face looks in (scan frame).
    aside_mm : float, keyword-only
        The strip's offset from the midline along the eye corners' direction, mm.
    below_mm : float, keyword-only
        How far below the nose tip the profile reaches, mm.

    Returns
    -------
    heights : (b,) float
        Bin centres, mm along up from the geometric nose tip (the vertex most advanced
        along forward within :data:`NOSE_RADIUS_MM` of landmark 30), from
        ``-below_mm`` up to ``-3``, 1 mm apart or, on a coarser scan, the median
        spacing of the strip's vertices.
    depths : (b,) float
        The most forward vertex of each bin, mm along forward from the nose tip; NaN
        where the strip holds no vertex (a hole, the lip gap, beyond the scan).
    tip : (3,) float
        The geometric nose tip, mm.
    """
    pts = np.asarray(points, dtype=np.float64)
    lm = np.asarray(landmarks, dtype=np.float64)
    up, forward, lateral = midline_frame(lm, up, forward)
    tip = geometric_nose_tip(pts, lm[_NOSE_TIP], forward, radius=NOSE_RADIUS_MM)
    tip = lm[_NOSE_TIP] if tip is None else tip
    centre = float(np.mean(lm[list(_MIDLINE_NOSE)] @ lateral)) + aside_mm
    rel = pts - tip
    height, depth = rel @ up, rel @ forward
    lo, hi = -float(below_mm), -3.0
    keep = (np.abs(pts @ lateral - centre) < STRIP_MM) & (height > lo - 2.0) & (height < hi + 2.0)
    step = 1.0
    if keep.sum() > 1:  # bins no finer than the scan's vertex spacing in the strip
        spacing = cKDTree(pts[keep]).query(pts[keep], k=2)[0][:, 1]
        step = max(1.0, float(np.median(spacing)))
    heights = np.arange(lo, hi + step / 2, step)
    index = np.clip(np.round((height[keep] - lo) / step).astype(np.int64), 0, len(heights) - 1)
    depths = np.full(len(heights), -np.inf)
    np.maximum.at(depths, index, depth[keep])
    depths[~np.isfinite(depths)] = np.nan
    return heights, depths, tip


def _concavity(p: np.ndarray, half: int) -> np.ndarray:
    """(b,) how far each bin lies below the upper hull of the profile within ``half`` bins
    either side (the highest chord over it), mm: unchanged by a shear, so a pitch error
    of the scan's up does not move the notches."""
    n = len(p)
    out = np.zeros(n)
    for j in range(1, n - 1):
        a = np.arange(max(0, j - half), j)
        b = np.arange(j + 1, min(n, j + half + 1))
        t = (j - a)[:, None] / (b[None, :] - a[:, None])
        chord = p[a][:, None] + t * (p[b][None, :] - p[a][:, None])
        out[j] = max(0.0, float(chord.max()) - p[j])
    return out


def lip_line_height(heights: np.ndarray, depths: np.ndarray) -> float:
    """Height of the stomion on a midline profile (:func:`midline_profile`), mm.

    Along the profile the surface dips below the chords over it (its local upper hull,
    :data:`HULL_MM` either side) in notches: the subnasale under the nose, the stomion
    between the lips, the labiomental fold above the chin. The subnasale is the deepest
    notch within :data:`SUBNASALE_MM`; the stomion is the first notch at least
    :data:`LIP_SPACING_MM` below it, or the middle of the first run of at least
    :data:`MIN_GAP_BINS` empty bins there (an open mouth's gap). The profile is read
    after filling isolated empty bins by interpolation and (1 mm bins) a 3 mm moving
    average. Notches are measured from chords, so a pitch error of ``up`` (a shear of the
    profile) leaves them in place.

    Returns
    -------
    float
        mm along up from the nose tip (negative); NaN when the profile has fewer than
        :data:`MIN_BINS` filled bins or shows no lip line.

    Examples
    --------
    >>> h = np.arange(-75.0, -2.0)                      # 1 mm bins below the nose tip
    >>> lips = -14 - 2 * np.cos((h + 31) * np.pi / 7)   # lips at -24 and -38, met at -31
    >>> d = np.where(h >= -20, 0.9 * h, lips)           # the nose falling to the subnasale
    >>> lip_line_height(h, d)
    -31.0
    >>> lip_line_height(h, d + 0.3 * h)                 # the same face pitched by 17°
    -31.0
    >>> d[(h < -29) & (h > -34)] = np.nan               # an open mouth: a gap of 4 mm
    >>> lip_line_height(h, d)
    -31.5
    """
    heights = np.asarray(heights, dtype=np.float64)
    filled = np.isfinite(depths)
    if filled.sum() < MIN_BINS:
        return float("nan")
    p = np.where(filled, depths, np.interp(heights, heights[filled], depths[filled]))
    step = float(heights[1] - heights[0])
    if step < 1.5:
        p = np.convolve(np.pad(p, 1, mode="edge"), np.ones(3) / 3.0, mode="valid")
    depth = _concavity(p, max(2, int(round(HULL_MM / step))))
    notch = (depth > NOTCH_MM) & (depth >= np.roll(depth, 1)) & (depth >= np.roll(depth, -1))
    notch[[0, -1]] = False
    upper = notch & (heights > SUBNASALE_MM[0]) & (heights < SUBNASALE_MM[1])
    if not upper.any():
        return float("nan")
    sub = int(np.nonzero(upper)[0][np.argmax(depth[upper])])
    top = int(np.searchsorted(heights, heights[sub] - LIP_SPACING_MM, side="right")) - 1
    gap: list[int] = []
    for j in range(top, 0, -1):  # bins run upwards: walk down the face
        if not filled[j]:
            gap.append(j)
            continue
        if len(gap) >= MIN_GAP_BINS:
            break
        if notch[gap + [j]].any():  # a notch here or in a one-bin hole (the lips' seam)
            return float(heights[next(i for i in gap + [j] if notch[i])])
        gap = []
    return float(heights[gap].mean()) if len(gap) >= MIN_GAP_BINS else float("nan")


@dataclass(frozen=True, eq=False)
class MidlineReading:
    """What a scan's midline profile shows, read once (:func:`read_midline`).

    It depends on the landmarks only through the nose (27-30, 33) and the outer eye
    corners (36, 45), which place the strip and its frame, so one reading serves to judge
    the mouth and the chin, before and after either is moved.

    Attributes
    ----------
    tip : (3,) float
        The geometric nose tip, mm (the profile's origin).
    up, forward, lateral : (3,) float
        The face's unit frame (:func:`midline_frame`).
    lip_line : float
        The scan's lip line, mm along ``up`` from ``tip``, confirmed by a strip beside the
        midline (:func:`mouth_offset`); NaN when not found or not confirmed.
    chin_front : float
        Depth of the chin's front (pogonion), mm along ``forward`` from ``tip``: the most
        forward point of the profile (reaching :data:`CHIN_PROFILE_MM` below the nose
        tip) between :data:`CHIN_SEARCH_MM` below the lip line; NaN without one.
    menton : (3,) float or None
        Where the chin ends below (:func:`menton`), mm; None without a chin front.
    """

    tip: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    lateral: np.ndarray
    lip_line: float
    chin_front: float
    menton: np.ndarray | None

    def mouth_offset(self, landmarks: np.ndarray) -> float:
        """:func:`mouth_offset` of ``landmarks`` ((l >= 67, 3) mm, iBUG order)."""
        lips = np.asarray(landmarks, dtype=np.float64)[list(_INNER_LIPS)].mean(axis=0)
        return float((lips - self.tip) @ self.up) - self.lip_line

    def chin_depth(self, landmarks: np.ndarray) -> float:
        """:func:`chin_depth` of ``landmarks`` ((l >= 9, 3) mm, iBUG order)."""
        chin = np.asarray(landmarks, dtype=np.float64)[_CHIN]
        return float(self.chin_front - (chin - self.tip) @ self.forward)


def read_midline(
    points: np.ndarray, landmarks: np.ndarray, up: np.ndarray, forward: np.ndarray
) -> MidlineReading | None:
    """Read the scan's midline profile: its lip line, chin front and menton.

    Parameters
    ----------
    points : (n, 3) float
        Scan vertices, mm.
    landmarks : (l >= 46, 3) float
        Mesh landmarks, mm, iBUG order (the nose and eye corners are used).
    up, forward : (3,) float
        The scan's up and forward (scan frame).

    Returns
    -------
    MidlineReading or None
        None when the eye corners coincide (no midline).
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    unit_up, ahead, lateral = midline_frame(lm, up, forward)
    if not np.isfinite(unit_up).all():  # degenerate landmarks: no midline
        return None
    profile = partial(midline_profile, points, lm, up, forward)
    heights, depths, tip = profile()
    scan = lip_line_height(heights, depths)
    beside = [lip_line_height(*profile(aside_mm=side)[:2]) for side in (-SIDE_MM, SIDE_MM)]
    if not any(abs(h - scan) <= AGREE_MM for h in beside):  # NaN compares False
        scan = float("nan")  # the lip line runs across the mouth; a notch that does not is not it
    heights, depths, _ = profile(below_mm=CHIN_PROFILE_MM)
    near, far = CHIN_SEARCH_MM
    window = (heights < scan - near) & (heights > scan - far) & np.isfinite(depths)
    front, end = float("nan"), None
    if window.any():  # NaN lip line: no window
        j = int(np.argmax(np.where(window, depths, -np.inf)))
        front = float(depths[j])
        while j > 0 and np.isfinite(depths[j - 1]) and depths[j - 1] > front - MENTON_MM:
            j -= 1  # bins run upwards: walk down to where the chin turns back to the neck
        aside = float(np.mean(lm[list(_MIDLINE_NOSE)] @ lateral) - tip @ lateral)
        end = tip + heights[j] * unit_up + depths[j] * ahead + aside * lateral
    return MidlineReading(tip, unit_up, ahead, lateral, scan, front, end)


def mouth_offset(
    points: np.ndarray, landmarks: np.ndarray, up: np.ndarray, forward: np.ndarray
) -> float:
    """How far the landmarks' lip line lies above the scan's, mm (negative: below).

    The landmarks' lip line is the mean height of the inner-lip midpoints (iBUG 62 and
    66); the scan's is :func:`lip_line_height` on :func:`midline_profile`, taken only
    when the profile of a strip :data:`SIDE_MM` to one side or the other finds it too
    (within :data:`AGREE_MM`): the lips meet along a line across the mouth, while a notch
    of the philtrum or of a pressed lip is local. Both heights are measured along ``up``
    from the geometric nose tip. Arguments as :func:`read_midline` (landmarks
    (l >= 67, 3)).

    Returns
    -------
    float
        NaN when the profile shows no lip line, the strips beside it do not confirm it,
        or the eye corners coincide.
    """
    reading = read_midline(points, landmarks, up, forward)
    return float("nan") if reading is None else reading.mouth_offset(landmarks)


def chin_depth(
    points: np.ndarray, landmarks: np.ndarray, up: np.ndarray, forward: np.ndarray
) -> float:
    """How far the chin landmark (iBUG 8) lies behind the front of the scan's chin, mm.

    The chin's front (pogonion) is the most forward point of the midline profile
    (:func:`midline_profile`, reaching :data:`CHIN_PROFILE_MM` below the nose tip) between
    :data:`CHIN_SEARCH_MM` below the scan's lip line (:func:`lip_line_height`, confirmed
    as :func:`mouth_offset` confirms it). A chin landmark on the face lies under the
    chin's front, 18-33 mm behind it in true annotations of three synthetic populations;
    one on the neck (a texture's chin outline mapped onto the neck behind it) lies
    50-120 mm behind. Arguments as :func:`read_midline` (landmarks (l >= 67, 3)).

    Returns
    -------
    float
        mm along the face's forward (positive: behind); NaN when there is no confirmed lip
        line or no profile below it.
    """
    reading = read_midline(points, landmarks, up, forward)
    return float("nan") if reading is None else reading.chin_depth(landmarks)


def menton(
    points: np.ndarray, landmarks: np.ndarray, up: np.ndarray, forward: np.ndarray
) -> np.ndarray | None:
    """Where the scan's chin ends below: (3,) mm on the midline, or None.

    Walking down the chin's midline profile (:func:`chin_depth`) from its front, the last
    bin still within :data:`MENTON_MM` of the front's depth, before the surface turns back
    to the neck. True chin annotations (iBUG 8) lie a median 3-6 mm and at most 24 mm
    from it on three synthetic populations; it stands in for a chin landmark found on
    the neck. Arguments as :func:`read_midline`; the point is on the midline plane, not
    necessarily on the surface.
    """
    reading = read_midline(points, landmarks, up, forward)
    return None if reading is None else reading.menton

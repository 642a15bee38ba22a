"""A third face population: smooth random deformations of a base prior's heads.

The procedural and ICT-FaceKit priors are linear models whose identities stay within a
learnt (ICT) or hand-set (procedural) range. :func:`varied_prior` wraps either and
deforms each subject's head by a smooth warp with random parameters, to faces outside
that range: broader and narrower, longer and shorter lower faces, asymmetric, child-like
and aged. The warp moves every vertex of the base topology, so the correspondence stays
known (vertex ``i`` is the same point of the face in every subject) and the landmarks,
being vertices, move with it.

The warp (:meth:`VariedFacePrior.shape`)
    Applied to the base shape ``p`` (identity and expression), with weights evaluated at
    each vertex's *template* position ``q`` (the base mean face, so that a region means
    the same skin under any expression), in this order; ``a_1 .. a_13`` are the
    subject's deformation coefficients, each in [-1, 1] (:data:`DEFORMATIONS`), and
    three numbers for each of six bumps:

    1. broad / narrow: x scaled by ``exp(0.17 a_1)`` about the face centre (the mean of
       iBUG 27 and 8), ``|a_1|`` drawn from [0.35, 1] so that every subject is clearly
       one or the other;
    2. tall / short: y scaled by ``exp(0.11 a_2)``;
    3. deep / flat: z by ``exp(0.09 a_3)``;
    4. lower-face length: below the nose base (iBUG 33) y moves by ``0.2 a_4 (q_y -
       y_33)``, fading in over 20 mm;
    5. jaw width: x scaled by ``1 + 0.18 a_5`` below the mouth, fading in from the mouth
       to the chin;
    6. one side larger: x scaled by ``1 + 0.07 a_6 tanh(q_x / 20 mm)``;
    7. tilt: y moves by ``0.05 a_7 q_x`` over the face (eyes, brows and mouth slope);
    8. jaw deviation: x moves by ``7 a_8`` mm below the nose, fading in to the chin;
    9. nose deviation: x moves by ``3.5 a_9`` mm times a Gaussian (12 mm) at the nose;
    10. age: child-like for ``a_10 < 0`` (the face below the eyes shortened by
        ``0.16 |a_10|`` of its height, the head scaled by ``1 - 0.1 |a_10|``), aged for
        ``a_10 > 0`` (jowls sag by ``6 a_10`` mm and the nose tip by ``3 a_10`` mm,
        Gaussians of 14 and 8 mm; the lips thin by ``25 a_10`` % towards the mouth line);
    11. forehead slope: z moves by ``-6 a_11 smoothstep(brows, brows + 50 mm)``;
    12. six random bumps in depth (z, amplitude ``3 a`` mm, Gaussian radius 18-30 mm at
        random front-of-face vertices): the rest of what makes a face itself. (Along the
        surface normals instead, a bump would push the inner lips, whose normals face
        each other, through one another.)

    Broad faces tend to be shorter: ``a_2`` is drawn as ``-0.5 a_1 + 0.5 u`` with ``u``
    uniform in [-1, 1]. Every term is a displacement that is a smooth function of the
    template position with a gradient well below 1, so the warp folds no triangle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from morphable.geometry.ops import vertex_normals
from morphable.synth.albedo import SkinAlbedo
from morphable.synth.priors import EMOTIONS, FaceTopology, LinearFacePrior

__all__ = ["DEFORMATIONS", "VariedFacePrior", "face_proportions", "varied_prior"]

#: Names of the deformation coefficients appended to the base identity, in order.
DEFORMATIONS: tuple[str, ...] = (
    "width", "height", "depth", "lower_face", "jaw_width", "side_size", "tilt",
    "jaw_deviation", "nose_deviation", "age", "forehead",
)  # fmt: skip
#: Left-right iBUG pairs whose mismatch :func:`face_proportions` calls asymmetry: jaw
#: ends, outer eye corners, mouth corners, lower jaw, nostrils.
SYMMETRIC_PAIRS = ((0, 16), (36, 45), (48, 54), (3, 13), (31, 35))
_N_BUMPS = 6
# per bump: amplitude, radius, centre (a vertex index drawn from the front of the face)
_N_COEFFICIENTS = len(DEFORMATIONS) + 3 * _N_BUMPS


def _smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass(frozen=True, eq=False)
class VariedFacePrior:
    """A base prior whose heads are deformed by a smooth random warp (module docstring).

    Parameters
    ----------
    base : LinearFacePrior
        The procedural or ICT-FaceKit prior.
    name : str
        Recorded in ground truth.

    Identity coefficients are the base's followed by :data:`DEFORMATIONS` coefficients
    (each in [-1, 1]) and three numbers per bump (amplitude in [-1, 1], radius and
    centre in [0, 1)).
    """

    base: LinearFacePrior
    name: str = "varied"
    _fields: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        template = self.base.topology.points
        lm = template[self.base.topology.landmarks]
        normals = vertex_normals(template, self.base.topology.triangles)
        front = normals[:, 2] > 0.3
        front &= np.abs(template[:, 0] - lm[27, 0]) < 60.0
        front &= (template[:, 1] > lm[8, 1]) & (template[:, 1] < lm[19, 1] + 20.0)
        object.__setattr__(
            self,
            "_fields",
            {
                "centre": 0.5 * (lm[27] + lm[8]),
                "bump_centres": np.flatnonzero(front),
            },
        )

    @property
    def topology(self) -> FaceTopology:
        """The base topology (its template is the undeformed base mean)."""
        return self.base.topology

    @property
    def expression_names(self) -> tuple[str, ...]:
        return self.base.expression_names

    @property
    def emotions(self) -> tuple[str, ...]:
        return tuple(e for e in EMOTIONS if e in self.base.emotions)

    @property
    def source_vertices(self) -> np.ndarray | None:
        return self.base.source_vertices

    @property
    def n_identity(self) -> int:
        """Base identity coefficients plus the deformation coefficients."""
        return self.base.n_identity + _N_COEFFICIENTS

    def sample_identity(self, rng: np.random.Generator) -> np.ndarray:
        """``(k,)`` float64: the base identity, then the deformation coefficients."""
        base = self.base.sample_identity(rng)
        a = rng.uniform(-1.0, 1.0, len(DEFORMATIONS))
        a[0] = np.sign(a[0] or 1.0) * (0.35 + 0.65 * abs(a[0]))  # clearly broad or narrow
        a[1] = -0.5 * a[0] + 0.5 * a[1]  # ... and then rather short or tall
        bumps = np.column_stack(
            [rng.uniform(-1.0, 1.0, _N_BUMPS), rng.random(_N_BUMPS), rng.random(_N_BUMPS)]
        ).ravel()
        return np.concatenate([base, a, bumps])

    def expression(self, emotion: str, rng: np.random.Generator) -> np.ndarray:
        return self.base.expression(emotion, rng)

    def albedo(self, rng: np.random.Generator) -> SkinAlbedo:
        return self.base.albedo(rng)

    def shape(self, identity: np.ndarray, expression: np.ndarray) -> np.ndarray:
        """``(n, 3)`` float64: the base shape deformed by the subject's warp, mm."""
        identity = np.asarray(identity, dtype=np.float64)
        if identity.shape != (self.n_identity,):
            raise ValueError(f"identity must have shape ({self.n_identity},), got {identity.shape}")
        k = self.base.n_identity
        points = self.base.shape(identity[:k], expression)
        return self.deform(points, identity[k:])

    def deform(self, points: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
        """The warp of the module docstring applied to base-topology ``points`` (n, 3)."""
        a = np.asarray(coefficients, dtype=np.float64)
        if a.shape != (_N_COEFFICIENTS,):
            raise ValueError(f"need {_N_COEFFICIENTS} deformation coefficients, got {a.shape}")
        topology = self.base.topology
        q = topology.points
        lm = q[topology.landmarks]
        qx, qy = q[:, 0] - lm[27, 0], q[:, 1]
        front = _smoothstep(lm[0, 2] - 40.0, lm[0, 2], q[:, 2])  # the front of the head
        centre = self._fields["centre"]
        y_nose, y_mouth, y_chin = lm[33, 1], lm[48:68, 1].mean(), lm[8, 1]
        y_eyes, y_brows = lm[36:48, 1].mean(), lm[17:27, 1].mean()
        p = np.array(points, dtype=np.float64, copy=True)
        # 1-3: broad / narrow, tall / short, deep / flat (whole head)
        p = centre + (p - centre) * np.exp([0.17 * a[0], 0.11 * a[1], 0.09 * a[2]])
        below_nose = _smoothstep(y_nose, y_nose - 20.0, qy)
        to_chin = _smoothstep(y_mouth, y_chin, qy)
        to_chin_from_nose = _smoothstep(y_nose, y_chin, qy)
        # 4: lower-face length
        p[:, 1] += 0.2 * a[3] * (qy - y_nose) * below_nose
        # 5: jaw width
        p[:, 0] = centre[0] + (p[:, 0] - centre[0]) * (1.0 + 0.18 * a[4] * to_chin)
        # 6: one side larger; 7: tilt; 8: jaw deviation; 9: nose deviation
        p[:, 0] = centre[0] + (p[:, 0] - centre[0]) * (1.0 + 0.07 * a[5] * np.tanh(qx / 20.0))
        face = front * _smoothstep(y_chin - 30.0, y_chin, qy)
        p[:, 1] += 0.05 * a[6] * qx * face
        p[:, 0] += 7.0 * a[7] * to_chin_from_nose * front
        nose = np.exp(-0.5 * (qx**2 + (qy - 0.5 * (lm[27, 1] + lm[33, 1])) ** 2) / 12.0**2)
        p[:, 0] += 3.5 * a[8] * nose * front
        # 10: age
        child, aged = max(-a[9], 0.0), max(a[9], 0.0)
        if child:
            below_eyes = _smoothstep(y_eyes, y_eyes - 15.0, qy) * front
            p[:, 1] += 0.16 * child * (y_eyes - qy) * below_eyes
            p = centre + (p - centre) * (1.0 - 0.1 * child)
        if aged:
            for side in (-1.0, 1.0):
                jowl = np.exp(
                    -0.5 * ((qx - side * 0.8 * abs(lm[4, 0] - lm[27, 0])) ** 2
                            + (qy - 0.5 * (y_mouth + y_chin)) ** 2) / 14.0**2
                )  # fmt: skip
                p[:, 1] -= 6.0 * aged * jowl * front
            tip = np.exp(-0.5 * (qx**2 + (qy - lm[30, 1]) ** 2) / 8.0**2)
            p[:, 1] -= 3.0 * aged * tip * front
            lips = np.exp(-0.5 * (qx / 25.0) ** 2) * np.exp(-0.5 * ((qy - y_mouth) / 8.0) ** 2)
            p[:, 1] -= 0.25 * aged * (qy - y_mouth) * lips * front
        # 11: forehead slope
        p[:, 2] -= 6.0 * a[10] * _smoothstep(y_brows, y_brows + 50.0, qy) * front
        # 12: bumps in depth
        centres = self._fields["bump_centres"]
        for amplitude, radius, where in a[len(DEFORMATIONS) :].reshape(-1, 3):
            c = q[centres[min(int(where * len(centres)), len(centres) - 1)]]
            r = 18.0 + 12.0 * radius
            p[:, 2] += 3.0 * amplitude * np.exp(-0.5 * np.sum((q - c) ** 2, axis=1) / r**2)
        return p


def face_proportions(landmarks: np.ndarray) -> tuple[float, float]:
    """Width / height ratio and left-right asymmetry (mm) of a face from its landmarks.

    Width is the distance between iBUG 0 and 16, height between 27 and 8. Asymmetry is
    the mean over :data:`SYMMETRIC_PAIRS` of the difference of the two points' distances
    from the midline (the mean x of 27 and 8) plus their height difference, canonical
    frame.

    Parameters
    ----------
    landmarks : (68, 3) float
        iBUG landmarks, canonical frame, mm.

    Examples
    --------
    >>> from morphable.synth.procedural import procedural_prior
    >>> prior = procedural_prior(n_lon=120, n_rows=80)
    >>> ratio, asymmetry = face_proportions(prior.topology.points[prior.topology.landmarks])
    >>> 1.0 < ratio < 1.6, asymmetry < 1.0
    (True, True)
    """
    p = np.asarray(landmarks, dtype=np.float64)
    ratio = float(np.linalg.norm(p[0] - p[16]) / np.linalg.norm(p[27] - p[8]))
    mid = 0.5 * (p[27, 0] + p[8, 0])
    asymmetry = np.mean(
        [abs(abs(p[a, 0] - mid) - abs(p[b, 0] - mid)) + abs(p[a, 1] - p[b, 1])
         for a, b in SYMMETRIC_PAIRS]
    )  # fmt: skip
    return ratio, float(asymmetry)


def varied_prior(base: LinearFacePrior) -> VariedFacePrior:
    """The varied population over ``base`` (module docstring).

    Named ``"varied"`` over the procedural prior, ``"varied-<base name>"`` otherwise.
    """
    name = "varied" if base.name == "procedural" else f"varied-{base.name}"
    return VariedFacePrior(base=base, name=name)

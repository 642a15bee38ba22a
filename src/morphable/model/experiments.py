"""The thesis's model experiments (chapter 7) and two measures beyond it.

Out-of-sample projection (thesis 7.2)
    For each model (the mixed model and one per emotion) three of its training faces are
    held out, chosen with an ``rng``; for the mixed model they are stratified over the
    emotions (one neutral, one happy, one sad face, as fig. 7.11). The model is rebuilt
    from the remaining ``k - 3`` faces and every held-out face of *any* model that the
    rebuilt model did not train on is projected onto its ``k - 4`` leading components
    (eq. 7.15) and rebuilt (eq. 7.2). A happy face held out from the mixed model is thus
    also projected onto the neutral and sad models (which never saw a happy face): the
    table has one cell per model and held-out emotion. The error of each face is the
    normalised error of eq. 7.16,

        e = <error|error> / <F_out|F_out>,

    for shape (``e_s``, vectors in mm about the aligned frame's origin) and colour
    (``e_t``, RGB in [0, 1]). For tangent-space models the reconstruction is scaled back
    by the face's own tangent factor (:meth:`SubModel.reconstruct`), which leaves the
    ratio exactly as in the tangent plane. Because ``<F_out|F_out>`` is dominated by the
    face's distance from the origin, the mean-centred ratio
    ``|error|**2 / |F_out - F_m|**2`` (the share of the face's deviation from the mean
    that the model misses) and the mean per-vertex error in mm are reported too.

Emotion separation (beyond the thesis, 7.1's "role of emotion" discussion)
    The training faces are projected onto the mixed model (sigma-unit coefficients). Per
    component: the Fisher ratio of the emotion labels (between-class over within-class
    scatter of the coefficient) and, per emotion, the one-vs-rest area under the ROC
    curve, computed from ranks (Mann-Whitney U, ties averaged). A component's sign is
    arbitrary, so ``max(AUC, 1 - AUC)`` is its separating power.

Expression subspace (beyond the thesis)
    :func:`principal_angles` between the span of a model's leading components and an
    expression subspace. :func:`expression_differences` gives, per subject, the
    differences between each emotional face and the subject's neutral face (registered
    faces on the reference topology, or true faces on a prior's topology);
    :func:`expression_basis` takes their leading principal directions (uncentred SVD) as
    the expression subspace. On synthetic data the true differences are mapped onto the
    reference topology by ``benchmarks/bench_model_quality.py`` (method stated there).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from morphable.model.model import SubModel, submodel_from_pca
from morphable.model.pca import fit_pca

__all__ = [
    "ProjectionCase",
    "ProjectionExample",
    "ProjectionExperiment",
    "SeparationResult",
    "auc_one_vs_rest",
    "choose_held_out",
    "emotion_separation",
    "expression_basis",
    "expression_differences",
    "fisher_ratio",
    "normalised_error",
    "principal_angles",
    "projection_experiment",
]

#: faces held out per model (thesis 7.2)
N_HELD_OUT = 3


def normalised_error(reconstruction: np.ndarray, face: np.ndarray) -> float:
    """``<error|error> / <F_out|F_out>`` of eq. 7.16.

    Parameters
    ----------
    reconstruction, face : (D,) float
        Rebuilt and original attribute vectors (same units).

    Examples
    --------
    >>> normalised_error(np.array([1.0, 1.0]), np.array([1.0, 0.0]))
    1.0
    """
    f = np.asarray(face, dtype=np.float64)
    error = np.asarray(reconstruction, dtype=np.float64) - f
    denominator = float(f @ f)
    if denominator <= 0:
        raise ValueError("face vector is all zeros: eq. 7.16 undefined")
    return float(error @ error) / denominator


@dataclass(frozen=True)
class ProjectionCase:
    """One held-out face projected onto one model (thesis 7.2).

    Attributes
    ----------
    model : str
        Model name ("mixed" or a group).
    face : int
        Index of the held-out face in the training arrays.
    emotion : str
        The held-out face's emotion.
    n_train : int
        Faces the rebuilt model was trained on (``k - 3``).
    n_components : int
        Components projected on (``k - 4``).
    e_shape, e_colour : float
        Eq. 7.16 for shape and colour (NaN without colour).
    e_shape_centred, e_colour_centred : float
        ``|error|**2 / |F_out - F_m|**2``.
    mean_error : float
        Mean per-vertex distance, mm.
    mean_colour_error : float
        Mean per-vertex RGB distance, [0, 1] units (NaN without colour).
    """

    model: str
    face: int
    emotion: str
    n_train: int
    n_components: int
    e_shape: float
    e_colour: float
    e_shape_centred: float
    e_colour_centred: float
    mean_error: float
    mean_colour_error: float


@dataclass(frozen=True, eq=False)
class ProjectionExample:
    """A held-out face and its reconstruction by the model it was held out of.

    Attributes
    ----------
    model : str
    face : int
    emotion : str
    points, reconstruction : (N, 3) float64
        mm, aligned frame.
    colours, colour_reconstruction : (N, 3) float64 in [0, 1] or None
    """

    model: str
    face: int
    emotion: str
    points: np.ndarray
    reconstruction: np.ndarray
    colours: np.ndarray | None
    colour_reconstruction: np.ndarray | None

    @property
    def vertex_error(self) -> np.ndarray:
        """(N,) float64: per-vertex distance between face and reconstruction, mm."""
        return np.linalg.norm(self.reconstruction - self.points, axis=1)


@dataclass(frozen=True, eq=False)
class ProjectionExperiment:
    """Result of :func:`projection_experiment`.

    Attributes
    ----------
    cases : tuple of ProjectionCase
        Every (model, held-out face) projection, models in the given order.
    examples : tuple of ProjectionExample
        Each model's own held-out faces, rebuilt (figures 7.8-7.11).
    held_out : mapping of str to tuple of int
        The faces held out of each model.
    """

    cases: tuple[ProjectionCase, ...]
    examples: tuple[ProjectionExample, ...]
    held_out: Mapping[str, tuple[int, ...]]

    def table(self) -> list[dict]:
        """One row per (model, held-out emotion): means over that cell's faces.

        Keys: ``model, emotion, n_faces, n_train, n_components, e_shape, e_colour,
        e_shape_centred, e_colour_centred, mean_error_mm, mean_colour_error``.
        """
        rows = []
        keys = []
        for case in self.cases:
            if (case.model, case.emotion) not in keys:
                keys.append((case.model, case.emotion))
        for model, emotion in keys:
            cell = [c for c in self.cases if c.model == model and c.emotion == emotion]

            def mean(name: str, cell=cell) -> float:
                return float(np.mean([getattr(c, name) for c in cell]))

            rows.append(
                {
                    "model": model,
                    "emotion": emotion,
                    "n_faces": len(cell),
                    "n_train": cell[0].n_train,
                    "n_components": cell[0].n_components,
                    "e_shape": mean("e_shape"),
                    "e_colour": mean("e_colour"),
                    "e_shape_centred": mean("e_shape_centred"),
                    "e_colour_centred": mean("e_colour_centred"),
                    "mean_error_mm": mean("mean_error"),
                    "mean_colour_error": mean("mean_colour_error"),
                }
            )
        return rows


def choose_held_out(
    emotions: Sequence[str], members: np.ndarray, rng: np.random.Generator, *, count: int = 3
) -> tuple[int, ...]:
    """Pick ``count`` faces of ``members``, spread over their emotions as evenly as possible.

    Emotions are taken in sorted order, round robin; within an emotion the faces are
    shuffled by ``rng``. For a single-emotion group this is ``count`` random faces.

    Returns
    -------
    tuple of int
        Sorted face indices.

    Examples
    --------
    >>> choose_held_out(["a", "a", "b", "b", "c"], np.arange(5), np.random.default_rng(0))[2]
    4
    """
    members = np.asarray(members, dtype=np.int64)
    if count > len(members):
        raise ValueError(f"cannot hold out {count} of {len(members)} faces")
    pools = {}
    for emotion in sorted({emotions[i] for i in members}):
        pool = members[[emotions[i] == emotion for i in members]]
        pools[emotion] = list(pool[rng.permutation(len(pool))])
    chosen: list[int] = []
    while len(chosen) < count:
        for emotion in sorted(pools):
            if pools[emotion] and len(chosen) < count:
                chosen.append(int(pools[emotion].pop(0)))
    return tuple(sorted(chosen))


def _per_vertex(diff: np.ndarray) -> float:
    return float(np.linalg.norm(diff.reshape(-1, 3), axis=1).mean())


def _centred(reconstruction: np.ndarray, face: np.ndarray, mean: np.ndarray) -> float:
    error = reconstruction - face
    deviation = face - mean
    return float(error @ error) / max(float(deviation @ deviation), np.finfo(float).tiny)


def projection_experiment(
    shapes: np.ndarray,
    colours: np.ndarray | None,
    emotions: Sequence[str],
    groups: Mapping[str, np.ndarray],
    *,
    rng: np.random.Generator,
    tangent: bool = True,
    n_held_out: int = N_HELD_OUT,
) -> ProjectionExperiment:
    """The out-of-sample projection test of thesis 7.2 (module docstring).

    Parameters
    ----------
    shapes : (k, N, 3) float
        All training faces, mm, aligned frame.
    colours : (k, N, 3) float in [0, 1], optional
    emotions : sequence of str
        Emotion of each face.
    groups : mapping of str to (k_g,) int
        Each model's training faces (e.g. ``{"mixed": all, "happy": ...}``), in the order
        the table should list them. Models with fewer than ``n_held_out + 2`` faces are
        skipped (no component would remain).
    rng : numpy.random.Generator
        Chooses the held-out faces (models in the given order).
    tangent : bool
        Tangent-space (thesis) or plain PCA, as the models were built.
    n_held_out : int
        Faces held out per model (3 in the thesis).

    Returns
    -------
    ProjectionExperiment
    """
    s = np.asarray(shapes, dtype=np.float64)
    k = len(s)
    if s.ndim != 3 or s.shape[2] != 3:
        raise ValueError(f"shapes must have shape (k, N, 3), got {s.shape}")
    if len(emotions) != k:
        raise ValueError(f"emotions must hold {k} entries, got {len(emotions)}")
    xs = s.reshape(k, -1)
    xc = None if colours is None else np.asarray(colours, dtype=np.float64).reshape(k, -1)
    if xc is not None and xc.shape != xs.shape:
        raise ValueError(f"colours must have shape {s.shape}")
    members = {
        name: np.asarray(idx, dtype=np.int64)
        for name, idx in groups.items()
        if len(idx) >= n_held_out + 2
    }
    held = {
        name: choose_held_out(emotions, idx, rng, count=n_held_out) for name, idx in members.items()
    }
    every_held = sorted({i for faces in held.values() for i in faces})
    cases: list[ProjectionCase] = []
    examples: list[ProjectionExample] = []
    for name, idx in members.items():
        train = np.setdiff1d(idx, held[name])
        n_comp = len(train) - 1  # k - 4 of the thesis: k - 3 faces span k - 4 directions
        shape_model = submodel_from_pca(
            fit_pca(xs[train], tangent=tangent, n_components=n_comp, route="gram")
        )
        colour_model = None
        if xc is not None:
            colour_model = submodel_from_pca(
                fit_pca(xc[train], tangent=tangent, n_components=n_comp, route="gram")
            )
        for face in every_held:
            if face in train:
                continue
            case, example = _project_one(
                name, face, emotions[face], xs, xc, shape_model, colour_model, len(train)
            )
            cases.append(case)
            if face in held[name]:
                examples.append(example)
    return ProjectionExperiment(tuple(cases), tuple(examples), dict(held))


def _project_one(name, face, emotion, xs, xc, shape_model: SubModel, colour_model, n_train):
    x = xs[face]
    rec = shape_model.reconstruct(x)
    e_t = e_tc = colour_err = np.nan
    crec = None
    if colour_model is not None:
        crec = colour_model.reconstruct(xc[face])
        e_t = normalised_error(crec, xc[face])
        e_tc = _centred(crec, xc[face], colour_model.mean)
        colour_err = _per_vertex(crec - xc[face])
    case = ProjectionCase(
        model=name,
        face=int(face),
        emotion=str(emotion),
        n_train=int(n_train),
        n_components=shape_model.n_components,
        e_shape=normalised_error(rec, x),
        e_colour=float(e_t),
        e_shape_centred=_centred(rec, x, shape_model.mean),
        e_colour_centred=float(e_tc),
        mean_error=_per_vertex(rec - x),
        mean_colour_error=float(colour_err),
    )
    example = ProjectionExample(
        model=name,
        face=int(face),
        emotion=str(emotion),
        points=x.reshape(-1, 3).copy(),
        reconstruction=rec.reshape(-1, 3),
        colours=None if xc is None else xc[face].reshape(-1, 3).copy(),
        colour_reconstruction=None if crec is None else crec.reshape(-1, 3),
    )
    return case, example


# -- emotion separation ---------------------------------------------------------------------


def fisher_ratio(values: np.ndarray, labels: Sequence[str]) -> np.ndarray:
    """Fisher's discriminant ratio of class labels, per column.

    ``F_j = sum_c n_c (mu_cj - mu_j)**2 / sum_c sum_{i in c} (x_ij - mu_cj)**2``:
    between-class over within-class scatter. ``inf`` where the within-class scatter is 0
    and the classes differ; 0 where all class means agree.

    Parameters
    ----------
    values : (k,) or (k, K) float
    labels : sequence of k hashables

    Returns
    -------
    (K,) float64 (a 0-d array for 1-d ``values``)

    Examples
    --------
    >>> float(fisher_ratio(np.array([0.0, 0.0, 1.0, 1.0]), ["a", "a", "b", "b"]))
    inf
    >>> float(fisher_ratio(np.array([0.0, 2.0, 0.0, 2.0]), ["a", "a", "b", "b"]))
    0.0
    """
    x = np.asarray(values, dtype=np.float64)
    squeeze = x.ndim == 1
    x = x[:, None] if squeeze else x
    labels = np.asarray([str(v) for v in labels])
    if len(labels) != len(x):
        raise ValueError(f"labels must hold {len(x)} entries, got {len(labels)}")
    overall = x.mean(axis=0)
    between = np.zeros(x.shape[1])
    within = np.zeros(x.shape[1])
    for label in np.unique(labels):
        group = x[labels == label]
        centre = group.mean(axis=0)
        between += len(group) * (centre - overall) ** 2
        within += ((group - centre) ** 2).sum(axis=0)
    scale = max(float(np.abs(x).max()), 1.0) if x.size else 1.0
    tiny = (np.finfo(float).eps * scale) ** 2 * len(x)
    between = np.where(between <= tiny, 0.0, between)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(
            within > tiny, between / np.maximum(within, tiny), np.where(between > 0, np.inf, 0.0)
        )
    return ratio[0] if squeeze else ratio


def auc_one_vs_rest(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` for the ``positive`` class, from ranks.

    ``AUC = (R_pos - n_pos (n_pos + 1) / 2) / (n_pos n_neg)`` with ``R_pos`` the sum of
    the positives' ranks among all scores (ties get their average rank): the
    Mann-Whitney ``U`` statistic over ``n_pos n_neg``, the probability that a random
    positive scores higher than a random negative (ties count one half).

    Examples
    --------
    >>> auc_one_vs_rest(np.array([0.1, 0.2, 0.8, 0.9]), np.array([0, 0, 1, 1], bool))
    1.0
    >>> auc_one_vs_rest(np.array([1.0, 1.0]), np.array([True, False]))
    0.5
    """
    s = np.asarray(scores, dtype=np.float64)
    pos = np.asarray(positive, dtype=bool)
    if s.shape != pos.shape or s.ndim != 1:
        raise ValueError("scores and positive must be (k,) arrays of the same length")
    n_pos = int(pos.sum())
    n_neg = len(pos) - n_pos
    if n_pos == 0 or n_neg == 0:
        raise ValueError("AUC needs at least one positive and one negative")
    ranks = stats.rankdata(s)  # average ranks for ties
    u = ranks[pos].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


@dataclass(frozen=True, eq=False)
class SeparationResult:
    """How well each component's coefficients separate emotion labels.

    Attributes
    ----------
    emotions : tuple of str
        The classes (sorted).
    fisher : (K,) float64
        Fisher ratio per component.
    auc : (K, n_emotions) float64
        One-vs-rest AUC of each emotion per component (sign-dependent).
    """

    emotions: tuple[str, ...]
    fisher: np.ndarray
    auc: np.ndarray

    @property
    def separation(self) -> np.ndarray:
        """(K, n_emotions) float64: ``max(AUC, 1 - AUC)``, independent of the sign."""
        return np.maximum(self.auc, 1.0 - self.auc)

    def table(self) -> list[dict]:
        """One row per component: ``component`` (1-based), ``fisher``, ``auc_<emotion>``."""
        rows = []
        for j in range(len(self.fisher)):
            row = {"component": j + 1, "fisher": float(self.fisher[j])}
            for e, emotion in enumerate(self.emotions):
                row[f"auc_{emotion}"] = float(self.auc[j, e])
            rows.append(row)
        return rows


def emotion_separation(coefficients: np.ndarray, emotions: Sequence[str]) -> SeparationResult:
    """Fisher ratio and one-vs-rest AUC per component (module docstring).

    Parameters
    ----------
    coefficients : (k, K) float
        Training faces' coefficients on the mixed model (e.g. sigma units).
    emotions : sequence of k str

    Examples
    --------
    >>> c = np.array([[0.0, 1.0], [0.1, -1.0], [5.0, 1.0], [5.1, -1.0]])
    >>> r = emotion_separation(c, ["sad", "sad", "happy", "happy"])
    >>> r.emotions, r.separation[0].tolist(), r.separation[1].tolist()
    (('happy', 'sad'), [1.0, 1.0], [0.5, 0.5])
    """
    c = np.asarray(coefficients, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"coefficients must have shape (k, K), got {c.shape}")
    labels = [str(e) for e in emotions]
    classes = tuple(sorted(set(labels)))
    if len(classes) < 2:
        raise ValueError("emotion separation needs at least two emotions")
    lab = np.asarray(labels)
    auc = np.array(
        [[auc_one_vs_rest(c[:, j], lab == e) for e in classes] for j in range(c.shape[1])]
    )
    return SeparationResult(classes, fisher_ratio(c, labels), auc.reshape(c.shape[1], len(classes)))


# -- subspaces --------------------------------------------------------------------------------


def principal_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Principal angles between the column spans of ``a`` and ``b``, radians, ascending.

    Both are orthonormalised (QR); the cosines are the singular values of ``Qa^T Qb``
    (Bjorck and Golub 1973). The sines of small angles are taken from the residual
    ``Qb - Qa Qa^T Qb`` for accuracy near zero.

    Parameters
    ----------
    a : (D, p) float
    b : (D, q) float

    Returns
    -------
    (min(p, q),) float64
        0 for shared directions, pi/2 for orthogonal ones.

    Examples
    --------
    >>> e = np.eye(3)
    >>> principal_angles(e[:, :2], e[:, 1:]).round(6).tolist()
    [0.0, 1.570796]
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[0] != b.shape[0]:
        raise ValueError(f"a and b must be (D, p) and (D, q), got {a.shape} and {b.shape}")
    if b.shape[1] > a.shape[1]:
        a, b = b, a  # b has the fewer columns: the residual has one sine per angle
    qa, _ = np.linalg.qr(a)
    qb, _ = np.linalg.qr(b)
    cosines = np.clip(np.linalg.svd(qa.T @ qb, compute_uv=False), 0.0, 1.0)  # descending
    sines = np.sort(np.clip(np.linalg.svd(qb - qa @ (qa.T @ qb), compute_uv=False), 0, 1))
    angles = np.where(cosines > np.sqrt(0.5), np.arcsin(sines), np.arccos(cosines))
    return np.sort(angles)


def expression_differences(
    shapes: np.ndarray,
    subjects: Sequence[str],
    emotions: Sequence[str],
    *,
    neutral: str = "neutral",
) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Per subject, each emotional face minus the subject's neutral face.

    Parameters
    ----------
    shapes : (k, N, 3) float
        Faces in correspondence, one frame (mm).
    subjects, emotions : sequences of k str
    neutral : str
        The reference emotion. Subjects without a neutral face are skipped; a subject
        with several neutral faces uses their mean.

    Returns
    -------
    differences : (m, 3N) float64
    pairs : list of (emotional face index, subject's first neutral face index)
    """
    s = np.asarray(shapes, dtype=np.float64)
    k = len(s)
    if len(subjects) != k or len(emotions) != k:
        raise ValueError("subjects and emotions must hold one entry per face")
    rows, pairs = [], []
    for subject in sorted(set(subjects)):
        idx = [i for i in range(k) if subjects[i] == subject]
        base = [i for i in idx if emotions[i] == neutral]
        if not base:
            continue
        reference = s[base].mean(axis=0)
        for i in idx:
            if emotions[i] != neutral:
                rows.append((s[i] - reference).reshape(-1))
                pairs.append((i, base[0]))
    if not rows:
        raise ValueError(f"no subject has both a {neutral!r} and another face")
    return np.stack(rows), pairs


def expression_basis(differences: np.ndarray, *, n_dims: int) -> np.ndarray:
    """The ``n_dims`` leading directions of expression differences, (D, n_dims) orthonormal.

    An uncentred SVD: the directions best approximating the differences themselves
    (neutral is the origin of expression space).
    """
    d = np.asarray(differences, dtype=np.float64)
    if d.ndim != 2 or not 1 <= n_dims <= min(d.shape):
        raise ValueError(f"n_dims must lie in [1, {min(d.shape)}] for differences {d.shape}")
    _, _, vt = np.linalg.svd(d, full_matrices=False)
    return vt[:n_dims].T

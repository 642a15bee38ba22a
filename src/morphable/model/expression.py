"""Identity and expression apart: a BFM 2017-style expression model.

The thesis builds one model per emotion and a mixed model of all faces, and concludes
(chapters 7-8) that expression should be modelled on its own. This module does what the
Basel Face Model 2017 does (Gerig et al. 2018, "Morphable Face Models - An Open
Framework", section 4):

* the **identity** model is a shape and colour PCA (thesis 6.3-6.4, tangent space or
  plain) of each subject's *neutral* faces;
* the **expression** model is a plain PCA, in mm, of the offsets ``x - n_s`` of every
  face ``x`` from its own subject's neutral face ``n_s`` (the mean of the subject's
  neutral scans), in the same frame as the identity model (the aligned frame of the
  correspondence). The neutral scans take part with their offsets (0 for a subject's
  only neutral scan), so that a neutral face lies in the model: without them the
  model's mean offset lies outside the span of its centred components, and no
  coefficients give "no expression" (docs/expression.md). Its mean is the mean offset
  (BFM 2017 keeps one too), so a face is
  ``identity(c_s) + expression(c_e)`` as in :class:`~morphable.model.model.MorphableModel`;
* one **blendshape** per emotion: the mean offset of that emotion's faces from their
  neutrals (eos's and the Surrey model's named expression blendshapes).

Colour: expression is modelled on shape only (as BFM 2017). The colour model is the
identity model's (neutral faces); an expression face's colour changes are not modelled.

Subjects without a neutral scan cannot give an offset directly. Their neutral is
*estimated* from the identity model: all of the subject's scans are projected together,
one shared identity and one expression per scan (:func:`project_subject`), with the
expression model of the other subjects; the identity part of that fit is the estimated
neutral, and the subject's offsets from it join the expression PCA in a second pass
(``estimate_missing_neutrals=True``, the default). Their coefficients in
:func:`training_coefficients` come from the same shared-identity fit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from morphable.alignment.procrustes import procrustes
from morphable.model.model import MorphableModel, SubModel, _JointSystem, submodel_from_pca
from morphable.model.pca import fit_pca
from morphable.transforms.similarity import Similarity

__all__ = [
    "ALIGNMENTS",
    "NEUTRAL",
    "ExpressionBuild",
    "ExpressionSplit",
    "ScanCoefficients",
    "SubjectProjection",
    "align_to_neutral",
    "build_expression_model",
    "identity_consistency",
    "nearest_mean_labels",
    "can_build_expression",
    "project_subject",
    "split_by_neutral",
    "training_coefficients",
]

#: The emotion label of a subject's neutral scans.
NEUTRAL = "neutral"

#: How :func:`build_expression_model` maps each scan onto its subject's neutral before
#: the offset is taken: not at all, by a rigid motion, or by a similarity (rigid + scale).
ALIGNMENTS = ("none", "rigid", "similarity")
#: Fraction of the vertices (those an expression moves least) the trimmed Procrustes of
#: :func:`align_to_neutral` is fitted on: the mouth, cheeks and brows move, the rest not.
ALIGN_KEEP = 0.5
#: Most refits of the trimmed Procrustes (it stops once the kept vertices repeat).
ALIGN_ITERATIONS = 20


def align_to_neutral(
    face: np.ndarray,
    neutral: np.ndarray,
    *,
    scaling: bool = True,
    keep: float = ALIGN_KEEP,
    iterations: int = ALIGN_ITERATIONS,
) -> Similarity:
    """The similarity that maps an expression scan onto its subject's neutral face on the
    vertices the expression moves least (trimmed least squares).

    A registered scan's frame is fixed by aligning the *whole* scan (generalised
    Procrustes), so an expression that opens the mouth or lifts the cheeks also shifts,
    turns and scales the rest of the face; its offset from the neutral then carries that
    motion besides the expression. Here a Procrustes fit
    (:func:`~morphable.alignment.procrustes.procrustes`) on all vertices is refitted on
    the fraction ``keep`` of vertices with the smallest residual, until that set no longer
    changes (at most ``iterations`` refits): the moving parts of the face (the mouth
    region) drop out.

    Parameters
    ----------
    face, neutral : (N, 3) float
        Corresponding vertices, mm.
    scaling : bool
        Estimate a scale (similarity, default) or not (rigid).
    keep : float in (0, 1]
        Fraction of the vertices each refit uses.
    iterations : int >= 1

    Returns
    -------
    Similarity
        Maps ``face`` into the neutral's frame: ``face' = s R face + t``.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> neutral = rng.normal(size=(200, 3)) * 40
    >>> smiled = neutral.copy()
    >>> smiled[:40] += rng.normal(size=(40, 3)) * 5      # the mouth moves
    >>> angle = np.radians(4)
    >>> r = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
    ...               [0, 0, 1]])
    >>> scan = 1.05 * smiled @ r.T + [3.0, -2.0, 1.0]    # and the frame moves with it
    >>> back = align_to_neutral(scan, neutral).apply(scan)
    >>> bool(np.allclose(back, smiled))
    True
    """
    a = np.asarray(face, dtype=np.float64)
    b = np.asarray(neutral, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise ValueError(f"face and neutral must both be (N, 3), got {a.shape} and {b.shape}")
    if not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must lie in (0, 1], got {keep}")
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    n_keep = max(3, int(round(keep * len(a))))
    chosen = np.arange(len(a))
    transform = procrustes(a, b, scaling=scaling).transform
    for _ in range(iterations):
        residual = np.linalg.norm(transform.apply(a) - b, axis=1)
        subset = np.sort(np.argpartition(residual, n_keep - 1)[:n_keep])
        if np.array_equal(subset, chosen):
            break
        chosen = subset
        transform = procrustes(a[chosen], b[chosen], scaling=scaling).transform
    return transform


@dataclass(frozen=True, eq=False)
class ExpressionSplit:
    """Which faces train which part (indices into the training faces).

    Attributes
    ----------
    neutral : (a,) int64
        Neutral faces of subjects (the identity model's training set).
    expression : (b,) int64
        Non-neutral faces of subjects with a neutral face.
    estimated : (c,) int64
        Non-neutral faces of subjects without a neutral face (their neutral is estimated).
    subjects_without_neutral : tuple of str
    """

    neutral: np.ndarray
    expression: np.ndarray
    estimated: np.ndarray
    subjects_without_neutral: tuple[str, ...]


def split_by_neutral(
    subjects: Sequence[str], emotions: Sequence[str], *, neutral: str = NEUTRAL
) -> ExpressionSplit:
    """Split faces by whether they are neutral and whether their subject has a neutral.

    Examples
    --------
    >>> s = split_by_neutral(["a", "a", "b", "c", "c"], ["neutral", "happy", "sad",
    ...                      "neutral", "neutral"])
    >>> s.neutral.tolist(), s.expression.tolist(), s.estimated.tolist()
    ([0, 3, 4], [1], [2])
    >>> s.subjects_without_neutral
    ('b',)
    """
    subjects = [str(s) for s in subjects]
    emotions = [str(e) for e in emotions]
    if len(subjects) != len(emotions):
        raise ValueError(f"{len(subjects)} subjects for {len(emotions)} emotions")
    with_neutral = {s for s, e in zip(subjects, emotions, strict=True) if e == neutral}
    idx = np.arange(len(subjects))
    is_neutral = np.array([e == neutral for e in emotions], dtype=bool)
    has = np.array([s in with_neutral for s in subjects], dtype=bool)
    without = tuple(sorted({s for s in subjects if s not in with_neutral}))
    return ExpressionSplit(
        idx[is_neutral], idx[~is_neutral & has], idx[~is_neutral & ~has], without
    )


def can_build_expression(
    subjects: Sequence[str], emotions: Sequence[str], *, neutral: str = NEUTRAL
) -> bool:
    """Whether there is enough to build identity and expression apart: at least two
    neutral faces and two non-neutral faces of subjects that have a neutral one."""
    split = split_by_neutral(subjects, emotions, neutral=neutral)
    return len(split.neutral) >= 2 and len(split.expression) >= 2


@dataclass(frozen=True, eq=False)
class ExpressionBuild:
    """Result of :func:`build_expression_model`.

    Attributes
    ----------
    model : MorphableModel
        Identity shape and colour, expression part and per-emotion blendshapes; its sample
        metadata lists every face that went in (neutral and expression faces).
    split : ExpressionSplit
    estimated_neutrals : dict of str to (N, 3) float64
        For each subject without a neutral scan, its estimated neutral face, mm.
    alignments : dict of int to Similarity
        With ``align`` other than ``"none"``: for each training face that gave an offset
        (index into the training faces), the transform that mapped it onto its subject's
        neutral (its inverse maps the model's face of that scan back to the scan's frame).
    """

    model: MorphableModel
    split: ExpressionSplit
    estimated_neutrals: dict[str, np.ndarray]
    alignments: dict[int, Similarity] = field(default_factory=dict)


def _subject_neutrals(shapes, subjects, neutral_idx) -> dict[str, np.ndarray]:
    out: dict[str, list] = {}
    for i in neutral_idx:
        out.setdefault(subjects[i], []).append(i)
    return {s: np.mean(shapes[np.asarray(v)], axis=0, dtype=np.float64) for s, v in out.items()}


def _expression_submodel(deltas: np.ndarray, n_components: int | None, dtype) -> SubModel:
    k = len(deltas)
    pca = fit_pca(deltas.reshape(k, -1), tangent=False, n_components=n_components, dtype=dtype)
    return submodel_from_pca(pca)


def build_expression_model(
    shapes: np.ndarray,
    colours: np.ndarray | None,
    triangles: np.ndarray,
    subjects: Sequence[str],
    emotions: Sequence[str],
    *,
    neutral: str = NEUTRAL,
    tangent: bool = True,
    n_identity: int | None = None,
    n_expression: int | None = None,
    estimate_missing_neutrals: bool = True,
    align: str = "none",
    landmark_indices: np.ndarray | None = None,
    landmark_names: Sequence[str] | None = None,
    sample_ids: Sequence[str] | None = None,
    dtype: str | np.dtype = "float64",
) -> ExpressionBuild:
    """Build an identity model and an expression model apart (module docstring).

    Parameters
    ----------
    shapes : (k, N, 3) float
        Faces in dense correspondence, mm, one common (aligned) frame.
    colours : (k, N, 3) float in [0, 1], optional
        Per-vertex RGB; the colour model is built from the neutral faces.
    triangles : (M, 3) int
    subjects, emotions : sequences of str
        Per face; ``emotion == neutral`` marks a neutral scan.
    neutral : str
        The neutral label.
    tangent : bool
        Tangent-space (thesis 6.4.1) or plain PCA for the identity shape and colour. The
        expression model is always plain PCA in mm (offsets have no scale to remove).
    n_identity, n_expression : int, optional
        Truncation of the identity (shape and colour) and expression models.
    estimate_missing_neutrals : bool
        Add the offsets of subjects without a neutral scan, from their estimated neutral
        (module docstring), to the expression PCA.
    align : {"none", "rigid", "similarity"}
        Map each scan onto its subject's neutral (:func:`align_to_neutral`, trimmed
        Procrustes on the vertices the expression moves least) before its offset is
        taken, so that the offsets hold the expression without the rigid (and, with
        ``"similarity"``, size) change of frame between the scans; stored as the model's
        ``expression_alignment``. Its faces are then in the neutral's frame, and a scan is
        fitted with a pose (``project_joint(..., pose=True)``). ``"none"`` (default):
        offsets in the frame of the correspondence, as BFM 2017.
    landmark_indices, landmark_names, sample_ids
        As :func:`~morphable.model.model.build_model`.
    dtype : {"float64", "float32"}
        Precision of the PCA's matrix products (:func:`~morphable.model.pca.fit_pca`).

    Returns
    -------
    ExpressionBuild

    Raises
    ------
    ValueError
        Fewer than two neutral faces or two expression faces of subjects with a neutral
        (:func:`can_build_expression`), or arrays of the wrong shape.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> base = rng.normal(size=(40, 3)) * 50
    >>> smile = rng.normal(size=(40, 3))
    >>> ids = [base + rng.normal(size=(40, 3)) for _ in range(4)]
    >>> shapes = np.array([f + e * smile for f in ids for e in (0.0, 2.0)])
    >>> built = build_expression_model(
    ...     shapes, None, [[0, 1, 2]], [s for s in "abcd" for _ in "nh"],
    ...     ["neutral", "happy"] * 4, tangent=False)
    >>> built.model.shape.n_components, built.model.blendshape_names
    (3, ('happy',))
    >>> bool(np.allclose(built.model.blendshapes[0], 2 * smile))
    True
    """
    s = np.asarray(shapes)
    if s.ndim != 3 or s.shape[2] != 3:
        raise ValueError(f"shapes must have shape (k, N, 3), got {s.shape}")
    k, n, _ = s.shape
    subjects = tuple(str(v) for v in subjects)
    emotions = tuple(str(v) for v in emotions)
    if len(subjects) != k or len(emotions) != k:
        raise ValueError(f"need {k} subjects and emotions, got {len(subjects)}, {len(emotions)}")
    if colours is not None and np.shape(colours) != s.shape:
        raise ValueError(f"colours must have shape {s.shape}, got {np.shape(colours)}")
    split = split_by_neutral(subjects, emotions, neutral=neutral)
    if not can_build_expression(subjects, emotions, neutral=neutral):
        raise ValueError(
            f"an expression model needs >= 2 {neutral!r} faces and >= 2 other faces of "
            f"subjects with a {neutral!r} face; have {len(split.neutral)} and "
            f"{len(split.expression)}"
        )
    if align not in ALIGNMENTS:
        raise ValueError(f"align must be one of {ALIGNMENTS}, got {align!r}")
    dtype = np.dtype(dtype)
    neutral_faces = s[split.neutral]
    identity_shape = submodel_from_pca(
        fit_pca(
            neutral_faces.reshape(len(split.neutral), -1),
            tangent=tangent,
            n_components=n_identity,
            dtype=dtype,
        )
    )
    identity_colour = None
    if colours is not None:
        c = np.asarray(colours)[split.neutral]
        identity_colour = submodel_from_pca(
            fit_pca(c.reshape(len(c), -1), tangent=tangent, n_components=n_identity, dtype=dtype)
        )
    neutrals = _subject_neutrals(s, subjects, split.neutral)
    # every scan of a subject with a neutral gives an offset, the neutral scans too (0, or
    # their spread about the subject's mean neutral): so "no expression" is a face of the
    # expression model, and its mean is the population's average offset
    offset_faces = np.sort(np.concatenate([split.neutral, split.expression]))
    alignments: dict[int, Similarity] = {}

    def offset(i: int, neutral_face: np.ndarray) -> np.ndarray:
        if align == "none":
            return s[i] - neutral_face
        transform = align_to_neutral(s[i], neutral_face, scaling=align == "similarity")
        alignments[int(i)] = transform
        return transform.apply(s[i]) - neutral_face

    deltas = np.stack([offset(i, neutrals[subjects[i]]) for i in offset_faces])
    delta_emotions = [emotions[i] for i in offset_faces]
    expression = _expression_submodel(deltas, n_expression, dtype)

    common = {
        "triangles": np.asarray(triangles),
        "landmark_indices": None if landmark_indices is None else np.asarray(landmark_indices),
        "landmark_names": tuple(landmark_names or ()),
    }
    estimated: dict[str, np.ndarray] = {}
    if estimate_missing_neutrals and len(split.estimated):
        first = MorphableModel(shape=identity_shape, colour=None, expression=expression, **common)
        extra, extra_emotions = [], []
        for subject in split.subjects_without_neutral:
            members = [i for i in split.estimated if subjects[i] == subject]
            fit = project_subject(first, s[np.asarray(members)])
            estimated[subject] = fit.neutral
            extra.extend(offset(i, fit.neutral) for i in members)
            extra_emotions.extend(emotions[i] for i in members)
        deltas = np.concatenate([deltas, np.stack(extra)])
        delta_emotions += extra_emotions
        expression = _expression_submodel(deltas, n_expression, dtype)

    names = tuple(sorted(set(delta_emotions) - {neutral}))
    labels = np.asarray(delta_emotions)
    blendshapes = np.stack([deltas[labels == name].mean(axis=0) for name in names])
    used = np.concatenate(
        [split.neutral, split.expression, split.estimated if estimated else split.estimated[:0]]
    )
    used = np.sort(used)
    ids = tuple(sample_ids) if sample_ids is not None else ()
    if ids and len(ids) != k:
        raise ValueError(f"sample_ids must hold {k} entries, got {len(ids)}")
    model = MorphableModel(
        shape=identity_shape,
        colour=identity_colour,
        sample_ids=tuple(ids[i] for i in used) if ids else (),
        sample_subjects=tuple(subjects[i] for i in used),
        sample_emotions=tuple(emotions[i] for i in used),
        n_samples=len(used),
        expression=expression,
        blendshape_names=names,
        blendshapes=blendshapes,
        expression_alignment=align,
        **common,
    )
    return ExpressionBuild(model, split, estimated, alignments)


@dataclass(frozen=True, eq=False)
class SubjectProjection:
    """Result of :func:`project_subject`.

    Attributes
    ----------
    identity : (K,) float64
        The subject's one set of identity coefficients, sigma units.
    expression : (s, M) float64
        Expression coefficients of each scan, sigma units.
    neutral : (N, 3) float64
        The identity part: the subject's estimated neutral face, mm.
    points : (s, N, 3) float64
        The model face of each scan, mm.
    residual_mm : (s,) float64
        Mean per-vertex distance between each scan and its model face, mm.
    """

    identity: np.ndarray
    expression: np.ndarray
    neutral: np.ndarray
    points: np.ndarray
    residual_mm: np.ndarray


def project_subject(
    model: MorphableModel, faces: np.ndarray, *, regularisation: float = 0.0
) -> SubjectProjection:
    """Fit one identity and one expression per scan to all scans of one subject.

    Minimises ``sum_j |x_j - m_s - m_e - A_s c_s - A_e c_j|**2 + lambda (|c_s|**2 +
    sum_j |c_j|**2)`` (sigma-unit coefficients, ``A = B diag(sigma)``), the joint
    projection of :meth:`~morphable.model.model.MorphableModel.project_joint` with the
    identity (and, for a tangent-space identity model, its scale ``f``) shared.

    Parameters
    ----------
    model : MorphableModel
        With an expression part.
    faces : (s, N, 3) float
        The subject's scans, mm, in the model's frame and vertex order.
    regularisation : float
        ``lambda >= 0``, mm².

    Returns
    -------
    SubjectProjection
    """
    if model.expression is None:
        raise ValueError("project_subject needs a model with an expression part")
    x = np.asarray(faces, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (model.n_points, 3) or len(x) == 0:
        raise ValueError(f"faces must have shape (s >= 1, {model.n_points}, 3), got {x.shape}")
    if regularisation < 0:
        raise ValueError(f"regularisation must be >= 0, got {regularisation}")
    n_scans = len(x)
    flat = x.reshape(n_scans, -1)
    system = _JointSystem.of(
        model.shape, model.expression, model.shape.n_components, model.expression.n_components
    )
    shared, per_scan = system.projections(system.residual_base(flat))
    f0 = float(system.expected_scale(flat).mean())
    f, identity, expression = system.solve(shared, per_scan, regularisation, f0)
    neutral, points = system.face(f, identity, expression)
    residual = np.linalg.norm((flat - points).reshape(n_scans, -1, 3), axis=2)
    return SubjectProjection(
        identity,
        expression,
        neutral.reshape(-1, 3),
        points.reshape(n_scans, -1, 3),
        residual.mean(axis=1),
    )


@dataclass(frozen=True, eq=False)
class ScanCoefficients:
    """Identity and expression coefficients of training scans (``coefficients.csv``).

    Attributes
    ----------
    ids, subjects, emotions : tuple of str
        Per scan.
    identity : (n, K) float64
        Sigma units.
    expression : (n, M) float64
        Sigma units.
    residual_mm : (n,) float64
        Mean per-vertex distance between the scan and its model face, mm.
    """

    ids: tuple[str, ...]
    subjects: tuple[str, ...]
    emotions: tuple[str, ...]
    identity: np.ndarray
    expression: np.ndarray
    residual_mm: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


#: Faces projected at a time by :func:`training_coefficients` (bounds the temporaries).
PROJECTION_BLOCK_FACES = 64


def training_coefficients(
    model: MorphableModel,
    shapes: np.ndarray,
    ids: Sequence[str],
    subjects: Sequence[str],
    emotions: Sequence[str],
    *,
    regularisation: float = 0.0,
) -> ScanCoefficients:
    """Coefficients of every scan: one joint projection each (subjects with a neutral
    scan), or the shared-identity fit of :func:`project_subject` (subjects without one).

    Each scan of a subject with a neutral is projected on its own, so the spread of a
    subject's identity coefficients across its scans measures how well identity and
    expression are kept apart.

    Parameters
    ----------
    model : MorphableModel
        With an expression part.
    shapes : (n, N, 3) float
        mm, the model's frame.
    ids, subjects, emotions : sequences of str
        Per scan.
    regularisation : float
        ``lambda``, mm² (:meth:`~morphable.model.model.MorphableModel.project_joint`).
    """
    ids, subjects, emotions = (tuple(str(v) for v in a) for a in (ids, subjects, emotions))
    n = len(shapes)
    if not len(ids) == len(subjects) == len(emotions) == n:
        raise ValueError("ids, subjects and emotions must each hold one entry per scan")
    split = split_by_neutral(subjects, emotions)
    kk, mm = model.shape.n_components, model.expression.n_components
    identity, expression, residual = np.empty((n, kk)), np.empty((n, mm)), np.empty(n)
    direct = np.sort(np.concatenate([split.neutral, split.expression]))
    for start in range(0, len(direct), PROJECTION_BLOCK_FACES):
        block = direct[start : start + PROJECTION_BLOCK_FACES]
        fit = model.project_joint(
            np.asarray(shapes[block], dtype=np.float64), regularisation=regularisation
        )
        identity[block] = fit.coefficients.identity
        expression[block] = fit.coefficients.expression
        residual[block] = fit.residual_mm
    for subject in split.subjects_without_neutral:
        members = np.flatnonzero(np.asarray(subjects) == subject)
        fit = project_subject(model, shapes[members], regularisation=regularisation)
        identity[members] = fit.identity
        expression[members] = fit.expression
        residual[members] = fit.residual_mm
    return ScanCoefficients(ids, subjects, emotions, identity, expression, residual)


def identity_consistency(identity: np.ndarray, subjects: Sequence[str]) -> float:
    """How much a subject's identity coefficients move with its expression.

    ``sum_k mean_s var_j c[s, j, k] / sum_k var_s mean_j c[s, j, k]``: the variance of a
    subject's identity coefficients across its scans (averaged over subjects with two or
    more scans) over the variance of the subjects' mean coefficients across subjects,
    summed over components (sigma units, so each component weighs by its prior). 0: each
    subject has one identity whatever its expression; about 1: identity coefficients
    carry as much expression as identity.

    Parameters
    ----------
    identity : (n, K) float
        Identity coefficients of ``n`` scans.
    subjects : sequence of str
        Subject of each scan (at least two subjects, one with two scans).

    Examples
    --------
    >>> c = np.array([[1.0, 0], [1.2, 0], [-1.0, 0], [-0.8, 0]])
    >>> round(identity_consistency(c, ["a", "a", "b", "b"]), 4)
    0.01
    """
    c = np.asarray(identity, dtype=np.float64)
    labels = np.asarray([str(s) for s in subjects])
    if c.ndim != 2 or len(labels) != len(c):
        raise ValueError(f"identity must be (n, K) with one subject per row, got {c.shape}")
    names = sorted(set(labels))
    if len(names) < 2:
        raise ValueError("identity consistency needs at least two subjects")
    groups = [c[labels == s] for s in names]
    within = [g.var(axis=0).sum() for g in groups if len(g) >= 2]
    if not within:
        raise ValueError("identity consistency needs a subject with two or more scans")
    between = np.stack([g.mean(axis=0) for g in groups]).var(axis=0).sum()
    return float(np.mean(within) / between) if between > 0 else float("inf")


def nearest_mean_labels(
    train: np.ndarray, train_labels: Sequence[str], test: np.ndarray
) -> tuple[str, ...]:
    """Label of the nearest class mean (Euclidean: in sigma units, the model's
    Mahalanobis distance) for each row of ``test (n, M)``, given ``train (m, M)``."""
    labels = np.asarray([str(v) for v in train_labels])
    classes = sorted(set(labels))
    means = np.stack([np.asarray(train)[labels == c].mean(axis=0) for c in classes])
    d = ((np.asarray(test)[:, None, :] - means[None]) ** 2).sum(axis=2)
    return tuple(classes[i] for i in np.argmin(d, axis=1))

"""Optimal-step non-rigid ICP: refine a dense correspondence on the scan surface.

Amberg, Romdhani and Vetter, *Optimal Step Nonrigid ICP Algorithms for Surface
Registration* (CVPR 2007), as LSFM (Booth et al., CVPR 2016) uses it in place of the
thesis's cylindrical thin-plate-spline interpolation (thesis 5.2). Each template vertex
``v_i`` moves by a 3x4 affine transform ``X_i``; for a decreasing stiffness ``alpha`` the
energy

``E(X) = alpha^2 ||(M (x) G) X||^2 + ||W (D X - U)||^2 + beta^2 ||D_L X - U_L||^2``

is minimised in closed form (normal equations, sparse direct solve) while the closest
target points ``U`` are re-found, until the template stops moving (Amberg eq. 12). ``M``
is the node-arc incidence matrix of the template's edges, ``G = diag(1, 1, 1, gamma)``
weighs the linear part against the translation, ``D`` maps transforms to deformed vertex
positions, ``W`` holds per-vertex data weights (0 drops a correspondence) and ``D_L``,
``U_L`` the landmark rows.

Two departures from the paper, both for speed (docs/refinement.md gives the timings):

* **Deformation graph.** With ``node_spacing`` set, the affine transforms live on a
  subset of the template vertices (one per ``node_spacing`` mm voxel) and every vertex
  blends the transforms of its 4 nearest nodes (Sumner, Schmid and Pauly, *Embedded
  Deformation*, SIGGRAPH 2007): ``D`` becomes ``D S`` and ``M`` the node graph's
  incidence matrix. The system then has ``4 K`` instead of ``4 N`` unknowns (K ~ N / 15
  at 4 mm) and is factorised with SuperLU (``scipy.sparse.linalg.splu``) once per inner
  iteration, as the per-vertex system (``node_spacing=None``, the paper's form) is, at
  a fraction of its cost.
* **Fine stage.** Blended affine transforms cannot follow detail finer than the node
  spacing, so a last linear solve moves every vertex by a smooth displacement field
  towards its closest surface point (data-weighted, membrane-regularised on the
  template's own edges).

Geometry is normalised before solving (template centroid at the origin, RMS radius 1;
the target moves with it) so that ``alpha``, ``beta`` and ``gamma`` are dimensionless, and
data rows are scaled by ``sqrt(REFERENCE_VERTICES / N)`` so that a schedule means the
same for templates of different resolution. Everything the caller sees is in mm in the
target's frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from scipy.spatial import cKDTree

from morphable.geometry import TexturedMesh
from morphable.geometry.closest import closest_points_on_mesh
from morphable.geometry.ops import vertex_normals
from morphable.geometry.topology import boundary_sides, boundary_vertices, unique_edges
from morphable.raster.texture import sample_surface_colours

__all__ = [
    "NICPConfig",
    "NICPResult",
    "StageRecord",
    "nicp",
    "refine_registration",
]

#: Data rows are scaled by sqrt(REFERENCE_VERTICES / N): a stiffness schedule tuned on a
#: template of this many vertices behaves alike at other resolutions.
REFERENCE_VERTICES = 10_000
#: Nodes each vertex blends in the deformation graph (Sumner et al. use 4).
GRAPH_NEIGHBOURS = 4
#: Most conjugate-gradient iterations per inner iteration (each costs about one
#: triangular solve with the stage's factorisation).
CG_MAX_ITER = 50
#: Nearest scan vertices whose triangles are searched for the colour of a vertex.
COLOUR_NEIGHBOURS = 3


@dataclass(frozen=True)
class NICPConfig:
    """Options of :func:`nicp`.

    Attributes
    ----------
    stiffness : tuple of float
        Decreasing stiffness ``alpha`` of each stage (dimensionless, normalised geometry:
        template RMS radius 1, ``REFERENCE_VERTICES`` data rows). Large values allow
        little more than one global affine map; the last stages let the template follow
        the target locally. LSFM uses (50, 20, 5, 2, 0.8); the default ends lower, at
        0.5 (docs/refinement.md, "How the defaults were chosen").
    landmark_weight : tuple of float
        ``beta`` of each stage, same length as ``stiffness``. Kept high through the
        schedule (one landmark weighs as ``beta^2`` data rows): tangential correspondence
        between landmarks comes only from them, the stiffness and ``tangential_anchor``.
    gamma : float
        Weight of the translation column against the linear part in the stiffness term.
    max_inner : int
        Most inner iterations (correspondence search + solve) per stage.
    tolerance_mm : float
        A stage ends when no vertex moved more than this between two iterations, mm
        (``||D (X_i - X_{i-1})||_inf``, the paper's ``||X_i - X_{i-1}|| < epsilon`` in
        the unit that matters).
    max_distance_mm : float
        Correspondences further than this are dropped (weight 0), mm.
    max_normal_angle : float
        Correspondences whose template and target normals differ by more than this are
        dropped, degrees.
    drop_boundary : bool
        Drop correspondences whose closest point lies on the target's boundary (an edge
        used by one triangle, or its vertices): the template overhangs the scan there,
        at its rim or over a hole.
    node_spacing : float or None
        Deformation graph node spacing, mm; None: one affine per vertex (the paper).
    fine_smoothing : float or None
        Membrane weight of the fine stage (dimensionless, per template edge against one
        data row); None skips the fine stage.
    cg_tolerance : float
        Relative residual at which the conjugate-gradient solves of a stage's later
        inner iterations stop (the first is a direct SuperLU solve whose factors
        precondition the rest).
    tangential_anchor : float
        Weight, relative to a data row, of a spring pulling each vertex with data towards
        its ``initial_points`` position (the TPS registration) along the target's tangent
        plane: each closest point ``u`` becomes ``(u + w a) / (1 + w)`` with weight
        ``1 + w``, ``a`` the initial point projected on ``u``'s tangent plane. The
        closest-point term constrains only the normal direction, so without it the
        template slides tangentially wherever stiffness and landmarks leave it free
        (cheeks under expressions); TPS is right tangentially near landmarks. The spring
        acts against the stiffness at every iteration, so large values pull the whole
        result back to TPS. 0 disables it (also when ``initial_points`` is not given).
    """

    stiffness: tuple[float, ...] = (50.0, 20.0, 10.0, 5.0, 2.0, 1.0, 0.5)
    landmark_weight: tuple[float, ...] = (100.0,) * 7
    gamma: float = 1.0
    max_inner: int = 3
    tolerance_mm: float = 0.05
    max_distance_mm: float = 10.0
    max_normal_angle: float = 60.0
    drop_boundary: bool = True
    node_spacing: float | None = 4.0
    fine_smoothing: float | None = 1.0
    cg_tolerance: float = 1e-6
    tangential_anchor: float = 0.04

    def __post_init__(self) -> None:
        if len(self.stiffness) == 0:
            raise ValueError("stiffness must hold at least one stage")
        if len(self.landmark_weight) != len(self.stiffness):
            raise ValueError(
                f"landmark_weight has {len(self.landmark_weight)} stages,"
                f" stiffness {len(self.stiffness)}"
            )
        if min(self.stiffness) <= 0 or min(self.landmark_weight) < 0:
            raise ValueError("stiffness must be positive and landmark_weight non-negative")
        if self.max_inner < 1:
            raise ValueError(f"max_inner must be at least 1, got {self.max_inner}")
        if self.tolerance_mm < 0 or self.max_distance_mm <= 0 or self.gamma <= 0:
            raise ValueError("tolerance_mm, max_distance_mm and gamma must be positive")
        if not 0 < self.max_normal_angle <= 180:
            raise ValueError(f"max_normal_angle must be in (0, 180], got {self.max_normal_angle}")
        if self.node_spacing is not None and self.node_spacing <= 0:
            raise ValueError(f"node_spacing must be positive or None, got {self.node_spacing}")
        if not 0 < self.cg_tolerance < 1:
            raise ValueError(f"cg_tolerance must be in (0, 1), got {self.cg_tolerance}")
        if not (np.isfinite(self.tangential_anchor) and self.tangential_anchor >= 0):
            raise ValueError(
                f"tangential_anchor must be finite and non-negative, got {self.tangential_anchor}"
            )
        if self.fine_smoothing is not None and self.fine_smoothing <= 0:
            raise ValueError(f"fine_smoothing must be positive or None, got {self.fine_smoothing}")


@dataclass(frozen=True)
class StageRecord:
    """One stiffness stage of :func:`nicp`.

    Attributes
    ----------
    stiffness, landmark_weight : float
        ``alpha`` and ``beta`` of the stage.
    iterations : int
        Inner iterations run.
    converged : bool
        True when the last iteration moved no vertex more than ``tolerance_mm``.
    data, smoothness, landmarks : float
        The three energy terms after the stage's last solve (normalised units).
    mean_distance_mm : float
        Mean distance of the data-weighted vertices to their correspondences, mm.
    """

    stiffness: float
    landmark_weight: float
    iterations: int
    converged: bool
    data: float
    smoothness: float
    landmarks: float
    mean_distance_mm: float


@dataclass(frozen=True, eq=False)
class NICPResult:
    """Result of :func:`nicp`.

    Attributes
    ----------
    points : (N, 3) float64
        The deformed template, mm, target frame.
    stages : tuple of StageRecord
        Per-stage iterations and energies (the fine stage is not a stage).
    weights : (N,) float64
        Data weights of the last correspondence search (0 or 1).
    data_mask : (N,) bool
        ``weights > 0``: vertices that had a usable target point at the end.
    distances : (N,) float64
        Distance of each final vertex to its correspondence (tangent plane of the
        nearest target vertex), mm.
    """

    points: np.ndarray
    stages: tuple[StageRecord, ...]
    weights: np.ndarray
    data_mask: np.ndarray
    distances: np.ndarray

    @property
    def iterations(self) -> int:
        """Total inner iterations over all stages."""
        return sum(stage.iterations for stage in self.stages)


class _Target(NamedTuple):
    points: np.ndarray  # (n, 3) normalised
    triangles: np.ndarray  # (m, 3)
    normals: np.ndarray  # (n, 3) unit vertex normals
    edge_boundary: np.ndarray  # (m, 3) bool: edge opposite corner k is a boundary edge
    vertex_boundary: np.ndarray  # (n,) bool
    tree: cKDTree  # over the used vertices
    used: np.ndarray  # (u,) vertices used by a triangle


def _incidence(edges: np.ndarray, n: int) -> scipy.sparse.csr_matrix:
    """(e, n) node-arc incidence matrix: -1 at an edge's first node, +1 at its second."""
    e = len(edges)
    rows = np.repeat(np.arange(e), 2)
    values = np.tile([-1.0, 1.0], e)
    return scipy.sparse.csr_matrix((values, (rows, edges.ravel())), shape=(e, n))


def _graph(points: np.ndarray, triangles: np.ndarray, spacing: float | None):
    """Blend matrix S (N, K) from node transforms to vertices, and the node edges."""
    n = len(points)
    if spacing is None:
        return scipy.sparse.identity(n, format="csr"), unique_edges(triangles)
    cell = np.floor((points - points.min(axis=0)) / spacing).astype(np.int64)
    _, voxel = np.unique(cell, axis=0, return_inverse=True)
    voxel = voxel.ravel()
    count = np.bincount(voxel)
    centre = np.stack([np.bincount(voxel, points[:, d]) for d in range(3)], axis=1)
    centre /= count[:, None]
    # each voxel's node: its vertex nearest the voxel's centroid (lowest index on ties)
    gap = np.linalg.norm(points - centre[voxel], axis=1)
    order = np.lexsort((np.arange(n), gap, voxel))
    first = np.ones(n, dtype=bool)
    first[1:] = voxel[order][1:] != voxel[order][:-1]
    nodes = np.sort(order[first])
    k = min(GRAPH_NEIGHBOURS, len(nodes))
    distance, nearest = cKDTree(points[nodes]).query(points, k=min(k + 1, len(nodes)))
    distance, nearest = distance.reshape(n, -1), nearest.reshape(n, -1)
    if distance.shape[1] > k:
        d_max = np.maximum(distance[:, k : k + 1], 1e-12)
        weight = np.clip(1.0 - distance[:, :k] / d_max, 0.0, None) ** 2
    else:
        weight = np.ones((n, k))
    weight[:, 0] = np.where(weight.sum(axis=1) > 0, weight[:, 0], 1.0)
    weight /= weight.sum(axis=1, keepdims=True)
    nearest = nearest[:, :k]
    blend = scipy.sparse.csr_matrix(
        (weight.ravel(), (np.repeat(np.arange(n), k), nearest.ravel())), shape=(n, len(nodes))
    )
    # nodes influencing a common vertex are neighbours
    i, j = np.triu_indices(k, 1)
    pairs = np.sort(np.column_stack([nearest[:, i].ravel(), nearest[:, j].ravel()]), axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    key = np.unique(pairs[:, 0] * np.int64(len(nodes)) + pairs[:, 1])
    edges = np.column_stack([key // len(nodes), key % len(nodes)])
    return blend, edges


def _deformation_matrix(
    points: np.ndarray, blend: scipy.sparse.csr_matrix
) -> scipy.sparse.csr_matrix:
    """(N, 4K) matrix D with ``D X`` the deformed vertices: row i blends ``[v_i, 1] X_k``."""
    blend = blend.tocsr()
    n, k = blend.shape
    rows = np.repeat(np.arange(n), np.diff(blend.indptr))
    homogeneous = np.column_stack([points, np.ones(n)])  # (N, 4)
    values = blend.data[:, None] * homogeneous[rows]  # (nnz, 4)
    cols = 4 * blend.indices[:, None] + np.arange(4)
    return scipy.sparse.csr_matrix(
        (values.ravel(), (np.repeat(rows, 4), cols.ravel())), shape=(n, 4 * k)
    )


def _as_triangles_points(template, name: str) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(template, TexturedMesh):
        return np.asarray(template.points, np.float64), np.asarray(template.triangles, np.int64)
    try:
        points, triangles = template
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a TexturedMesh or (points, triangles)") from None
    mesh = TexturedMesh(points, triangles)  # validates shapes, indices, finiteness
    return np.asarray(mesh.points), np.asarray(mesh.triangles)


def _landmark_rows(template_landmarks, n: int, n_triangles: int, triangles: np.ndarray):
    """(l, N) sparse matrix B: row j blends the template vertices of landmark j."""
    if isinstance(template_landmarks, tuple):
        try:
            tri, bary = template_landmarks
        except ValueError:
            raise ValueError(
                "template_landmarks must be (l,) vertex indices or (triangles, barycentric)"
            ) from None
        tri = np.asarray(tri)
        bary = np.asarray(bary, dtype=np.float64)
        if tri.ndim != 1 or not np.issubdtype(tri.dtype, np.integer):
            raise ValueError(f"template_landmarks triangles must be (l,) int, got {tri.shape}")
        if bary.shape != (len(tri), 3) or not np.isfinite(bary).all():
            raise ValueError(
                f"template_landmarks barycentric must be finite ({len(tri)}, 3), got {bary.shape}"
            )
        if len(tri) and (tri.min() < 0 or tri.max() >= n_triangles):
            raise ValueError(f"template_landmarks triangle index out of range ({n_triangles})")
        l = len(tri)
        cols = triangles[tri].ravel()
        return scipy.sparse.csr_matrix(
            (bary.ravel(), (np.repeat(np.arange(l), 3), cols)), shape=(l, n)
        )
    index = np.asarray(template_landmarks)
    if index.ndim != 1 or (index.size and not np.issubdtype(index.dtype, np.integer)):
        raise ValueError(
            "template_landmarks must be (l,) int vertex indices or (triangles, barycentric),"
            f" got shape {index.shape} dtype {index.dtype}"
        )
    if index.size and (index.min() < 0 or index.max() >= n):
        raise ValueError(f"template_landmarks vertex index out of range ({n} vertices)")
    l = len(index)
    return scipy.sparse.csr_matrix((np.ones(l), (np.arange(l), index)), shape=(l, n))


def _prepare_target(points: np.ndarray, triangles: np.ndarray) -> _Target:
    edge_boundary = boundary_sides(triangles)
    vertex_boundary = boundary_vertices(triangles, len(points))
    used = np.unique(triangles)
    return _Target(
        points,
        triangles,
        vertex_normals(points, triangles),
        edge_boundary,
        vertex_boundary,
        cKDTree(points[used]),
        used,
    )


def _correspond(
    target: _Target,
    deformed: np.ndarray,
    normals: np.ndarray,
    cos_max: float,
    max_distance: float,
    drop_boundary: bool,
    allowed: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Target points and 0/1 data weights of the deformed template's vertices.

    The correspondence of a vertex is its projection onto the tangent plane of the
    nearest target vertex (point-to-plane; within a fraction of the target's vertex
    spacing of the true closest surface point, and a single k-d tree query).

    Returns
    -------
    points : (N, 3) float64
    weights : (N,) float64
        0 where the nearest target vertex is on the target's boundary
        (``drop_boundary``), the normals disagree, the distance is too large, or the
        vertex is not ``allowed``; else 1.
    nearest : (N,) int64
        Nearest target vertex.
    """
    _, nearest = target.tree.query(deformed)
    nearest = target.used[nearest]
    anchor, normal = target.points[nearest], target.normals[nearest]
    offset = np.einsum("nd,nd->n", deformed - anchor, normal)
    points = deformed - offset[:, None] * normal
    distance = np.linalg.norm(deformed - points, axis=1)
    weights = allowed & (distance <= max_distance)
    weights &= np.einsum("nd,nd->n", normal, normals) >= cos_max
    if drop_boundary:
        weights &= ~target.vertex_boundary[nearest]
    return points, weights.astype(np.float64), nearest


def nicp(
    template,
    target: TexturedMesh,
    *,
    template_landmarks=None,
    target_landmarks: np.ndarray | None = None,
    valid_landmarks: np.ndarray | None = None,
    initial_points: np.ndarray | None = None,
    data_mask: np.ndarray | None = None,
    config: NICPConfig = NICPConfig(),
) -> NICPResult:
    """Deform ``template`` onto ``target``'s surface by optimal-step non-rigid ICP.

    Parameters
    ----------
    template : TexturedMesh or (points (N, 3), triangles (M, 3))
        The rest shape the affine transforms act on, mm, already roughly placed in the
        target's frame (e.g. by a similarity from landmarks).
    target : TexturedMesh
        The surface to register to (a scan), mm.
    template_landmarks : (l,) int or ((l,) int, (l, 3) float), optional
        Template vertex indices, or (triangle indices, barycentric coordinates), of the
        landmarks.
    target_landmarks : (l, 3) float, optional
        Where those landmarks belong, mm, target frame.
    valid_landmarks : (l,) bool, optional
        Landmarks to use (default all).
    initial_points : (N, 3) float, optional
        Correspondences for the first solve instead of a closest-point search: e.g. a
        thin-plate-spline registration lying on the target (vertices with
        ``data_mask`` False still get weight 0). Also the tangential anchor of
        ``config.tangential_anchor``.
    data_mask : (N,) bool, optional
        Vertices allowed a data term (default all); False e.g. for vertices a previous
        registration filled over a hole. Stiffness carries them.
    config : NICPConfig

    Returns
    -------
    NICPResult

    Raises
    ------
    ValueError
        Naming the argument whose shape, dtype or values are wrong.

    Examples
    --------
    A flat sheet pulled onto a slightly lifted one:

    >>> g = np.stack(np.meshgrid(np.arange(20.0), np.arange(20.0)), -1).reshape(-1, 2)
    >>> idx = np.arange(400).reshape(20, 20)
    >>> tri = np.concatenate([
    ...     np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:]], -1).reshape(-1, 3),
    ...     np.stack([idx[:-1, :-1], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 3)])
    >>> flat = np.column_stack([g, np.zeros(400)])
    >>> lifted = TexturedMesh(flat + [0.0, 0.0, 1.0], tri)
    >>> out = nicp((flat, tri), lifted, config=NICPConfig(node_spacing=None))
    >>> bool(np.abs(out.points[:, 2] - 1.0).max() < 0.05)
    True
    """
    points, triangles = _as_triangles_points(template, "template")
    if not isinstance(target, TexturedMesh):
        raise ValueError(f"target must be a TexturedMesh, got {type(target).__name__}")
    n = len(points)
    if data_mask is None:
        allowed = np.ones(n, dtype=bool)
    else:
        allowed = np.asarray(data_mask)
        if allowed.shape != (n,) or allowed.dtype != bool:
            raise ValueError(f"data_mask must be ({n},) bool, got {allowed.shape} {allowed.dtype}")
    if initial_points is not None:
        initial_points = np.asarray(initial_points, dtype=np.float64)
        if initial_points.shape != (n, 3) or not np.isfinite(initial_points).all():
            raise ValueError(f"initial_points must be finite ({n}, 3), got {initial_points.shape}")

    # Landmarks
    if (template_landmarks is None) != (target_landmarks is None):
        raise ValueError("template_landmarks and target_landmarks must be given together")
    if template_landmarks is not None:
        picks = _landmark_rows(template_landmarks, n, len(triangles), triangles)
        goal = np.asarray(target_landmarks, dtype=np.float64)
        if goal.shape != (picks.shape[0], 3) or not np.isfinite(goal).all():
            raise ValueError(
                f"target_landmarks must be finite ({picks.shape[0]}, 3), got {goal.shape}"
            )
        if valid_landmarks is not None:
            use = np.asarray(valid_landmarks)
            if use.shape != (len(goal),) or use.dtype != bool:
                raise ValueError(
                    f"valid_landmarks must be ({len(goal)},) bool, got {use.shape} {use.dtype}"
                )
            picks, goal = picks[np.flatnonzero(use)], goal[use]
    else:
        if valid_landmarks is not None:
            raise ValueError("valid_landmarks given without landmarks")
        picks, goal = scipy.sparse.csr_matrix((0, n)), np.zeros((0, 3))

    # Normalised frame: template centroid at 0, RMS radius 1.
    centre = points.mean(axis=0)
    scale = float(np.sqrt(((points - centre) ** 2).sum(axis=1).mean()))
    if scale <= 0:
        raise ValueError("template points are all equal")
    rest = (points - centre) / scale
    tgt = _prepare_target((np.asarray(target.points) - centre) / scale, target.triangles)
    goal = (goal - centre) / scale
    tolerance = config.tolerance_mm / scale
    max_distance = config.max_distance_mm / scale
    cos_max = float(np.cos(np.radians(config.max_normal_angle)))
    row_scale = np.sqrt(REFERENCE_VERTICES / n)

    blend, edges = _graph(points, triangles, config.node_spacing)
    n_nodes = blend.shape[1]
    deform = _deformation_matrix(rest, blend)  # (N, 4K)
    landmark_d = (picks @ deform).tocsr()  # (l, 4K)
    incidence = _incidence(edges, n_nodes)
    gamma = scipy.sparse.diags([1.0, 1.0, 1.0, config.gamma])
    stiff = scipy.sparse.kron(incidence, gamma, format="csr")
    stiff_normal = (stiff.T @ stiff).tocsc()
    landmark_normal = (landmark_d.T @ landmark_d).tocsc()
    landmark_rhs = landmark_d.T @ goal

    x = np.tile(np.vstack([np.eye(3), np.zeros((1, 3))]), (n_nodes, 1))  # identity
    anchor = None
    if initial_points is not None and config.tangential_anchor > 0:
        anchor = (initial_points - centre) / scale
    current = rest.copy()
    first = initial_points is not None
    stages = []
    weights = np.zeros(n)
    for alpha, beta in zip(config.stiffness, config.landmark_weight, strict=True):
        converged = False
        iterations = 0
        for _ in range(config.max_inner):
            iterations += 1
            if first:
                corr = (initial_points - centre) / scale
                weights = allowed.astype(np.float64)
                first = False
            else:
                normals = vertex_normals(current, triangles)
                corr, weights, nearest = _correspond(
                    tgt, current, normals, cos_max, max_distance, config.drop_boundary, allowed
                )
                if anchor is not None:
                    corr, weights = _anchored(corr, weights, nearest, anchor, tgt, config)
            wd = scipy.sparse.diags(weights * row_scale) @ deform
            system = alpha**2 * stiff_normal + (wd.T @ wd).tocsc() + beta**2 * landmark_normal
            rhs = wd.T @ (corr * (weights * row_scale)[:, None]) + beta**2 * landmark_rhs
            system = (system + _ridge(system.shape[0], 1e-12)).tocsc()
            rhs = np.asarray(rhs)
            if iterations == 1:
                factor = _factorise(system)
                x = factor.solve(rhs)
            else:
                x = _pcg(system, rhs, x, factor, config.cg_tolerance)
            moved = deform @ x
            step = float(np.linalg.norm(moved - current, axis=1).max())
            current = moved
            if step < tolerance:
                converged = True
                break
        residual = np.linalg.norm(current - corr, axis=1)
        used = weights > 0
        stages.append(
            StageRecord(
                stiffness=float(alpha),
                landmark_weight=float(beta),
                iterations=iterations,
                converged=converged,
                data=float(((weights * row_scale * residual) ** 2).sum()),
                smoothness=float(alpha**2 * (np.asarray(stiff @ x) ** 2).sum()),
                landmarks=float(beta**2 * ((landmark_d @ x - goal) ** 2).sum()),
                mean_distance_mm=float(residual[used].mean() * scale) if used.any() else np.nan,
            )
        )

    args = (cos_max, max_distance, config.drop_boundary, allowed)
    corr, weights, _ = _correspond(tgt, current, vertex_normals(current, triangles), *args)
    if config.fine_smoothing is not None and weights.any():
        current = _fine_stage(current, corr, weights, triangles, config.fine_smoothing)
        corr, weights, _ = _correspond(tgt, current, vertex_normals(current, triangles), *args)
    points_out = current * scale + centre
    return NICPResult(
        points=points_out,
        stages=tuple(stages),
        weights=weights,
        data_mask=weights > 0,
        distances=np.linalg.norm(current - corr, axis=1) * scale,
    )


def _anchored(corr, weights, nearest, anchor, target, config):
    """Data targets pulled tangentially towards ``anchor`` (its projection on each
    correspondence's tangent plane), with relative weight ``config.tangential_anchor``."""
    w = config.tangential_anchor
    normal = target.normals[nearest]
    offset = np.einsum("nd,nd->n", anchor - corr, normal)
    on_plane = anchor - offset[:, None] * normal
    return (corr + w * on_plane) / (1.0 + w), weights * np.sqrt(1.0 + w)


def _ridge(n: int, value: float) -> scipy.sparse.csc_matrix:
    """A tiny diagonal that keeps nodes with no data or landmark term solvable."""
    return scipy.sparse.identity(n, format="csc") * value


def _factorise(system: scipy.sparse.csc_matrix):
    """SuperLU of a symmetric positive definite matrix (symmetric ordering, no pivoting)."""
    return scipy.sparse.linalg.splu(
        system,
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )


def _pcg(system, rhs: np.ndarray, x0: np.ndarray, factor, tolerance: float) -> np.ndarray:
    """Conjugate gradients per column, warm-started at ``x0`` and preconditioned by the
    factorisation of a nearby system (this stage's first), which changes only in its data
    weights: a few iterations reach ``tolerance``."""
    size = system.shape[0]
    preconditioner = scipy.sparse.linalg.LinearOperator((size, size), matvec=factor.solve)
    out = np.empty_like(x0)
    for d in range(rhs.shape[1]):
        out[:, d], _ = scipy.sparse.linalg.cg(
            system, rhs[:, d], x0=x0[:, d], rtol=tolerance, maxiter=CG_MAX_ITER, M=preconditioner
        )
    return out


def _fine_stage(current, corr, weights, triangles, smoothing):
    """Smooth displacement towards the correspondences: ``(W^2 + s L) d = W^2 (u - p)``."""
    n = len(current)
    incidence = _incidence(unique_edges(triangles), n)
    laplacian = (incidence.T @ incidence).tocsc()
    system = scipy.sparse.diags(weights**2) + smoothing * laplacian
    solve = _factorise((system + _ridge(n, 1e-9)).tocsc())
    displacement = solve.solve((corr - current) * (weights**2)[:, None])
    return current + displacement


def refine_registration(
    registration_points: np.ndarray,
    reference_triangles: np.ndarray,
    scan: TexturedMesh,
    *,
    landmark_vertices: np.ndarray,
    scan_landmarks: np.ndarray,
    valid: np.ndarray | None = None,
    template_points: np.ndarray | None = None,
    filled: np.ndarray | None = None,
    config: NICPConfig = NICPConfig(),
) -> tuple[np.ndarray, np.ndarray]:
    """Refine a registration on the reference topology with NICP; resample its colours.

    Parameters
    ----------
    registration_points : (N, 3) float
        A registration of ``scan`` on the reference topology (e.g. the thin-plate-spline
        result of :func:`~morphable.correspond.dense.register_scan`), mm, scan frame. It
        gives the first solve's correspondences.
    reference_triangles : (M, 3) int
    scan : TexturedMesh
        The raw scan, mm, with texture (or per-vertex colours).
    landmark_vertices : (l,) int
        Reference vertex of each landmark (``reference.json``'s ``landmark_vertices``).
    scan_landmarks : (l, 3) float
        The scan's landmarks on its surface, mm, scan frame.
    valid : (l,) bool, optional
        Landmarks to use (default all).
    template_points : (N, 3) float, optional
        The rest shape NICP deforms, mm, scan frame: the mean registered face
        (``reference.ply``) mapped by the scan's ``to_aligned`` inverse is the LSFM
        choice and the one that improves correspondence (every scan starts from one
        shape). Default: ``registration_points`` itself, which only smooths and
        re-projects it.
    filled : (N,) bool, optional
        Vertices without scan data in ``registration_points`` (``filled_vertices``):
        they get no data term.
    config : NICPConfig

    Returns
    -------
    points : (N, 3) float64
        Refined registration, mm, scan frame.
    colours : (N, 3) float64
        RGB in [0, 1] sampled from the scan's texture at the closest surface point of
        each refined vertex (closest triangle -> barycentric -> per-corner UV).
    """
    registration_points = np.asarray(registration_points, dtype=np.float64)
    n = len(registration_points)
    if registration_points.ndim != 2 or registration_points.shape[1] != 3:
        raise ValueError(
            f"registration_points must have shape (N, 3), got {registration_points.shape}"
        )
    rest = registration_points if template_points is None else np.asarray(template_points, float)
    if rest.shape != (n, 3):
        raise ValueError(f"template_points must have shape ({n}, 3), got {rest.shape}")
    mask = None
    if filled is not None:
        filled = np.asarray(filled)
        if filled.shape != (n,) or filled.dtype != bool:
            raise ValueError(f"filled must be ({n},) bool, got {filled.shape} {filled.dtype}")
        mask = ~filled
    result = nicp(
        (rest, reference_triangles),
        scan,
        template_landmarks=np.asarray(landmark_vertices),
        target_landmarks=scan_landmarks,
        valid_landmarks=valid,
        initial_points=registration_points,
        data_mask=mask,
        config=config,
    )
    hit = closest_points_on_mesh(scan.points, scan.triangles, result.points, k=COLOUR_NEIGHBOURS)
    return result.points, sample_surface_colours(scan, hit)

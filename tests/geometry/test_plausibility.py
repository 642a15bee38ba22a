import numpy as np
import pytest

from morphable.geometry.plausibility import (
    FOLD_ANGLE_DEG,
    MAX_FOLD_SHARE,
    PlausibilityCheck,
    plausibility,
)
from morphable.geometry.topology import adjacent_triangles, unique_edges


def grid(n: int = 20, step: float = 1.0):
    """A flat n x n vertex grid in the z = 0 plane, two triangles per cell, mm."""
    y, x = np.mgrid[0:n, 0:n].astype(float) * step
    points = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    index = np.arange(n * n).reshape(n, n)
    a, b, c, d = index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:]
    triangles = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    return points, triangles


def test_topology_counts_match_euler_on_a_grid():
    points, triangles = grid(5)
    edges = unique_edges(triangles)
    # a 4 x 4-cell grid: 4*5 horizontal + 4*5 vertical + 16 diagonals
    assert len(edges) == 56
    pairs = adjacent_triangles(triangles)
    # every edge but the 16 boundary ones is shared by exactly two triangles
    assert len(pairs) == 56 - 16
    assert (pairs[:, 0] < pairs[:, 1]).all()


def test_smooth_surface_has_no_folds_or_spikes():
    points, triangles = grid()
    points[:, 2] = 5.0 * np.sin(points[:, 0] / 6.0)  # gentle bumps, a cheek's curvature
    result = plausibility(points, triangles)
    assert result.folds == 0 and result.spikes == 0
    assert result.plausible and result.reason() == ""


def test_a_fin_is_counted_as_folds_and_spikes():
    points, triangles = grid()
    fin = (points[:, 0] >= 15) & (points[:, 1] < 6)
    # a fin: a patch of the rim thrown out in depth, the way an extrapolated rim is
    points[fin, 2] += 40.0 * np.where(points[fin, 1].astype(int) % 2 == 0, 1.0, -1.0)
    result = plausibility(points, triangles)
    assert result.folds > 0 and result.spikes > 0
    assert not result.plausible
    assert "folded" in result.reason() and "spiked" in result.reason()


def test_fold_threshold_is_the_documented_angle():
    """Two triangles hinged on their shared edge: folded just past the angle, not before."""
    triangles = np.array([[0, 1, 2], [0, 3, 1]])

    def hinged(degrees):
        t = np.radians(180.0 - degrees)  # dihedral angle between the two faces
        return np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, np.cos(t), np.sin(t)]])

    assert plausibility(hinged(FOLD_ANGLE_DEG - 1), triangles).folds == 0
    assert plausibility(hinged(FOLD_ANGLE_DEG + 1), triangles).folds == 1


def test_one_check_serves_many_meshes_of_one_topology():
    points, triangles = grid(8)
    check = PlausibilityCheck(triangles)
    flat = check.of(points)
    flipped = points.copy()
    flipped[[27, 28], 2] = [30.0, -30.0]
    assert check.of(flipped).folds > flat.folds == 0
    assert check.of(points) == flat


def test_share_threshold_makes_a_face_implausible():
    points, triangles = grid(30)
    result = plausibility(points, triangles)
    needed = int(np.ceil(MAX_FOLD_SHARE * result.interior_edges)) + 1
    flipped = triangles.copy()
    # reverse the winding of enough separated triangles to pass the share
    chosen = np.arange(0, len(triangles), 7)[:needed]
    flipped[chosen] = flipped[chosen][:, ::-1]
    assert not plausibility(points, flipped).plausible


def test_rejects_points_of_the_wrong_shape():
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        plausibility(np.zeros((4, 2)), np.array([[0, 1, 2]]))

"""Which registered vertices are observed (issue 17): holes, rim fans, boundaries, lip gaps.

The scans here are patches of the unwrapping cylinder itself (rho = R everywhere), with
landmarks on it and the mean landmarks equal to the scan's: the warp is the identity, so
every effect comes from the constructed defect alone.
"""

import numpy as np
import pytest

from morphable.correspond.dense import (
    ObservationConfig,
    observed_vertices,
    register_scan,
    suspect_triangles,
)
from morphable.correspond.reference import build_reference
from morphable.geometry import TexturedMesh
from morphable.transforms.cylindrical import CylindricalUnwrap
from morphable.transforms.similarity import Similarity

R = 80.0
STEP = 2.0
UNWRAP = CylindricalUnwrap(np.zeros(2), R)


def _landmarks_uv(mouth_gap: float = 0.0) -> np.ndarray:
    """68 flattened points (mm): jaw arc, brows, features; inner lips ``mouth_gap`` apart."""
    t = np.linspace(-np.pi * 0.9, -np.pi * 0.1, 17)
    jaw = np.stack([45 * np.cos(t), 35 * np.sin(t) - 5], 1)
    brows = np.stack([np.linspace(-40, 40, 10), 30 + np.zeros(10)], 1)
    inner = np.random.default_rng(0).uniform([-30, -5], [30, 20], (41, 2))
    points = np.concatenate([jaw, brows, inner])
    # inner lips 60-67: corners at +-10 mm, upper lip above, lower lip below, around v=-20
    half = mouth_gap / 2
    points[60:68] = [
        [-10, -20],
        [-5, -20 + half],
        [0, -20 + half],
        [5, -20 + half],
        [10, -20],
        [5, -20 - half],
        [0, -20 - half],
        [-5, -20 - half],
    ]
    points[48:60] = points[60:68].mean(0) + 1.6 * (np.resize(points[60:68], (12, 2)) - [0, -20])
    return points


def _cylinder_patch(extent=(-60.0, 60.0, -60.0, 60.0), step=STEP):
    """Grid mesh on the cylinder: points (n, 3), triangles (m, 3), flattened uv (n, 2)."""
    u = np.arange(extent[0], extent[1] + 1e-9, step)
    v = np.arange(extent[3], extent[2] - 1e-9, -step)  # row 0 at the top
    uu, vv = np.meshgrid(u, v)
    flat = np.column_stack([uu.ravel(), vv.ravel()])
    rows, cols = uu.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    a, b = index[:-1, :-1].ravel(), index[1:, :-1].ravel()
    c, d = index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    triangles = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return flat, triangles


def _to_3d(flat: np.ndarray, rho=R) -> np.ndarray:
    rho = np.broadcast_to(rho, len(flat))
    return UNWRAP.inverse().apply(np.column_stack([flat, rho]))


def _register(points, triangles, landmarks_uv, **kwargs):
    landmarks = _to_3d(landmarks_uv)
    mean_uv = UNWRAP.apply(landmarks)[:, :2]
    reference = build_reference(mean_uv, step=STEP)
    colours = np.full((len(points), 3), 128, dtype=np.uint8)
    mesh = TexturedMesh(points, triangles, colours=colours)
    registration = register_scan(
        mesh,
        landmarks,
        to_aligned=Similarity.identity(),
        unwrap=UNWRAP,
        mean_landmarks_uv=mean_uv,
        reference=reference,
        texture_width=None,
        **kwargs,
    )
    return registration, reference


def _near(reference, centre, radius):
    return np.linalg.norm(reference.uv_mm - centre, axis=1) < radius


def test_a_whole_scan_is_observed_everywhere():
    flat, triangles = _cylinder_patch()
    registration, reference = _register(_to_3d(flat), triangles, _landmarks_uv())
    assert registration.covered.all()
    # the registered points are the cylinder (identity warp)
    np.testing.assert_allclose(UNWRAP.apply(registration.points)[:, 2], R, atol=0.01)  # chords


def test_a_hole_is_unobserved_with_or_without_triangles_spanning_it():
    flat, triangles = _cylinder_patch()
    centre, radius = np.array([0.0, 5.0]), 9.0
    inside = np.linalg.norm(flat - centre, axis=1) < radius
    open_hole = triangles[~inside[triangles].any(axis=1)]
    registration, reference = _register(_to_3d(flat), open_hole, _landmarks_uv())
    deep = _near(reference, centre, radius - 2 * STEP)
    assert (~registration.covered[deep]).all()
    assert registration.covered[~_near(reference, centre, radius + 2 * STEP)].all()

    # the same hole bridged by a fan of long triangles (a scanner's hole filling)
    rim = np.flatnonzero(~inside & (np.linalg.norm(flat - centre, axis=1) < radius + 1.5 * STEP))
    rim = rim[np.argsort(np.arctan2(*(flat[rim] - centre).T[::-1]))]
    fan = np.stack([np.full(len(rim) - 2, rim[0]), rim[1:-1], rim[2:]], 1)
    registration, reference = _register(
        _to_3d(flat), np.concatenate([open_hole, fan]), _landmarks_uv()
    )
    assert (~registration.covered[deep]).all()


def test_a_grazing_rim_fan_is_unobserved_and_not_resampled():
    flat, triangles = _cylinder_patch()
    rho = np.full(len(flat), R)
    # a fin: one column of vertices thrown 30 mm outwards (a flyaway rim of triangles
    # that the flattening sees edge-on, and that is outermost, so the rasteriser takes it)
    fin = (np.abs(flat[:, 0] - 20.0) < 1e-9) & (np.abs(flat[:, 1] - 0.0) < 12)
    rho[fin] += 30.0
    points = _to_3d(flat, rho)
    registration, reference = _register(points, triangles, _landmarks_uv())
    on_fin = _near(reference, np.array([20.0, 0.0]), 1.5)
    assert on_fin.any() and (~registration.covered[on_fin]).all()
    # what stays observed was resampled from the cylinder, never from the fin
    observed_rho = UNWRAP.apply(registration.points[registration.covered])[:, 2]
    np.testing.assert_allclose(observed_rho, R, atol=0.01)
    # every vertex it filled lies well inside the fin's height (a membrane, not a spike)
    assert UNWRAP.apply(registration.points)[:, 2].max() < R + 5.0

    suspect = suspect_triangles(points, triangles, flat, UNWRAP, ObservationConfig(), flat=flat)
    fin_triangles = fin[triangles].any(axis=1)
    assert (suspect["rim"] | suspect["hole"])[fin_triangles].mean() > 0.9
    assert not (suspect["rim"] | suspect["hole"])[~fin_triangles].any()


def test_beyond_the_scan_boundary_and_its_steep_rim_are_unobserved():
    flat, triangles = _cylinder_patch(extent=(-60.0, 10.0, -60.0, 60.0))
    rho = np.full(len(flat), R)
    edge = flat[:, 0] > 10.0 - 1e-9
    rho[edge] -= 3 * STEP  # the last column curls away steeply (a scanner's rim)
    registration, reference = _register(_to_3d(flat, rho), triangles, _landmarks_uv())
    beyond = reference.uv_mm[:, 0] > 10.0
    assert beyond.any() and (~registration.covered[beyond]).all()
    curl = (reference.uv_mm[:, 0] > 8.0 + 1e-9) & (reference.uv_mm[:, 0] <= 10.0)
    assert (~registration.covered[curl]).all()
    assert registration.covered[reference.uv_mm[:, 0] < 6.0].all()


@pytest.mark.parametrize("gap", [0.0, 6.0])
def test_an_open_mouths_lip_gap_is_unobserved_and_a_closed_one_is_not(gap):
    flat, triangles = _cylinder_patch()
    registration, reference = _register(_to_3d(flat), triangles, _landmarks_uv(gap))
    in_gap = (np.abs(reference.uv_mm[:, 0]) < 6) & (np.abs(reference.uv_mm[:, 1] + 20) < 1.5)
    if gap:
        assert in_gap.any() and (~registration.covered[in_gap]).all()
        assert (~registration.covered).sum() < 40  # the gap only
    else:
        assert registration.covered.all()


def test_observed_vertices_counts_each_vertex_under_its_first_reason():
    sampled = np.array([-1, 0, 1, 2, 2])
    suspect = {"rim": np.array([False, True, True]), "hole": np.array([False, True, False])}
    observed, counts = observed_vertices(sampled, suspect)
    assert observed.tolist() == [False, True, False, False, False]
    assert counts == {"no_surface": 1, "rim": 3, "hole": 0}

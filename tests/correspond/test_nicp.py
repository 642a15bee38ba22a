"""Optimal-step non-rigid ICP (morphable.correspond.nicp)."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.correspond.nicp import NICPConfig, nicp, refine_registration
from morphable.geometry import TexturedMesh
from morphable.raster import sample_texture

FAST = NICPConfig(
    stiffness=(50.0, 10.0, 3.0),
    landmark_weight=(20.0, 10.0, 10.0),
    node_spacing=None,
    fine_smoothing=None,
)


def grid(n: int = 31, step: float = 2.0):
    """(n*n, 3) flat grid in the z = 0 plane, centred, and its triangles."""
    ticks = (np.arange(n) - (n - 1) / 2) * step
    x, y = np.meshgrid(ticks, ticks)
    points = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    idx = np.arange(n * n).reshape(n, n)
    triangles = np.concatenate(
        [
            np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:]], -1).reshape(-1, 3),
            np.stack([idx[:-1, :-1], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 3),
        ]
    )
    return points, triangles


def bulge(points: np.ndarray, height: float = 6.0, width: float = 15.0) -> np.ndarray:
    """A smooth Gaussian bump in z and a gentle bend in x: a non-rigid deformation, mm."""
    r2 = points[:, 0] ** 2 + points[:, 1] ** 2
    out = points.copy()
    out[:, 2] += height * np.exp(-r2 / (2 * width**2)) + 0.004 * points[:, 0] ** 2
    return out


def test_recovers_smooth_deformation_through_landmarks():
    points, triangles = grid()
    truth = bulge(points)
    target = TexturedMesh(truth, triangles)
    landmarks = np.arange(0, len(points), 37)
    before = np.linalg.norm(points - truth, axis=1)
    out = nicp(
        (points, triangles),
        target,
        template_landmarks=landmarks,
        target_landmarks=truth[landmarks],
        config=FAST,
    )
    error = np.linalg.norm(out.points - truth, axis=1)
    assert before.max() >= 5.9
    assert error.mean() < 0.05 * before.mean()
    assert error.max() < 0.15 * before.max()
    assert len(out.stages) == 3 and out.iterations >= 3
    assert out.data_mask.mean() > 0.8


def test_deformation_graph_matches_per_vertex_solution():
    points, triangles = grid(41, 1.0)
    truth = bulge(points, width=10.0)
    target = TexturedMesh(truth, triangles)
    landmarks = np.arange(0, len(points), 53)
    config = NICPConfig(
        stiffness=(50.0, 10.0, 3.0), landmark_weight=(20.0, 10.0, 10.0), node_spacing=4.0
    )
    out = nicp(
        (points, triangles),
        target,
        template_landmarks=landmarks,
        target_landmarks=truth[landmarks],
        config=config,
    )
    error = np.linalg.norm(out.points - truth, axis=1)
    before = np.linalg.norm(points - truth, axis=1)
    assert error.mean() < 0.1 * before.mean()


def test_landmarks_pull_template_onto_target_landmarks():
    points, triangles = grid()
    # target: the same sheet shifted in-plane by 3 mm -- only landmarks can see the shift
    target = TexturedMesh(points, triangles)
    landmarks = np.array([0, 30, 480, 930, 960])
    goal = points[landmarks] + [3.0, 0.0, 0.0]
    config = NICPConfig(
        stiffness=(50.0, 20.0), landmark_weight=(50.0, 50.0), node_spacing=None, fine_smoothing=None
    )
    out = nicp(
        (points, triangles),
        target,
        template_landmarks=landmarks,
        target_landmarks=goal,
        config=config,
    )
    assert np.linalg.norm(out.points[landmarks] - goal, axis=1).max() < 0.3
    # without landmarks nothing moves it
    still = nicp((points, triangles), target, config=config)
    assert np.abs(still.points - points).max() < 1e-6


def test_invalid_landmarks_are_ignored():
    points, triangles = grid()
    target = TexturedMesh(points, triangles)
    landmarks = np.array([0, 30, 480])
    goal = points[landmarks] + [[0, 0, 0], [0, 0, 0], [40.0, 0, 0]]  # the last one is wrong
    out = nicp(
        (points, triangles),
        target,
        template_landmarks=landmarks,
        target_landmarks=goal,
        valid_landmarks=np.array([True, True, False]),
        config=FAST,
    )
    assert np.abs(out.points - points).max() < 1e-3


def test_barycentric_landmarks():
    points, triangles = grid()
    target = TexturedMesh(points + [0, 0, 0.0], triangles)
    tri = np.array([100, 900, 1500])
    bary = np.full((3, 3), 1 / 3)
    where = np.einsum("lc,lcd->ld", bary, points[triangles[tri]])
    goal = where + [2.0, 0.0, 0.0]
    config = NICPConfig(
        stiffness=(50.0, 20.0), landmark_weight=(50.0, 50.0), node_spacing=None, fine_smoothing=None
    )
    out = nicp(
        (points, triangles),
        target,
        template_landmarks=(tri, bary),
        target_landmarks=goal,
        config=config,
    )
    moved = np.einsum("lc,lcd->ld", bary, out.points[triangles[tri]])
    assert np.linalg.norm(moved - goal, axis=1).max() < 0.3


def test_weights_zero_beyond_target_boundary_and_for_flipped_normals():
    points, triangles = grid(31, 2.0)
    # target: the central part of the sheet only, 1 mm below
    inside = (np.abs(points[:, 0]) <= 15) & (np.abs(points[:, 1]) <= 15)
    keep = inside[triangles].all(axis=1)
    target = TexturedMesh(points - [0, 0, 1.0], triangles[keep])
    config = NICPConfig(
        stiffness=(50.0,),
        landmark_weight=(0.0,),
        node_spacing=None,
        fine_smoothing=None,
        max_inner=1,
    )
    out = nicp((points, triangles), target, config=config)
    outside = (np.abs(points[:, 0]) > 16) | (np.abs(points[:, 1]) > 16)
    assert (out.weights[outside] == 0).all()
    assert (out.weights[(np.abs(points[:, :2]) < 12).all(axis=1)] == 1).all()
    # the same target with its triangles turned over: every normal disagrees
    flipped = TexturedMesh(target.points, target.triangles[:, ::-1])
    out = nicp((points, triangles), flipped, config=config)
    assert (out.weights == 0).all()


def test_smooth_across_a_hole():
    points, triangles = grid(41, 1.5)
    truth = bulge(points, height=4.0, width=12.0)
    hole = np.linalg.norm(points[:, :2], axis=1) < 8.0
    target = TexturedMesh(truth, triangles[~hole[triangles].any(axis=1)])
    landmarks = np.arange(0, len(points), 61)
    landmarks = landmarks[~hole[landmarks]]
    out = nicp(
        (points, triangles),
        target,
        template_landmarks=landmarks,
        target_landmarks=truth[landmarks],
        config=FAST,
    )
    assert (out.weights[hole] == 0).all()
    error = np.linalg.norm(out.points - truth, axis=1)
    # the stiffness term carries the unsupported vertices over the hole, lower than the
    # unseen top of the bump (4 mm) but far from the flat start
    assert error[hole].max() < 0.4 * 4.0
    assert error[~hole].mean() < 0.25
    # and the surface across the hole has no kink: small second differences along x
    z = out.points[:, 2].reshape(41, 41)
    second = np.abs(np.diff(z, 2, axis=1))[hole.reshape(41, 41)[:, 1:-1]]
    assert second.max() < 0.2  # the true bump reaches 0.06 here


def test_tangential_anchor_pulls_along_the_surface_towards_initial_points():
    # The target is a plane; the initial registration lies on it but slides the grid
    # tangentially by a smooth non-affine field. Closest points constrain only z, so the
    # slide is invisible to them: only the anchor brings the template towards it.
    points, triangles = grid()
    target = TexturedMesh(points, triangles)
    slide = 1.5 * np.sin(points[:, 1] / 8.0)
    initial = points + np.column_stack([slide, np.zeros((len(points), 2))])
    errors = {}
    for weight in (0.0, 0.5):
        config = NICPConfig(
            stiffness=(50.0, 10.0, 3.0),
            landmark_weight=(0.0, 0.0, 0.0),
            node_spacing=None,
            fine_smoothing=None,
            tangential_anchor=weight,
        )
        out = nicp((points, triangles), target, initial_points=initial, config=config)
        assert np.abs(out.points[:, 2]).max() < 1e-6  # on the plane either way
        interior = np.abs(points[:, :2]).max(axis=1) < 20.0
        errors[weight] = np.abs(out.points[interior, 0] - initial[interior, 0]).mean()
    assert errors[0.5] < 0.5 * errors[0.0]
    assert errors[0.0] > 0.3  # without the anchor the slide is mostly not followed


def test_deterministic():
    points, triangles = grid()
    target = TexturedMesh(bulge(points), triangles)
    a = nicp((points, triangles), target, config=FAST)
    b = nicp((points.copy(), triangles.copy()), target, config=FAST)
    assert np.array_equal(a.points, b.points)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"template_landmarks": np.array([0, 1])}, "together"),
        (
            {"template_landmarks": np.array([0, 99999]), "target_landmarks": np.zeros((2, 3))},
            "template_landmarks",
        ),
        (
            {"template_landmarks": np.array([0, 1]), "target_landmarks": np.zeros((3, 3))},
            "target_landmarks",
        ),
        (
            {
                "template_landmarks": np.array([0, 1]),
                "target_landmarks": np.zeros((2, 3)),
                "valid_landmarks": np.array([1, 0]),
            },
            "valid_landmarks",
        ),
        ({"data_mask": np.ones(5, bool)}, "data_mask"),
        ({"initial_points": np.zeros((5, 3))}, "initial_points"),
    ],
)
def test_validation_names_the_argument(kwargs, name):
    points, triangles = grid(5)
    target = TexturedMesh(points, triangles)
    with pytest.raises(ValueError, match=name):
        nicp((points, triangles), target, config=FAST, **kwargs)


def test_bad_template_and_config():
    points, triangles = grid(5)
    target = TexturedMesh(points, triangles)
    with pytest.raises(ValueError, match="template"):
        nicp(points, target)
    with pytest.raises(ValueError, match="target"):
        nicp((points, triangles), points)
    with pytest.raises(ValueError, match="landmark_weight"):
        NICPConfig(stiffness=(1.0, 2.0), landmark_weight=(1.0,))
    with pytest.raises(ValueError, match="node_spacing"):
        NICPConfig(node_spacing=0.0)
    with pytest.raises(ValueError, match="tangential_anchor"):
        NICPConfig(tangential_anchor=-1.0)


def test_refine_registration_resamples_texture_colours():
    points, triangles = grid(21, 2.0)
    truth = bulge(points, height=3.0)
    # the scan: the true surface with a texture whose red channel ramps with u = x
    u = (points[:, 0] - points[:, 0].min()) / np.ptp(points[:, 0])
    uv = np.column_stack([u, np.full(len(points), 0.5)])
    texture = np.zeros((4, 256, 3), np.uint8)
    texture[..., 0] = np.arange(256)
    scan = TexturedMesh(truth, triangles, uv=uv, texture=texture)
    start = truth + [0.0, 0.0, 0.5]  # a registration hovering off the surface
    landmarks = np.array([0, 20, 220, 420, 440])
    refined, colours = refine_registration(
        start,
        triangles,
        scan,
        landmark_vertices=landmarks,
        scan_landmarks=truth[landmarks],
        config=FAST,
    )
    assert np.abs(refined - truth).max() < 0.1
    assert colours.shape == (len(points), 3) and colours.min() >= 0 and colours.max() <= 1
    expected = sample_texture(texture, uv)[:, 0]
    assert np.abs(colours[:, 0] - expected).max() < 0.02
    with pytest.raises(ValueError, match="filled"):
        refine_registration(
            start,
            triangles,
            scan,
            landmark_vertices=landmarks,
            scan_landmarks=truth[landmarks],
            filled=np.zeros(3, bool),
        )

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import RBFInterpolator

from morphable.transforms import ThinPlateSpline


def face_like_landmarks(rng, n=112, dim=2):
    """Jittered points on an ellipse plus an interior cloud, mm-sized (a flattened face)."""
    k = n // 3
    angles = np.linspace(0, 2 * np.pi, k, endpoint=False)
    rim = np.stack([75 * np.sin(angles), 90 * np.cos(angles)], axis=1)
    inner = rng.uniform([-50, -60], [50, 60], (n - k, 2))
    points = np.concatenate([rim, inner]) + rng.normal(0, 1.0, (n, 2))
    if dim == 3:
        points = np.column_stack([points, 0.004 * (points**2).sum(axis=1) + rng.normal(0, 3, n)])
    return points


@pytest.mark.parametrize("dim", [2, 3])
def test_interpolates_landmarks_exactly(rng, dim):
    source = face_like_landmarks(rng, 60, dim)
    target = source + rng.normal(0, 4, source.shape)
    tps = ThinPlateSpline.fit(source, target)
    np.testing.assert_allclose(tps.apply(source), target, rtol=0, atol=1e-9)
    assert tps.apply(np.empty((0, dim))).shape == (0, dim)


@pytest.mark.parametrize("dim", [2, 3])
def test_reproduces_affine_maps(rng, dim):
    source = face_like_landmarks(rng, 40, dim)
    matrix = np.eye(dim) + rng.normal(0, 0.3, (dim, dim))
    offset = rng.normal(0, 20, dim)
    tps = ThinPlateSpline.fit(source, source @ matrix.T + offset)
    query = rng.uniform(-200, 200, (500, dim))  # far outside the landmarks too
    np.testing.assert_allclose(tps.apply(query), query @ matrix.T + offset, rtol=0, atol=1e-9)
    assert abs(tps.bending_energy()) < 1e-12


@pytest.mark.parametrize("dim", [2, 3])
def test_matches_scipy_rbf_interpolator(rng, dim):
    source = face_like_landmarks(rng, 112, dim)
    target = source + rng.normal(0, 3, source.shape)
    query = rng.uniform(-100, 100, (5000, dim))
    ours = ThinPlateSpline.fit(source, target).apply(query)
    theirs = RBFInterpolator(source, target, kernel="thin_plate_spline")(query)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9)
    # A real warp, not an affine one: the comparison is not vacuous.
    assert ThinPlateSpline.fit(source, target).bending_energy() > 1e-3


def test_coincident_landmarks_name_the_indices(rng):
    source = face_like_landmarks(rng, 20)
    source[13] = source[4]
    with pytest.raises(ValueError, match=r"landmarks 4 and 13 coincide"):
        ThinPlateSpline.fit(source, source)
    # Regularised fits tolerate duplicates (they average them).
    smooth = ThinPlateSpline.fit(source, source + 1.0, regularisation=1e-3)
    assert np.isfinite(smooth.apply(source)).all()


def test_degenerate_inputs():
    with pytest.raises(ValueError, match="at least 3 landmarks"):
        ThinPlateSpline.fit(np.eye(2), np.eye(2))
    line = np.column_stack([np.arange(6.0), 2 * np.arange(6.0)])
    with pytest.raises(ValueError, match="collinear"):
        ThinPlateSpline.fit(line, line)
    plane = np.column_stack([np.random.default_rng(1).normal(size=(10, 2)), np.zeros(10)])
    with pytest.raises(ValueError, match="coplanar"):
        ThinPlateSpline.fit(plane, plane)
    square = np.array([[0.0, 0], [1, 0], [0, 1], [1, 1]])
    with pytest.raises(ValueError, match="target has 3"):
        ThinPlateSpline.fit(square, square[:3])
    with pytest.raises(ValueError, match="regularisation"):
        ThinPlateSpline.fit(square, square, regularisation=-1.0)
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        ThinPlateSpline.fit(square, square).apply(np.zeros((3, 3)))


def test_heavy_regularisation_tends_to_least_squares_affine(rng):
    source = face_like_landmarks(rng, 50)
    target = source + rng.normal(0, 5, source.shape)
    smooth = ThinPlateSpline.fit(source, target, regularisation=1e7)
    design = np.column_stack([np.ones(len(source)), source])
    coefficients, *_ = np.linalg.lstsq(design, target, rcond=None)
    query = rng.uniform(-80, 80, (200, 2))
    expected = np.column_stack([np.ones(200), query]) @ coefficients
    np.testing.assert_allclose(smooth.apply(query), expected, atol=1e-3)
    exact = ThinPlateSpline.fit(source, target)
    assert (
        np.abs(smooth.apply(source) - target).max()
        > 1.0
        > np.abs(exact.apply(source) - target).max()
    )


def test_inverse_is_exact_at_landmarks_and_close_between(rng):
    source = face_like_landmarks(rng, 60)
    # A gentle, smooth warp (a few mm), so the true inverse exists and is smooth.
    target = source + 3.0 * np.sin(source[:, ::-1] / 40.0)
    tps = ThinPlateSpline.fit(source, target)
    inverse = tps.inverse()
    np.testing.assert_allclose(inverse.apply(target), source, atol=1e-9)
    query = rng.uniform(-50, 50, (1000, 2))
    error = np.abs(inverse.apply(tps.apply(query)) - query).max()
    assert error < 0.05


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(4, 40), dim=st.sampled_from([2, 3]))
def test_interpolation_property(seed, n, dim):
    rng = np.random.default_rng(seed)
    # Jittered grid: distinct, non-degenerate landmarks.
    grid = np.stack(np.meshgrid(*[np.arange(4.0)] * dim), -1).reshape(-1, dim)
    source = grid[rng.permutation(len(grid))[: max(n, dim + 2)]] + rng.uniform(-0.3, 0.3, (1, dim))
    source = source + rng.uniform(-0.2, 0.2, source.shape)
    target = source + rng.normal(0, 0.5, source.shape)
    tps = ThinPlateSpline.fit(source, target)
    np.testing.assert_allclose(tps.apply(source), target, atol=1e-8)


def test_per_landmark_regularisation_weighs_each_landmark_by_how_well_it_is_known(rng):
    source = face_like_landmarks(rng, 40)
    target = source + rng.normal(0, 2, source.shape)
    loose = np.zeros(40)
    loose[:5] = 1e9  # five landmarks known so poorly that they should not pull at all
    weighted = ThinPlateSpline.fit(source, target, regularisation=loose)
    without = ThinPlateSpline.fit(source[5:], target[5:])
    query = rng.uniform(-70, 70, (300, 2))
    np.testing.assert_allclose(weighted.apply(query), without.apply(query), atol=1e-4)
    np.testing.assert_allclose(weighted.apply(source[5:]), target[5:], atol=1e-6)  # exact
    same = ThinPlateSpline.fit(source, target, regularisation=np.full(40, 0.3))
    scalar = ThinPlateSpline.fit(source, target, regularisation=0.3)
    np.testing.assert_allclose(same.apply(query), scalar.apply(query), atol=1e-10)
    assert "per landmark" in repr(weighted)


def test_per_landmark_regularisation_is_checked(rng):
    source = face_like_landmarks(rng, 10)
    with pytest.raises(ValueError, match=r"a number or \(10,\)"):
        ThinPlateSpline.fit(source, source, regularisation=np.ones(9))
    with pytest.raises(ValueError, match=">= 0"):
        ThinPlateSpline.fit(source, source, regularisation=np.r_[-1.0, np.ones(9)])
    doubled = np.vstack([source, source[:1]])
    with pytest.raises(ValueError, match="landmarks 0 and 10 coincide"):
        ThinPlateSpline.fit(doubled, doubled, regularisation=np.zeros(11))
    loose = np.zeros(11)
    loose[10] = 0.5  # a coincident pair is fine when one of them approximates
    ThinPlateSpline.fit(doubled, doubled, regularisation=loose)

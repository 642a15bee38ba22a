import numpy as np
import pytest
from scipy.spatial import Delaunay

from morphable.transforms import PiecewiseAffine


def landmarks(rng, n=30):
    corners = np.array([[-60.0, -80], [60, -80], [60, 80], [-60, 80]])
    return np.concatenate([corners, rng.uniform([-55, -75], [55, 75], (n - 4, 2))])


def random_in_triangle(rng, corners, count):
    weights = rng.dirichlet(np.ones(3), count)
    return weights @ corners, weights


def test_corners_map_exactly_and_affine_inside_triangles(rng):
    source = landmarks(rng)
    target = source + rng.normal(0, 4, source.shape)
    pwa = PiecewiseAffine.fit(source, target)
    np.testing.assert_allclose(pwa.apply(source), target, atol=1e-10)
    for tri in pwa.triangles:
        points, weights = random_in_triangle(rng, source[tri], 20)
        np.testing.assert_allclose(pwa.apply(points), weights @ target[tri], atol=1e-9)
        # affine within the triangle: midpoints map to midpoints
        a, b = points[:10], points[10:]
        np.testing.assert_allclose(
            pwa.apply((a + b) / 2), (pwa.apply(a) + pwa.apply(b)) / 2, atol=1e-9
        )


def test_global_affine_is_reproduced(rng):
    source = landmarks(rng)
    matrix = np.array([[1.1, 0.2], [-0.3, 0.9]])
    pwa = PiecewiseAffine.fit(source, source @ matrix.T + [3.0, -4.0])
    query = rng.uniform(-59, 59, (1000, 2))
    np.testing.assert_allclose(pwa.apply(query), query @ matrix.T + [3.0, -4.0], atol=1e-9)


def test_outside_is_nan_or_nearest_triangle_extrapolation(rng):
    source = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    target = source.copy()
    target[3] = [14.0, 12.0]
    outside = np.array([[5.0, -3.0], [20.0, 20.0]])
    assert np.isnan(PiecewiseAffine.fit(source, target).apply(outside)).all()
    pwa = PiecewiseAffine.fit(source, target, extrapolate=True)
    out = pwa.apply(outside)
    # (5, -3) is nearest the triangle holding the bottom edge, which keeps (0,0), (10,0):
    # its affine map sends (5, -3) to the same place as the triangle's own map.
    bottom = next(t for t in pwa.triangles if {0, 1} <= set(t.tolist()))
    matrix = np.linalg.solve(np.column_stack([source[bottom], np.ones(3)]), target[bottom])
    np.testing.assert_allclose(out[0], np.append(outside[0], 1.0) @ matrix, atol=1e-12)
    top = next(t for t in pwa.triangles if 3 in t)
    matrix = np.linalg.solve(np.column_stack([source[top], np.ones(3)]), target[top])
    np.testing.assert_allclose(out[1], np.append(outside[1], 1.0) @ matrix, atol=1e-12)


def test_given_triangles_match_delaunay_and_invert(rng):
    source = landmarks(rng)
    target = source + rng.normal(0, 1.0, source.shape)
    simplices = Delaunay(source).simplices
    by_delaunay = PiecewiseAffine.fit(source, target)
    given = PiecewiseAffine.fit(source, target, triangles=simplices)
    query = rng.uniform(-59, 59, (2000, 2))
    np.testing.assert_allclose(given.apply(query), by_delaunay.apply(query), atol=1e-9)
    inverse = given.inverse()
    mapped = given.apply(query)
    np.testing.assert_allclose(inverse.apply(mapped), query, atol=1e-8)


def test_bad_input(rng):
    source = landmarks(rng, 10)
    duplicate = source.copy()
    duplicate[7] = duplicate[2]
    with pytest.raises(ValueError, match="landmarks 2 and 7 coincide"):
        PiecewiseAffine.fit(duplicate, source)
    line = np.column_stack([np.arange(5.0), np.arange(5.0)])
    with pytest.raises(ValueError, match="triangulate"):
        PiecewiseAffine.fit(line, line)
    with pytest.raises(ValueError, match="zero area"):
        PiecewiseAffine.fit(line, line, triangles=[[0, 1, 2]])
    with pytest.raises(ValueError, match="out of range"):
        PiecewiseAffine.fit(source, source, triangles=[[0, 1, 10]])
    with pytest.raises(ValueError, match="integers"):
        PiecewiseAffine.fit(source, source, triangles=[[0.0, 1.0, 2.0]])
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        PiecewiseAffine.fit(np.zeros((4, 3)), np.zeros((4, 3)))

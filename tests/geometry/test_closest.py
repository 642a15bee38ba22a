import numpy as np

from morphable.geometry.closest import closest_points_on_mesh


def _grid(n=20, size=10.0, rng=None):
    x, y = np.meshgrid(np.linspace(0, size, n), np.linspace(0, size, n))
    z = 0.3 * np.sin(x) * np.cos(y)
    points = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, 1:].ravel(),
        idx[1:, :-1].ravel(),
    )
    triangles = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return points, triangles


def _brute_force(points, triangles, queries):
    """Dense sampling of every triangle: an independent upper bound on the distance."""
    w = np.linspace(0, 1, 41)
    u, v = np.meshgrid(w, w)
    keep = u + v <= 1
    bary = np.stack([1 - u[keep] - v[keep], u[keep], v[keep]], 1)
    samples = np.einsum("sk,tkd->tsd", bary, points[triangles]).reshape(-1, 3)
    d = np.linalg.norm(queries[:, None, :] - samples[None], axis=2)
    return d.min(axis=1)


def test_matches_dense_sampling_and_reports_consistent_location(rng):
    points, triangles = _grid()
    queries = rng.uniform([1, 1, -2], [9, 9, 2], (60, 3))
    hit = closest_points_on_mesh(points, triangles, queries)
    bound = _brute_force(points, triangles, queries)
    assert np.all(hit.distances <= bound + 1e-12)
    assert np.all(hit.distances >= bound - 0.02)  # sampling step limits the bound
    rebuilt = np.einsum("pk,pkd->pd", hit.barycentric, points[triangles[hit.triangles]])
    np.testing.assert_allclose(rebuilt, hit.points, atol=1e-12)
    assert np.all(hit.barycentric >= -1e-12)
    np.testing.assert_allclose(hit.barycentric.sum(1), 1)


def test_points_on_the_surface_have_zero_distance(rng):
    points, triangles = _grid()
    t = rng.integers(0, len(triangles), 100)
    b = rng.dirichlet([1, 1, 1], 100)
    on = np.einsum("pk,pkd->pd", b, points[triangles[t]])
    hit = closest_points_on_mesh(points, triangles, on)
    np.testing.assert_allclose(hit.distances, 0, atol=1e-9)

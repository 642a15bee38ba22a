import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from morphable.flatten import taubin_circle_fit


def kasa_fit(points):
    """The naive algebraic fit: least squares on x^2 + y^2 + D x + E y + F = 0."""
    design = np.column_stack([points, np.ones(len(points))])
    rhs = -(points**2).sum(axis=1)
    (d, e, f), *_ = np.linalg.lstsq(design, rhs, rcond=None)
    centre = -np.array([d, e]) / 2
    return centre, float(np.sqrt(centre @ centre - f))


def arc(rng, centre, radius, degrees, count, noise):
    half = np.radians(degrees) / 2
    angles = rng.uniform(-half, half, count)
    points = centre + radius * np.stack([np.sin(angles), np.cos(angles)], axis=1)
    return points + rng.normal(0, noise, points.shape)


@settings(max_examples=50, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    radius=st.floats(1.0, 500.0),
    degrees=st.floats(30.0, 360.0),
    cx=st.floats(-300, 300),
)
def test_exact_points_give_the_exact_circle(seed, radius, degrees, cx):
    rng = np.random.default_rng(seed)
    centre = np.array([cx, -0.5 * cx])
    points = arc(rng, centre, radius, degrees, 12, 0.0)
    circle = taubin_circle_fit(points)
    assert circle.radius == pytest.approx(radius, rel=1e-7)
    np.testing.assert_allclose(circle.centre, centre, atol=1e-6 * radius)
    assert np.abs(circle.residuals(points)).max() < 1e-7 * radius


def test_noisy_face_arc_beats_the_naive_fit(rng):
    centre, radius = np.array([0.0, -20.0]), 90.0  # a head-sized cylinder, mm
    taubin_err, kasa_err = [], []
    taubin_radius, kasa_radius = [], []
    for _ in range(300):
        points = arc(rng, centre, radius, 120.0, 68, 4.0)  # 68 landmarks, 4 mm scatter
        circle = taubin_circle_fit(points)
        kasa_centre, kasa_r = kasa_fit(points)
        taubin_err.append(np.linalg.norm(circle.centre - centre))
        kasa_err.append(np.linalg.norm(kasa_centre - centre))
        taubin_radius.append(circle.radius)
        kasa_radius.append(kasa_r)
    # Kasa is biased towards small circles on short arcs; Taubin much less so.
    assert abs(np.mean(taubin_radius) - radius) < abs(np.mean(kasa_radius) - radius)
    assert np.mean(kasa_radius) < radius
    assert np.mean(taubin_err) <= np.mean(kasa_err)
    assert abs(np.median(taubin_radius) - radius) < 3.0


def test_degenerate_points():
    with pytest.raises(ValueError, match="at least 3"):
        taubin_circle_fit(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="coincide"):
        taubin_circle_fit(np.ones((5, 2)))
    line = np.column_stack([np.arange(6.0), 3 * np.arange(6.0) + 1])
    with pytest.raises(ValueError, match="collinear"):
        taubin_circle_fit(line)
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        taubin_circle_fit(np.zeros((5, 3)))

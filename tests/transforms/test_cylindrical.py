import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from morphable.transforms import CylindricalUnwrap, Similarity, compose


@settings(max_examples=50, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    radius=st.floats(20, 200),
    cx=st.floats(-50, 50),
    cz=st.floats(-100, 50),
)
def test_round_trip(seed, radius, cx, cz):
    rng = np.random.default_rng(seed)
    unwrap = CylindricalUnwrap([cx, cz], radius)
    points = rng.uniform(-150, 150, (200, 3))
    flat = unwrap.apply(points)
    np.testing.assert_allclose(unwrap.inverse().apply(flat), points, rtol=0, atol=1e-12)
    np.testing.assert_allclose(unwrap.apply(unwrap.inverse().apply(flat)), flat, atol=1e-9)
    assert np.all(flat[:, 0] <= np.pi * radius) and np.all(flat[:, 0] > -np.pi * radius)


def test_theta_convention_and_outputs():
    unwrap = CylindricalUnwrap([10.0, -20.0], 80.0)
    points = np.array(
        [
            [10.0, 1.0, 30.0],  # straight ahead (+z): theta 0
            [60.0, 2.0, -20.0],  # towards +x: theta +pi/2
            [-40.0, 3.0, -20.0],  # towards -x: theta -pi/2
            [10.0 + 1.0, 4.0, -20.0 + 1.0],  # 45 degrees towards +x
        ]
    )
    theta = unwrap.theta(points)
    np.testing.assert_allclose(theta, [0.0, np.pi / 2, -np.pi / 2, np.pi / 4], atol=1e-15)
    flat = unwrap.apply(points)
    np.testing.assert_allclose(flat[:, 0], 80.0 * theta)  # arc length, mm
    np.testing.assert_array_equal(flat[:, 1], points[:, 1])  # height unchanged
    np.testing.assert_allclose(flat[:, 2], [50.0, 50.0, 50.0, np.sqrt(2)])  # radial distance


def test_cut_is_behind_the_head():
    unwrap = CylindricalUnwrap([0.0, 0.0], 100.0)
    behind = np.array([[0.0, 0, -50], [-0.0, 0, -50], [1e-9, 0, -50], [-1e-9, 0, -50]])
    theta = unwrap.theta(behind)
    assert theta[0] == np.pi and theta[1] == np.pi  # the cut itself belongs to +pi
    assert np.pi - 1e-6 < theta[2] < np.pi  # just to the subject's left: near +pi
    assert -np.pi < theta[3] < -np.pi + 1e-6  # just to the right: near -pi (the jump)
    # Across the front there is no discontinuity.
    front = np.array([[1e-9, 0, 50], [-1e-9, 0, 50]])
    assert np.abs(unwrap.theta(front)).max() < 1e-10


def test_composes_and_serialises():
    unwrap = CylindricalUnwrap([1.0, -2.0], 90.0)
    chain = compose(Similarity(np.eye(3), 2.0, [0.0, 0.0, 5.0]), unwrap)
    points = np.random.default_rng(0).normal(0, 40, (10, 3))
    np.testing.assert_allclose(chain.inverse().apply(chain.apply(points)), points, atol=1e-12)
    back = CylindricalUnwrap.from_dict(json.loads(json.dumps(unwrap.to_dict())))
    assert back.radius == unwrap.radius and np.array_equal(back.centre_xz, unwrap.centre_xz)
    with pytest.raises(ValueError, match="radius"):
        CylindricalUnwrap([0.0, 0.0], 0.0)
    with pytest.raises(ValueError, match="centre_xz"):
        CylindricalUnwrap([0.0, 0.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="cylindrical"):
        CylindricalUnwrap.from_dict({"type": "similarity"})

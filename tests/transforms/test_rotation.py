import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from morphable.transforms.rotation import euler_to_rotation, rotation_to_euler


def test_signs_follow_conventions():
    nose, up = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    assert (euler_to_rotation(0.3, 0.0, 0.0) @ nose)[1] < 0  # pitch tips the nose down
    assert (euler_to_rotation(0.0, 0.3, 0.0) @ nose)[0] > 0  # yaw towards +x
    assert (euler_to_rotation(0.0, 0.0, 0.3) @ up)[0] < 0  # roll turns +y towards -x


def test_order_and_right_handedness_match_scipy():
    r = euler_to_rotation(0.1, 0.2, 0.3)
    rz, ry, rx = (euler_to_rotation(*a) for a in ([0, 0, 0.3], [0, 0.2, 0], [0.1, 0, 0]))
    np.testing.assert_allclose(r, rz @ ry @ rx)
    # intrinsic z-y-x = extrinsic x-y-z with scipy's right-handed rotations
    np.testing.assert_allclose(r, Rotation.from_euler("xyz", [0.1, 0.2, 0.3]).as_matrix())


@pytest.mark.parametrize("angles", [(0.4, -1.2, 2.0), (-0.3, 0.0, 0.1), (1.0, 1.5, -2.5)])
def test_round_trip(angles):
    np.testing.assert_allclose(rotation_to_euler(euler_to_rotation(*angles)), angles, atol=1e-10)

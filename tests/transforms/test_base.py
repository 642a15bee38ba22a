import numpy as np
import pytest

from morphable.transforms import Composition, InvertibleTransform, Similarity, Transform, compose
from morphable.transforms.base import as_points, find_coincident_pair


class _NoInverse:
    def apply(self, points):
        return points * 2.0


def test_compose_order_and_flattening():
    shift = Similarity(np.eye(2), 1.0, [1.0, 0.0])
    double = Similarity(np.eye(2), 2.0)
    chain = compose(shift, compose(double, shift))
    assert len(chain) == 3
    # ((0 + 1) * 2) + 1
    np.testing.assert_array_equal(chain.apply(np.zeros((1, 2))), [[3.0, 0.0]])
    np.testing.assert_allclose(chain.inverse().apply(chain.apply(np.ones((3, 2)))), 1.0)
    assert isinstance(chain, Transform) and isinstance(shift, InvertibleTransform)


def test_composition_inverse_names_missing_member():
    chain = compose(Similarity.identity(2), _NoInverse())
    np.testing.assert_array_equal(chain.apply(np.ones((1, 2))), [[2.0, 2.0]])
    with pytest.raises(TypeError, match=r"transform 1 .*_NoInverse.* no inverse"):
        chain.inverse()
    with pytest.raises(TypeError, match="takes transforms"):
        compose(np.eye(3))
    assert Composition(()).apply(np.ones((2, 3))).shape == (2, 3)


def test_find_coincident_pair():
    points = np.array([[0.0, 0.0], [5.0, 1.0], [2.0, 2.0], [5.0, 1.0 + 1e-14]])
    assert find_coincident_pair(points) == (1, 3)
    assert find_coincident_pair(points[:3]) is None
    assert find_coincident_pair(points[:1]) is None


def test_as_points_errors():
    with pytest.raises(ValueError, match="numeric"):
        as_points([["a", "b"]], "pts")
    with pytest.raises(ValueError, match="at least 3"):
        as_points(np.zeros((2, 2)), "pts", min_rows=3)
    with pytest.raises(ValueError, match=r"row 1"):
        as_points(np.array([[0.0, 0.0], [np.inf, 0.0]]), "pts")

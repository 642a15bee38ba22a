import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from morphable.alignment.gpa import gpa
from morphable.alignment.incomplete import gpa_incomplete


def _shapes(rng, k=8, l=30):
    base = rng.normal(scale=30, size=(l, 3))
    shapes = []
    for _ in range(k):
        r = Rotation.random(random_state=rng).as_matrix()
        shapes.append(rng.uniform(0.8, 1.2) * (base + rng.normal(scale=0.5, size=base.shape))
                      @ r.T + rng.uniform(-50, 50, 3))
    return np.stack(shapes)


def test_recovers_missing_landmarks_and_matches_complete_gpa(rng):
    shapes = _shapes(rng)
    valid = rng.random(shapes.shape[:2]) > 0.15
    valid[:, :4] = True
    out = gpa_incomplete(np.where(valid[..., None], shapes, np.nan), valid)
    assert out.converged
    # fills land near the truth (noise 0.5 mm, so a few mm at most)
    err = np.linalg.norm(out.completed - shapes, axis=2)[~valid]
    assert err.mean() < 2.0
    full = gpa(shapes)
    d = np.linalg.norm(out.result.mean - full.mean) / np.linalg.norm(full.mean)
    assert d < 0.02


def test_present_landmarks_untouched_and_errors(rng):
    shapes = _shapes(rng, k=4, l=10)
    valid = np.ones((4, 10), bool)
    valid[2, 5] = False
    out = gpa_incomplete(shapes, valid)
    np.testing.assert_array_equal(out.completed[valid], shapes[valid])
    lonely = np.ones((4, 10), bool)
    lonely[1:, 3] = False
    with pytest.raises(ValueError, match="landmark 3"):
        gpa_incomplete(shapes, lonely)
    sparse = np.ones((4, 10), bool)
    sparse[0, 2:] = False
    with pytest.raises(ValueError, match="shape 0"):
        gpa_incomplete(shapes, sparse)

"""TV-L1 optical flow: known shifts recovered, and scikit-image's flow reproduced."""

import numpy as np
import pytest
from scipy import ndimage

from morphable.correspond.optical_flow import tvl1


def pattern(seed: int, shape=(90, 120), sigma=2.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    image = ndimage.gaussian_filter(rng.standard_normal(shape), sigma)
    return image / image.std()


@pytest.mark.parametrize("shift", [(0.7, -0.4), (-1.5, 2.0)])
def test_recovers_a_known_shift(shift):
    image = pattern(0)
    moved = ndimage.shift(image, shift, order=3, mode="nearest")
    flow = tvl1(image, moved, attachment=30.0)
    assert flow.shape == (2, *image.shape) and flow.dtype == np.float32
    inner = (slice(15, -15), slice(15, -15))
    # moving at (r + flow) matches reference at r: the content moved by +shift
    assert np.median(flow[0][inner]) == pytest.approx(shift[0], abs=0.05)
    assert np.median(flow[1][inner]) == pytest.approx(shift[1], abs=0.05)


def test_a_smooth_deformation_matches_scikit_image():
    from skimage.registration import optical_flow_tvl1

    image = pattern(1, (160, 220), 1.5)
    rows, cols = np.mgrid[0:160, 0:220].astype(float)
    true = np.stack([1.5 * np.sin(cols / 35.0), np.cos(rows / 25.0)])
    moved = ndimage.map_coordinates(image, [rows - true[0], cols - true[1]], order=3)
    ours = tvl1(image, moved, attachment=5.0, num_warp=3)
    theirs = optical_flow_tvl1(image, moved, attachment=5.0, num_warp=3)
    inner = (slice(10, -10), slice(10, -10))
    difference = np.hypot(*(ours - theirs))[inner]
    assert difference.mean() < 0.02  # pixels
    # and both follow the truth: moving at (r + true) is the reference at r
    error = np.hypot(*(ours - true))[inner]
    assert error.mean() < 0.25


def test_flat_images_give_no_flow():
    flat = np.zeros((40, 50))
    assert not tvl1(flat, flat).any()


def test_mismatched_images_are_refused():
    with pytest.raises(ValueError, match="one shape"):
        tvl1(np.zeros((10, 10)), np.zeros((10, 12)))
    with pytest.raises(ValueError, match="2-D"):
        tvl1(np.zeros((4, 4, 4)), np.zeros((4, 4, 4)))

"""Image and texture sampling: exactness on linear ramps, clamping, UV conventions."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.geometry.conventions import pixel_to_uv
from morphable.raster import sample_image, sample_texture


def linear_image(width: int, height: int, coefficients: np.ndarray) -> np.ndarray:
    """(h, w, c) float image whose channel k is coefficients[:, k] . (x, y, 1)."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    xy1 = np.stack([xs, ys, np.ones_like(xs)], axis=-1)
    return xy1 @ coefficients


def test_bilinear_reproduces_linear_ramp_exactly(rng):
    coefficients = rng.normal(size=(3, 4))
    image = linear_image(13, 9, coefficients)
    pixels = rng.uniform([0, 0], [12, 8], size=(500, 2))
    pixels[:4] = [[0, 0], [12, 8], [12, 0], [0, 8]]  # corners, the far edges included
    expected = np.column_stack([pixels, np.ones(len(pixels))]) @ coefficients
    np.testing.assert_allclose(sample_image(image, pixels), expected, atol=1e-12)


def test_bilinear_clamps_to_edges(rng):
    image = linear_image(6, 5, rng.normal(size=(3, 2)))
    outside = rng.uniform(-20, 25, size=(200, 2))
    clamped = np.clip(outside, 0, [5, 4])
    np.testing.assert_allclose(
        sample_image(image, outside), sample_image(image, clamped), atol=1e-12
    )
    # Half a pixel beyond the edge (the image border) is the edge pixel's value.
    np.testing.assert_allclose(sample_image(image, np.array([[-0.5, -0.5]])), image[:1, 0])


def test_integer_positions_return_pixel_values(rng):
    image = rng.integers(0, 256, size=(7, 11, 3), dtype=np.uint8)
    ys, xs = np.mgrid[0:7, 0:11]
    pixels = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    for mode in ("bilinear", "nearest"):
        values = sample_image(image, pixels, mode=mode)
        np.testing.assert_allclose(values, image.reshape(-1, 3) / 255.0, atol=1e-15)
        assert values.dtype == np.float64


def test_nearest_picks_the_containing_pixel(rng):
    image = rng.normal(size=(6, 8, 2))
    pixels = rng.uniform(-0.49, [7.49, 5.49], size=(300, 2))
    expected = image[np.round(pixels[:, 1]).astype(int), np.round(pixels[:, 0]).astype(int)]
    np.testing.assert_array_equal(sample_image(image, pixels, mode="nearest"), expected)


def test_uint8_scale_and_float_scale():
    image = np.full((2, 2, 3), 51, dtype=np.uint8)
    np.testing.assert_allclose(sample_image(image, np.array([[0.5, 0.5]])), [[0.2] * 3])
    floats = np.full((2, 2, 1), 7.5)
    np.testing.assert_allclose(sample_image(floats, np.array([[0.3, 0.9]])), [[7.5]])
    grey = np.arange(4.0).reshape(2, 2)  # 2D image: one channel
    assert sample_image(grey, np.array([[1.0, 1.0]])).shape == (1, 1)


def test_non_finite_positions_give_nan():
    image = np.ones((3, 3, 3))
    values = sample_image(image, np.array([[np.nan, 1.0], [1.0, 1.0], [np.inf, 0.0]]))
    assert np.isnan(values[[0, 2]]).all()
    np.testing.assert_array_equal(values[1], [1.0, 1.0, 1.0])


def test_single_pixel_image():
    image = np.array([[[10, 20, 30]]], dtype=np.uint8)
    values = sample_image(image, np.array([[0.0, 0.0], [3.2, -1.0]]))
    np.testing.assert_allclose(values, np.array([[10, 20, 30]] * 2) / 255.0)


def test_texture_uv_origin_is_bottom_left():
    texture = np.zeros((4, 6, 3), dtype=np.uint8)
    texture[0, 0] = (255, 0, 0)  # top-left: red
    texture[-1, 0] = (0, 255, 0)  # bottom-left: green
    texture[-1, -1] = (0, 0, 255)  # bottom-right: blue
    uv = np.array([[0.0, 1.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    np.testing.assert_array_equal(
        sample_texture(texture, uv),
        [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]],
    )
    # The centre of the top-left pixel, in UV, samples exactly that pixel.
    centre = pixel_to_uv(np.array([[0.0, 0.0]]), 6, 4)
    np.testing.assert_array_equal(sample_texture(texture, centre, mode="nearest"), [[1, 0, 0]])


def test_texture_bilinear_matches_image_sampling(rng):
    texture = rng.integers(0, 256, size=(16, 24, 3), dtype=np.uint8)
    uv = rng.uniform(0, 1, size=(100, 2))
    pixels = np.column_stack([uv[:, 0] * 24 - 0.5, (1 - uv[:, 1]) * 16 - 0.5])
    np.testing.assert_allclose(sample_texture(texture, uv), sample_image(texture, pixels))
    values = sample_texture(texture, uv)
    assert values.shape == (100, 3) and (values >= 0).all() and (values <= 1).all()


def test_invalid_input():
    image = np.zeros((3, 3, 3))
    with pytest.raises(ValueError, match="mode"):
        sample_image(image, np.zeros((1, 2)), mode="bicubic")
    with pytest.raises(ValueError, match="pixels"):
        sample_image(image, np.zeros((1, 3)))
    with pytest.raises(ValueError, match="image"):
        sample_image(np.zeros((3,)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="image"):
        sample_image(np.zeros((2, 2), dtype=bool), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="texture"):
        sample_texture(np.zeros((3, 3, 4)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="uv"):
        sample_texture(image, np.zeros((2,)))

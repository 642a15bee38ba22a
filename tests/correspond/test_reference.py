import numpy as np
import pytest

from morphable.correspond.reference import build_reference, face_mask_polygon, points_in_polygon


def _face_like_landmarks():
    """68 points: a jaw arc below, brows above, features inside (flattened mm)."""
    t = np.linspace(-np.pi * 0.9, -np.pi * 0.1, 17)
    jaw = np.stack([70 * np.cos(t), 60 * np.sin(t)], 1)
    brows = np.stack([np.linspace(-60, 60, 10), 40 + np.zeros(10)], 1)
    inner = np.random.default_rng(0).uniform([-40, -40], [40, 30], (41, 2))
    return np.concatenate([jaw, brows, inner])


def test_grid_vertices_inside_mask_and_triangles_counter_clockwise():
    landmarks = _face_like_landmarks()
    reference = build_reference(landmarks, step=2.0)
    polygon = face_mask_polygon(landmarks)
    assert points_in_polygon(reference.uv_mm, polygon).all()
    a, b, c = (reference.uv_mm[reference.triangles[:, k]] for k in range(3))
    signed = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    np.testing.assert_allclose(signed, 2.0 * 2.0)  # every triangle CCW, half a cell
    # grid pixel coordinates of the vertices are their integer grid indices
    np.testing.assert_allclose(reference.to_grid_pixels(reference.uv_mm), reference.grid_index)


def test_texture_layout_follows_uv_convention():
    reference = build_reference(_face_like_landmarks(), step=2.0)
    uv = reference.texture_uv
    assert uv.min() >= 0 and uv.max() <= 1
    width, height = reference.texture_size(256)
    pixels = reference.to_texture_pixels(reference.uv_mm, 256)
    from morphable.geometry.conventions import uv_to_pixel

    np.testing.assert_allclose(pixels, uv_to_pixel(uv, width, height), atol=1e-9)


def test_density_option_gives_low_poly_grids():
    landmarks = _face_like_landmarks()
    fine, coarse = build_reference(landmarks, step=1.0), build_reference(landmarks, step=4.0)
    assert 12 < fine.n_points / coarse.n_points < 20


def test_laplacian_rows_sum_to_zero():
    reference = build_reference(_face_like_landmarks(), step=3.0)
    np.testing.assert_allclose(np.asarray(reference.laplacian.sum(axis=1)).ravel(), 0)


def test_errors():
    with pytest.raises(ValueError, match="68 iBUG"):
        build_reference(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="positive"):
        build_reference(_face_like_landmarks(), step=0)


def test_grid_rebuilt_from_its_description():
    import json

    from morphable.correspond.reference import ReferenceGrid

    grid = build_reference(_face_like_landmarks(), step=2.0, margin=3.0)
    again = ReferenceGrid.from_dict(json.loads(json.dumps(grid.to_dict())))
    np.testing.assert_array_equal(again.uv_mm, grid.uv_mm)
    np.testing.assert_array_equal(again.triangles, grid.triangles)
    np.testing.assert_array_equal(again.texture_uv, grid.texture_uv)
    assert again.shape == grid.shape and again.step == grid.step
    with pytest.raises(ValueError, match="rebuilt with"):
        ReferenceGrid.from_dict({**grid.to_dict(), "n_points": grid.n_points + 1})
    with pytest.raises(ValueError, match="bad reference grid"):
        ReferenceGrid.from_dict({"step_mm": 1.0})

import numpy as np
import pytest

from morphable.transforms.semilandmarks import bending_energy_matrix, slide_semilandmarks


def _configuration(rng, n=20):
    return rng.uniform(-50, 50, size=(n, 2))


def test_affine_configurations_do_not_bend():
    rng = np.random.default_rng(0)
    reference = _configuration(rng)
    energy = bending_energy_matrix(reference)
    affine = reference @ np.array([[1.1, 0.2], [-0.1, 0.9]]) + [3.0, -4.0]
    np.testing.assert_allclose(energy @ affine, 0, atol=1e-9)
    np.testing.assert_allclose(energy, energy.T)
    assert np.linalg.eigvalsh(energy).min() > -1e-9
    bent = affine.copy()
    bent[0] += 5.0
    assert np.einsum("ic,ij,jc->", bent, energy, bent) > 1e-6


def test_semilandmarks_moved_off_an_affine_image_slide_back_onto_it():
    rng = np.random.default_rng(1)
    reference = _configuration(rng)
    truth = reference @ np.array([[0.95, 0.1], [-0.05, 1.05]]) + [10.0, 2.0]
    directions = np.zeros_like(truth)
    moving = [2, 5, 7, 11]
    directions[moving] = rng.normal(size=(len(moving), 2))
    unit = directions[moving] / np.linalg.norm(directions[moving], axis=1, keepdims=True)
    shift = np.array([4.0, -6.0, 2.5, 9.0])
    clicked = truth.copy()
    clicked[moving] += shift[:, None] * unit
    slid, slide = slide_semilandmarks(clicked, reference, directions)
    np.testing.assert_allclose(slid, truth, atol=1e-8)
    np.testing.assert_allclose(slide[moving], -shift, atol=1e-8)
    fixed = np.setdiff1d(np.arange(len(truth)), moving)
    assert np.array_equal(slid[fixed], clicked[fixed]) and not slide[fixed].any()


def test_slides_are_clipped_and_no_direction_changes_nothing():
    rng = np.random.default_rng(2)
    reference = _configuration(rng)
    clicked = reference.copy()
    clicked[3, 0] += 20.0
    directions = np.zeros_like(clicked)
    directions[3] = [2.0, 0.0]  # normalised
    slid, slide = slide_semilandmarks(clicked, reference, directions, max_slide=5.0)
    assert slide[3] == pytest.approx(-5.0)
    assert slid[3, 0] == pytest.approx(clicked[3, 0] - 5.0)
    same, none = slide_semilandmarks(clicked, reference, np.zeros_like(clicked))
    assert np.array_equal(same, clicked) and not none.any()


def test_bad_input_is_refused():
    reference = np.array([[0.0, 0], [1, 0], [0, 1], [1, 1]])
    with pytest.raises(ValueError, match="same shape"):
        slide_semilandmarks(reference, reference[:3], np.zeros((4, 2)))
    with pytest.raises(ValueError, match="max_slide"):
        slide_semilandmarks(reference, reference, np.zeros((4, 2)), max_slide=0)
    with pytest.raises(ValueError, match="coincide"):
        bending_energy_matrix(np.zeros((4, 2)))

"""The symmetric mean: a landmark the scans rarely saw takes its mirror partner's place."""

import numpy as np
import pytest

from morphable.alignment.symmetry import mirror_image, symmetric_mean
from morphable.geometry.landmarks import IBUG_68_MIRROR
from morphable.synth.registry import load_prior
from morphable.transforms.similarity import Similarity


@pytest.fixture(scope="module")
def face() -> np.ndarray:
    """(68, 3) mm: the procedural head's iBUG landmarks, made exactly mirror-symmetric
    about x = 0 (its midline vertices are up to 0.1 mm off it)."""
    topology = load_prior("procedural").topology
    points = topology.points[topology.landmarks]
    return (points + points[IBUG_68_MIRROR] * [-1.0, 1.0, 1.0]) / 2


def _rotated(points: np.ndarray) -> np.ndarray:
    angle = np.deg2rad(20.0)
    rotation = np.array(
        [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
    )
    return Similarity(rotation, 1.0, np.array([5.0, -3.0, 40.0])).apply(points)


def test_mirror_table_swaps_pairs_and_keeps_the_midline():
    assert np.array_equal(IBUG_68_MIRROR[IBUG_68_MIRROR], np.arange(68))
    assert IBUG_68_MIRROR[0] == 16 and IBUG_68_MIRROR[36] == 45 and IBUG_68_MIRROR[48] == 54
    assert set(np.flatnonzero(IBUG_68_MIRROR == np.arange(68))) == {
        8,
        27,
        28,
        29,
        30,
        33,
        51,
        57,
        62,
        66,
    }


def test_mirror_image_of_a_symmetric_face_is_the_face_in_any_frame(face):
    posed = _rotated(face)
    assert np.allclose(mirror_image(posed, IBUG_68_MIRROR, np.ones(68, bool)), posed, atol=1e-6)


def test_an_unseen_point_becomes_its_partners_mirror_image(face):
    posed = _rotated(face)
    mean = posed.copy()
    mean[[13, 14]] = np.nan
    support = np.full(68, 12)
    support[[13, 14]] = 0
    out = symmetric_mean(mean, support, IBUG_68_MIRROR)
    assert np.allclose(out, posed, atol=1e-6)


def test_a_rarely_seen_point_moves_towards_the_mirror_and_seen_pairs_stay(face):
    mean = _rotated(face)
    truth = mean[15].copy()
    mean[15] += [30.0, 0.0, 0.0]  # two scans put it on the ear
    support = np.full(68, 12)
    support[15] = 2
    out = symmetric_mean(mean, support, IBUG_68_MIRROR)
    # 2 scans of its own against 10 more of its partner's: 1/6 of the error is left
    assert np.linalg.norm(out[15] - truth) == pytest.approx(5.0, abs=0.3)
    others = np.delete(np.arange(68), 15)
    assert np.abs(out[others] - mean[others]).max() < 1e-9


def test_bad_mirror_tables_are_refused(face):
    with pytest.raises(ValueError, match="permutation"):
        symmetric_mean(face, np.ones(68), np.zeros(68, int))
    with pytest.raises(ValueError, match="swap pairs"):
        symmetric_mean(face, np.ones(68), np.roll(np.arange(68), 1))
    with pytest.raises(ValueError, match="both sides"):
        mirror_image(face[:4], np.array([1, 0, 3, 2]), np.array([True, False, False, False]))

import numpy as np
import pytest

from morphable.geometry import IBUG_68_GROUPS, Landmarks


def test_default_groups_for_68_cover_every_point_once():
    lm = Landmarks(np.arange(136, dtype=float).reshape(68, 2))
    covered = np.concatenate(list(lm.groups.values()))
    np.testing.assert_array_equal(np.sort(covered), np.arange(68))
    assert set(lm.groups) == set(IBUG_68_GROUPS)


def test_bu3dfe_groups_cover_83():
    lm = Landmarks(np.zeros((83, 3)), space="mesh")
    assert sum(len(v) for v in lm.groups.values()) == 83


def test_space_and_columns_must_agree():
    with pytest.raises(ValueError, match="shape"):
        Landmarks(np.zeros((5, 3)), space="image")
    with pytest.raises(ValueError, match="space"):
        Landmarks(np.zeros((5, 2)), space="pixels")


def test_unknown_group_lists_known_ones():
    with pytest.raises(KeyError, match="jaw"):
        Landmarks(np.zeros((68, 2))).group("teeth")


def test_subset_reindexes_whole_groups():
    lm = Landmarks(np.arange(136, dtype=float).reshape(68, 2))
    sub = lm.subset(np.arange(36, 48))
    assert set(sub.groups) == {"right_eye", "left_eye"}
    np.testing.assert_array_equal(sub.group("left_eye"), lm.group("left_eye"))


def test_non_finite_points_rejected():
    with pytest.raises(ValueError, match="NaN"):
        Landmarks([[0, np.inf]])

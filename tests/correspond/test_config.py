"""The correspondence stage's config: validated once when built, tuning reachable."""

from __future__ import annotations

from dataclasses import fields, is_dataclass, replace

import numpy as np
import pytest

from morphable.correspond.config import CorrespondConfig
from morphable.correspond.inputs import (
    CONTOUR_SEMILANDMARKS,
    contour_semilandmarks,
    landmark_smoothing,
)
from morphable.correspond.landmark_prior import LandmarkPriorConfig
from morphable.correspond.nicp import NICPConfig
from morphable.correspond.texture_flow import FlowConfig
from morphable.correspond.warps import WARPS, fit_warp, warp_names


@pytest.mark.parametrize(
    ("options", "option"),
    [
        ({"warp": "spline"}, "warp"),
        ({"refine": "icp"}, "refine"),
        ({"fill": "zeros"}, "fill"),
        ({"grid_step": 0.0}, "grid_step"),
        ({"grid_step": float("nan")}, "grid_step"),
        ({"texture_width": 0}, "texture_width"),
        ({"texture_width": 12.5}, "texture_width"),
        ({"outlier_z": -1.0}, "outlier_z"),
        ({"snap_tolerance_px": -1.0}, "snap_tolerance_px"),
        ({"landmark_suffix": ""}, "landmark_suffix"),
        ({"nicp": FlowConfig()}, "nicp"),
        ({"landmark_prior": NICPConfig()}, "landmark_prior"),
        ({"contour": "free"}, "contour"),
        ({"landmark_smoothing": -0.1}, "landmark_smoothing"),
        ({"contour_smoothing": float("nan")}, "contour_smoothing"),
    ],
)
def test_a_bad_option_is_refused_at_construction_naming_it(options, option):
    with pytest.raises(ValueError, match=f"CorrespondConfig: {option} "):
        CorrespondConfig(**options)


def test_the_algorithm_configs_are_fields_of_plain_values_or_nested_configs():
    config = CorrespondConfig()
    assert config.nicp == NICPConfig() and config.flow == FlowConfig()
    assert config.landmark_prior == LandmarkPriorConfig()
    tuned = replace(config, refine="nicp", nicp=NICPConfig(gamma=2.0), landmark_prior=None)
    assert tuned.nicp.gamma == 2.0 and tuned.landmark_prior is None
    for f in fields(CorrespondConfig):
        value = getattr(config, f.name)
        assert value is None or is_dataclass(value) or isinstance(value, (str, int, float, bool))


def test_warps_table_is_the_one_list(rng):
    assert warp_names() == tuple(WARPS) == ("tps", "pwa")
    source = rng.uniform(-50, 50, (12, 2))
    for name in WARPS:
        assert CorrespondConfig(warp=name).warp == name
        warped = fit_warp(source, source + 1.0, name).apply(source)
        assert abs(warped - (source + 1.0)).max() < 1e-6
    with pytest.raises(ValueError, match="warp must be 'tps' or 'pwa', got 'x'"):
        fit_warp(source, source, "x")


def test_a_smoothing_warp_approximates_and_one_that_cannot_refuses(rng):
    source = rng.uniform(-50, 50, (12, 2))
    target = source + rng.normal(0, 2.0, source.shape)
    exact = fit_warp(source, target, "tps").apply(source)
    smooth = fit_warp(source, target, "tps", smoothing=0.1).apply(source)
    assert abs(exact - target).max() < 1e-6 < abs(smooth - target).max()
    with pytest.raises(ValueError, match="'pwa' warp interpolates"):
        fit_warp(source, target, "pwa", smoothing=0.1)


def test_only_the_cheek_contour_of_2d_landmarks_slides_and_is_smoothed():
    from_image = ("ok",) * 60 + ("snapped",) * 8
    from_file = ("given",) * 68
    config = CorrespondConfig()
    sliding = contour_semilandmarks(from_image, config)
    assert np.flatnonzero(sliding).tolist() == list(CONTOUR_SEMILANDMARKS)
    assert not contour_semilandmarks(from_file, config).any()
    assert not contour_semilandmarks(from_image, CorrespondConfig(contour="fixed")).any()
    assert len(contour_semilandmarks(("ok",) * 112, config)) == 112
    plain = CorrespondConfig(landmark_smoothing=0.5, contour_smoothing=0.5)
    assert landmark_smoothing(from_image, plain) == 0.5
    assert landmark_smoothing(from_file, config) == 0.0
    assert landmark_smoothing(from_image, CorrespondConfig(warp="pwa")) == 0.0
    # the contour's own smoothing: one value per landmark
    split = CorrespondConfig(landmark_smoothing=1.0, contour_smoothing=100.0)
    per_point = landmark_smoothing(from_image, split)
    assert np.flatnonzero(per_point == 100.0).tolist() == list(CONTOUR_SEMILANDMARKS)
    assert (np.delete(per_point, CONTOUR_SEMILANDMARKS) == 1.0).all()
    assert landmark_smoothing(from_file, split) == 0.0

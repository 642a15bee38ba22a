"""The landmark frame of a correspondence run: landmarks no scan saw, and rarely seen ones."""

import numpy as np
import pytest

from morphable.alignment.procrustes import procrustes
from morphable.alignment.symmetry import mirror_image
from morphable.correspond.config import CorrespondConfig
from morphable.geometry.landmarks import IBUG_68_MIRROR
from morphable.pipeline.correspond import _align
from morphable.pipeline.items import LandmarkResult
from morphable.synth.registry import load_prior


@pytest.fixture(scope="module")
def face() -> np.ndarray:
    """(68, 3) mm: the procedural head's landmarks, made exactly symmetric."""
    topology = load_prior("procedural").topology
    points = topology.points[topology.landmarks]
    return (points + points[IBUG_68_MIRROR] * [-1.0, 1.0, 1.0]) / 2


@pytest.fixture(scope="module")
def population(face) -> np.ndarray:
    """(12, 68, 3) mm: the face, each copy rotated, moved and jittered by 1 mm."""
    rng = np.random.default_rng(3)
    shapes = []
    for _ in range(12):
        yaw = np.deg2rad(rng.uniform(-25, 25))
        rotation = np.array(
            [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
        )
        shapes.append(face @ rotation.T + rng.normal(size=3) * 20 + rng.normal(size=(68, 3)))
    return np.stack(shapes)


def _landmarks(shapes: np.ndarray, valid: np.ndarray) -> dict[str, LandmarkResult]:
    pairs = enumerate(zip(shapes, valid, strict=True))
    return {f"s{k}": LandmarkResult(p, v, {}) for k, (p, v) in pairs}


def test_a_landmark_no_scan_saw_is_its_partners_mirror_image_and_no_scan_uses_it(face, population):
    valid = np.ones(population.shape[:2], bool)
    valid[:, [13, 14]] = False  # the far cheek of every scan: off the surface
    valid[0, 14] = True  # ... but for one, which is not enough for a mean of its own
    completion, final = _align(_landmarks(population, valid), CorrespondConfig())
    mean = completion.result.mean
    image = mirror_image(mean, IBUG_68_MIRROR, np.ones(68, bool))
    assert np.linalg.norm(mean[[13, 14]] - image[[13, 14]], axis=1).max() < 1e-6
    # and where the face has them (the GPA keeps the scans' mean size)
    truth = procrustes(face, mean).transform.apply(face)
    assert np.linalg.norm(mean[[13, 14]] - truth[[13, 14]], axis=1).max() < 1.0
    assert not any(result.valid[[13, 14]].any() for result in final.values())
    assert np.isfinite(completion.result.aligned).all()


def test_a_rarely_seen_point_far_off_does_not_make_a_spike_in_the_mean(population):
    shapes = population.copy()
    valid = np.ones(shapes.shape[:2], bool)
    valid[:, 15] = False
    valid[:2, 15] = True
    shapes[:2, 15] += [40.0, 0.0, -40.0]  # two scans' point 15 on the ear
    plain_valid = valid.copy()
    plain_valid[:, 1] = False
    plain_valid[:2, 1] = True  # its partner seen as rarely: nothing to lean on
    mean = _align(_landmarks(shapes, valid), CorrespondConfig())[0].result.mean
    alone = _align(_landmarks(shapes, plain_valid), CorrespondConfig())[0].result.mean
    spike = lambda m: np.linalg.norm(m[15] - (m[14] + m[16]) / 2)  # noqa: E731
    assert spike(mean) < spike(alone) / 3

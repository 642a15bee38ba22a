"""Shared fixtures: small seeded synthetic data, and access to ../shared data."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MORPHABLE_SHARED", REPO.parent / "shared"))


def shared_file(relative: str) -> Path:
    """Path of a file under ../shared; skip the test where it is absent.

    With ``MORPHABLE_REQUIRE_SHARED=1`` (as ``.ci/run`` sets) a missing file fails the
    test instead of skipping it.
    """
    path = SHARED / relative
    if not path.exists():
        message = f"shared data file missing: {path}"
        if os.environ.get("MORPHABLE_REQUIRE_SHARED") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture
def ict_model_path() -> Path:
    """The ICT-FaceKit model file from ../shared (skips where absent)."""
    return shared_file("data/ict-facekit/ict_face_model.npz")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)

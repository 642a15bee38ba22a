"""The correspondence stage's refinement steps and the one cache wrapper."""

from __future__ import annotations

import pickle

import numpy as np

from morphable.correspond.config import CorrespondConfig
from morphable.correspond.nicp import NICPConfig
from morphable.pipeline.cache import Cached
from morphable.pipeline.steps import REFINEMENT, NICPStep, refinement_steps


def test_steps_follow_the_config_in_table_order():
    names = [s.name for s in refinement_steps(CorrespondConfig(refine="nicp"))]
    assert names == ["nicp", "subject_flow", "landmark_prior"]
    assert len(REFINEMENT) == 3
    off = CorrespondConfig(refine="nicp", subject_flow=False, landmark_prior=None)
    assert [s.name for s in refinement_steps(off)] == ["nicp"]
    assert refinement_steps(CorrespondConfig(refine="none")) == ()


def test_a_step_key_comes_from_its_own_config():
    tuned = NICPConfig(gamma=2.0)
    step = refinement_steps(CorrespondConfig(refine="nicp", nicp=tuned))[0]
    assert step == NICPStep(tuned)
    assert step.key() != NICPStep().key() and step.key() == NICPStep(tuned).key()


def _double(item, *, scale):
    return {"v": np.asarray(item) * scale}


def _key(item):
    return np.asarray(item)


def _encode(value):
    return value


def _decode(entry, item):
    return {"v": entry["v"]}


def test_cached_computes_once_per_key_and_pickles(tmp_path):
    cached = Cached(_double, _key, _encode, _decode, str(tmp_path), "stage")
    first = cached(np.arange(3), scale=2)
    assert len(list(tmp_path.rglob("*.npz"))) == 1
    again = pickle.loads(pickle.dumps(cached))(np.arange(3), scale=5)  # scale is in stage_key
    assert again["v"].tolist() == first["v"].tolist() == [0, 2, 4]
    other = Cached(_double, _key, _encode, _decode, str(tmp_path), "other stage")
    assert other(np.arange(3), scale=5)["v"].tolist() == [0, 5, 10]
    assert len(list(tmp_path.rglob("*.npz"))) == 2

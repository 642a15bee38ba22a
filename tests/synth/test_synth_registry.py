"""One way to load a prior (morphable.synth.registry): names, files and worker specs."""

from __future__ import annotations

from pathlib import Path

import pytest

from morphable.errors import FormatError
from morphable.synth.priors import FacePrior
from morphable.synth.registry import PRIOR_NAMES, load_prior, prior_spec
from morphable.synth.varied import VariedFacePrior


def test_built_in_names_load_and_a_prior_object_passes_through():
    prior = load_prior("procedural", n_lon=120, n_rows=80)
    assert isinstance(prior, FacePrior)
    assert load_prior(prior) is prior
    assert isinstance(load_prior("varied", n_lon=120, n_rows=80), VariedFacePrior)


def test_specs_keep_names_and_make_paths_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in PRIOR_NAMES:
        assert prior_spec(name) == name
    assert prior_spec("model.npz") == str(tmp_path / "model.npz")
    assert prior_spec(Path("sub/model.npz")) == str(tmp_path / "sub" / "model.npz")
    assert prior_spec("varied:model.npz") == "varied:" + str(tmp_path / "model.npz")


def test_a_missing_file_is_an_error_naming_it(tmp_path):
    missing = tmp_path / "absent.npz"
    with pytest.raises(FormatError, match="absent.npz: no such file"):
        load_prior(str(missing))

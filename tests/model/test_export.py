"""Tests for morphable.model.export: LSFM .mat, eos .bin, mean and extreme meshes."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from scipy.io import loadmat

from morphable.errors import MorphableError
from morphable.io import read_mesh
from morphable.model import build_model
from morphable.model.export import write_eos_model, write_lsfm_mat, write_mean_and_extremes

HAVE_EOS = importlib.util.find_spec("eos") is not None


@pytest.fixture
def model(rng):
    n, k = 20, 9
    shapes = rng.normal(size=(n, 3)) * 40 + [0, 0, 90] + rng.normal(size=(k, n, 3)) * 2
    colours = np.clip(rng.uniform(0.3, 0.7, size=(n, 3)) + rng.normal(size=(k, n, 3)) * 0.05, 0, 1)
    tri = np.array([[0, 1, 2], [2, 3, 4], [4, 5, 6]])
    return build_model(shapes, colours, tri)


def test_lsfm_mat_fields_and_shapes(tmp_path, model):
    write_lsfm_mat(tmp_path / "shape.mat", model)
    m = loadmat(tmp_path / "shape.mat")
    n, k = model.n_points, model.shape.n_components
    assert m["mean"].shape == (1, 3 * n) and m["components"].shape == (3 * n, k)
    assert m["eigenvalues"].shape == (1, k) and m["trilist"].shape == (3, 3)
    np.testing.assert_allclose(m["mean"].reshape(-1, 3), model.shape.mean.reshape(-1, 3))
    np.testing.assert_allclose(m["components"], model.shape.basis)
    np.testing.assert_allclose(m["eigenvalues"].ravel(), model.shape.variances)
    np.testing.assert_array_equal(m["trilist"], model.triangles)
    assert int(m["n_training_samples"].ravel()[0]) == 9
    write_lsfm_mat(tmp_path / "colour.mat", model, part="colour")
    np.testing.assert_allclose(loadmat(tmp_path / "colour.mat")["mean"].ravel(), model.colour.mean)
    with pytest.raises(ValueError, match="part"):
        write_lsfm_mat(tmp_path / "x.mat", model, part="texture")


@pytest.mark.skipif(HAVE_EOS, reason="eos-py is installed")
def test_eos_missing_gives_install_hint(tmp_path, model):
    with pytest.raises(MorphableError, match="pip install eos-py"):
        write_eos_model(tmp_path / "m.bin", model)
    assert not list(tmp_path.iterdir())


@pytest.mark.skipif(not HAVE_EOS, reason="eos-py not installed")
def test_eos_round_trip(tmp_path, model):
    import eos

    write_eos_model(tmp_path / "m.bin", model)
    back = eos.morphablemodel.load_model(str(tmp_path / "m.bin"))
    shape = back.get_shape_model()
    np.testing.assert_allclose(np.asarray(shape.get_mean()), model.shape.mean, rtol=1e-5)
    assert shape.get_num_principal_components() == model.shape.n_components


def test_mean_and_extremes_are_coloured_ply(tmp_path, model):
    files = write_mean_and_extremes(tmp_path / "out", model, n_components=2)
    names = [f.name for f in files]
    assert names[0] == "mean.ply" and len(files) == 1 + 2 * 2 + 2 * 2
    assert "shape_pc02_minus3sd.ply" in names and "colour_pc01_plus3sd.ply" in names
    mean = read_mesh(files[0])
    np.testing.assert_allclose(mean.points, model.shape.mean.reshape(-1, 3), atol=1e-5)
    assert mean.colours is not None
    plus = read_mesh(tmp_path / "out" / "shape_pc01_plus3sd.ply")
    expected = model.shape.mean + 3 * model.shape.stddevs[0] * model.shape.basis[:, 0]
    np.testing.assert_allclose(plus.points.reshape(-1), expected, atol=1e-4)
    np.testing.assert_array_equal(plus.colours, mean.colours)
    tinted = read_mesh(tmp_path / "out" / "colour_pc01_minus3sd.ply")
    np.testing.assert_allclose(tinted.points, mean.points)
    assert np.any(tinted.colours != mean.colours)


@pytest.fixture
def expression_model(rng):
    from tests.model.test_h5 import _expression_model

    return _expression_model(rng)


@pytest.mark.skipif(not HAVE_EOS, reason="eos-py not installed")
def test_eos_model_carries_the_expression_model(tmp_path, expression_model):
    import eos

    model = expression_model
    write_eos_model(tmp_path / "m.bin", model)
    back = eos.morphablemodel.load_model(str(tmp_path / "m.bin"))
    assert back.has_separate_expression_model()
    expression = back.get_expression_model()
    assert expression.get_num_principal_components() == model.expression.n_components
    identity = [0.5] + [0.0] * (model.shape.n_components - 1)
    gamma = [1.5, -1.0]
    colour = [0.0] * model.colour.n_components
    mesh = back.draw_sample(identity, gamma, colour)
    expected = model.instance(np.array(identity), expression=np.array(gamma)).points
    np.testing.assert_allclose(np.asarray(mesh.vertices), expected, atol=1e-3)
    neutral = model.instance(np.array(identity)).points
    assert np.abs(np.asarray(mesh.vertices) - neutral).max() > 0.5  # the expression shows


@pytest.mark.skipif(not HAVE_EOS, reason="eos-py not installed")
def test_eos_blendshapes_round_trip(tmp_path, expression_model):
    import eos

    from morphable.model.export import write_eos_blendshapes

    write_eos_blendshapes(tmp_path / "b.bin", expression_model)
    shapes = eos.morphablemodel.load_blendshapes(str(tmp_path / "b.bin"))
    assert [b.name for b in shapes] == ["happy", "sad"]
    np.testing.assert_allclose(
        np.asarray(shapes[1].deformation).ravel(),
        expression_model.blendshapes[1].ravel(),
        atol=1e-5,
    )


def test_blendshape_meshes_and_expression_extremes(tmp_path, expression_model):
    from morphable.model.export import write_blendshape_meshes

    model = expression_model
    for suffix in (".ply", ".obj"):
        files = write_blendshape_meshes(tmp_path / "b", model, suffix=suffix)
        assert [f.name for f in files] == [f"happy{suffix}", f"sad{suffix}"]
        happy = read_mesh(files[0])
        np.testing.assert_allclose(
            happy.points, model.shape.mean.reshape(-1, 3) + model.blendshapes[0], atol=1e-4
        )
    files = write_mean_and_extremes(tmp_path / "x", model, n_components=1)
    assert "expression_pc01_plus3sd.ply" in [f.name for f in files]
    plus = read_mesh(tmp_path / "x" / "expression_pc01_plus3sd.ply")
    e = model.expression
    expected = model.shape.mean + e.mean + 3 * e.stddevs[0] * e.basis[:, 0]
    np.testing.assert_allclose(plus.points.reshape(-1), expected, atol=1e-4)
    with pytest.raises(MorphableError, match="no named blendshapes"):
        plain = build_model(np.ones((3, 4, 3)) + np.arange(3)[:, None, None], None, [[0, 1, 2]])
        write_blendshape_meshes(tmp_path / "y", plain)

"""The model explorer's identity + expression models: data, faces, samples and transfer.

A model with an expression part (``expr/model.h5`` of the served fixture: identity of the
neutral faces, expression offsets, blendshapes happy and sad, ``coefficients.csv`` beside
it) sends its expression basis and blendshapes with the rest; its faces are
``MorphableModel.instance(shape, colour, expression=, blendshape_weights=)``. A model
without one (``build/model.h5``) keeps the emotion directions.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from scipy import stats
from serve_helpers import call

from morphable.serve.binary import unpack_arrays

EXPR = "expr/model.h5"


@pytest.fixture(scope="module")
def expr_model(served):
    from morphable.model.h5 import read_model_h5

    return read_model_h5(served / "expr" / "model.h5")


def morphed(arrays, meta, shape, colour, expression, weights):
    """The page's arithmetic (explorer.js facePositions), float32 arrays as sent."""
    points = arrays["shape_mean"] + np.tensordot(shape, arrays["shape_basis"][: len(shape)], 1)
    points = points + arrays["expression_mean"]
    points = points + np.tensordot(expression, arrays["expression_basis"][: len(expression)], 1)
    for b, name in enumerate(meta["blendshapes"]):
        points = points + weights.get(name, 0.0) * arrays["blendshapes"][b]
    rgb = arrays["colour_mean"] + np.tensordot(colour, arrays["colour_basis"][: len(colour)], 1)
    return points, rgb


def test_model_info_has_expression_sliders_blendshapes_and_training_scans(
    served, server_for, expr_model
):
    from morphable.model.coefficients import read_coefficients_csv

    url = server_for(served)
    status, info, _ = call(url, f"/api/model?path={EXPR}")
    assert status == 200, info
    m = expr_model.expression.n_components
    assert info["expression_components"] == m == 10
    np.testing.assert_allclose(
        info["expression_sigma_mm"],
        expr_model.expression.stddevs[:10] / np.sqrt(expr_model.n_points),
    )
    neutral = np.array(info["expression_neutral"])
    assert neutral.shape == (m,)
    # the neutral coefficients give the identity face unchanged (zero offset)
    offset = expr_model.expression.vector(neutral)
    assert np.abs(offset).max() < 1e-6 < np.abs(expr_model.expression.mean).max()
    assert info["blendshapes"] == ["happy", "sad"]
    assert info["blendshape_range"] == [-1.0, 1.0]
    # the per-emotion model beside it gives no direction: the blendshapes are the emotions
    assert info["emotions"] == [] and "expression part" in info["emotion_note"]
    table = read_coefficients_csv(served / "expr" / "coefficients.csv")
    assert [s["scan"] for s in info["scans"]] == list(table.ids) and len(table) == 15
    np.testing.assert_allclose([s["identity"] for s in info["scans"]], table.identity)
    np.testing.assert_allclose([s["expression"] for s in info["scans"]], table.expression)
    assert "15 training scans from expr/coefficients.csv" in info["scans_note"]


def test_model_data_sends_the_expression_basis_and_blendshapes_once(
    served, server_for, expr_model
):
    url = server_for(served)
    arrays, meta = unpack_arrays(call(url, f"/api/model/data?path={EXPR}")[1])
    n, m = expr_model.n_points, expr_model.expression.n_components
    assert arrays["expression_mean"].shape == (n, 3)
    assert arrays["expression_basis"].shape == (m, n, 3)
    assert arrays["blendshapes"].shape == (2, n, 3)
    assert all(arrays[k].dtype == np.float32 for k in ("expression_mean", "expression_basis",
                                                        "blendshapes"))  # fmt: skip
    assert meta["expression_components"] == meta["expression_total"] == m
    assert meta["blendshapes"] == ["happy", "sad"]
    mean, _ = unpack_arrays(call(url, f"/api/model/data?path={EXPR}&part=mean")[1])
    basis, _ = unpack_arrays(call(url, f"/api/model/data?path={EXPR}&part=basis")[1])
    assert set(basis) == {"shape_basis", "colour_basis", "expression_basis"}
    assert {"expression_mean", "blendshapes"} <= set(mean) and not set(mean) & set(basis)

    # a face morphed from the sent arrays is the model's face, to float32 precision
    rng = np.random.default_rng(3)
    shape, colour = rng.normal(size=4), rng.normal(size=expr_model.colour.n_components)
    expression, weights = rng.normal(size=m), {"happy": 0.6, "sad": -0.3}
    points, rgb = morphed(arrays, meta, shape, colour, expression, weights)
    face = expr_model.instance(shape, colour, expression=expression, blendshape_weights=weights)
    np.testing.assert_allclose(points, face.points, atol=2e-3)
    expected = np.round(np.clip(rgb, 0, 1) * 255)
    assert np.abs(expected - face.colours.astype(float)).max() <= 1


def test_faces_of_an_expression_model_and_their_mahalanobis_parts(
    served, server_for, expr_model, tmp_path
):
    from morphable.io import read_mesh

    url = server_for(served)
    m = expr_model.expression.n_components
    expression = np.zeros(m)
    expression[0] = 2.0
    request = {"path": EXPR, "shape": [0.0, 1.0], "colour": [0.5], "expression": [2.0]}
    status, face, _ = call(url, "/api/model/face", request)
    assert status == 200, face
    parts = face["mahalanobis"]
    assert parts["expression"]["distance"] == pytest.approx(2.0)
    assert parts["expression"]["k"] == m
    assert parts["expression"]["probability"] == pytest.approx(stats.chi2.sf(4.0, m))
    assert parts["joint"]["distance"] == pytest.approx(np.sqrt(1 + 0.25 + 4))
    assert parts["joint"]["k"] == 4 + expr_model.colour.n_components + m

    body = {**request, "blendshapes": {"happy": 1.0}, "format": "ply"}
    status, data, _ = call(url, "/api/model/export", body)
    assert status == 200
    (tmp_path / "face.ply").write_bytes(data)
    expected = expr_model.instance(
        np.array([0.0, 1.0]), np.array([0.5]), expression=expression,
        blendshape_weights={"happy": 1.0},
    )  # fmt: skip
    np.testing.assert_allclose(read_mesh(tmp_path / "face.ply").points, expected.points,
                               atol=1e-6)  # fmt: skip

    for bad in ({"blendshapes": {"angry": 1.0}}, {"blendshapes": {"happy": 1.5}},
                {"blendshapes": {"happy": True}}, {"expression": [11.0]},
                {"expression": [0.0] * (m + 1)}):  # fmt: skip
        status, answer, _ = call(url, "/api/model/face", {"path": EXPR, **bad})
        assert status == 400, (bad, answer)
    # a model without an expression part refuses expression coefficients
    status, answer, _ = call(url, "/api/model/face",
                             {"path": "build/model.h5", "expression": [1.0]})  # fmt: skip
    assert status == 400 and "no expression part" in answer["error"]


def test_random_faces_of_an_expression_model_have_an_expression(served, server_for):
    url = server_for(served)
    status, body, _ = call(url, "/api/model/sample", {"path": EXPR, "seed": 5})
    assert status == 200 and len(body["expression"]) == 10 and len(body["shape"]) == 4
    assert max(abs(c) for c in body["expression"]) <= 3.0
    assert np.abs(body["expression"]).max() > 0
    legacy = call(url, "/api/model/sample", {"path": "build/model.h5", "seed": 5})[1]
    assert "expression" not in legacy


def test_a_legacy_model_keeps_emotion_directions_and_sends_no_expression(served, server_for):
    url = server_for(served)
    info = call(url, "/api/model?path=build/model.h5")[1]
    assert info["expression_components"] == 0 and "blendshapes" not in info
    assert info["emotions"] == ["happy"]
    arrays, meta = unpack_arrays(call(url, "/api/model/data?path=build/model.h5")[1])
    assert not {"expression_mean", "expression_basis", "blendshapes"} & set(arrays)
    assert meta["expression_components"] == meta["expression_total"] == 0
    assert meta["blendshapes"] == []


def test_a_coefficients_file_of_another_model_is_not_offered(served_copy, server_for):
    from morphable.model.coefficients import read_coefficients_csv, write_coefficients_csv
    from morphable.model.expression import ScanCoefficients

    csv = served_copy / "expr" / "coefficients.csv"
    t = read_coefficients_csv(csv)
    write_coefficients_csv(csv, ScanCoefficients(t.ids, t.subjects, t.emotions, t.identity,
                                                 t.expression[:, :3], t.residual_mm))  # fmt: skip
    shutil.copy(csv, served_copy / "build" / "coefficients.csv")
    url = server_for(served_copy)
    info = call(url, f"/api/model?path={EXPR}")[1]
    assert info["scans"] == [] and "3 expression coefficients" in info["scans_note"]
    (served_copy / "expr" / "coefficients.csv").write_text("scan,subject\n")
    url = server_for(served_copy)
    info = call(url, f"/api/model?path={EXPR}")[1]
    assert info["scans"] == [] and "not readable" in info["scans_note"]


def test_an_expression_basis_over_the_byte_budget_is_cut_too(served, server_for, monkeypatch,
                                                              expr_model):  # fmt: skip
    import morphable.serve.explorer as explorer_module

    monkeypatch.setattr(explorer_module, "MAX_BASIS_BYTES", 3 * expr_model.n_points * 3 * 4)
    url = server_for(served)
    arrays, meta = unpack_arrays(call(url, f"/api/model/data?path={EXPR}")[1])
    assert meta["expression_components"] == 3 < meta["expression_total"] == 10
    assert arrays["expression_basis"].shape == (3, expr_model.n_points, 3)


def test_a_coefficients_file_linked_from_outside_is_not_read(served_copy, server_for, tmp_path):
    outside = tmp_path / "outside.csv"
    csv = served_copy / "expr" / "coefficients.csv"
    outside.write_bytes(csv.read_bytes())
    csv.unlink()
    csv.symlink_to(outside)
    url = server_for(served_copy)
    info = call(url, f"/api/model?path={EXPR}")[1]
    assert info["scans"] == [] and "outside the folder" in info["scans_note"]
    assert str(tmp_path) not in str(info)

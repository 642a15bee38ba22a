"""Tests for morphable.model.h5: statismo / BFM layout round trip and strict reading."""

from __future__ import annotations

import hashlib
import json

import h5py
import numpy as np
import pytest

from morphable.errors import FormatError
from morphable.model import build_model
from morphable.model.h5 import read_model_h5, read_model_mean_h5, write_model_h5


def _data(rng, k=12, n=30):
    shapes = rng.normal(size=(n, 3)) * 40 + [0, 0, 90] + rng.normal(size=(k, n, 3)) * 2
    colours = rng.uniform(0.2, 0.8, size=(n, 3)) + rng.normal(size=(k, n, 3)) * 0.02
    tri = np.array([[0, 1, 2], [2, 3, 4], [5, 6, 7]])
    return shapes, colours, tri


def _model(rng, **kw):
    shapes, colours, tri = _data(rng)
    return build_model(
        shapes, colours, tri, landmark_indices=[1, 7], landmark_names=["nose", "chin"],
        sample_ids=[f"f{i}" for i in range(len(shapes))], sample_emotions=["happy"] * 12, **kw
    )


def test_round_trip_within_float32(tmp_path, rng):
    model = _model(rng)
    path = tmp_path / "model.h5"
    write_model_h5(path, model)
    back = read_model_h5(path)
    for a, b in ((model.shape, back.shape), (model.colour, back.colour)):
        np.testing.assert_allclose(b.mean, a.mean, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(b.basis, a.basis, atol=1e-6)
        np.testing.assert_allclose(b.variances, a.variances, rtol=1e-6)
        assert b.noise_variance == pytest.approx(a.noise_variance, rel=1e-6, abs=1e-12)
        np.testing.assert_array_equal(b.tangent_normal, a.tangent_normal)
    np.testing.assert_array_equal(back.triangles, model.triangles)
    np.testing.assert_array_equal(back.landmark_indices, [1, 7])
    assert back.landmark_names == ("nose", "chin")
    assert back.sample_ids == model.sample_ids and back.sample_emotions[0] == "happy"
    assert back.n_samples == 12
    face = back.instance([1.0, -1.0], [0.5])
    ref = model.instance([1.0, -1.0], [0.5])
    np.testing.assert_allclose(face.points, ref.points, atol=1e-4)


def test_layout_is_statismo_0_9(tmp_path, rng):
    model = _model(rng, tangent=False)
    path = tmp_path / "model.h5"
    write_model_h5(path, model)
    n, k = model.n_points, model.shape.n_components
    with h5py.File(path, "r") as f:
        for prefix in ("", "shape/", "color/"):
            assert f[prefix + "version/majorVersion"][()] == 0
            assert f[prefix + "version/minorVersion"][()] == 9
        assert f["catalog/MorphableModel.shape/modelType"][()] == b"POLYGON_MESH_MODEL"
        assert f["catalog/MorphableModel.color/modelPath"][()] == b"/color"
        assert f["shape/model/mean"].shape == (3 * n,) and f["shape/model/mean"].dtype == "f4"
        assert f["shape/model/pcaBasis"].shape == (3 * n, k)
        assert f["shape/model/pcaVariance"].shape == (k,)
        assert f["shape/model/noiseVariance"].shape == (1,)
        assert f["shape/representer/points"].shape == (3, n)
        assert f["shape/representer/cells"].shape == (3, 3)
        assert f["shape/representer/cells"].dtype == "i4"
        rep = f["color/representer"].attrs
        assert rep["name"] == b"gravis::MeshColorRepresenter"
        assert rep["datasetType"] == b"POLYGON_MESH"
        lms = json.loads(f["metadata/landmarks/json"][()])
        assert [lm["id"] for lm in lms] == ["nose", "chin"]
        np.testing.assert_allclose(lms[0]["coordinates"], model.shape.mean.reshape(-1, 3)[1])


def _write_minimal_bfm(path, rng, n=10, k=3, *, basis=None, drop=None, points_shape=None):
    mean = rng.normal(size=3 * n).astype(np.float32) * 50
    if basis is None:
        basis = np.linalg.qr(rng.normal(size=(3 * n, k)))[0]
    tri = np.array([[0, 1, 2], [1, 2, 3]], dtype=np.int32)
    with h5py.File(path, "w") as f:
        f["version/majorVersion"] = 0
        f["version/minorVersion"] = 9
        for group, m in (("shape", mean), ("color", np.full(3 * n, 0.5, dtype=np.float32))):
            f[f"{group}/version/majorVersion"] = 0
            f[f"{group}/version/minorVersion"] = 9
            f[f"{group}/model/mean"] = m
            f[f"{group}/model/pcaBasis"] = basis.astype(np.float32)
            f[f"{group}/model/pcaVariance"] = np.array([9.0, 4.0, 1.0][:k], dtype=np.float32)
            f[f"{group}/model/noiseVariance"] = np.array([0.0], dtype=np.float32)
            pts = mean.reshape(-1, 3).T
            f[f"{group}/representer/points"] = pts if points_shape is None else pts.T
            f[f"{group}/representer/cells"] = tri.T
            f[f"{group}/representer"].attrs["name"] = "gravis::MeshShapeRepresenter"
            f[f"{group}/representer"].attrs["datasetType"] = "POLYGON_MESH"
        lm = [{"id": "tip", "coordinates": mean.reshape(-1, 3)[4].tolist()}]
        f["metadata/landmarks/json"] = json.dumps(lm)  # variable-length string
        if drop:
            del f[drop]
    return mean


def test_reads_hand_built_bfm_like_file(tmp_path, rng):
    path = tmp_path / "bfm.h5"
    mean = _write_minimal_bfm(path, rng)
    model = read_model_h5(path)
    np.testing.assert_allclose(model.shape.mean, mean, rtol=1e-6)
    assert model.shape.n_components == 3 and model.colour.n_components == 3
    np.testing.assert_allclose(model.shape.variances, [9, 4, 1])
    np.testing.assert_array_equal(model.triangles, [[0, 1, 2], [1, 2, 3]])
    assert model.landmark_names == ("tip",) and model.landmark_indices.tolist() == [4]
    assert model.shape.tangent_normal is None
    assert model.instance([1.0, 0, 0]).points.shape == (10, 3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"drop": "shape/model/pcaBasis"}, "missing dataset /shape/model/pcaBasis"),
        ({"drop": "shape"}, "missing group /shape"),
        ({"points_shape": "transposed"}, "points must be"),
        ({"basis": np.ones((30, 3))}, "not orthonormal"),
    ],
)
def test_strict_errors(tmp_path, rng, kwargs, message):
    path = tmp_path / "bad.h5"
    _write_minimal_bfm(path, rng, **kwargs)
    with pytest.raises(FormatError, match=message) as info:
        read_model_h5(path)
    assert str(path) in str(info.value)


def test_not_hdf5_and_missing(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(FormatError, match="not an HDF5 file"):
        read_model_h5(junk)
    with pytest.raises(FormatError, match="no such file"):
        read_model_h5(tmp_path / "absent.h5")


def test_write_is_atomic_and_shuffled_rebuild_gives_identical_file(tmp_path, rng):
    shapes, colours, tri = _data(rng)
    order = rng.permutation(len(shapes))
    a = build_model(shapes, colours, tri)
    b = build_model(shapes[order], colours[order], tri)
    write_model_h5(tmp_path / "a.h5", a, build_time="2024-01-01T00:00:00+00:00")
    write_model_h5(tmp_path / "b.h5", b, build_time="2024-01-01T00:00:00+00:00")
    digest = [hashlib.sha256((tmp_path / n).read_bytes()).hexdigest() for n in ("a.h5", "b.h5")]
    assert digest[0] == digest[1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5", "b.h5"]  # no temp files


def test_shape_only_model_round_trips(tmp_path, rng):
    shapes, _, tri = _data(rng)
    model = build_model(shapes, None, tri, tangent=False, n_components=4)
    write_model_h5(tmp_path / "s.h5", model)
    back = read_model_h5(tmp_path / "s.h5")
    assert back.colour is None and back.shape.n_components == 4
    assert back.shape.noise_variance == pytest.approx(model.shape.noise_variance, rel=1e-6)


def _expression_model(rng, n_subjects=6, n=30):
    from morphable.model.expression import build_expression_model

    base = rng.normal(size=(n, 3)) * 40 + [0, 0, 90]
    modes = {"happy": rng.normal(size=(n, 3)), "sad": rng.normal(size=(n, 3))}
    shapes, subjects, emotions = [], [], []
    for s in range(n_subjects):
        face = base + rng.normal(size=(n, 3)) * 2
        for emotion in ("neutral", "happy", "sad"):
            level = 0.0 if emotion == "neutral" else rng.uniform(1, 3)
            shapes.append(face + level * modes.get(emotion, 0.0))
            subjects.append(f"S{s}")
            emotions.append(emotion)
    shapes = np.array(shapes)
    colours = np.clip(0.5 + rng.normal(size=shapes.shape) * 0.02, 0, 1)
    tri = np.array([[0, 1, 2], [2, 3, 4], [5, 6, 7]])
    return build_expression_model(
        shapes, colours, tri, subjects, emotions, landmark_indices=[1, 7],
        landmark_names=["nose", "chin"], sample_ids=[str(i) for i in range(len(shapes))],
    ).model


def test_expression_group_is_laid_out_as_bfm_2017(tmp_path, rng):
    model = _expression_model(rng)
    path = tmp_path / "model.h5"
    write_model_h5(path, model)
    n, m = model.n_points, model.expression.n_components
    with h5py.File(path, "r") as f:
        # what scalismo-faces' MoMoIO and eos's convert-bfm2017-to-eos.py read
        assert f["catalog/MorphableModel.expression/modelPath"][()] == b"/expression"
        assert f["catalog/MorphableModel.expression/modelType"][()] == b"POLYGON_MESH_DATA_MODEL"
        assert f["expression/version/minorVersion"][()] == 9
        assert f["expression/model/mean"].shape == (3 * n,)
        assert f["expression/model/pcaBasis"].shape == (3 * n, m)
        assert f["expression/model/pcaVariance"].shape == (m,)
        assert f["expression/model/noiseVariance"].shape == (1,)
        rep = f["expression/representer"]
        assert rep.attrs["name"] == b"gravis::MeshExpressionRepresenter"
        assert rep.attrs["datasetType"] == b"POLYGON_MESH"
        # the same point set and cells as the shape representer (scalismo checks this)
        np.testing.assert_array_equal(rep["points"][()], f["shape/representer/points"][()])
        np.testing.assert_array_equal(rep["cells"][()], f["shape/representer/cells"][()])
        np.testing.assert_allclose(
            f["expression/model/mean"][()], model.expression.mean, atol=1e-5
        )
    back = read_model_h5(path)
    np.testing.assert_allclose(back.expression.basis, model.expression.basis, atol=1e-6)
    np.testing.assert_allclose(back.expression.variances, model.expression.variances, rtol=1e-6)
    assert back.blendshape_names == ("happy", "sad")
    np.testing.assert_allclose(back.blendshapes, model.blendshapes, atol=1e-5)
    c = np.array([1.0, -0.5])
    np.testing.assert_allclose(
        back.instance([0.5], expression=c).points,
        model.instance([0.5], expression=c).points,
        atol=1e-4,
    )


def test_expression_mismatch_is_an_error(tmp_path, rng):
    path = tmp_path / "model.h5"
    write_model_h5(path, _expression_model(rng))
    with h5py.File(path, "a") as f:
        del f["expression/model/pcaVariance"]
    with pytest.raises(FormatError, match="missing dataset /expression/model/pcaVariance"):
        read_model_h5(path)


def test_mean_reader_gives_the_whole_reader_s_means_triangles_and_landmarks(tmp_path, rng):
    """read_model_mean_h5 (the model explorer's first view) against read_model_h5."""
    ours = tmp_path / "ours.h5"
    write_model_h5(ours, _model(rng))  # landmark vertex indices stored
    bfm = tmp_path / "bfm.h5"
    _write_minimal_bfm(bfm, rng)  # landmarks as coordinates, snapped to the mean
    shape_only = tmp_path / "shape.h5"
    shapes, _, tri = _data(rng)
    write_model_h5(shape_only, build_model(shapes, None, tri))
    for path in (ours, bfm, shape_only):
        whole, mean = read_model_h5(path), read_model_mean_h5(path)
        n = whole.n_points
        assert mean.n_points == n
        np.testing.assert_array_equal(mean.shape_mean, whole.shape.mean.reshape(n, 3))
        np.testing.assert_array_equal(mean.triangles, whole.triangles)
        assert mean.shape_components == whole.shape.n_components
        if whole.colour is None:
            assert mean.colour_mean is None and mean.colour_components == 0
        else:
            np.testing.assert_array_equal(mean.colour_mean, whole.colour.mean.reshape(n, 3))
            assert mean.colour_components == whole.colour.n_components
        if whole.landmark_indices is None:
            assert mean.landmark_indices is None
        else:
            np.testing.assert_array_equal(mean.landmark_indices, whole.landmark_indices)
        np.testing.assert_array_equal(mean.mesh().points, whole.mean_mesh().points)
    assert read_model_mean_h5(bfm).landmark_indices.tolist() == [4]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"drop": "shape/model/mean"}, "missing dataset /shape/model/mean"),
        ({"drop": "shape/model/pcaBasis"}, "missing dataset /shape/model/pcaBasis"),
        ({"drop": "shape"}, "missing group /shape"),
        ({"points_shape": "transposed"}, "points must be"),
    ],
)
def test_mean_reader_errors_name_the_file(tmp_path, rng, kwargs, message):
    path = tmp_path / "bad.h5"
    _write_minimal_bfm(path, rng, **kwargs)
    with pytest.raises(FormatError, match=message) as info:
        read_model_mean_h5(path)
    assert str(path) in str(info.value)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(FormatError, match="not an HDF5 file") as info:
        read_model_mean_h5(junk)
    assert str(junk) in str(info.value)


def test_mean_reader_checks_the_triangles_and_landmarks(tmp_path, rng):
    path = tmp_path / "model.h5"
    write_model_h5(path, _model(rng))
    with h5py.File(path, "r+") as f:
        cells = f["shape/representer/cells"][()]
        cells[0, 0] = 30  # the model has 30 vertices
        f["shape/representer/cells"][...] = cells
    with pytest.raises(FormatError, match="vertex index out of range") as info:
        read_model_mean_h5(path)
    assert str(path) in str(info.value)
    write_model_h5(path, _model(rng))
    with h5py.File(path, "r+") as f:
        meta = json.loads(f["metadata/morphable/json"][()])
        meta["landmark_vertex_indices"] = [1, 99]
        del f["metadata/morphable/json"]
        f["metadata/morphable/json"] = json.dumps(meta)
    with pytest.raises(FormatError, match=r"vertex indices in \[0, 30\)"):
        read_model_mean_h5(path)

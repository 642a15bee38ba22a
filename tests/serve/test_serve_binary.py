"""Typed-array containers (``morphable.serve.binary``) and the endpoints that send them.

The meshes and model bases the pages draw with WebGL2: what arrives must be the mesh
(vertex order, triangles, texture coordinates, landmarks) and the model (a face morphed
from the sent basis is the face the model gives), float32.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from serve_helpers import call

from morphable.geometry import TexturedMesh
from morphable.serve.binary import CONTENT_TYPE, pack_arrays, unpack_arrays

SCAN = "scans/F001/Happy/000"
DTYPES = ("float32", "uint32", "int32", "uint8")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    shapes=st.lists(st.tuples(st.integers(0, 7), st.integers(1, 4)), min_size=0, max_size=5),
    dtypes=st.lists(st.sampled_from(DTYPES), min_size=5, max_size=5),
    note=st.text(max_size=30),
)
def test_containers_round_trip_with_aligned_arrays(shapes, dtypes, note):
    rng = np.random.default_rng(len(shapes))
    arrays = {
        f"a{i}": (rng.normal(size=shape) * 100).astype(dtype)
        for i, (shape, dtype) in enumerate(zip(shapes, dtypes, strict=False))
    }
    body = pack_arrays(arrays, {"note": note})
    back, meta = unpack_arrays(body)
    assert meta == {"note": note} and list(back) == list(arrays)
    header_end = 8 + int.from_bytes(body[4:8], "little")
    for name, a in arrays.items():
        assert back[name].dtype == a.dtype and back[name].shape == a.shape
        np.testing.assert_array_equal(back[name], a)
    offsets = [int(e) for e in _offsets(body)]
    assert all(o % 8 == 0 and o >= header_end for o in offsets)


def _offsets(body: bytes):
    import json

    length = int.from_bytes(body[4:8], "little")
    return [e["offset"] for e in json.loads(body[8 : 8 + length])["arrays"].values()]


def test_other_dtypes_and_bad_bodies_are_refused():
    with pytest.raises(ValueError, match="float64"):
        pack_arrays({"p": np.zeros(3)})
    with pytest.raises(ValueError, match="magic"):
        unpack_arrays(b"PNG\0\0\0\0\0")
    body = pack_arrays({"p": np.zeros(10, np.float32)})
    with pytest.raises(ValueError, match="truncated"):
        unpack_arrays(body[:-8])


def test_a_mesh_with_uv_seams_travels_per_corner():
    from morphable.serve.answers import mesh_arrays

    square = TexturedMesh(
        points=[[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0]],
        triangles=[[0, 1, 2], [0, 2, 3]],
        uv=[[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]],
        triangles_uv=[[0, 1, 2], [4, 2, 3]],  # vertex 0 has two texture coordinates
        colours=np.full((4, 3), 200, np.uint8),
    )
    arrays, meta = mesh_arrays(square, np.array([[5.0, 5, 0], [np.nan] * 3]))
    assert "uv" not in arrays and arrays["corner_uv"].shape == (2, 3, 2)
    np.testing.assert_array_equal(arrays["corner_uv"][1, 0], [0.5, 0.5])
    assert arrays["triangles"].dtype == np.uint32 and arrays["colours"].dtype == np.uint8
    assert np.isnan(arrays["landmarks"][1]).all() and arrays["landmark_colours"].shape == (2, 3)
    assert meta["n_points"] == 4 and not meta["textured"] and meta["radius"] > 0
    seamless = TexturedMesh(square.points, square.triangles, uv=[[0, 0], [1, 0], [1, 1], [0, 1]])
    plain, _ = mesh_arrays(seamless)
    assert plain["uv"].shape == (4, 2) and "corner_uv" not in plain


def test_mesh_data_is_the_mesh_with_its_landmarks(served, server_for):
    from morphable.io import read_mesh

    url = server_for(served)
    status, body, headers = call(url, f"/api/mesh/data?path={SCAN}.obj")
    assert status == 200 and headers["Content-Type"] == CONTENT_TYPE
    arrays, meta = unpack_arrays(body)
    mesh = read_mesh(served / f"{SCAN}.obj")
    np.testing.assert_allclose(arrays["positions"], mesh.points, rtol=1e-6, atol=1e-4)
    np.testing.assert_array_equal(arrays["triangles"], mesh.triangles)
    uv = arrays["uv"] if "uv" in arrays else None
    assert uv is not None and uv.shape == (mesh.n_points, 2)
    assert arrays["landmarks"].shape == (112, 3) and meta["landmarks_source"] == f"{SCAN}.pts"
    assert meta["textured"] and meta["texture_size"] == [240, 300]
    status, png, headers = call(url, f"/api/mesh/texture?path={SCAN}.obj")
    assert status == 200 and headers["Content-Type"] == "image/png" and png[:4] == b"\x89PNG"
    # the truth mesh has no texture: 404 with a message
    status, error, _ = call(url, f"/api/mesh/texture?path={SCAN}.gt.ply")
    assert status == 404 and "no texture" in error["error"]
    status, body, _ = call(url, f"/api/scan/mesh?id={SCAN}")
    scan_arrays, scan_meta = unpack_arrays(body)
    np.testing.assert_array_equal(scan_arrays["positions"], arrays["positions"])
    assert "landmarks" not in scan_arrays and scan_meta["path"] == f"{SCAN}.obj"


def test_mesh_data_refuses_what_the_renderer_refuses(served, server_for):
    url = server_for(served)
    for target, expected in [
        ("/api/mesh/data?path=../x.obj", 403),
        ("/api/mesh/data?path=%2e%2e%2fx.obj", 403),
        ("/api/mesh/data?path=plain.h5", 400),
        ("/api/mesh/data?path=bad/broken.obj", 422),
        ("/api/mesh/data?path=scans/missing.obj", 404),
        ("/api/scan/mesh?id=../outside", 403),
        ("/api/model/data?path=bad/not_a_model.h5", 422),
        ("/api/model/data?path=../m.h5", 403),
    ]:
        status, body, _ = call(url, target)
        assert status == expected and body["error"], (target, status, body)


def test_a_face_morphed_from_the_sent_basis_is_the_model_s_face(served, server_for):
    from morphable.model.h5 import read_model_h5

    url = server_for(served)
    status, body, _ = call(url, "/api/model/data?path=build/model.h5")
    assert status == 200
    arrays, meta = unpack_arrays(body)
    model = read_model_h5(served / "build" / "model.h5")
    k, kc = model.shape.n_components, model.colour.n_components
    assert meta["shape_components"] == meta["shape_total"] == k
    assert meta["colour_components"] == meta["colour_total"] == kc
    assert arrays["shape_basis"].shape == (k, model.n_points, 3)
    assert arrays["shape_basis"].dtype == np.float32
    rng = np.random.default_rng(3)
    alpha, beta = rng.normal(size=k), rng.normal(size=kc)
    face = model.instance(alpha, beta)
    shape = arrays["shape_mean"] + np.tensordot(alpha, arrays["shape_basis"], axes=1)
    np.testing.assert_allclose(shape, face.points, atol=1e-3)  # float32, mm
    colour = arrays["colour_mean"] + np.tensordot(beta, arrays["colour_basis"], axes=1)
    rgb = np.round(np.clip(colour, 0, 1) * 255)
    assert np.abs(rgb - face.colours).max() <= 1
    np.testing.assert_array_equal(arrays["triangles"], model.triangles)
    status, info, _ = call(url, "/api/model?path=build/model.h5")
    d_s, _ = _directions(info)
    assert len(d_s) == k
    # the two parts a page asks for hold the whole answer's arrays between them
    mean, _ = unpack_arrays(call(url, "/api/model/data?path=build/model.h5&part=mean")[1])
    basis, _ = unpack_arrays(call(url, "/api/model/data?path=build/model.h5&part=basis")[1])
    assert set(basis) == {"shape_basis", "colour_basis"} and not set(mean) & set(basis)
    assert set(mean) | set(basis) == set(arrays)
    np.testing.assert_array_equal(basis["shape_basis"], arrays["shape_basis"])
    assert call(url, "/api/model/data?path=build/model.h5&part=x")[0] == 400


def _directions(info):
    happy = info["emotion_directions"]["happy"]
    return happy["shape"], happy["colour"]


def test_a_basis_over_the_byte_budget_is_cut_to_its_leading_components(
    served, server_for, monkeypatch
):
    import morphable.serve.explorer as explorer_module
    from morphable.model.h5 import read_model_h5

    model = read_model_h5(served / "build" / "model.h5")
    monkeypatch.setattr(explorer_module, "MAX_BASIS_BYTES", 3 * model.n_points * 3 * 4)
    url = server_for(served)
    arrays, meta = unpack_arrays(call(url, "/api/model/data?path=plain.h5")[1])
    assert meta["shape_components"] == 3 < meta["shape_total"]
    assert arrays["shape_basis"].shape[0] == 3 and arrays["colour_basis"].shape[0] == 3


def test_requests_for_one_file_at_once_load_it_once(tmp_path):
    import threading
    import time

    from morphable.serve.folder import FileCache

    source = tmp_path / "mesh.obj"
    source.write_text("v 0 0 0\n")
    cache, calls, results = FileCache(2), [], []

    def load():
        calls.append(1)
        time.sleep(0.2)  # a slow reader: the other request arrives meanwhile
        return object()

    threads = [threading.Thread(target=lambda: results.append(cache.get(source, load)))
               for _ in range(3)]  # fmt: skip
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(calls) == 1 and len({id(r) for r in results}) == 1
    assert cache.get(source, load, ("other",)) is not results[0] and len(calls) == 2

"""What the pages' first paint gets from the server, without a browser.

The explorer's ``part=mean`` answer, read without the bases
(:func:`morphable.model.h5.read_model_mean_h5`), against the whole model's answer; the
texture image sent as its file where a browser decodes it as the server does
(:func:`morphable.serve.answers.texture_body`), re-encoded where it might not.
"""

from __future__ import annotations

import io
import struct
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image
from PIL.PngImagePlugin import PngInfo

from morphable.geometry import TexturedMesh
from morphable.serve.answers import texture_body
from morphable.serve.api import Api
from morphable.serve.binary import unpack_arrays

SCAN = "scans/F001/Happy/000"


@pytest.mark.parametrize("model", ["build/model.h5", "plain.h5", "build/models/happy.h5"])
def test_model_mean_answer_is_the_whole_model_s(served, model):
    api = Api(served)
    answers = {}
    for part in ("mean", "all", "basis"):
        response = api.handle("GET", "/api/model/data", {"path": model, "part": part})
        assert response.status == 200, response.body
        answers[part] = unpack_arrays(response.body)
    (mean, mean_meta), (every, all_meta), (bases, basis_meta) = (
        answers["mean"], answers["all"], answers["basis"])  # fmt: skip
    assert mean_meta == all_meta == basis_meta
    assert set(mean) | set(bases) == set(every) and not set(mean) & set(bases)
    for name, array in {**mean, **bases}.items():
        assert array.dtype == every[name].dtype
        np.testing.assert_array_equal(array, every[name])


def test_model_mean_answer_names_a_bad_file(served):
    api = Api(served)
    response = api.handle("GET", "/api/model/data", {"path": "bad/not_a_model.h5",
                                                     "part": "mean"})  # fmt: skip
    assert response.status == 422
    assert b"bad/not_a_model.h5" in response.body and b"not an HDF5 file" in response.body


def test_texture_is_sent_as_its_png_file(served):
    api = Api(served)
    png = served / f"{SCAN}.png"
    for route, data in (("/api/mesh/texture", {"path": f"{SCAN}.obj"}),
                        ("/api/scan/texture", {"id": SCAN})):  # fmt: skip
        response = api.handle("GET", route, data)
        assert response.status == 200, (route, response.body)
        assert response.content_type == "image/png"
        assert response.body == png.read_bytes()  # as it is: no decode, no encode


def _mesh_with_texture_file(path, image: Image.Image, **save) -> TexturedMesh:
    if save.get("pnginfo") == "gAMA":
        save["pnginfo"] = PngInfo()
        save["pnginfo"].add(b"gAMA", struct.pack(">I", 80000))  # gamma 0.8
    image.save(path, **save)
    with Image.open(path) as saved:
        pixels = np.asarray(saved.convert("RGB"))
    mesh = TexturedMesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]],
                        uv=[[0, 0], [1, 0], [0, 1]])  # fmt: skip
    return replace(mesh, texture=pixels, texture_path=path)


@pytest.mark.parametrize(
    ("name", "mode", "save", "as_is"),
    [
        ("rgb.png", "RGB", {}, True),
        ("grey.png", "L", {}, True),
        ("photo.jpg", "RGB", {"quality": 90}, True),
        ("alpha.png", "RGBA", {}, False),  # a browser keeps alpha; read_image drops it
        ("gamma.png", "RGB", {"pnginfo": "gAMA"}, False),  # a browser applies gAMA
        ("icc.png", "RGB", {"icc_profile": b"\0" * 128}, False),  # and colour profiles
        ("turned.jpg", "RGB", {"exif": b"Exif\0\0II*\0\x08\0\0\0\x01\0\x12\x01\x03\0"
                                       b"\x01\0\0\0\x06\0\0\0\0\0\0\0"}, False),  # EXIF turn
        ("image.bmp", "RGB", {}, False),
    ],
)
def test_texture_body_sends_only_files_a_browser_decodes_as_read_image(
    tmp_path, name, mode, save, as_is
):
    rng = np.random.default_rng(3)
    channels = {"RGB": 3, "L": 1, "RGBA": 4}[mode]
    values = rng.integers(0, 256, size=(12, 16, channels), dtype=np.uint8)
    image = Image.fromarray(values[..., 0] if channels == 1 else values, mode)
    mesh = _mesh_with_texture_file(tmp_path / name, image, **save)
    kind, body = texture_body(mesh)
    if as_is:
        assert body == (tmp_path / name).read_bytes()
        assert kind == ("image/jpeg" if name.endswith(".jpg") else "image/png")
    else:
        assert kind == "image/png" and body != (tmp_path / name).read_bytes()
        decoded = np.asarray(Image.open(io.BytesIO(body)))
        np.testing.assert_array_equal(decoded, mesh.texture)  # the pixels the mesh was read with
    if as_is and kind == "image/png":
        np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(body)).convert("RGB")),
                                      mesh.texture)  # fmt: skip


def test_texture_body_re_encodes_a_texture_of_another_size_or_without_file(tmp_path):
    mesh = _mesh_with_texture_file(tmp_path / "t.png", Image.new("RGB", (8, 6), (200, 10, 10)))
    smaller = replace(mesh, texture=mesh.texture[:4])  # not the file's pixels any more
    kind, body = texture_body(smaller)
    assert kind == "image/png" and np.asarray(Image.open(io.BytesIO(body))).shape == (4, 8, 3)
    kind, body = texture_body(replace(mesh, texture_path=None))
    assert kind == "image/png" and body != (tmp_path / "t.png").read_bytes()
    with pytest.raises(ValueError, match="no texture"):
        texture_body(replace(mesh, texture=None))

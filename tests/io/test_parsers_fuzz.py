"""Property tests: every mesh parser raises only FormatError on bad bytes, never crashes.

Random byte strings, random truncations of valid files and random byte flips in them
are read with :func:`~morphable.io.read_mesh`: it must return a mesh or raise
:class:`~morphable.errors.FormatError` (no IndexError, UnicodeDecodeError, struct.error,
numpy errors or hangs).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io import read_mesh, write_mesh

FORMATS = ("obj", "ply", "wrl", "off", "stl")
FUZZ = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _mesh() -> TexturedMesh:
    """A small textured grid (25 vertices, 32 triangles) with per-corner UVs."""
    u, v = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5))
    points = np.column_stack([u.ravel() * 40, v.ravel() * 50, np.sin(u.ravel()) * 5])
    quads = [
        (r * 5 + c, r * 5 + c + 1, r * 5 + c + 6, r * 5 + c + 5) for r in range(4) for c in range(4)
    ]
    triangles = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    uv = np.column_stack([u.ravel(), v.ravel()])
    texture = np.arange(8 * 8 * 3, dtype=np.uint8).reshape(8, 8, 3)
    return TexturedMesh(points, triangles, uv=uv, triangles_uv=triangles, texture=texture)


_VALID: dict[str, dict[str, bytes]] = {}


def _valid_files(suffix: str) -> dict[str, bytes]:
    """``mesh.<suffix>`` and the files beside it (material library, texture image)."""
    if suffix not in _VALID:
        with tempfile.TemporaryDirectory() as folder:
            write_mesh(Path(folder) / f"mesh.{suffix}", _mesh())
            _VALID[suffix] = {p.name: p.read_bytes() for p in Path(folder).iterdir()}
    return _VALID[suffix]


def _valid_bytes(suffix: str) -> bytes:
    return _valid_files(suffix)[f"mesh.{suffix}"]


def _read(suffix: str, data: bytes) -> TexturedMesh | None:
    """Read ``data`` as ``mesh.<suffix>`` (sidecar files beside it): a mesh or None."""
    with tempfile.TemporaryDirectory() as folder:
        for name, content in _valid_files(suffix).items():
            (Path(folder) / name).write_bytes(content)
        path = Path(folder) / f"mesh.{suffix}"
        path.write_bytes(data)
        try:
            mesh = read_mesh(path)
        except FormatError as error:
            assert str(path.parent) in str(error)  # the message names the file
            return None
        assert isinstance(mesh, TexturedMesh)
        return mesh


@pytest.mark.parametrize("suffix", FORMATS)
def test_valid_file_reads(suffix):
    mesh = _read(suffix, _valid_bytes(suffix))
    assert mesh is not None and len(mesh.triangles) == 32


@pytest.mark.parametrize("suffix", FORMATS)
@FUZZ
@given(data=st.binary(max_size=2048))
def test_random_bytes_raise_only_format_error(suffix, data):
    _read(suffix, data)


@pytest.mark.parametrize("suffix", FORMATS)
@FUZZ
@given(fraction=st.floats(0.0, 1.0, exclude_max=True))
def test_truncations_raise_only_format_error(suffix, fraction):
    data = _valid_bytes(suffix)
    _read(suffix, data[: int(fraction * len(data))])


@pytest.mark.parametrize("suffix", FORMATS)
@FUZZ
@given(
    flips=st.lists(
        st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 255)),
        min_size=1,
        max_size=8,
    )
)
def test_corrupted_bytes_raise_only_format_error(suffix, flips):
    data = bytearray(_valid_bytes(suffix))
    for where, value in flips:
        data[int(where * len(data))] = value
    _read(suffix, bytes(data))


@pytest.mark.parametrize("suffix", ("obj", "ply", "wrl", "off"))
@FUZZ
@given(
    text=st.text(alphabet=st.sampled_from(list("0123456789 .-+eE/\nvfntNaInf{}[]#,")), max_size=400)
)
def test_numeric_noise_raises_only_format_error(suffix, text):
    # plausible tokens after a valid header exercise the number parsers, not the magic check
    header = _valid_bytes(suffix)[:64]
    _read(suffix, header + text.encode())

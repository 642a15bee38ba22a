"""One list of mesh formats: every registered suffix is a scan to the dataset and a mesh to serve.

Adding a format is one entry in :mod:`morphable.io.formats`: a suffix that discovery
or the viewer did not know would be silently invisible.
"""

from __future__ import annotations

import json
from types import MappingProxyType

import pytest

from morphable.dataset import find_scans
from morphable.errors import FormatError
from morphable.io import formats
from morphable.io.formats import MESH_FORMATS, MeshFormat, mesh_formats
from morphable.serve.api import Api


def _unreadable(path, **options):
    """The reader of the added format: every file of it is malformed."""
    raise FormatError(path, "not an .xyz mesh")


def _folder(root, suffixes):
    """One empty scan file per suffix, each in its own BU-4DFE subject folder."""
    for i, suffix in enumerate(suffixes):
        path = root / f"S{i:03d}" / "Happy" / f"000{suffix}"
        path.parent.mkdir(parents=True)
        path.write_bytes(b"")
    return {root / f"S{i:03d}/Happy/000{s}" for i, s in enumerate(suffixes)}


def _listed(api):
    answer = api.handle("GET", "/api/meshes", {})
    assert answer.status == 200
    return {row["path"] for row in json.loads(answer.body)["meshes"]}


def _check(tmp_path, suffixes):
    files = _folder(tmp_path, suffixes) | _folder(tmp_path / "upper", [s.upper() for s in suffixes])
    names = {path.relative_to(tmp_path).as_posix() for path in files}
    dataset = find_scans(tmp_path)
    assert {s.path.relative_to(tmp_path).as_posix() for s in dataset} == names
    api = Api(tmp_path)
    assert _listed(api) == names
    scans = json.loads(api.handle("GET", "/api/scans", {}).body)["scans"]
    assert {row["id"] for row in scans} == {s.id for s in dataset}
    for name in names:  # the viewer takes each as a mesh (the empty file is then unreadable)
        answer = api.handle("GET", "/api/mesh/data", {"path": name})
        assert answer.status == 422, (name, answer.body)


def test_every_registered_suffix_is_discovered_and_listed(tmp_path):
    _check(tmp_path, mesh_formats())


def test_a_format_added_to_the_registry_is_discovered_and_listed(tmp_path, monkeypatch):
    entry = MeshFormat(".xyz", "points, one per line", f"{__name__}:_unreadable")
    monkeypatch.setattr(formats, "MESH_FORMATS", MappingProxyType({**MESH_FORMATS, ".xyz": entry}))
    _check(tmp_path, mesh_formats())
    assert ".xyz" in mesh_formats()


def test_a_suffix_outside_the_registry_is_not_a_mesh(tmp_path):
    _folder(tmp_path, [".obj", ".xyz"])
    assert [s.id for s in find_scans(tmp_path)] == ["S000/Happy/000"]
    api = Api(tmp_path)
    assert _listed(api) == {"S000/Happy/000.obj"}
    answer = api.handle("GET", "/api/mesh/data", {"path": "S001/Happy/000.xyz"})
    assert answer.status == 400
    assert json.loads(answer.body)["error"] == (
        f"S001/Happy/000.xyz: not a mesh file ({', '.join(mesh_formats())})"
    )


@pytest.mark.parametrize("suffix", [".png", ".pts", ".h5"])
def test_images_landmarks_and_models_are_not_meshes(tmp_path, suffix):
    _folder(tmp_path, [".obj", suffix])
    assert _listed(Api(tmp_path)) == {"S000/Happy/000.obj"}

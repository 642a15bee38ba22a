"""Discovery finds scans by the mesh format registry (:mod:`morphable.io.formats`)."""

from __future__ import annotations

from types import MappingProxyType

import pytest

from morphable.dataset import find_scans
from morphable.dataset.discovery import sibling_image
from morphable.errors import DatasetError
from morphable.io import formats
from morphable.io.formats import MESH_FORMATS, MeshFormat, mesh_formats


def test_an_empty_folder_names_the_registered_formats(tmp_path):
    (tmp_path / "notes.txt").write_text("no meshes\n")
    with pytest.raises(DatasetError) as info:
        find_scans(tmp_path)
    assert str(info.value) == f"{tmp_path}: no mesh files ({', '.join(mesh_formats())}) found"


def test_discovery_reads_the_registry_when_it_runs(tmp_path, monkeypatch):
    (tmp_path / "F001" / "Happy").mkdir(parents=True)
    (tmp_path / "F001" / "Happy" / "000.xyz").write_bytes(b"")
    with pytest.raises(DatasetError):
        find_scans(tmp_path)
    entry = MeshFormat(".xyz", "points", "numpy:loadtxt")
    monkeypatch.setattr(formats, "MESH_FORMATS", MappingProxyType({**MESH_FORMATS, ".xyz": entry}))
    dataset = find_scans(tmp_path)
    assert [s.id for s in dataset] == ["F001/Happy/000"] and dataset.layout == "bu4dfe"


def test_the_sibling_image_is_found_by_stem_and_suffix_order(tmp_path):
    mesh = tmp_path / "000.wrl"
    assert sibling_image(mesh) is None
    (tmp_path / "000.JPG").write_bytes(b"")
    assert sibling_image(mesh) == tmp_path / "000.JPG"
    (tmp_path / "000.bmp").write_bytes(b"")  # .bmp is tried before .jpg
    assert sibling_image(mesh) == tmp_path / "000.bmp"
    (tmp_path / "X_F2D.png").write_bytes(b"")
    assert sibling_image(mesh, "X_F2D") == tmp_path / "X_F2D.png"

import pytest

from morphable.dataset import find_scans
from morphable.errors import DatasetError


def _touch(root, *relative):
    for rel in relative:
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"")


def test_bu4dfe_layout(tmp_path):
    _touch(
        tmp_path,
        "F001/Happy/000.wrl",
        "F001/Happy/000.bmp",
        "F001/Happy/001.wrl",
        "M002/Sad/000.wrl",
        "M002/Sad/000.gt.ply",
        "M002/Sad/.hidden.wrl",
    )
    dataset = find_scans(tmp_path)
    assert dataset.layout == "bu4dfe"
    assert [s.id for s in dataset] == ["F001/Happy/000", "F001/Happy/001", "M002/Sad/000"]
    first = dataset["F001/Happy/000"]
    assert (first.subject, first.emotion) == ("F001", "happy")
    assert first.texture_path == tmp_path / "F001/Happy/000.bmp"
    assert dataset["F001/Happy/001"].texture_path is None
    assert dataset.subjects == ("F001", "M002")
    assert dataset.emotions == ("happy", "sad")


def test_bu3dfe_layout(tmp_path):
    _touch(
        tmp_path,
        "F0001/F0001_HA01WH_F3D.wrl",
        "F0001/F0001_HA01WH_F2D.bmp",
        "F0001/F0001_NE00WH_F3D.wrl",
        "M0002/M0002_SU04AE_F3D.wrl",
    )
    dataset = find_scans(tmp_path)
    assert dataset.layout == "bu3dfe"
    happy = dataset["F0001/F0001_HA01WH_F3D"]
    assert (happy.subject, happy.emotion, happy.extra["intensity"]) == ("F0001", "happy", "01")
    assert happy.texture_path.name == "F0001_HA01WH_F2D.bmp"
    assert dataset["F0001/F0001_NE00WH_F3D"].emotion == "neutral"
    assert dataset["M0002/M0002_SU04AE_F3D"].extra["ethnicity"] == "AE"


def test_manifest_layout_with_extra_columns(tmp_path):
    _touch(tmp_path, "a/x.obj", "b/y.ply")
    (tmp_path / "manifest.csv").write_text(
        "path,subject,emotion,session\na/x.obj,s1,Happy,1\nb/y.ply,s2,NE,2\n"
    )
    dataset = find_scans(tmp_path)
    assert dataset.layout == "manifest"
    assert [(s.id, s.subject, s.emotion, s.extra["session"]) for s in dataset] == [
        ("a/x", "s1", "happy", "1"),
        ("b/y", "s2", "neutral", "2"),
    ]


@pytest.mark.parametrize(
    ("manifest", "message"),
    [
        ("path,subject\na/x.obj,s1\n", "lacks column"),
        ("path,subject,emotion\nmissing.obj,s1,happy\n", "manifest.csv:2: scan file not found"),
        ("path,subject,emotion\na/x.obj,s1,happy\na/x.obj,s1,sad\n", "listed twice"),
        ("path,subject,emotion\n", "no rows"),
    ],
)
def test_bad_manifest_is_named(tmp_path, manifest, message):
    _touch(tmp_path, "a/x.obj")
    (tmp_path / "manifest.csv").write_text(manifest)
    with pytest.raises(DatasetError, match=message):
        find_scans(tmp_path)


def test_plain_folder_and_errors(tmp_path):
    _touch(tmp_path, "scan1.obj", "alice/scan2.ply")
    dataset = find_scans(tmp_path)
    assert dataset.layout == "folder"
    assert [(s.id, s.subject, s.emotion) for s in dataset] == [
        ("alice/scan2", "alice", "unknown"),
        ("scan1", "scan1", "unknown"),
    ]
    with pytest.raises(DatasetError, match="nowhere: not a folder"):
        find_scans(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no mesh files"):
        find_scans(tmp_path / "empty")


def test_select(tmp_path):
    _touch(tmp_path, "F001/Happy/000.obj", "F001/Sad/000.obj", "F002/Sad/000.obj")
    dataset = find_scans(tmp_path)
    assert len(dataset.select(emotions={"sad"})) == 2
    assert len(dataset.select(subjects={"F001"}, emotions={"sad"})) == 1


def test_meshes_missing_from_the_manifest_are_found_with_a_warning(tmp_path):
    """Issue 18: meshes not listed in manifest.csv were ignored without a word."""
    _touch(tmp_path, "a/x.obj", "F001/Happy/000.obj", "c/z.ply")
    (tmp_path / "manifest.csv").write_text("path,subject,emotion\na/x.obj,s1,happy\n")
    dataset = find_scans(tmp_path)
    assert [s.id for s in dataset] == ["F001/Happy/000", "a/x", "c/z"]
    assert dataset["a/x"].subject == "s1"
    assert (dataset["F001/Happy/000"].subject, dataset["F001/Happy/000"].emotion) == (
        "F001",
        "happy",
    )
    (warning,) = dataset.warnings
    assert "2 mesh file(s) not listed" in warning and "c/z" in warning
    assert dataset.select(subjects=("s1",)).warnings == dataset.warnings


def test_a_complete_manifest_gives_no_warning(tmp_path):
    _touch(tmp_path, "a/x.obj")
    (tmp_path / "manifest.csv").write_text("path,subject,emotion\na/x.obj,s1,happy\n")
    assert find_scans(tmp_path).warnings == ()

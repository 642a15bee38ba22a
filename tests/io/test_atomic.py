import pytest

from morphable.io.atomic import atomic_write


def test_failed_write_leaves_nothing_and_keeps_old_file(tmp_path):
    target = tmp_path / "model.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(target, "w") as handle:
        handle.write("half")
        raise RuntimeError("disk died")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.txt"]


def test_creates_parent_folders(tmp_path):
    target = tmp_path / "a" / "b" / "c.bin"
    with atomic_write(target) as handle:
        handle.write(b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"

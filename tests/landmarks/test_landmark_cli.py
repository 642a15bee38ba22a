"""`morphable landmark` and `morphable info` on folders where nothing can be done."""

from __future__ import annotations

import subprocess
import sys


def _run(*args):
    return subprocess.run(
        [sys.executable, "-m", "morphable", *map(str, args)],
        capture_output=True,
        timeout=300,
    )


def test_landmark_on_junk_exits_1_printing_each_failure_once(tmp_path):
    """Issue 20: 'landmarked 0 of 4' with exit code 0, failures printed twice, raw bytes."""
    rng = __import__("numpy").random.default_rng(0)
    for name in ("a.obj", "b.ply", "c.wrl", "d.stl"):
        (tmp_path / name).write_bytes(bytes(rng.integers(0, 256, 300, dtype="uint8")))
    done = _run("landmark", tmp_path)
    assert done.returncode == 1
    out, err = done.stdout.decode(), done.stderr.decode()
    assert "landmarked 0 of 4" in out
    for stem in "abcd":
        assert (out + err).count(f"failed {stem}:") == 1
        assert f"review {stem}:" not in out
    text = (out + err).replace("━", "").replace("…", "")
    assert text.isascii()
    assert "no scan could be landmarked" in err
    assert (tmp_path / "landmarks_qa.csv").is_file()


def test_info_with_no_readable_scan_exits_1(tmp_path):
    """Issue 20: `info` exited 0 with no readable scan."""
    (tmp_path / "a.obj").write_text("v 0 0 0\nf 1 2 3\n")
    done = _run("info", tmp_path)
    assert done.returncode == 1
    assert "could not be read" in (done.stdout + done.stderr).decode()

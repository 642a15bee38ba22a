"""kill -9 in the middle of a cached run, re-run: the outputs equal an uninterrupted run's."""

import signal
import subprocess
import sys
import time

import pytest

from morphable.dataset import find_scans
from morphable.synth import synthesise_dataset, write_truth_landmarks


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("resume")
    data = root / "scans"
    synthesise_dataset(data, subjects=3, emotions=("neutral", "happy"), seed=5)
    write_truth_landmarks(find_scans(data), root / "truth")
    return root, data


def _command(root, data, out, cache):
    return [
        sys.executable,
        "-m",
        "morphable",
        "correspond",
        str(data),
        "-o",
        str(out),
        "--landmarks",
        str(root / "truth"),
        "--landmark-suffix",
        ".csv",
        "--grid-step",
        "3",
        "--texture-size",
        "64",
        "--cache",
        str(cache),
    ]


def _files(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_killed_run_resumes_to_identical_outputs(dataset, tmp_path):
    root, data = dataset
    subprocess.run(
        _command(root, data, tmp_path / "whole", tmp_path / "cache1"),
        check=True,
        capture_output=True,
        timeout=600,
    )

    cache = tmp_path / "cache2"
    victim = subprocess.Popen(
        _command(root, data, tmp_path / "resumed", cache),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and victim.poll() is None:
        if len(list(cache.rglob("*.npz"))) >= 2:  # some, not all, registrations cached
            victim.send_signal(signal.SIGKILL)
            break
        time.sleep(0.02)
    victim.wait(timeout=60)
    killed = victim.returncode == -signal.SIGKILL
    cached_before = len(list(cache.rglob("*.npz")))

    subprocess.run(
        _command(root, data, tmp_path / "resumed", cache),
        check=True,
        capture_output=True,
        timeout=600,
    )
    assert killed, "the run finished before it could be killed"
    assert 0 < cached_before < 6
    whole, resumed = _files(tmp_path / "whole"), _files(tmp_path / "resumed")
    assert whole.keys() == resumed.keys()
    different = [str(k) for k in whole if whole[k] != resumed[k]]
    assert not different, different
    assert not list((tmp_path / "resumed").rglob("*.part"))  # no half-written file left

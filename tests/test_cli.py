import subprocess
import sys

import pytest

COMMANDS = [
    "info",
    "synth",
    "demo",
    "landmark",
    "correspond",
    "evaluate",
    "evaluate correspondence",
    "fit",
    "evaluate fit",
]


def _run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "morphable", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


@pytest.mark.parametrize("command", COMMANDS)
def test_every_subcommand_has_help(command):
    result = _run(*command.split(), "--help")
    assert result.returncode == 0, result.stderr
    assert "Usage" in result.stdout


def test_failure_is_one_line_with_exit_code_1(tmp_path):
    result = _run("info", str(tmp_path / "nowhere"))
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert lines == [f"morphable: error: {tmp_path / 'nowhere'}: not a folder"]
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["synth", "{tmp}/s", "--subjects", "1", "--format", "fbx"], "--format must be obj"),
        (["synth", "{tmp}/s", "--subjects", "1", "--emotions", "joy"], "unknown emotion 'joy'"),
        (["correspond", "{tmp}", "-o", "{tmp}/o", "--warp", "spline"], "--warp must be tps or pwa"),
        (["build", "{tmp}", "-o", "{tmp}/o", "--group-by", "age"], "--group-by must be emotion"),
        (["landmark", "{tmp}", "--scheme", "70"], "--scheme must be 68 or 112"),
    ],
)
def test_bad_option_values_are_one_line_errors(tmp_path, args, message):
    result = _run(*(a.format(tmp=tmp_path) for a in args))
    assert result.returncode == 1
    assert message in result.stderr
    assert "Traceback" not in result.stderr

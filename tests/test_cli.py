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

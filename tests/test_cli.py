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


def test_build_passes_its_model_options_to_build_dataset(tmp_path, monkeypatch):
    """--components, --dtype, --plain-pca and --no-cache reach build_dataset unchanged."""
    from typer.testing import CliRunner

    import morphable.model.build as build_module
    from morphable.cli import app

    seen = {}

    def fake_build(dataset, out, **kwargs):
        seen.update(kwargs)
        raise SystemExit(0)  # the options are what this test checks, not the build

    monkeypatch.setattr(build_module, "build_dataset", fake_build)
    base = ["build", str(tmp_path), "-o", str(tmp_path / "o")]
    options = ["--components", "7", "--dtype", "float32", "--plain-pca", "--no-cache"]
    assert CliRunner().invoke(app, base + options).exit_code == 0
    assert seen["n_components"] == 7
    assert seen["dtype"] == "float32"
    assert seen["tangent"] is False
    assert seen["cache"] is None
    seen.clear()
    assert CliRunner().invoke(app, [*base, "--components", "0"]).exit_code != 0
    assert seen == {}


def test_refine_and_subject_flow_reach_the_correspondence_config(tmp_path, monkeypatch):
    """--refine nicp turns the subject flow and the landmark prior on unless --no-subject-flow
    and --no-landmark-prior say otherwise."""
    from typer.testing import CliRunner

    import morphable.model.build as build_module
    from morphable.cli import app

    seen = {}

    def fake_build(dataset, out, **kwargs):
        seen.update(kwargs)
        raise SystemExit(0)

    monkeypatch.setattr(build_module, "build_dataset", fake_build)
    base = ["build", str(tmp_path), "-o", str(tmp_path / "o"), "--refine", "nicp"]
    assert CliRunner().invoke(app, base).exit_code == 0
    config = seen["correspond_config"]
    assert config.refine == "nicp" and config.subject_flow is True
    assert CliRunner().invoke(app, [*base, "--no-subject-flow"]).exit_code == 0
    assert seen["correspond_config"].subject_flow is False
    assert seen["correspond_config"].landmark_prior is not None
    assert CliRunner().invoke(app, [*base, "--no-landmark-prior"]).exit_code == 0
    assert seen["correspond_config"].landmark_prior is None

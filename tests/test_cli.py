import os
import shutil
import subprocess
import sys
import time

import numpy as np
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

    import morphable.pipeline.build as build_module
    from morphable.cli import app
    from morphable.model.build import BuildConfig

    seen = {}

    def fake_build(dataset, out, config, **kwargs):
        seen.update(kwargs, config=config)
        raise SystemExit(0)  # the options are what this test checks, not the build

    monkeypatch.setattr(build_module, "build_dataset", fake_build)
    base = ["build", str(tmp_path), "-o", str(tmp_path / "o")]
    assert CliRunner().invoke(app, base).exit_code == 0
    assert seen["config"] == BuildConfig() and seen["cache"] == tmp_path / "o" / "cache"
    options = ["--components", "7", "--dtype", "float32", "--plain-pca", "--no-cache"]
    assert CliRunner().invoke(app, base + options).exit_code == 0
    assert seen["config"] == BuildConfig(n_components=7, dtype="float32", tangent=False)
    assert seen["cache"] is None
    assert CliRunner().invoke(app, [*base, "--cache", str(tmp_path / "c")]).exit_code == 0
    assert seen["cache"] == tmp_path / "c"
    assert CliRunner().invoke(app, [*base, "--mask-margin", "4"]).exit_code == 0
    assert seen["correspond_config"].mask_margin == 4.0
    seen.clear()
    assert CliRunner().invoke(app, [*base, "--components", "0"]).exit_code != 0
    assert seen == {}


def test_refine_and_subject_flow_reach_the_correspondence_config(tmp_path, monkeypatch):
    """--refine nicp turns the subject flow and the landmark prior on unless --no-subject-flow
    and --no-landmark-prior say otherwise."""
    from typer.testing import CliRunner

    import morphable.pipeline.build as build_module
    from morphable.cli import app

    seen = {}

    def fake_build(dataset, out, config, **kwargs):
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


# --- issue 20: a CLI with no dead ends --------------------------------------------------

HELP_COMMANDS = [
    [],
    ["build"],
    ["correspond"],
    ["demo"],
    ["export"],
    ["report"],
    ["serve"],
    ["fit"],
    ["evaluate"],
    ["evaluate", "correspondence"],
    ["evaluate", "fit"],
]


def _main(capsys, *args):
    """Run ``morphable ARGS`` in this process: (exit code, stdout, stderr)."""
    from morphable.cli import main

    try:
        main(list(args))
        code = 0
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else 1
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize("args", HELP_COMMANDS, ids=lambda a: " ".join(a) or "morphable")
def test_help_shows_no_bool_metavar(capsys, args):
    code, out, _ = _main(capsys, *args, "--help")
    assert code == 0
    assert "<bool>" not in out
    assert "--help" in out


@pytest.mark.parametrize(
    "args", [[], ["build"], ["export"], ["report"], ["evaluate"]], ids=lambda a: " ".join(a)
)
def test_help_has_examples(capsys, args):
    code, out, _ = _main(capsys, *args, "--help")
    assert code == 0 and "Examples" in out
    assert "morphable " + (args[0] if args else "demo") in out


def test_docstring_paragraphs_are_reflowed_not_broken_mid_sentence(capsys):
    _, out, _ = _main(capsys, "demo", "--help")
    text = " ".join(out.split())
    assert "the built-in procedural head, landmarks them with dlib" in text
    # each option has a description
    for option, words in (("--subjects", "Synthetic subjects"), ("--seed", "Random seed")):
        line = next(line for line in out.splitlines() if option in line)
        assert words in line, line


def test_version(capsys):
    from morphable import __version__

    code, out, _ = _main(capsys, "--version")
    assert code == 0 and out.strip() == f"morphable {__version__}"


def test_stage_progress_labels_each_stage_with_what_it_counts(monkeypatch):
    """build's bar counts scans per stage (and models for the model stages), one row each."""
    import io

    from rich.console import Console

    import morphable.cli as cli

    buffer = io.StringIO()
    monkeypatch.setattr(cli, "_err", Console(file=buffer, width=120))
    with cli._stage_progress() as update:
        for done in range(1, 10):
            update("registration", done, 9)
        for done in range(1, 4):
            update("models", done, 3)
    text = buffer.getvalue()
    assert "registering" in text and "9/9 scans" in text
    assert "building models" in text and "3/3 models" in text


def test_a_cached_rerun_reports_its_hits(tmp_path, capsys):
    """Hits are counted from the cache folder: entries a run touched but did not write."""
    from morphable.cli import _cache_report
    from morphable.pipeline.cache import NpzStore, digest

    store = NpzStore(tmp_path / "cache")
    for scan in range(3):  # a first run
        store.save(digest("scan", scan), {"x": np.arange(3)})
        old = time.time_ns() - 10**10
        os.utime(store.path(digest("scan", scan)), ns=(old, old))
    with _cache_report(tmp_path / "cache"):  # the re-run: 3 hits, one new scan
        assert all(store.load(digest("scan", s)) is not None for s in range(3))
        assert store.load(digest("scan", 99)) is None
        store.save(digest("scan", 99), {"x": np.arange(2)})
    assert "3 result(s) reused, 1 computed and stored" in capsys.readouterr().out


def test_evaluate_fit_on_a_folder_without_photos_is_a_one_line_error(tmp_path, capsys):
    from morphable.model import build_model
    from morphable.model.h5 import write_model_h5

    rng = np.random.default_rng(0)
    model = tmp_path / "m.h5"
    write_model_h5(model, build_model(rng.normal(size=(5, 4, 3)), None, [[0, 1, 2]]))
    code, _, err = _main(capsys, "evaluate", "fit", str(tmp_path), "--model", str(model))
    assert code == 1
    assert "no synthetic photographs" in err and "Traceback" not in err


def _busy_port(host: str):
    import socket

    busy = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    busy.bind((host, 0))
    busy.listen(1)
    return busy, busy.getsockname()[1]


def test_serve_on_a_busy_port_names_the_port(tmp_path, capsys):
    busy, port = _busy_port("127.0.0.1")
    with busy:
        code, _, err = _main(capsys, "serve", str(tmp_path), "--port", str(port))
    assert code == 1
    assert f"port {port} on 127.0.0.1 is already in use" in err
    assert "--port 0" in err and "Traceback" not in err
    assert "warning" not in err  # loopback: no exposure warning


def test_serve_on_every_interface_warns(tmp_path, capsys):
    busy, port = _busy_port("0.0.0.0")  # busy, so the server never starts
    with busy:
        code, _, err = _main(
            capsys, "serve", str(tmp_path), "--host", "0.0.0.0", "--port", str(port)
        )
    assert code == 1
    assert "warning: --host 0.0.0.0" in " ".join(err.split())


def _tiny_model(path, *, colour=True):
    from morphable.model import build_model
    from morphable.model.h5 import write_model_h5

    rng = np.random.default_rng(1)
    shapes = rng.normal(size=(6, 5, 3)) * 3
    colours = rng.uniform(0.2, 0.8, size=(6, 5, 3)) if colour else None
    write_model_h5(path, build_model(shapes, colours, [[0, 1, 2], [1, 2, 3], [2, 3, 4]]))
    return path


def test_export_reaches_the_lsfm_and_ply_writers(tmp_path, capsys):
    from scipy.io import loadmat

    from morphable.io import read_mesh
    from morphable.model.h5 import read_model_h5

    model_path = _tiny_model(tmp_path / "m.h5")
    model = read_model_h5(model_path)
    code, out, err = _main(capsys, "export", str(model_path), "--format", "lsfm")
    assert code == 0, err
    shape = loadmat(tmp_path / "m_lsfm.mat")
    np.testing.assert_allclose(shape["mean"].ravel(), model.shape.mean, rtol=1e-6)
    colour = loadmat(tmp_path / "m_lsfm_colour.mat")
    np.testing.assert_allclose(colour["mean"].ravel(), model.colour.mean, rtol=1e-6)
    assert str(tmp_path / "m_lsfm_colour.mat") in out
    code, out, err = _main(
        capsys,
        "export",
        str(model_path),
        "--format",
        "ply",
        "-o",
        str(tmp_path / "faces"),
        "--components",
        "1",
    )
    assert code == 0, err
    names = sorted(p.name for p in (tmp_path / "faces").iterdir())
    assert "mean.ply" in names and "shape_pc01_plus3sd.ply" in names
    assert read_mesh(tmp_path / "faces" / "mean.ply").n_points == model.n_points


def test_export_eos(tmp_path, capsys):
    pytest.importorskip("eos")
    model_path = _tiny_model(tmp_path / "m.h5")
    code, _, err = _main(
        capsys, "export", str(model_path), "--format", "eos", "-o", str(tmp_path / "out.bin")
    )
    assert code == 0, err
    import eos

    loaded = eos.morphablemodel.load_model(str(tmp_path / "out.bin"))
    assert loaded.get_shape_model().get_mean().shape[0] == 15


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--format", "fbx"], "--format must be eos, lsfm or ply"),
        (["--format", "lsfm", "-o", "{tmp}"], "is a folder"),
    ],
)
def test_export_errors_are_one_line(tmp_path, capsys, extra, message):
    model_path = _tiny_model(tmp_path / "m.h5")
    args = [a.format(tmp=tmp_path) for a in extra]
    code, _, err = _main(capsys, "export", str(model_path), *args)
    assert code == 1 and message in err and "Traceback" not in err


def test_export_of_a_missing_model_fails(tmp_path, capsys):
    code, _, err = _main(capsys, "export", str(tmp_path / "none.h5"), "--format", "lsfm")
    assert code == 1 and "none.h5" in err
    assert not list(tmp_path.iterdir())  # nothing produced


def test_demo_verdict_states_the_expectation():
    from morphable.cli import DEMO_EXPECTED_MM, _demo_verdict

    good = _demo_verdict(DEMO_EXPECTED_MM * 0.9)
    bad = _demo_verdict(DEMO_EXPECTED_MM * 1.5)
    assert good.startswith("good") and f"{DEMO_EXPECTED_MM:.1f} mm" in good
    assert bad.startswith("worse than expected") and f"{DEMO_EXPECTED_MM:.1f} mm" in bad


def _make(target: str) -> str:
    from pathlib import Path

    if shutil.which("make") is None:
        pytest.skip("make not installed")
    root = Path(__file__).resolve().parents[1]
    result = subprocess.run(
        ["make", "-n", "-B", target], cwd=root, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_make_demo_installs_the_package_alone_and_make_test_the_extras():
    demo = _make("demo")
    installs = [line for line in demo.splitlines() if "pip install" in line and "-e" in line]
    assert installs and all("[" not in line for line in installs), installs
    assert "morphable demo" in demo
    test = _make("test")
    assert "-e '.[test" in test and "pytest" in test
    # `make test` first then `make demo`: the demo's stamp is made on the way
    assert "touch .venv/.installed\n" in test


def test_build_shows_one_bar_per_stage_counting_scans(tmp_path, monkeypatch, capsys):
    """The bar read "building 4/4" at the end (models, after scans); now each stage has its
    own row and unit."""
    from types import SimpleNamespace

    import morphable.pipeline.build as build_module

    def fake_build(dataset, out, config, *, progress, **kwargs):
        for done in range(1, 10):
            progress("registration", done, 9)
        for done in range(1, 5):
            progress("models", done, 4)
        return SimpleNamespace(
            n_faces=9,
            models={"mixed": out / "model.h5"},
            groups={},
            skipped={},
            expression_model=None,
        )

    monkeypatch.setattr(build_module, "build_dataset", fake_build)
    code, out, err = _main(capsys, "build", str(tmp_path), "-o", str(tmp_path / "o"), "--no-cache")
    assert code == 0, err
    assert "registering" in err and "9/9 scans" in err
    assert "building models" in err and "4/4 models" in err
    assert "model from 9 faces" in out


def test_report_with_truth_needs_a_build(tmp_path, capsys):
    code, _, err = _main(capsys, "report", str(tmp_path), "--truth", str(tmp_path))
    assert code == 1 and "build.json: not found" in err and "Traceback" not in err


def test_config_file_sets_the_stage_configs_and_flags_override_it(tmp_path, monkeypatch):
    """--config FILE.toml fills CorrespondConfig and BuildConfig field by field; an option
    given on the command line wins; a key that is no field is a one-line error."""
    from typer.testing import CliRunner

    import morphable.pipeline.build as build_module
    import morphable.pipeline.correspond as correspond_module
    from morphable.cli import app
    from morphable.correspond.landmark_prior import LandmarkPriorConfig
    from morphable.model.build import BuildConfig

    seen = {}

    def fake_build(dataset, out, config, **kwargs):
        seen.update(kwargs, config=config)
        raise SystemExit(0)

    def fake_correspond(dataset, out, config, **kwargs):
        seen.update(kwargs, correspond_config=config)
        raise SystemExit(0)

    monkeypatch.setattr(build_module, "build_dataset", fake_build)
    monkeypatch.setattr(correspond_module, "correspond_dataset", fake_correspond)
    (tmp_path / "scans").mkdir()
    (tmp_path / "scans" / "a.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    toml = tmp_path / "tuned.toml"
    toml.write_text(
        '[correspond]\nwarp = "pwa"\nrefine = "nicp"\nmask_margin = 3.0\n'
        "[correspond.landmark_prior]\nshared_weight = 0.3\n"
        '[build]\ngroup_by = "subject"\nn_components = 5\noutlier_fraction = 0.1\n'
    )
    base = ["build", str(tmp_path / "scans"), "-o", str(tmp_path / "o"), "--config", str(toml)]
    result = CliRunner().invoke(app, [*base, "--components", "3", "--warp", "tps"])
    assert result.exit_code == 0, result.output
    assert seen["config"] == BuildConfig(group_by="subject", n_components=3, outlier_fraction=0.1)
    config = seen["correspond_config"]
    assert (config.warp, config.refine, config.mask_margin) == ("tps", "nicp", 3.0)
    assert config.landmark_prior == LandmarkPriorConfig(shared_weight=0.3)
    # --landmark-prior given keeps the file's tuning; --no-landmark-prior turns it off
    assert CliRunner().invoke(app, [*base, "--landmark-prior"]).exit_code == 0
    assert seen["correspond_config"].landmark_prior == LandmarkPriorConfig(shared_weight=0.3)
    assert CliRunner().invoke(app, [*base, "--no-landmark-prior"]).exit_code == 0
    assert seen["correspond_config"].landmark_prior is None
    # the same file drives `correspond` ([build] is read by build only)
    seen.clear()
    args = ["correspond", str(tmp_path / "scans"), "-o", str(tmp_path / "c")]
    args += ["--config", str(toml)]
    assert CliRunner().invoke(app, args).exit_code == 0
    assert seen["correspond_config"].warp == "pwa" and seen["cache"] is None
    # an unknown key, a bad value: one line naming the file, the table and the key
    toml.write_text("[build]\ngroup_bye = \"subject\"\n")
    result = CliRunner().invoke(app, base)
    assert result.exit_code == 1
    assert f"{toml}: [build] unknown key 'group_bye'" in str(result.exception)
    toml.write_text("[build]\noutlier_fraction = 2.0\n")
    result = CliRunner().invoke(app, base)
    assert "[build] outlier_fraction must lie in [0, 1), got 2.0" in str(result.exception)
    toml.write_text('[correspond]\nwarp = "spline"\n')
    result = CliRunner().invoke(app, base)
    assert f"{toml}: [correspond] warp must be one of 'tps', 'pwa'" in str(result.exception)


def test_config_errors_are_one_line(tmp_path):
    toml = tmp_path / "bad.toml"
    toml.write_text("[corespond]\nwarp = 'tps'\n")
    result = _run("correspond", str(tmp_path), "-o", str(tmp_path / "o"), "--config", str(toml))
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert f"morphable: error: {toml}: unknown table [corespond]" in result.stderr

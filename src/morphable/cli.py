"""The ``morphable`` command line: thin wrappers that parse arguments and call the library.

Every failure caused by input (a bad file, a missing folder) ends the program with exit
code 1 and one line ``morphable: error: <file>: <problem>`` on standard error.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from morphable.errors import MorphableError

#: the top-level help's examples: the whole job, one line per step
_EXAMPLES = """Examples (one step each):
  morphable demo --out demo                    # the whole job, synthetic scans
  morphable info scans/                        # what a folder holds
  morphable landmark scans/                    # landmarks, QA ranking
  morphable build scans/ -o build/             # -> build/model.h5
  morphable report build/                      # -> build/report.html
  morphable export build/model.h5 --format eos # or lsfm (.mat), ply
  morphable serve build/                       # review, explore in a browser"""


def _examples(*lines: str) -> str:
    """A command's help epilog: ``Examples:`` and one indented line per example."""
    return "Examples:\n" + "\n".join(f"  {line}" for line in lines)


app = typer.Typer(
    name="morphable",
    help="Build 3D Morphable Face Models from raw textured face scans.",
    epilog=_EXAMPLES,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
evaluate_app = typer.Typer(
    help="Measure results against ground truth (mm).",
    epilog=_examples(
        "morphable evaluate correspondence build/correspond --truth scans/",
        "morphable evaluate fit photos/ --model build/model.h5",
    ),
    no_args_is_help=True,
)
app.add_typer(evaluate_app, name="evaluate")


def _print_version(value: bool) -> None:
    if value:
        from morphable import __version__

        _out.print(f"morphable {__version__}", markup=False, highlight=False)
        raise typer.Exit()


@app.callback()
def _options(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    pass


#: Width of tables when output is not a terminal (logs, CI): wide enough for scan ids.
LOG_WIDTH = 120
_out = Console(width=None if sys.stdout.isatty() else LOG_WIDTH)
_err = Console(stderr=True, width=None if sys.stderr.isatty() else LOG_WIDTH)


@contextmanager
def _progress(description: str):
    """A rich progress bar; yields a ``progress(done, total)`` callback."""
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=_err, transient=False) as bar:
        task = bar.add_task(description, total=None)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        yield update


#: what a stage of ``build_dataset(progress=...)`` counts, and how its bar is labelled
_STAGES = {
    "landmark": ("detecting landmarks", "scans"),
    "landmarks": ("reading scans and landmarks", "scans"),
    "registration": ("registering", "scans"),
    "refinement": ("non-rigid refinement", "scans"),
    "subject flow": ("subject flow", "subjects"),
    "landmark prior": ("landmark prior", "scans"),
    "refining landmarks": ("refining landmarks", "scans"),
    "writing": ("writing registrations", "scans"),
    "read": ("reading registered faces", "faces"),
    "models": ("building models", "models"),
    "quality": ("quality metrics", "models"),
}


@contextmanager
def _stage_progress():
    """One rich progress bar per stage, each counting its own items (scans, models).

    Yields a ``progress(stage, done, total)`` callback, the form the pipeline calls.
    """
    columns = (
        TextColumn("{task.description:<28}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[unit]}"),
        TimeElapsedColumn(),
    )
    tasks: dict[str, int] = {}
    with Progress(*columns, console=_err, transient=False) as bar:

        def update(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                label, unit = _STAGES.get(stage, (stage, ""))
                tasks[stage] = bar.add_task(label, total=total, unit=unit)
            bar.update(tasks[stage], completed=done, total=total)

        yield update


@contextmanager
def _cache_report(folder: Path | None):
    """Around a run with a cache folder: print how many entries it reused and wrote."""
    if folder is None:
        yield
        return
    from morphable.pipeline.cache import count_entries, entry_times

    before = entry_times(folder)
    yield
    count = count_entries(folder, before)
    _out.print(
        f"cache {folder}: {count.hits} result(s) reused, {count.written} computed and stored",
        markup=False,
        highlight=False,
    )


def _check_choice(option: str, value, choices: tuple) -> None:
    """One-line error unless ``value`` is one of ``choices``."""
    if value not in choices:
        names = ", ".join(map(str, choices[:-1])) + f" or {choices[-1]}"
        raise MorphableError(f"{option} must be {names}, got {value!r}")


def _user_input(function):
    """``function`` with its ValueErrors (bad option values) as one-line MorphableErrors."""

    def call(*args, **kwargs):
        try:
            return function(*args, **kwargs)
        except ValueError as error:
            raise MorphableError(str(error)) from None

    return call


# --- options shared by `correspond` and `build`: defined once, here ---------------------

WarpOption = Annotated[
    str, typer.Option(help="tps (thin-plate spline) or pwa (piecewise affine).")
]
GridStepOption = Annotated[float, typer.Option(help="Reference grid spacing, mm.")]
TextureSizeOption = Annotated[int, typer.Option(help="Registered texture width, pixels.")]
LandmarksDirOption = Annotated[
    Path | None,
    typer.Option(help="Folder of <scan id> landmark files (default: beside the scans)."),
]
LandmarkSuffixOption = Annotated[
    str, typer.Option(help="Landmark file suffix, e.g. .gt.pts for synthetic truth.")
]
MaskMarginOption = Annotated[float, typer.Option(help="Grow the face mask by this many mm.")]
RefineOption = Annotated[str, typer.Option(help="none or nicp (non-rigid ICP onto the scan).")]
SubjectFlowOption = Annotated[
    bool,
    typer.Option(
        help="With --refine nicp: move each subject's scans onto the same skin by texture flow."
    ),
]
LandmarkPriorOption = Annotated[
    bool,
    typer.Option(
        help="With --refine nicp: last, pull each registration along its surface towards the"
        " shape the other subjects' registrations predict from its landmarks."
    ),
]
WorkersOption = Annotated[
    int | None, typer.Option(help="Per-scan work on a local Dask cluster of N processes.")
]
SchedulerOption = Annotated[
    str | None, typer.Option(help="Run per-scan work on this Dask scheduler (tcp://HOST:PORT).")
]
CacheOption = Annotated[
    Path | None,
    typer.Option(
        metavar="DIR",
        help="Folder of finished per-scan results (content-addressed): a re-run skips them."
        " Default: none for correspond, OUT/cache for build.",
    ),
]
NoCacheOption = Annotated[
    bool, typer.Option("--no-cache", help="Keep no per-scan results (overrides --cache).")
]
ConfigOption = Annotated[
    Path | None,
    typer.Option(
        "--config",
        metavar="FILE.toml",
        help="Stage options from a TOML file: tables correspond (and correspond.landmark_prior,"
        " ...) and build, keyed by the configs' fields; options given here override it.",
    ),
]

#: command-line option -> CorrespondConfig field, for the options shared by both commands
_CORRESPOND_FIELDS = {
    "warp": "warp",
    "grid_step": "grid_step",
    "texture_size": "texture_width",
    "landmarks": "landmarks_dir",
    "landmark_suffix": "landmark_suffix",
    "mask_margin": "mask_margin",
    "refine": "refine",
    "subject_flow": "subject_flow",
}
#: `build`'s model options -> BuildConfig field (and how a flag's value maps onto it)
_BUILD_FIELDS = {
    "group_by": ("group_by", lambda v: v),
    "plain_pca": ("tangent", lambda v: not v),
    "outlier_fraction": ("outlier_fraction", lambda v: v),
    "evaluate": ("evaluate", lambda v: v),
    "dtype": ("dtype", lambda v: v),
    "components": ("n_components", lambda v: v),
    "expression": ("expression", lambda v: v),
    "expression_align": ("expression_align", lambda v: v),
}
#: the tables a `--config` file may hold
_CONFIG_TABLES = ("correspond", "build")


def _given(ctx: typer.Context, name: str) -> bool:
    """True when option ``name`` was given on the command line (not its default)."""
    source = ctx.get_parameter_source(name)  # an enum of the click typer runs on
    return getattr(source, "name", None) in ("COMMANDLINE", "ENVIRONMENT")


def _config_tables(path: Path | None) -> dict[str, dict]:
    from morphable.pipeline.config import read_config_file

    return {} if path is None else read_config_file(path, tables=_CONFIG_TABLES)


def _correspond_config(ctx: typer.Context, tables: dict, source: Path | None):
    """The correspondence stage's config: the ``[correspond]`` table of ``--config`` (or the
    defaults), with each option given on the command line in its place, validated."""
    from dataclasses import replace

    from morphable.correspond.config import CorrespondConfig
    from morphable.correspond.landmark_prior import LandmarkPriorConfig
    from morphable.correspond.warps import warp_names
    from morphable.pipeline.config import config_from_mapping

    params = ctx.params
    _check_choice("--warp", params["warp"], warp_names())
    _check_choice("--refine", params["refine"], ("none", "nicp"))
    config = config_from_mapping(
        CorrespondConfig, tables.get("correspond", {}), source=str(source), table="correspond"
    )
    given = {field: params[name] for name, field in _CORRESPOND_FIELDS.items() if _given(ctx, name)}
    if _given(ctx, "landmark_prior"):  # on: the file's tuning if it has one, else defaults
        prior = config.landmark_prior or LandmarkPriorConfig()
        given["landmark_prior"] = prior if params["landmark_prior"] else None
    return _user_input(replace)(config, **given)


def _build_config(ctx: typer.Context, tables: dict, source: Path | None):
    """The build stage's :class:`~morphable.model.build.BuildConfig`: the ``[build]`` table
    of ``--config`` (or the defaults), with each option given on the command line in its
    place, validated."""
    from dataclasses import replace

    from morphable.model.build import BuildConfig
    from morphable.pipeline.config import config_from_mapping

    params = ctx.params
    config = config_from_mapping(
        BuildConfig, tables.get("build", {}), source=str(source), table="build"
    )
    given = {
        field: convert(params[name])
        for name, (field, convert) in _BUILD_FIELDS.items()
        if _given(ctx, name)
    }
    return _user_input(replace)(config, **given)


def _cache_folder(ctx: typer.Context, cache: Path | None, no_cache: bool, default: Path | None):
    """``--cache DIR`` / ``--no-cache`` / the command's default: the cache folder or None."""
    if no_cache:
        return None
    return cache if cache is not None else default


def _extent_text(extent) -> str:
    """An extent for the table: significant digits, and a word when it is empty."""
    if max(extent) == 0.0:
        return "0×0×0 (all vertices coincide)"
    return "×".join(f"{v:.3g}" if v < 100 else f"{v:.0f}" for v in extent)


def _unit_text(dataset, summary) -> tuple[str, str]:
    """(extent in mm, unit/up note) of a readable scan: the unit the landmark stage
    recorded (``<scan>.frame.json``), else the units its extent is plausible in."""
    from morphable.landmarks.orientation import plausible_units as units_of
    from morphable.landmarks.orientation import read_frame
    from morphable.landmarks.run import landmark_paths

    extent = summary.extent_mm
    frame_path = landmark_paths(dataset, summary.scan, None)["frame"]
    if frame_path.is_file():
        try:
            frame = read_frame(frame_path)
        except MorphableError:
            frame = None
        if frame is not None:
            mm = tuple(v * frame.scale for v in extent)
            return _extent_text(mm), f"{frame.unit} ({frame.unit_source}), up {frame.up_label}"
    diagonal = float(np.linalg.norm(extent))
    units = units_of(diagonal)
    if not units:
        return _extent_text(extent) + " units", "[red]implausible for a face in any unit[/red]"
    if units == ("mm",):
        return _extent_text(extent), "mm (by extent)"
    return _extent_text(extent) + " units", " or ".join(units) + " (by extent)"


def _summary_table(dataset, summaries) -> Table:
    table = Table(title=f"{dataset.root}  ({dataset.layout} layout, {len(dataset)} scans)")
    for column in (
        "scan",
        "subject",
        "emotion",
        "vertices",
        "triangles",
        "texture",
        "extent mm (x×y×z)",
        "unit",
        "rim/hole edges",
    ):
        table.add_column(
            column, justify="left" if column in ("scan", "subject", "emotion", "unit") else "right"
        )
    for s in summaries:
        if not s.ok:
            table.add_row(
                s.scan.id,
                s.scan.subject,
                s.scan.emotion,
                f"[red]error: {_printable(s.error)}[/red]",
                "",
                "",
                "",
                "",
                "",
            )
            continue
        texture = "none" if s.texture_size is None else "{}×{}".format(*s.texture_size)
        extent, unit = _unit_text(dataset, s)
        table.add_row(
            s.scan.id,
            s.scan.subject,
            s.scan.emotion,
            f"{s.n_points:,}",
            f"{s.n_triangles:,}",
            texture,
            extent,
            unit,
            f"{s.boundary_edges:,}",
        )
    return table


def _printable(text: str) -> str:
    from rich.markup import escape

    from morphable.landmarks.run import printable

    return escape(printable(text))


def _warn_dataset(dataset) -> None:
    """Print what was odd about how the scans were found (one line each, stderr)."""
    for warning in dataset.warnings:
        _err.print(f"warning: {warning}", markup=False, highlight=False)


def _summarise(root: Path) -> int:
    from morphable.dataset import find_scans, summarise

    dataset = find_scans(root)
    _warn_dataset(dataset)
    with _progress("reading scans") as progress:
        summaries = summarise(dataset, progress=progress)
    _out.print(_summary_table(dataset, summaries))
    bad = [s for s in summaries if not s.ok]
    good = [s for s in summaries if s.ok]
    if good:
        points = np.array([s.n_points for s in good])
        subjects = sorted({s.scan.subject for s in good})
        emotions = [e for e in dataset.emotions if any(s.scan.emotion == e for s in good)]
        _out.print(
            f"{len(good)} scans read, {len(subjects)} subjects, emotions "
            f"{', '.join(emotions)}; vertices per scan {points.min():,}–{points.max():,}"
            f" (mean {points.mean():,.0f})"
        )
    if bad:
        _out.print(f"[red]{len(bad)} scan(s) could not be read[/red]")
    return len(bad)


@app.command()
def info(dataset: Annotated[Path, typer.Argument(help="Dataset folder.")]) -> None:
    """List the scans a folder holds (layout, subject, emotion, size, unit), bad ones flagged.

    The unit column is the one `morphable landmark` recorded for the scan (with how it
    was found, and the up axis), else the units its size is plausible in. Exits with
    code 1 when no scan can be read.

    Example: morphable info scans/
    """
    from morphable.dataset import find_scans

    bad = _summarise(dataset)
    if bad and bad == len(find_scans(dataset)):
        raise MorphableError(f"{dataset}: no scan could be read ({bad} tried)")


@app.command()
def synth(
    out: Annotated[Path, typer.Argument(help="Output folder (BU-4DFE layout).")],
    subjects: Annotated[int, typer.Option(min=1, help="Number of subjects.")] = 10,
    emotions: Annotated[str, typer.Option(help="Comma-separated emotions.")] = "neutral,happy,sad",
    seed: Annotated[int, typer.Option(help="Random seed: same seed, same files.")] = 0,
    prior: Annotated[
        str,
        typer.Option(
            help="'procedural' (built in), 'varied' (deformed procedural heads), an"
            " ICT-FaceKit .npz file, or varied:FILE.npz (deformed ICT heads)."
        ),
    ] = "procedural",
    format: Annotated[str, typer.Option("--format", help="obj, wrl or mixed.")] = "obj",
    photos: Annotated[
        int, typer.Option(help="Instead of scans, render N photographs from --model.")
    ] = 0,
    model: Annotated[Path | None, typer.Option(help="Model file (.h5) for --photos.")] = None,
    conditions: Annotated[
        str, typer.Option(help="Scan conditions: none (plain scanner) or hard (all below).")
    ] = "none",
    open_mouths: Annotated[
        float | None,
        typer.Option(min=0.0, max=1.0, help="Share of expressive scans with an open mouth."),
    ] = None,
    eye_holes: Annotated[
        bool | None, typer.Option("--eye-holes/--no-eye-holes", help="Eyes left as holes.")
    ] = None,
    rim_triangles: Annotated[
        bool | None,
        typer.Option(
            "--rim-triangles/--no-rim-triangles", help="Grazing rim and flying-pixel fins."
        ),
    ] = None,
    beyond_face: Annotated[
        bool | None,
        typer.Option("--beyond-face/--no-beyond-face", help="Hair and shoulders."),
    ] = None,
    annotator: Annotated[
        bool | None,
        typer.Option(
            "--annotator/--no-annotator", help="Write <scan>.annot.pts (a person's clicks)."
        ),
    ] = None,
) -> None:
    """Synthesise textured scans with known ground-truth correspondence, or (--photos N
    --model MODEL) photographs from a model's own distribution with known parameters."""
    from morphable.synth import synthesise_dataset
    from morphable.synth.conditions import PRESETS, ScanConditions

    if photos:
        from morphable.fitting.photos import synthesise_photos
        from morphable.model.h5 import read_model_h5

        if model is None:
            raise MorphableError("--photos needs --model MODEL.h5")
        written = synthesise_photos(read_model_h5(model), out, n=photos, seed=seed)
        _out.print(f"wrote {len(written)} photographs under {out}")
        return
    names = tuple(e.strip().lower() for e in emotions.split(",") if e.strip())
    _check_choice("--format", format, ("obj", "wrl", "mixed"))
    _check_choice("--conditions", conditions, tuple(PRESETS))
    overrides = {
        "open_mouths": open_mouths,
        "eye_holes": eye_holes,
        "rim_triangles": rim_triangles,
        "beyond_face": beyond_face,
        "annotator": annotator,
    }
    scan_conditions = ScanConditions.preset(
        conditions, **{k: v for k, v in overrides.items() if v is not None}
    )
    with _progress("synthesising scans") as progress:
        paths = _user_input(synthesise_dataset)(
            out,
            subjects=subjects,
            emotions=names,
            seed=seed,
            prior=prior,
            format=format,
            progress=progress,
            conditions=scan_conditions,
        )
    _out.print(f"wrote {len(paths)} scans under {out}")


@app.command()
def landmark(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    out: Annotated[
        Path | None, typer.Option(help="Write landmark files here (default: beside scans).")
    ] = None,
    scheme: Annotated[int, typer.Option(help="68 (iBUG) or 112 (iBUG + 44 eye/lip).")] = 68,
    mapping: Annotated[str, typer.Option(help="barycentric or nearest (thesis 3.4).")] = (
        "barycentric"
    ),
    unit: Annotated[
        str | None,
        typer.Option(help="The scans' unit: mm, cm, m or in (default: estimated per scan)."),
    ] = None,
    up: Annotated[
        str | None,
        typer.Option(help="The scans' up axis: +x, -x, +y, -y, +z or -z (default: estimated)."),
    ] = None,
) -> None:
    """Detect landmarks on each scan's texture, map them to the mesh, and rank for review.

    Writes <scan id>.pts (iBUG, texture pixels; not for scans without a texture),
    <scan id>.mesh.csv (mm, scan frame), <scan id>.frame.json (unit and orientation) per
    scan and landmarks_qa.csv / .json, worst first. A .pts with a .pts.manual marker
    beside it was corrected by hand and is never overwritten. Exits with code 1 when no
    scan could be landmarked.

    Example: morphable landmark scans/ --unit m --up +z
    """
    from morphable.dataset import find_scans
    from morphable.landmarks.orientation import UNITS, parse_up
    from morphable.pipeline.landmark import LandmarkConfig, landmark_dataset

    _check_choice("--scheme", scheme, (68, 112))
    _check_choice("--mapping", mapping, ("barycentric", "nearest"))
    if unit is not None:
        _check_choice("--unit", unit, tuple(UNITS))
    up_vector = None if up is None else tuple(_user_input(parse_up)(up))
    config = _user_input(LandmarkConfig)(scheme=scheme, mapping=mapping, unit=unit, up=up_vector)
    data = find_scans(dataset)
    _warn_dataset(data)
    with _progress("landmarking") as update:
        result = landmark_dataset(
            data,
            config,
            out=out,
            progress=lambda done, total, _id: update(done, total),
        )
    mesh_only = result.n_mesh_only
    _out.print(
        f"landmarked {result.n_landmarked} of {len(data)} scans"
        + (f" ({mesh_only} without a texture: .mesh.csv only)" if mesh_only else "")
        + f"; {len(result.flagged)} flagged for review",
        markup=False,
    )
    for entry in result.flagged[:10]:
        _out.print(f"  review {entry.scan_id}: {'; '.join(entry.reasons)}", markup=False)
    for scan in result.failed:
        _err.print(f"failed {scan.scan_id}: {scan.error}", markup=False, highlight=False)
    for path in result.report_paths:
        _out.print(f"QA report: {path}", markup=False)
    if not result.n_landmarked:
        raise MorphableError(f"{dataset}: no scan could be landmarked ({len(data)} tried)")


@app.command(
    epilog=_examples(
        "morphable correspond scans/ -o corr/                  # TPS warp",
        "morphable correspond scans/ -o corr/ --refine nicp    # + non-rigid ICP",
        "morphable correspond synth/ -o corr/ --landmark-suffix .gt.pts  # true landmarks",
        "morphable correspond scans/ -o corr/ --config tuned.toml  # tuned options",
    )
)
def correspond(
    ctx: typer.Context,
    dataset: Annotated[Path, typer.Argument(help="Dataset folder with landmark files.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output folder.")],
    warp: WarpOption = "tps",
    grid_step: GridStepOption = 1.0,
    texture_size: TextureSizeOption = 512,
    landmarks: LandmarksDirOption = None,
    landmark_suffix: LandmarkSuffixOption = ".pts",
    mask_margin: MaskMarginOption = 0.0,
    refine: RefineOption = "none",
    subject_flow: SubjectFlowOption = True,
    landmark_prior: LandmarkPriorOption = True,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    cache: CacheOption = None,
    no_cache: NoCacheOption = False,
    config: ConfigOption = None,
) -> None:
    """Bring every scan into dense correspondence on one reference topology."""
    from morphable.dataset import find_scans
    from morphable.pipeline.correspond import correspond_dataset

    tables = _config_tables(config)
    correspond_config = _correspond_config(ctx, tables, config)
    cache_dir = _cache_folder(ctx, cache, no_cache, None)
    data = find_scans(dataset)
    with _cache_report(cache_dir), _stage_progress() as update:
        result = correspond_dataset(
            data,
            out,
            correspond_config,
            progress=update,
            workers=workers,
            scheduler=scheduler,
            cache=cache_dir,
        )
    for scan_id, reason in sorted(result.failed.items()):
        _err.print(f"skipped {scan_id}: {reason}", markup=False, highlight=False)
    if not result.registered:
        raise MorphableError(f"{dataset}: no scan could be registered")
    coverage = [r["vertex_coverage"] for r in result.registered.values()]
    _out.print(
        f"registered {len(result.registered)} scans onto {result.reference.n_points:,} vertices"
        f" ({len(result.reference.triangles):,} triangles) under {out}; vertex coverage "
        f"min {min(coverage):.3f}, mean {np.mean(coverage):.3f}"
    )
    for scan_id, reason in sorted(result.implausible.items()):
        _err.print(f"implausible {scan_id}: {reason}", markup=False, highlight=False)


def _error_table(title: str, rows: dict) -> Table:
    table = Table(title=title)
    columns = ("", "mean mm", "median mm", "p95 mm", "p99 mm", "max mm", "> 5 mm", "> 10 mm", "n")
    for column in columns:
        table.add_column(column, justify="right" if column else "left")
    for name, summary in rows.items():
        table.add_row(
            name,
            f"{summary.mean:.3f}",
            f"{summary.median:.3f}",
            f"{summary.p95:.3f}",
            f"{summary.p99:.3f}",
            f"{summary.max:.2f}",
            f"{100 * summary.over_5mm:.2f} %",
            f"{100 * summary.over_10mm:.2f} %",
            f"{summary.count:,}",
        )
    return table


def _plausibility_table(result) -> Table:
    """Folds and spikes of the registered faces beside those of the true surfaces."""
    table = Table(title="plausibility: folds (normals > 60° apart) and spikes (> 4x median edge)")
    for column in ("", "folds", "worst face", "spikes", "worst face", "implausible faces"):
        table.add_column(column, justify="right" if column else "left")
    rows = (("registered", result.plausibility), ("truth", result.truth_plausibility))
    for name, summary in rows:
        table.add_row(
            name,
            f"{100 * summary.fold_share:.3f} %",
            f"{100 * summary.worst_fold_share:.3f} %",
            f"{100 * summary.spike_share:.3f} %",
            f"{100 * summary.worst_spike_share:.3f} %",
            f"{len(summary.implausible)} of {summary.count}",
        )
    return table


@evaluate_app.command("correspondence")
def evaluate_correspondence_command(
    run: Annotated[Path, typer.Argument(help="Output folder of `morphable correspond`.")],
    truth: Annotated[Path, typer.Option(help="The `morphable synth` dataset folder.")],
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write JSON here.")] = None,
) -> None:
    """Surface distance and dense correspondence error against synthetic ground truth."""
    import json

    from morphable.evaluate.correspondence import evaluate_correspondence
    from morphable.io.atomic import atomic_write

    with _progress("evaluating") as update:
        result = evaluate_correspondence(run, truth, progress=update)
    _out.print(
        _error_table(
            f"{run}: {result.n_scans} scans",
            {
                "surface distance (all vertices)": result.surface,
                "surface distance (covered vertices)": result.surface_covered,
                "dense correspondence error": result.correspondence,
            },
        )
    )
    _out.print(_error_table("correspondence error by region", result.by_region))
    _out.print(_error_table("correspondence error by emotion", result.by_emotion))
    _out.print(_plausibility_table(result))
    for scan_id, reason in sorted(result.plausibility.implausible.items()):
        _out.print(f"implausible {scan_id}: {reason}", markup=False, highlight=False)
    if json_out is not None:
        with atomic_write(json_out, "w") as handle:
            json.dump(result.as_dict(), handle, indent=1)


def _stage_range(text: str) -> tuple[int, ...]:
    """'1-5' or '3' or '1,2,4' -> stage numbers."""
    try:
        if "-" in text:
            first, last = (int(v) for v in text.split("-", 1))
            stages = tuple(range(first, last + 1))
        else:
            stages = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise MorphableError(f"--stages must look like 1-5 or 1,2,3, got {text!r}") from None
    if not stages or min(stages) < 1 or max(stages) > 5:
        raise MorphableError(f"--stages must lie in 1-5, got {text!r}")
    return stages


@app.command(
    epilog=_examples(
        "morphable fit build/model.h5 photo.jpg -o fit/        # landmarks from dlib",
        "morphable fit build/model.h5 photo.jpg -o fit/ --landmarks photo.pts",
    )
)
def fit(
    model: Annotated[Path, typer.Argument(help="Model file (.h5, statismo layout).")],
    image: Annotated[Path, typer.Argument(help="Photograph (PNG, JPEG, BMP).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output folder.")],
    landmarks: Annotated[
        Path | None, typer.Option(help="68 iBUG landmarks (.pts); default: detect with dlib.")
    ] = None,
    stages: Annotated[str, typer.Option(help="Stages to run, e.g. 1-5 or 1-2.")] = "1-5",
    camera: Annotated[str, typer.Option(help="orthographic or perspective.")] = "orthographic",
    lighting: Annotated[
        str, typer.Option(help="sh (spherical harmonics) or phong (ambient + directional).")
    ] = "sh",
    face: Annotated[
        int | None,
        typer.Option(
            min=1, help="With several faces in the photo, fit face N (1-based, left to right;"
            " default the largest)."
        ),
    ] = None,
) -> None:
    """Fit the model to a photograph: landmarks, then a five-stage analysis-by-synthesis
    fit with spherical-harmonics lighting (thesis 7.2.1).

    Example: morphable fit model.h5 photo.png -o fit/ --face 2
    """
    from morphable.fitting.fit import STAGE_NAMES, FitConfig, fit_image, write_fit
    from morphable.io.images import read_image
    from morphable.io.landmarks import read_landmarks
    from morphable.model.h5 import read_model_h5
    from morphable.viz.fit import write_fit_figures

    _check_choice("--camera", camera, ("orthographic", "perspective"))
    _check_choice("--lighting", lighting, ("sh", "phong"))
    face_model = read_model_h5(model)
    photo = read_image(image)
    points = None if landmarks is None else read_landmarks(landmarks, expected=68)
    if points is None:
        from morphable.landmarks.detect import choose_face, default_landmarker

        try:
            chosen, note = choose_face(default_landmarker().detect_all(photo), face)
        except ValueError as error:
            raise MorphableError(f"{image}: {error}") from None
        if note:
            _out.print(note, markup=False)
        points = chosen.landmarks
    elif face is not None:
        raise MorphableError("--face picks a detected face; it does not go with --landmarks")

    def report(p) -> None:
        if p.done:
            _out.print(
                f"stage {p.stage} ({STAGE_NAMES[p.stage]}): energy {p.energy:.4g} "
                f"after {p.iteration} iterations",
                markup=False,
            )

    try:
        result = fit_image(
            face_model,
            photo,
            landmarks=points,
            stages=_stage_range(stages),
            camera=camera,
            config=FitConfig(lighting=lighting),
            progress=report,
        )
    except ValueError as error:
        raise MorphableError(f"{image}: {error}") from None
    files = write_fit(result, out) | write_fit_figures(result, out)
    _out.print(
        f"landmark error {result.landmark_error_px:.2f} px; wrote "
        f"{', '.join(sorted(p.name for p in files.values()))} under {out}",
        markup=False,
    )


@evaluate_app.command("fit")
def evaluate_fit_command(
    photos: Annotated[Path, typer.Argument(help="Folder of `morphable synth --photos` output.")],
    model: Annotated[Path, typer.Option(help="The model the photographs were made from.")],
    dlib: Annotated[bool, typer.Option(help="Also fit from dlib's landmarks.")] = False,
    limit: Annotated[int | None, typer.Option(help="Fit at most this many photos.")] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write JSON here.")] = None,
) -> None:
    """3D shape error (mm) and 2D landmark error (px) of fits to synthetic photographs."""
    import json

    from morphable.fitting.evaluate import evaluate_fits
    from morphable.io.atomic import atomic_write
    from morphable.model.h5 import read_model_h5

    total = len(list(Path(photos).glob("*.png")))
    total = total if limit is None else min(total, limit)
    done = []
    with _progress("fitting") as update:

        def step(name, score) -> None:
            done.append(name)
            update(len(done), total * (2 if dlib else 1))

        evaluation = _user_input(evaluate_fits)(
            photos, read_model_h5(model), dlib=dlib, limit=limit, progress=step
        )
    if not evaluation.scores:
        raise MorphableError(f"{photos}: no photograph could be fitted")
    for source in ("truth", "dlib") if dlib else ("truth",):
        summary = evaluation.summary(source)
        _out.print(
            ", ".join(
                f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}" for k, v in summary.items()
            ),
            markup=False,
        )
    if json_out is not None:
        with atomic_write(json_out, "w") as handle:
            json.dump(evaluation.to_dict(), handle, indent=1)


@app.command(
    epilog=_examples(
        "morphable build scans/ -o build/                      # mixed + per-emotion models",
        "morphable build scans/ -o build/ --refine nicp --workers 4",
        "morphable build scans/ -o build/ --no-evaluate        # models only, faster",
        "morphable build scans/ -o build/ --config tuned.toml  # tuned options",
    )
)
def build(
    ctx: typer.Context,
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output folder.")],
    group_by: Annotated[
        str, typer.Option(help="emotion, subject or none: one extra model per group.")
    ] = "emotion",
    warp: WarpOption = "tps",
    grid_step: GridStepOption = 1.0,
    texture_size: TextureSizeOption = 512,
    landmarks: LandmarksDirOption = None,
    landmark_suffix: LandmarkSuffixOption = ".pts",
    mask_margin: MaskMarginOption = 0.0,
    plain_pca: Annotated[
        bool, typer.Option(help="Plain PCA in mm instead of tangent-space PCA.")
    ] = False,
    outlier_fraction: Annotated[
        float, typer.Option(help="Drop this share of the worst-ranked faces.")
    ] = 0.0,
    evaluate: Annotated[
        bool, typer.Option(help="Quality metrics and the thesis's experiments.")
    ] = True,
    refine: RefineOption = "none",
    subject_flow: SubjectFlowOption = True,
    landmark_prior: LandmarkPriorOption = True,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    cache: CacheOption = None,
    no_cache: NoCacheOption = False,
    dtype: Annotated[
        str,
        typer.Option(help="float64, or float32: faces held and PCA products in half the memory."),
    ] = "float64",
    components: Annotated[
        int | None,
        typer.Option(
            min=1, help="Keep at most this many components per model (default: all, n - 1)."
        ),
    ] = None,
    expression: Annotated[
        bool,
        typer.Option(
            help="Identity and expression apart (BFM 2017 style) in OUT/model.h5 where "
            "subjects have a neutral scan; the mixed model then goes to OUT/models/mixed.h5."
        ),
    ] = True,
    expression_align: Annotated[
        str,
        typer.Option(
            help="none, rigid or similarity: map each scan onto its subject's neutral "
            "(on the vertices expressions move least) before its expression offset."
        ),
    ] = "none",
    refine_landmarks: Annotated[
        int,
        typer.Option(
            min=0,
            help="Rounds of model-based landmark refinement: register, fit a shape model of "
            "the other subjects to each scan, replace landmarks farther than "
            "--landmark-threshold from its prediction (OUT/refine/), register again.",
        ),
    ] = 0,
    landmark_threshold: Annotated[
        float,
        typer.Option(min=0.1, help="With --refine-landmarks: replace beyond this, mm."),
    ] = 10.0,
    config: ConfigOption = None,
) -> None:
    """Landmark (where missing) -> correspond -> PCA: OUT/model.h5 and OUT/models/<group>.h5."""
    from morphable.model.build import DTYPES, GROUP_BY
    from morphable.model.expression import ALIGNMENTS
    from morphable.pipeline.build import build_dataset

    _check_choice("--group-by", group_by, GROUP_BY)
    _check_choice("--dtype", dtype, DTYPES)
    _check_choice("--expression-align", expression_align, ALIGNMENTS)
    tables = _config_tables(config)
    correspond_config = _correspond_config(ctx, tables, config)
    build_config = _build_config(ctx, tables, config)
    cache_dir = _cache_folder(ctx, cache, no_cache, out / "cache")
    with _cache_report(cache_dir), _stage_progress() as update:
        result = build_dataset(
            dataset,
            out,
            build_config,
            correspond_config=correspond_config,
            progress=update,
            workers=workers,
            scheduler=scheduler,
            cache=cache_dir,
            refine_landmarks=refine_landmarks,
            landmark_threshold_mm=landmark_threshold,
        )
    groups = ", ".join(f"{name} {count}" for name, count in sorted(result.groups.items()))
    _out.print(
        f"model from {result.n_faces} faces: {result.models['mixed']}"
        + (f"; group models: {groups}" if groups else ""),
        markup=False,
    )
    if result.expression_model is not None:
        _out.print(f"identity + expression model: {result.expression_model}", markup=False)
    for scan_id, reason in sorted(result.skipped.items()):
        _err.print(f"skipped {scan_id}: {reason}", markup=False, highlight=False)


@app.command(
    epilog=_examples(
        "morphable report build/                     # build/report.html",
        "morphable report build/ --truth scans/      # + accuracy vs synthetic truth",
    )
)
def report(
    build_dir: Annotated[Path, typer.Argument(help="Output folder of `morphable build`.")],
    out: Annotated[Path | None, typer.Option("-o", "--out", help="HTML file to write.")] = None,
    truth: Annotated[
        Path | None,
        typer.Option(
            help="The `morphable synth` folder the build came from: adds the correspondence"
            " error by region and its heat map on the mean face."
        ),
    ] = None,
) -> None:
    """One self-contained HTML report with every figure and table of a build."""
    from morphable.viz.report import write_report

    accuracy = None
    if truth is not None:
        from morphable.evaluate.correspondence import evaluate_correspondence
        from morphable.model.build_files import BUILD_JSON, read_build_summary

        summary = Path(build_dir) / BUILD_JSON
        if not summary.is_file():
            raise MorphableError(f"{summary}: not found (run `morphable build`)")
        correspond_dir = Path(build_dir) / "correspond"
        if not (correspond_dir / "correspond.json").is_file():  # `build` writes it there
            recorded = read_build_summary(summary).get("correspond_dir")
            if not isinstance(recorded, str):
                raise MorphableError(f"{summary}: no correspond_dir recorded")
            correspond_dir = Path(recorded)
        with _progress("measuring against the truth") as update:
            accuracy = evaluate_correspondence(correspond_dir, truth, progress=update)
    path = write_report(build_dir, out, accuracy=accuracy)
    _out.print(f"report: {path}", markup=False)


@app.command(
    epilog=_examples(
        "morphable export build/model.h5 --format eos          # build/model.bin",
        "morphable export build/model.h5 --format lsfm -o m.mat  # m.mat, m_colour.mat",
        "morphable export build/models/happy.h5 --format ply   # mean, ±3σ faces",
    )
)
def export(
    model: Annotated[Path, typer.Argument(help="Model file (.h5) of `morphable build`.")],
    format: Annotated[
        str,
        typer.Option(
            "--format",
            help="eos (.bin, needs eos-py), lsfm (.mat, shape; colour beside it) or ply"
            " (a folder: mean and ±3σ faces).",
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "-o",
            "--out",
            help="File to write (a folder for ply); default beside the model:"
            " MODEL.bin, MODEL_lsfm.mat, MODEL_ply/.",
        ),
    ] = None,
    components: Annotated[
        int, typer.Option(min=0, help="ply: the leading components drawn at ±3σ.")
    ] = 3,
) -> None:
    """Write a model in another tool's format: eos, LSFM (menpo3d) or PLY meshes."""
    from morphable.pipeline.export import EXPORT_FORMATS, export_model

    _check_choice("--format", format, tuple(EXPORT_FORMATS))
    written = export_model(model, format, out, n_components=components)
    _out.print(f"wrote {len(written)} file(s):", markup=False)
    for path in written:
        _out.print(f"  {path}", markup=False, highlight=False)


#: addresses that only this machine can reach
_LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


@app.command(
    epilog=_examples(
        "morphable serve scans/                                # review landmarks",
        "morphable serve build/ --port 0                       # any free port",
    )
)
def serve(
    path: Annotated[Path, typer.Argument(help="Folder to serve: scans, build outputs, models.")],
    port: Annotated[int, typer.Option(min=0, max=65535, help="TCP port (0: any free).")] = 8765,
    host: Annotated[
        str, typer.Option(help="Address to bind; other than 127.0.0.1 exposes the files.")
    ] = "127.0.0.1",
    landmarks: Annotated[
        Path | None,
        typer.Option(
            metavar="DIR",
            help="Landmark files of `morphable landmark PATH --out DIR` (default: beside scans).",
        ),
    ] = None,
) -> None:
    """Browser tools on http://HOST:PORT/: landmark review, mesh viewer, model explorer.

    Reads only files under PATH (and DIR); writes only landmark files of its scans
    (<scan>.pts, <scan>.pts.manual, <scan>.mesh.csv: beside the scans, or with
    --landmarks DIR at DIR/<scan id>.*) when a review is saved. Ctrl-C stops.
    """
    import errno

    from morphable.serve import serve as run_server

    if host not in _LOOPBACK_HOSTS:
        _err.print(
            f"warning: --host {host} lets every machine that can reach this one read the files"
            f" under {path} and save landmark files; there is no password",
            markup=False,
            highlight=False,
        )
    try:
        run_server(
            path,
            landmarks=landmarks,
            host=host,
            port=port,
            announce=lambda text: _out.print(text, markup=False),
        )
    except OSError as error:
        if error.errno == errno.EADDRINUSE:
            raise MorphableError(
                f"port {port} on {host} is already in use (another `morphable serve`?);"
                " choose another with --port N, or --port 0 for any free port"
            ) from None
        raise


@app.command(
    epilog=_examples(
        "morphable demo                                        # ./morphable-demo",
        "morphable demo --out /tmp/demo --subjects 6 --seed 1",
    )
)
def demo(
    out: Annotated[Path, typer.Option(help="Where to write the demo.")] = Path("morphable-demo"),
    subjects: Annotated[
        int,
        typer.Option(
            min=2, help="Synthetic subjects, each scanned neutral, happy and sad (3 scans each)."
        ),
    ] = 4,
    seed: Annotated[
        int, typer.Option(help="Random seed of the synthetic subjects: same seed, same scans.")
    ] = 0,
) -> None:
    """The main job on built-in data: synthesise scans, build the models, write the report.

    Synthesises SUBJECTS x (neutral, happy, sad) scans with the built-in procedural head,
    landmarks them with dlib, brings them into dense correspondence, builds the mixed and
    per-emotion models, measures the correspondence against the synthetic truth, and
    writes OUT/build/report.html.
    """
    from morphable.evaluate.correspondence import evaluate_correspondence
    from morphable.pipeline.build import build_dataset
    from morphable.synth import synthesise_dataset
    from morphable.viz.report import write_report

    scans, built = out / "scans", out / "build"
    with _progress("synthesising scans") as progress:
        synthesise_dataset(
            scans,
            subjects=subjects,
            emotions=("neutral", "happy", "sad"),
            seed=seed,
            prior="procedural",
            format="mixed",
            progress=progress,
        )
    bad = _summarise(scans)
    if bad:
        raise MorphableError(f"{bad} synthesised scan(s) could not be read back")
    with _stage_progress() as update:
        result = build_dataset(scans, built, progress=update)
    accuracy = evaluate_correspondence(built / "correspond", scans)
    _out.print(
        _error_table(
            "correspondence against the synthetic truth",
            {
                "surface distance": accuracy.surface,
                "dense correspondence error": accuracy.correspondence,
            },
        )
    )
    _out.print(_demo_verdict(accuracy.correspondence.mean), markup=False, highlight=False)
    report_path = write_report(built, accuracy=accuracy)
    groups = ", ".join(f"{name} ({count} faces)" for name, count in sorted(result.groups.items()))
    _out.print(
        f"mixed model of {result.n_faces} faces: {result.models['mixed']}; "
        f"per-emotion models: {groups}; report: {report_path}",
        markup=False,
    )
    for scan_id, reason in sorted(result.skipped.items()):
        _err.print(f"skipped {scan_id}: {reason}", markup=False, highlight=False)


#: What the demo's mean dense correspondence error should stay under, mm: a margin above
#: what the default demo measures with dlib's landmarks, which are its limit (the figures
#: and the commands that regenerate them: docs/cli.md, "morphable demo").
DEMO_EXPECTED_MM = 6.0


def _demo_verdict(mean_mm: float) -> str:
    """One line judging the demo's mean correspondence error against the expectation."""
    if not np.isfinite(mean_mm):
        return "correspondence error: not measured (no scan with ground truth was registered)"
    if mean_mm <= DEMO_EXPECTED_MM:
        return (
            f"good: mean correspondence error {mean_mm:.2f} mm, within the "
            f"{DEMO_EXPECTED_MM:.1f} mm expected of this demo (dlib's landmarks on synthetic "
            "heads are the limit: with true landmarks the pipeline reaches 1.6 mm)"
        )
    return (
        f"worse than expected: mean correspondence error {mean_mm:.2f} mm is above the "
        f"{DEMO_EXPECTED_MM:.1f} mm this demo should reach with dlib's landmarks; see the "
        "landmark QA (landmarks_qa.csv) and the report's correspondence section"
    )


def _reflow(text: str | None) -> str | None:
    """Help text with each paragraph on one line (the terminal wraps it), lines of a
    paragraph that starts with ``\\b`` kept."""
    if not text:
        return text
    paragraphs = text.split("\n\n")
    kept = (p if p.lstrip().startswith("\b") else " ".join(p.split()) for p in paragraphs)
    return "\n\n".join(kept)


def _tidy_help(command) -> None:
    """Show flags without a type (``--cache / --no-cache``, not ``<bool>``) and docstring
    paragraphs as paragraphs, on ``command`` and every command under it."""
    help_option = command.get_help_option(command.context_class(command))
    for param in (*command.params, help_option):
        if param is not None and getattr(param, "is_flag", False):
            param.metavar = ""
    command.help = _reflow(command.help)
    for sub in getattr(command, "commands", {}).values():
        _tidy_help(sub)


def command():
    """The ``morphable`` program as a click command (what :func:`main` runs)."""
    program = typer.main.get_command(app)
    _tidy_help(program)
    return program


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``morphable`` program."""
    try:
        command()(args=argv, prog_name="morphable")
    except MorphableError as error:
        _err.print(f"morphable: error: {error}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(1)
    except OSError as error:  # permissions, disk full, ...: the OS message names the file
        _err.print(f"morphable: error: {error}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(1)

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

app = typer.Typer(
    name="morphable",
    help="Build 3D Morphable Face Models from raw textured face scans.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
evaluate_app = typer.Typer(help="Measure results against ground truth (mm).", no_args_is_help=True)
app.add_typer(evaluate_app, name="evaluate")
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


WorkersOption = Annotated[
    int | None, typer.Option(help="Per-scan work on a local Dask cluster of N processes.")
]
SchedulerOption = Annotated[
    str | None, typer.Option(help="Run per-scan work on this Dask scheduler (tcp://HOST:PORT).")
]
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


def _correspond_config(*, warp: str, refine: str, **options):
    """The correspondence stage's options from the command line, validated."""
    from morphable.correspond.landmark_prior import LandmarkPriorConfig
    from morphable.correspond.run import CorrespondConfig

    _check_choice("--warp", warp, ("tps", "pwa"))
    _check_choice("--refine", refine, ("none", "nicp"))
    prior = LandmarkPriorConfig() if options.pop("landmark_prior", True) else None
    return CorrespondConfig(warp=warp, refine=refine, landmark_prior=prior, **options)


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
        "rim/hole edges",
    ):
        table.add_column(
            column, justify="left" if column in ("scan", "subject", "emotion") else "right"
        )
    for s in summaries:
        if not s.ok:
            table.add_row(
                s.scan.id,
                s.scan.subject,
                s.scan.emotion,
                f"[red]error: {s.error}[/red]",
                "",
                "",
                "",
                "",
            )
            continue
        texture = "none" if s.texture_size is None else "{}×{}".format(*s.texture_size)
        extent = "×".join(f"{v:.0f}" for v in s.extent_mm)
        table.add_row(
            s.scan.id,
            s.scan.subject,
            s.scan.emotion,
            f"{s.n_points:,}",
            f"{s.n_triangles:,}",
            texture,
            extent,
            f"{s.boundary_edges:,}",
        )
    return table


def _summarise(root: Path) -> int:
    from morphable.dataset import find_scans, summarise

    dataset = find_scans(root)
    with _progress("reading scans") as progress:
        summaries = summarise(dataset, progress=progress)
    _out.print(_summary_table(dataset, summaries))
    bad = [s for s in summaries if not s.ok]
    good = [s for s in summaries if s.ok]
    if good:
        points = np.array([s.n_points for s in good])
        _out.print(
            f"{len(good)} scans read, {len(dataset.subjects)} subjects, emotions "
            f"{', '.join(dataset.emotions)}; vertices per scan {points.min():,}–{points.max():,}"
            f" (mean {points.mean():,.0f})"
        )
    if bad:
        _out.print(f"[red]{len(bad)} scan(s) could not be read[/red]")
    return len(bad)


@app.command()
def info(dataset: Annotated[Path, typer.Argument(help="Dataset folder.")]) -> None:
    """List the scans a folder holds (layout, subject, emotion, size), bad ones flagged."""
    _summarise(dataset)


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
        from morphable.io.model_h5 import read_model_h5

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
) -> None:
    """Detect landmarks on each scan's texture, map them to the mesh, and rank for review.

    Writes <scan id>.pts (iBUG, texture pixels) and <scan id>.mesh.csv (mm) per scan and
    landmarks_qa.csv / .json, worst first. A .pts with a .pts.manual marker beside it
    was corrected by hand and is never overwritten.
    """
    from morphable.dataset import find_scans
    from morphable.landmarks.run import landmark_dataset

    _check_choice("--scheme", scheme, (68, 112))
    _check_choice("--mapping", mapping, ("barycentric", "nearest"))
    data = find_scans(dataset)
    with _progress("landmarking") as update:
        result = landmark_dataset(
            data,
            out=out,
            scheme=scheme,
            mapping=mapping,
            progress=lambda done, total, _id: update(done, total),
        )
    _out.print(
        f"landmarked {result.n_landmarked} of {len(data)} scans; "
        f"{len(result.flagged)} flagged for review"
    )
    for entry in result.flagged[:10]:
        _out.print(f"  review {entry.scan_id}: {'; '.join(entry.reasons)}", markup=False)
    for scan in result.failed:
        _err.print(f"failed {scan.scan_id}: {scan.error}", markup=False, highlight=False)
    for path in result.report_paths:
        _out.print(f"QA report: {path}", markup=False)


@app.command()
def correspond(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder with landmark files.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output folder.")],
    warp: Annotated[
        str, typer.Option(help="tps (thin-plate spline) or pwa (piecewise affine).")
    ] = "tps",
    grid_step: Annotated[float, typer.Option(help="Reference grid spacing, mm.")] = 1.0,
    texture_size: Annotated[int, typer.Option(help="Registered texture width, pixels.")] = 512,
    landmarks: Annotated[
        Path | None, typer.Option(help="Folder of <scan id>.pts files (default: beside scans).")
    ] = None,
    landmark_suffix: Annotated[
        str, typer.Option(help="Landmark file suffix, e.g. .gt.pts for synthetic truth.")
    ] = ".pts",
    mask_margin: Annotated[float, typer.Option(help="Grow the face mask by this many mm.")] = 0.0,
    refine: Annotated[str, typer.Option(help="none or nicp (non-rigid ICP onto the scan).")] = (
        "none"
    ),
    subject_flow: SubjectFlowOption = True,
    landmark_prior: LandmarkPriorOption = True,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    cache: Annotated[
        Path | None, typer.Option(help="Cache folder: a re-run skips finished scans.")
    ] = None,
) -> None:
    """Bring every scan into dense correspondence on one reference topology."""
    from morphable.correspond.run import correspond_dataset
    from morphable.dataset import find_scans

    config = _correspond_config(
        refine=refine,
        warp=warp,
        grid_step=grid_step,
        texture_width=texture_size,
        mask_margin=mask_margin,
        landmarks_dir=landmarks,
        landmark_suffix=landmark_suffix,
        subject_flow=subject_flow,
        landmark_prior=landmark_prior,
    )
    data = find_scans(dataset)
    with _progress("corresponding") as update:
        result = correspond_dataset(
            data,
            out,
            config,
            progress=lambda stage, done, total: update(done, total),
            workers=workers,
            scheduler=scheduler,
            cache=cache,
        )
    coverage = [r["vertex_coverage"] for r in result.registered.values()]
    _out.print(
        f"registered {len(result.registered)} scans onto {result.reference.n_points:,} vertices"
        f" ({len(result.reference.triangles):,} triangles) under {out}; vertex coverage "
        f"min {min(coverage):.3f}, mean {np.mean(coverage):.3f}"
    )
    for scan_id, reason in sorted(result.failed.items()):
        _err.print(f"skipped {scan_id}: {reason}", markup=False, highlight=False)


def _error_table(title: str, rows: dict) -> Table:
    table = Table(title=title)
    for column in ("", "mean mm", "median mm", "95th pct mm", "n"):
        table.add_column(column, justify="right" if column else "left")
    for name, summary in rows.items():
        table.add_row(
            name,
            f"{summary.mean:.3f}",
            f"{summary.median:.3f}",
            f"{summary.p95:.3f}",
            f"{summary.count:,}",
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


@app.command()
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
) -> None:
    """Fit the model to a photograph: landmarks, then a five-stage analysis-by-synthesis
    fit with spherical-harmonics lighting (thesis 7.2.1)."""
    from morphable.fitting.fit import STAGE_NAMES, FitConfig, fit_image, write_fit
    from morphable.io.images import read_image
    from morphable.io.landmarks import read_landmarks
    from morphable.io.model_h5 import read_model_h5

    _check_choice("--camera", camera, ("orthographic", "perspective"))
    _check_choice("--lighting", lighting, ("sh", "phong"))
    face_model = read_model_h5(model)
    photo = read_image(image)
    points = None if landmarks is None else read_landmarks(landmarks, expected=68)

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
    files = write_fit(result, out)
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
    from morphable.io.model_h5 import read_model_h5

    total = len(list(Path(photos).glob("*.png")))
    total = total if limit is None else min(total, limit)
    done = []
    with _progress("fitting") as update:

        def step(name, score) -> None:
            done.append(name)
            update(len(done), total * (2 if dlib else 1))

        evaluation = evaluate_fits(
            photos, read_model_h5(model), dlib=dlib, limit=limit, progress=step
        )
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


@app.command()
def build(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output folder.")],
    group_by: Annotated[
        str, typer.Option(help="emotion, subject or none: one extra model per group.")
    ] = "emotion",
    warp: Annotated[str, typer.Option(help="tps or pwa.")] = "tps",
    grid_step: Annotated[float, typer.Option(help="Reference grid spacing, mm.")] = 1.0,
    texture_size: Annotated[int, typer.Option(help="Registered texture width, pixels.")] = 512,
    landmarks: Annotated[
        Path | None, typer.Option(help="Folder of <scan id> landmark files.")
    ] = None,
    landmark_suffix: Annotated[str, typer.Option(help="Landmark file suffix.")] = ".pts",
    plain_pca: Annotated[
        bool, typer.Option(help="Plain PCA in mm instead of tangent-space PCA.")
    ] = False,
    outlier_fraction: Annotated[
        float, typer.Option(help="Drop this share of the worst-ranked faces.")
    ] = 0.0,
    evaluate: Annotated[
        bool, typer.Option(help="Quality metrics and the thesis's experiments.")
    ] = True,
    refine: Annotated[str, typer.Option(help="none or nicp (non-rigid ICP onto the scan).")] = (
        "none"
    ),
    subject_flow: SubjectFlowOption = True,
    landmark_prior: LandmarkPriorOption = True,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    cache: Annotated[
        bool, typer.Option(help="Keep per-scan results in OUT/cache; a re-run skips them.")
    ] = True,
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
) -> None:
    """Landmark (where missing) -> correspond -> PCA: OUT/model.h5 and OUT/models/<group>.h5."""
    from morphable.model.build import DTYPES, build_dataset

    _check_choice("--group-by", group_by, ("emotion", "subject", "none"))
    _check_choice("--dtype", dtype, DTYPES)
    config = _correspond_config(
        warp=warp,
        grid_step=grid_step,
        texture_width=texture_size,
        landmarks_dir=landmarks,
        landmark_suffix=landmark_suffix,
        refine=refine,
        subject_flow=subject_flow,
        landmark_prior=landmark_prior,
    )
    with _progress("building") as update:
        result = build_dataset(
            dataset,
            out,
            group_by=None if group_by == "none" else group_by,
            correspond_config=config,
            tangent=not plain_pca,
            outlier_fraction=outlier_fraction,
            evaluate=evaluate,
            progress=lambda stage, done, total: update(done, total),
            workers=workers,
            scheduler=scheduler,
            cache=out / "cache" if cache else None,
            dtype=dtype,
            n_components=components,
        )
    groups = ", ".join(f"{name} {count}" for name, count in sorted(result.groups.items()))
    _out.print(
        f"model from {result.n_faces} faces: {result.models['mixed']}"
        + (f"; group models: {groups}" if groups else ""),
        markup=False,
    )
    for scan_id, reason in sorted(result.skipped.items()):
        _err.print(f"skipped {scan_id}: {reason}", markup=False, highlight=False)


@app.command()
def report(
    build_dir: Annotated[Path, typer.Argument(help="Output folder of `morphable build`.")],
    out: Annotated[Path | None, typer.Option("-o", "--out", help="HTML file to write.")] = None,
) -> None:
    """One self-contained HTML report with every figure and table of a build."""
    from morphable.viz.report import write_report

    path = write_report(build_dir, out)
    _out.print(f"report: {path}", markup=False)


@app.command()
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
    from morphable.serve import serve as run_server

    run_server(
        path,
        landmarks=landmarks,
        host=host,
        port=port,
        announce=lambda text: _out.print(text, markup=False),
    )


@app.command()
def demo(
    out: Annotated[Path, typer.Option(help="Where to write the demo.")] = Path("morphable-demo"),
    subjects: Annotated[int, typer.Option(min=2)] = 4,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """The main job on built-in data: synthesise scans, build the models, write the report.

    Synthesises SUBJECTS x (neutral, happy, sad) scans with the built-in procedural head,
    landmarks them with dlib, brings them into dense correspondence, builds the mixed and
    per-emotion models, measures the correspondence against the synthetic truth, and
    writes OUT/build/report.html.
    """
    from morphable.evaluate.correspondence import evaluate_correspondence
    from morphable.model.build import build_dataset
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
    with _progress("landmark, correspond, build") as update:
        result = build_dataset(
            scans,
            built,
            group_by="emotion",
            progress=lambda stage, done, total: update(done, total),
        )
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
    report_path = write_report(built)
    groups = ", ".join(f"{name} ({count} faces)" for name, count in sorted(result.groups.items()))
    _out.print(
        f"mixed model of {result.n_faces} faces: {result.models['mixed']}; "
        f"per-emotion models: {groups}; report: {report_path}",
        markup=False,
    )
    for scan_id, reason in sorted(result.skipped.items()):
        _err.print(f"skipped {scan_id}: {reason}", markup=False, highlight=False)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``morphable`` program."""
    try:
        app(args=argv, prog_name="morphable")
    except MorphableError as error:
        _err.print(f"morphable: error: {error}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(1)
    except OSError as error:  # permissions, disk full, ...: the OS message names the file
        _err.print(f"morphable: error: {error}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(1)

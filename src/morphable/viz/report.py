"""One self-contained HTML report of a model build (``morphable report OUT``).

Reads the artefacts of :func:`morphable.model.build.build_models` (``build.json``, the
``.h5`` models, ``quality.json``, ``experiments.json``, ``projection.npz``,
``outliers.csv``, ``mean_texture.png``), of the correspondence run it was built from
(``correspond.json``, ``registered/<id>.json`` and ``.ply``) and of the landmark stage
(``landmarks_qa.csv`` beside the scans), and writes every figure (base64-embedded PNG) and
table (HTML) into one file with no external assets. Sections, each with an ``id``:
:data:`SECTIONS`. Artefacts a build did not produce (``evaluate=False``, no landmark QA,
no ground truth) are reported as absent.

A build with an identity + expression ``model.h5`` (:mod:`morphable.model.expression`)
gets the ``expression`` section: what ``build.json`` says of it, an expression-transfer
grid (a few subjects' identities from ``coefficients.csv`` with neutral, each named
blendshape and other subjects' training expressions) and the training scans' expression
coefficients and residuals; the held-out evaluation is ``benchmarks/bench_expression.py``'s
(``build`` does not compute it).

Faces are rendered at :data:`~morphable.viz.figures.FACE_SIZE` pixels and laid out as an
HTML grid with a caption under each. A model built from fewer than
:data:`MIN_FACES` faces carries a warning wherever it is shown.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from morphable.correspond.folder import (
    CorrespondFolder,
    is_correspond_folder,
    read_registered,
    read_registered_mesh,
    read_summary,
)
from morphable.errors import MorphableError
from morphable.io.atomic import atomic_write
from morphable.landmarks.qa import qa_csv_cells, read_qa_report
from morphable.model.build_files import (
    BUILD_JSON,
    OUTLIER_COLUMNS,
    OUTLIERS_CSV,
    read_build_summary,
    read_outliers,
)
from morphable.model.coefficients import read_coefficients_csv
from morphable.model.h5 import read_model_h5
from morphable.viz.figures import (
    FACE_SIZE,
    component_renders,
    error_map_figure,
    expression_coefficients_figure,
    expression_transfer_renders,
    face_png,
    figure_png,
    projection_figure,
    quality_figure,
    robust_framing,
    separation_figure,
    variance_figure,
)
from morphable.viz.render import render_mesh

__all__ = ["MIN_FACES", "SECTIONS", "write_report"]

#: section ids, in order
SECTIONS = (
    "dataset",
    "models",
    "components",
    "expression",
    "correspondence",
    "accuracy",
    "landmarks",
    "variance",
    "quality",
    "projection",
    "separation",
    "outliers",
)
_STYLE = """
body { font-family: sans-serif; margin: 2em; max-width: 1720px; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th { background: #eee; } td.text { text-align: left; }
img { max-width: 100%; } h2 { border-bottom: 1px solid #ccc; margin-top: 2em; }
.note { color: #555; font-size: 0.9em; }
.warn { background: #fff3cd; border-left: 4px solid #d39e00; padding: 0.4em 0.8em; }
.faces { display: grid; gap: 0.6em;
  grid-template-columns: repeat(auto-fill, minmax(FACEpx, 1fr)); }
.faces figure { margin: 0; text-align: center; font-size: 0.85em; }
.faces img { width: FACEpx; max-width: 100%; border: 1px solid #ddd; }
.rowlabel { font-weight: bold; margin: 0.8em 0 0.2em; }
""".replace("FACE", str(FACE_SIZE))
#: fewer training faces than this and a model's ±3σ faces extrapolate far beyond its
#: data (torn, implausible shapes): the report says so beside the model
MIN_FACES = 10
#: robust z-score (median, 1.4826 MAD) beyond which a scan's statistic is flagged
FLAG_Z = 3.0
#: vertex coverage below which a registration is flagged (share of reference vertices
#: that had scan data under them)
MIN_COVERAGE = 0.7
#: flagged scans drawn as thumbnails, at most
MAX_THUMBNAILS = 12
#: rows of long tables shown in full; beyond this only the first rows are listed
MAX_TABLE_ROWS = 200
#: subjects (rows) of the expression-transfer grid, at most
TRANSFER_SUBJECTS = 3
#: other subjects' training expressions (columns) of the grid, at most
TRANSFER_SCANS = 3


def _esc(value) -> str:
    return html.escape(str(value))


def _cell(value) -> str:
    if isinstance(value, float):
        if not np.isfinite(value):
            return "<td>–</td>"
        text = f"{value:.4g}" if abs(value) >= 1e-3 or value == 0 else f"{value:.3e}"
        return f"<td>{text}</td>"
    if isinstance(value, int | np.integer):
        return f"<td>{value}</td>"
    return f'<td class="text">{_esc(value)}</td>'


def _table(header: Sequence[str], rows: Iterable[Sequence]) -> str:
    rows = list(rows)
    head = "".join(f"<th>{_esc(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(_cell(v) for v in row) + "</tr>" for row in rows[:MAX_TABLE_ROWS]
    )
    more = ""
    if len(rows) > MAX_TABLE_ROWS:
        more = f'<p class="note">{len(rows) - MAX_TABLE_ROWS} more rows not shown.</p>'
    return f"<table><tr>{head}</tr>{body}</table>{more}"


def _png(data: bytes, alt: str) -> str:
    encoded = base64.b64encode(data).decode("ascii")
    return f'<img alt="{_esc(alt)}" src="data:image/png;base64,{encoded}">'


def _figure(figure, alt: str) -> str:
    return _png(figure_png(figure), alt)


def _load_json(path: Path):
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise MorphableError(f"{path}: unreadable JSON ({error})") from None


def _section(section_id: str, title: str, body: str) -> str:
    return f'<section id="{section_id}"><h2>{_esc(title)}</h2>{body}</section>'


def _dataset_section(build: Mapping) -> str:
    emotions = build.get("emotions", {})
    subjects = {}
    for scan in build.get("scans", []):
        subjects.setdefault(scan["subject"], []).append(scan["emotion"])
    body = _table(
        ["faces", "subjects", "vertices", *[f"{e} faces" for e in emotions]],
        [[build["n_faces"], build["n_subjects"], build["n_points"], *emotions.values()]],
    )
    options = build.get("options", {})
    body += "<p>" + ", ".join(f"{_esc(k)}: {_esc(v)}" for k, v in options.items()) + "</p>"
    skipped = build.get("skipped", [])
    body += f"<h3>Skipped scans ({len(skipped)})</h3>"
    body += (
        _table(["scan", "reason"], [[s["scan"], s["reason"]] for s in skipped])
        if skipped
        else "<p>None.</p>"
    )
    return body


def _models_section(build: Mapping) -> str:
    rows = []
    for name, m in build.get("models", {}).items():
        emotions = ", ".join(f"{k}: {v}" for k, v in m.get("emotions", {}).items())
        rows.append(
            [
                name,
                _few_faces_note(m["n_faces"]),
                m["file"],
                m["n_faces"],
                m["n_subjects"],
                emotions,
                m["n_points"],
                m["n_triangles"],
                m["shape_components"],
                m["colour_components"],
                float(m["shape_total_variance_mm2"]),
            ]
        )
    header = [
        "model",
        "note",
        "file",
        "faces",
        "subjects",
        "emotions",
        "vertices",
        "triangles",
        "shape PCs",
        "texture PCs",
        "shape variance (mm²)",
    ]
    body = _table(header, rows)
    few = [name for name, m in build.get("models", {}).items() if m["n_faces"] < MIN_FACES]
    if few:
        body += _warning(
            f"{', '.join(few)}: built from fewer than {MIN_FACES} faces. Their components "
            "rest on too few examples: the ±3σ faces extrapolate far beyond the training "
            "set (expect torn, implausible shapes) and their quality figures are unreliable."
        )
    return body


def _few_faces_note(n_faces: int) -> str:
    return f"⚠ only {n_faces} faces" if n_faces < MIN_FACES else ""


def _warning(text: str) -> str:
    return f'<p class="warn">⚠ {_esc(text)}</p>'


def _faces_grid(items: Sequence[tuple[str, np.ndarray | bytes | None]]) -> str:
    """An HTML grid of face images (arrays or PNG bytes), a caption under each."""
    cells = []
    for caption, image in items:
        if image is None:
            continue
        data = image if isinstance(image, bytes) else face_png(image)
        cells.append(
            f"<figure>{_png(data, caption)}<figcaption>{_esc(caption)}</figcaption></figure>"
        )
    return f'<div class="faces">{"".join(cells)}</div>'


def _components_section(models: Mapping, build: Mapping, size: int) -> str:
    body = (
        '<p class="note">Per model: the mean, then each leading component at +3σ and −3σ '
        "(thesis eq. 7.1): the texture component on the mean shape, and the shape component "
        "untextured from the front, three-quarter and side; one framing per model.</p>"
    )
    for name, model in models.items():
        n_faces = build.get("models", {}).get(name, {}).get("n_faces", model.n_samples)
        body += f"<h3>{_esc(name)} model ({n_faces} faces)</h3>"
        if n_faces < MIN_FACES:
            body += _warning(
                f"built from {n_faces} faces (fewer than {MIN_FACES}): the ±3σ faces below "
                "lie far outside what the model has seen and can be torn or implausible."
            )
        for label, images in component_renders(model, size=size):
            body += f'<p class="rowlabel">{_esc(label)}</p>'
            body += _faces_grid([(f"{label}: {caption}", image) for caption, image in images])
    return body


def _transfer_plan(model, table):
    """Rows (identities) and columns (expressions) of the expression-transfer grid.

    Rows: the first :data:`TRANSFER_SUBJECTS` subjects of ``coefficients.csv``, each by
    the identity coefficients of its neutral scan (or its first scan); the mean identity
    without a table. Columns: neutral, each named blendshape at weight 1, then up to
    :data:`TRANSFER_SCANS` expressive training scans of subjects not in the rows, by
    their expression coefficients (one per emotion first).
    """
    columns: list = [("neutral", None)]
    columns += [(f"{name} blendshape", {name: 1.0}) for name in model.blendshape_names]
    if table is None or not len(table):
        return [("mean identity", None)], columns
    rows, subjects = [], []
    for subject in dict.fromkeys(table.subjects):
        if len(rows) == TRANSFER_SUBJECTS:
            break
        mine = [j for j, s in enumerate(table.subjects) if s == subject]
        neutral = [j for j in mine if table.emotions[j] == "neutral"]
        j = (neutral or mine)[0]
        rows.append((f"{subject} identity", table.identity[j]))
        subjects.append(subject)
    others = [
        j
        for j, s in enumerate(table.subjects)
        if s not in subjects and table.emotions[j] != "neutral"
    ]
    # one scan per emotion first, then the rest in file order
    firsts = list({table.emotions[j]: j for j in reversed(others)}.values())[::-1]
    chosen = (firsts + [j for j in others if j not in firsts])[:TRANSFER_SCANS]
    columns += [(f"{table.ids[j]}'s expression", table.expression[j]) for j in sorted(chosen)]
    return rows, columns


def _expression_section(build_dir: Path, build: Mapping, size: int) -> str:
    summary = build.get("expression")
    if not summary:
        return (
            "<p>No expression model in this build: it needs subjects with a neutral scan "
            "and another (and is not built with <code>--no-expression</code>).</p>"
        )
    model = read_model_h5(build_dir / summary["file"])
    if not model.has_expression:
        return f"<p>{_esc(summary['file'])} has no expression part.</p>"
    rows = [
        ["identity faces (neutral scans)", summary.get("identity_faces")],
        ["expression offsets (scans minus their subject's neutral)",
         summary.get("expression_offsets")],
        ["identity shape / texture components",
         f"{summary.get('identity_shape_components')} / "
         f"{summary.get('identity_colour_components')}"],
        ["expression components", summary.get("expression_components")],
        ["expression total variance (mm²)", summary.get("expression_total_variance_mm2")],
        ["named blendshapes", ", ".join(summary.get("blendshapes", [])) or "none"],
        ["subjects with an estimated neutral",
         ", ".join(summary.get("subjects_with_estimated_neutral", [])) or "none"],
        ["identity consistency, in-sample (0 by construction)",
         summary.get("identity_consistency_in_sample")],
        ["mean residual of the training scans' joint projection (mm)",
         summary.get("residual_mm_mean")],
        ["colour", summary.get("colour_expression", "")],
        ["eos files", summary.get("eos") if isinstance(summary.get("eos"), str)
         else ", ".join(summary.get("eos", []))],
    ]  # fmt: skip
    body = (
        f'<p class="note">{_esc(summary["file"])}: identity (shape and texture PCA of the '
        "neutral scans) and expression (PCA of each scan minus its subject's neutral, mm), "
        "BFM 2017's layout (docs/expression.md).</p>"
    )
    body += _table(["", "value"], rows)
    table = None
    csv = build_dir / summary.get("coefficients", "coefficients.csv")
    try:
        table = read_coefficients_csv(csv)
    except MorphableError as error:
        body += _warning(f"{error}: the grid uses the mean identity")
    if table is not None and (
        table.identity.shape[1] != model.shape.n_components
        or table.expression.shape[1] != model.expression.n_components
    ):
        body += _warning(f"{csv.name} does not match {summary['file']}: not used")
        table = None
    identities, expressions = _transfer_plan(model, table)
    body += (
        "<h3>Expression transfer</h3>"
        '<p class="note">Rows: a subject\'s identity (the identity coefficients of its '
        "neutral scan in coefficients.csv, without its overall scale); columns: no "
        "expression, each emotion's blendshape (its mean offset from neutral, weight 1) and "
        "the expression coefficients of other subjects' training scans. Shape untextured, "
        "front, one framing for all.</p>"
    )
    grid = ""
    for label, images in expression_transfer_renders(model, identities, expressions, size=size):
        grid += f'<p class="rowlabel">{_esc(label)}</p>' + _faces_grid(images)
    body += f'<div id="expression-transfer">{grid}</div>'
    if table is not None:
        body += "<h3>Training scans' expression coefficients</h3>"
        body += _figure(expression_coefficients_figure(table), "expression coefficients")
    body += (
        '<p class="note">Held-out figures (reconstruction against the mixed model, identity '
        "consistency, principal angles, emotion classification) are measured by "
        "<code>benchmarks/bench_expression.py</code>, not by the build; see "
        "docs/expression.md.</p>"
    )
    return body


def _quality_tables(quality: Mapping) -> str:
    body = ""
    for part, label in (("shape", "shape (mm)"), ("colour", "texture (RGB, [0, 1])")):
        for metric in ("compactness", "generalisation", "specificity"):
            rows = []
            for name, entry in quality.items():
                curve = entry.get(part, {}).get(metric)
                if not curve:
                    continue
                for k, v, e in zip(
                    curve["n_components"], curve["values"], curve["standard_errors"], strict=True
                ):
                    rows.append([name, int(k), float(v), float("nan") if e is None else float(e)])
            if rows:
                body += f"<h3>{_esc(metric.capitalize())}, {_esc(label)}</h3>"
                body += _table(["model", "components", metric, "standard error"], rows)
    return body


def _projection_examples(path: Path, cases: Sequence[Mapping]):
    with np.load(path) as z:
        index = json.loads(str(z["index"]))
        triangles = z["triangles"]
        examples = []
        for j, entry in enumerate(index):
            case = next(
                (c for c in cases if c["model"] == entry["model"] and c["face"] == entry["scan"]),
                None,
            )
            title = f"{entry['model']} model, {entry['emotion']} face {entry['scan']}"
            if case is not None:
                title += f"\ne_s = {case['e_shape']:.2e}, e_t = {case['e_colour']:.2e}"
            example = {
                "title": title,
                "model": entry["model"],
                "points": z[f"points_{j}"].astype(np.float64),
                "reconstruction": z[f"reconstruction_{j}"].astype(np.float64),
            }
            if f"colours_{j}" in z:
                example["colours"] = z[f"colours_{j}"].astype(np.float64)
                example["colour_reconstruction"] = z[f"colour_reconstruction_{j}"].astype(
                    np.float64
                )
            examples.append(example)
    return examples, triangles


def _projection_section(build_dir: Path, experiments: Mapping | None) -> str:
    if not experiments or not experiments.get("projection"):
        return "<p>No projection experiment in this build.</p>"
    projection = experiments["projection"]
    body = (
        '<p class="note">Thesis 7.2: three faces held out of each model, the model rebuilt '
        "from the other k − 3 and every held-out face it did not train on projected onto "
        "its k − 4 components. e = ⟨error|error⟩ / ⟨F_out|F_out⟩ (eq. 7.16); the centred "
        "columns divide by |F_out − F_m|² instead.</p>"
    )
    header = [
        "model",
        "held-out emotion",
        "faces",
        "trained on",
        "components",
        "e_s",
        "e_t",
        "e_s centred",
        "e_t centred",
        "mean error (mm)",
        "mean texture error",
    ]
    keys = [
        "model",
        "emotion",
        "n_faces",
        "n_train",
        "n_components",
        "e_shape",
        "e_colour",
        "e_shape_centred",
        "e_colour_centred",
        "mean_error_mm",
        "mean_colour_error",
    ]
    body += _table(header, [[row[k] for k in keys] for row in projection["table"]])
    held = projection.get("held_out", {})
    body += _table(["model", "held-out faces"], [[k, ", ".join(v)] for k, v in held.items()])
    npz = build_dir / "projection.npz"
    if npz.is_file():
        examples, triangles = _projection_examples(npz, projection.get("cases", []))
        for model in dict.fromkeys(e["model"] for e in examples):
            mine = [e for e in examples if e["model"] == model]
            body += f"<h3>Projections onto the {_esc(model)} model</h3>"
            body += _figure(projection_figure(mine, triangles), f"projection {model}")
    return body


def _separation_section(experiments: Mapping | None) -> str:
    separation = (experiments or {}).get("emotion_separation")
    if not separation:
        return "<p>No emotion separation (fewer than two emotions, or not evaluated).</p>"
    body = (
        '<p class="note">Training faces projected onto the mixed model. Per component: '
        "Fisher ratio of the emotion labels and one-vs-rest AUC (Mann–Whitney, from ranks); "
        "a component's sign is arbitrary, so AUC and 1 − AUC separate equally well.</p>"
    )
    for part in ("shape", "colour"):
        table = separation.get(part) or []
        if not table:
            continue
        header = list(table[0])
        body += f"<h3>{'Shape' if part == 'shape' else 'Texture'} components</h3>"
        body += _figure(separation_figure(table, title=part), f"separation {part}")
        body += _table(header, [[row[h] for h in header] for row in table])
    return body


def _outliers_section(build_dir: Path, build: Mapping) -> str:
    path = build_dir / OUTLIERS_CSV
    if not path.is_file():
        return "<p>No outlier ranking (fewer than four faces).</p>"
    rows = read_outliers(path)
    dropped = build.get("dropped_outliers", [])
    body = (
        '<p class="note">Faces ranked by the norm of their whitened coefficients in the '
        "leading subspace of a model of all faces (LSFM's screening); worst first. "
        f"Dropped: {len(dropped)}.</p>"
    )
    parsed = [
        [
            r.rank,
            r.scan,
            r.subject,
            r.emotion,
            r.shape_score,
            float("nan") if r.colour_score is None else r.colour_score,
            "yes" if r.dropped else "",
        ]
        for r in rows
    ]
    return body + _table(list(OUTLIER_COLUMNS), parsed)


def _robust_z(values: np.ndarray) -> np.ndarray:
    """(v - median) / (1.4826 MAD), 0 where the spread is zero."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return values
    median = np.median(values)
    spread = 1.4826 * np.median(np.abs(values - median))
    if spread <= 0:
        return np.zeros_like(values)
    return (values - median) / spread


def _unobserved_share(record: Mapping, n_points: int) -> float:
    """Share of the face no scan data was observed under: the registered record's
    ``filled_vertices`` (:class:`~morphable.correspond.folder.RegisteredRecord`) over the
    reference's ``n_points``; NaN for a record without them."""
    if "filled_vertices" not in record:
        return float("nan")
    return len(record["filled_vertices"]) / max(n_points, 1)


def _correspondence_records(build: Mapping) -> tuple[Path, list[dict]]:
    folder = Path(build.get("correspond_dir", ""))
    if not folder.name or not is_correspond_folder(folder):
        return folder, []
    records = []
    paths = CorrespondFolder(folder)
    for entry in read_summary(paths).registered:
        present = paths.registered_record(entry["scan"]).is_file()
        detail = read_registered(paths, entry["scan"]).as_dict() if present else {}
        records.append({**detail, **entry})
    return folder, records


def _thumbnail(folder: Path, record: Mapping, size: int) -> np.ndarray | None:
    """The registered face of a record, frontal in the aligned frame (None if unreadable)."""
    from morphable.transforms.similarity import Similarity

    try:
        mesh = read_registered_mesh(folder, record["scan"])
    except (MorphableError, OSError, ValueError):
        return None
    if "to_aligned" in record:
        mesh = mesh.with_points(Similarity.from_dict(record["to_aligned"]).apply(mesh.points))
    return render_mesh(mesh, size=size, framing=robust_framing(mesh))


def _correspondence_section(build_dir: Path, build: Mapping, n_points: int, size: int) -> str:
    folder, records = _correspondence_records(build)
    if not records:
        return f"<p>No correspondence record found ({_esc(folder / 'correspond.json')}).</p>"
    coverage = np.array([float(r.get("vertex_coverage", np.nan)) for r in records])
    texture = np.array([float(r.get("texture_coverage", np.nan)) for r in records])
    unobserved = np.array([_unobserved_share(r, n_points) for r in records])
    distance = np.array([float(r.get("procrustes_distance_mm", np.nan)) for r in records])
    missing = np.array([len(r.get("missing_landmarks", [])) for r in records])
    scores = _outlier_scores(build_dir)
    implausible = np.array([scores.get(r["scan"], np.nan) for r in records])
    flags: dict[str, list[str]] = {r["scan"]: [] for r in records}
    for k, r in enumerate(records):
        if coverage[k] < MIN_COVERAGE:
            flags[r["scan"]].append(f"vertex coverage {coverage[k]:.2f} < {MIN_COVERAGE}")
    for values, what in (
        (distance, "landmark Procrustes distance"),
        (implausible, "face-space score"),
    ):
        finite = np.isfinite(values)
        z = np.full(len(values), np.nan)
        z[finite] = _robust_z(values[finite])
        for k in np.flatnonzero(finite & (z > FLAG_Z)):
            flags[records[k]["scan"]].append(f"{what} {values[k]:.3g} (robust z {z[k]:.1f})")
    n_flagged = sum(1 for v in flags.values() if v)
    body = (
        '<p class="note">Per registered scan: vertex coverage (share of reference vertices '
        "with scan data under them; the rest were filled from the template), texture coverage, "
        "the unobserved share where the correspondence stage records it, the landmark "
        "Procrustes distance to the mean, missing landmarks and the face-space score of the "
        f"outlier screening (whitened shape coefficients, outliers.csv). Flagged: coverage "
        f"below {MIN_COVERAGE}, or a distance or score more than {FLAG_Z:g} robust standard "
        "deviations (1.4826 MAD) above the median: an implausible face.</p>"
    )
    body += _table(
        [
            "scans",
            "coverage min",
            "coverage mean",
            "texture coverage mean",
            "unobserved mean",
            "flagged",
        ],
        [
            [
                len(records),
                _finite_stat(np.min, coverage),
                _finite_stat(np.mean, coverage),
                _finite_stat(np.mean, texture),
                _finite_stat(np.mean, unobserved),
                n_flagged,
            ]
        ],
    )
    if not np.isfinite(unobserved).any():
        body += '<p class="note">This correspondence run records no unobserved share.</p>'
    order = sorted(range(len(records)), key=lambda k: (not flags[records[k]["scan"]], coverage[k]))
    rows = [
        [
            records[k]["scan"],
            float(coverage[k]),
            float(texture[k]),
            float(unobserved[k]),
            float(distance[k]),
            int(missing[k]),
            float(implausible[k]),
            "; ".join(flags[records[k]["scan"]]),
        ]
        for k in order
    ]
    body += _table(
        [
            "scan",
            "vertex coverage",
            "texture coverage",
            "unobserved",
            "Procrustes distance (mm)",
            "missing landmarks",
            "face-space score",
            "flagged because",
        ],
        rows,
    )
    flagged = [records[k] for k in order if flags[records[k]["scan"]]][:MAX_THUMBNAILS]
    if flagged:
        body += f"<h3>Flagged scans ({n_flagged}), registered faces</h3>"
        body += _faces_grid(
            [
                (f"{r['scan']}: {'; '.join(flags[r['scan']])}", _thumbnail(folder, r, size))
                for r in flagged
            ]
        )
    else:
        body += "<p>No scan flagged.</p>"
    return body


def _finite_stat(statistic, values: np.ndarray) -> float:
    """``statistic`` of the finite values, NaN when there is none."""
    finite = values[np.isfinite(values)]
    return float(statistic(finite)) if finite.size else float("nan")


def _outlier_scores(build_dir: Path) -> dict[str, float]:
    path = build_dir / OUTLIERS_CSV
    if not path.is_file():
        return {}
    return {row.scan: row.shape_score for row in read_outliers(path)}


def _accuracy_section(models: Mapping, accuracy, size: int) -> str:
    if accuracy is None:
        return (
            "<p>No ground truth given (<code>morphable report BUILD --truth SCANS</code> "
            "measures a synthetic dataset's correspondence).</p>"
        )
    rows = [
        ["surface distance", accuracy.surface],
        ["dense correspondence error", accuracy.correspondence],
        *[[f"correspondence error, {name}", e] for name, e in accuracy.by_region.items()],
        *[[f"correspondence error, {name} faces", e] for name, e in accuracy.by_emotion.items()],
    ]
    body = (
        f'<p class="note">Against the synthetic ground truth, {accuracy.n_scans} scans, mm. '
        "Regions: each reference vertex belongs to the nearest landmark group within "
        "15 mm of it on the true mean face.</p>"
    )
    body += _table(
        ["", "mean (mm)", "median (mm)", "95th percentile (mm)", "values"],
        [[name, e.mean, e.median, e.p95, e.count] for name, e in rows],
    )
    if accuracy.vertex_error is not None and "mixed" in models:
        mean = models["mixed"].instance()
        if len(accuracy.vertex_error) == mean.n_points:
            figure = error_map_figure(
                mean, accuracy.vertex_error, accuracy.vertex_region, size=size
            )
            body += "<h3>Mean correspondence error per vertex, on the mean face</h3>"
            body += _figure(figure, "correspondence error heat map")
    return body


def _find_landmark_qa(build: Mapping, records: Sequence[Mapping]) -> Path | None:
    """``landmarks_qa.csv`` of the scans: in the landmark folder, else beside the scans
    (the folders above every scan, nearest first)."""
    import os

    sources = [str(r["source"]) for r in records if r.get("source")]
    candidates = []
    landmarks_dir = build.get("options", {}).get("landmarks_dir")
    if landmarks_dir:
        candidates.append(Path(landmarks_dir))
    if sources:
        common = Path(os.path.commonpath([str(Path(s).parent) for s in sources]))
        candidates += [common, *common.parents][:4]
    for folder in candidates:
        if (folder / "landmarks_qa.csv").is_file():
            return folder / "landmarks_qa.csv"
    return None


def _landmarks_section(build: Mapping, records: Sequence[Mapping]) -> str:
    path = _find_landmark_qa(build, records)
    if path is None:
        return "<p>No landmark QA report (landmarks_qa.csv) found beside the scans.</p>"
    try:
        entries = read_qa_report(path)
    except MorphableError as error:  # FormatError: named file, row and column
        return f"<p>Landmark QA report unreadable: {_esc(error)}</p>"
    rows = [qa_csv_cells(e) for e in entries]
    header = list(rows[0]) if rows else []
    flagged = [e for e in entries if e.flagged]
    body = (
        f'<p class="note">{_esc(path)}: the landmark stage\'s ranking, worst first, as '
        "written (what is flagged and why is the landmark stage's; review flagged scans "
        "with <code>morphable serve</code>).</p>"
    )
    body += _table(["scans", "flagged"], [[len(rows), len(flagged)]])
    body += _table(header, [[_number(r.get(h, "")) for h in header] for r in rows])
    return body


def _number(text: str):
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def write_report(
    build_dir: Path, out_html: Path | None = None, *, accuracy=None, face_size: int = FACE_SIZE
) -> Path:
    """Write the HTML report of a build folder (module docstring).

    Parameters
    ----------
    build_dir : Path
        Output folder of :func:`morphable.model.build.build_models`.
    out_html : Path, optional
        Destination; default ``build_dir / "report.html"``.
    accuracy : CorrespondenceEvaluation, optional
        The build's correspondence measured against ground truth
        (:func:`morphable.evaluate.correspondence.evaluate_correspondence`): its
        summaries by region and a heat map of the per-vertex error on the mean face.
    face_size : int
        Side of every face render, pixels (:data:`~morphable.viz.figures.FACE_SIZE`).

    Returns
    -------
    Path
        The file written (atomically).

    Raises
    ------
    MorphableError
        ``build.json`` is missing or unreadable, or a model file is bad.
    """
    build_dir = Path(build_dir)
    build = read_build_summary(build_dir / BUILD_JSON)
    target = Path(out_html) if out_html is not None else build_dir / "report.html"
    models = {name: read_model_h5(build_dir / m["file"]) for name, m in build["models"].items()}
    quality = _load_json(build_dir / "quality.json")
    experiments = _load_json(build_dir / "experiments.json")

    parts = [_section("dataset", "Dataset", _dataset_section(build))]
    models_body = _models_section(build)
    texture = build_dir / "mean_texture.png"
    if texture.is_file():
        models_body += "<h3>Mean texture (reference UV layout)</h3>"
        models_body += _png(texture.read_bytes(), "mean texture")
    parts.append(_section("models", "Models", models_body))
    parts.append(
        _section(
            "components",
            "Mean and principal components (±3σ, eq. 7.1)",
            _components_section(models, build, face_size),
        )
    )
    parts.append(
        _section(
            "expression",
            "Identity and expression",
            _expression_section(build_dir, build, face_size),
        )
    )
    _, records = _correspondence_records(build)
    parts.append(
        _section(
            "correspondence",
            "Correspondence quality",
            _correspondence_section(build_dir, build, int(build.get("n_points", 0)), face_size),
        )
    )
    parts.append(
        _section(
            "accuracy",
            "Accuracy against ground truth",
            _accuracy_section(models, accuracy, face_size),
        )
    )
    parts.append(_section("landmarks", "Landmark quality", _landmarks_section(build, records)))
    parts.append(
        _section(
            "variance",
            "Cumulative variance (fig. 7.5)",
            _figure(variance_figure(models), "cumulative variance"),
        )
    )
    if quality:
        quality_body = _figure(quality_figure(quality), "quality curves") + _quality_tables(quality)
    else:
        quality_body = "<p>No quality metrics in this build.</p>"
    parts.append(_section("quality", "Compactness, generalisation and specificity", quality_body))
    parts.append(
        _section(
            "projection",
            "Projection onto out-of-sample faces (7.2)",
            _projection_section(build_dir, experiments),
        )
    )
    parts.append(
        _section(
            "separation", "Emotion separation of the mixed model", _separation_section(experiments)
        )
    )
    parts.append(_section("outliers", "Outliers", _outliers_section(build_dir, build)))
    document = (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f"<title>morphable model report</title><style>{_STYLE}</style></head><body>"
        f"<h1>Morphable model report</h1>"
        f'<p class="note">Built from {_esc(build.get("correspond_dir", ""))}.</p>'
        + "".join(parts)
        + "</body></html>\n"
    )
    with atomic_write(target, "w", encoding="utf-8") as handle:
        handle.write(document)
    return target

"""One self-contained HTML report of a model build (``morphable report OUT``).

Reads the artefacts of :func:`morphable.model.build.build_models` (``build.json``, the
``.h5`` models, ``quality.json``, ``experiments.json``, ``projection.npz``,
``outliers.csv``, ``mean_texture.png``) and writes every figure (base64-embedded PNG) and
table (HTML) into one file with no external assets. Sections, each with an ``id``:
``dataset``, ``models``, ``components``, ``variance``, ``quality``, ``projection``,
``separation``, ``outliers``. Artefacts a build did not produce (``evaluate=False``)
are reported as absent.
"""

from __future__ import annotations

import base64
import csv
import html
import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from morphable.errors import MorphableError
from morphable.io.atomic import atomic_write
from morphable.io.model_h5 import read_model_h5
from morphable.viz.figures import (
    components_figure,
    figure_png,
    projection_figure,
    quality_figure,
    separation_figure,
    variance_figure,
)

__all__ = ["SECTIONS", "write_report"]

#: section ids, in order
SECTIONS = (
    "dataset",
    "models",
    "components",
    "variance",
    "quality",
    "projection",
    "separation",
    "outliers",
)
_STYLE = """
body { font-family: sans-serif; margin: 2em; max-width: 1250px; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th { background: #eee; } td.text { text-align: left; }
img { max-width: 100%; } h2 { border-bottom: 1px solid #ccc; margin-top: 2em; }
.note { color: #555; font-size: 0.9em; }
"""
#: rows of long tables shown in full; beyond this only the first rows are listed
MAX_TABLE_ROWS = 200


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
    return _table(header, rows)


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
    path = build_dir / "outliers.csv"
    if not path.is_file():
        return "<p>No outlier ranking (fewer than four faces).</p>"
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    dropped = build.get("dropped_outliers", [])
    body = (
        '<p class="note">Faces ranked by the norm of their whitened coefficients in the '
        "leading subspace of a model of all faces (LSFM's screening); worst first. "
        f"Dropped: {len(dropped)}.</p>"
    )
    parsed = []
    for row in rows[1:]:
        parsed.append(
            [
                int(row[0]),
                row[1],
                row[2],
                row[3],
                float(row[4]),
                float(row[5]) if row[5] else float("nan"),
                "yes" if row[6] == "1" else "",
            ]
        )
    return body + _table(rows[0], parsed)


def write_report(build_dir: Path, out_html: Path | None = None) -> Path:
    """Write the HTML report of a build folder (module docstring).

    Parameters
    ----------
    build_dir : Path
        Output folder of :func:`morphable.model.build.build_models`.
    out_html : Path, optional
        Destination; default ``build_dir / "report.html"``.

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
    build = _load_json(build_dir / "build.json")
    if build is None:
        raise MorphableError(f"{build_dir / 'build.json'}: not found (run `morphable build`)")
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
    components = "".join(
        f"<h3>{_esc(name)} model</h3>"
        + _figure(components_figure(model, title=f"{name} model"), f"components {name}")
        for name, model in models.items()
    )
    parts.append(_section("components", "Mean and principal components (±3σ, eq. 7.1)", components))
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

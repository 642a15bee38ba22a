"""The HTML report (and figures) of a build made from a small fabricated correspondence run."""

from __future__ import annotations

import base64
import html
import json
import re
from pathlib import Path

import numpy as np
import pytest

from morphable.errors import MorphableError
from morphable.geometry import TexturedMesh
from morphable.io import write_mesh
from morphable.model.build import BuildConfig, build_models
from morphable.transforms.similarity import Similarity
from morphable.viz.figures import (
    components_figure,
    error_colours,
    figure_png,
    variance_figure,
)
from morphable.viz.report import SECTIONS, write_report

EMOTIONS = ("neutral", "happy", "sad")


def _grid(rows=15, cols=13):
    u, v = np.meshgrid(np.linspace(0, 1, cols), np.linspace(0, 1, rows))
    uv = np.stack([u, v], -1).reshape(-1, 2)
    tris = []
    for r in range(rows - 1):
        for c in range(cols - 1):
            a, b, d, e = r * cols + c, r * cols + c + 1, (r + 1) * cols + c, (r + 1) * cols + c + 1
            tris += [[a, b, e], [a, e, d]]
    return uv, np.array(tris)


def _fake_correspond(folder: Path, subjects: int = 6) -> None:
    """A correspondence folder as ``morphable correspond`` writes it, from a height field."""
    rng = np.random.default_rng(3)
    uv, tris = _grid()
    x, y = (uv[:, 0] - 0.5) * 120, (uv[:, 1] - 0.5) * 160
    base = np.stack([x, y, 30 * np.exp(-(x**2 + y**2) / 2000)], 1)
    identity = rng.normal(size=(3, len(uv), 3)) * [1, 1, 3]
    mouth = np.exp(-(x**2 + (y + 40) ** 2) / 300)[:, None]
    offsets = {"neutral": 0.0, "happy": mouth * [0, 6, 4], "sad": mouth * [0, -6, 2]}
    records = []
    for s in range(subjects):
        who = base + np.tensordot(rng.normal(size=3), identity, axes=1)
        skin = rng.uniform(0.3, 0.8, size=3)
        for emotion in EMOTIONS:
            scan_id = f"S{s:02d}/{emotion.capitalize()}/000"
            aligned = who + offsets[emotion] + 0.1 * rng.normal(size=base.shape)
            to_aligned = Similarity(np.eye(3), 1.0 + 0.01 * s, np.array([s, -s, 2.0 * s]))
            points = to_aligned.inverse().apply(aligned)
            colours = np.clip(skin + 0.05 * rng.normal(size=(len(uv), 3)), 0, 1)
            texture = np.clip(skin * 255 + rng.normal(size=(32, 24, 3)) * 5, 0, 255)
            mesh = TexturedMesh(
                points,
                tris,
                uv=uv,
                texture=texture.astype(np.uint8),
                colours=np.rint(colours * 255).astype(np.uint8),
            )
            target = folder / "registered" / f"{scan_id}.ply"
            write_mesh(target, mesh)
            record = {
                "scan": scan_id,
                "subject": f"S{s:02d}",
                "emotion": emotion,
                "source": str(folder.parent / "scans" / f"{scan_id}.obj"),
                "to_aligned": to_aligned.to_dict(),
                # one scan barely covered: the correspondence QA must flag it
                "vertex_coverage": 0.4 if (s, emotion) == (1, "sad") else 0.95,
                "texture_coverage": 0.9,
                "procrustes_distance_mm": 1.0 + 0.01 * s,
                "missing_landmarks": [],
            }
            detail = {**record, "filled_vertices": [0, 1, 2]}
            target.with_suffix(".json").write_text(json.dumps(detail))
            records.append(record)
    write_mesh(folder / "reference.ply", TexturedMesh(base, tris, uv=uv))
    (folder / "reference.json").write_text(json.dumps({"landmark_vertices": [0, 7, 100]}))
    failed = [{"scan": "S99/Happy/000", "reason": "landmark file not found"}]
    (folder / "correspond.json").write_text(json.dumps({"registered": records, "failed": failed}))


#: small renders keep the tests fast; the default size is checked on its own
SIZE = 48


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("report")
    _fake_correspond(root / "corr")
    qa = root / "scans" / "landmarks_qa.csv"
    qa.parent.mkdir()
    qa.write_text(
        "scan_id,flagged,source,residual,robust_z,n_off_surface,reasons\n"
        "S03/Sad/000,True,texture,0.9,4.2,3,eye points off the surface\n"
        "S00/Happy/000,False,texture,0.1,0.1,0,\n"
    )
    build_models(root / "corr", root / "build", BuildConfig(outlier_fraction=0.1))
    return root / "build"


def _images(document: str) -> list[bytes]:
    found = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', document)
    return [base64.b64decode(s) for s in found]


def test_report_has_every_section_and_embedded_images(build_dir):
    target = write_report(build_dir, face_size=SIZE)
    assert target == build_dir / "report.html"
    assert not list(build_dir.glob("*.tmp*"))  # written atomically, nothing left over
    document = target.read_text(encoding="utf-8")
    for section in SECTIONS:
        assert f'<section id="{section}">' in document
    images = _images(document)
    # mean texture, 4 x 28 component faces, thumbnails, variance, quality, projections...
    assert len(images) >= 4 * 28 + 8
    assert all(image.startswith(b"\x89PNG\r\n\x1a\n") for image in images)
    assert "http://" not in document and "https://" not in document  # no external assets
    assert "<link" not in document and "<script" not in document
    # tables: the dataset, the skipped scan, every model, projection cells, outliers
    assert "S99/Happy/000" in document and "landmark file not found" in document
    for name in ("mixed", "neutral", "happy", "sad"):
        assert f'<td class="text">{name}</td>' in document
    experiments = json.loads((build_dir / "experiments.json").read_text())
    for row in experiments["projection"]["table"]:
        assert f"{row['e_shape']:.3e}" in document or f"{row['e_shape']:.4g}" in document
    summary = json.loads((build_dir / "build.json").read_text())
    assert len(summary["dropped_outliers"]) == 2  # ceil(0.1 * 18)
    for scan in summary["dropped_outliers"]:
        assert scan in document


def test_missing_build_and_explicit_destination(tmp_path):
    with pytest.raises(MorphableError, match="build.json"):
        write_report(tmp_path)


def test_report_without_evaluation(tmp_path):
    _fake_correspond(tmp_path / "corr", subjects=2)
    build_models(tmp_path / "corr", tmp_path / "b", BuildConfig(evaluate=False))
    target = write_report(tmp_path / "b", tmp_path / "elsewhere" / "r.html", face_size=SIZE)
    assert target == tmp_path / "elsewhere" / "r.html"
    document = target.read_text(encoding="utf-8")
    assert "No projection experiment" in document and "No quality metrics" in document
    for section in SECTIONS:
        assert f'<section id="{section}">' in document


def test_figures_are_png_and_error_colours_span_the_map(build_dir):
    from morphable.model.h5 import read_model_h5

    model = read_model_h5(build_dir / "model.h5")
    png = figure_png(components_figure(model, size=64))
    assert png.startswith(b"\x89PNG")
    assert figure_png(variance_figure({"mixed": model})).startswith(b"\x89PNG")
    colours = error_colours(np.array([0.0, 1.0, 5.0]), 1.0)
    assert colours.shape == (3, 3) and np.allclose(colours[1], colours[2])  # clipped at vmax
    assert colours[0].sum() < colours[1].sum()


def test_faces_are_at_least_400_px_with_captions_not_a_suptitle(build_dir):
    from morphable.model.h5 import read_model_h5
    from morphable.viz.figures import FACE_SIZE, component_renders

    assert FACE_SIZE >= 400
    model = read_model_h5(build_dir / "model.h5")
    rows = component_renders(model, n_components=1)
    assert [label for label, _ in rows] == ["mean", "+3σ PC1", "-3σ PC1"]
    for _, images in rows:
        assert [caption for caption, _ in images] == [
            "texture",
            "shape, front",
            "shape, three quarter",
            "shape, side",
        ]
        assert all(image.shape == (FACE_SIZE, FACE_SIZE, 3) for _, image in images)
    document = write_report(build_dir, face_size=SIZE).read_text(encoding="utf-8")
    assert "<figcaption>+3σ PC1: shape, front</figcaption>" in document
    assert f"minmax({FACE_SIZE}px" in document and f"width: {FACE_SIZE}px" in document


def test_models_from_fewer_than_10_faces_carry_a_warning(build_dir):
    from morphable.viz.report import MIN_FACES

    document = write_report(build_dir, face_size=SIZE).read_text(encoding="utf-8")
    build = json.loads((build_dir / "build.json").read_text())
    small = [n for n, m in build["models"].items() if m["n_faces"] < MIN_FACES]
    assert small == ["neutral", "happy", "sad"] or sorted(small) == ["happy", "neutral", "sad"]
    for name in small:
        n = build["models"][name]["n_faces"]
        assert f"⚠ only {n} faces" in document
        assert f'{name} model ({n} faces)</h3><p class="warn">' in document
    mixed = build["models"]["mixed"]["n_faces"]
    assert f'mixed model ({mixed} faces)</h3><p class="rowlabel">' in document  # no warning


def _section_text(document: str, section: str) -> str:
    start = document.index(f'<section id="{section}">')
    return document[start : document.index("</section>", start)]


def test_correspondence_section_flags_scans_with_thumbnails(build_dir):
    document = write_report(build_dir, face_size=SIZE).read_text(encoding="utf-8")
    section = _section_text(document, "correspondence")
    assert "vertex coverage 0.40 &lt; 0.7" in section  # the barely covered scan, and why
    assert "S01/Sad/000: vertex coverage" in section  # its thumbnail's caption
    assert len(_images(section)) >= 1
    # unobserved share read from the registered JSON (3 filled vertices)
    n_points = json.loads((build_dir / "build.json").read_text())["n_points"]
    assert f"{3 / n_points:.4g}" in section


def test_landmark_section_reads_the_qa_report_beside_the_scans(build_dir):
    document = write_report(build_dir, face_size=SIZE).read_text(encoding="utf-8")
    section = _section_text(document, "landmarks")
    assert "landmarks_qa.csv" in section and "eye points off the surface" in section
    assert "<td>2</td><td>1</td>" in section  # 2 scans, 1 flagged


def test_accuracy_section_draws_a_heat_map_when_truth_is_given(build_dir, tmp_path):
    from morphable.evaluate.correspondence import (
        OTHER_REGION,
        CorrespondenceEvaluation,
        ErrorSummary,
    )

    document = write_report(build_dir, face_size=SIZE).read_text(encoding="utf-8")
    assert "No ground truth given" in _section_text(document, "accuracy")
    n = json.loads((build_dir / "build.json").read_text())["n_points"]
    errors = np.linspace(0.0, 3.0, n)
    regions = np.where(np.arange(n) < n // 2, "nose", OTHER_REGION)
    summary = ErrorSummary.of(errors)
    accuracy = CorrespondenceEvaluation(
        surface=ErrorSummary.of(errors / 10),
        surface_covered=ErrorSummary.of(errors / 10),
        correspondence=summary,
        by_region={"nose": ErrorSummary.of(errors[: n // 2]), OTHER_REGION: summary},
        by_emotion={"happy": summary},
        per_scan={},
        n_scans=18,
        vertex_error=errors,
        vertex_region=regions,
    )
    target = write_report(build_dir, tmp_path / "r.html", accuracy=accuracy, face_size=SIZE)
    section = _section_text(target.read_text(encoding="utf-8"), "accuracy")
    assert "correspondence error, nose" in section
    assert f"{summary.mean:.4g}" in section
    assert len(_images(section)) == 1  # the heat map


def _decoded(png: bytes) -> np.ndarray:
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)


def test_expression_section_has_a_transfer_grid_of_identities_and_expressions(build_dir):
    from morphable.model.coefficients import read_coefficients_csv

    document = write_report(build_dir, face_size=SIZE).read_text(encoding="utf-8")
    section = _section_text(document, "expression")
    grid = section[section.index('<div id="expression-transfer">') :]
    grid = grid[: grid.index("<h3>")]
    table = read_coefficients_csv(build_dir / "coefficients.csv")
    rows = list(dict.fromkeys(table.subjects))[:3]
    captions = [html.unescape(c) for c in re.findall(r"<figcaption>([^<]+)</figcaption>", grid)]
    columns = ["neutral", "happy blendshape", "sad blendshape"]
    assert captions[:3] == [f"{rows[0]} identity · {c}" for c in columns]
    # three other subjects' training expressions after the blendshapes, none of the rows'
    scans = [c.split(" · ")[1] for c in captions[3:6]]
    assert all(s.endswith("'s expression") and s.split("/")[0] not in rows for s in scans)
    assert len(captions) == 3 * 6
    images = [_decoded(png) for png in _images(grid)]
    assert len(images) == 18 and all(i.shape == (SIZE, SIZE, 3) for i in images)
    # the happy and sad faces are not the neutral one, and the rows are different people
    assert np.abs(images[1] - images[0]).max() > 40 and np.abs(images[2] - images[0]).max() > 40
    assert np.abs(images[6] - images[0]).max() > 40
    assert 'alt="expression coefficients"' in section
    summary = json.loads((build_dir / "build.json").read_text())["expression"]
    assert f"<td>{summary['expression_components']}</td>" in section


def test_no_transfer_grid_without_an_expression_model(tmp_path):
    _fake_correspond(tmp_path / "corr", subjects=2)
    build_models(tmp_path / "corr", tmp_path / "b", BuildConfig(evaluate=False, expression=False))
    document = write_report(tmp_path / "b", face_size=SIZE).read_text(encoding="utf-8")
    section = _section_text(document, "expression")
    assert "No expression model in this build" in section
    assert 'id="expression-transfer"' not in document


def test_transfer_renders_need_an_expression_part(build_dir):
    from morphable.model.h5 import read_model_h5
    from morphable.viz.figures import expression_transfer_renders

    mixed = read_model_h5(build_dir / "models" / "mixed.h5")
    with pytest.raises(ValueError, match="expression part"):
        expression_transfer_renders(mixed, [("mean", None)], [("neutral", None)])

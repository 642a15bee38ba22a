"""The thesis's figures of a model build, as matplotlib figures on an Agg canvas.

Every function returns a :class:`matplotlib.figure.Figure` made without pyplot (no global
state, no backend switch); :func:`figure_png` turns one into PNG bytes.

* :func:`components_figure` — the mean face and the first three shape and texture
  components at ±3 sigma (thesis figs. 7.1-7.4, eq. 7.1): texture on the mean shape
  frontally, shape untextured frontal, three-quarter and side.
* :func:`variance_figure` — normalised cumulative variance of shape and texture (7.5).
* :func:`projection_figure` — held-out faces, their reconstructions and per-vertex error
  maps (7.8-7.11).
* :func:`quality_figure` — compactness, generalisation and specificity curves.
* :func:`separation_figure` — per-component Fisher ratio and AUC of the emotion labels.
* :func:`component_renders` — the renders of :func:`components_figure` as separate
  images with captions, for an HTML grid (:mod:`morphable.viz.report`).
* :func:`error_map_figure` — a per-vertex error heat map on the mean face in three views,
  beside the face regions it is summarised by.
* :func:`expression_transfer_renders` — identities (rows) with expressions (columns) of
  a model with an expression part, as separate images for an HTML grid.
* :func:`expression_coefficients_figure` — the training scans' leading expression
  coefficients by emotion, and their residuals (``coefficients.csv``).
* :func:`face_png` — one render as PNG bytes.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from morphable.geometry import TexturedMesh
from morphable.model.model import MorphableModel
from morphable.viz.render import Framing, framing_for, render_mesh

__all__ = [
    "FACE_SIZE",
    "component_renders",
    "components_figure",
    "error_map_figure",
    "expression_coefficients_figure",
    "expression_transfer_renders",
    "face_png",
    "robust_framing",
    "error_colours",
    "figure_png",
    "projection_figure",
    "quality_figure",
    "separation_figure",
    "variance_figure",
]

#: sigma multiple of the component faces (thesis eq. 7.1)
EXTREME_SIGMA = 3.0
#: colour map of per-vertex error maps
ERROR_CMAP = "inferno"
_SHAPE_VIEWS = ("front", "three_quarter", "side")
#: side of a face render in the report, pixels
FACE_SIZE = 400
#: share of the points a face render's framing keeps in view: registrations carry a
#: few long spikes at their torn edge, which would otherwise shrink every face
FRAMING_QUANTILE = 0.99
#: colours of the face regions of :func:`error_map_figure` (matplotlib's tab10)
REGION_CMAP = "tab10"


def face_png(image: np.ndarray) -> bytes:
    """PNG bytes of an ``(h, w, 3)`` uint8 image."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.asarray(image, dtype=np.uint8), "RGB").save(buffer, format="PNG")
    return buffer.getvalue()


def robust_framing(*meshes: TexturedMesh, quantile: float = FRAMING_QUANTILE) -> Framing:
    """A framing around the central ``quantile`` of the meshes' points.

    Centre: the middle of the per-axis ``(1 - quantile, quantile)`` quantile box; radius:
    the ``quantile`` of the points' distances from it. With ``quantile`` 1 this is
    :func:`~morphable.viz.render.framing_for`'s bounding box and sphere.
    """
    points = np.concatenate([m.points for m in meshes])
    lo, hi = np.quantile(points, [1 - quantile, quantile], axis=0)
    centre = (lo + hi) / 2
    radius = float(np.quantile(np.linalg.norm(points - centre, axis=1), quantile))
    return Framing(tuple(float(c) for c in centre), max(radius, 1e-9))


def component_renders(
    model: MorphableModel, *, n_components: int = 3, size: int = FACE_SIZE
) -> list[tuple[str, list[tuple[str, np.ndarray | None]]]]:
    """Renders of the mean and the ``±3 sigma`` faces (thesis figs. 7.1-7.4, eq. 7.1).

    Returns
    -------
    list of (row label, [(caption, (size, size, 3) uint8 or None)])
        Row ``mean``, then per component ``+3σ PC i`` and ``-3σ PC i``. Columns: the
        texture (component, on the mean shape) frontally, then the shape (component,
        untextured) front, three-quarter and side; None where the model has fewer
        texture or shape components. One framing for all (:func:`robust_framing`), so
        sizes compare.
    """
    mean = model.instance()
    n_shape = min(n_components, model.shape.n_components)
    n_colour = 0 if model.colour is None else min(n_components, model.colour.n_components)
    plan = [
        (
            "mean",
            [(mean, False, "front", "texture")]
            + [(mean, True, v, f"shape, {v.replace('_', ' ')}") for v in _SHAPE_VIEWS],
        )
    ]
    shape_faces = []
    for i in range(max(n_shape, n_colour)):
        for sign in (1.0, -1.0):
            label = f"{'+' if sign > 0 else '-'}{EXTREME_SIGMA:g}σ PC{i + 1}"
            c = np.zeros(i + 1)
            c[i] = sign * EXTREME_SIGMA
            colour_face = model.instance(None, c) if i < n_colour else None
            shape_face = model.instance(c, None) if i < n_shape else None
            if shape_face is not None:
                shape_faces.append(shape_face)
            row = [(colour_face, False, "front", "texture")]
            row += [(shape_face, True, v, f"shape, {v.replace('_', ' ')}") for v in _SHAPE_VIEWS]
            plan.append((label, row))
    framing = robust_framing(mean, *shape_faces)
    rows = []
    for label, row in plan:
        images = []
        for face, untextured, view, caption in row:
            image = None
            if face is not None:
                image = render_mesh(
                    face, view=view, size=size, untextured=untextured, framing=framing
                )
            images.append((caption, image))
        rows.append((label, images))
    return rows


def expression_transfer_renders(
    model: MorphableModel,
    identities: Sequence[tuple[str, np.ndarray | None]],
    expressions: Sequence[tuple[str, np.ndarray | Mapping[str, float] | None]],
    *,
    size: int = FACE_SIZE,
    view: str = "front",
) -> list[tuple[str, list[tuple[str, np.ndarray]]]]:
    """Each identity with each expression: an expression-transfer grid.

    Parameters
    ----------
    model : MorphableModel
        With an expression part.
    identities : sequence of (label, (K',) float or None)
        Rows: sigma-unit identity (shape) coefficients; None is the mean identity.
    expressions : sequence of (label, expression)
        Columns: None (neutral: the identity face itself), a mapping of blendshape
        weights (e.g. ``{"happy": 1.0}``, the emotion's mean offset from neutral) or
        ``(M',)`` sigma-unit expression coefficients (the expression model's mean
        included, as :meth:`~morphable.model.model.MorphableModel.instance` counts them).
    size : int
        Side of each render, pixels.
    view : str
        Named view of the renders.

    Returns
    -------
    list of (row label, [(caption, (size, size, 3) uint8)])
        Shape untextured (the thesis's shape renders: the colour model is the identity's,
        so only the shape changes with expression), one framing for all
        (:func:`robust_framing`).

    Raises
    ------
    ValueError
        The model has no expression part.
    """
    if not model.has_expression:
        raise ValueError("an expression-transfer grid needs a model with an expression part")
    faces = []
    for _, identity in identities:
        row = []
        for _, expression in expressions:
            if expression is None:
                face = model.instance(identity)
            elif isinstance(expression, Mapping):
                face = model.instance(identity, blendshape_weights=expression)
            else:
                face = model.instance(identity, expression=np.asarray(expression))
            row.append(face)
        faces.append(row)
    framing = robust_framing(*(f for row in faces for f in row)) if faces else None
    rows = []
    for (label, _), row in zip(identities, faces, strict=True):
        images = [
            (
                f"{label} · {caption}",
                render_mesh(face, view=view, size=size, untextured=True, framing=framing),
            )
            for (caption, _), face in zip(expressions, row, strict=True)
        ]
        rows.append((label, images))
    return rows


def expression_coefficients_figure(table, *, components: tuple[int, int] = (0, 1)) -> Figure:
    """The training scans' expression coefficients by emotion, and their residuals.

    Parameters
    ----------
    table : ScanCoefficients
        ``coefficients.csv`` (:mod:`morphable.model.coefficients`).
    components : (int, int)
        Zero-based expression components of the scatter.

    Returns
    -------
    Figure
        Left: expression coefficient ``components[0] + 1`` against ``components[1] + 1``
        (sigma units), one colour per emotion; right: each scan's residual (mean
        per-vertex distance between the scan and its joint projection, mm), by emotion.
    """
    figure = Figure(figsize=(10, 3.8))
    left, right = figure.subplots(1, 2)
    emotions = sorted(set(table.emotions))
    labels = np.asarray(table.emotions)
    i, j = components
    m = table.expression.shape[1]
    for k, emotion in enumerate(emotions):
        pick = labels == emotion
        x = table.expression[pick, i] if i < m else np.zeros(pick.sum())
        y = table.expression[pick, j] if j < m else np.zeros(pick.sum())
        left.scatter(x, y, s=18, label=f"{emotion} ({pick.sum()})", color=f"C{k}")
        right.scatter(
            np.full(pick.sum(), k) + np.linspace(-0.15, 0.15, pick.sum()),
            table.residual_mm[pick],
            s=14,
            color=f"C{k}",
        )
    left.set_xlabel(f"expression {i + 1} (σ)")
    left.set_ylabel(f"expression {j + 1} (σ)")
    left.axhline(0, color="grey", lw=0.6)
    left.axvline(0, color="grey", lw=0.6)
    if emotions:
        left.legend(fontsize=8)
    right.set_xticks(range(len(emotions)), emotions)
    right.set_ylabel("residual of the joint projection (mm)")
    right.set_ylim(bottom=0)
    for ax in (left, right):
        ax.grid(alpha=0.3)
    figure.tight_layout()
    return figure


def figure_png(figure: Figure, *, dpi: int = 100) -> bytes:
    """PNG bytes of a figure, drawn on an Agg canvas."""
    FigureCanvasAgg(figure)  # attaches an Agg canvas to the figure
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi, metadata={"Software": None})
    return buffer.getvalue()


def _image_axes(figure: Figure, rows: int, cols: int):
    axes = figure.subplots(rows, cols, squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    return axes


def components_figure(
    model: MorphableModel, *, title: str = "", n_components: int = 3, size: int = 256
) -> Figure:
    """Mean and ±3 sigma faces of the leading components (thesis figs. 7.1-7.4).

    Rows: the mean (textured frontal, then untextured frontal, three-quarter, side), then
    for each component ``i`` a ``+3 sigma`` and a ``-3 sigma`` row: the texture component
    on the mean shape (frontal), then the shape component without texture in three views.
    """
    mean = model.instance()
    n_shape = min(n_components, model.shape.n_components)
    n_colour = 0 if model.colour is None else min(n_components, model.colour.n_components)
    n_rows = 1 + 2 * max(n_shape, n_colour)
    faces: list[list[tuple[TexturedMesh | None, bool, str, str]]] = []
    faces.append(
        [(mean, False, "front", "mean")]
        + [(mean, True, v, f"mean shape, {v.replace('_', ' ')}") for v in _SHAPE_VIEWS]
    )
    shape_faces = []
    for i in range(max(n_shape, n_colour)):
        for sign in (1.0, -1.0):
            label = f"{'+' if sign > 0 else '-'}{EXTREME_SIGMA:g}σ PC{i + 1}"
            c = np.zeros(i + 1)
            c[i] = sign * EXTREME_SIGMA
            row = []
            colour_face = model.instance(None, c) if i < n_colour else None
            row.append((colour_face, False, "front", f"texture {label}"))
            shape_face = model.instance(c, None) if i < n_shape else None
            if shape_face is not None:
                shape_faces.append(shape_face)
            for v in _SHAPE_VIEWS:
                row.append((shape_face, True, v, f"shape {label}" if v == "front" else ""))
            faces.append(row)
    framing = framing_for(mean, *shape_faces)
    figure = Figure(figsize=(4 * 2.2, n_rows * 2.3))
    axes = _image_axes(figure, n_rows, 4)
    for r, row in enumerate(faces):
        for c, (face, untextured, view, label) in enumerate(row):
            if face is None:
                continue
            image = render_mesh(face, view=view, size=size, untextured=untextured, framing=framing)
            axes[r, c].imshow(image)
            axes[r, c].set_title(label, fontsize=8)
    figure.tight_layout(rect=(0, 0, 1, 1 - 0.35 / figure.get_figheight()) if title else None)
    if title:
        figure.text(0.5, 1 - 0.12 / figure.get_figheight(), title, ha="center", va="top")
    return figure


def _cumulative(variances: np.ndarray, total: float) -> np.ndarray:
    return np.cumsum(variances) / total if total > 0 else np.zeros(len(variances))


def variance_figure(models: Mapping[str, MorphableModel]) -> Figure:
    """Normalised cumulative variance of shape and texture components (thesis fig. 7.5)."""
    figure = Figure(figsize=(9, 3.6))
    axes = figure.subplots(1, 2, squeeze=False)[0]
    for ax, part in zip(axes, ("shape", "colour"), strict=True):
        for name, model in models.items():
            sub = getattr(model, part)
            if sub is None or sub.n_components == 0:
                continue
            ks = np.arange(1, sub.n_components + 1)
            ax.plot(ks, _cumulative(sub.variances, sub.total_variance), marker=".", label=name)
        ax.set_xlabel("number of components")
        ax.set_ylabel("cumulative variance (normalised)")
        ax.set_title("shape" if part == "shape" else "texture")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    figure.tight_layout()
    return figure


def error_colours(errors: np.ndarray, vmax: float) -> np.ndarray:
    """(n, 3) float in [0, 1]: per-vertex errors through :data:`ERROR_CMAP` on [0, vmax]."""
    norm = Normalize(vmin=0.0, vmax=max(float(vmax), 1e-12))
    return colormaps[ERROR_CMAP](norm(np.asarray(errors, dtype=np.float64)))[:, :3]


def projection_figure(
    examples: Sequence[Mapping], triangles: np.ndarray, *, size: int = 256
) -> Figure:
    """Held-out faces, their reconstructions and error maps (thesis figs. 7.8-7.11).

    Parameters
    ----------
    examples : sequence of mappings
        Each with ``points``, ``reconstruction`` ((N, 3) mm), optional ``colours`` and
        ``colour_reconstruction`` ((N, 3) in [0, 1]) and a ``title``.
    triangles : (M, 3) int
        The model topology.

    Rows: one per example — the face, the reconstruction (textured, frontal), the
    reconstruction untextured, and the per-vertex shape error (mm) on the face's shape,
    all on one colour scale (the largest 99th percentile over the examples).
    """
    rows = max(len(examples), 1)
    figure = Figure(figsize=(4 * 2.3, rows * 2.5))
    axes = _image_axes(figure, rows, 4)
    errors = [np.linalg.norm(e["reconstruction"] - e["points"], axis=1) for e in examples]
    vmax = max([float(np.percentile(err, 99)) for err in errors] or [1.0])
    for r, example in enumerate(examples):
        face = TexturedMesh(example["points"], triangles)
        rebuilt = TexturedMesh(example["reconstruction"], triangles)
        framing = framing_for(face, rebuilt)
        colours = example.get("colours")
        rebuilt_colours = example.get("colour_reconstruction")
        panels = [
            (face, colours, False, f"{example.get('title', '')}\nheld-out face"),
            (rebuilt, rebuilt_colours, False, "reconstruction"),
            (rebuilt, None, True, "reconstruction, shape"),
            (face, error_colours(errors[r], vmax), False, f"error (mm), max {vmax:.2f}"),
        ]
        for c, (mesh, col, untextured, label) in enumerate(panels):
            image = render_mesh(
                mesh,
                size=size,
                colours=None if col is None else np.clip(col, 0, 1),
                untextured=untextured or col is None,
                framing=framing,
            )
            axes[r, c].imshow(image)
            axes[r, c].set_title(label, fontsize=8)
    if examples:
        bar = ScalarMappable(Normalize(0.0, vmax), colormaps[ERROR_CMAP])
        figure.colorbar(bar, ax=list(axes[:, 3]), fraction=0.05, label="mm")
    return figure


_METRICS = (
    ("compactness", "cumulative variance"),
    ("generalisation", "leave-one-out error"),
    ("specificity", "distance to nearest training face"),
)


def quality_figure(quality: Mapping[str, Mapping]) -> Figure:
    """Compactness, generalisation and specificity against ``K`` for every model.

    ``quality`` is the content of ``quality.json`` (:func:`morphable.model.build.build_models`):
    model -> {"shape"/"colour" -> {metric -> curve}}.
    """
    figure = Figure(figsize=(12, 6.4))
    axes = figure.subplots(2, 3, squeeze=False)
    for r, part in enumerate(("shape", "colour")):
        for c, (metric, ylabel) in enumerate(_METRICS):
            ax = axes[r, c]
            for name, entry in quality.items():
                curve = entry.get(part, {}).get(metric)
                if not curve:
                    continue
                ks = np.asarray(curve["n_components"])
                values = np.asarray(curve["values"], dtype=np.float64)
                errors = np.asarray(
                    [np.nan if e is None else e for e in curve["standard_errors"]], dtype=float
                )
                yerr = None if metric == "compactness" else np.nan_to_num(errors)
                ax.errorbar(ks, values, yerr=yerr, marker=".", label=name)
            units = {"shape": "mm", "colour": "RGB [0, 1]"}[part]
            ax.set_title(f"{'texture' if part == 'colour' else 'shape'} {metric}", fontsize=10)
            ax.set_xlabel("number of components")
            ax.set_ylabel(ylabel if metric == "compactness" else f"{ylabel} ({units})", fontsize=8)
            ax.grid(alpha=0.3)
            if ax.has_data():
                ax.legend(fontsize=7)
    figure.tight_layout()
    return figure


def separation_figure(table: Sequence[Mapping], *, title: str = "") -> Figure:
    """Fisher ratio and ``max(AUC, 1 - AUC)`` per emotion against the component index."""
    figure = Figure(figsize=(10, 3.4))
    left, right = figure.subplots(1, 2)
    comps = np.array([row["component"] for row in table])
    left.bar(comps, [row["fisher"] for row in table], color="tab:blue")
    left.set_xlabel("component")
    left.set_ylabel("Fisher ratio (emotion)")
    left.set_yscale("symlog", linthresh=0.1)
    emotions = [k[4:] for k in (table[0] if table else {}) if k.startswith("auc_")]
    for emotion in emotions:
        auc = np.array([row[f"auc_{emotion}"] for row in table])
        right.plot(comps, np.maximum(auc, 1 - auc), marker=".", label=emotion)
    right.axhline(0.5, color="grey", lw=0.8)
    right.set_ylim(0.45, 1.02)
    right.set_xlabel("component")
    right.set_ylabel("max(AUC, 1 - AUC), one vs rest")
    if emotions:
        right.legend(fontsize=8)
    for ax in (left, right):
        ax.grid(alpha=0.3)
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    return figure


def error_map_figure(
    mesh: TexturedMesh,
    errors: np.ndarray,
    regions: np.ndarray | None = None,
    *,
    size: int = FACE_SIZE,
    label: str = "mean correspondence error (mm)",
) -> Figure:
    """Per-vertex errors as a heat map on a face, front, three-quarter and side.

    Parameters
    ----------
    mesh : TexturedMesh
        The face (usually the model's mean, mm).
    errors : (n,) float
        Error per vertex, mm; the colour scale runs from 0 to the 99th percentile.
    regions : (n,) str, optional
        Region name per vertex: drawn as a fifth panel with a legend.
    size : int
        Side of each render, pixels (the figure is drawn at 100 dpi, one pixel each).

    Returns
    -------
    Figure
        Two rows of two ``size``-pixel panels and a colour bar in mm.
    """
    errors = np.asarray(errors, dtype=np.float64)
    if errors.shape != (mesh.n_points,):
        raise ValueError(f"errors must have shape ({mesh.n_points},), got {errors.shape}")
    vmax = float(np.percentile(errors, 99)) if errors.size else 1.0
    colours = error_colours(errors, vmax)
    inch = size / 100
    figure = Figure(figsize=(2 * inch + 1.4, 2 * inch + 1.0), layout="constrained")
    panels = [(colours, v, f"{label}, {v.replace('_', ' ')}") for v in _SHAPE_VIEWS]
    if regions is not None:
        names = list(dict.fromkeys(np.asarray(regions).tolist()))
        palette = colormaps[REGION_CMAP]
        index = {name: k for k, name in enumerate(names)}
        region_colours = np.array([palette(index[r] % 10)[:3] for r in np.asarray(regions)])
        panels.insert(0, (region_colours, "front", "regions"))
    axes = _image_axes(figure, 2, 2).ravel()
    framing = robust_framing(mesh)
    for ax, (col, view, title) in zip(axes, panels, strict=False):
        ax.imshow(render_mesh(mesh, view=view, size=size, colours=col, framing=framing))
        ax.set_title(title, fontsize=9)
    if regions is not None:
        from matplotlib.patches import Patch

        handles = [Patch(color=palette(index[n] % 10), label=n) for n in names]
        figure.legend(handles=handles, loc="outside lower center", ncols=len(names), fontsize=8)
    bar = ScalarMappable(Normalize(0.0, vmax), colormaps[ERROR_CMAP])
    figure.colorbar(bar, ax=list(axes), fraction=0.04, label="mm (0 to the 99th percentile)")
    return figure

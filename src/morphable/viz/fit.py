"""Figures of a photo fit: the overlay and the thesis-7.13-style figure, and writing them.

The fitting (:mod:`morphable.fitting.fit`) returns a :class:`~morphable.fitting.fit.FitResult`
and writes its data (:func:`~morphable.fitting.fit.write_fit`); this module draws it:
renders through :func:`morphable.fitting.fit.render_state` (the one renderer,
:func:`morphable.imaging.render.render`), error maps through a matplotlib colour map,
labels with Pillow.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import colormaps
from PIL import Image, ImageDraw, ImageFont

from morphable.fitting.fit import FitResult, FitState, render_state
from morphable.imaging.camera import OrthographicCamera
from morphable.imaging.lighting import sh_from_directional
from morphable.imaging.render import Rendering
from morphable.io.images import write_image

__all__ = ["FIGURE", "OVERLAY", "fit_figure", "overlay_image", "write_fit_figures"]

#: files written by :func:`write_fit_figures`
OVERLAY, FIGURE = ("overlay.png", "figure.png")
#: gain of the per-pixel error images (mean absolute RGB error times this, clipped)
_ERROR_GAIN = 4.0
#: opacity of the fitted face over the photograph in the overlay
_OVERLAY_ALPHA = 0.7
#: colour map of the per-pixel error images (black: no error)
_ERROR_CMAP = "inferno"
#: landmark colours of the overlay: observed (the photograph's), fitted (the model's)
_OBSERVED, _FITTED = (0, 255, 0), (255, 0, 0)
#: yaw of the result renderings in the figure's bottom row, radians
_VIEW_YAWS = (np.radians(-35.0), 0.0, np.radians(35.0))


def _composite(image: np.ndarray, rendering: Rendering) -> np.ndarray:
    out = image.astype(np.float64) / 255.0
    out[rendering.mask] = rendering.image[rendering.mask]
    return np.round(np.clip(out, 0, 1) * 255).astype(np.uint8)


def _error_image(image: np.ndarray, rendering: Rendering) -> np.ndarray:
    """Mean absolute RGB error per pixel through :data:`_ERROR_CMAP` on [0, 1 / gain];
    black off the face."""
    diff = np.abs(rendering.image - image.astype(np.float64) / 255.0).mean(axis=2)
    level = np.clip(diff * _ERROR_GAIN, 0.0, 1.0)
    rgb = colormaps[_ERROR_CMAP](level)[..., :3]
    rgb[~rendering.mask] = 0.0
    return np.round(rgb * 255).astype(np.uint8)


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: one bitmap size
        return ImageFont.load_default()


def _error_scale(draw, box: tuple[int, int, int, int], font) -> None:
    """The error tiles' colour scale, drawn inside ``box`` (x0, y0, x1, y1) of a tile."""
    x0, y0, x1, y1 = box
    bar_top = y1 - 14
    ramp = colormaps[_ERROR_CMAP](np.linspace(0.0, 1.0, max(x1 - x0, 2)))[:, :3]
    for i, colour in enumerate(np.round(ramp * 255).astype(int)):
        draw.line((x0 + i, bar_top, x0 + i, y1), fill=tuple(colour.tolist()))
    draw.rectangle((x0, bar_top, x1, y1), outline=(255, 255, 255))
    top = 1.0 / _ERROR_GAIN
    draw.text((x0, bar_top - 15), "0", fill=(255, 255, 255), font=font)
    label = f"{top:g}+  mean |RGB error|"
    width = draw.textlength(label, font=font)
    draw.text((x1 - width, bar_top - 15), label, fill=(255, 255, 255), font=font)


def _views(result: FitResult, width: int, height: int) -> list[np.ndarray]:
    """The fitted face (albedo under a fixed light) at three yaws, on grey."""
    model = result.model
    points = model.shape.vector(result.alpha).reshape(-1, 3)
    light = sh_from_directional(np.full(3, 0.45), np.full(3, 0.65), np.array([0.3, 0.4, 1.0]))
    span = max(np.ptp(points[:, 1]), np.ptp(points[:, 0]), 1e-9)
    scale = 0.85 * min(width, height) / span
    out = []
    for yaw in _VIEW_YAWS:
        cam = OrthographicCamera((0.0, yaw, 0.0), scale, (0.0, 0.0))
        centre = cam.project(points.mean(axis=0, keepdims=True))[0]
        cam = OrthographicCamera(
            (0.0, yaw, 0.0), scale, tuple(np.array([width, height]) / 2 - centre)
        )
        state = FitState(cam, result.alpha, result.beta, light)
        rendering = render_state(
            model, state, width, height, background=np.full((height, width, 3), 0.2)
        )
        out.append(rendering.as_uint8())
    return out


def fit_figure(result: FitResult, *, tile_width: int = 320) -> np.ndarray:
    """(H, W, 3) uint8 figure laid out as thesis figure 7.13.

    Rows: the target, the state after stage 1 and its per-pixel error (black: perfect);
    the target, the final state and its error; three renderings of the fitted face
    (yaw -35°, 0°, +35°). Each tile is the photograph scaled to ``tile_width`` pixels.
    Each error tile carries its colour scale (mean absolute RGB error in [0, 1], from 0
    to ``1 / _ERROR_GAIN`` and above).
    """
    image = result.image
    h, w = image.shape[:2]
    first = render_state(result.model, result.stages[0].state, w, h)
    final = render_state(result.model, result.final, w, h)
    th = max(1, round(h * tile_width / w))
    rows = [
        [image, _composite(image, first), _error_image(image, first)],
        [image, _composite(image, final), _error_image(image, final)],
        _views(result, w, h),
    ]
    labels = [
        ["target", f"after stage {result.stages[0].stage}", "error"],
        ["target", f"after stage {result.stages[-1].stage}", "error"],
        ["result", "", ""],
    ]
    canvas = Image.new("RGB", (3 * tile_width, 3 * th), (0, 0, 0))
    draw = ImageDraw.Draw(canvas)
    font = _font(max(10, tile_width // 24))
    for r, row in enumerate(rows):
        for c, tile in enumerate(row):
            im = Image.fromarray(tile).resize((tile_width, th), Image.Resampling.BILINEAR)
            canvas.paste(im, (c * tile_width, r * th))
            if labels[r][c]:
                draw.text(
                    (c * tile_width + 6, r * th + 4), labels[r][c], fill=(255, 255, 0), font=font
                )
            if labels[r][c] == "error":
                margin = max(4, tile_width // 40)
                box = (
                    c * tile_width + margin,
                    (r + 1) * th - margin - 14,
                    (c + 1) * tile_width - margin,
                    (r + 1) * th - margin,
                )
                _error_scale(draw, box, font)
    return np.asarray(canvas)


def overlay_image(result: FitResult) -> np.ndarray:
    """(h, w, 3) uint8: the final rendering over the photograph, landmarks marked
    (observed green, fitted red) and a legend saying so in the top-left corner."""
    final = render_state(result.model, result.final, result.image.shape[1], result.image.shape[0])
    blend = result.image.astype(np.float64) / 255.0
    blend[final.mask] = (1 - _OVERLAY_ALPHA) * blend[final.mask] + _OVERLAY_ALPHA * final.image[
        final.mask
    ]
    canvas = Image.fromarray(np.round(np.clip(blend, 0, 1) * 255).astype(np.uint8))
    draw = ImageDraw.Draw(canvas)
    for points, colour in ((result.landmarks, _OBSERVED), (result.fitted_landmarks, _FITTED)):
        for x, y in points:
            draw.ellipse((x - 2, y - 2, x + 2, y + 2), outline=colour)
    font = _font(max(10, canvas.width // 45))
    entries = (
        (_OBSERVED, "observed landmarks"),
        (_FITTED, "fitted model's landmarks"),
        (None, f"face: fitted model, {_OVERLAY_ALPHA:.0%} over the photo"),
    )
    step = int(font.size * 1.4) if hasattr(font, "size") else 14
    width = max(draw.textlength(text, font=font) for _, text in entries) + 3 * step // 2 + 8
    draw.rectangle((2, 2, 2 + width, 6 + step * len(entries)), fill=(0, 0, 0))
    for k, (colour, text) in enumerate(entries):
        y = 4 + k * step + step // 2
        if colour is not None:
            r = max(2, step // 5)
            draw.ellipse((8 - r, y - r, 8 + r, y + r), outline=colour, width=2)
        draw.text((8 + step, y), text, fill=(255, 255, 255), font=font, anchor="lm")
    return np.asarray(canvas)


def write_fit_figures(result: FitResult, out_dir) -> dict[str, Path]:
    """Write a fit's figures into ``out_dir`` (created), every file atomically.

    Files: ``overlay.png`` (:func:`overlay_image`) and ``figure.png`` (:func:`fit_figure`).

    Returns
    -------
    dict of str to Path
        ``"overlay"``, ``"figure"``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"overlay": out / OVERLAY, "figure": out / FIGURE}
    write_image(paths["overlay"], overlay_image(result))
    write_image(paths["figure"], fit_figure(result))
    return paths

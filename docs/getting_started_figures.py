"""Draw the figures of docs/getting-started.md from the walk-through's own folders.

Run the walk-through's commands first (docs/getting-started.md), in one folder, then::

    python docs/getting_started_figures.py WALKTHROUGH_FOLDER docs/

It reads ``data/`` (the synthetic BU-4DFE-layout scans and their landmarks), ``build/``
(the correspondence folder and the models) and ``fit/`` (a fitted photograph), and writes
``getting-started-{scan,registered,model,fit}.png``: palette PNGs, small enough to commit.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from morphable.io import read_mesh
from morphable.io.landmarks import read_pts
from morphable.viz.render import framing_for, render_mesh

SCAN = "F001/Happy/000"  # the scan every figure shows
SIZE = 360  # pixels per rendered panel


def _save(image: Image.Image, path: Path) -> None:
    """Write ``image`` as a 256-colour PNG (the figures are renders: few colours matter)."""
    image.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(
        path, optimize=True
    )
    print(f"wrote {path} ({path.stat().st_size // 1024} KB)")  # noqa: T201  (a script)


def _crop(renders: list[np.ndarray], margin: int = 6) -> list[Image.Image]:
    """Renders of one size cut to the box of what any of them draws (white trimmed).

    One box for all keeps a row's shared framing: the faces stay in scale to each other.
    """
    drawn = np.argwhere(np.any([(r < 250).any(axis=2) for r in renders], axis=0))
    (top, left), (bottom, right) = drawn.min(axis=0), drawn.max(axis=0)
    h, w = renders[0].shape[:2]
    box = (
        max(left - margin, 0),
        max(top - margin, 0),
        min(right + margin + 1, w),
        min(bottom + margin + 1, h),
    )
    return [Image.fromarray(r).crop(box) for r in renders]


def _row(tiles: list[Image.Image], gap: int = 12) -> Image.Image:
    """Images side by side on white, each scaled to the row's height."""
    tiles = [
        t.resize((round(t.width * SIZE / t.height), SIZE), Image.Resampling.LANCZOS) for t in tiles
    ]
    width = sum(t.width for t in tiles) + gap * (len(tiles) - 1)
    row = Image.new("RGB", (width, SIZE), "white")
    x = 0
    for tile in tiles:
        row.paste(tile, (x, 0))
        x += tile.width + gap
    return row


def scan_figure(data: Path) -> Image.Image:
    """The photograph with its 68 detected landmarks, and the scan's mesh, shaded."""
    mesh = read_mesh(data / f"{SCAN}.wrl")
    photo = Image.open(data / f"{SCAN}.bmp").convert("RGB")
    draw = ImageDraw.Draw(photo)
    for x, y in read_pts(data / f"{SCAN}.pts").points:  # pixel centres at integers
        draw.ellipse([x - 3, y - 3, x + 3, y + 3], fill=(0, 220, 0), outline=(0, 0, 0))
    renders = [
        render_mesh(mesh, view="front", size=2 * SIZE, untextured=True),
        render_mesh(mesh, view="front", size=2 * SIZE),
    ]
    return _row([photo, *_crop(renders)])


def registered_figure(build: Path, data: Path) -> Image.Image:
    """The raw scan against its registration on the reference topology, one framing."""
    raw = read_mesh(data / f"{SCAN}.wrl")
    registered = read_mesh(build / "correspond" / "registered" / f"{SCAN}.ply")
    framing = framing_for(raw)
    renders = [
        render_mesh(raw, view="front", size=2 * SIZE, framing=framing),
        render_mesh(registered, view="front", size=2 * SIZE, framing=framing),
        render_mesh(
            registered, view="three_quarter", size=2 * SIZE, framing=framing, untextured=True
        ),
    ]
    return _row(_crop(renders))


def model_figure(build: Path) -> Image.Image:
    """The mixed model's mean and its first shape component at -3 and +3 sigma."""
    faces = build / "faces" / "mixed"
    meshes = [
        read_mesh(faces / name)
        for name in ("shape_pc01_minus3sd.ply", "mean.ply", "shape_pc01_plus3sd.ply")
    ]
    framing = framing_for(*meshes)
    return _row(
        _crop([render_mesh(m, view="front", size=2 * SIZE, framing=framing) for m in meshes])
    )


def fit_figure(fit: Path) -> Image.Image:
    """``morphable fit``'s own figure, scaled to the page."""
    figure = Image.open(fit / "figure.png").convert("RGB")
    return figure.resize((720, 720 * figure.height // figure.width), Image.Resampling.LANCZOS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("walkthrough", type=Path, help="folder holding data/, build/, fit/")
    parser.add_argument("out", type=Path, help="where the PNGs go (docs/)")
    args = parser.parse_args()
    root = args.walkthrough
    _save(scan_figure(root / "data"), args.out / "getting-started-scan.png")
    _save(
        registered_figure(root / "build", root / "data"),
        args.out / "getting-started-registered.png",
    )
    _save(model_figure(root / "build"), args.out / "getting-started-model.png")
    _save(fit_figure(root / "fit"), args.out / "getting-started-fit.png")


if __name__ == "__main__":
    main()

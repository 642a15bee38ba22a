"""Loader speed: morphable.io.obj / morphable.io.ply against trimesh, same run, same files.

Generates (in a temporary folder) a noisy grid surface of about 100k vertices and 200k
triangles with per-corner texture coordinates (a UV seam down the middle, so the UVs
are genuinely per corner), an MTL and a texture; writes it as OBJ (v/vt faces) and as
binary PLY (MeshLab-style per-face texcoord lists); then times

* ``morphable.io.obj.read(path)`` against
  ``trimesh.load(path, process=False, maintain_order=True)``,
* ``morphable.io.ply.read(path)`` against the same trimesh call on the PLY,

taking the best of several repeats, and prints both times and the ratio
(trimesh time / ours; above 1 means morphable is faster). Exits 1 when morphable's OBJ
reader is slower than trimesh's.

Run: ``.venv/bin/python benchmarks/bench_obj_loader.py [--side 317] [--repeats 5]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from morphable.geometry import TexturedMesh
from morphable.io import obj, ply


def grid_mesh(side: int, rng: np.random.Generator) -> TexturedMesh:
    """A noisy ``side x side`` height-field face-sized patch with a vertical UV seam.

    Returns a mesh of ``side**2`` vertices and ``2 (side - 1)**2`` triangles whose
    ``uv`` has one extra column of coordinates on the seam (per-corner UVs).
    """
    x, y = np.meshgrid(np.linspace(-80.0, 80.0, side), np.linspace(-100.0, 100.0, side))
    z = 40.0 * np.exp(-(x**2 + y**2) / 5000.0) + rng.normal(scale=0.2, size=x.shape)
    points = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    idx = np.arange(side * side).reshape(side, side)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    triangles = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    u, v = np.meshgrid(np.linspace(0, 1, side), np.linspace(0, 1, side))
    uv = np.stack([u, v], axis=-1).reshape(-1, 2)
    # seam: triangles right of the middle column use a duplicated, shifted uv column
    mid = side // 2
    seam_vertices = idx[:, mid]
    extra = uv[seam_vertices] + [0.01, 0.0]
    remap = np.arange(side * side)
    remap[seam_vertices] = side * side + np.arange(side)
    right = (points[triangles][:, :, 0].mean(axis=1) > x[0, mid])
    triangles_uv = triangles.copy()
    triangles_uv[right] = remap[triangles[right]]
    texture = rng.integers(0, 256, size=(512, 512, 3), dtype=np.uint8)
    return TexturedMesh(points=points, triangles=triangles, uv=np.vstack([uv, extra]),
                        triangles_uv=triangles_uv, texture=texture)


def best_of(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--side", type=int, default=317, help="grid side (317² ≈ 100k vertices)")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    import trimesh

    mesh = grid_mesh(args.side, np.random.default_rng(0))
    print(f"mesh: {mesh.n_points} vertices, {mesh.n_triangles} triangles, "
          f"{len(mesh.uv)} texture coordinates")
    failed = False
    with tempfile.TemporaryDirectory() as folder:
        for name, module in (("OBJ", obj), ("PLY (binary)", ply)):
            path = Path(folder) / f"grid.{'obj' if module is obj else 'ply'}"
            module.write(path, mesh)
            ours_mesh = module.read(path)
            assert np.array_equal(ours_mesh.points, mesh.points)
            assert np.array_equal(ours_mesh.corner_uv, mesh.corner_uv)
            their_mesh = trimesh.load(path, process=False, maintain_order=True)
            ours = best_of(lambda p=path, m=module: m.read(p), args.repeats)
            theirs = best_of(lambda p=path: trimesh.load(p, process=False, maintain_order=True),
                             args.repeats)
            size = path.stat().st_size / 1e6
            print(f"{name:13s} {size:6.1f} MB  morphable {ours * 1e3:8.1f} ms   "
                  f"trimesh {theirs * 1e3:8.1f} ms ({len(their_mesh.vertices)} vertices)   "
                  f"ratio trimesh/morphable {theirs / ours:5.2f}x")
            if module is obj and ours > theirs:
                failed = True
    if failed:
        print("FAIL: morphable's OBJ reader is slower than trimesh's")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: morphable.raster.rasterise against a vectorised-numpy z-buffer.

A closed, bumpy head-sized ellipsoid (a UV sphere of ~50k vertices / ~100k triangles,
and ~100k / ~200k) is viewed frontally through a pinhole camera and rasterised with
perspective-correct barycentrics into 640x480 and 1024x1024 buffers. The peer, run in
the same process on the same input, is a straightforward vectorised-numpy rasteriser:
every (triangle, bounding-box pixel) pair is expanded, tested with edge functions, and
the nearest surface per pixel kept with a lexsort. (matplotlib's triangulation
interpolators would be the other obvious peer; it is not installed here.)

The second peer is Open3D's ``RaycastingScene`` (``pip install open3d-cpu``, the ``peers``
extra; skipped when absent) casting the same pinhole rays, one through every pixel centre,
at the same mesh: its time with and without building the BVH, and the agreement (share of
covered pixels whose front triangle is the same, depth differences in mm). Open3D casts on
all cores; our rasteriser uses ``NUMBA_NUM_THREADS``.

Run: ``.venv/bin/python benchmarks/bench_rasterise.py [--repeats 5]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from morphable.raster import interpolate, rasterise

NUMPY_CHUNK = 4_000_000  # candidate (triangle, pixel) pairs per numpy batch


def bumpy_head(n_lat: int, n_lon: int, rng: np.random.Generator):
    """Closed UV-sphere ellipsoid (mm, world frame: x right, y up, z to viewer)."""
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat)[1:-1]
    lon = np.linspace(-np.pi, np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    radius = 1.0 + 0.03 * np.sin(7 * la) * np.cos(5 * lo)
    radius = radius + 0.005 * rng.standard_normal(radius.shape)
    ring = np.stack(
        [75 * radius * np.cos(la) * np.sin(lo), 110 * radius * np.sin(la),
         95 * radius * np.cos(la) * np.cos(lo)],
        axis=-1,
    ).reshape(-1, 3)  # fmt: skip
    points = np.vstack([ring, [[0, -110, 0], [0, 110, 0]]])
    rows, cols = n_lat - 2, n_lon
    south, north = len(ring), len(ring) + 1
    idx = np.arange(rows * cols).reshape(rows, cols)
    right = np.roll(idx, -1, axis=1)
    quads_a = np.stack([idx[:-1], right[:-1], right[1:]], axis=-1).reshape(-1, 3)
    quads_b = np.stack([idx[:-1], right[1:], idx[1:]], axis=-1).reshape(-1, 3)
    caps_s = np.stack([np.full(cols, south), right[0], idx[0]], axis=-1)
    caps_n = np.stack([np.full(cols, north), idx[-1], right[-1]], axis=-1)
    triangles = np.vstack([quads_a, quads_b, caps_s, caps_n])
    # Wind counter-clockwise outwards (as the conventions require), whatever the above.
    a, b, c = (points[triangles[:, k]] for k in range(3))
    outward = (np.cross(b - a, c - a) * (a + b + c)).sum(axis=1) > 0
    triangles[~outward] = triangles[~outward][:, [0, 2, 1]]
    return points, triangles


#: The camera: this far (mm) in front of the head on +z, looking down -z.
CAMERA_DISTANCE = 600.0


def pinhole_focal(height: int) -> float:
    """Focal length (pixels) at which the head (~240 mm tall) fills 90% of the height."""
    return 0.9 * height * CAMERA_DISTANCE / 240.0


def frontal_pinhole(points: np.ndarray, width: int, height: int) -> np.ndarray:
    """Camera 600 mm in front of the face looking down -z; (x px, y px down, z > 0)."""
    distance = CAMERA_DISTANCE
    focal = pinhole_focal(height)
    z = distance - points[:, 2]
    return np.column_stack(
        [(width - 1) / 2 + focal * points[:, 0] / z, (height - 1) / 2 - focal * points[:, 1] / z, z]
    )


def rasterise_numpy(screen: np.ndarray, triangles: np.ndarray, width: int, height: int):
    """Vectorised-numpy z-buffer (the peer): triangle ids and perspective depth."""
    corners = screen[triangles]  # (m, 3, 3)
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    x0 = np.ceil(np.maximum(corners[:, :, 0].min(1), 0)).astype(np.int64)
    x1 = np.floor(np.minimum(corners[:, :, 0].max(1), width - 1)).astype(np.int64)
    y0 = np.ceil(np.maximum(corners[:, :, 1].min(1), 0)).astype(np.int64)
    y1 = np.floor(np.minimum(corners[:, :, 1].max(1), height - 1)).astype(np.int64)
    nx = np.maximum(x1 - x0 + 1, 0)
    ny = np.maximum(y1 - y0 + 1, 0)
    counts = np.where((area != 0) & (corners[:, :, 2] > 0).all(1), nx * ny, 0)
    best_pixel, best_depth, best_tri = [], [], []
    ends = np.cumsum(counts)
    start = 0
    while start < len(counts):  # chunk by candidate count to bound memory
        stop = int(np.searchsorted(ends, ends[start] - counts[start] + NUMPY_CHUNK, "right"))
        stop = max(stop, start + 1)
        sl = slice(start, stop)
        tri = np.repeat(np.arange(start, stop), counts[sl])
        first = np.repeat(np.cumsum(counts[sl]) - counts[sl], counts[sl])
        offset = np.arange(len(tri)) - first
        px = (x0[tri] + offset % nx[tri]).astype(np.float64)
        py = (y0[tri] + offset // nx[tri]).astype(np.float64)
        s = np.sign(area[tri])
        ta, tb, tc = a[tri], b[tri], c[tri]

        def edge(p, q, px=px, py=py, s=s):
            return s * ((q[:, 0] - p[:, 0]) * (py - p[:, 1]) - (q[:, 1] - p[:, 1]) * (px - p[:, 0]))

        e0, e1, e2 = edge(tb, tc), edge(tc, ta), edge(ta, tb)
        inside = (e0 >= 0) & (e1 >= 0) & (e2 >= 0)
        total = (e0 + e1 + e2)[inside]
        inv = (e0[inside] / ta[inside, 2] + e1[inside] / tb[inside, 2]
               + e2[inside] / tc[inside, 2]) / total  # fmt: skip
        best_pixel.append(py[inside].astype(np.int64) * width + px[inside].astype(np.int64))
        best_depth.append(1.0 / inv)
        best_tri.append(tri[inside])
        start = stop
    pixel = np.concatenate(best_pixel)
    depth = np.concatenate(best_depth)
    tri = np.concatenate(best_tri)
    order = np.lexsort((tri, depth, pixel))
    keep = order[np.r_[True, pixel[order][1:] != pixel[order][:-1]]]
    triangle = np.full(width * height, -1, dtype=np.int64)
    depth_buf = np.full(width * height, np.inf)
    triangle[pixel[keep]] = tri[keep]
    depth_buf[pixel[keep]] = depth[keep]
    return triangle.reshape(height, width), depth_buf.reshape(height, width)


def pixel_rays(width: int, height: int) -> np.ndarray:
    """(h * w, 6) float32 rays of :func:`frontal_pinhole` through every pixel centre.

    Origin at the camera, direction ``((u - cx) / f, -(v - cy) / f, -1)``: its z
    component is -1, so the hit distance along it is the camera-space depth ``z`` our
    rasteriser interpolates.
    """
    focal = pinhole_focal(height)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays = np.zeros((height * width, 6), dtype=np.float32)
    rays[:, 2] = CAMERA_DISTANCE
    rays[:, 3] = ((u - (width - 1) / 2) / focal).ravel()
    rays[:, 4] = (-(v - (height - 1) / 2) / focal).ravel()
    rays[:, 5] = -1.0
    return rays


def open3d_scene(points: np.ndarray, triangles: np.ndarray):
    """Open3D's RaycastingScene of the mesh (its BVH is built on the first cast)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(points.astype(np.float32)), o3d.core.Tensor(triangles.astype(np.uint32))
    )
    return scene


def open3d_cast(scene, rays: np.ndarray, width: int, height: int):
    """Triangle id (-1: none) and hit depth per pixel from casting ``rays``."""
    import open3d as o3d

    hits = scene.cast_rays(o3d.core.Tensor(rays))
    depth = hits["t_hit"].numpy().reshape(height, width).astype(np.float64)
    ids = hits["primitive_ids"].numpy().reshape(height, width).astype(np.int64)
    missed = ~np.isfinite(depth)
    ids[missed] = -1
    return ids, depth


def compare_open3d(points, triangles, width, height, ours_buffers, repeats: int) -> None:
    """Time Open3D casting the same pinhole rays as our buffers and print the agreement."""
    try:
        import open3d  # noqa: F401
    except ImportError:
        print(f"{'  open3d RaycastingScene':<34} open3d not installed — skipped")
        return
    rays = pixel_rays(width, height)

    def build_and_cast():
        return open3d_cast(open3d_scene(points, triangles), rays, width, height)

    t_full = best_of(build_and_cast, repeats)
    scene = open3d_scene(points, triangles)
    open3d_cast(scene, rays, width, height)  # builds the BVH
    t_cast = best_of(lambda: open3d_cast(scene, rays, width, height), repeats)
    ids, depth = open3d_cast(scene, rays, width, height)
    ours_ids = np.where(ours_buffers.mask, ours_buffers.triangle, -1)
    either = (ours_ids >= 0) | (ids >= 0)
    same = (ours_ids == ids) & either
    both = (ours_ids >= 0) & (ids >= 0)
    dz = np.abs(ours_buffers.depth[both] - depth[both])
    print(
        f"{'  open3d RaycastingScene':<34} {t_full * 1e3:7.1f}ms build+cast, "
        f"{t_cast * 1e3:.1f}ms cast only (open3d / ours: {t_full / T_OURS[0]:.1f}x with the "
        f"BVH build, {t_cast / T_OURS[0]:.1f}x casting only)\n{'':<36}same triangle on "
        f"{same.sum() / either.sum():.5f} "
        f"of covered pixels, coverage differs on {np.mean((ours_ids >= 0) != (ids >= 0)):.5f} "
        f"of all, |dz| median {np.median(dz):.1e} max {dz.max():.1e} mm"
    )


#: our rasteriser's time in the current case (for the ratio to Open3D)
T_OURS = [float("nan")]


def best_of(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    meshes = {100_000: bumpy_head(200, 252, rng), 200_000: bumpy_head(282, 356, rng)}

    start = time.perf_counter()
    points, triangles = meshes[100_000]
    rasterise(frontal_pinhole(points, 64, 48), triangles, 64, 48, perspective=True)
    print(f"first call (numba compile or cache load): {time.perf_counter() - start:.2f} s")

    print(f"{'case':<34} {'ours':>9} {'numpy':>9} {'ratio':>7}  agreement")
    cases = [(100_000, 640, 480), (100_000, 1024, 1024), (200_000, 1024, 1024)]
    for size, width, height in cases:
        points, triangles = meshes[size]
        screen = frontal_pinhole(points, width, height)

        def ours(screen=screen, triangles=triangles, width=width, height=height):
            return rasterise(screen, triangles, width, height, perspective=True)

        def peer(screen=screen, triangles=triangles, width=width, height=height):
            return rasterise_numpy(screen, triangles, width, height)

        t_ours = best_of(ours, args.repeats)
        t_peer = best_of(peer, max(1, args.repeats // 2))
        buffers = ours()
        culled = rasterise(screen, triangles, width, height, perspective=True,
                           cull_backfaces=True)  # fmt: skip
        t_culled = best_of(
            lambda s=screen, t=triangles, w=width, h=height: rasterise(
                s, t, w, h, perspective=True, cull_backfaces=True
            ),
            args.repeats,
        )
        ref_tri, ref_depth = peer()
        both = buffers.mask & (ref_tri >= 0)
        agree = (buffers.triangle == ref_tri).mean()
        depth_err = np.abs(buffers.depth[both] - ref_depth[both]).max()
        label = f"{len(triangles)} tris, {len(points)} verts, {width}x{height}"
        print(
            f"{label:<34} {t_ours * 1e3:7.1f}ms {t_peer * 1e3:7.0f}ms {t_peer / t_ours:6.0f}x"
            f"  ids {agree:.5f}, |dz| {depth_err:.1e} mm, coverage {buffers.mask.mean():.2f}"
        )
        same = np.array_equal(culled.triangle, buffers.triangle)
        print(f"{'  with cull_backfaces':<34} {t_culled * 1e3:7.1f}ms   (image identical: {same})")
        t_xyz = best_of(lambda b=buffers, p=points, t=triangles: interpolate(b, p, t), args.repeats)
        print(f"{'  interpolate xyz (coord. buffer)':<34} {t_xyz * 1e3:7.1f}ms")
        T_OURS[0] = t_ours
        compare_open3d(points, triangles, width, height, buffers, args.repeats)


if __name__ == "__main__":
    main()

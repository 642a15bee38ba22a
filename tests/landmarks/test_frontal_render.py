"""Frontal render fallback: a point picked in the render maps back to the ray-cast surface."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.geometry.conventions import uv_to_pixel
from morphable.geometry.mesh import TexturedMesh
from morphable.landmarks.render import (
    map_to_surface,
    render_frontal,
    texture_projection_r2,
    view_direction,
)


def bumpy_mesh(n: int = 40) -> TexturedMesh:
    """A face-sized bumpy height field z = f(x, y), facing +z, with a planar texture."""
    xs = np.linspace(-70.0, 70.0, n + 1)
    ys = np.linspace(-90.0, 90.0, n + 1)
    gx, gy = np.meshgrid(xs, ys)
    gz = 40 * np.exp(-(gx**2 + gy**2) / 4000) + 6 * np.sin(gx / 9) * np.cos(gy / 13)
    points = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    cols = n + 1
    tris = []
    for r in range(n):
        for c in range(n):
            a, b, d, e = r * cols + c, r * cols + c + 1, (r + 1) * cols + c, (r + 1) * cols + c + 1
            tris += [[a, b, e], [a, e, d]]  # counter-clockwise seen from +z
    uv = np.column_stack([(gx.ravel() + 70) / 140, (gy.ravel() + 90) / 180])
    tex = np.zeros((64, 48, 3), np.uint8)
    tex[..., 0] = np.arange(48)[None, :] * 5
    tex[..., 1] = np.arange(64)[:, None] * 4
    return TexturedMesh(points, np.array(tris), uv, texture=tex)


def rotation_y(degrees: float) -> np.ndarray:
    t = np.radians(degrees)
    return np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])


def ray_cast(mesh: TexturedMesh, origins: np.ndarray, direction: np.ndarray):
    """Nearest hit of rays (origins + t d, t > 0) with the mesh: Moller-Trumbore."""
    a, b, c = (mesh.points[mesh.triangles[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    hits = np.full((len(origins), 3), np.nan)
    for i, o in enumerate(origins):
        p = np.cross(direction, e2)
        det = np.einsum("ij,ij->i", e1, p)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o - a
            u = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, e1)
            v = (q @ direction) * inv
            t = np.einsum("ij,ij->i", e2, q) * inv
        ok = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        if ok.any():
            j = np.flatnonzero(ok)[np.argmin(t[ok])]
            hits[i] = o + t[j] * direction
    return hits


def unproject(view, pixels: np.ndarray) -> np.ndarray:
    """Points on the camera plane (depth 0) under render pixels, mesh frame."""
    r, u, f = view.rotation
    cx = (pixels[:, 0] - view.margin) / view.scale + view.origin[0]
    cy = view.origin[1] - (pixels[:, 1] - view.margin) / view.scale
    return cx[:, None] * r + cy[:, None] * u + 500.0 * f  # well in front of the face


@pytest.mark.parametrize("yaw", [0.0, 35.0])
def test_render_pick_maps_back_to_the_ray_cast_surface_point(rng, yaw):
    base = bumpy_mesh()
    rot = rotation_y(yaw)
    mesh = TexturedMesh(base.points @ rot.T, base.triangles, base.uv, texture=base.texture)
    direction = view_direction(mesh)
    # The mean normal of the (yawed) height field is its +z turned by the yaw.
    assert direction @ (rot @ [0, 0, 1.0]) > 0.99
    view = render_frontal(mesh, size=300)
    assert view.image.dtype == np.uint8 and max(view.image.shape[:2]) <= 300
    # Random sub-pixel positions well inside the visible surface.
    mask = view.buffers.mask
    ys, xs = np.nonzero(mask)
    pick = rng.choice(len(xs), size=40, replace=False)
    pixels = np.column_stack([xs[pick], ys[pick]]) + rng.uniform(-0.5, 0.5, size=(40, 2))
    surface = map_to_surface(view, mesh, pixels)
    truth = ray_cast(mesh, unproject(view, pixels), -view.rotation[2])
    on = surface.on_surface & np.isfinite(truth).all(axis=1)
    assert on.mean() > 0.9
    np.testing.assert_allclose(surface.points[on], truth[on], atol=1e-6)
    # Projection of the recovered points lands on the picked pixels.
    np.testing.assert_allclose(view.project(surface.points[on]), pixels[on], atol=1e-6)
    # Texture pixels: the UV of the surface point (planar UV of the unrotated mesh).
    flat = truth[on] @ rot  # back to the unrotated height field
    uv = np.column_stack([(flat[:, 0] + 70) / 140, (flat[:, 1] + 90) / 180])
    np.testing.assert_allclose(surface.texture_pixels[on], uv_to_pixel(uv, 48, 64), atol=1e-6)


def test_render_shows_the_texture_where_the_surface_is():
    mesh = bumpy_mesh()
    view = render_frontal(mesh, direction="z", size=200)
    centre = view.project(mesh.points[[len(mesh.points) // 2]])[0]
    x, y = np.rint(centre).astype(int)
    # Texture red = 5 * column, green = 4 * row: the middle of the texture.
    assert abs(int(view.image[y, x, 0]) - 5 * 24) <= 6
    assert abs(int(view.image[y, x, 1]) - 4 * 32) <= 6
    # Background around it.
    assert not view.buffers.mask[0, 0]


def test_points_beside_the_surface_get_the_nearest_point_and_a_distance():
    mesh = bumpy_mesh(10)
    view = render_frontal(mesh, direction="z", size=200)
    outside = np.array([[2.0, 2.0], [view.image.shape[1] - 3.0, 100.0]])
    surface = map_to_surface(view, mesh, outside)
    assert not surface.on_surface.any()
    assert np.all(surface.distance_px > 5)
    # The fallback is a point of the surface's outline (on a boundary triangle).
    np.testing.assert_allclose(
        np.einsum("pk,pkd->pd", surface.barycentric, mesh.points[mesh.triangles[surface.triangle]]),
        surface.points,
    )


def test_texture_projection_r2_tells_a_photo_from_an_atlas(rng):
    mesh = bumpy_mesh(12)
    assert texture_projection_r2(mesh) > 0.99
    shuffled = TexturedMesh(mesh.points, mesh.triangles, rng.permutation(mesh.uv))
    assert texture_projection_r2(shuffled) < 0.2


def test_untextured_mesh_is_shaded():
    mesh = bumpy_mesh(12)
    bare = TexturedMesh(mesh.points, mesh.triangles)
    view = render_frontal(bare, size=120)
    lit = view.image[view.buffers.mask]
    assert lit.std() > 3  # shading varies over the bumps
    with pytest.raises(ValueError):
        render_frontal(bare, size=4)


def test_false_colours_fall_back_to_a_shaded_render():
    """Issue 18: a mesh with heat-map vertex colours got 'no face found'."""
    from morphable.landmarks.render import skin_like

    mesh = bumpy_mesh()
    plain = TexturedMesh(mesh.points, mesh.triangles)
    z = (mesh.points[:, 2] - mesh.points[:, 2].min()) / np.ptp(mesh.points[:, 2])
    heat = np.rint(255 * np.stack([z, 1 - np.abs(2 * z - 1), 1 - z], axis=1)).astype(np.uint8)
    assert not skin_like(heat)
    shaded = render_frontal(plain, size=64).image
    np.testing.assert_array_equal(render_frontal(plain.with_colours(heat), size=64).image, shaded)
    rng = np.random.default_rng(0)
    skin = np.clip([205, 160, 130] + rng.normal(0, 12, (mesh.n_points, 3)), 0, 255).astype(np.uint8)
    assert skin_like(skin)
    coloured = render_frontal(plain.with_colours(skin), size=64).image
    assert not np.array_equal(coloured, shaded)

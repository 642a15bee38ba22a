"""Subject consensus by texture flow: two registrations of one skin slid apart and rejoined."""

import numpy as np
import pytest
from scipy import ndimage

from morphable.correspond.reference import _grid_in_polygon
from morphable.correspond.texture_flow import (
    FlowConfig,
    FlowFeature,
    NoColourError,
    SurfaceImage,
    band_feature,
    reference_raster,
    subject_consensus,
)
from morphable.geometry import TexturedMesh

WIDTH, HEIGHT = 60.0, 40.0  # mm, the scanned sheet
TEXEL = 0.1  # mm per texture pixel


def skin_texture(seed: int, shading: np.ndarray | None = None) -> np.ndarray:
    """(h, w, 3) uint8 skin: blotches of redness at the millimetre scale, optional shading."""
    rng = np.random.default_rng(seed)
    h, w = int(HEIGHT / TEXEL), int(WIDTH / TEXEL)
    redness = ndimage.gaussian_filter(rng.standard_normal((h, w)), 5.0)
    redness *= 0.15 / redness.std()
    base = np.array([0.75, 0.55, 0.45])
    rgb = base * np.exp(np.stack([redness, -redness, -0.8 * redness], axis=-1))
    if shading is not None:
        rgb = rgb * shading[..., None]
    return np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8)


def sheet(texture: np.ndarray, step: float = 0.5) -> TexturedMesh:
    """A flat scan (z = 0) of the sheet, texture mapped by position (v up)."""
    xs, ys = np.arange(0.0, WIDTH + 1e-9, step), np.arange(0.0, HEIGHT + 1e-9, step)
    x, y = np.meshgrid(xs, ys)
    points = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    idx = np.arange(x.size).reshape(x.shape)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    triangles = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    )
    uv = points[:, :2] / [WIDTH, HEIGHT]
    return TexturedMesh(points, triangles, uv=uv, texture=texture)


@pytest.fixture(scope="module")
def reference():
    square = np.array([[8.0, 6.0], [52.0, 6.0], [52.0, 34.0], [8.0, 34.0]])
    return _grid_in_polygon(square, 1.0)


def slide(uv_mm: np.ndarray) -> np.ndarray:
    """A smooth tangential slide up to about 1.2 mm, as an expression's cheek would make."""
    u, v = uv_mm[:, 0], uv_mm[:, 1]
    return np.column_stack([np.sin(u / 20.0) * np.cos(v / 25.0), 0.7 * np.cos(u / 25.0 + 0.5)])


def on_sheet(uv_mm: np.ndarray) -> np.ndarray:
    return np.column_stack([uv_mm, np.zeros(len(uv_mm))])


def test_rejoins_two_registrations_slid_apart_under_different_light(reference):
    hub_scan = sheet(skin_texture(3))
    # the same skin, photographed darker, with a gradient across it and the dappled light
    # of a bumpy surface (shading that changes at the scale of the skin's pattern)
    y, x = np.mgrid[0 : int(HEIGHT / TEXEL), 0 : int(WIDTH / TEXEL)]
    dapple = ndimage.gaussian_filter(np.random.default_rng(9).standard_normal(x.shape), 5.0)
    shading = (0.55 + 0.35 * x / x.max()) * np.exp(0.3 * dapple / dapple.std())
    other_scan = sheet(skin_texture(3, shading=shading))
    hub = on_sheet(reference.uv_mm)
    other = on_sheet(reference.uv_mm + slide(reference.uv_mm))
    before = np.linalg.norm(hub - other, axis=1)
    moved = subject_consensus([hub_scan, other_scan], [hub, other], reference, hub=0)
    after = np.linalg.norm(moved[0] - moved[1], axis=1)
    inner = (np.abs(reference.uv_mm - [30.0, 20.0]) < [18.0, 10.0]).all(axis=1)
    assert before[inner].mean() > 0.5
    assert after[inner].mean() < 0.25 * before[inner].mean()
    # they meet half-way (the consensus, not the hub, is the skin they meet on); on a flat
    # sheet both scans put that skin at the same place
    half_way = (hub + other) / 2
    for points in moved:
        assert np.linalg.norm(points - half_way, axis=1)[inner].mean() < 0.25 * before[inner].mean()
    for points in moved:
        assert np.abs(points[:, 2]).max() < 1e-9  # moved along the surface only


def test_one_scan_is_returned_unchanged(reference):
    scan = sheet(skin_texture(1))
    points = on_sheet(reference.uv_mm)
    (out,) = subject_consensus([scan], [points], reference)
    np.testing.assert_array_equal(out, points)


def test_bad_input_is_named(reference):
    scan = sheet(skin_texture(1))
    points = on_sheet(reference.uv_mm)
    with pytest.raises(ValueError, match="as many registrations"):
        subject_consensus([scan, scan], [points], reference)
    with pytest.raises(ValueError, match="hub"):
        subject_consensus([scan, scan], [points, points], reference, hub=2)
    with pytest.raises(ValueError, match="registration 1"):
        subject_consensus([scan, scan], [points, points[:-1]], reference)
    bare = TexturedMesh(scan.points, scan.triangles)
    with pytest.raises(NoColourError, match="scan 1 has neither") as caught:
        subject_consensus([scan, lambda: bare], [points, points], reference)
    assert caught.value.index == 1
    with pytest.raises(ValueError, match="smoothing_mm"):
        FlowConfig(smoothing_mm=-1.0)
    with pytest.raises(ValueError, match="coarse_mm"):
        FlowFeature("chromaticity", 1.0, 0.5, 5.0)
    with pytest.raises(ValueError, match="signal"):
        FlowFeature("hue", 0.4, 1.2, 5.0)
    with pytest.raises(ValueError, match="attachment"):
        FlowFeature("luminance", 0.4, 1.2, 0.0)
    with pytest.raises(ValueError, match="features"):
        FlowConfig(features=())
    with pytest.raises(ValueError, match="pixel_mm"):
        FlowConfig(pixel_mm=0.0)


def test_chromaticity_ignores_shading_and_holes():
    rng = np.random.default_rng(0)
    colour = np.clip(0.5 + 0.1 * rng.standard_normal((40, 40, 3)), 0.05, 1.0)
    valid = np.ones((40, 40), dtype=bool)
    valid[10:20, 10:20] = False
    image = SurfaceImage(colour, np.zeros((40, 40, 3)), valid)
    darker = SurfaceImage(colour * 0.4, np.zeros((40, 40, 3)), valid)
    a, b = band_feature(image, 1.0, 4.0), band_feature(darker, 1.0, 4.0)
    np.testing.assert_allclose(a, b, atol=1e-9)
    assert (a[~valid] == 0).all()
    assert np.isclose(a[valid].std(), 1.0)


def test_luminance_feature_sees_what_chromaticity_cannot():
    # a grey pattern (all channels alike) has no chromaticity, only luminance
    rng = np.random.default_rng(1)
    grey = np.clip(0.5 + 0.1 * ndimage.gaussian_filter(rng.standard_normal((40, 40)), 1.5), 0, 1)
    image = SurfaceImage(
        np.repeat(grey[..., None], 3, axis=2), np.zeros((40, 40, 3)), np.ones((40, 40), dtype=bool)
    )
    assert float(np.abs(band_feature(image, 1.0, 4.0, "chromaticity")).max()) == 0.0
    lum = band_feature(image, 1.0, 4.0, "luminance")
    assert np.isclose(lum.std(), 1.0)
    with pytest.raises(ValueError, match="signal"):
        band_feature(image, 1.0, 4.0, "hue")


def test_reference_raster_maps_the_layout_onto_the_image(reference):
    from morphable.raster import interpolate

    buffers, pixels = reference_raster(
        reference.texture_uv, reference.triangles, reference.extent, 0.5
    )
    h, w = buffers.shape
    (u0, v0), (u1, v1) = reference.extent
    assert (w, h) == (round((u1 - u0) / 0.5) + 1, round((v1 - v0) / 0.5) + 1)
    # each covered pixel centre shows the layout position it stands for (v up, y down)
    uv = interpolate(buffers, reference.uv_mm, reference.triangles)[buffers.mask]
    y, x = np.nonzero(buffers.mask)
    expected = np.column_stack([u0 + (x + 0.5) / w * (u1 - u0), v1 - (y + 0.5) / h * (v1 - v0)])
    np.testing.assert_allclose(uv, expected, atol=1e-6)
    # and the vertices' pixels are where the layout puts them
    at = interpolate(buffers, reference.uv_mm, reference.triangles)
    inside = buffers.mask[np.rint(pixels[:, 1]).astype(int), np.rint(pixels[:, 0]).astype(int)]
    assert inside.mean() > 0.9
    assert at.shape == (h, w, 2)


def test_run_task_leaves_a_scan_without_colour_alone_and_moves_the_others(reference, tmp_path):
    """The correspondence run's task: scans read from files, a colourless one skipped."""
    from morphable.correspond.dense import Registration
    from morphable.correspond.texture_flow import FlowConfig
    from morphable.io import write_mesh
    from morphable.pipeline.items import ScanRef, SubjectItem
    from morphable.pipeline.steps import consensus_task
    from morphable.transforms.similarity import Similarity

    textured = sheet(skin_texture(3))
    files = []
    for name, mesh in (
        ("a", textured),
        ("b", textured),
        ("bare", TexturedMesh(textured.points, textured.triangles)),
    ):
        path = tmp_path / f"{name}.obj"
        write_mesh(path, mesh)
        files.append(path)
    slid = reference.uv_mm + slide(reference.uv_mm)
    points = [on_sheet(reference.uv_mm), on_sheet(slid), on_sheet(slid)]
    registrations = [
        Registration(
            points=p,
            colours=np.zeros((reference.n_points, 3)),
            texture=None,
            covered=np.ones(reference.n_points, dtype=bool),
            texture_coverage=1.0,
            to_aligned=Similarity.identity(),
        )
        for p in points
    ]
    scans = tuple(ScanRef(f.stem, f, "S1", "neutral" if f.stem == "a" else "happy") for f in files)
    item = SubjectItem(scans, tuple(registrations), 0)
    out = consensus_task(item, reference=reference, config=FlowConfig())
    assert out[2] is None  # no colour: left as it was
    before = np.linalg.norm(points[0] - points[1], axis=1).mean()
    after = np.linalg.norm(out[0].points - out[1].points, axis=1).mean()
    assert after < 0.4 * before
    assert out[1].colours.std() > 0  # resampled from the texture


def test_skin_offsets_join_the_scans_that_have_data_without_the_hub():
    from morphable.correspond.texture_flow import flow_graph, skin_offsets

    edges = flow_graph(3, hub=0)  # (0, 1), (0, 2), (1, 2)
    # two vertices: the hub has data at the first only; scans 1 and 2 at both
    observed = np.zeros((3, 2, 2))
    observed[:, 0, 0] = [-1.0, -2.0, -1.0]  # scan 1 one pixel down of the hub, scan 2 two
    observed[2, 1, 1] = -3.0  # at the second vertex scan 2 sits 3 pixels right of scan 1
    weight = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    offsets, seen = skin_offsets(edges, observed, weight, 3)
    np.testing.assert_allclose(offsets[:, 0, 0], [-1.0, 0.0, 1.0], atol=1e-6)
    assert seen[:, 1].tolist() == [False, True, True]
    np.testing.assert_allclose(offsets[:, 1, 1], [0.0, -1.5, 1.5], atol=1e-6)
    with pytest.raises(ValueError, match="num_warp"):
        FlowConfig(num_warp=0)

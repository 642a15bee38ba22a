"""Landmarks as people and scanners give them: snapped, missing, refused, read as given."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from morphable.correspond.checks import check_landmarks, landmark_shortfall, outliers_to_keep
from morphable.correspond.inputs import scan_landmarks
from morphable.dataset import Scan, find_scans
from morphable.errors import MorphableError
from morphable.geometry import Landmarks, TexturedMesh
from morphable.geometry.conventions import pixel_to_uv
from morphable.io.landmarks import write_landmarks
from morphable.landmarks.run import MeshLandmarking, write_mesh_landmarks
from morphable.pipeline.correspond import CorrespondConfig, correspond_dataset
from morphable.synth import synthesise_dataset

SIZE = 96  # grid vertices per side; the texture is SIZE x SIZE pixels, 1 px ~ 0.5 mm
RIGHT_EYE_HOLE = (20, 36, 30, 38)  # cells c0 <= c < c1, r0 <= r < r1 removed
LEFT_EYE_HOLE = (60, 76, 30, 38)


def surface(x, y):
    """The grid's 3D point at texture pixel (x, y)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    return np.stack([0.5 * x, -0.5 * y, 4.0 * np.sin(x / 30.0) * np.cos(y / 40.0)], axis=-1)


@pytest.fixture(scope="module")
def face_grid() -> TexturedMesh:
    """A curved grid textured 1:1, with two eye holes."""
    r, c = np.mgrid[0:SIZE, 0:SIZE]
    pixels = np.column_stack([c.ravel(), r.ravel()]).astype(np.float64)
    triangles = []
    for rr in range(SIZE - 1):
        for cc in range(SIZE - 1):
            if any(
                c0 <= cc < c1 and r0 <= rr < r1
                for c0, c1, r0, r1 in (RIGHT_EYE_HOLE, LEFT_EYE_HOLE)
            ):
                continue
            a, b = rr * SIZE + cc, rr * SIZE + cc + 1
            d, e = a + SIZE, b + SIZE
            triangles += [[a, b, e], [a, e, d]]
    return TexturedMesh(
        surface(pixels[:, 0], pixels[:, 1]),
        np.array(triangles),
        pixel_to_uv(pixels, SIZE, SIZE),
        texture=np.zeros((SIZE, SIZE, 3), np.uint8),
    )


def face_pixels() -> np.ndarray:
    """(68, 2) iBUG-like texture landmarks, all on the surface, eyes on the holes' rims."""
    jaw = np.column_stack([np.linspace(10, 86, 17), 60 + 25 * np.sin(np.linspace(0, np.pi, 17))])
    brows = np.column_stack([np.r_[np.linspace(18, 38, 5), np.linspace(58, 78, 5)], [24.0] * 10])
    nose = np.column_stack([[48.0] * 4 + list(np.linspace(42, 54, 5)), [36, 40, 44, 48] + [54] * 5])
    # each eye: corners and lids on its hole's rim (the rim is the hole's boundary)
    right = np.array([[20, 34], [26, 30], [31, 30], [36, 34], [31, 38], [26, 38]], float)
    left = right + [40.0, 0.0]
    lips = np.column_stack([np.linspace(36, 60, 20), 70 + 4 * np.cos(np.linspace(0, 6, 20))])
    return np.concatenate([jaw, brows, nose, right, left, lips])


def assert_on_surface_at(points, pixels):
    """``points`` are the grid's (piecewise-linear) surface at ``pixels``."""
    expected = surface(*np.asarray(pixels, float).T)
    np.testing.assert_allclose(points[:, :2], expected[:, :2], atol=1e-9)
    np.testing.assert_allclose(points[:, 2], expected[:, 2], atol=0.01)  # linear vs curved


def a_scan(folder: Path) -> Scan:
    return Scan("s", folder / "s.obj", "F001", "neutral")


def test_rim_landmarks_snap_and_those_deep_in_a_hole_are_missing(face_grid, tmp_path):
    pixels = face_pixels()
    pixels[36] += [2.0, 0.0]  # 2 px into the hole from its outer corner: snapped back
    pixels[37] += [0.0, 2.5]  # 2.5 px (~1.25 mm) below the upper rim: snapped
    pixels[38] = [31.0, 34.0]  # the hole's middle, 4 px from the rims: missing
    pixels[41] = [26.0, 34.0]  # also 4 px off
    write_landmarks(tmp_path / "s.pts", Landmarks(pixels))
    found = scan_landmarks(a_scan(tmp_path), face_grid, CorrespondConfig())
    assert found.path == tmp_path / "s.pts"
    assert [found.status[i] for i in (36, 37, 38, 41)] == ["snapped", "snapped"] + [
        "off_surface"
    ] * 2
    np.testing.assert_array_equal(np.flatnonzero(~found.valid), [38, 41])
    np.testing.assert_allclose(found.points[36], surface(20.0, 34.0), atol=1e-9)
    np.testing.assert_allclose(found.points[37], surface(26.0, 30.0), atol=1e-9)
    others = np.setdiff1d(np.arange(68), [36, 37, 38, 41])
    assert_on_surface_at(found.points[others], pixels[others])
    check_landmarks(found.points, found.valid, found.path)  # 4 of 6 right-eye points left
    summary = found.summary()
    assert summary["snapped"] == [36, 37] and summary["off_surface"] == [38, 41]
    assert summary["sources"] == {"file": 68}


def test_a_scan_is_refused_only_when_a_group_the_warp_needs_is_short(face_grid, tmp_path):
    pixels = face_pixels()
    pixels[36:42] = [28.0, 34.0]  # the whole right eye inside its hole
    pixels[42:47] = [68.0, 34.0]  # five of the left eye's six too
    write_landmarks(tmp_path / "s.pts", Landmarks(pixels))
    found = scan_landmarks(a_scan(tmp_path), face_grid, CorrespondConfig())
    assert int((~found.valid).sum()) == 11
    with pytest.raises(MorphableError) as error:
        check_landmarks(found.points, found.valid, found.path)
    message = str(error.value)
    assert str(tmp_path / "s.pts") in message
    assert "right eye 0 of 6 (needs 2)" in message and "left eye 1 of 6 (needs 2)" in message
    assert "nose" not in message and "jaw" not in message


def test_the_refusal_rule_per_group():
    valid = np.ones(68, bool)
    assert landmark_shortfall(valid) == ""
    valid[:8] = False  # half the jaw outline hidden by a turned head: fine
    valid[60:68] = False  # the inner lips in the gap of an open mouth: fine
    valid[[36, 39, 42, 45]] = False  # four eye corners
    assert landmark_shortfall(valid) == ""
    valid[:16] = False  # a scanner that missed both sides of the outline: one point left
    assert landmark_shortfall(valid) == ""
    valid[16] = False
    assert landmark_shortfall(valid) == "too few landmarks for the warp: jaw 0 of 17 (needs 1)"
    dense = np.ones(112, bool)
    dense[36:48] = False  # the 68 eye points missing, the 12 extra eye points present
    assert landmark_shortfall(dense) == ""
    dense[68:80] = False
    assert "right eye 0 of 12" in landmark_shortfall(dense)
    assert landmark_shortfall(np.r_[np.ones(62, bool), np.zeros(21, bool)]).endswith(
        "62 of 83 present (needs 75%)"
    )


def test_a_scan_the_outliers_would_leave_short_keeps_only_the_fewest_of_them():
    valid = np.ones(68, bool)
    valid[:8] = False  # half the jaw hidden
    outliers = np.zeros(68, bool)
    outliers[8:17] = True  # the rest of the jaw far off (a wrong detection) ...
    outliers[[48, 54, 57]] = True  # ... and three lip points
    deviation = np.full(68, 2.0)
    deviation[8:17] = [40, 35, 50, 22, 60, 30, 45, 41, 38]
    deviation[[48, 54, 57]] = 25.0
    keep = outliers_to_keep(valid, outliers, deviation)
    assert np.flatnonzero(keep).tolist() == [11]  # the jaw's least deviant; lips stay out
    assert landmark_shortfall(valid & ~(outliers & ~keep)) == ""
    # 3D files: back up to 75 % present, least deviant first
    valid3 = np.ones(20, bool)
    outliers3 = np.zeros(20, bool)
    outliers3[:8] = True
    keep3 = outliers_to_keep(valid3, outliers3, np.arange(20.0)[::-1])
    assert np.flatnonzero(keep3).tolist() == [5, 6, 7]
    assert not outliers_to_keep(valid, np.zeros(68, bool), deviation).any()


def stage_result(points, status, source) -> MeshLandmarking:
    n = len(points)
    return MeshLandmarking(
        None,
        Landmarks(points, "mesh"),
        np.zeros(n, np.int64),
        np.tile([1.0, 0.0, 0.0], (n, 1)),
        np.full(n, -1, np.int64),
        tuple(status),
        source,
    )


def test_the_landmark_stage_mesh_csv_is_preferred_with_its_status_and_source(face_grid, tmp_path):
    pixels = face_pixels()
    write_landmarks(tmp_path / "s.pts", Landmarks(pixels))
    # e.g. `morphable landmark` fell back to the render: other points than the .pts maps to
    stage_points = surface(*pixels.T) + [0.0, 0.0, 1.5]
    status = ["ok"] * 68
    status[40] = "off_surface"
    status[3] = "snapped"
    write_mesh_landmarks(tmp_path / "s.mesh.csv", stage_result(stage_points, status, "render"))
    os.utime(tmp_path / "s.pts", ns=(10**18, 10**18))
    os.utime(tmp_path / "s.mesh.csv", ns=(2 * 10**18, 2 * 10**18))
    found = scan_landmarks(a_scan(tmp_path), face_grid, CorrespondConfig())
    assert found.path == tmp_path / "s.mesh.csv"
    np.testing.assert_allclose(found.points, stage_points, atol=1e-12)
    np.testing.assert_array_equal(np.flatnonzero(~found.valid), [40])
    assert found.source == ("render",) * 68 and found.status == tuple(status)
    # a .pts edited after the stage wrote the .mesh.csv is mapped afresh
    os.utime(tmp_path / "s.pts", ns=(3 * 10**18, 3 * 10**18))
    again = scan_landmarks(a_scan(tmp_path), face_grid, CorrespondConfig())
    assert again.path == tmp_path / "s.pts"
    assert_on_surface_at(again.points, pixels)
    # a hand-corrected .pts says so
    (tmp_path / "s.pts.manual").write_text("")
    assert scan_landmarks(a_scan(tmp_path), face_grid, CorrespondConfig()).source[0] == "manual"
    # other suffixes (e.g. synthetic truth) never look for a .mesh.csv
    write_landmarks(tmp_path / "s.gt.pts", Landmarks(pixels))
    truth = scan_landmarks(a_scan(tmp_path), face_grid, CorrespondConfig(landmark_suffix=".gt.pts"))
    assert truth.path == tmp_path / "s.gt.pts"


@pytest.mark.parametrize("suffix", [".csv", ".bnd", ".ljson"])
def test_3d_landmark_files_are_taken_as_given(suffix, tmp_path, rng):
    n = 83 if suffix == ".bnd" else 68
    points = rng.normal(scale=40.0, size=(n, 3))  # on no surface: nothing is mapped or snapped
    write_landmarks(tmp_path / f"s{suffix}", Landmarks(points, "mesh"))
    bare = TexturedMesh(np.eye(3), np.array([[0, 1, 2]]))  # no texture coordinates
    found = scan_landmarks(a_scan(tmp_path), bare, CorrespondConfig(landmark_suffix=suffix))
    np.testing.assert_array_equal(found.points, points)
    assert found.valid.all() and set(found.status) == {"given"} and set(found.source) == {"file"}


@pytest.fixture(scope="module")
def small_synthetic(tmp_path_factory):
    data = tmp_path_factory.mktemp("lm-input") / "scans"
    synthesise_dataset(data, subjects=2, emotions=("neutral", "happy"), seed=5, workers=1)
    return data, find_scans(data)


def write_annotations(dataset, folder: Path, bad: set[str]) -> None:
    """True texture landmarks, except the scans in ``bad``: both eyes far off the face."""
    for scan in dataset:
        with np.load(scan.path.with_name(scan.path.stem + ".gt.npz")) as truth:
            pixels = np.array(truth["landmarks_2d"])
        if scan.id in bad:
            pixels[36:48] = [1.0, 1.0]  # the photograph's corner: on no textured triangle
        target = folder / f"{scan.id}.pts"
        target.parent.mkdir(parents=True, exist_ok=True)
        write_landmarks(target, Landmarks(pixels))


def test_a_batch_refuses_the_scan_short_of_landmarks_and_registers_the_others(
    small_synthetic, tmp_path
):
    data, dataset = small_synthetic
    bad = dataset.scans[1].id
    write_annotations(dataset, tmp_path / "lm", {bad})
    config = CorrespondConfig(landmarks_dir=tmp_path / "lm", grid_step=3.0, texture_width=64)
    result = correspond_dataset(dataset, tmp_path / "out", config)
    assert list(result.failed) == [bad]
    assert "right eye 0 of 6" in result.failed[bad] and f"{bad}.pts" in result.failed[bad]
    assert len(result.registered) == len(dataset) - 1
    meta = json.loads((tmp_path / "out" / "registered" / f"{dataset.scans[0].id}.json").read_text())
    assert meta["landmarks"]["file"].endswith(f"{dataset.scans[0].id}.pts")


def test_a_batch_fails_only_when_fewer_than_two_scans_remain(small_synthetic, tmp_path):
    data, dataset = small_synthetic
    write_annotations(dataset, tmp_path / "lm", {s.id for s in dataset.scans[1:]})
    config = CorrespondConfig(landmarks_dir=tmp_path / "lm", grid_step=3.0, texture_width=64)
    with pytest.raises(MorphableError, match="need at least 2 landmarked scans, have 1"):
        correspond_dataset(dataset, tmp_path / "out", config)


def test_a_landmark_far_from_the_mean_is_an_outlier_even_when_many_scans_share_it(rng):
    from morphable.alignment.incomplete import gpa_incomplete
    from morphable.correspond.checks import MAX_LANDMARK_DEVIATION_MM, landmark_outliers

    base = surface(*face_pixels().T) * 2.0  # a ~100 mm face
    shapes = base[None] + rng.normal(scale=1.0, size=(20, 68, 3))
    hidden = np.arange(20) < 8  # a hidden jaw point clicked on the cheek: 8 of 20 scans
    shapes[hidden, 15] += [-30.0, 0.0, 5.0]
    completion = gpa_incomplete(
        shapes, np.ones((20, 68), bool), post_align=True, rescale_to_input=True
    )
    assert MAX_LANDMARK_DEVIATION_MM < 30.0
    outliers = landmark_outliers(completion)
    np.testing.assert_array_equal(outliers[:, 15], hidden)
    assert not outliers[:, :15].any() and not outliers[:, 16:].any()
    # the robust z-score alone lets a corruption this common through
    assert not landmark_outliers(completion, max_mm=None)[:, 15].all()


@pytest.mark.parametrize(("status", "dropped"), [("given", False), ("ok", True)])
def test_3d_landmark_files_are_taken_as_given_and_2d_ones_lose_their_outliers(
    rng, status, dropped
):
    """A broad jaw in a 3D file is that face's own: it stays; the same points from a 2D
    image are outliers (a hidden jaw point clicked on the cheek) and go missing."""
    from morphable.pipeline.correspond import _align
    from morphable.pipeline.items import LandmarkResult

    base = surface(*face_pixels().T) * 2.0
    shapes = base[None] + rng.normal(scale=1.0, size=(20, 68, 3))
    shapes[:6, 13:17] += [-30.0, 0.0, 5.0]  # six scans' far jaw 30 mm out
    found = {
        f"s{k}": LandmarkResult(points, np.ones(68, bool), {}, None, (status,) * 68, 1.0)
        for k, points in enumerate(shapes)
    }
    _, final = _align(found, CorrespondConfig())
    kept = np.stack([final[f"s{k}"].valid for k in range(20)])
    assert kept[:6, 13:17].all() != dropped
    assert kept[6:].all() and kept[:, :13].all()


def test_a_scan_the_landmark_stage_found_in_cm_is_registered_in_mm(small_synthetic, tmp_path):
    """The ``.frame.json`` beside a ``.pts`` gives the scan's unit; the registration is in
    mm whatever the file's unit, as the ``.mesh.csv`` landmarks are."""
    from morphable.correspond.folder import read_registered_mesh
    from morphable.io import read_mesh, write_mesh
    from morphable.landmarks.orientation import ScanFrame, write_frame

    data, dataset = small_synthetic
    write_annotations(dataset, tmp_path / "lm", set())
    in_cm = tmp_path / "cm"
    for scan in dataset:
        mesh = read_mesh(scan.path)
        target = in_cm / scan.path.relative_to(data)
        target.parent.mkdir(parents=True, exist_ok=True)
        write_mesh(target, mesh.with_points(mesh.points / 10.0))
        frame = ScanFrame(
            unit="cm",
            scale=10.0,
            up=(0.0, 1.0, 0.0),
            forward=(0.0, 0.0, 1.0),
            unit_source="extent",
            up_source="assumed",
            diagonal=float("nan"),
        )
        write_frame(tmp_path / "lm" / f"{scan.id}.frame.json", frame)
    config = CorrespondConfig(landmarks_dir=tmp_path / "lm", grid_step=3.0, texture_width=64)
    cm_data = find_scans(in_cm)
    result = correspond_dataset(cm_data, tmp_path / "out-cm", config)
    assert len(result.registered) == len(dataset)
    for frame_file in (tmp_path / "lm").rglob("*.frame.json"):
        frame_file.unlink()
    correspond_dataset(dataset, tmp_path / "out-mm", config)
    for scan in dataset:
        cm = read_registered_mesh(tmp_path / "out-cm", scan.id).points
        mm = read_registered_mesh(tmp_path / "out-mm", scan.id).points
        assert np.abs(cm - mm).max() < 0.01  # mm: the OBJ's printed digits, not a factor 10
    meta = json.loads(
        (tmp_path / "out-cm" / "registered" / f"{dataset.scans[0].id}.json").read_text()
    )
    assert meta["landmarks"]["scale_to_mm"] == 10.0


def test_contour_march_re_places_the_2d_cheek_contour_and_records_it(small_synthetic, tmp_path):
    data, dataset = small_synthetic
    write_annotations(dataset, tmp_path / "lm", set())
    config = CorrespondConfig(
        landmarks_dir=tmp_path / "lm", grid_step=3.0, texture_width=64, contour="march"
    )
    result = correspond_dataset(dataset, tmp_path / "out", config)
    assert len(result.registered) == len(dataset)
    moved = []
    for scan in dataset:
        meta = json.loads((tmp_path / "out" / "registered" / f"{scan.id}.json").read_text())
        marched, dropped = (
            meta["landmarks"]["contour_marched"],
            meta["landmarks"]["contour_dropped"],
        )
        assert set(marched) | set(dropped) <= {0, 1, 2, 3, 4, 12, 13, 14, 15, 16}
        assert not set(dropped) & set(marched)
        moved += marched
    assert moved  # the synthetic heads' cheeks turn within reach of the clicks


@pytest.fixture(scope="module")
def hard_synthetic(tmp_path_factory):
    """Scanner holes over the eyes and a missed jaw underside, with annotator clicks."""
    data = tmp_path_factory.mktemp("lm-lift") / "scans"
    synthesise_dataset(
        data, subjects=2, emotions=("neutral", "happy"), seed=4, workers=1, conditions="hard"
    )
    return find_scans(data)


def test_2d_clicks_off_the_surface_are_lifted_onto_their_texture_rays(hard_synthetic, tmp_path):
    common = {"landmark_suffix": ".annot.pts", "grid_step": 3.0, "texture_width": 64}
    lifted = correspond_dataset(hard_synthetic, tmp_path / "on", CorrespondConfig(**common))
    plain = correspond_dataset(
        hard_synthetic, tmp_path / "off", CorrespondConfig(**common, lift_along_rays=False)
    )
    assert len(lifted.registered) == len(plain.registered) == len(hard_synthetic)
    contour = {0, 1, 2, 3, 4, 12, 13, 14, 15, 16}
    total = 0
    for scan in hard_synthetic:
        on = json.loads((tmp_path / "on" / "registered" / f"{scan.id}.json").read_text())
        off = json.loads((tmp_path / "off" / "registered" / f"{scan.id}.json").read_text())
        points = set(on["landmarks"].get("lifted", []))
        assert "lifted" not in off["landmarks"]
        assert points <= set(on["landmarks"]["off_surface"]) - contour
        assert points <= set(off["missing_landmarks"])  # missing without the rays
        assert not points & set(on["missing_landmarks"])  # present with them
        if points:
            assert on["landmarks"]["texture_camera_px"] < 0.01  # one camera's photograph
        total += len(points)
    assert total  # the hard scanner leaves clicks in holes and below the scanned jaw


def test_points_the_texture_camera_can_lift_count_towards_the_warps_minimum(
    hard_synthetic, tmp_path
):
    """Without snapping, the hard scanner's eye holes leave a scan's eye group short of
    on-surface clicks; the clicks there can be lifted, so the scan is not refused."""
    common = {
        "landmark_suffix": ".annot.pts",
        "grid_step": 3.0,
        "texture_width": 64,
        "snap_tolerance_px": 0.0,
        "snap_tolerance_mm": 0.0,
    }
    # without the rays, 3 of the 4 scans are refused (an eye with 0-1 of 6 points) and
    # the batch has too few left
    with pytest.raises(MorphableError, match="need at least 2 landmarked scans, have 1"):
        correspond_dataset(
            hard_synthetic, tmp_path / "off", CorrespondConfig(**common, lift_along_rays=False)
        )
    lifted = correspond_dataset(hard_synthetic, tmp_path / "on", CorrespondConfig(**common))
    # one scan's far eye hole opens onto the unscanned side of the head: its clicks are
    # not inside the textured face, so they do not count, and that scan is still refused
    assert len(lifted.registered) == 3
    assert [why.endswith("counting lifted points") for why in lifted.failed.values()] == [True]
    assert "right eye" in next(iter(lifted.failed.values()))
    eyes = set(range(36, 48))
    for scan_id in lifted.registered:
        meta = json.loads((tmp_path / "on" / "registered" / f"{scan_id}.json").read_text())
        assert set(meta["landmarks"]["lifted"]) & eyes


def test_clicks_in_the_textured_faces_holes_are_enclosed_and_the_background_is_not(
    hard_synthetic,
):
    from morphable.correspond.inputs import enclosed_by_texture
    from morphable.io import read_mesh
    from morphable.io.landmarks import read_landmarks

    scan = hard_synthetic.scans[0]
    mesh = read_mesh(scan.path)
    clicks = read_landmarks(scan.path.with_name(scan.path.stem + ".annot.pts")).points
    height, width = mesh.texture.shape[:2]
    pixels = np.vstack([clicks[27:36], [[0.0, 0.0], [width - 1.0, 0.0], [np.nan, 5.0]]])
    inside = enclosed_by_texture(mesh, pixels)
    assert inside[:9].all()  # the nose: on the textured surface
    assert not inside[9:].any()  # the photograph's corners, a NaN row
    with np.load(scan.path.with_name(scan.path.stem + ".gt.npz")) as truth:
        in_holes = ~truth["annotator_on_surface"] & (truth["annotator_offset_px"] > 0)
    eyes = np.zeros(68, bool)
    eyes[36:48] = True
    assert enclosed_by_texture(mesh, clicks)[in_holes & eyes].any()


def test_a_scan_short_even_counting_liftable_points_is_refused_saying_so(tmp_path):
    valid = np.ones(68, bool)
    valid[36:42] = False
    lift = np.zeros(68, bool)
    lift[36] = True
    points = np.random.default_rng(0).normal(0, 30, (68, 3))
    with pytest.raises(MorphableError, match="right eye 1 of 6 .*counting lifted points"):
        check_landmarks(points, valid, tmp_path / "a.pts", liftable=lift)
    lift[37] = True
    check_landmarks(points, valid, tmp_path / "a.pts", liftable=lift)  # 2 of 6: enough

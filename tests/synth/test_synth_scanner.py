"""The pseudo-3D scanner: exact ground truth, texture mapping, holes, poses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from morphable.geometry.conventions import uv_to_pixel
from morphable.geometry.ops import vertex_normals
from morphable.raster import sample_texture
from morphable.synth import Pose, ScannerConfig, procedural_prior, scan
from morphable.synth.scanner import OUTLINE_LANDMARKS


@pytest.fixture(scope="module")
def prior():
    return procedural_prior()


@pytest.fixture(scope="module")
def scanned(prior):
    rng = np.random.default_rng(11)
    identity = prior.sample_identity(rng)
    albedo = prior.albedo(rng)
    points = prior.shape(identity, prior.expression("happy", rng))
    config = ScannerConfig(blob_holes=(3, 3))
    return scan(points, prior.topology, albedo, rng, config=config), config


def _reconstruct(prior, truth):
    corners = prior.topology.triangles[truth.triangle]
    return np.einsum("pk,pkd->pd", truth.barycentric, truth.points[corners])


def test_sizes(scanned):
    result, config = scanned
    mesh = result.mesh
    assert 25_000 <= mesh.n_points <= 60_000
    assert 1.8 * mesh.n_points < mesh.n_triangles < 2.0 * mesh.n_points
    assert mesh.texture.shape == (config.height, config.width, 3)
    assert mesh.has_per_vertex_uv
    assert len(result.truth.triangle) == mesh.n_points


def test_ground_truth_reconstructs_every_vertex(prior, scanned):
    result, config = scanned
    truth, mesh = result.truth, result.mesh
    surface = _reconstruct(prior, truth)
    distance = np.linalg.norm(mesh.points - surface, axis=1)
    assert distance.max() < 1.0
    sigma = config.depth_noise
    assert abs(distance.mean() - sigma * np.sqrt(2 / np.pi)) < 0.1 * sigma
    np.testing.assert_allclose(distance, np.abs(truth.noise), atol=1e-9)
    # barycentrics are valid 3D weights, and the true surface point sits on its pixel's
    # ray (perspective-correct rasterisation): it projects onto the vertex's pixel
    assert (truth.barycentric > -1e-9).all()
    np.testing.assert_allclose(truth.barycentric.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(config.project(surface)[:, :2], truth.pixel, atol=1e-6)
    # noise is along the ray: the noisy vertex projects to the same pixel
    np.testing.assert_allclose(config.project(mesh.points)[:, :2], truth.pixel, atol=1e-6)


def test_true_mesh_is_the_posed_shape(prior, scanned):
    result, _ = scanned
    truth = result.truth
    pose = truth.pose
    canonical = (truth.points - pose.translation) @ pose.rotation
    # rigid: inter-vertex distances equal those of a canonical-frame shape
    lm = prior.topology.landmarks
    np.testing.assert_allclose(truth.landmarks_3d, truth.points[lm])
    d_scan = np.linalg.norm(truth.points[lm[36]] - truth.points[lm[45]])
    d_can = np.linalg.norm(canonical[lm[36]] - canonical[lm[45]])
    assert d_scan == pytest.approx(d_can)


def test_landmarks_project_onto_their_pixels(scanned):
    result, config = scanned
    truth = result.truth
    np.testing.assert_allclose(config.project(truth.landmarks_3d)[:, :2], truth.landmarks_2d)
    # this pose turns the nose towards +x: the nose and the -x half of the face are seen
    assert truth.pose.yaw > 10
    assert truth.landmarks_visible[[*range(0, 9), *range(17, 22), *range(27, 42), 48]].all()
    assert truth.landmarks_visible.sum() >= 55
    h, w = config.height, config.width
    assert ((truth.landmarks_2d >= 0) & (truth.landmarks_2d < [w, h])).all()


def test_texture_at_vertex_uv_is_its_pixel_colour(scanned):
    result, config = scanned
    mesh, truth = result.mesh, result.truth
    pixels = uv_to_pixel(mesh.uv, config.width, config.height)
    np.testing.assert_allclose(pixels, truth.pixel, atol=1e-9)
    sampled = sample_texture(mesh.texture, mesh.uv)
    expected = mesh.texture[truth.pixel[:, 1], truth.pixel[:, 0]] / 255.0
    np.testing.assert_allclose(sampled, expected, atol=1e-9)
    # the face is not background: skin is brighter and redder than a grey backdrop mostly
    assert (expected[:, 0] > expected[:, 2]).mean() > 0.8


def test_scan_triangles_face_the_camera(scanned):
    result, config = scanned
    mesh = result.mesh
    normals = mesh.triangle_normals
    centroids = mesh.points[mesh.triangles].mean(axis=1)
    view = np.asarray(config.camera_centre) - centroids
    assert (np.einsum("md,md->m", normals, view) > 0).mean() > 0.99


def test_scan_has_holes(scanned):
    result, _ = scanned
    tri = result.mesh.triangles
    edges = np.sort(tri[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = unique[counts == 1]
    n = result.mesh.n_points
    graph = coo_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])), shape=(n, n))
    on_boundary = np.unique(boundary)
    _, labels = connected_components(graph, directed=False)
    loops = len(np.unique(labels[on_boundary]))
    assert loops >= 4  # outline + the three blob holes (+ grazing/hair holes)


def test_random_poses_within_range():
    config = ScannerConfig()
    rng = np.random.default_rng(0)
    poses = [Pose.sample(config, rng) for _ in range(300)]
    angles = np.array([[p.pitch, p.yaw, p.roll] for p in poses])
    assert (np.abs(angles) <= [config.max_pitch, config.max_yaw, config.max_roll]).all()
    assert (np.abs(angles).max(axis=0) > 0.9 * np.array([12.0, 25.0, 6.0])).all()
    offsets = np.array([p.translation for p in poses])
    assert (np.abs(offsets) <= config.max_offset).all()
    for p in poses[:10]:
        r = p.rotation
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)


def test_self_occluded_landmarks_are_flagged(prior):
    rng = np.random.default_rng(2)
    albedo = prior.albedo(rng)
    points = prior.topology.points
    turned = Pose(0.0, 60.0, 0.0, np.zeros(3))
    result = scan(points, prior.topology, albedo, rng, pose=turned)
    visible = result.truth.landmarks_visible
    # nose turned towards +x: the subject's left jaw (iBUG 14-16, +x) goes behind the
    # face, the right one (iBUG 0-2, -x) turns towards the camera
    assert not visible[14:17].any()
    assert visible[:3].all() and visible[30]
    frontal = scan(points, prior.topology, albedo, rng, pose=Pose(0.0, 0.0, 0.0, np.zeros(3)))
    assert frontal.truth.landmarks_visible.all()


def test_scanner_rejects_wrong_shape(prior):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="shape"):
        scan(prior.topology.points[:-1], prior.topology, prior.albedo(rng), rng)


def test_photograph_shows_the_face_where_the_camera_puts_it(scanned):
    # the albedo, rendering and camera agree: dark pupils at the projected eye centres,
    # red lips at the projected lip landmarks, skin on the cheek
    result, config = scanned
    truth, texture = result.truth, result.mesh.texture.astype(float) / 255.0
    lm3d = truth.landmarks_3d

    def colour(point3d):
        x, y = np.round(config.project(point3d[None])[0, :2]).astype(int)
        return texture[y, x]

    cheek = colour(0.5 * (lm3d[3] + lm3d[31]))
    for eye in (slice(36, 42), slice(42, 48)):
        pupil = colour(lm3d[eye].mean(axis=0))
        assert pupil.sum() < 0.5 * cheek.sum()
    lip = colour(0.5 * (lm3d[51] + lm3d[62]))
    assert lip[0] / lip[1] > 1.1 * cheek[0] / cheek[1]


def test_annotation_is_the_anatomical_truth_off_the_jaw_contour(scanned):
    result, config = scanned
    truth = result.truth
    kept = np.setdiff1d(np.arange(68), OUTLINE_LANDMARKS)
    np.testing.assert_array_equal(OUTLINE_LANDMARKS, [0, 1, 2, 3, 4, 12, 13, 14, 15, 16])
    np.testing.assert_array_equal(truth.annotation_2d[kept], truth.landmarks_2d[kept])
    np.testing.assert_array_equal(truth.annotation_3d[kept], truth.landmarks_3d[kept])
    np.testing.assert_array_equal(truth.annotation_visible[kept], truth.landmarks_visible[kept])
    # every contour point is a visible true-surface point seen at its pixel centre
    contour = truth.annotation_2d[OUTLINE_LANDMARKS]
    assert truth.annotation_visible[OUTLINE_LANDMARKS].all()
    np.testing.assert_allclose(config.project(truth.annotation_3d)[:, :2], truth.annotation_2d)
    np.testing.assert_array_equal(contour, np.round(contour))


def test_contour_points_march_to_the_outline_of_a_turned_head(prior):
    rng = np.random.default_rng(4)
    albedo = prior.albedo(rng)
    points = prior.topology.points
    config = ScannerConfig()
    frontal = scan(points, prior.topology, albedo, rng, pose=Pose(0.0, 0.0, 0.0, np.zeros(3)))
    turned = scan(points, prior.topology, albedo, rng, pose=Pose(0.0, 35.0, 0.0, np.zeros(3)))
    # frontal: the outline is a few pixels from the anatomical contour (0.04 of the
    # distance between the outer eye corners at most)
    f = frontal.truth
    shift = np.linalg.norm(f.annotation_2d - f.landmarks_2d, axis=1)[OUTLINE_LANDMARKS]
    assert shift.max() < 0.04 * np.linalg.norm(f.landmarks_2d[36] - f.landmarks_2d[45])
    # turned (nose towards +x, image right): the far contour (iBUG 12-16, +x) is hidden at
    # its anatomical points but annotated on the cheek's silhouette, nearer the nose
    t = turned.truth
    assert not t.landmarks_visible[14:17].any()
    assert t.annotation_visible[12:17].all()
    nose = t.landmarks_3d[30]
    nearer = np.linalg.norm(t.annotation_3d[12:17] - nose, axis=1) + 10.0
    assert (nearer < np.linalg.norm(t.landmarks_3d[12:17] - nose, axis=1)).all()
    # on the silhouette: the surface there is seen at a grazing angle
    view = np.asarray(config.camera_centre) - t.annotation_3d[14]
    shape = prior.topology
    normals = vertex_normals(t.points, shape.triangles)
    nearest = np.argmin(np.linalg.norm(t.points - t.annotation_3d[14], axis=1))
    assert abs(normals[nearest] @ view / np.linalg.norm(view)) < 0.35
    # the near contour (0-4) moves back towards the ear: outwards in the image (-x)
    assert (t.annotation_2d[0:5, 0] < t.landmarks_2d[0:5, 0] - 10.0).all()


def test_the_scanner_camera_is_a_translation_and_a_pinhole():
    from morphable.imaging.camera import Pinhole

    config = ScannerConfig()
    camera = config.camera
    assert camera.rotation_matrix is None and isinstance(camera.projection, Pinhole)
    points = np.random.default_rng(0).normal(size=(10, 3)) * 50.0
    screen = config.project(points)
    np.testing.assert_allclose(screen[:, 2], config.camera_centre[2] - points[:, 2])
    np.testing.assert_allclose(camera.back_project(screen[:, :2], screen[:, 2]), points, atol=1e-9)

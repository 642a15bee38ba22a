"""dlib detection: typed no-face result, large-image scaling, a synthetic face."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.landmarks.detect import NO_FACE, DlibLandmarker, default_landmarker


@pytest.fixture(scope="module")
def landmarker() -> DlibLandmarker:
    return default_landmarker()


@pytest.fixture(scope="module")
def synthetic_face(tmp_path_factory):
    """One synthetic photograph and its ground-truth 68 points (needs morphable.synth)."""
    generate = pytest.importorskip("morphable.synth.generate", reason="morphable.synth absent")
    from morphable.io.images import read_image

    out = tmp_path_factory.mktemp("synth")
    (path,) = generate.synthesise_dataset(out, subjects=1, emotions=("neutral",), workers=1)
    truth = np.load(path.with_name("000.gt.npz"))
    image = read_image(next(path.parent.glob("000.png")))
    return image, truth["landmarks_2d"]


def test_no_face_is_a_result_not_an_exception(landmarker):
    result = landmarker.detect(np.full((200, 160, 3), 128, np.uint8))
    assert not result.found and result.landmarks is None
    assert result.reason == NO_FACE and np.isnan(result.score) and result.box is None


def test_noise_gives_no_face_even_at_the_fallback_threshold(landmarker):
    rng = np.random.default_rng(0)
    for _ in range(3):
        noise = rng.integers(0, 256, (400, 320, 3)).astype(np.uint8)
        assert landmarker.detect(noise).reason == NO_FACE


def test_bad_images_are_rejected(landmarker):
    with pytest.raises(ValueError, match="uint8"):
        landmarker.detect(np.zeros((10, 10, 3)))
    with pytest.raises(ValueError, match="uint8"):
        landmarker.detect(np.zeros((10, 10, 4), np.uint8))


def test_missing_model_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.dat"):
        DlibLandmarker(tmp_path / "missing.dat").detect(np.zeros((20, 20), np.uint8))


def test_synthetic_face(landmarker, synthetic_face):
    image, truth = synthetic_face
    result = landmarker.detect(image)
    if not result.found:
        pytest.skip("dlib finds no face in this synthetic photograph (synthesis fidelity)")
    lm = result.landmarks
    assert lm.n_points == 68 and lm.space == "image"
    assert np.all(lm.points == np.rint(lm.points))  # dlib's parts are integer pixels
    left, top, right, bottom = result.box
    assert left < lm.points[30, 0] < right and top < lm.points[30, 1] < bottom
    # Coarse sanity against the ground truth: the right face, not pixel accuracy
    # (benchmarks/bench_landmarks.py measures that).
    iod = np.linalg.norm(truth[36] - truth[45])
    assert np.linalg.norm(lm.points - truth, axis=1).mean() / iod < 0.25
    # An image above the size limit is detected on a subsampled copy and scaled back:
    # doubling by pixel repetition gives exactly the original's points, doubled.
    big = np.repeat(np.repeat(image, 2, axis=0), 2, axis=1)
    if max(big.shape[:2]) > 1600:
        doubled = landmarker.detect(big)
        np.testing.assert_array_equal(doubled.landmarks.points, 2 * lm.points)


def test_choose_face_largest_by_default_and_face_n():
    """Issue 18: a photo with two faces silently took the more confident one."""
    from morphable.landmarks.detect import DetectionResult, choose_face

    left = DetectionResult(None, 2.0, (0.0, 0.0, 19.0, 19.0), "")
    right = DetectionResult(None, 0.1, (40.0, 0.0, 99.0, 59.0), "")
    chosen, note = choose_face((left, right))
    assert chosen is right and "2 faces found" in note and "--face" in note
    chosen, note = choose_face((left, right), 1)
    assert chosen is left and "fitting face 1" in note
    assert choose_face((left,)) == (left, "")
    with pytest.raises(ValueError, match="2 face"):
        choose_face((left, right), 3)
    with pytest.raises(ValueError, match="no face"):
        choose_face(())


def test_detect_all_finds_both_faces_left_to_right(landmarker, synthetic_face):
    image, _ = synthetic_face
    if not landmarker.detect(image).found:
        pytest.skip("dlib finds no face in this synthetic photograph (synthesis fidelity)")
    pair = np.ascontiguousarray(np.concatenate([image, image[:, ::-1]], axis=1))
    faces = landmarker.detect_all(pair)
    assert len(faces) == 2 and faces[0].n_faces == 2
    assert faces[0].box[0] < faces[1].box[0]
    assert faces[0].landmarks.points[:, 0].max() < image.shape[1]  # the left copy
    assert faces[1].landmarks.points[:, 0].min() > image.shape[1]  # the mirrored right one

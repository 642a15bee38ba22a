import numpy as np
import pytest

from morphable.errors import FormatError
from morphable.io.images import read_image, write_image


@pytest.mark.parametrize("suffix", [".png", ".bmp"])
def test_lossless_round_trip(tmp_path, rng, suffix):
    image = rng.integers(0, 256, (7, 5, 3), dtype=np.uint8)
    write_image(tmp_path / f"t{suffix}", image)
    np.testing.assert_array_equal(read_image(tmp_path / f"t{suffix}"), image)


def test_jpeg_round_trip_is_close(tmp_path):
    image = np.full((16, 16, 3), 128, np.uint8)
    write_image(tmp_path / "t.jpg", image)
    assert np.abs(read_image(tmp_path / "t.jpg").astype(int) - 128).max() <= 2


def test_truncated_and_missing_images_name_the_file(tmp_path, rng):
    write_image(tmp_path / "t.png", rng.integers(0, 256, (64, 64, 3), dtype=np.uint8))
    data = (tmp_path / "t.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="cut.png"):
        read_image(tmp_path / "cut.png")
    (tmp_path / "text.png").write_text("not an image")
    with pytest.raises(FormatError, match="text.png: not a readable image"):
        read_image(tmp_path / "text.png")
    with pytest.raises(FormatError, match="missing.bmp: image file not found"):
        read_image(tmp_path / "missing.bmp")

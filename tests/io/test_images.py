"""Image I/O: RGB order, grey/alpha handling, atomic writes, unreadable files."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib_app.errors import InputError
from calib_app.io.images import read_image, write_image


@pytest.fixture
def rgb(rng) -> np.ndarray:
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    img[0, 0] = (255, 0, 0)  # pure red, to catch a BGR/RGB swap
    return img


def test_png_round_trip_is_exact_and_rgb(tmp_path, rgb):
    path = write_image(tmp_path / "a.png", rgb)
    back = read_image(path)
    assert back.dtype == np.uint8 and back.shape == (37, 53, 3)
    assert np.array_equal(back, rgb)
    assert tuple(cv2.imread(str(path))[0, 0]) == (0, 0, 255)  # on disk it is a normal (BGR-stored) PNG
    assert [p.name for p in tmp_path.iterdir()] == ["a.png"]


def test_jpeg_round_trip_is_close(tmp_path, rgb):
    smooth = cv2.GaussianBlur(rgb, (7, 7), 3)
    back = read_image(write_image(tmp_path / "a.jpg", smooth))
    assert back.shape == smooth.shape and np.abs(back.astype(int) - smooth).mean() < 4


def test_grey_and_alpha_become_rgb(tmp_path):
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    cv2.imwrite(str(tmp_path / "g.png"), grey)
    g = read_image(tmp_path / "g.png")
    assert g.shape == (3, 4, 3) and np.array_equal(g[..., 0], grey) and np.array_equal(g[..., 2], grey)
    bgra = np.zeros((2, 2, 4), np.uint8)
    bgra[..., 0] = 200  # blue
    bgra[..., 3] = 255
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    assert tuple(read_image(tmp_path / "a.png")[0, 0]) == (0, 0, 200)


def test_16_bit_images_are_stretched_to_8_bits(tmp_path, rgb, caplog):
    """12-bit data in a 16-bit PNG (grey and colour) comes back at full 8-bit contrast, not cv2's top byte."""
    twelve = rgb.astype(np.uint16) * 16  # (37, 53, 3) 0..4080
    cv2.imwrite(str(tmp_path / "c16.png"), np.ascontiguousarray(twelve[:, :, ::-1]))
    cv2.imwrite(str(tmp_path / "g16.png"), twelve[:, :, 1])
    with caplog.at_level("WARNING", logger="calib_app"):
        c = read_image(tmp_path / "c16.png")
        g = read_image(tmp_path / "g16.png")
    assert c.dtype == np.uint8 and np.abs(c.astype(int) - rgb).max() <= 1  # 255 / max: the same picture
    assert g.shape == (37, 53, 3) and np.abs(g[..., 0].astype(int) - rgb[..., 1]).max() <= 1
    assert any("16-bit image with brightest value 4080, stretched to 8 bits" in r.getMessage() for r in caplog.records)
    assert cv2.imread(str(tmp_path / "c16.png")).max() < 16  # what a plain 8-bit read would have given


def test_real_kitti_image(kitti_frame):
    img = read_image(kitti_frame.image)
    assert img.dtype == np.uint8 and img.shape == (370, 1224, 3)


@pytest.mark.parametrize("name,data", [("empty.png", b""), ("text.png", b"hello"),
                                       ("truncated.png", b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR")])
def test_unreadable_images(tmp_path, name, data):
    (tmp_path / name).write_bytes(data)
    with pytest.raises(InputError, match="not a readable image") as e:
        read_image(tmp_path / name)
    assert str(e.value).startswith(str(tmp_path / name))


def test_missing_image(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_image(tmp_path / "nope.png")


def test_write_rejects_bad_arrays_and_formats(tmp_path, rgb):
    with pytest.raises(ValueError, match="uint8"):
        write_image(tmp_path / "f.png", rgb.astype(np.float32))
    with pytest.raises(ValueError, match="cannot encode"):
        write_image(tmp_path / "f.nope", rgb)
    assert list(tmp_path.iterdir()) == []

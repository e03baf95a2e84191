"""markercli.image_header and sources.header_size: the size each format's header claims, read as OpenCV
writes (and so reads) it, for every still-image format markercli takes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from markercli.image_header import read_size
from markercli.sources import UnreadableImage, header_size, read_image

W, H = 37, 23  # odd sizes: width and height cannot be swapped unnoticed


@pytest.mark.parametrize("suffix,float_image", [
    (".png", False), (".jpg", False), (".bmp", False), (".webp", False), (".pgm", False), (".ppm", False),
    (".pbm", False), (".ras", False), (".sr", False), (".hdr", True), (".pfm", True), (".tif", False),
    (".jp2", False),
])
def test_the_size_read_from_the_header_is_the_size_opencv_wrote(tmp_path, suffix, float_image):
    img = np.random.default_rng(3).random((H, W, 3))
    img = img.astype(np.float32) if float_image else (img * 255).astype(np.uint8)
    if suffix in (".pbm", ".pgm"):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    path = tmp_path / f"x{suffix}"
    if not cv2.imwrite(str(path), img):
        assert suffix == ".jp2", suffix  # OpenCV's JPEG 2000 writer is optional
        pytest.skip("this OpenCV writes no JPEG 2000")
    with open(path, "rb") as f:
        own = read_size(f)
    assert own in ((W, H), None)  # None: left to Pillow (TIFF, JPEG 2000)
    assert header_size(path) == (W, H)
    assert read_image(path).shape[:2] == (H, W)


def test_a_radiance_header_in_another_orientation_is_not_sized(tmp_path):
    p = tmp_path / "t.hdr"
    p.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n+X 50 -Y 40\n")
    with open(p, "rb") as f:
        assert read_size(f) is None  # OpenCV reads "-Y H +X W" only: nothing to size, refused undecoded


def test_a_jpeg_whose_frame_header_follows_a_long_exif_block_is_sized(tmp_path):
    ok, buf = cv2.imencode(".jpg", np.zeros((H, W, 3), np.uint8))
    data = buf.tobytes()
    app1 = b"\xff\xe1" + (65533).to_bytes(2, "big") + b"Exif\0\0" + b"\0" * (65533 - 8)
    p = tmp_path / "exif.jpg"
    p.write_bytes(data[:2] + app1 * 3 + data[2:])  # 196 kB of metadata before the frame header
    assert header_size(p) == (W, H)


@pytest.mark.parametrize("data,why", [
    (b"", "no image size in its header"),
    (b"\x89PNG\r\n\x1a\n", "no image size in its header"),
    (b"\xff\xd8\xff\xd9", "no image size in its header"),
    (b"#?RADIANCE\n\n-Y 0 +X 5\n", "claims 5x0 pixels"),
])
def test_a_header_without_a_size_is_refused_unread(tmp_path, data, why):
    p = tmp_path / "bad.png"
    p.write_bytes(data)
    with pytest.raises(UnreadableImage) as exc:
        header_size(p)
    assert why in exc.value.reason

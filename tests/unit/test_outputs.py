"""markercli.outputs (the one output rule) and markercli.sources.read_image (the one image reader)."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest
from bad_files import bmp_header, bomb_png, jpeg_header, tiff_header, webp_header

from markercli.errors import InputError
from markercli.outputs import RECORD_NAME, Outputs, read_record
from markercli.sources import UnreadableImage, read_image

# ---------------------------------------------------------------------------
# the output rule
# ---------------------------------------------------------------------------


def test_a_file_without_a_record_is_the_users(tmp_path):
    f = tmp_path / "camera.yaml"
    f.write_text("mine\n")
    with pytest.raises(InputError, match="exists and was not made by `markercli gen`"):
        Outputs("gen").check(f)
    Outputs("gen", force=True).check(f)  # --force allows it


def test_own_unchanged_file_is_replaced_edited_or_other_command_is_not(tmp_path):
    f = tmp_path / "m.yaml"
    Outputs("gen").write_text(f, "size_m: 0.2\n", belongs_to="m.pdf")
    assert read_record(tmp_path)["m.yaml"]["belongs_to"] == "m.pdf"
    Outputs("gen").check(f, belongs_to="m.pdf")
    with pytest.raises(InputError, match="not made by `markercli gen` for m.png"):
        Outputs("gen").check(f, belongs_to="m.png")
    with pytest.raises(InputError, match="not made by `markercli calibrate`"):
        Outputs("calibrate").check(f)
    f.write_text("size_m: 0.21\n")
    with pytest.raises(InputError, match="was changed since `markercli gen` wrote it"):
        Outputs("gen").check(f, belongs_to="m.pdf")
    (tmp_path / RECORD_NAME).unlink()  # no record: refused, never overwritten
    f.write_text("size_m: 0.2\n")
    with pytest.raises(InputError, match="not made by"):
        Outputs("gen").check(f, belongs_to="m.pdf")


def test_inputs_are_never_written_under_any_name_even_with_force(tmp_path):
    photo = tmp_path / "p.jpg"
    photo.write_bytes(b"photo")
    os.link(photo, tmp_path / "hard.jpg")
    os.symlink(photo, tmp_path / "soft.jpg")
    guard = Outputs("detect", force=True)
    guard.add_inputs([photo, tmp_path])
    for name in ("p.jpg", "hard.jpg", "soft.jpg"):
        with pytest.raises(InputError, match="is an input of this run"):
            guard.check(tmp_path / name)
    with pytest.raises(InputError, match="is an input folder"):
        guard.check_folder(tmp_path)
    guard.check(tmp_path / "new.png")
    assert photo.read_bytes() == b"photo"


def test_a_failed_write_leaves_nothing(tmp_path):
    guard = Outputs("gen")
    with pytest.raises(RuntimeError), guard.writing(tmp_path / "x.pdf") as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_batched_records_are_written_on_flush(tmp_path):
    guard = Outputs("detect", batch=True)
    guard._flushed_at = float("inf")  # "just flushed": nothing is written before flush()
    for i in range(5):
        with guard.writing(tmp_path / f"f{i}.png") as tmp:
            tmp.write_bytes(bytes([i]))
    assert guard.made_here(tmp_path / "f3.png")  # known to this run already
    assert not (tmp_path / RECORD_NAME).exists()
    guard.flush()
    assert sorted(read_record(tmp_path)) == [f"f{i}.png" for i in range(5)]
    assert Outputs("detect").made_here(tmp_path / "f3.png")


def test_drop_own_keeps_everything_else(tmp_path):
    Outputs("calibrate").write_text(tmp_path / "camera.yaml", "x: 1\n")
    (tmp_path / "left01.jpg").write_bytes(b"j")
    paths = [tmp_path / "camera.yaml", tmp_path / "left01.jpg"]
    assert Outputs("calibrate").drop_own(paths) == [tmp_path / "left01.jpg"]
    assert Outputs("gen").drop_own(paths) == paths


# ---------------------------------------------------------------------------
# decompression bombs: the header is checked before OpenCV decodes
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name,data,mp", [
    ("bomb.png", bomb_png(), "10000 MP"),
    ("bomb.jpg", jpeg_header(65535, 65535), "4295 MP"),
    ("bomb.tif", tiff_header(100_000, 100_000), "10000 MP"),
    ("bomb.bmp", bmp_header(100_000, 100_000), "10000 MP"),
    ("bomb.webp", webp_header(16384, 16384), "268 MP"),
    ("wide.png", bomb_png(2_000_000, 1), "2000000x1 pixels"),
])
def test_bomb_headers_are_refused_before_decoding(tmp_path, name, data, mp):
    f = tmp_path / name
    f.write_bytes(data)
    with pytest.raises(UnreadableImage) as exc:
        read_image(f)
    assert f"header claims {mp}" in exc.value.reason and "decompression bomb" in exc.value.reason


def test_opencv_alone_would_fail_on_the_png_bomb(tmp_path):
    """Why the header check exists: cv2.imdecode raises (a traceback) on such a header."""
    with pytest.raises(cv2.error):
        cv2.imdecode(np.frombuffer(bomb_png(), np.uint8), cv2.IMREAD_COLOR)


def test_links_and_broken_files_say_why(tmp_path):
    os.symlink("gone.png", tmp_path / "d.png")
    os.symlink("l.png", tmp_path / "l.png")
    (tmp_path / "e.png").write_bytes(b"")
    for name, why in (("d.png", "broken symbolic link to gone.png"), ("l.png", "symbolic link loop"),
                      ("e.png", "not a readable image")):
        with pytest.raises(UnreadableImage, match=why):
            read_image(tmp_path / name)
    ok = tmp_path / "ok.png"
    cv2.imwrite(str(ok), np.full((4, 6), 200, np.uint16) * 100)  # 16 bits: scaled to 8
    img = read_image(ok, cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint8 and img.shape == (4, 6) and img.max() == 255

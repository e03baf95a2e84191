"""Frame sources for detect: files, folders, globs, videos, devices, streams."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from markercli.errors import InputError
from markercli.sources import open_inputs


def _png(path: Path, value: int, size=(48, 32)) -> Path:
    cv2.imwrite(str(path), np.full((size[1], size[0], 3), value, np.uint8))
    return path


def test_images_folders_and_globs(tmp_path):
    a = _png(tmp_path / "a.png", 10)
    sub = tmp_path / "sub"
    sub.mkdir()
    _png(sub / "b.png", 20)
    _png(sub / "c.jpg", 30)
    (sub / "readme.txt").write_text("ignored")
    frames = list(open_inputs([str(a), str(sub), str(tmp_path / "sub" / "*.png")]))
    assert [Path(f.source).name for f in frames] == ["a.png", "b.png", "c.jpg", "b.png"]
    assert all(f.index == 0 and f.t_s is None and (f.width, f.height) == (48, 32) for f in frames)
    assert int(frames[1].image[0, 0, 0]) == 20


def test_bad_files_in_folder_are_listed(tmp_path):
    _png(tmp_path / "good.png", 1)
    (tmp_path / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    (tmp_path / "bad.avi").write_bytes(b"RIFF nonsense")
    src = open_inputs([str(tmp_path)])
    frames = list(src)
    assert [Path(f.source).name for f in frames] == ["good.png"]
    assert sorted(Path(p).name for p, _ in src.bad) == ["bad.avi", "bad.png"]
    assert all(reason for _, reason in src.bad)


def test_video_frames_have_indices_and_times(tmp_path):
    path = tmp_path / "v.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (64, 48))
    for k in range(7):
        vw.write(np.full((48, 64, 3), 30 * k, np.uint8))
    vw.release()
    frames = list(open_inputs([str(path)]))
    assert [f.index for f in frames] == list(range(7))
    assert frames[0].t_s is not None and frames[3].t_s == pytest.approx(3 / 20.0, abs=0.06)
    assert [f.index for f in open_inputs([str(path)], max_frames=2)] == [0, 1]


@pytest.mark.parametrize("make,expect", [
    (lambda d: str(d / "missing.png"), "no such file"),
    (lambda d: str(d / "nothing*.png"), "matches no files"),
    (lambda d: str((d / "empty").mkdir() or d / "empty"), "holds no images"),
    (lambda d: "99", "camera device"),
])
def test_bad_inputs(tmp_path, make, expect):
    with pytest.raises(InputError, match=expect):
        list(open_inputs([make(tmp_path)]))


def test_explicit_unreadable_files(tmp_path):
    bad = tmp_path / "x.jpg"
    bad.write_bytes(b"")
    with pytest.raises(InputError, match="not a readable image"):
        list(open_inputs([str(bad)]))
    odd = tmp_path / "notes.txt"
    odd.write_text("hello")
    with pytest.raises(InputError, match="not an image or video"):
        list(open_inputs([str(odd)]))
    with pytest.raises(InputError, match="no input"):
        open_inputs([])

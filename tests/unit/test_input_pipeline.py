"""One input pipeline for calibrate and detect (issue 12): one suffix table, one expansion of
the names given, one Frame type; a .gif is a video to both."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from markercli import calibrate as cal
from markercli import sources
from markercli.errors import InputError
from markercli.sources import Frame, expand_inputs, kind_of, open_inputs


def _gif(path: Path, n: int = 3) -> Path:
    from PIL import Image

    frames = [Image.fromarray(np.full((32, 48), 40 * (k + 1), np.uint8)) for k in range(n)]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=100, loop=0)
    return path


def test_one_suffix_table():
    assert cal.IMAGE_SUFFIXES is sources.IMAGE_SUFFIXES and cal.VIDEO_SUFFIXES is sources.VIDEO_SUFFIXES
    assert cal.Frame is sources.Frame
    assert not sources.IMAGE_SUFFIXES & sources.VIDEO_SUFFIXES
    assert kind_of("a.GIF") == "video" and kind_of("a.JPG") == "image" and kind_of("a.txt") == "unknown"


def test_a_gif_is_a_video_to_detect_and_to_calibrate(tmp_path):
    gif = _gif(tmp_path / "anim.gif")
    detect_frames = list(open_inputs([str(gif)]))
    assert [f.index for f in detect_frames] == [0, 1, 2] and all(f.video for f in detect_frames)
    cal_items = list(cal.read_frames(cal.expand_inputs([gif]), every=1, duplicate_level=0))
    assert all(isinstance(i, Frame) for i in cal_items)
    assert [i.frame for i in cal_items] == [0, 1, 2] and cal_items[0].gray.shape == (32, 48)


def test_both_commands_expand_names_alike(tmp_path):
    for name in ("b.png", "a.png", ".hidden.png", "notes.txt"):
        cv2.imwrite(str(tmp_path / name), np.zeros((8, 8), np.uint8)) if name.endswith(".png") else \
            (tmp_path / name).write_text("x")
    given = [str(tmp_path), str(tmp_path / "a.png")]
    everything = [Path(i.target).name for i in expand_inputs(given)]
    assert everything == ["a.png", "b.png", "notes.txt", "a.png"]
    assert [p.name for p in cal.expand_inputs(given)] == ["a.png", "b.png", "notes.txt"]  # no view twice
    # detect reads what was named, each time; a folder's non-media files are not frames
    assert [Path(f.source).name for f in open_inputs(given)] == ["a.png", "b.png", "a.png"]


def test_every_problem_is_one_line_in_both(tmp_path):
    (tmp_path / "empty").mkdir()
    names = [str(tmp_path / "nope.png"), str(tmp_path / "*.jpg"), str(tmp_path / "empty")]
    with pytest.raises(InputError) as exc:
        expand_inputs(names)
    assert [line.split(": ", 1)[1] for line in exc.value.lines] == [
        "no such file or folder", "pattern matches no files", "folder holds no images or videos (no files in it)"]
    with pytest.raises(InputError) as exc2:
        cal.expand_inputs(names)
    assert exc2.value.lines == exc.value.lines
    for name in names:
        with pytest.raises(InputError):
            open_inputs([name])


def test_a_named_bomb_is_refused_before_any_work(tmp_path):
    from PIL import Image

    bomb = tmp_path / "bomb.png"
    Image.new("1", (20000, 20000)).save(bomb)  # 400 MP claimed in a small file
    for expand in (lambda: expand_inputs([str(bomb)]), lambda: cal.expand_inputs([bomb]),
                   lambda: open_inputs([str(bomb)])):
        with pytest.raises(InputError, match="header claims"):
            expand()


def test_excluded_outputs_are_never_read(tmp_path):
    (tmp_path / "out").mkdir()
    for p in (tmp_path / "a.png", tmp_path / "out" / "a_undistorted.png"):
        cv2.imwrite(str(p), np.zeros((8, 8), np.uint8))
    got = expand_inputs([str(tmp_path), str(tmp_path / "out")], exclude=[tmp_path / "out"])
    assert [Path(i.target).name for i in got] == ["a.png"]

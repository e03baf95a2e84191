"""`markercli sim --record`: frames written in a background thread (the simulation never waits for the disk),
dropped frames counted, and the recording folder under the output rule (markercli/outputs.py)."""

from __future__ import annotations

import csv
import threading

import cv2
import numpy as np
import pytest

from markercli import frames
from markercli.errors import InputError
from sim import camera as sim_camera
from sim.camera import FrameRecorder

IMG = np.full((24, 32, 3), 90, np.uint8)
R = frames.R_ned_body_from_attitude(0.0, 0.0, 0.0)


def _rows(folder):
    with open(folder / "frames.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_a_slow_disk_never_blocks_write_and_dropped_frames_are_counted(tmp_path, monkeypatch):
    gate = threading.Event()
    real_imwrite = cv2.imwrite

    def slow_imwrite(path, image, params=()):
        gate.wait(30)  # the disk "hangs" until the test lets it go
        return real_imwrite(path, image, params)

    monkeypatch.setattr(sim_camera.cv2, "imwrite", slow_imwrite)
    rec = FrameRecorder(tmp_path / "rec", queue_frames=3)
    for k in range(10):  # would block for ever if write() waited for the disk
        rec.write(IMG, 0.1 * k, [k, 0.0, -4.0], R)
    assert rec.count == 10
    assert rec.dropped >= 10 - 3 - 1  # the queue holds 3, the writer may hold one more
    gate.set()
    rec.close()
    assert rec.saved + rec.dropped == 10
    rows = _rows(tmp_path / "rec")
    assert len(rows) == rec.saved and all((tmp_path / "rec" / r["file"]).exists() for r in rows)
    assert [float(r["time_s"]) for r in rows] == sorted(float(r["time_s"]) for r in rows)


def test_frames_keep_their_pixels_and_order(tmp_path):
    with FrameRecorder(tmp_path / "rec") as rec:
        for k in range(5):
            img = IMG.copy()
            img[0, 0] = (k, k, k)
            rec.write(img, 0.1 * k, [k, 0.0, -4.0], R)
            img[:] = 255  # the caller may reuse its buffer at once
    rows = _rows(tmp_path / "rec")
    assert [r["file"] for r in rows] == [f"frame_{k:06d}.png" for k in range(1, 6)]
    for k, r in enumerate(rows):
        assert int(cv2.imread(str(tmp_path / "rec" / r["file"]))[0, 0, 0]) == k
        assert float(r["north_m"]) == k


def test_a_folder_with_files_markercli_did_not_make_is_refused(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "frame_000001.png").write_bytes(b"my photo")
    with pytest.raises(InputError, match="not made by `markercli sim`"):
        FrameRecorder(folder)
    assert (folder / "frame_000001.png").read_bytes() == b"my photo"
    (folder / "frames.csv").write_text("mine\n")
    with pytest.raises(InputError, match="frames.csv"):
        FrameRecorder(folder, force=False)
    with FrameRecorder(folder, force=True) as rec:
        rec.write(IMG, 0.0, [0, 0, -1], R)
    assert len(_rows(folder)) == 1


def test_a_rerun_replaces_its_own_recording(tmp_path):
    folder = tmp_path / "rec"
    with FrameRecorder(folder) as rec:
        for k in range(4):
            rec.write(IMG, 0.1 * k, [0, 0, -1], R)
    with FrameRecorder(folder) as rec:
        rec.write(IMG, 0.0, [0, 0, -1], R)
    assert sorted(p.name for p in folder.glob("frame_*.png")) == ["frame_000001.png"]
    assert len(_rows(folder)) == 1
    # a frame edited since is the user's: kept and refused
    (folder / "frame_000001.png").write_bytes(b"edited")
    with pytest.raises(InputError, match="was changed since"):
        FrameRecorder(folder)

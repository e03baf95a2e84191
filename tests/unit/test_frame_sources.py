"""Live frame sources (markercli/frame_sources.py) and the vehicle clock (markercli/vehicle_clock.py):
a video file plays at its own rate with its timestamps as capture times, a pipeline's raw
frames are stamped at capture (latency removed) and the pipeline is restarted when it stops,
and TIMESYNC maps the companion's clock onto the vehicle's."""

from __future__ import annotations

import sys
import textwrap
import time

import cv2
import numpy as np
import pytest

from markercli.config import Camera, CameraSource
from markercli.errors import InputError
from markercli.frame_sources import DeviceFrames, FileFrames, PipeFrames, open_frames
from markercli.vehicle_clock import VehicleClock

W, H = 64, 48


class FakeClock:
    """Vehicle time stepped by the test; wall -> vehicle is wall + offset."""

    def __init__(self, offset_s: float = 100.0):
        self.t = 0.0
        self.offset_s = offset_s

    def now(self) -> float:
        return self.t

    def vehicle_time_of(self, wall_s: float) -> float:
        return wall_s + self.offset_s


def _video(path, n=20, fps=10.0):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (W, H))
    for i in range(n):
        w.write(np.full((H, W, 3), 10 * i, np.uint8))
    w.release()
    return path


def _index(img) -> int:
    return int(round(float(np.median(img)) / 10.0))


def test_a_video_file_plays_at_its_own_rate_with_its_timestamps(tmp_path):
    clock = FakeClock()
    clock.t = 50.0
    src = open_frames(str(_video(tmp_path / "v.avi")), Camera.from_fov(W, H, 60.0), clock)
    assert isinstance(src, FileFrames) and src.rate_hz == pytest.approx(10.0)
    got = []
    while clock.t < 51.0:  # 1 s of vehicle time, read 100 times a second
        f = src.read()
        if f is not None:
            got.append((clock.t, f.time_s, _index(f.image)))
        clock.t += 0.01
    assert [i for *_, i in got] == list(range(10))  # 10 frames in 1 s, none skipped, none repeated
    for k, (read_t, stamp, _i) in enumerate(got):
        assert stamp == pytest.approx(50.0 + 0.1 * k, abs=1e-6)  # capture time = start + file time
        assert 0.0 <= read_t - stamp < 0.011  # handed out once due, not before


def test_a_slow_reader_gets_the_newest_due_frame_and_the_file_ends(tmp_path):
    clock = FakeClock()
    src = FileFrames(_video(tmp_path / "v.avi"), Camera.from_fov(W, H, 60.0), clock)
    seen = []
    for _ in range(12):
        f = src.read()
        if f is not None:
            seen.append(_index(f.image))
        clock.t += 0.25
    assert seen == [0, 2, 5, 7, 10, 12, 15, 17, 19]  # older due frames are dropped, like a live camera
    assert src.ended and src.read() is None


def test_a_video_file_of_another_size_is_refused(tmp_path):
    with pytest.raises(InputError, match="64x48 but the camera calibration"):
        open_frames(str(_video(tmp_path / "v.avi")), Camera.from_fov(640, 480, 60.0), FakeClock())
    with pytest.raises(InputError, match="no such file"):
        open_frames(str(tmp_path / "missing.mp4"), Camera.from_fov(W, H, 60.0), FakeClock())


def test_a_device_that_cannot_give_the_size_asked_is_refused(tmp_path):
    # OpenCV opens a file like a device; it cannot change its size
    with pytest.raises(InputError, match="asked for 1280x720, the device gives 64x48"):
        DeviceFrames(str(_video(tmp_path / "v.avi")), Camera.from_fov(W, H, 60.0), FakeClock(),
                     CameraSource(width=1280, height=720))


CHILD = textwrap.dedent("""
    import sys, time
    n, w, h = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    for i in range(n):
        sys.stdout.buffer.write(bytes([(10 * i) % 250]) * (w * h * 3))
        sys.stdout.buffer.flush()
        time.sleep(0.02)
""")


def _wait_frame(src, timeout_s=10.0):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        f = src.read()
        if f is not None:
            return f, time.monotonic()
        time.sleep(0.005)
    raise AssertionError("no frame from the pipe")


def test_a_pipeline_is_stamped_at_capture_and_restarted_when_it_exits(tmp_path):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    cam = Camera.from_fov(W, H, 60.0)
    cam = type(cam)(**{**cam.__dict__, "latency_s": 0.05})
    clock = FakeClock(offset_s=1000.0)
    src = open_frames(f"pipe:{sys.executable} {script} 5 {W} {H}", cam, clock)
    try:
        assert isinstance(src, PipeFrames)
        f, read_wall = _wait_frame(src)
        assert f.image.shape == (H, W, 3)
        # capture time in vehicle s: the wall time it was read at, minus latency_s, plus the offset
        age = (read_wall + 1000.0) - f.time_s
        assert 0.05 <= age < 0.05 + 1.0
        t_end = time.monotonic() + 20.0
        while time.monotonic() < t_end and not any(e["camera"] == "reopened" for e in src.events):
            src.read()
            time.sleep(0.01)
        kinds = [e["camera"] for e in src.events]
        assert "stopped" in kinds and "reopened" in kinds and src.reopens >= 1
        f2, _ = _wait_frame(src)
        assert f2.time_s > f.time_s
    finally:
        src.close()
    assert src._thread is not None and not src._thread.is_alive()


HUNG = textwrap.dedent("""
    import sys, time
    w, h = int(sys.argv[1]), int(sys.argv[2])
    for i in range(2):
        sys.stdout.buffer.write(bytes([100]) * (w * h * 3))
        sys.stdout.buffer.flush()
    time.sleep(600)  # hung: no frame, no exit
""")


def test_a_hung_pipeline_is_restarted_when_the_watchdog_asks(tmp_path):
    script = tmp_path / "hung.py"
    script.write_text(HUNG)
    src = open_frames(f"pipe:{sys.executable} {script} {W} {H}", Camera.from_fov(W, H, 60.0), FakeClock())
    try:
        _wait_frame(src)
        time.sleep(0.3)
        src.read()  # the second frame, if it came after the first read
        time.sleep(0.3)
        assert src.read() is None and src.reopens == 0  # hung: nothing new, nothing noticed by the source
        src.reopen()
        _wait_frame(src)
        time.sleep(0.5)
        kinds = [e["camera"] for e in src.events]
        assert src.reopens == 1 and "reopened" in kinds and kinds[0] in ("closed", "stopped"), kinds
    finally:
        src.close()


def test_a_pipeline_silent_from_the_start_is_refused_not_waited_for(tmp_path, monkeypatch):
    import markercli.frame_sources as fs

    monkeypatch.setattr(fs, "PIPE_FIRST_FRAME_S", 0.5)
    t0 = time.monotonic()
    with pytest.raises(InputError, match="no frame within 0.5 s"):
        open_frames(f"pipe:{sys.executable} -c 'import time; time.sleep(600)'", Camera.from_fov(W, H, 60.0),
                    FakeClock())
    assert time.monotonic() - t0 < 60.0  # stopped, not waited out (the command sleeps 600 s)


def test_a_pipeline_that_cannot_start_is_one_line(tmp_path):
    with pytest.raises(InputError, match="cannot start it"):
        open_frames(f"pipe:{tmp_path / 'no-such-program'}", Camera.from_fov(W, H, 60.0), FakeClock())
    with pytest.raises(InputError, match="no frame could be read"):
        open_frames(f"pipe:{sys.executable} -c pass", Camera.from_fov(W, H, 60.0), FakeClock())


# ---- the vehicle clock -------------------------------------------------------------------


def _exchange(clock: VehicleClock, wall_s: float, offset_s: float, up_s: float, down_s: float, rate=1.0):
    """One TIMESYNC round trip with a vehicle whose time is offset + rate x wall."""
    ts1 = clock.request_due(wall_s)
    assert ts1 is not None
    tc1 = int((offset_s + rate * (wall_s + up_s)) * 1e9)
    return clock.on_timesync(tc1, ts1, wall_s + up_s + down_s)


def test_timesync_finds_the_offset_within_half_the_round_trip():
    rng = np.random.default_rng(4)
    clock = VehicleClock()
    for k in range(20):
        up, down = rng.uniform(0.002, 0.030, 2)  # asymmetric, jittery delays
        assert _exchange(clock, 10.0 + k, 1234.5, up, down)
    assert clock.source == "TIMESYNC"
    assert clock.vehicle_s(40.0) == pytest.approx(1234.5 + 40.0, abs=0.5 * clock.round_trip_s + 1e-3)


def test_timesync_fits_a_sped_up_vehicle_clock_and_ignores_other_answers():
    clock = VehicleClock(time_scale=1.0)
    assert not clock.on_timesync(5_000_000_000, 123, 1.0)  # an answer to someone else's request
    assert not clock.on_timesync(0, 0, 1.0)  # the vehicle's own request
    for k in range(10):
        _exchange(clock, 2.0 * k, 7.0, 0.001, 0.001, rate=4.0)
    assert clock.rate() == pytest.approx(4.0, rel=1e-3)
    assert clock.vehicle_s(30.0) == pytest.approx(7.0 + 4.0 * 30.0, abs=0.01)


def test_message_stamps_bound_the_offset_from_below():
    rng = np.random.default_rng(5)
    clock = VehicleClock()
    assert clock.vehicle_s(0.0) is None and clock.source == "none"
    for k in range(200):
        wall = 5.0 + 0.02 * k
        clock.on_stamp(300.0 + wall - rng.uniform(0.005, 0.05), wall + 0.0)  # stamped, then delayed
    est = clock.vehicle_s(9.0)
    assert clock.source == "message stamps"
    assert 300.0 + 9.0 - 0.01 <= est <= 300.0 + 9.0  # the least delayed message: within its delay

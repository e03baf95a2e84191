"""The camera watchdog of the mission controller: a camera that stops while the mission flies on
it (APPROACH_VISUAL, ALIGN, DESCEND, LAND) holds the vehicle at once, then resumes or aborts.

The bench is the controller's kinematic copter (tests/unit/test_mission_controller.py) with a
camera that can stop: no new frame (fixes None), and the frame age the runner would report
(vehicle seconds since the newest frame's capture)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from markercli.config import Camera, CameraSource
from markercli.mission_controller import ReopenCamera, SetMode
from tests.unit.test_mission_controller import states
from tests.unit.test_mission_controller_approach import EventsBench


class CameraBench(EventsBench):
    """Bench whose camera stops `after_s` into `state` for `for_s` seconds (inf: for good)."""

    def __init__(self, *args, state="APPROACH_VISUAL", after_s=0.5, for_s=math.inf, capture=None, **kw):
        super().__init__(*args, **kw)
        if capture is not None:  # camera.yaml's source: block
            self.ctl.camera = dataclasses.replace(self.ctl.camera, capture=capture)
        self.last_frame_t: float | None = None
        self.stopped_at: float | None = None

        def hook(bench):
            if (bench.stopped_at is None and str(bench.ctl.state) == state
                    and bench.ctl.now - bench.ctl.state_t0 >= after_s):
                bench.stopped_at = bench.t
        self.hooks.append(hook)
        self.for_s = for_s

    def camera_dead(self) -> bool:
        return self.stopped_at is not None and self.t - self.stopped_at < self.for_s

    def observe(self):
        obs = super().observe()
        if self.camera_dead():
            obs = dataclasses.replace(obs, fixes=None)
        elif obs.fixes is not None:
            self.last_frame_t = self.t
        age = None if self.last_frame_t is None else self.t - self.last_frame_t
        return dataclasses.replace(obs, frame_age_s=age)

    def first_sent(self, pred) -> float:
        return next(t for t, c in self.sent if pred(c))


def _is_brake(c) -> bool:
    return isinstance(c, SetMode) and c.mode == "BRAKE"


def test_a_camera_stopped_mid_approach_holds_within_1_5_s_and_aborts_after_the_reopen_timeout():
    b = CameraBench(for_s=math.inf)
    ctl = b.run()
    hold_t = b.first_sent(_is_brake)
    assert b.stopped_at is not None and 0.0 < hold_t - b.stopped_at <= 1.5
    assert any(isinstance(c, ReopenCamera) for _t, c in b.sent)
    st = states(ctl)
    assert st[st.index("APPROACH_VISUAL") + 1] == "CAMERA_HOLD" and st[-1] == "ABORTED"
    assert not ctl.success and "reopen_timeout_s 10" in ctl.reason
    kinds = [e["camera"] for e in b.events if "camera" in e]
    assert kinds == ["stale", "gave_up"]
    # ended 10 s after the hold began (not through the 90 s APPROACH_VISUAL timeout)
    assert ctl.state_times[-1]["t_s"] - b.stopped_at < 13.0


def test_a_camera_back_within_the_timeout_resumes_the_approach_and_succeeds():
    b = CameraBench(for_s=4.0)
    ctl = b.run()
    st = states(ctl)
    assert ctl.success, ctl.reason
    i = st.index("CAMERA_HOLD")
    assert st[i - 1] == "APPROACH_VISUAL" and st[i + 1] == "APPROACH_GPS"
    back = [e for e in b.events if e.get("camera") == "back"]
    assert len(back) == 1 and 4.0 <= back[0]["after_s"] + 1.0 <= 6.5
    assert b.modes_sent().count("BRAKE") == 1


def test_the_bound_comes_from_camera_yaml_source_block():
    b = CameraBench(for_s=math.inf, capture=CameraSource(max_frame_age_s=0.3, reopen_timeout_s=2.0))
    ctl = b.run()
    assert 0.0 < b.first_sent(_is_brake) - b.stopped_at <= 0.5
    assert "reopen_timeout_s 2" in ctl.reason


@pytest.mark.parametrize("state", ["ALIGN", "DESCEND"])
def test_the_watchdog_covers_align_and_descend(state):
    b = CameraBench(state=state, after_s=0.0, for_s=math.inf)
    ctl = b.run()
    assert b.stopped_at is not None and b.first_sent(_is_brake) - b.stopped_at <= 1.5
    assert "CAMERA_HOLD" in states(ctl) and not ctl.success


def test_the_watchdog_covers_land():
    b = CameraBench(state="LAND", after_s=0.0, for_s=math.inf, land=True)
    ctl = b.run()
    assert b.stopped_at is not None and b.first_sent(_is_brake) - b.stopped_at <= 1.5
    st = states(ctl)
    assert st[st.index("LAND") + 1] == "CAMERA_HOLD"


def test_a_camera_stopped_in_the_search_does_not_hold():
    # the search flies on GPS waypoints: a camera pause there costs detections, not safety
    b = CameraBench(state="SEARCH", after_s=1.0, for_s=3.0)
    ctl = b.run()
    assert ctl.success and "CAMERA_HOLD" not in states(ctl) and "BRAKE" not in b.modes_sent()


def test_no_frame_age_no_watchdog():
    # a runner that reports no frame age (None) never trips the watchdog
    class NoAge(CameraBench):
        def observe(self):
            return dataclasses.replace(super().observe(), frame_age_s=None)
    b = NoAge(for_s=2.0)
    ctl = b.run()
    assert "CAMERA_HOLD" not in states(ctl)


def test_camera_source_settings_are_checked():
    with pytest.raises(ValueError, match="4 ASCII"):
        CameraSource(fourcc="MJPEG")
    with pytest.raises(ValueError):
        CameraSource(max_frame_age_s=0)
    assert Camera.from_fov(640, 480, 60.0).capture.max_frame_age_s == 1.0


def test_camera_yaml_keeps_latency_and_source_and_adds_nothing_by_default(tmp_path):
    from markercli.config import load_camera, save_camera

    plain = save_camera(Camera.from_fov(640, 480, 60.0), tmp_path / "plain.yaml")
    text = plain.read_text()
    assert "latency_s" not in text and "source" not in text  # calibrate's output is unchanged
    cam = dataclasses.replace(Camera.from_fov(640, 480, 60.0), latency_s=0.08,
                              capture=CameraSource(device="/dev/video0", width=640, height=480, fourcc="MJPG"))
    back = load_camera(save_camera(cam, tmp_path / "cam.yaml"))
    assert back.latency_s == 0.08 and back.capture == cam.capture
    assert load_camera(plain).latency_s == 0.0 and load_camera(plain).capture == CameraSource()

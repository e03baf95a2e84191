"""The camera's timing and watchdog in a real flight: FlyMission against the embedded simulator
over MAVLink on 127.0.0.1 (as tests/integration/test_fly_sim.py), with a camera that stops.

The hold is measured on what the vehicle itself reports in the .tlog: its first HEARTBEAT in
BRAKE, at the vehicle time of the newest time_boot_ms before it."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

import markercli.mavlink_link  # noqa: F401  (MAVLink 2 before pymavlink loads)
from tests.integration.test_fly_sim import _free_port, _mission_run, states_of, world_file

BRAKE = 17
#: the video test's speed-up: low enough that the runner, detecting in every frame, keeps up with 10 frames/s
VIDEO_SPEEDUP = "5"


def _fly(tmp_path, stop_s: float, after_s: float = 0.5, speedup: str = "10"):
    """Fly with a camera that stops `after_s` into APPROACH_VISUAL for `stop_s` vehicle seconds
    (inf: for good); (FlyResult, holder: the vehicle time of the last frame before the stop
    "last_frame", reopen calls "reopened"; the link)."""
    from markercli.fly import CallbackFrames

    holder: dict = {"reopened": 0}

    class Stopping(CallbackFrames):
        def read(self):
            m, now = holder["m"], holder["link"].now()
            if "stop" not in holder and m.state == "APPROACH_VISUAL" and now - m.ctl.state_t0 > after_s:
                holder["stop"] = now
                holder["last_frame"] = m._frame_t
            if "stop" in holder and now - holder["stop"] < stop_s:
                super().read()  # the frames are lost
                return None
            return super().read()

        def reopen(self):
            holder["reopened"] += 1

    # x10, not x25: a detection tick of 20 ms wall would be half a vehicle second of reaction
    result = _mission_run(tmp_path, None, frames_class=Stopping, holder=holder, speedup=speedup)
    return result, holder, holder["link"]


def _vehicle_brake_time(tlog) -> float | None:
    """Vehicle time (s) at which the vehicle accepted BRAKE, from the .tlog: its COMMAND_ACK of
    the first DO_SET_MODE to BRAKE, at the newest time_boot_ms before it (its HEARTBEAT, 1 Hz,
    shows the mode up to a second later)."""
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tlog))
    t_boot, asked = None, False
    while (msg := mlog.recv_match()) is not None:
        t = msg.get_type()
        if t == "COMMAND_LONG" and msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
            asked = int(msg.param2) == BRAKE
        if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
            continue  # our own messages
        if getattr(msg, "time_boot_ms", None) is not None:
            t_boot = msg.time_boot_ms / 1000.0
        if (asked and t == "COMMAND_ACK" and msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE
                and msg.result == mavutil.mavlink.MAV_RESULT_ACCEPTED):
            return t_boot
        if t == "HEARTBEAT" and msg.custom_mode == BRAKE:
            return t_boot
    return None


def test_a_camera_stopped_mid_approach_holds_within_1_5_s_and_resumes(tmp_path):
    r, holder, link = _fly(tmp_path, stop_s=4.0)
    assert "stop" in holder, "the approach never started"
    brake_t = _vehicle_brake_time(tmp_path / "log" / "flight.tlog")
    assert brake_t is not None
    assert brake_t - holder["last_frame"] <= 1.5  # vehicle time from the last frame to the vehicle's BRAKE
    st = states_of(r.summary)
    i = st.index("CAMERA_HOLD")
    assert st[i - 1] == "APPROACH_VISUAL" and st[i + 1] == "APPROACH_GPS"
    assert r.success, r.reason
    assert holder["reopened"] == 1
    # the link's clock came from TIMESYNC, which the simulator answers like ArduPilot
    assert link.clock.source == "TIMESYNC"


def test_a_camera_stopped_for_good_aborts_after_the_reopen_timeout(tmp_path):
    r, holder, _link = _fly(tmp_path, stop_s=math.inf)
    st = states_of(r.summary)
    assert "CAMERA_HOLD" in st and st[-1] == "ABORTED" and not r.success
    assert "reopen_timeout_s 10" in r.reason and "holding position in GUIDED" in r.reason
    hold_t = next(s["t_s"] for s in r.summary["states"] if s["state"] == "CAMERA_HOLD")
    assert hold_t - holder["last_frame"] <= 1.5


def test_fly_plays_a_video_file_at_its_own_rate(tmp_path, capsys):
    """`fly --sitl ... --camera-source FILE`: the recorded frames (10 per second) reach the mission
    10 per vehicle second, stamped with the file's timestamps (detections.jsonl), not as fast as
    they decode."""
    import json

    from markercli.cli import main
    from markercli.config import Camera, VehicleConfig, save_camera
    from sim.config import load_world
    from sim.runner import EmbeddedSim

    data = Path(__file__).resolve().parents[1] / "data" / "replay"
    rec = json.loads((data / "capture.json").read_text())
    cam = save_camera(Camera.from_fov(rec["camera"]["width"], rec["camera"]["height"], rec["camera"]["hfov_deg"]),
                      tmp_path / "camera.yaml")
    (tmp_path / "markers.yaml").write_text("dictionary: DICT_6X6_250\nsize_m: 0.4\ntarget_ids: [7]\n")
    port = _free_port()
    sim = EmbeddedSim(load_world(world_file(tmp_path)), VehicleConfig(), connection=f"udpout:127.0.0.1:{port}",
                      speedup=float(VIDEO_SPEEDUP), camera=False)
    sim.start()
    try:
        rc = main(["fly", "--sitl", f"udpin:127.0.0.1:{port}", "--speedup", VIDEO_SPEEDUP, "--camera-source",
                   str(data / "frames.avi"), "--camera", str(cam), "--markers", str(tmp_path / "markers.yaml"),
                   "--log-dir", str(tmp_path / "log")])
    finally:
        sim.stop()
    assert rc in (0, 1), capsys.readouterr().err
    rows = [json.loads(x) for x in (tmp_path / "log" / "detections.jsonl").read_text().splitlines()]
    t = sorted({r["t_s"] for r in rows})
    assert len(t) >= 5, t
    gaps = [b - a for a, b in zip(t, t[1:])]
    # stamped with the file's timestamps (0.1 s apart; a frame skipped or without the marker leaves
    # a longer gap), and spread over the file's duration in vehicle time (read as fast as they
    # decode, the frames would all have gone within a few ticks)
    assert all(abs(g / 0.1 - round(g / 0.1)) < 0.05 and g > 0.05 for g in gaps), gaps
    assert t[-1] - t[0] >= 0.8


def test_camera_options_are_checked_before_anything_opens(tmp_path, capsys):
    from markercli.cli import main
    from markercli.config import Camera, save_camera

    cam = save_camera(Camera.from_fov(640, 480, 60.0), tmp_path / "camera.yaml")
    mk = tmp_path / "markers.yaml"
    mk.write_text("dictionary: DICT_6X6_250\nsize_m: 0.4\n")
    port = _free_port()
    base = ["fly", "--sitl", f"udpin:127.0.0.1:{port}", "--camera", str(cam), "--markers", str(mk)]
    cases = [
        (["fly", "--camera-size", "640x480"], "are for a camera"),
        (base + ["--camera-source", str(cam), "--camera-rate-hz", "30"], "not a simulated camera or a video file"),
        (base + ["--camera-source", "/dev/video97", "--camera-fourcc", "MJPEG"], "a FOURCC is 4 ASCII characters"),
        (base + ["--camera-source", "/dev/video97", "--camera-size", "640by480"], "--camera-size: expected WxH"),
        (base + ["--camera-source", "pipe:"], "give the command after 'pipe:'"),
    ]
    for i, (args, why) in enumerate(cases):
        rc = main(args + ["--log-dir", str(tmp_path / f"l{i}")])
        e = capsys.readouterr().err
        assert rc == 2 and why in e and len(e.strip().splitlines()) == 1, (args, e)
    assert not any((tmp_path / f"l{i}").exists() for i in range(len(cases)))


def test_camera_yaml_names_the_device(tmp_path, capsys):
    """camera.yaml's source: device is the camera source when --camera-source is not given."""
    from markercli.cli import main
    from markercli.config import Camera, save_camera

    cam = save_camera(Camera.from_fov(640, 480, 60.0), tmp_path / "camera.yaml")
    cam.write_text(cam.read_text() + "latency_s: 0.05\nsource:\n  device: /dev/video97\n  max_frame_age_s: 0.5\n")
    mk = tmp_path / "markers.yaml"
    mk.write_text("dictionary: DICT_6X6_250\nsize_m: 0.4\n")
    rc = main(["fly", "--sitl", f"udpin:127.0.0.1:{_free_port()}", "--camera", str(cam), "--markers", str(mk),
               "--log-dir", str(tmp_path / "l")])
    e = capsys.readouterr().err
    assert rc == 2 and "camera source '/dev/video97': OpenCV cannot open it" in e
    cam.write_text(cam.read_text().replace("max_frame_age_s: 0.5", "max_frame_age_s: -1"))
    rc = main(["fly", "--sitl", f"udpin:127.0.0.1:{_free_port()}", "--camera", str(cam), "--markers", str(mk),
               "--log-dir", str(tmp_path / "l")])
    e = capsys.readouterr().err
    assert rc == 2 and "max_frame_age_s" in e and len(e.strip().splitlines()) == 1, e


def test_arducopter_sitl_answers_timesync_in_its_boot_clock():
    """Against ArduCopter SITL (skipped without ARDUPILOT_SITL): the link's clock comes from TIMESYNC
    and agrees with the vehicle's own time_boot_ms stamps to within their delay."""
    import time

    import yaml

    from markercli.mavlink_link import VehicleLink
    from markercli.project_init import example_text
    from tests.integration import test_fly_ardupilot as ap

    if not ap.pytestmark.args or ap.pytestmark.args[0]:
        pytest.skip(ap.pytestmark.kwargs["reason"])
    port = ap._free_udp_port()
    sitl = ap.Sitl(yaml.safe_load(example_text("world.yaml")), port)
    link = VehicleLink(f"udpin:127.0.0.1:{port}", time_scale=float(ap.SPEEDUP))
    try:
        link.connect(60.0)
        link.request_streams()
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end and (link.clock.source != "TIMESYNC" or len(link.clock._sync) < 5):
            link.sleep(0.1)
        assert link.clock.source == "TIMESYNC"
        att = link.latest["ATTITUDE"]
        # the newest ATTITUDE was stamped before it arrived, and not long before; the estimate is good
        # to a few ms of wall time (half a round trip's asymmetry), x the speed-up in vehicle seconds
        lag = link.vehicle_time_of(link._last_rx_wall) - att.time_boot_ms / 1000.0
        assert -0.02 * float(ap.SPEEDUP) <= lag < 0.5, lag
    finally:
        link.close()
        sitl.close()


def test_landing_target_carries_the_frames_capture_time(tmp_path):
    """LANDING_TARGET's time_usec is the capture time (vehicle us) of the frame it comes from."""
    from pymavlink import mavutil

    from markercli.config import Camera, MarkersConfig, MissionConfig, VehicleConfig
    from markercli.detect import MarkerDetector
    from markercli.flight_log import FlightLog
    from markercli.fly import CallbackFrames, FlyMission, LandingTarget
    from markercli.mavlink_link import VehicleLink

    port = _free_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1)
    link = VehicleLink(f"udpout:127.0.0.1:{port}")
    cam = Camera.from_fov(640, 480, 60.0)
    mk = MarkersConfig(size_m=0.4)
    mission = FlyMission(link, CallbackFrames(lambda: None, cam), MarkerDetector(mk, cam, VehicleConfig()),
                         MissionConfig(), FlightLog(tmp_path / "log"), markers=mk)
    try:
        mission._frame_t = 123.4567
        mission._execute([LandingTarget(0.1, -0.05, 3.0, (0.3, 0.15, 3.0))])
        msg = listener.recv_match(type="LANDING_TARGET", blocking=True, timeout=10)
        assert msg is not None and msg.time_usec == 123_456_700
    finally:
        link.close()
        listener.close()

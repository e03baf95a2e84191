"""`markercli fly` end to end: the embedded simulator flown over MAVLink on 127.0.0.1.

Each test flies a real mission: the simulator's vehicle (sim.runner.EmbeddedSim)
talks MAVLink over UDP; the fly command connects to it exactly as to an external
vehicle. Short boot times and a high speed-up keep each flight to seconds of wall time.
Link cuts and ACK denials go through a real UDP relay between the two.
"""

from __future__ import annotations

import json
import math
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

import markercli.mavlink_link  # noqa: F401  (MAVLink 2 before pymavlink loads)
import sim.runner  # noqa: F401  (a broken simulator fails these tests, it does not skip them)
from markercli.cli import main
from markercli.missions import read_wpl
from markercli.project_init import example_text
from sim_process import markercli_sim

SPEEDUP = "25"
# behind the relay the fly command renders the camera itself from telemetry, in the
# same process as the simulator: a lower speed-up leaves it enough frames per metre
RELAY_SPEEDUP = "10"
FAST_SIM = {"boot_s": 1.0, "ekf_ready_s": 2.0, "rtl_alt_m": 5.0, "rtl_loiter_s": 1.0, "land_alt_low_m": 3.0,
            "disarm_delay_s": 10.0}


def world_file(tmp_path: Path, name: str = "world.yaml", **changes) -> Path:
    w = yaml.safe_load(example_text("world.yaml"))
    w["sim"] = {**FAST_SIM, **changes.pop("sim", {})}
    w.update(changes)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(w))
    return p


def relay_world_file(tmp_path: Path, name: str = "world.yaml") -> Path:
    """The thesis world with the marker on the WP1 -> WP2 leg instead of 1 m beside it: behind
    the relay fly renders the camera itself, and on a loaded machine it gets few frames per
    metre; these tests are about the link, not the detection margin."""
    p = world_file(tmp_path, name)
    w = yaml.safe_load(p.read_text())
    w["markers"][0].update(north_m=-2.0, east_m=4.2)
    # a perfect receiver: the vehicle sets HOME from its GPS, and these tests compare homes exactly
    w["gps"] = {"drift_m": 0.0, "noise_m": 0.0}
    p.write_text(yaml.safe_dump(w))
    return p


def summary_of(d: Path) -> dict:
    return json.loads((d / "summary.json").read_text())


def states_of(s: dict) -> list[str]:
    return [x["state"] for x in s["states"]]


def test_marker_found_and_approached(tmp_path, capsys, monkeypatch):
    from markercli.config import Camera, save_camera

    # a real camera's calibration in the folder (the README's calibrate step) is not the simulator's
    monkeypatch.chdir(tmp_path)
    save_camera(Camera.from_fov(640, 480, 75.0), tmp_path / "camera.yaml")
    d = tmp_path / "log"
    rc = main(["fly", "--world", str(world_file(tmp_path)), "--log-dir", str(d), "--speedup", SPEEDUP])
    cap = capsys.readouterr()
    outp = cap.out
    s = summary_of(d)
    assert rc == 0, (outp, s["reason"])
    assert "camera: the simulator's camera model" in cap.err and s["camera"] == "the simulator's camera model"
    assert "result: SUCCESS" in outp and "true error (simulator)" in outp
    assert s["success"] and s["marker_id"] == 7
    st = states_of(s)
    for a, b in zip(["CONNECT", "TAKEOFF", "SEARCH", "APPROACH_GPS", "APPROACH_VISUAL", "ALIGN", "DESCEND"],
                    [x for x in st if x not in ("REACQUIRE",)]):
        assert a == b, st
    assert st[-1] == "DONE"
    tr = s["truth"]
    assert tr["horizontal_error_m"] <= 0.15, tr
    assert abs(tr["yaw_error_deg"]) <= 4.0, tr
    assert abs(-tr["vehicle_down_m"] - 2.0) < 0.3  # final altitude: half the search altitude
    assert s["final_offset"]["horizontal_m"] <= 0.10
    # outputs
    items = read_wpl(d / "plan.waypoints")
    assert [i.command for i in items] == [16, 178, 16, 16, 16, 16, 16]
    tel = [json.loads(x) for x in (d / "telemetry.jsonl").read_text().splitlines()]
    assert {"t_s", "lat", "lon", "rel_alt_m", "yaw_deg", "mode", "state"} <= set(tel[0])
    assert {r["state"] for r in tel} >= {"SEARCH", "APPROACH_VISUAL", "DESCEND"}
    dets = [json.loads(x) for x in (d / "detections.jsonl").read_text().splitlines()]
    assert len(dets) >= 3 and all(r["marker_id"] == 7 for r in dets)
    assert (d / "flight.png").read_bytes()[:4] == b"\x89PNG"
    # the tlog holds both directions and pymavlink reads it
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(d / "flight.tlog"))
    types = set()
    while (m := mlog.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "MISSION_ITEM_INT", "SET_POSITION_TARGET_LOCAL_NED",
            "SET_POSITION_TARGET_GLOBAL_INT", "COMMAND_LONG", "COMMAND_ACK"} <= types


def test_marker_absent_returns_to_launch(tmp_path, capsys):
    d = tmp_path / "log"
    rc = main(["fly", "--world", str(world_file(tmp_path, markers=[])), "--log-dir", str(d), "--speedup", SPEEDUP])
    outp = capsys.readouterr().out
    s = summary_of(d)
    assert rc == 1
    assert "result: FAILED: marker not found" in outp
    assert "RTL" in states_of(s) and not s["success"]
    assert s["vehicle_left"]["mode"] in ("RTL", "LAND") or not s["vehicle_left"]["armed"]
    assert math.hypot(s["truth"]["vehicle_north_m"], s["truth"]["vehicle_east_m"]) < 1.5


def test_packet_loss_20_percent(tmp_path, capsys):
    d = tmp_path / "log"
    rc = main(["fly", "--world", str(world_file(tmp_path)), "--log-dir", str(d), "--speedup", SPEEDUP,
               "--packet-loss", "0.2"])
    s = summary_of(d)
    assert rc == 0, s["reason"]
    assert s["truth"]["horizontal_error_m"] <= 0.15


# ---------------------------------------------------------------------------
# A UDP relay between the simulator and `markercli fly --sitl`: cuts the link or
# rewrites COMMAND_ACKs.
# ---------------------------------------------------------------------------


class Relay(threading.Thread):
    def __init__(self, fly_port: int, deny_command: int | None = None):
        super().__init__(daemon=True)
        self.sim_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sim_side.bind(("127.0.0.1", 0))
        self.fly_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.fly_side.bind(("127.0.0.1", 0))
        self.port = self.sim_side.getsockname()[1]
        self.fly_addr = ("127.0.0.1", fly_port)
        self.sim_addr = None
        self.cut = threading.Event()
        self.done = threading.Event()
        self.deny_command = deny_command
        self.denied = 0
        from pymavlink.dialects.v20 import ardupilotmega as mav2

        self.mav2 = mav2
        self.parser = mav2.MAVLink(None)
        self.parser.robust_parsing = True

    def _rewrite(self, data: bytes) -> bytes:
        if self.deny_command is None:
            return data
        out = b""
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_ACK" and m.command == self.deny_command:
                packer = self.mav2.MAVLink(None, srcSystem=m.get_srcSystem(), srcComponent=m.get_srcComponent())
                m = self.mav2.MAVLink_command_ack_message(m.command, self.mav2.MAV_RESULT_DENIED, 0, 0,
                                                          m.target_system, m.target_component)
                self.denied += 1
                out += m.pack(packer)
            else:
                out += m.get_msgbuf()
        return out

    def run(self) -> None:
        while not self.done.is_set():
            r, _, _ = select.select([self.sim_side, self.fly_side], [], [], 0.05)
            for s in r:
                data, addr = s.recvfrom(65536)
                if self.cut.is_set():
                    continue
                if s is self.sim_side:
                    self.sim_addr = addr
                    self.fly_side.sendto(self._rewrite(data), self.fly_addr)
                elif self.sim_addr is not None:
                    self.sim_side.sendto(data, self.sim_addr)

    def close(self) -> None:
        self.done.set()
        self.join(1.0)
        self.sim_side.close()
        self.fly_side.close()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fly_through_relay(tmp_path, relay_action, deny_command=None):
    """Run the embedded sim behind a relay and `fly --sitl` in a thread; relay_action(sim, relay)
    runs in the test thread while the mission flies. Returns (rc, summary, sim truth at the end)."""
    from markercli.config import VehicleConfig
    from sim.config import load_world
    from sim.runner import EmbeddedSim

    wp = relay_world_file(tmp_path)
    fly_port = _free_port()
    relay = Relay(fly_port, deny_command)
    relay.start()
    sim = EmbeddedSim(load_world(wp), VehicleConfig(), connection=f"udpout:127.0.0.1:{relay.port}",
                      speedup=float(RELAY_SPEEDUP), packet_loss=0.0, camera=False)
    d = tmp_path / "log"
    res = {}

    def fly():
        res["rc"] = main(["fly", "--sitl", f"udpin:127.0.0.1:{fly_port}", "--camera-source", "sim",
                          "--world", str(wp), "--log-dir", str(d), "--speedup", RELAY_SPEEDUP])

    t = threading.Thread(target=fly, daemon=True)
    sim.start()
    try:
        t.start()
        relay_action(sim, relay)
        t.join(120)
        assert not t.is_alive(), "fly did not finish"
        truth = sim.truth()
    finally:
        sim.stop()
        relay.close()
    return res["rc"], summary_of(d), truth, relay


def _wait_airborne(sim, min_alt_m=3.0, timeout_s=60.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        t = sim.truth()
        if t.armed and -t.p_ned_m[2] > min_alt_m:
            return
        time.sleep(0.02)
    raise AssertionError("the vehicle never took off")


def test_link_cut_mid_flight_commands_failsafe_on_return(tmp_path):
    def action(sim, relay):
        _wait_airborne(sim)
        relay.cut.set()
        time.sleep(1.5)  # > link_timeout_s (3 s) of vehicle time at x10, and > 1 s wall
        relay.cut.clear()

    rc, s, truth, _ = _fly_through_relay(tmp_path, action)
    assert rc == 1
    assert s["link_lost"] and "link lost" in s["reason"]
    assert "link came back, vehicle holding position in GUIDED" in s["reason"], s["reason"]
    assert truth.mode == "GUIDED" and truth.armed and -truth.p_ned_m[2] > 2.0  # still flying, holding
    assert s["safe_action"] == "hold"


def test_ack_denial_ends_in_a_safe_mode(tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    rc, s, truth, relay = _fly_through_relay(tmp_path, lambda sim, relay: None,
                                             deny_command=mav2.MAV_CMD_CONDITION_YAW)
    assert relay.denied >= 1
    assert rc == 1
    assert "vehicle refused MAV_CMD_CONDITION_YAW: DENIED" in s["reason"], s["reason"]
    assert "holding position in GUIDED" in s["reason"]
    assert truth.mode == "GUIDED" and truth.armed and -truth.p_ned_m[2] > 2.0


def test_ctrl_c_holds_and_reports(tmp_path):
    d = tmp_path / "log"
    exe = Path(sys.executable).with_name("markercli")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "markercli.cli"]
    proc = subprocess.Popen(cmd + ["fly", "--world", str(world_file(tmp_path)), "--log-dir", str(d),
                                   "--speedup", SPEEDUP], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp_path)
    try:
        t0 = time.monotonic()
        ev = d / "events.jsonl.part"
        while time.monotonic() - t0 < 90:
            if ev.exists() and '"to":"SEARCH"' in ev.read_text():
                break
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        outp, errp = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, errp
    assert "interrupted" in outp and "vehicle holding position in GUIDED" in outp
    assert "vehicle left at" in outp and "mode GUIDED" in outp
    assert "true error (simulator)" not in outp  # an aborted flight has no result to grade
    assert "stopping: commanding 'hold'" in errp
    s = summary_of(d)
    assert s["final_state"] == "ABORTED" and s["vehicle_left"]["mode"] == "GUIDED"
    assert s["vehicle_left"]["rel_alt_m"] > 2.0


# ---------------------------------------------------------------------------
# Target lost during the approach (the marker covered for a while), in-process.
# ---------------------------------------------------------------------------


def _mission_run(tmp_path, cover, mission_changes=None, frames_class=None, holder=None, speedup=SPEEDUP):
    """Fly FlyMission in-process against the embedded sim; cover(mission) -> True blanks a frame.
    frames_class: another CallbackFrames subclass instead; holder: gets the mission ("m") and the link."""
    import numpy as np

    from markercli.config import MissionConfig, VehicleConfig
    from sim.config import load_world
    from markercli.detect import MarkerDetector
    from markercli.flight_log import FlightLog
    from markercli.fly import CallbackFrames, FlyMission
    from markercli.mavlink_link import VehicleLink
    from markercli.sim_truth import SimTruth, markers_from_world
    from sim.runner import EmbeddedSim

    world = load_world(world_file(tmp_path))
    port = _free_port()
    scale = float(speedup)
    sim = EmbeddedSim(world, VehicleConfig(), connection=f"udpout:127.0.0.1:{port}", speedup=scale, camera=True)
    log = FlightLog(tmp_path / "log")
    link = VehicleLink(f"udpin:127.0.0.1:{port}", tlog_path=log.tlog_part, time_scale=scale)
    mk = markers_from_world(world)
    cam = sim.camera_model()
    holder = {} if holder is None else holder
    holder["link"] = link

    class Covered(CallbackFrames):
        def read(self):
            f = super().read()
            if f is not None and cover(holder["m"]):
                f.image = np.full_like(f.image, 90)
            return f

    mission = FlyMission(link, (frames_class or Covered)(sim.latest_frame, cam), MarkerDetector(mk, cam, VehicleConfig()),
                         MissionConfig(**(mission_changes or {})), log, markers=mk,
                         truth=SimTruth.of_world(sim.truth, world))
    holder["m"] = mission
    sim.start()
    try:
        result = mission.run()
    finally:
        link.close()
        sim.stop()
    return result


def _reacquired(m) -> bool:
    return any(s["state"] == "REACQUIRE" for s in m.state_times)


def test_target_lost_then_reacquired(tmp_path):
    r = _mission_run(tmp_path, lambda m: m.state == "APPROACH_VISUAL" and not _reacquired(m))
    st = states_of(r.summary)
    assert "REACQUIRE" in st
    i = st.index("REACQUIRE")
    assert st[i + 1] == "APPROACH_GPS"  # re-confirmed, approached again
    assert r.success, r.reason
    assert r.summary["truth"]["horizontal_error_m"] <= 0.15


# ---------------------------------------------------------------------------
# Lawnmower search and landing on the marker.
# ---------------------------------------------------------------------------


def test_lawnmower_search_and_land(tmp_path, capsys):
    mp = tmp_path / "mission.yaml"
    mp.write_text(yaml.safe_dump({"pattern": "lawnmower", "speed_mps": 3.0,
                                  "area": {"north_min_m": -5, "north_max_m": 5, "east_min_m": -5, "east_max_m": 5}}))
    wp = world_file(tmp_path)
    w = yaml.safe_load(wp.read_text())
    w["markers"][0].update(north_m=-3.0, east_m=-2.0, yaw_deg=-120.0, on_box_m=0.0)
    wp.write_text(yaml.safe_dump(w))
    d = tmp_path / "log"
    rc = main(["fly", "--world", str(wp), "--mission", str(mp), "--log-dir", str(d), "--speedup", SPEEDUP, "--land"])
    s = summary_of(d)
    assert rc == 0, s["reason"]
    assert "LAND" in states_of(s) and "m from marker 7's estimate; precision landing not verified" in s["reason"]
    assert not s["truth"]["armed"] and s["truth"]["vehicle_down_m"] > -0.2
    assert s["truth"]["horizontal_error_m"] <= 0.25
    items = read_wpl(d / "plan.waypoints")
    assert len(items) > 7 and {round(i.alt_m, 3) for i in items[2:]} == {4.0}


# ---------------------------------------------------------------------------
# Refusals: one line, exit 2 (bad input) or 1 (no vehicle), nothing hangs.
# ---------------------------------------------------------------------------


def test_refuses_a_calibration_of_another_size(tmp_path, capsys):
    from markercli.config import Camera, save_camera

    cam = save_camera(Camera.from_fov(320, 240, 60.0), tmp_path / "camera.yaml")
    rc = main(["fly", "--camera", str(cam), "--world", str(world_file(tmp_path)), "--log-dir", str(tmp_path / "l")])
    e = capsys.readouterr().err
    assert rc == 2 and "640x480" in e and "320x240" in e
    assert not (tmp_path / "l").exists()


def test_refuses_bad_camera_sources(tmp_path, capsys):
    from markercli.config import Camera, save_camera

    cam = save_camera(Camera.from_fov(640, 480, 60.0), tmp_path / "camera.yaml")
    (tmp_path / "markers.yaml").write_text("dictionary: DICT_6X6_250\nsize_m: 0.4\n")
    assert main(["fly", "--camera-source", "0"]) == 2
    assert "needs --connect" in capsys.readouterr().err
    port = _free_port()
    rc = main(["fly", "--sitl", f"udpin:127.0.0.1:{port}", "--camera-source", str(tmp_path / "none.mp4"),
               "--markers", str(tmp_path / "markers.yaml"), "--log-dir", str(tmp_path / "l1")])
    assert rc == 2 and "needs a calibration" in capsys.readouterr().err
    rc = main(["fly", "--sitl", f"udpin:127.0.0.1:{port}", "--camera-source", str(tmp_path / "none.mp4"),
               "--camera", str(cam), "--markers", str(tmp_path / "markers.yaml"), "--log-dir", str(tmp_path / "l2")])
    assert rc == 2 and "OpenCV cannot open it" in capsys.readouterr().err
    assert main(["fly", "--sitl", f"udpin:127.0.0.1:{port}", "--packet-loss", "0.2"]) == 2
    # a real video file whose frames are not the calibrated size
    import cv2
    import numpy as np

    vid = tmp_path / "small.avi"
    w = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    for _ in range(5):
        w.write(np.full((240, 320, 3), 128, np.uint8))
    w.release()
    rc = main(["fly", "--sitl", f"udpin:127.0.0.1:{port}", "--camera-source", str(vid), "--camera", str(cam),
               "--markers", str(tmp_path / "markers.yaml"), "--log-dir", str(tmp_path / "l3")])
    e = capsys.readouterr().err
    assert rc == 2 and "is 320x240 but the camera calibration" in e and "640x480" in e
    assert not any((tmp_path / d).exists() for d in ("l1", "l2", "l3"))  # a refused start writes nothing


def test_preflight_refusals_before_connecting(tmp_path, capsys):
    mp = tmp_path / "mission.yaml"
    for text, why in (("altitude_m: 150\n", "altitude_m 150 is above max_altitude_m 120"),
                      ("square_side_m: 30\nmax_distance_m: 20\n", "the square search reaches 21.2 m from home"),
                      ("pattern: lawnmower\nmax_distance_m: 12\n", "the lawnmower search reaches 14.1 m")):
        mp.write_text(text)
        rc = main(["fly", "--mission", str(mp), "--world", str(world_file(tmp_path)), "--log-dir",
                   str(tmp_path / "l")])
        e = capsys.readouterr().err
        assert rc == 2 and why in e and len(e.strip().splitlines()) == 1, e
        assert not (tmp_path / "l").exists()


def test_no_vehicle_times_out(tmp_path, capsys):
    mp = tmp_path / "mission.yaml"
    mp.write_text("timeouts: {connect_s: 1.5}\n")
    port = _free_port()
    rc = main(["fly", "--sitl", f"udpin:127.0.0.1:{port}", "--mission", str(mp), "--world",
               str(world_file(tmp_path)), "--log-dir", str(tmp_path / "l")])
    o = capsys.readouterr().out
    assert rc == 1 and "result: FAILED: timed out after 1.5 s waiting for a HEARTBEAT" in o
    assert summary_of(tmp_path / "l")["final_state"] == "ABORTED"


def test_pilot_takes_over(tmp_path):
    """Another ground station (the pilot) switches the vehicle to LOITER mid-search:
    the mission stops commanding at once and leaves the vehicle as the pilot set it."""
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    def action(sim, relay):
        _wait_airborne(sim)
        t0 = time.monotonic()  # in the search (AUTO): not while fly itself is changing the mode
        while sim.truth().mode != "AUTO" and time.monotonic() - t0 < 30:
            time.sleep(0.02)
        time.sleep(0.3)
        packer = mav2.MAVLink(None, srcSystem=250, srcComponent=190)
        msg = mav2.MAVLink_command_long_message(1, 1, mav2.MAV_CMD_DO_SET_MODE, 0,
                                                mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5, 0, 0, 0, 0, 0)
        for _ in range(3):
            relay.sim_side.sendto(msg.pack(packer), relay.sim_addr)
            time.sleep(0.05)

    rc, s, truth, _ = _fly_through_relay(tmp_path, action)
    assert rc == 1
    assert "switched to LOITER" in s["reason"] and "no further commands" in s["reason"], s["reason"]
    # left in the pilot's mode; LOITER with nobody on the sticks sinks, lands and auto-disarms, as
    # ArduCopter's does, so by the time the truth is read it may be down and disarmed
    assert truth.mode == "LOITER" and (truth.armed or truth.p_ned_m[2] > -0.2), truth


def fly_external(tmp_path: Path, vehicle_world: Path, fly_world: Path, *extra: str):
    """`markercli sim` in its own process as the vehicle (sending to 127.0.0.1:PORT) and
    `fly --connect udp:...:PORT --camera-source sim` flying it; (fly's CompletedProcess, log folder)."""
    exe = Path(sys.executable).with_name("markercli")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "markercli.cli"]
    port = _free_port()
    d = tmp_path / "log"
    with markercli_sim(cmd, vehicle_world, port, RELAY_SPEEDUP):
        fly = subprocess.run(cmd + ["fly", "--connect", f"udp:127.0.0.1:{port}", "--camera-source", "sim", "--world",
                                    str(fly_world), "--speedup", RELAY_SPEEDUP, "--log-dir", str(d), *extra],
                             capture_output=True, text=True, timeout=200, cwd=tmp_path)
    return fly, d


def test_sitl_recipe_with_markercli_sim_as_the_vehicle(tmp_path):
    """The README's SITL recipe, with `markercli sim` standing in for ArduPilot SITL: two
    processes, the vehicle sending to 127.0.0.1:PORT and `fly --sitl udp:...:PORT --camera-source sim`."""
    wp = relay_world_file(tmp_path)
    # fly's world.yaml puts home 2 m north of where the vehicle started (SITL without --home):
    # the rendered world is placed where the vehicle really started (its first SIMSTATE), and fly says so
    w = yaml.safe_load(wp.read_text())
    from markercli import geodesy

    w["home"]["lat_deg"], w["home"]["lon_deg"] = geodesy.offset_ned(w["home"]["lat_deg"], w["home"]["lon_deg"],
                                                                    2.0, 0.0)
    fly_wp = tmp_path / "fly_world.yaml"
    fly_wp.write_text(yaml.safe_dump(w))
    fly, d = fly_external(tmp_path, wp, fly_wp)
    assert fly.returncode == 0, fly.stdout + fly.stderr
    assert "result: SUCCESS" in fly.stdout
    s = summary_of(d)
    assert s["success"] and s["truth"]["source"] == "SIMSTATE"  # the vehicle's own truth, over MAVLink
    assert s["final_offset"]["horizontal_m"] <= 0.10 and s["truth"]["horizontal_error_m"] <= 0.10
    assert "world.yaml's home is 2.00 m from where the vehicle really started" in fly.stderr
    assert s["world_home"]["placed_on"] == "the true home (the first SIMSTATE, before take-off)"
    assert s["world_home"]["world_yaml_home_offset_m"] == pytest.approx(2.0, abs=0.01)


def test_wind_and_gps_noise(tmp_path):
    """A bench scenario in CI: 2 m/s wind with gusts, ~1 m GPS noise, marker just outside the square's side."""
    wp = world_file(tmp_path, wind={"speed_mps": 2.0, "from_deg": 165.0, "gust_mps": 0.65}, gps_noise_m=0.9, seed=22)
    w = yaml.safe_load(wp.read_text())
    w["markers"][0].update(north_m=-2.7, east_m=-4.5, yaw_deg=-70.0)  # 0.5 m outside the side: in the footprint
    wp.write_text(yaml.safe_dump(w))
    d = tmp_path / "log"
    rc = main(["fly", "--world", str(wp), "--log-dir", str(d), "--speedup", SPEEDUP])
    s = summary_of(d)
    assert rc == 0, s["reason"]
    assert s["truth"]["horizontal_error_m"] <= 0.2 and abs(s["truth"]["yaw_error_deg"]) <= 4.0, s["truth"]
    # the GPS error shows: the estimate (in the vehicle's GPS frame) is off, the camera still centres it
    assert s["truth"]["estimate_error_m"] > 0.05


def test_bad_connection_string_is_bad_input_and_leaves_no_log(tmp_path, monkeypatch):
    from markercli.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["fly", "--sitl", "udpout:nonsense"]) == 2
    assert not (tmp_path / "flights").exists()


def test_altitude_auto_searches_as_high_as_the_marker_allows(tmp_path, capsys):
    """mission altitude_m: auto (issue 24 part 2): the simulator's 640x480 60 deg camera and the 0.4 m
    marker allow 5 m (20 px at worst over the view, 15 deg of tilt, 1 m higher); fly says so in one line,
    searches there, descends to confirm and ends within 0.10 m; summary.json holds the altitude and the
    searched area per minute."""
    mp = tmp_path / "m.yaml"
    mp.write_text("altitude_m: auto\n")
    d = tmp_path / "log"
    rc = main(["fly", "--world", str(world_file(tmp_path)), "--mission", str(mp), "--log-dir", str(d),
               "--speedup", SPEEDUP])
    cap = capsys.readouterr()
    s = summary_of(d)
    assert rc == 0, (cap.out, s["reason"])
    said = [x for x in cap.err.splitlines() if x.startswith("search altitude ")]
    assert len(said) == 1 and said[0].startswith("search altitude 5 m (auto): the highest at which a 0.4 m marker")
    assert s["search_altitude"]["altitude_m"] == 5.0 and s["search_altitude"]["chosen"] == "auto"
    assert s["mission"]["altitude_m"] == 5.0 and s["search"]["altitude_m"] == 5.0
    assert s["search"]["area_per_min_m2"] > 0 and s["search"]["strip_width_m"] == pytest.approx(5 * 480 / 554.256, abs=0.01)
    assert {round(i.alt_m, 3) for i in read_wpl(d / "plan.waypoints")[2:]} == {5.0}
    assert "DESCEND" in states_of(s) and states_of(s)[-1] == "DONE"
    assert s["truth"]["horizontal_error_m"] <= 0.10, s["truth"]


def test_altitude_auto_refused_when_the_marker_is_too_small(tmp_path, capsys):
    """A 0.1 m marker is under 20 px even at min_altitude_m: one line, exit 2, no flight and no log."""
    mp = tmp_path / "m.yaml"
    mp.write_text("altitude_m: auto\n")
    wp = world_file(tmp_path)
    w = yaml.safe_load(wp.read_text())
    w["markers"][0]["size_m"] = 0.1
    wp.write_text(yaml.safe_dump(w))
    d = tmp_path / "log"
    rc = main(["fly", "--world", str(wp), "--mission", str(mp), "--log-dir", str(d), "--speedup", SPEEDUP])
    cap = capsys.readouterr()
    assert rc == 2 and not d.exists()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and "altitude_m auto" in lines[0] and "no search altitude works" in lines[0], lines


#: ten markers (id, north_m, east_m, on_box_m) within the square plan's swept band (the tracks at
#: N, E = +/-4 m; from 4 m the camera sees 4.6 m across them): marker 7 where the thesis puts it
SURVEY_MARKERS = [(3, 2.5, 4.8, 0.0), (11, 0.0, 3.2, 0.0), (7, -3.0, 5.0, 0.2), (19, -4.8, 1.5, 0.0),
                  (23, -3.3, -1.5, 0.0), (31, -2.0, -4.7, 0.0), (42, 0.5, -3.3, 0.0), (57, 3.0, -4.5, 0.0),
                  (64, 4.7, -1.5, 0.0), (88, 3.4, 1.2, 0.0)]


def test_survey_geolocates_every_marker(tmp_path, capsys, monkeypatch):
    from markercli import geodesy

    monkeypatch.chdir(tmp_path)  # no markers.yaml of the repository: the world's markers, any id
    markers = [{"id": i, "dictionary": "DICT_6X6_250", "size_m": 0.4, "north_m": n, "east_m": e,
                "yaw_deg": 37.0 * k, "on_box_m": b} for k, (i, n, e, b) in enumerate(SURVEY_MARKERS)]
    # a survey-grade (RTK) receiver: the example's 0.5 m GPS drift would be in every position
    # (the survey then says so: sigma_m follows the receiver's h_acc)
    wp = world_file(tmp_path, markers=markers, gps={"drift_m": 0.03, "noise_m": 0.02, "h_acc_m": 0.05})
    d = tmp_path / "log"
    rc = main(["fly", "--survey", "--world", str(wp), "--log-dir", str(d), "--speedup", SPEEDUP])
    outp = capsys.readouterr().out
    s = summary_of(d)
    assert rc == 0, (outp, s["reason"])
    assert "APPROACH_GPS" not in states_of(s) and states_of(s)[-2:] == ["RTL", "DONE"]
    assert s["survey"]["markers_found"] == 10 and s["survey"]["files"] == ["survey.geojson", "survey.csv"]
    assert "survey: 10 markers" in outp
    w = yaml.safe_load(wp.read_text())
    home = w["home"]
    feats = json.loads((d / "survey.geojson").read_text())["features"]
    assert sorted(f["properties"]["id"] for f in feats) == sorted(i for i, *_ in SURVEY_MARKERS)
    covered = 0
    for f in feats:
        p = f["properties"]
        _, n, e, box = next(m for m in SURVEY_MARKERS if m[0] == p["id"])
        lat, lon = geodesy.offset_ned(home["lat_deg"], home["lon_deg"], n, e)
        err = geodesy.inverse(lat, lon, f["geometry"]["coordinates"][1], f["geometry"]["coordinates"][0])[0]
        assert err < 0.3, (p, err)
        assert 0 < p["sigma_m"] < 0.3 and p["sightings"] >= 3
        assert p["alt"] == pytest.approx(home["alt_m"] + box, abs=0.1)
        covered += err <= p["sigma_m"]  # sigma_m: the 1-sigma horizontal (radial RMS) uncertainty
    assert covered >= 9, feats
    rows = (d / "survey.csv").read_text().splitlines()
    assert rows[0] == "id,lat_deg,lon_deg,alt_m,sigma_m,sightings" and len(rows) == 11

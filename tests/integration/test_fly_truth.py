"""Issue 19 parts 1-2: `fly --sitl ... --camera-source sim` sees from where the vehicle really is.

The vehicle is `markercli sim` in its own process (it sends SIMSTATE as ArduPilot SITL does),
with a drifting GPS: the camera is rendered from its SIMSTATE, so the approach removes the GPS
error, and summary.json / telemetry.jsonl carry the truth. A vehicle that sends no SIMSTATE is
refused unless --camera-from-estimate. Real UDP on 127.0.0.1, no mocks.
"""

from __future__ import annotations

import json
import math
import threading
import time

import yaml
from test_fly_sim import _free_port, fly_external, relay_world_file, summary_of
from pymavlink import mavutil

import markercli.mavlink_link  # noqa: F401  (MAVLink 2 before pymavlink loads)
from markercli.cli import main
from markercli.mavlink_link import mavlink


def _drifting_world(tmp_path):
    """The relay world with a receiver whose bias wanders (1 m, 60 s) within the flight (seeded):
    HOME_POSITION carries the bias at arming, the flight sees how it moved since."""
    wp = relay_world_file(tmp_path)
    w = yaml.safe_load(wp.read_text())
    w["gps"] = {"drift_m": 1.0, "drift_tau_s": 60.0, "noise_m": 0.0, "lag_s": 0.0}
    w["seed"] = 5
    wp.write_text(yaml.safe_dump(w))
    return wp


def test_the_camera_sees_from_the_truth_under_a_drifting_gps(tmp_path):
    wp = _drifting_world(tmp_path)
    w = yaml.safe_load(wp.read_text())
    fly, d = fly_external(tmp_path, wp, wp)
    assert fly.returncode == 0, fly.stdout + fly.stderr
    s = summary_of(d)
    tr = s["truth"]
    assert tr["source"] == "SIMSTATE" and tr["marker_id"] == w["markers"][0]["id"]
    assert tr["horizontal_error_m"] <= 0.10, tr
    assert abs(tr["yaw_error_deg"]) <= s["mission"]["yaw_tolerance_deg"], tr
    assert "true error (SIMSTATE)" in fly.stdout
    # the GPS error was there: where the vehicle believes it is differs from where it is
    left, m = s["vehicle_left"], w["markers"][0]
    believed = math.hypot(left["north_m"] - m["north_m"], left["east_m"] - m["east_m"])
    assert abs(believed - tr["horizontal_error_m"]) > 0.2, (believed, tr)
    assert s["world_home"]["placed_on"].startswith("the true home")
    rows = [json.loads(x) for x in (d / "telemetry.jsonl").read_text().splitlines()]
    assert rows and all("true_north_m" in r and "true_yaw_deg" in r for r in rows if r["armed"])
    assert (d / "flight.png").stat().st_size > 0


def test_camera_from_estimate_flies_but_cannot_see_the_gps_error(tmp_path):
    """The same drifting GPS with --camera-from-estimate: the camera moves with the estimate, the
    approach converges on the GPS error, and the truth (still read) says how far off it ended."""
    wp = _drifting_world(tmp_path)
    fly, d = fly_external(tmp_path, wp, wp, "--camera-from-estimate")
    assert fly.returncode == 0, fly.stdout + fly.stderr
    s = summary_of(d)
    assert s["world_home"]["placed_on"] == "the vehicle's HOME_POSITION"
    assert s["final_offset"]["horizontal_m"] <= 0.10  # what the camera believed
    assert s["truth"]["source"] == "SIMSTATE" and s["truth"]["horizontal_error_m"] > 0.3, s["truth"]


def _heartbeats_only(port: int, stop: threading.Event) -> None:
    """A vehicle that sends HEARTBEATs and nothing else (no SIMSTATE: a real autopilot)."""
    v = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    try:
        while not stop.is_set():
            v.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                 mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, mavlink.MAV_STATE_STANDBY)
            time.sleep(0.05)
    finally:
        v.close()


def test_a_vehicle_without_truth_is_refused_unless_camera_from_estimate(tmp_path, capsys):
    port = _free_port()
    stop = threading.Event()
    t = threading.Thread(target=_heartbeats_only, args=(port, stop), daemon=True)
    t.start()
    try:
        rc = main(["fly", "--sitl", f"udpin:127.0.0.1:{port}", "--camera-source", "sim", "--world",
                   str(relay_world_file(tmp_path)), "--speedup", "10", "--log-dir", str(tmp_path / "l")])
    finally:
        stop.set()
        t.join(2)
    e = capsys.readouterr().err
    lines = [x for x in e.strip().splitlines() if x.startswith("error") or "SIMSTATE" in x]
    assert rc == 2 and len(lines) == 1 and "sent no SIMSTATE" in lines[0] and "--camera-from-estimate" in lines[0], e
    assert not (tmp_path / "l").exists()  # refused before the flight: no log left


def test_camera_from_estimate_needs_a_vehicle_and_the_sim_camera(tmp_path, capsys):
    assert main(["fly", "--camera-from-estimate", "--log-dir", str(tmp_path / "l")]) == 2
    assert "--camera-from-estimate is for --connect (--sitl) with --camera-source sim" in capsys.readouterr().err
    assert not (tmp_path / "l").exists()

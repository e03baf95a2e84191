"""`markercli fly` against a real ArduCopter SITL binary (skipped unless the environment names one).

    ARDUPILOT_SITL=/path/to/build/sitl/bin/arducopter \\
    ARDUPILOT_DEFAULTS=/path/to/Tools/autotest/default_params/copter.parm \\
    pytest tests/integration/test_fly_ardupilot.py

Optional: ARDUPILOT_INSTANCE (SITL -I, default 0: use another one beside a running SITL),
ARDUPILOT_SPEEDUP (default 5). How SITL is started: tests/integration/ardupilot_sitl.py.

The camera is rendered from SITL's truth (``--camera-source sim`` reads SIMSTATE), so a GPS
error shows in the images as it would to a real camera. Every error here is measured from
that truth too, on a channel of the test's own (SITL's serial1), never from the telemetry the
vehicle believes: the final distance to the marker and the heading against its +X axis, and
the heading again 10 s after fly ended. The scenarios: the thesis square (calm, in 4 m/s of
turbulent wind from five directions), with the GPS moved 1.0 m N / 0.6 m E once airborne
(``SIM_GPS1_GLTCH_X/Y``, the drift HOME_POSITION does not carry) for the square, the lawnmower
and ``--land``; Ctrl-C and a link cut must leave the copter (which has no RC) holding, not
descending.
"""

from __future__ import annotations

import json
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
from ardupilot_sitl import SPEEDUP, Control, Sitl, available, drift_once_airborne, true_errors
from ardupilot_sitl import free_udp_port as _free_udp_port

import markercli.mavlink_link  # noqa: F401  (MAVLink 2 before pymavlink loads)
from markercli.project_init import example_text

pytestmark = pytest.mark.skipif(
    not available(),
    reason="set ARDUPILOT_SITL=<arducopter binary> and ARDUPILOT_DEFAULTS=<copter.parm> to fly ArduCopter SITL")

#: the done criteria of issue 19, by SIMSTATE
MAX_ERROR_M = 0.10
MAX_YAW_ERROR_DEG = 3.0
#: the GPS drift started in flight (issue 19's measurement)
DRIFT_NE_M = (1.0, 0.6)
#: 4 m/s of turbulent wind (SIM_WIND_T 1: constant direction, SIM_WIND_TURB: its turbulence)
WIND = {"SIM_WIND_SPD": 4.0, "SIM_WIND_TURB": 1.0, "SIM_WIND_T": 1}
#: vehicle seconds after fly ended over which the heading must stay within MAX_YAW_ERROR_DEG
HOLD_AFTER_S = 10.0


def _cmd() -> list[str]:
    exe = Path(sys.executable).with_name("markercli")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "markercli.cli"]


@pytest.fixture
def world(tmp_path) -> tuple[Path, dict]:
    w = yaml.safe_load(example_text("world.yaml"))
    p = tmp_path / "world.yaml"
    p.write_text(yaml.safe_dump(w))
    return p, w


#: a sped-up SITL on a busy machine can go quiet for a second: link_timeout_s in vehicle seconds
#: that is still a few wall seconds (the link-cut test cuts for longer)
SITL_MISSION = {"link_timeout_s": 2.0 * float(SPEEDUP)}


def _mission_file(tmp_path: Path, changes: dict | None = None) -> Path:
    mp = tmp_path / "mission.yaml"
    mp.write_text(yaml.safe_dump({**SITL_MISSION, **(changes or {})}))
    return mp


def _fly(tmp_path: Path, world_path: Path, port: int, *extra: str, timeout_s: float = 600.0):
    d = tmp_path / "log"
    if "--mission" not in extra:
        extra = (*extra, "--mission", str(_mission_file(tmp_path)))
    p = subprocess.run(_cmd() + ["fly", "--sitl", f"udpin:127.0.0.1:{port}", "--camera-source", "sim", "--world",
                                 str(world_path), "--speedup", SPEEDUP, "--log-dir", str(d), *extra],
                       capture_output=True, text=True, timeout=timeout_s, cwd=tmp_path)
    s = json.loads((d / "summary.json").read_text()) if (d / "summary.json").exists() else {}
    return p, s


def _flight(tmp_path, world, *extra, mission: dict | None = None, params: dict | None = None, drift=None):
    """Fly against SITL (boot parameters `params`, the GPS moved by `drift` (north, east m) once
    airborne). Returns (process, summary, world, SIMSTATE errors at the end, errors over the
    HOLD_AFTER_S vehicle seconds after fly ended)."""
    wp, w = world
    extra = (*extra, "--mission", str(_mission_file(tmp_path, mission)))
    port, cport = _free_udp_port(), _free_udp_port()
    sitl = Sitl(w, port, params=params, control_port=cport)
    ctl = Control(cport)
    try:
        if drift is not None:
            drift_once_airborne(ctl, drift[0], drift[1], w["home"]["lat_deg"])
        p, s = _fly(tmp_path, wp, port, *extra)
        t_end = ctl.time_s
        end = true_errors(ctl.truth_since(t_end - 0.5), w)[-1:]
        t0 = time.monotonic()
        while ctl.time_s < t_end + HOLD_AFTER_S and time.monotonic() - t0 < 60:
            time.sleep(0.1)
        after = true_errors(ctl.truth_since(t_end), w)
    finally:
        ctl.close()
        sitl.close()
    assert p.returncode == 0, p.stdout + p.stderr
    assert end, "no SIMSTATE on the control channel"
    return p, s, w, end[-1], after


def _report(name: str, s: dict, end, after) -> None:
    worst = max(abs(a[2]) for a in after) if after else float("nan")
    print(f"\nArduCopter SITL {name}: {end[1]:.3f} m from the marker by SIMSTATE (fly's summary: "
          f"{s['truth']['horizontal_error_m']:.3f} m), heading {end[2]:+.2f} deg from its +X, "
          f"worst {worst:.2f} deg over the {HOLD_AFTER_S:g} s after")


def _assert_on_marker(s: dict, end, after, agree_m: float = 0.03) -> None:
    """agree_m: fly's truth and the test's are SIMSTATEs a fraction of a second apart; in turbulence
    the vehicle wanders a few cm in that time."""
    assert s["success"], s["reason"]
    assert s["truth"]["source"] == "SIMSTATE"
    assert end[1] <= MAX_ERROR_M and abs(end[2]) <= MAX_YAW_ERROR_DEG, end
    assert abs(s["truth"]["horizontal_error_m"] - end[1]) < agree_m, (s["truth"], end)  # fly's truth says the same
    assert after and max(abs(a[2]) for a in after) <= MAX_YAW_ERROR_DEG, after


def test_square(tmp_path, world):
    p, s, w, end, after = _flight(tmp_path, world)
    _report("square", s, end, after)
    _assert_on_marker(s, end, after)
    assert "world.yaml's home is" not in p.stderr  # SITL started at the world's home


def test_square_gps_drift_in_flight(tmp_path, world):
    _, s, w, end, after = _flight(tmp_path, world, drift=DRIFT_NE_M)
    _report("square, GPS moved 1.0 N 0.6 E in flight", s, end, after)
    _assert_on_marker(s, end, after)
    # the drift was there: the vehicle believes itself about the drift away from where it is
    left, m = s["vehicle_left"], w["markers"][0]
    assert abs(left["north_m"] - m["north_m"] - DRIFT_NE_M[0]) < 0.3 and abs(left["east_m"] - m["east_m"] - DRIFT_NE_M[1]) < 0.3


@pytest.mark.parametrize("from_deg", [0, 72, 144, 216, 288])
def test_square_in_turbulent_wind(tmp_path, world, from_deg):
    _, s, w, end, after = _flight(tmp_path, world, params={**WIND, "SIM_WIND_DIR": from_deg})
    _report(f"square, wind 4 m/s from {from_deg} deg, turbulence 1", s, end, after)
    _assert_on_marker(s, end, after, agree_m=0.06)


def test_lawnmower_gps_drift_in_flight(tmp_path, world):
    wp, w = world
    w["markers"][0].update(north_m=-3.0, east_m=-2.0, yaw_deg=-120.0, on_box_m=0.0)
    wp.write_text(yaml.safe_dump(w))
    _, s, w, end, after = _flight(tmp_path, (wp, w), drift=DRIFT_NE_M, mission={
        "pattern": "lawnmower", "area": {"north_min_m": -5, "north_max_m": 5, "east_min_m": -5, "east_max_m": 5}})
    _report("lawnmower, GPS moved 1.0 N 0.6 E in flight", s, end, after)
    _assert_on_marker(s, end, after)


def test_land_gps_drift_in_flight(tmp_path, world):
    _, s, w, end, after = _flight(tmp_path, world, "--land", drift=DRIFT_NE_M)
    _report("--land (PLND_TYPE 1), GPS moved 1.0 N 0.6 E in flight", s, end, after)
    assert "precision landing not verified" in s["reason"] and not s["vehicle_left"]["armed"]
    _assert_on_marker(s, end, after)


def _watch(port: int, seconds: float) -> list:
    """Listen where SITL sends (fly has exited): (time_s, rel_alt_m, mode) for `seconds` of wall time."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    rows, mode = [], None
    t_end = time.monotonic() + seconds
    try:
        while time.monotonic() < t_end:
            m = conn.recv_match(blocking=True, timeout=0.5)
            if m is None:
                continue
            if m.get_type() == "HEARTBEAT" and m.type != mavutil.mavlink.MAV_TYPE_GCS:
                mode = mavutil.mode_mapping_acm.get(m.custom_mode, str(m.custom_mode))
            elif m.get_type() == "GLOBAL_POSITION_INT" and mode is not None:
                rows.append((m.time_boot_ms / 1000.0, m.relative_alt / 1000.0, mode))
    finally:
        conn.close()
    return rows


def _assert_holding(rows: list) -> None:
    assert rows, "no telemetry after fly ended"
    alts = [r[1] for r in rows]
    span_s = rows[-1][0] - rows[0][0]
    print(f"\n  after fly ended: {span_s:.1f} vehicle s, altitude {min(alts):.2f}..{max(alts):.2f} m, "
          f"modes {sorted({r[2] for r in rows})}")
    assert {r[2] for r in rows} <= {"GUIDED", "BRAKE", "RTL"}, rows[-1]
    assert min(alts) > 1.0 and max(alts) - min(alts) < 0.5, alts  # holding, not descending


@pytest.mark.parametrize("state, extra, delay_s", [  # delay: vehicle s after entering the state
    ("SEARCH", (), 3.0),            # on the way to the first waypoint, at the search speed
    ("APPROACH_GPS", (), 0.5),      # flying to the marker's estimate in GUIDED
    ("DESCEND", (), 1.0),
    ("LAND", ("--land",), 2.0),     # descending in LAND: BRAKE stops the descent
])
def test_ctrl_c_holds_without_rc(tmp_path, world, state, extra, delay_s):
    wp, w = world
    port = _free_udp_port()
    sitl = Sitl(w, port)
    d = tmp_path / "log"
    try:
        proc = subprocess.Popen(_cmd() + ["fly", "--sitl", f"udpin:127.0.0.1:{port}", "--camera-source", "sim",
                                          "--world", str(wp), "--speedup", SPEEDUP, "--log-dir", str(d),
                                          "--mission", str(_mission_file(tmp_path)), *extra],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        ev = d / "events.jsonl.part"
        t0 = time.monotonic()
        while time.monotonic() - t0 < 400 and proc.poll() is None:
            if ev.exists() and f'"to":"{state}"' in ev.read_text():
                break
            time.sleep(0.05)
        time.sleep(delay_s / float(SPEEDUP))
        proc.send_signal(signal.SIGINT)
        outp, errp = proc.communicate(timeout=120)
        assert proc.returncode == 1 and "vehicle holding position in GUIDED after BRAKE" in outp, outp + errp
        print(f"\nArduCopter SITL Ctrl-C in {state}: {outp.splitlines()[0]}")
        summary = json.loads((d / "summary.json").read_text())
        assert summary["states"][-2]["state"] == state, summary["states"]  # interrupted in that state
        _assert_holding(_watch(port, 20.0))
    finally:
        if proc.poll() is None:
            proc.kill()
        sitl.close()


class Relay(threading.Thread):
    """UDP relay SITL <-> fly that can cut the link."""

    def __init__(self, fly_port: int):
        super().__init__(daemon=True)
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", 0))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.port = self.a.getsockname()[1]
        self.fly_addr = ("127.0.0.1", fly_port)
        self.sitl_addr = None
        self.cut = threading.Event()
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            r, _, _ = select.select([self.a, self.b], [], [], 0.05)
            for s in r:
                data, addr = s.recvfrom(65536)
                if self.cut.is_set():
                    continue
                if s is self.a:
                    self.sitl_addr = addr
                    self.b.sendto(data, self.fly_addr)
                elif self.sitl_addr is not None:
                    self.a.sendto(data, self.sitl_addr)

    def close(self) -> None:
        self.done.set()
        self.join(1.0)
        self.a.close()
        self.b.close()


def test_link_cut_then_back_holds(tmp_path, world):
    wp, w = world
    fly_port = _free_udp_port()
    relay = Relay(fly_port)
    relay.start()
    sitl = Sitl(w, relay.port)
    d = tmp_path / "log"
    try:
        proc = subprocess.Popen(_cmd() + ["fly", "--sitl", f"udpin:127.0.0.1:{fly_port}", "--camera-source", "sim",
                                          "--world", str(wp), "--speedup", SPEEDUP, "--log-dir", str(d),
                                          "--mission", str(_mission_file(tmp_path))],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        ev = d / "events.jsonl.part"
        t0 = time.monotonic()
        while time.monotonic() - t0 < 400 and proc.poll() is None:
            if ev.exists() and '"to":"SEARCH"' in ev.read_text():
                break
            time.sleep(0.2)
        time.sleep(1.0)
        relay.cut.set()
        time.sleep(SITL_MISSION["link_timeout_s"] / float(SPEEDUP) + 2.0)  # > link_timeout_s, and > 1 s wall
        relay.cut.clear()
        outp, errp = proc.communicate(timeout=120)
        assert proc.returncode == 1 and "link came back, vehicle holding position" in outp, outp + errp
        s = json.loads((d / "summary.json").read_text())
        assert s["link_lost"] and s["vehicle_left"]["mode"] == "GUIDED" and s["vehicle_left"]["rel_alt_m"] > 2.0
    finally:
        if proc.poll() is None:
            proc.kill()
        sitl.close()
        relay.close()


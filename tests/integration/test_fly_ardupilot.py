"""`markercli fly` against a real ArduCopter SITL binary (skipped unless the environment names one).

    ARDUPILOT_SITL=/path/to/build/sitl/bin/arducopter \\
    ARDUPILOT_DEFAULTS=/path/to/Tools/autotest/default_params/copter.parm \\
    pytest tests/integration/test_fly_ardupilot.py

Optional: ARDUPILOT_INSTANCE (SITL -I, default 0: use another one beside a running SITL),
ARDUPILOT_SPEEDUP (default 5).

Each test starts the binary itself, headless: ``--model +``, ``--home`` at the world's home,
``--serial0 udpclient:127.0.0.1:<port>`` toward the fly command, the defaults plus
PLND_ENABLED 1 / PLND_TYPE 1 (precision landing on LANDING_TARGET), in a fresh temporary
working directory (SITL writes eeprom.bin and logs there), and kills it afterwards. The
camera is rendered from the vehicle's own telemetry (``--camera-source sim``). The project
never ships or builds ArduPilot: it runs the binary the environment points at.

The scenarios are the embedded simulator's (tests/integration/test_fly_sim.py): the
thesis square, a lawnmower search, ``--land``, Ctrl-C, a link cut; each flight must end
within 0.15 m of the marker and 5 deg of its +X axis, and an interrupted or cut mission
must leave the copter (which has no RC) holding its position, not descending.
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
import yaml

import markercli.mavlink_link  # noqa: F401  (MAVLink 2 before pymavlink loads)
from markercli import frames
from markercli.project_init import example_text

SITL = os.environ.get("ARDUPILOT_SITL")
DEFAULTS = os.environ.get("ARDUPILOT_DEFAULTS")
INSTANCE = int(os.environ.get("ARDUPILOT_INSTANCE", "0"))
SPEEDUP = os.environ.get("ARDUPILOT_SPEEDUP", "5")

pytestmark = pytest.mark.skipif(
    not (SITL and DEFAULTS and Path(SITL).is_file() and Path(DEFAULTS).is_file()),
    reason="set ARDUPILOT_SITL=<arducopter binary> and ARDUPILOT_DEFAULTS=<copter.parm> to fly ArduCopter SITL")

EXTRA_PARAMS = {"PLND_ENABLED": 1, "PLND_TYPE": 1}
#: the done criteria of the real-ArduPilot issue
MAX_ERROR_M = 0.15
MAX_YAW_ERROR_DEG = 5.0


def _cmd() -> list[str]:
    exe = Path(sys.executable).with_name("markercli")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "markercli.cli"]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Sitl:
    """One ArduCopter SITL process sending MAVLink to 127.0.0.1:port, in its own temp folder."""

    def __init__(self, world: dict, port: int, params: dict | None = None):
        self.dir = tempfile.TemporaryDirectory(prefix="markercli_sitl_")
        extra = Path(self.dir.name) / "markercli.parm"
        extra.write_text("".join(f"{k} {v}\n" for k, v in {**EXTRA_PARAMS, **(params or {})}.items()))
        h = world["home"]
        home = f"{h['lat_deg']},{h['lon_deg']},{h['alt_m']},{h.get('heading_deg', 0.0)}"
        args = [SITL, "--model", "+", "--speedup", SPEEDUP, "--defaults", f"{DEFAULTS},{extra}",
                "-I", str(INSTANCE), "--home", home, "--serial0", f"udpclient:127.0.0.1:{port}"]
        # no TCP listeners on the other serial ports (SITL's defaults open 5762, 5763, ...)
        args += [a for n in (1, 2, 5, 6, 7, 8) for a in (f"--serial{n}", "none")]
        self.log = open(Path(self.dir.name) / "sitl.out", "w")
        self.proc = subprocess.Popen(args, cwd=self.dir.name, stdout=self.log, stderr=subprocess.STDOUT)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self.log.close()
        self.dir.cleanup()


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


def _errors(s: dict, w: dict) -> tuple[float, float]:
    """Final horizontal distance (m) from the vehicle to the marker and heading error against its
    +X axis (deg), from the vehicle's own telemetry (the camera was rendered from it too)."""
    m = w["markers"][0]
    left = s["vehicle_left"]
    d = math.hypot(left["north_m"] - m["north_m"], left["east_m"] - m["east_m"])
    tel = [json.loads(x) for x in (Path(s["_log"]) / "telemetry.jsonl").read_text().splitlines()]
    yaw_err = frames.wrap_180(tel[-1]["yaw_deg"] - m["yaw_deg"])
    return d, yaw_err


def _report(name: str, d: float, yaw_err: float) -> None:
    print(f"\nArduCopter SITL {name}: {d:.3f} m from the marker, heading {yaw_err:+.2f} deg from its +X")


def _flight(tmp_path, world, *extra, mission: dict | None = None):
    wp, w = world
    extra = (*extra, "--mission", str(_mission_file(tmp_path, mission)))
    port = _free_udp_port()
    sitl = Sitl(w, port)
    try:
        p, s = _fly(tmp_path, wp, port, *extra)
    finally:
        sitl.close()
    assert p.returncode == 0, p.stdout + p.stderr
    s["_log"] = str(tmp_path / "log")
    return p, s, w


def test_square(tmp_path, world):
    p, s, w = _flight(tmp_path, world)
    d, ye = _errors(s, w)
    _report("square", d, ye)
    assert s["success"] and d <= MAX_ERROR_M and abs(ye) <= MAX_YAW_ERROR_DEG, s["reason"]
    assert "world.yaml's home is" not in p.stderr  # SITL started at the world's home


def test_lawnmower(tmp_path, world):
    wp, w = world
    w["markers"][0].update(north_m=-3.0, east_m=-2.0, yaw_deg=-120.0, on_box_m=0.0)
    wp.write_text(yaml.safe_dump(w))
    _, s, w = _flight(tmp_path, (wp, w), mission={
        "pattern": "lawnmower", "area": {"north_min_m": -5, "north_max_m": 5, "east_min_m": -5, "east_max_m": 5}})
    d, ye = _errors(s, w)
    _report("lawnmower", d, ye)
    assert s["success"] and d <= MAX_ERROR_M and abs(ye) <= MAX_YAW_ERROR_DEG, s["reason"]


def test_land_with_precision_landing(tmp_path, world):
    _, s, w = _flight(tmp_path, world, "--land")
    d, ye = _errors(s, w)
    _report("--land (PLND_TYPE 1)", d, ye)
    assert s["success"] and "precision landing not verified" in s["reason"]
    assert not s["vehicle_left"]["armed"]
    assert d <= MAX_ERROR_M and abs(ye) <= MAX_YAW_ERROR_DEG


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


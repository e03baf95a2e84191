"""ArduCopter SITL for tests/integration/test_fly_ardupilot.py and bench/approach_sitl.py.

The project never ships or builds ArduPilot: this runs the binary the environment names,

    ARDUPILOT_SITL=/path/to/build/sitl/bin/arducopter
    ARDUPILOT_DEFAULTS=/path/to/Tools/autotest/default_params/copter.parm
    ARDUPILOT_INSTANCE (SITL -I, default 0), ARDUPILOT_SPEEDUP (default 5)

headless: ``--model +``, ``--home`` at the world's home, ``--serial0 udpclient`` toward the fly
command, optionally ``--serial1 udpclient`` toward a :class:`Control` channel of our own (to set
SIM_* parameters in flight and to read SIMSTATE, the simulator's truth, independently of fly),
the defaults plus PLND_ENABLED 1 / PLND_TYPE 1 and any extra parameters, in a fresh temporary
working directory (SITL writes eeprom.bin and logs there); killed by :meth:`Sitl.close`.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import markercli.mavlink_link  # noqa: F401  (MAVLink 2 before pymavlink loads)
from markercli import geodesy
from markercli.mavlink import protocol as proto
from markercli.mavlink.protocol import mavlink

SITL = os.environ.get("ARDUPILOT_SITL")
DEFAULTS = os.environ.get("ARDUPILOT_DEFAULTS")
INSTANCE = int(os.environ.get("ARDUPILOT_INSTANCE", "0"))
SPEEDUP = os.environ.get("ARDUPILOT_SPEEDUP", "5")
EXTRA_PARAMS = {"PLND_ENABLED": 1, "PLND_TYPE": 1}


def available() -> bool:
    return bool(SITL and DEFAULTS and Path(SITL).is_file() and Path(DEFAULTS).is_file())


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Sitl:
    """One ArduCopter SITL process sending MAVLink to 127.0.0.1:port (and control_port), in its own folder.
    params: parameters set at boot (e.g. SIM_WIND_SPD); speedup: SITL's --speedup."""

    def __init__(self, world: dict, port: int, *, params: dict | None = None, control_port: int | None = None,
                 speedup: str | float = SPEEDUP):
        self.dir = tempfile.TemporaryDirectory(prefix="markercli_sitl_")
        extra = Path(self.dir.name) / "markercli.parm"
        extra.write_text("".join(f"{k} {v}\n" for k, v in {**EXTRA_PARAMS, **(params or {})}.items()))
        h = world["home"]
        home = f"{h['lat_deg']},{h['lon_deg']},{h['alt_m']},{h.get('heading_deg', 0.0)}"
        args = [SITL, "--model", "+", "--speedup", str(speedup), "--defaults", f"{DEFAULTS},{extra}",
                "-I", str(INSTANCE), "--home", home, "--serial0", f"udpclient:127.0.0.1:{port}"]
        args += ["--serial1", f"udpclient:127.0.0.1:{control_port}" if control_port else "none"]
        # no TCP listeners on the other serial ports (SITL's defaults open 5762, 5763, ...)
        args += [a for n in (2, 5, 6, 7, 8) for a in (f"--serial{n}", "none")]
        self.log = open(Path(self.dir.name) / "sitl.out", "w")
        self.proc = subprocess.Popen(args, cwd=self.dir.name, stdout=self.log, stderr=subprocess.STDOUT)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self.log.close()
        self.dir.cleanup()


class Control:
    """Our own MAVLink channel to SITL (its serial1 sends to 127.0.0.1:port): a reader thread keeps
    SIMSTATE (the truth: lat/lng degE7, yaw rad), the estimate's height above home and the vehicle
    time (ATTITUDE time_boot_ms); set_param() sets a parameter in flight. Sends no HEARTBEAT (it
    must not hide a GCS failsafe)."""

    def __init__(self, port: int):
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254, source_component=190)
        self.lock = threading.Lock()
        self.truth: list[tuple[float, float, float, float]] = []  # (vehicle s, lat deg, lon deg, yaw rad)
        self.rel_alt_m = 0.0
        self.time_s = 0.0
        self.params: dict[str, float] = {}
        self.mode = None
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        next_req = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_req and self.conn.target_system:
                next_req = time.monotonic() + 2.0
                for msgid, hz in ((mavlink.MAVLINK_MSG_ID_SIMSTATE, 10.0), (mavlink.MAVLINK_MSG_ID_ATTITUDE, 10.0),
                                  (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5.0)):
                    proto.set_message_interval(msgid, hz).send_long(self.conn.mav, self.conn.target_system, 1)
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            self._take(m)

    def _take(self, m) -> None:
        t = m.get_type()
        with self.lock:
            if t == "HEARTBEAT" and m.type != mavlink.MAV_TYPE_GCS:
                self.conn.target_system = m.get_srcSystem()
                self.mode = m.custom_mode
            elif t == "ATTITUDE":
                self.time_s = m.time_boot_ms / 1000.0
            elif t == "GLOBAL_POSITION_INT":
                self.rel_alt_m = m.relative_alt / 1000.0
            elif t == "SIMSTATE":
                self.truth.append((self.time_s, m.lat * 1e-7, m.lng * 1e-7, float(m.yaw)))
            elif t == "PARAM_VALUE":
                self.params[m.param_id] = float(m.param_value)

    def set_param(self, name: str, value: float, timeout_s: float = 10.0) -> None:
        """PARAM_SET until SITL echoes the value (AssertionError if it never does)."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            self.conn.mav.param_set_send(self.conn.target_system or 1, 1, name.encode(), float(value),
                                         mavlink.MAV_PARAM_TYPE_REAL32)
            time.sleep(0.2)
            with self.lock:
                got = self.params.get(name)
            if got is not None and math.isclose(got, value, rel_tol=1e-5, abs_tol=1e-9):
                return
        raise AssertionError(f"SITL did not take {name} = {value}")

    def wait_airborne(self, min_alt_m: float = 3.0, timeout_s: float = 300.0) -> bool:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end and not self._stop.is_set():
            if self.rel_alt_m > min_alt_m:
                return True
            time.sleep(0.05)
        return False

    def truth_since(self, t0_s: float) -> list[tuple[float, float, float, float]]:
        with self.lock:
            return [r for r in self.truth if r[0] >= t0_s]

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        self.conn.close()


def glitch_deg(north_m: float, east_m: float, lat_deg: float) -> tuple[float, float]:
    """SIM_GPS1_GLTCH_X / _Y (degrees of latitude / longitude, added to every fix by SIM_GPS.cpp)
    that move the GPS `north_m` / `east_m` metres at latitude `lat_deg`."""
    lat1, lon1 = geodesy.offset_ned(lat_deg, 0.0, north_m, east_m)
    return lat1 - lat_deg, lon1


def drift_once_airborne(ctl: Control, north_m: float, east_m: float, lat_deg: float,
                        min_alt_m: float = 3.0) -> threading.Thread:
    """A thread that, once the vehicle is above `min_alt_m`, moves SITL's GPS by (north_m, east_m):
    a drift started in flight (HOME_POSITION, set at arming, does not carry it)."""
    def run():
        if ctl.wait_airborne(min_alt_m):
            dlat, dlon = glitch_deg(north_m, east_m, lat_deg)
            ctl.set_param("SIM_GPS1_GLTCH_X", dlat)
            ctl.set_param("SIM_GPS1_GLTCH_Y", dlon)
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def true_errors(rows, world: dict) -> list[tuple[float, float, float]]:
    """(vehicle s, horizontal m, heading deg) from the marker for SIMSTATE rows (the world's home is SITL's --home)."""
    h, m = world["home"], world["markers"][0]
    out = []
    for t, lat, lon, yaw in rows:
        n, e, _ = geodesy.ned_from_geodetic(lat, lon, h["alt_m"], h["lat_deg"], h["lon_deg"], h["alt_m"])
        yaw_err = (math.degrees(yaw) - m["yaw_deg"] + 180.0) % 360.0 - 180.0
        out.append((t, math.hypot(n - m["north_m"], e - m["east_m"]), yaw_err))
    return out

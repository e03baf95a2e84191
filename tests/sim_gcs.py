"""A plain pymavlink ground station for the simulator tests (lockstep: send, step, read).

Shared by tests/integration/test_sim_mavlink.py and test_sim_arducopter_conformance.py.
"""

from __future__ import annotations

import socket

from pymavlink import mavutil

from markercli import geodesy
from sim.config import WorldConfig
from markercli.mavlink.protocol import CopterMode
from sim.runner import Simulation

M = mavutil.mavlink
FAST = {"boot_s": 1.0, "ekf_ready_s": 2.0, "rtl_alt_m": 6.0, "rtl_loiter_s": 1.0, "land_alt_low_m": 2.0}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def world(**sim) -> WorldConfig:
    return WorldConfig.model_validate({"seed": 3, "sim": {**FAST, **sim}})


class Client:
    """A plain pymavlink ground station listening where the simulator sends (udpin)."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190)
        self.last: dict[str, object] = {}
        self.log: list = []

    def pump(self) -> None:
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                return
            if m.get_type() == "BAD_DATA":
                continue
            self.last[m.get_type()] = m
            self.log.append(m)

    def of(self, kind: str) -> list:
        return [m for m in self.log if m.get_type() == kind]

    def close(self) -> None:
        self.conn.close()


class Lockstep:
    """A Simulation plus a Client, stepped together."""

    def __init__(self, w: WorldConfig, packet_loss: float = 0.0):
        port = free_port()
        self.client = Client(port)
        self.sim = Simulation(w, connection=f"udpout:127.0.0.1:{port}", packet_loss=packet_loss, camera=False)
        self.sim.run_for(0.1)
        self.pump()

    @property
    def mav(self):
        """The client's MAVLink sender (pymavlink switches it to MAVLink 2 on the first v2 message)."""
        return self.client.conn.mav

    def pump(self) -> None:
        self.client.pump()

    def until(self, pred, timeout_s: float) -> bool:
        def check(_sim) -> bool:
            self.pump()
            return bool(pred())
        return self.sim.run_until(check, timeout_s)

    def command(self, cmd: int, *params: float, timeout_s: float = 2.0) -> int | None:
        """COMMAND_LONG; the MAV_RESULT of its COMMAND_ACK (None if no ack came)."""
        p = list(params) + [0.0] * (7 - len(params))
        n0 = len(self.client.log)
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        acks: list = []

        def got() -> bool:
            acks[:] = [m for m in self.client.log[n0:] if m.get_type() == "COMMAND_ACK" and m.command == cmd]
            return bool(acks)
        self.until(got, timeout_s)
        return acks[0].result if acks else None

    def set_mode(self, mode: str, timeout_s: float = 3.0) -> bool:
        """Re-send SET_MODE until HEARTBEAT shows it, like a careful ground station."""
        num = int(CopterMode.of(mode))
        end = self.sim.time_s + timeout_s
        while self.sim.time_s < end:
            self.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, num)
            if self.until(lambda: self.hb() is not None and self.hb().custom_mode == num, 1.2):
                return True
        return False

    def hb(self):
        return self.client.last.get("HEARTBEAT")

    def armed(self) -> bool:
        hb = self.hb()
        return bool(hb and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def rel_alt(self) -> float:
        return self.client.last["GLOBAL_POSITION_INT"].relative_alt / 1000.0

    def close(self) -> None:
        self.sim.close()
        self.client.close()


def square_mission(home_lat: float, home_lon: float, alt_m: float = 4.0) -> list[tuple[float, float, float]]:
    """The thesis's mission (ch. 5.1): five waypoints on a square of side 8 m around home."""
    corners = [(4, -4), (4, 4), (-4, 4), (-4, -4), (4, -4)]
    return [(*geodesy.offset_ned(home_lat, home_lon, n, e), alt_m) for n, e in corners]


def upload(run: Lockstep, items: list[tuple[float, float, float]], timeout_s: float = 10.0) -> int | None:
    """Mission upload as a ground station does it (item 0 = home placeholder); the MISSION_ACK type."""
    mav = run.mav
    n0 = len(run.client.log)
    mav.mission_count_send(1, 1, len(items) + 1, M.MAV_MISSION_TYPE_MISSION)
    end = run.sim.time_s + timeout_s
    done = None
    served = n0
    while run.sim.time_s < end and done is None:
        run.sim.step(3)
        run.pump()
        for m in run.client.log[served:]:
            if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                seq = m.seq
                if seq == 0:
                    lat, lon, alt = run.sim.home.lat_deg, run.sim.home.lon_deg, 0.0
                    cmd, frame = M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL
                else:
                    lat, lon, alt = items[seq - 1]
                    cmd, frame = M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                mav.mission_item_int_send(1, 1, seq, frame, cmd, 0, 1, 0, 0, 0, 0, int(round(lat * 1e7)),
                                          int(round(lon * 1e7)), alt, M.MAV_MISSION_TYPE_MISSION)
            elif m.get_type() == "MISSION_ACK":
                done = m.type
        served = len(run.client.log)
    return done

"""A plain pymavlink ground station (system 255, component 190) that keeps a tlog of the
conversation: every message it sends and the received message types the comparison reads.

Its clock is the vehicle's: seconds since the vehicle booted. Against the lockstep simulator
the clock is the simulation's; against SITL it is the newest ``time_boot_ms`` plus the wall
time since it arrived times the SITL speed-up. Every wait is in vehicle seconds, so a script
means the same at any speed-up.
"""

from __future__ import annotations

import time
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink
#: what the recordings keep (the comparison reads these; everything else is dropped)
KEPT = frozenset({"HEARTBEAT", "SYS_STATUS", "EKF_STATUS_REPORT", "GLOBAL_POSITION_INT", "COMMAND_ACK",
                  "MISSION_ACK", "MISSION_CURRENT", "MISSION_ITEM_REACHED", "MISSION_REQUEST_INT",
                  "MISSION_REQUEST", "STATUSTEXT", "EXTENDED_SYS_STATE", "HOME_POSITION", "RC_CHANNELS"})
#: message id -> interval in microseconds asked for with SET_MESSAGE_INTERVAL
STREAMS = {M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 100_000, M.MAVLINK_MSG_ID_SYS_STATUS: 500_000,
           M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 500_000, M.MAVLINK_MSG_ID_MISSION_CURRENT: 500_000,
           M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1_000_000, M.MAVLINK_MSG_ID_HOME_POSITION: 2_000_000,
           M.MAVLINK_MSG_ID_RC_CHANNELS: 1_000_000}
MARK_SYSID = 255     # script markers are STATUSTEXTs from the GCS written into the log, never sent


class Gcs:
    """Send, wait and read in vehicle time; `log` is [(vehicle s, message bytes)].

    conn: a pymavlink connection; advance(dt): let about dt vehicle seconds pass (the lockstep
    simulator steps, SITL sleeps); clock(): vehicle seconds, or None to estimate them from
    time_boot_ms and `speedup`.
    """

    def __init__(self, conn, advance: Callable[[float], None], clock: Callable[[], float] | None = None,
                 speedup: float = 1.0):
        self.conn = conn
        self._advance = advance
        self._clock = clock
        self.speedup = speedup
        self._boot_s = 0.0
        self._boot_wall = time.monotonic()
        self.log: list[tuple[float, bytes]] = []
        self.last: dict[str, object] = {}
        self.received: list[tuple[float, object]] = []
        self.target = (1, 1)
        self._last_now = 0.0
        self._next_hb = 0.0

    # ---- clock
    def now(self) -> float:
        """Vehicle seconds (never decreasing)."""
        if self._clock is not None:
            t = self._clock()
        else:
            t = self._boot_s + (time.monotonic() - self._boot_wall) * self.speedup
        self._last_now = max(self._last_now, t)
        return self._last_now

    def pump(self) -> None:
        """Read what arrived; a GCS HEARTBEAT once a vehicle second, as ground stations send."""
        if self.now() >= self._next_hb:
            self._next_hb = self.now() + 1.0
            self.send(self.conn.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        while (m := self.conn.recv_match(blocking=False)) is not None:
            kind = m.get_type()
            if kind == "BAD_DATA" or m.get_srcSystem() == MARK_SYSID:
                continue
            tb = getattr(m, "time_boot_ms", None)
            if tb is not None and self._clock is None and kind != "HOME_POSITION":
                self._boot_s, self._boot_wall = tb / 1000.0, time.monotonic()
            self.last[kind] = m
            t = self.now()
            self.received.append((t, m))
            if kind in KEPT:
                self.log.append((t, m.get_msgbuf()))

    def wait(self, seconds: float) -> None:
        end = self.now() + seconds
        while self.now() < end:
            self._advance(0.05)
            self.pump()

    def until(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        end = self.now() + timeout_s
        while True:
            self.pump()
            if pred():
                return True
            if self.now() >= end:
                return False
            self._advance(0.05)

    # ---- sending
    def send(self, msg) -> None:
        self.conn.mav.send(msg)
        self.log.append((self.now(), msg.get_msgbuf()))

    def mark(self, text: str) -> None:
        """A step marker in the log (a STATUSTEXT from the GCS; not sent to the vehicle)."""
        m = M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, text.encode()[:50])
        mav = M.MAVLink(None, srcSystem=MARK_SYSID, srcComponent=190)
        self.log.append((self.now(), m.pack(mav)))

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0) -> int | None:
        """COMMAND_LONG; the MAV_RESULT of its COMMAND_ACK (None if none came within timeout_s)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        n0 = len(self.received)
        self.send(self.conn.mav.command_long_encode(*self.target, cmd, 0, *p))
        acks: list = []

        def acked() -> bool:
            acks[:] = [m for _, m in self.received[n0:] if m.get_type() == "COMMAND_ACK" and m.command == cmd]
            return bool(acks)
        self.until(acked, timeout_s)
        return acks[0].result if acks else None

    def request_streams(self) -> None:
        for msgid, us in STREAMS.items():
            self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, us, timeout_s=1.0)

    # ---- what the vehicle says
    def heartbeat(self):
        return self.last.get("HEARTBEAT")

    def mode(self) -> int | None:
        hb = self.heartbeat()
        return None if hb is None else hb.custom_mode

    def armed(self) -> bool:
        hb = self.heartbeat()
        return bool(hb is not None and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def rel_alt_m(self) -> float:
        g = self.last.get("GLOBAL_POSITION_INT")
        return 0.0 if g is None else g.relative_alt / 1000.0

    def speed_mps(self) -> float:
        g = self.last.get("GLOBAL_POSITION_INT")
        return 0.0 if g is None else ((g.vx ** 2 + g.vy ** 2 + g.vz ** 2) ** 0.5) / 100.0

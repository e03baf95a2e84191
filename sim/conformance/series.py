"""The pieces of a conformance flight log the metrics read: step markers, what the GCS sent
and what the vehicle answered, and the position / heading series (local NE metres from home)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from markercli import geodesy
from markercli.mavlink import protocol as proto
from sim.conformance.gcs import MARK_SYSID, M


@dataclass
class Series:
    """GLOBAL_POSITION_INT as arrays: t (n,) s, ne (n, 2) m from home, up (n,) m above home,
    v_ned (n, 3) m/s, hdg (n,) deg."""

    t: np.ndarray
    ne: np.ndarray
    up: np.ndarray
    v_ned: np.ndarray
    hdg: np.ndarray

    def window(self, t0: float, t1: float) -> np.ndarray:
        return (self.t >= t0) & (self.t < t1)

    def at(self, t: float) -> int:
        """Index of the first sample at or after t (the last one if none)."""
        return min(int(np.searchsorted(self.t, t)), len(self.t) - 1)

    def speed(self) -> np.ndarray:
        return np.linalg.norm(self.v_ned, axis=1)


class FlightLog:
    """A parsed conformance tlog: records [(vehicle s, message)]."""

    def __init__(self, records: list[tuple[float, object]]):
        self.records = records
        self.marks: list[tuple[float, str]] = []
        self._in_step: dict[int, str] = {}     # id(message) -> the step it came in (file order)
        for t, m in records:
            if m.get_type() == "STATUSTEXT" and m.get_srcSystem() == MARK_SYSID:
                self.marks.append((t, m.text.removeprefix("step ")))
            self._in_step[id(m)] = self.marks[-1][1] if self.marks else ""
        self.sent = [(t, m) for t, m in records if m.get_srcSystem() == MARK_SYSID and m.get_type() != "STATUSTEXT"]
        self.got = [(t, m) for t, m in records if m.get_srcSystem() != MARK_SYSID]
        self.series = self._series()

    def step(self, name: str) -> tuple[float, float]:
        """(start, end) vehicle s of the script step `name` (end: the next marker)."""
        for i, (t, text) in enumerate(self.marks):
            if text == name:
                end = self.marks[i + 1][0] if i + 1 < len(self.marks) else math.inf
                return t, end
        raise KeyError(f"the log has no step {name!r}")

    def of(self, kind: str, t0: float = -math.inf, t1: float = math.inf) -> list[tuple[float, object]]:
        return [(t, m) for t, m in self.got if m.get_type() == kind and t0 <= t < t1]

    def in_step(self, kind: str, step: str) -> list[tuple[float, object]]:
        """What the vehicle sent of `kind` after the step's marker and before the next (file order)."""
        return [(t, m) for t, m in self.got if m.get_type() == kind and self._in_step[id(m)] == step]

    def acks(self, command: int, step: str) -> list[tuple[float, int]]:
        """(time, MAV_RESULT) of each COMMAND_ACK for `command` during the step."""
        return [(t, m.result) for t, m in self.in_step("COMMAND_ACK", step) if m.command == command]

    def sent_commands(self, command: int, t0: float = -math.inf, t1: float = math.inf) -> list[tuple[float, object]]:
        return [(t, m) for t, m in self.sent
                if m.get_type() == "COMMAND_LONG" and m.command == command and t0 <= t < t1]

    def modes(self, step: str) -> list[int]:
        """The HEARTBEAT custom_mode sequence during the step, repeats removed."""
        out: list[int] = []
        for _, m in self.in_step("HEARTBEAT", step):
            if m.type != M.MAV_TYPE_GCS and (not out or out[-1] != m.custom_mode):
                out.append(int(m.custom_mode))
        return out

    def armed_at(self, t: float) -> bool:
        hbs = [m for tt, m in self.of("HEARTBEAT") if tt <= t]
        return bool(hbs and hbs[-1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def first(self, kind: str, pred, t0: float = -math.inf) -> float | None:
        for t, m in self.of(kind, t0):
            if pred(m):
                return t
        return None

    def ekf_uses_gps_at(self) -> float | None:
        return self.first("EKF_STATUS_REPORT", lambda m: proto.ekf_uses_gps(m.flags))

    def _series(self) -> Series:
        gpi = self.of("GLOBAL_POSITION_INT")
        homes = self.of("HOME_POSITION")
        if homes:
            lat0, lon0 = homes[0][1].latitude / 1e7, homes[0][1].longitude / 1e7
        else:
            lat0, lon0 = (gpi[0][1].lat / 1e7, gpi[0][1].lon / 1e7) if gpi else (0.0, 0.0)
        t = np.array([x[0] for x in gpi])
        ne = np.array([geodesy.ned_from_geodetic(m.lat / 1e7, m.lon / 1e7, 0.0, lat0, lon0, 0.0)[:2]
                       for _, m in gpi]).reshape(-1, 2)
        up = np.array([m.relative_alt / 1000.0 for _, m in gpi])
        v = np.array([[m.vx, m.vy, m.vz] for _, m in gpi], dtype=float).reshape(-1, 3) / 100.0
        hdg = np.array([m.hdg / 100.0 for _, m in gpi])
        return Series(t, ne, up, v, hdg)


def crossing(t: np.ndarray, y: np.ndarray, level: float, rising: bool = True) -> float | None:
    """First time y crosses `level` (linear interpolation between samples), None if never."""
    for i in range(1, len(y)):
        a, b = y[i - 1], y[i]
        if (a < level <= b) if rising else (a > level >= b):
            return float(t[i - 1] + (level - a) / (b - a) * (t[i] - t[i - 1]))
    return None


def wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0

"""The vehicle's pose at any moment of a recorded flight, from its MAVLink telemetry log (.tlog):
for geolocating images offline (`markercli geolocate FOLDER --tlog flight.tlog`).

Positions come from GLOBAL_POSITION_INT (lat, lon, alt AMSL), attitudes from ATTITUDE, each on the
vehicle's clock (``time_boot_ms``, seconds since boot): the clock a frame's capture time must be
on (``markercli sim --record``'s frames.csv, fly's capture times). Between two messages the pose
is interpolated linearly (headings the short way round); outside the recorded span there is none.
Home is the log's HOME_POSITION, else the first position. The receiver's reported accuracy
(GPS_RAW_INT h_acc) is kept as its median over the log (None when it never says).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np

from markercli import frames
from markercli.errors import InputError
from markercli.vehicle_state import VehicleState

#: a capture time farther than this (s) from the nearest position or attitude has no pose
MAX_GAP_S = 0.5


class TlogPoses:
    """Poses of one .tlog (:meth:`read`); :meth:`at` interpolates them at a vehicle time."""

    def __init__(self, pos: np.ndarray, att: np.ndarray, home: tuple[float, float, float], source: str = "",
                 gps_h_acc_m: float | None = None):
        self.pos = pos  # (n, 5): t_s, lat_deg, lon_deg, alt_amsl_m, rel_alt_m; sorted by time
        self.att = att  # (m, 4): t_s, roll, pitch, yaw (rad, yaw unwrapped); sorted by time
        self.home = home
        self.source = source
        self.gps_h_acc_m = gps_h_acc_m

    @classmethod
    def read(cls, path: str | Path) -> TlogPoses:
        """The poses of the .tlog `path`; InputError when it cannot be read or holds no positions or attitudes."""
        from pymavlink import mavutil

        p = Path(path)
        if not p.is_file():
            raise InputError(f"{p}: no such .tlog file")
        pos, att, home, h_acc = [], [], None, []
        try:
            log = mavutil.mavlink_connection(str(p), dialect="ardupilotmega")
            while (m := log.recv_match(type=["GLOBAL_POSITION_INT", "ATTITUDE", "HOME_POSITION",
                                                                "GPS_RAW_INT"])) is not None:
                kind = m.get_type()
                if kind == "GLOBAL_POSITION_INT":
                    pos.append((m.time_boot_ms / 1000.0, m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0,
                                m.relative_alt / 1000.0))
                elif kind == "ATTITUDE":
                    att.append((m.time_boot_ms / 1000.0, m.roll, m.pitch, m.yaw))
                elif kind == "GPS_RAW_INT":
                    if getattr(m, "h_acc", 0):  # MAVLink 2 extension, mm; 0: unknown
                        h_acc.append(m.h_acc / 1000.0)
                elif home is None:
                    home = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)
        except (OSError, ValueError, struct.error) as exc:
            raise InputError(f"{p}: not a readable .tlog ({exc})") from None
        if not pos or not att:
            raise InputError(f"{p}: no GLOBAL_POSITION_INT and ATTITUDE in it: not a vehicle's .tlog")
        pos_a = np.array(sorted(pos), dtype=float)
        att_a = np.array(sorted(att), dtype=float)
        att_a[:, 3] = np.unwrap(att_a[:, 3])
        return cls(pos_a, att_a, home or (float(pos_a[0, 1]), float(pos_a[0, 2]), float(pos_a[0, 3])), str(p),
                   float(np.median(h_acc)) if h_acc else None)

    @property
    def span_s(self) -> tuple[float, float]:
        """(first, last) vehicle time with both a position and an attitude."""
        return max(self.pos[0, 0], self.att[0, 0]), min(self.pos[-1, 0], self.att[-1, 0])

    def at(self, t_s: float) -> VehicleState | None:
        """The pose at vehicle time `t_s` (s since boot), or None outside the log or in a gap of its
        telemetry longer than MAX_GAP_S."""
        t0, t1 = self.span_s
        if not (math.isfinite(t_s) and t0 <= t_s <= t1):
            return None
        for a in (self.pos, self.att):
            i = int(np.searchsorted(a[:, 0], t_s))
            near = min(abs(a[j, 0] - t_s) for j in (i - 1, i) if 0 <= j < len(a))
            if near > MAX_GAP_S:
                return None
        lat, lon, alt, rel = (float(np.interp(t_s, self.pos[:, 0], self.pos[:, k])) for k in range(1, 5))
        roll, pitch, yaw = (float(np.interp(t_s, self.att[:, 0], self.att[:, k])) for k in range(1, 4))
        yaw = frames.wrap_pi(yaw)
        return VehicleState(t_s, lat, lon, alt, rel, (0.0, 0.0, 0.0), roll, pitch, yaw, "", True)


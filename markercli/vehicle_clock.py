"""The vehicle's clock seen from the companion: wall seconds here -> vehicle seconds there.

A camera frame is stamped in the companion's clock (``time.monotonic()``, which is also the
clock of V4L2 buffer timestamps); the telemetry it must be paired with is stamped in the
vehicle's (``time_boot_ms``). :class:`VehicleClock` maps one onto the other:

- **TIMESYNC** (preferred): the companion sends ``TIMESYNC(tc1=0, ts1=its time, ns)``; the
  autopilot answers with ``tc1`` = its boot clock at reception (ns; ArduPilot's
  ``GCS_MAVLINK::timesync_receive_timestamp_ns``, the clock ``time_boot_ms`` counts) and ``ts1``
  echoed. The vehicle's time is taken at the midpoint of the round trip, so the error is at
  most half the round trip, and only answers with a short round trip (within twice the
  shortest seen) are used.
- **message stamps** (fallback, a vehicle that does not answer TIMESYNC): every message
  with ``time_boot_ms`` was stamped before it arrived, so ``vehicle - rate x wall`` at
  reception is a lower bound of the offset; the largest of the last few seconds is the
  least delayed message.

Vehicle seconds per wall second (the rate) is fitted over the samples once they span
:data:`FIT_SPAN_S`; before that it is the ``time_scale`` the caller expects (1 for a real
vehicle, N for a simulator at N x real time).
"""

from __future__ import annotations

from collections import deque

import numpy as np

#: wall seconds between two TIMESYNC requests
TIMESYNC_PERIOD_S = 1.0
#: samples kept (of each kind)
WINDOW = 30
#: wall seconds the samples must span before the rate is fitted rather than assumed
FIT_SPAN_S = 3.0
#: a request not answered within this many wall seconds is forgotten
ANSWER_WAIT_S = 5.0
#: message stamps older than this (wall s) no longer bound the offset (clocks drift)
STAMP_WINDOW_S = 10.0


class VehicleClock:
    """Estimates vehicle seconds from wall seconds (the link's wall clock, seconds).

    time_scale: the vehicle seconds per wall second expected before enough samples fit it.
    """

    def __init__(self, time_scale: float = 1.0):
        self.time_scale = float(time_scale)
        self._pending: dict[int, float] = {}   # ts1 (ns) we sent -> wall s sent
        self._sync: deque = deque(maxlen=WINDOW)  # (wall midpoint s, vehicle s, round trip s)
        self._stamps: deque = deque(maxlen=WINDOW * 10)  # (wall s at reception, vehicle s)
        self._next_request = -np.inf

    # ---- feeding --------------------------------------------------------------

    def request_due(self, wall_s: float) -> int | None:
        """The ts1 (ns) of a TIMESYNC request to send now, or None when none is due."""
        if wall_s < self._next_request:
            return None
        self._next_request = wall_s + TIMESYNC_PERIOD_S
        for ts1, sent in list(self._pending.items()):
            if wall_s - sent > ANSWER_WAIT_S:
                del self._pending[ts1]
        ts1 = int(round(wall_s * 1e9))
        self._pending[ts1] = wall_s
        return ts1

    def on_timesync(self, tc1_ns: int, ts1_ns: int, wall_s: float) -> bool:
        """An answer to one of our requests (True), else ignored: a request from the vehicle
        (tc1 = 0) or an answer to someone else's (a ground station on the same link)."""
        sent = self._pending.pop(int(ts1_ns), None)
        if tc1_ns == 0 or sent is None or wall_s < sent:
            return False
        self._sync.append((0.5 * (sent + wall_s), tc1_ns / 1e9, wall_s - sent))
        return True

    def on_stamp(self, vehicle_s: float, wall_s: float) -> None:
        """A message stamped `vehicle_s` (time_boot_ms) that arrived at `wall_s`."""
        if self._stamps and vehicle_s < self._stamps[-1][1] - 1.0:
            self._stamps.clear()  # the vehicle rebooted: its clock restarted
            self._sync.clear()
        self._stamps.append((wall_s, vehicle_s))

    def on_message(self, msg, wall_s: float) -> None:
        """Feed one received pymavlink message (TIMESYNC, or anything with time_boot_ms)."""
        if msg.get_type() == "TIMESYNC":
            self.on_timesync(msg.tc1, msg.ts1, wall_s)
            return
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None and msg.get_type() != "SET_POSITION_TARGET_GLOBAL_INT":
            self.on_stamp(tb / 1000.0, wall_s)

    # ---- estimates ----------------------------------------------------------------

    @property
    def source(self) -> str:
        """What the estimate rests on: 'TIMESYNC', 'message stamps' or 'none'."""
        return "TIMESYNC" if self._sync else ("message stamps" if self._stamps else "none")

    @property
    def round_trip_s(self) -> float | None:
        """The shortest TIMESYNC round trip seen (wall s), None before an answer."""
        return min(r for _w, _v, r in self._sync) if self._sync else None

    def _good_sync(self) -> list[tuple[float, float, float]]:
        best = self.round_trip_s
        return [s for s in self._sync if s[2] <= 2.0 * best + 1e-4]

    def rate(self) -> float:
        """Vehicle seconds per wall second: fitted once the samples span FIT_SPAN_S."""
        pts = [(w, v) for w, v, _r in self._good_sync()] if self._sync else list(self._stamps)
        if len(pts) >= 3 and pts[-1][0] - pts[0][0] >= FIT_SPAN_S:
            w, v = np.array(pts).T
            slope = float(np.polyfit(w - w[0], v, 1)[0])
            if 0.01 < slope < 1000.0:
                return slope
        return self.time_scale

    def vehicle_s(self, wall_s: float) -> float | None:
        """The vehicle's time at wall time `wall_s`, None before any sample."""
        r = self.rate()
        if self._sync:
            offsets = [v - r * w for w, v, _r in self._good_sync()]
            return float(np.median(offsets)) + r * wall_s
        if self._stamps:
            newest = self._stamps[-1][0]
            offsets = [v - r * w for w, v in self._stamps if newest - w <= STAMP_WINDOW_S]
            return max(offsets) + r * wall_s
        return None

"""The vehicle's ground truth over MAVLink, and the synthetic camera that sees from it.

A simulated vehicle can tell where it really is, apart from where its EKF believes it is:

- ArduPilot SITL sends ``SIMSTATE`` (ardupilotmega, id 164; ``SIM::simstate_send`` in
  libraries/SITL/SITL.cpp) when asked with MAV_CMD_SET_MESSAGE_INTERVAL: roll, pitch, yaw
  (rad, yaw in (-pi, pi]), body accelerations (m/s/s), body rates (rad/s) and lat / lng
  (degE7) of the simulated airframe. It has no altitude and no time field; ``SIM_STATE``
  (id 108, ``SIM::sim_state_send``), asked for beside it, has the altitude (``alt``, m AMSL).
- the embedded simulator (sim/telemetry.py) sends both, with the same fields and units.

:class:`SimStateReader` reads them from a link (it lives here, not in sim/: it is MAVLink);
each SIMSTATE is stamped with the link's vehicle clock when first seen. The true home is the
first SIMSTATE, read right after connecting, before arming: where ``--home`` put the vehicle.
HOME_POSITION is not the true home: it is the GPS fix at arming, GPS error included.

:class:`TruthRenderFrames` renders the world from that truth (``fly --sitl ... --camera-source
sim``): a GPS error then shows in the images, as a real camera would show it. Frames are
captured at the camera's rate, stamped with the capture time and handed out
``camera_latency_s`` later, as the embedded simulator's camera does. :func:`flight_truth`
gives fly's logs the true pose and the true final error (markercli.sim_truth.SimTruth).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from markercli import frames, geodesy
from markercli.config import Camera
from markercli.errors import MissionError
from markercli.fly import Frame, TelemetryRenderFrames
from markercli.mavlink import protocol as proto
from markercli.sim_truth import SimTruth, TruthMarker

#: SIMSTATE / SIM_STATE rate asked for (Hz): faster than the camera, so a frame is at most one old
TRUTH_HZ = 25.0
#: vehicle seconds a connected vehicle may take to send SIMSTATE before it counts as sending none
TRUTH_WAIT_S = 5.0


@dataclass(frozen=True)
class TruthSample:
    """One SIMSTATE: time_s (vehicle s, when first seen), lat/lon (deg), alt_amsl_m (from SIM_STATE,
    None without it), attitude (rad; yaw clockwise from north)."""

    time_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float | None
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


class SimStateReader:
    """The newest SIMSTATE of `link` (a :class:`markercli.mavlink_link.VehicleLink`), and the true home.

    home: (lat_deg, lon_deg, alt_amsl_m or None) of the first SIMSTATE. altitude_source says where
    heights come from: SIM_STATE's alt, else the vehicle's own height above home (its barometer:
    GPS glitches do not move it)."""

    def __init__(self, link):
        self.link = link
        self.home: tuple[float, float, float | None] | None = None
        self._msg = None
        self._sample: TruthSample | None = None

    def request(self) -> None:
        """Ask for SIMSTATE and SIM_STATE at TRUTH_HZ (fire and forget: re-sent while none arrives)."""
        self.link.request_streams({"SIMSTATE": TRUTH_HZ, "SIM_STATE": TRUTH_HZ})

    def sample(self) -> TruthSample | None:
        """The newest SIMSTATE (None before any); a new one is stamped with the link's clock now."""
        m = self.link.latest.get("SIMSTATE")
        if m is None:
            return None
        if m is not self._msg:
            self._msg = m
            s2 = self.link.latest.get("SIM_STATE")
            alt = float(s2.alt) if s2 is not None and math.isfinite(s2.alt) else None
            self._sample = TruthSample(self.link.now(), proto.e7_to_deg(m.lat), proto.e7_to_deg(m.lng), alt,
                                       float(m.roll), float(m.pitch), float(m.yaw))
            if self.home is None:
                self.home = (self._sample.lat_deg, self._sample.lon_deg, alt)
        return self._sample

    @property
    def altitude_source(self) -> str:
        return "SIM_STATE alt" if self.home is not None and self.home[2] is not None \
            else "the vehicle's own height above home (no SIM_STATE)"

    def wait(self, timeout_s: float = TRUTH_WAIT_S) -> bool:
        """Ask for the truth and wait up to `timeout_s` vehicle seconds for it; True once it came."""
        got = self.link.wait_for(lambda: self.sample() is not None, timeout_s, "SIMSTATE", on_timeout=None,
                                 resend=self.request, resend_every_s=1.0)
        return bool(got)

    def p_ned_m(self, s: TruthSample) -> np.ndarray:
        """(3,) metres north, east, down of the true home."""
        h = self.home
        n, e, _ = geodesy.ned_from_geodetic(s.lat_deg, s.lon_deg, h[2] or 0.0, h[0], h[1], h[2] or 0.0)
        if s.alt_amsl_m is not None and h[2] is not None:
            d = h[2] - s.alt_amsl_m
        else:
            tel = self.link.telemetry()
            d = -tel.rel_alt_m if tel is not None else 0.0
        return np.array([n, e, d], dtype=float)

    def record(self) -> tuple:
        """(time_s, p_ned_m, v_ned_mps, R_ned_body, armed, mode): the truth record
        :class:`markercli.sim_truth.SimTruth` reads (velocity: SIM_STATE's, else zeros)."""
        s = self.sample()
        if s is None:
            return 0.0, np.zeros(3), np.zeros(3), np.eye(3), self.link.armed, self.link.mode
        s2 = self.link.latest.get("SIM_STATE")
        v = np.array([s2.vn, s2.ve, s2.vd], dtype=float) if s2 is not None else np.zeros(3)
        R = frames.R_ned_body_from_attitude(s.roll_rad, s.pitch_rad, s.yaw_rad)
        return s.time_s, self.p_ned_m(s), v, R, self.link.armed, self.link.mode


class TruthRenderFrames(TelemetryRenderFrames):
    """The world rendered from the vehicle's truth (SIMSTATE), placed on the true home.

    render(p_ned_m, R_ned_body) -> image, p_ned_m metres from the world's origin;
    world_home: (lat, lon, alt_amsl) of world.yaml's home; latency_s: a frame is handed out
    this long (vehicle s) after its capture, stamped with the capture time."""

    def __init__(self, render: Callable[[np.ndarray, np.ndarray], np.ndarray], camera: Camera,
                 reader: SimStateReader, world_home: tuple[float, float, float], rate_hz: float = 10.0,
                 latency_s: float = 0.0):
        super().__init__(render, camera, reader.link, world_home, rate_hz)
        self.reader = reader
        self.latency_s = float(latency_s)
        self._in_flight: deque[Frame] = deque()

    def on_home(self, vehicle_home: tuple[float, float, float]) -> dict:
        """Place the world on the true home; how far the vehicle's HOME_POSITION is from it (its GPS
        error at arming), with a note when world.yaml's home is more than HOME_NOTE_M away."""
        th = self.reader.home
        if th is None:
            raise MissionError("the vehicle sent no SIMSTATE: the world cannot be placed on its true home")
        home = (th[0], th[1], th[2] if th[2] is not None else vehicle_home[2])
        out = self._place(home, "the true home (the first SIMSTATE, before take-off)",
                          "where the vehicle really started")
        g = geodesy.inverse(th[0], th[1], vehicle_home[0], vehicle_home[1])[0]
        return {**out, "true_home": list(home), "vehicle_home": list(vehicle_home),
                "vehicle_home_error_m": round(float(g), 3), "altitude_source": self.reader.altitude_source}

    def read(self) -> Frame | None:
        s = self.reader.sample()
        now = self.link.now()
        if s is not None and self.home is not None and now >= self._next:
            self._next = now + self.period
            R = frames.R_ned_body_from_attitude(s.roll_rad, s.pitch_rad, s.yaw_rad)
            self._in_flight.append(Frame(self.render(self.reader.p_ned_m(s), R), s.time_s))
        due = None
        while self._in_flight and self._in_flight[0].time_s + self.latency_s <= now + 1e-9:
            due = self._in_flight.popleft()
        return due


def flight_truth(reader: SimStateReader, markers: list[TruthMarker]) -> SimTruth:
    """fly's FlightTruth from SIMSTATE: true_* telemetry columns, the true final error against
    `markers` (metres from the true home), the true markers for flight.png."""
    return SimTruth(reader.record, markers, source="SIMSTATE")

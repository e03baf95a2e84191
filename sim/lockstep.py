"""One `markercli fly` mission in lockstep with the embedded simulator: reproducible from its seed.

`markercli fly` runs the simulator in a thread at N x real time; its result
then depends a little on thread timing. Here nothing moves unless the
mission waits: :class:`LockstepLink` is the real MAVLink client
(:class:`~markercli.mavlink_link.VehicleLink`, real UDP on 127.0.0.1 to the
simulator's real :class:`~sim.mavlink_endpoint.MavlinkEndpoint`) whose clock
is the simulation's, and whose ``sleep(dt)`` steps the simulation by `dt`
instead of sleeping. Packets sent during a step are in the other socket's
buffer when the step returns (loopback UDP delivers at once), so the same
seed gives the same flight, bit for bit, on any machine load.

:func:`run_one` is the per-run function of ``markercli sweep`` (importable by
name for process pools and Ray): plain dict in, plain dict row out.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from markercli.config import (CameraFile, MissionConfig, VehicleConfig, WorldConfig, camera_from_file)
from markercli.errors import LinkError, MissionError
from markercli.flight_log import FlightLog
from markercli.mavlink_link import MIN_SENDS, VehicleLink, WaitInterrupted
from sim.runner import Simulation


class LockstepLink(VehicleLink):
    """A VehicleLink on simulation time: every clock the base class reads from the wall
    (receipt times, link-loss silence, waits) reads the simulation's time instead, and
    ``sleep`` advances the simulation. Call :meth:`attach` with the Simulation before use."""

    def __init__(self, connection: str = "udpin:127.0.0.1:0", **kw: Any):
        super().__init__(connection, time_scale=1.0, **kw)
        self._sim: Simulation | None = None

    def attach(self, sim: Simulation) -> None:
        self._sim = sim

    @property
    def port(self) -> int:
        """The UDP port this link listens on (the OS chose it)."""
        return self.conn.port.getsockname()[1]

    def _clock(self) -> float:
        return self._sim.time_s if self._sim is not None else 0.0

    # ---- the base class's wall clock, replaced by simulation time ----------

    def now(self) -> float:
        if self._vt is None:
            return self._clock()
        vt, t_rx = self._vt
        return vt + (self._clock() - t_rx)

    def _handle(self, msg) -> None:
        before = (self._last_rx_wall, self._last_hb_wall, self._vt)
        super()._handle(msg)
        t = self._clock()
        if self._last_rx_wall is not before[0]:
            self._last_rx_wall = t
        if self._last_hb_wall is not before[1]:
            self._last_hb_wall = t
        if self._vt is not before[2] and self._vt is not None:
            self._vt = (self._vt[0], t)

    def _measure_rate(self, vt: float, wall: float) -> None:
        pass  # lockstep: exactly one vehicle second per clock second

    def sleep(self, dt_s: float) -> None:
        """Read messages while the simulation advances `dt_s` (at least one endpoint tick if dt_s > 0)."""
        end = self._clock() + max(0.0, dt_s)
        while True:
            self.poll()
            if self._clock() >= end - 1e-9 or self._sim is None:
                return
            self._sim.step(self._sim.ap.outer_every)

    def seconds_since_message(self) -> float:
        return math.inf if self._last_rx_wall is None else self._clock() - self._last_rx_wall

    def seconds_since_heartbeat(self) -> float:
        return math.inf if self._last_hb_wall is None else self._clock() - self._last_hb_wall

    def link_lost(self) -> bool:
        return self._last_rx_wall is not None and self._clock() - self._last_rx_wall > self.link_timeout_s

    def wait_for(self, pred, timeout_s: float, what: str, *, on_timeout=MissionError, resend=None,
                 resend_every_s: float = 1.0, check_link: bool = True):
        """VehicleLink.wait_for on simulation time (same rules: re-sends, MIN_SENDS before a timeout)."""
        t0 = self.now()
        next_send, sends = t0, 0
        while True:
            self.poll()
            v = pred()
            if v:
                return v
            if self.interrupt is not None and self.interrupt.is_set():
                raise WaitInterrupted(f"interrupted while waiting for {what}")
            now = self.now()
            if check_link and self.link_lost():
                raise LinkError(f"link lost while waiting for {what} (no message for {self.link_timeout_s:g} s)")
            enough = now - t0 > self.min_wait_wall_s and (resend is None or sends >= MIN_SENDS)
            if now - t0 > timeout_s and enough:
                if on_timeout is None:
                    return None
                raise on_timeout(f"timed out after {timeout_s:g} s waiting for {what}")
            if resend is not None and now >= next_send:
                resend()
                sends += 1
                next_send = now + max(resend_every_s, self.min_wait_wall_s)
            self.sleep(0.02)


class _QuietLog(FlightLog):
    """The flight log without its picture (a sweep run's log is thrown away)."""

    def plot(self, *args, **kwargs) -> None:
        return None


def fly_adapter(link: LockstepLink, sim: Simulation, world: WorldConfig, mission: MissionConfig,
                vehicle: VehicleConfig, camera, log: FlightLog) -> dict:
    """THE ADAPTER: the one place that calls markercli.fly's API (FlyMission and its helpers).

    Flies `mission` over `link` with the simulation's camera frames, and
    returns fly's summary dict (success, final_state, reason, mission_time_s,
    truth: horizontal_error_m, yaw_error_deg, ...). camera: the calibration
    the detector uses (None: the simulator's own camera model).
    """
    from markercli import fly as flymod
    from markercli.detect import MarkerDetector
    from sim.camera import sim_camera_model

    model = sim_camera_model(world)
    cam = camera or model
    cam.check_image_size(model.width, model.height, "the simulator's camera")
    markers = flymod.markers_from_world(world)
    frames_src = flymod.CallbackFrames(sim.latest_frame, cam)
    det = MarkerDetector(markers, cam, vehicle)
    result = flymod.FlyMission(link, frames_src, det, mission, log, markers=markers, truth=sim.truth,
                               truth_markers=flymod.truth_markers_of(world)).run()
    return result.summary


def fly_lockstep(world: WorldConfig, mission: MissionConfig, vehicle: VehicleConfig | None = None,
                 camera=None, log_dir: Path | None = None) -> dict:
    """One lockstep mission; fly's summary dict, plus ``sim_time_s`` (simulated seconds flown).

    log_dir: keep the flight log there (None: a temporary folder, deleted)."""
    vehicle = vehicle or VehicleConfig()
    tmp = None
    if log_dir is None:
        tmp = Path(tempfile.mkdtemp(prefix="markercli-sweep-"))
    log = (FlightLog if log_dir is not None else _QuietLog)(log_dir or tmp / "flight")
    link = LockstepLink(link_timeout_s=mission.link_timeout_s)
    sim = None
    try:
        sim = Simulation(world, vehicle, connection=f"udpout:127.0.0.1:{link.port}", camera=True)
        link.attach(sim)
        summary = fly_adapter(link, sim, world, mission, vehicle, camera, log)
        summary["sim_time_s"] = sim.time_s
        return summary
    finally:
        link.close()
        if sim is not None:
            sim.close()
        log.close()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def run_one(spec: dict) -> dict:
    """The per-run function of ``markercli sweep``: a run's spec in, its outcome out (plain dicts).

    spec: {"world": dict, "mission": dict, "vehicle": dict, "camera": dict | None}
    (validated here again: a worker trusts nothing). Returns success,
    final_state, reason, horizontal_error_m, yaw_error_deg, estimate_error_m,
    marker_north_m, marker_east_m, mission_time_s, sim_time_s, frames,
    wall_s (the only entry that is not reproducible).
    """
    t0 = time.perf_counter()
    world = WorldConfig.model_validate(spec["world"])
    mission = MissionConfig.model_validate(spec.get("mission") or {})
    vehicle = VehicleConfig.model_validate(spec.get("vehicle") or {})
    cam = spec.get("camera")
    camera = camera_from_file(CameraFile.model_validate(cam), "study camera") if cam else None
    s = fly_lockstep(world, mission, vehicle, camera)
    tr = s.get("truth") or {}
    found = s.get("marker_id") is not None
    return {
        "success": bool(s["success"]), "final_state": s["final_state"], "reason": s["reason"],
        "horizontal_error_m": tr.get("horizontal_error_m") if found else None,
        "yaw_error_deg": tr.get("yaw_error_deg") if found else None,
        "estimate_error_m": tr.get("estimate_error_m") if found else None,
        "marker_north_m": world.markers[0].north_m if world.markers else None,
        "marker_east_m": world.markers[0].east_m if world.markers else None,
        "mission_time_s": s.get("mission_time_s"), "sim_time_s": s.get("sim_time_s"),
        "frames": s.get("frames"), "wall_s": time.perf_counter() - t0,
    }

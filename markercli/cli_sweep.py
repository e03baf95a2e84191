"""The per-run mission of ``markercli sweep``: fly's mission over the lockstep simulator (CLI side).

Like markercli/cli.py this module wires the simulator into the toolkit (the
core never imports ``sim``, and ``sim`` never imports the mission), so it is
the one other place that imports both; it moves with the sweep command when
the CLI becomes a package. :func:`run_one` is importable by name (process
pools, Ray): plain dict in, plain dict row out.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from markercli.config import CameraFile, MissionConfig, VehicleConfig, WorldConfig, camera_from_file
from markercli.flight_log import FlightLog
from sim.lockstep import LockstepLink, lockstep_vehicle
from sim.runner import Simulation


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
    try:
        with lockstep_vehicle(world, vehicle, mission.link_timeout_s) as (link, sim):
            summary = fly_adapter(link, sim, world, mission, vehicle, camera, log)
            summary["sim_time_s"] = sim.time_s
        return summary
    finally:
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

"""`markercli sweep`: a Monte Carlo study of the mission (markercli.sweep), and its per-run mission.

The core (markercli.sweep) never imports the simulator: this command wires it
in. :func:`run_one` is the per-run function the workers call by name
(process pools, Ray): fly's mission (:func:`fly_adapter`, the one place that
calls markercli.fly's API) over the lockstep simulator (sim.lockstep), plain
dict in, plain dict row out. Heavy libraries load inside the functions.
"""

import os
from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli.cli.app import app, err, out, project_of
from markercli.cli.options import PlainCommand
@app.command("sweep", cls=PlainCommand)
def sweep_command(
    ctx: typer.Context,
    study: Annotated[Path, typer.Argument(help="study.yaml: the base scenario, the parameters to vary, runs, seed.",
                                          dir_okay=False)],
    out_dir: Annotated[Optional[Path], typer.Option("--out", metavar="DIR", help="Output folder (default: ./sweeps/<study name>). "
                                                    "Re-running into it skips the runs already done.",
                                                    file_okay=False)] = None,
    workers: Annotated[Optional[int], typer.Option("--workers", min=1,
                                                   help="Local worker processes (default: the number of cores); "
                                                        "with --ray auto: the CPUs of a runtime it starts.")] = None,
    ray: Annotated[Optional[str], typer.Option("--ray", metavar="auto|ADDRESS",
                                               help="Run on Ray: 'auto' joins or starts a local runtime "
                                                    "(127.0.0.1 only), ADDRESS joins a cluster "
                                                    "(the optional extra: pip install 'markercli[ray]').")] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace tables and pictures in --out that sweep did "
                                                        "not write, or that were edited since.")] = False,
    max_runs: Annotated[Optional[int], typer.Option("--max-runs", min=1,
                                                    help="Fly a study of more runs than the limit "
                                                         "(default limit 100,000: the runs are counted first, "
                                                         "and a bigger study is refused).")] = None,
) -> None:
    """Fly a Monte Carlo study: many seeded lockstep simulator missions; tables and pictures in --out."""
    from markercli.sweep import MAX_RUNS, load_study, run_study
    from sim.config import WorldConfig

    project = project_of(ctx)
    st = load_study(study, WorldConfig)
    if st.count > 1000:  # checking every run takes a moment: say what is coming
        err.print(f"sweep {study}: {st.count:,} runs", markup=False)
    folder = Path(out_dir) if out_dir is not None else project.root / "sweeps" / study.stem
    n = workers if workers is not None else (os.cpu_count() or 1)
    where = f"Ray ({ray})" if ray else f"{n} local worker{'s' if n > 1 else ''}"

    def announce(to_fly: int, before: int) -> None:
        again = f" ({before} done before)" if before else ""
        runs = f"{st.count} run{'' if st.count == 1 else 's'}"
        err.print(f"sweep {study}: {runs}{again}, {to_fly} to fly on {where}; results in {folder}", markup=False)

    from markercli.cli.terminal import sigterm_as_ctrl_c

    with sigterm_as_ctrl_c() as stop:  # `kill`, `timeout`, a batch system: stop as Ctrl-C does, the finished runs saved
        res = run_study(st, folder, run_one, workers=n if (ray is None or workers is not None) else None,
                        ray=ray, console=err.console, announce=announce, force=force,
                        max_runs=max_runs or MAX_RUNS, notice=lambda line: err.print(line, markup=False))
    _print_sweep(res, folder)
    if res.status == "interrupted":
        err.print(f"interrupted by {stop.by}: {len(res.rows)} of {st.count} runs are done and saved; "
                  "run the same command again to fly the rest", markup=False)
        raise typer.Exit(130)


def _print_sweep(res, folder: Path) -> None:
    from rich.table import Table

    s = res.summary
    t = Table(title=f"sweep: {s['runs']} of {s['planned_runs']} runs ({res.skipped} from before)")
    t.add_column("metric")
    t.add_column("value", justify="right")
    rate = f"{s['successes']}/{s['runs']}" + (f" ({100 * s['success_rate']:.0f} %)" if s["runs"] else "")
    t.add_row("success", rate)
    if s["crashed"]:
        t.add_row("crashed runs", str(s["crashed"]))
    for key, unit in (("horizontal_error_m", "m"), ("abs_yaw_error_deg", "deg"), ("mission_time_s", "s")):
        p = s.get(key)
        if p:
            t.add_row(f"{key} p50 / p90 / max", f"{p['p50']:.3f} / {p['p90']:.3f} / {p['max']:.3f} {unit}")
    for state, count in sorted(s["failures_by_final_state"].items()):
        t.add_row(f"ended in {state}", str(count))
    out.print(t)
    out.print(f"results: {folder / 'results.csv'}, {folder / 'results.parquet'}, {folder / 'summary.json'}, "
              f"pictures: {', '.join(p.name for p in res.outputs if p.suffix == '.png')}", markup=False)


# ---------------------------------------------------------------------------
# the per-run mission (called in the workers)
# ---------------------------------------------------------------------------


def fly_adapter(link, sim, world, mission, vehicle, camera, log) -> dict:
    """THE ADAPTER: the one place that calls markercli.fly's API (FlyMission and its helpers).

    link: a sim.lockstep.LockstepLink; sim: its sim.runner.Simulation; world,
    mission, vehicle: WorldConfig, MissionConfig, VehicleConfig; log: a FlightLog.
    Flies `mission` over `link` with the simulation's camera frames, and
    returns fly's summary dict (success, final_state, reason, mission_time_s,
    truth: horizontal_error_m, yaw_error_deg, ...). camera: the calibration
    the detector uses (None: the simulator's own camera model).
    """
    from markercli import fly as flymod
    from markercli import search_altitude, search_scale
    from sim.harness import SimVehicle

    sv = SimVehicle(world, sim)
    model = sv.camera_model()
    cam = camera or model
    cam.check_image_size(model.width, model.height, "the simulator's camera")
    markers = sv.markers()
    frames_src = flymod.CallbackFrames(sv.latest_frame, cam)
    mission, auto = search_altitude.resolve(mission, markers, cam, vehicle)
    det = search_scale.mission_detector(markers, cam, vehicle, mission.altitude_m)
    result = flymod.FlyMission(link, frames_src, det, mission, log, markers=markers, truth=sv.truth(),
                               info={"search_altitude": search_altitude.summary_of(auto, mission)}).run()
    return result.summary


def fly_lockstep(world, mission, vehicle=None, camera=None, log_dir: Path | None = None,
                 picture: bool = True) -> dict:
    """One lockstep mission (WorldConfig, MissionConfig, VehicleConfig, Camera or None); fly's summary
    dict, plus ``sim_time_s`` (simulated seconds flown). log_dir: keep the flight log there
    (None: a temporary folder, deleted); picture: draw its flight.png (a kept log only)."""
    import shutil
    import tempfile

    from markercli.config import VehicleConfig
    from markercli.flight_log import FlightLog
    from sim.lockstep import lockstep_vehicle

    class QuietLog(FlightLog):
        """The flight log without its picture (thrown away, or a sweep run's: most are deleted)."""

        def plot(self, *args, **kwargs) -> None:
            return None

    vehicle = vehicle or VehicleConfig()
    tmp = None
    if log_dir is None:
        tmp = Path(tempfile.mkdtemp(prefix="markercli-sweep-"))
    log = (FlightLog if log_dir is not None and picture else QuietLog)(log_dir or tmp / "flight")
    try:
        tlog = log.tlog_part if log_dir is not None else None
        with lockstep_vehicle(world, vehicle, mission.link_timeout_s, tlog) as (link, sim):
            summary = fly_adapter(link, sim, world, mission, vehicle, camera, log)
            summary["sim_time_s"] = sim.time_s
        return summary
    finally:
        log.close()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _fresh_log_dir(path: str | None) -> Path | None:
    """`path` (--out/failed/.run-N.flying) emptied for a new flight log (a try cut short before leaves
    one), or None if --out is not on this machine (a Ray worker elsewhere): the run then keeps no log."""
    import shutil

    if not path:
        return None
    p = Path(path)
    if not p.parent.parent.is_dir():
        return None
    shutil.rmtree(p, ignore_errors=True)
    try:
        p.parent.mkdir(exist_ok=True)
    except OSError:
        return None
    return p


def run_one(spec: dict) -> dict:
    """The per-run function of ``markercli sweep``: a run's spec in, its outcome out (plain dicts).

    spec: {"world": dict, "mission": dict, "vehicle": dict, "camera": dict | None, "log_dir": str
    (optional: the flight log goes there)} (validated here again: a worker trusts nothing). Returns success,
    final_state, reason, horizontal_error_m, yaw_error_deg, estimate_error_m,
    marker_north_m, marker_east_m, mission_time_s, sim_time_s, frames,
    wall_s (the only entry that is not reproducible).
    """
    import time

    from markercli.config import CameraFile, MissionConfig, VehicleConfig, camera_from_file
    from sim.config import WorldConfig

    t0 = time.perf_counter()
    world = WorldConfig.model_validate(spec["world"])
    mission = MissionConfig.model_validate(spec.get("mission") or {})
    vehicle = VehicleConfig.model_validate(spec.get("vehicle") or {})
    cam = spec.get("camera")
    camera = camera_from_file(CameraFile.model_validate(cam), "study camera") if cam else None
    s = fly_lockstep(world, mission, vehicle, camera, _fresh_log_dir(spec.get("log_dir")),
                     picture=False)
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

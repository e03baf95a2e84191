"""`markercli sim`: the embedded quadcopter as a MAVLink vehicle."""

from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli.cli.app import app, err, out, project_of
from markercli.cli.options import ForceOpt, PlainCommand
from markercli.errors import ConfigError, InputError

#: the ranges `fly` takes too (markercli/cli/fly.py): the same option means the same thing in both
SPEEDUP_RANGE = (0.05, 200.0)
PACKET_LOSS_MAX = 0.9
#: the longest --duration-s, sim seconds: 10 million (116 days; longer: leave it out and stop with Ctrl-C).
#: 1e308 is finite but overflowed the step count to inf (OverflowError)
MAX_DURATION_S = 10_000_000.0

@app.command("sim", cls=PlainCommand)
def sim_command(
    ctx: typer.Context,
    world: Annotated[Optional[Path], typer.Option("--world", help="World file (home, markers, wind, sim: ...). "
                                                  "Default: the project's or ./world.yaml, else the shipped thesis scenario.", dir_okay=False)] = None,
    vehicle: Annotated[Optional[Path], typer.Option("--vehicle", help="Vehicle file (camera mount).",
                                                    dir_okay=False)] = None,
    out_: Annotated[Optional[str], typer.Option("--out", metavar="CONNECTION", help="Send MAVLink to a ground station listening "
                                                "there, like SITL+MAVProxy (default udpout:127.0.0.1:14550).")] = None,
    listen: Annotated[Optional[str], typer.Option("--listen", metavar="CONNECTION", help="Wait for a ground station on this "
                                                  "address instead, e.g. udpin:127.0.0.1:14560.")] = None,
    speedup: Annotated[float, typer.Option("--speedup", min=SPEEDUP_RANGE[0], max=SPEEDUP_RANGE[1],
                                           metavar="FACTOR",
                                           help="Run sim time at FACTOR x wall time, like SITL's --speedup. "
                                           "Default 1, like SITL: a ground station or a person watches it in "
                                           "real time (`fly` defaults to 4: its embedded mission needs no "
                                           "watcher).")] = 1.0,
    packet_loss: Annotated[float, typer.Option("--packet-loss", min=0.0, max=PACKET_LOSS_MAX, metavar="FRACTION",
                                               help="Drop this fraction of datagrams both ways (seeded), to "
                                               "test clients; as in `fly`.")] = 0.0,
    record: Annotated[Optional[Path], typer.Option("--record", help="Save every camera frame (PNG), "
                                                   "frames.csv and camera.yaml into this folder (written in the "
                                                   "background; a frame the disk cannot keep up with is dropped "
                                                   "and counted).", file_okay=False)] = None,
    duration_s: Annotated[Optional[float], typer.Option("--duration-s", help="Stop after this many sim "
                                                        "seconds (default: run until Ctrl-C).")] = None,
    no_camera: Annotated[bool, typer.Option("--no-camera", help="Do not render camera frames.")] = False,
    force: ForceOpt = False,
) -> None:
    """Run the embedded quadcopter simulator: a MAVLink vehicle like ArduCopter SITL."""
    from markercli.cli.options import world_of
    from markercli.config import load_vehicle
    from sim.runner import serve

    project = project_of(ctx)
    if out_ is not None and listen is not None:
        raise InputError("give either --out or --listen, not both")
    if listen is not None and not listen.startswith("udpin:"):
        raise InputError(f"--listen {listen}: expected udpin:HOST:PORT")
    if out_ is not None and not out_.startswith("udpout:"):
        raise InputError(f"--out {out_}: expected udpout:HOST:PORT")
    _check_duration(duration_s)
    world_cfg, world_from = world_of(project, world)
    vpath = project.path_for("vehicle", vehicle)
    if vehicle is not None and not vehicle.exists():
        raise ConfigError(f"{vehicle}: vehicle file not found (from --vehicle)")
    vehicle_cfg = load_vehicle(vpath) if vpath is not None else None
    connection = listen or out_ or "udpout:127.0.0.1:14550"

    def status(es) -> None:
        t = es.truth()
        err.print(f"sim t={t.time_s:7.1f} s  x{es.achieved_speedup:4.1f}  {t.mode:9s} "
                  f"{'ARMED' if t.armed else 'disarmed'}  alt {-t.p_ned_m[2]:5.1f} m")

    from markercli.cli.terminal import sigterm_as_ctrl_c

    with sigterm_as_ctrl_c():  # `kill`, docker stop, systemd: stop like Ctrl-C, with the summary
        es = serve(world_cfg, vehicle_cfg, connection, speedup, packet_loss, not no_camera, record,
                   duration_s, status,
                   on_start=lambda: err.print(f"markercli sim: {connection}, world: {world_from} (Ctrl-C to stop)",
                                           markup=False), record_force=force)
    t = es.truth()
    out.print(f"sim stopped at t={t.time_s:.1f} s; achieved speedup {es.achieved_speedup:.1f}; "
              f"{es.sim.frames_rendered} frame{'' if es.sim.frames_rendered == 1 else 's'}")
    rec = es.sim.recorder
    if rec is not None:
        out.print(f"recorded {rec.saved} frame{'' if rec.saved == 1 else 's'} in {record}", markup=False)
        if rec.dropped:
            err.print(f"warning: {rec.dropped} of {rec.count} frames were dropped: the disk could not keep up "
                      "with the camera at this speedup (try a lower --speedup or camera_rate_hz)", markup=False)


def _check_duration(duration_s: float | None) -> None:
    """InputError unless --duration-s is absent or a positive number of sim seconds in range."""
    if duration_s is None:
        return
    if not duration_s > 0:
        raise InputError(f"--duration-s must be positive, got {duration_s}")
    if duration_s > MAX_DURATION_S:
        raise InputError(f"--duration-s {duration_s:g} is out of range: at most {MAX_DURATION_S:,.0f} s "
                         "(116 days); leave it out to run until Ctrl-C")

"""Simulator speed: real-time factor of the physics alone and with the camera.

The thesis's mission is flown in-process by the lockstep simulator
(sim.runner.Simulation, examples/world.yaml, no MAVLink socket unless a row
says so): boot until the EKF uses GPS, GUIDED take-off to 4 m, the 5-waypoint
8 m square in AUTO (markercli.missions.square_plan), then RTL and land
until disarmed. Rows:

- physics alone (dynamics + autopilot, 240 Hz), no camera;
- with the camera at 10 Hz, for each renderer (fast, tiny);
- fast camera + markercli.detect on every frame (what `fly` adds in-process);
- fast camera + the MAVLink endpoint sending to a UDP port nobody reads.

- the same fast-camera mission with detect and MAVLink out under cProfile, its time grouped
  by job (physics + flight control, render, MAVLink, detect: bench/sim_profile.py);
- "today": the physics-alone and fast-camera rows flown by another revision's code
  (``--baseline``, main by default: ``git archive`` of it into a temporary folder, run
  in a subprocess with its own examples/world.yaml), in the same run.

Real-time factor = simulated seconds / wall seconds for the whole mission.
Per-frame render times come from the mission's own frames (640 x 480,
marker in view or not). The machine is shared (2 cores, other jobs running):
figures are noisy; run it alone for clean numbers.

    .venv/bin/python bench/sim_speed.py [--quick] [--renderers fast,tiny] [--baseline main|none]

Writes bench/results/sim_speed.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from markercli.config import MarkersConfig  # noqa: E402
from sim.config import WorldConfig, load_world  # noqa: E402

RESULTS = ROOT / "bench" / "results"
console = Console(width=150)


def _mission_items(ap, altitude_m: float):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from markercli.mavlink.protocol import MissionItem
    from markercli.missions import square_plan

    wps = square_plan(ap.home_lat_deg, ap.home_lon_deg, altitude_m)
    items = [ap.home_item()]
    for w in wps:
        items.append(MissionItem(mav.MAV_CMD_NAV_WAYPOINT, w.lat_deg, w.lon_deg, altitude_m, seq=len(items)))
    items.append(MissionItem(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0.0, 0.0, 0.0, frame=mav.MAV_FRAME_MISSION,
                             seq=len(items)))
    return items


def fly_mission(world: WorldConfig, camera: bool, detect: bool = False, mavlink: str | None = None,
                progress: Progress | None = None, label: str = "", max_sim_s: float = 400.0) -> dict:
    """Fly the thesis mission in lockstep; wall time, sim time and per-frame timings."""
    from markercli.detect import MarkerDetector
    from sim.runner import Simulation

    render_s: list[float] = []
    detect_s: list[float] = []
    seen = 0
    sim = Simulation(world, connection=mavlink, camera=camera)
    try:
        if camera and sim.camera is None:
            raise RuntimeError("sim.runner made no camera")
        detector = None
        if camera:
            cam = sim.camera
            inner = cam.render

            def timed_render(p, R):
                nonlocal seen
                t0 = time.perf_counter()
                img = inner(p, R)
                render_s.append(time.perf_counter() - t0)
                if detector is not None:
                    t1 = time.perf_counter()
                    roll, pitch = _roll_pitch(R)
                    if detector.detect(img, attitude_rad=(roll, pitch)):
                        seen += 1
                    detect_s.append(time.perf_counter() - t1)
                return img

            cam.render = timed_render
            if detect:
                m = world.markers[0]
                detector = MarkerDetector(MarkersConfig(dictionary=m.dictionary, size_m=m.size_m),
                                          cam.camera_model(), cam.vehicle, tracking=True)
        ap = sim.ap
        task = progress.add_task(label, total=max_sim_s) if progress else None
        wall0, cpu0 = time.perf_counter(), time.process_time()
        phases: dict[str, float] = {}

        def run_until(pred, timeout_s):
            end = sim.time_s + timeout_s
            while sim.time_s < end and not pred():
                sim.step(ap.outer_every * 4)
                if progress:
                    progress.update(task, completed=sim.time_s)
            return pred()

        if not run_until(lambda: ap.ekf_ready and ap.home_set, 120):
            raise RuntimeError("the vehicle never became ready to fly")
        phases["ready_s"] = sim.time_s
        assert ap.set_mode("GUIDED") == 0 and ap.arm() == 0 and ap.takeoff(4.0) == 0, "take-off refused"
        if not run_until(lambda: ap.height_above_home_m() > 3.85, 60):
            raise RuntimeError("take-off did not reach 4 m")
        phases["airborne_s"] = sim.time_s
        ap.set_mission(_mission_items(ap, 4.0))
        assert ap.set_mode("AUTO") == 0 and ap.mission_start() == 0, "AUTO refused"
        if not run_until(lambda: ap.mode.name == "RTL" or ap.mission_done, max_sim_s):
            raise RuntimeError("the square was not flown")
        phases["square_done_s"] = sim.time_s
        if not run_until(lambda: not ap.armed, max_sim_s):
            raise RuntimeError("the vehicle did not land and disarm")
        phases["disarmed_s"] = sim.time_s
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        if progress:
            progress.update(task, completed=max_sim_s)
        t = sim.truth()
        return {
            "sim_s": sim.time_s, "wall_s": wall, "rtf": sim.time_s / wall, "cpu_s": cpu,
            "rtf_cpu": sim.time_s / cpu, "phases": phases,
            "frames": len(render_s), "landed_ne_m": [float(t.p_ned_m[0]), float(t.p_ned_m[1])],
            "render_ms": _stats(render_s), "detect_ms": _stats(detect_s) if detect else None,
            "frames_with_marker": seen if detect else None,
        }
    finally:
        sim.close()


_BASELINE_SCRIPT = """
import json, sys
root = sys.argv[1]
sys.path[:0] = [root, root + "/bench"]
import markercli, sim_speed
from sim.config import load_world
assert markercli.__file__.startswith(root), markercli.__file__
w = load_world(root + "/examples/world.yaml")
if sys.argv[2] == "quick":
    w = w.model_copy(update={"sim": w.sim.model_copy(update={"boot_s": 2.0, "ekf_ready_s": 5.0})})
print("RESULT " + json.dumps(sim_speed.fly_mission(w, camera=sys.argv[3] == "camera")))
"""


def baseline_rows(rev: str, quick: bool) -> list[dict]:
    """The physics-alone and fast-camera rows flown by revision `rev`'s own code (subprocess)."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        arch = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "markercli", "sim", "bench", "examples"],
                              capture_output=True, check=False)
        if arch.returncode != 0:
            return [{"row": f"today ({rev})", "note": f"skipped: git archive {rev} failed"}]
        subprocess.run(["tar", "-x", "-C", tmp], input=arch.stdout, check=True)
        sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev], capture_output=True,
                             text=True).stdout.strip()
        for label, cam in (("physics alone", "none"), ("physics + fast camera 10 Hz", "camera")):
            p = subprocess.run([sys.executable, "-c", _BASELINE_SCRIPT, tmp, "quick" if quick else "full", cam],
                               capture_output=True, text=True, cwd=tmp, env={**os.environ, "PYTHONPATH": tmp})
            line = next((x for x in p.stdout.splitlines() if x.startswith("RESULT ")), None)
            res = json.loads(line[7:]) if line else {"note": f"failed: {p.stderr.strip()[-200:]}"}
            res.setdefault("note", "")
            rows.append({"row": f"today ({rev} {sha}): {label}", "renderer": "fast" if cam == "camera" else None,
                         **res})
    return rows


def profile_rows(world: WorldConfig) -> dict:
    """One fast-camera mission with detect and MAVLink out under cProfile, grouped by job."""
    from sim_profile import profile_call

    res, groups, total, top = profile_call(fly_mission, world.model_copy(update={"renderer": "fast"}), camera=True,
                                           detect=True, mavlink="udpout:127.0.0.1:14999")
    return {"groups_s": groups, "total_s": total, "top": top, "sim_s": res["sim_s"]}


def _roll_pitch(R) -> tuple[float, float]:
    from markercli import frames

    roll, pitch, _ = frames.attitude_from_R_ned_body(R)
    return roll, pitch


def _stats(xs: list[float]) -> dict | None:
    if not xs:
        return None
    ms = sorted(1e3 * x for x in xs)
    return {"mean": statistics.fmean(ms), "median": statistics.median(ms),
            "p95": ms[min(len(ms) - 1, int(0.95 * len(ms)))], "max": ms[-1]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--renderers", default="fast,tiny", help="comma list of renderers to fly with the camera")
    ap.add_argument("--quick", action="store_true", help="shorter boot (5 s) for a quick look")
    ap.add_argument("--world", default=str(ROOT / "examples" / "world.yaml"))
    ap.add_argument("--baseline", default="main", help="git revision flown as 'today' in the same run (none: skip)")
    args = ap.parse_args()
    world = load_world(args.world)
    if args.quick:
        world = world.model_copy(update={"sim": world.sim.model_copy(update={"boot_s": 2.0, "ekf_ready_s": 5.0})})
    renderers = [r for r in args.renderers.split(",") if r]


    load_before = os.getloadavg()
    rows: list[dict] = []
    plan = [("physics alone", dict(camera=False), None)]
    for r in renderers:
        plan.append((f"physics + {r} camera 10 Hz", dict(camera=True), r))
    if "fast" in renderers:
        plan.append(("physics + fast camera + detect", dict(camera=True, detect=True), "fast"))
        plan.append(("physics + fast camera + MAVLink out", dict(camera=True, mavlink="udpout:127.0.0.1:14999"), "fast"))
    with Progress(TextColumn("{task.description:<40}"), BarColumn(), TextColumn("{task.completed:>5.0f} sim s"),
                  TimeElapsedColumn(), console=console) as progress:
        for label, kw, renderer in plan:
            w = world if renderer is None else world.model_copy(update={"renderer": renderer})
            try:
                res = fly_mission(w, progress=progress, label=label, **kw)
                res["note"] = ""
            except ImportError as exc:
                res = {"note": f"skipped: sim core not importable ({exc})"}
            except Exception as exc:  # noqa: BLE001 - a bench row reports what broke and goes on
                res = {"note": f"failed: {type(exc).__name__}: {exc}"}
            rows.append({"row": label, "renderer": renderer, **res})

    if args.baseline != "none":
        console.print(f"flying the baseline ({args.baseline}) in a subprocess ...")
        rows[1:1] = baseline_rows(args.baseline, args.quick)
    console.print("profiling a fast-camera mission with detect and MAVLink out ...")
    sys.path.insert(0, str(ROOT / "bench"))
    prof = profile_rows(world)

    table = Table(title="Simulator speed (whole thesis mission, lockstep, headless)")
    for col in ("row", "sim s", "wall s", "RTF", "CPU s", "RTF (CPU)", "frames", "render ms mean", "p95",
                "detect ms", "note"):
        table.add_column(col, justify="left" if col in ("row", "note") else "right")

    def f(x, fmt):
        return "-" if x is None else format(x, fmt)

    for r in rows:
        rm = r.get("render_ms") or {}
        dm = r.get("detect_ms") or {}
        table.add_row(r["row"], f(r.get("sim_s"), ".1f"), f(r.get("wall_s"), ".1f"), f(r.get("rtf"), ".1f"),
                      f(r.get("cpu_s"), ".1f"), f(r.get("rtf_cpu"), ".1f"), f(r.get("frames"), "d"), f(rm.get("mean"), ".2f"), f(rm.get("p95"), ".2f"),
                      f(dm.get("mean"), ".2f"), r.get("note", ""))
    console.print(table)
    ptable = Table(title="Where the time goes (cProfile, fast camera + detect + MAVLink out, own time by job)")
    for col in ("job", "s", "share"):
        ptable.add_column(col, justify="left" if col == "job" else "right")
    for name, sec in sorted(prof["groups_s"].items(), key=lambda x: -x[1]):
        ptable.add_row(name, f"{sec:.2f}", f"{100 * sec / prof['total_s']:.0f} %")
    console.print(ptable)

    import cv2
    import pybullet

    meta = {"python": platform.python_version(), "opencv": cv2.__version__, "pybullet": pybullet.getAPIVersion(),
            "machine": platform.machine(), "cpus": __import__("os").cpu_count(),
            "camera": f"{world.camera_width}x{world.camera_height} {world.camera_hfov_deg:g} deg {world.camera_rate_hz:g} Hz",
            "physics_hz": world.sim.physics_hz, "quick": args.quick,
            "loadavg_1m_before_after": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
            "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    RESULTS.mkdir(parents=True, exist_ok=True)
    from markercli.fileio import atomic_write_text

    atomic_write_text(RESULTS / "sim_speed.json", json.dumps({"meta": meta, "rows": rows, "profile": prof}, indent=2))
    fast = next((r for r in rows if r["row"] == "physics + fast camera 10 Hz" and r.get("rtf")), None)
    base = next((r for r in rows if r["row"].startswith("today") and "fast camera" in r["row"] and r.get("rtf")), None)
    lines = [
        "# Simulator speed (`bench/sim_speed.py`)", "",
        f"Whole thesis mission in lockstep (sim.runner.Simulation), headless: boot until the EKF uses GPS "
        f"({world.sim.ekf_ready_s:g} s), GUIDED take-off to 4 m, the 5-waypoint 8 m square in AUTO, RTL "
        f"(RTL_ALT {world.sim.rtl_alt_m:g} m), land, disarm. Physics {world.sim.physics_hz:g} Hz; camera {meta['camera']}. "
        f"RTF = sim s / wall s; RTF (CPU) = sim s / CPU s of this process (all its threads), "
        f"less sensitive to other jobs. {meta['cpus']} CPUs shared with other jobs while measured (1-minute load "
        f"average {meta['loadavg_1m_before_after'][0]:g} before, {meta['loadavg_1m_before_after'][1]:g} after): noisy. "
        f"{meta['date_utc']} UTC, OpenCV {meta['opencv']}, PyBullet {meta['pybullet']}.", "",
        "| row | sim s | wall s | RTF | CPU s | RTF (CPU) | frames | render ms mean | render ms p95 | detect ms mean | note |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        rm = r.get("render_ms") or {}
        dm = r.get("detect_ms") or {}
        lines.append(f"| {r['row']} | {f(r.get('sim_s'), '.1f')} | {f(r.get('wall_s'), '.1f')} | "
                     f"{f(r.get('rtf'), '.1f')} | {f(r.get('cpu_s'), '.1f')} | {f(r.get('rtf_cpu'), '.1f')} | "
                     f"{f(r.get('frames'), 'd')} | {f(rm.get('mean'), '.2f')} | "
                     f"{f(rm.get('p95'), '.2f')} | {f(dm.get('mean'), '.2f')} | {r.get('note', '')} |")
    if fast is not None:
        was = f" (today: {base['rtf_cpu']:.1f}x, same run)" if base is not None else ""
        lines += ["", f"Goal (issue 13): the whole mission with the fast camera at >= 20x real time per CPU second: "
                      f"{fast['rtf_cpu']:.1f}x{was}: {'met' if fast['rtf_cpu'] >= 20 else 'NOT met'}; "
                      f"{fast['rtf']:.1f}x wall (the other jobs share the 2 cores). "
                      f"Fast renderer: {fast['render_ms']['mean']:.2f} ms mean, "
                      f"{fast['render_ms']['median']:.2f} ms median per frame (wall)."]
    lines += ["", "Where the time goes: one fast-camera mission with detect and MAVLink out under cProfile "
              f"({prof['total_s']:.1f} profiled s for {prof['sim_s']:.0f} sim s; the profiler inflates Python-heavy "
              "code such as the physics step against C code such as OpenCV). Own time of each function, grouped by the "
              "file it is in; numpy / OpenCV / PyBullet built-ins and markercli.frames helpers are charged to their "
              "callers (bench/sim_profile.py).", "", "| job | s | share |", "|---|---:|---:|"]
    for name, sec in sorted(prof["groups_s"].items(), key=lambda x: -x[1]):
        lines.append(f"| {name} | {sec:.2f} | {100 * sec / prof['total_s']:.0f} % |")
    lines += ["", "Top functions (own time, s): " + "; ".join(f"{n} {t:.2f}" for n, t in prof["top"][:8]) + "."]
    atomic_write_text(RESULTS / "sim_speed.md", "\n".join(lines) + "\n")
    console.print(f"wrote {RESULTS / 'sim_speed.json'} and {RESULTS / 'sim_speed.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

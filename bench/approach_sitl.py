"""True approach accuracy against ArduCopter SITL, under drawn GPS drift and wind, beside the embedded simulator.

Each run draws a world (seeded): the marker's heading, a wind of 0-5 m/s from anywhere with
turbulence of a quarter of it (SITL: SIM_WIND_SPD / SIM_WIND_DIR / SIM_WIND_TURB, SIM_WIND_T 1),
and a GPS drift of 0-2 m in any direction started once the vehicle is airborne (SITL:
SIM_GPS1_GLTCH_X/Y set over MAVLink, so HOME_POSITION does not carry it). It flies the thesis
square with the real `markercli fly --sitl ... --camera-source sim` (the camera rendered from
SITL's SIMSTATE), and measures where the vehicle really ended from SIMSTATE read on a channel of
its own (SITL's serial1), never from the telemetry the vehicle believes.

Beside it, the same worlds in the embedded simulator (`markercli fly`): the same marker and
wind (gusts: the same turbulence figure); its GPS error is its own drifting bias of the drawn
size (a Gauss-Markov drift from boot, 60 s correlation: it has no in-flight step), measured by its truth.

    ARDUPILOT_SITL=... ARDUPILOT_DEFAULTS=... .venv/bin/python bench/approach_sitl.py
        [--runs 20] [--seed 19] [--speedup 8] [--only sitl|sim] [--no-write]

``--only`` flies one of the two sets and keeps the other from an earlier result of the same
runs and seed (SITL and the embedded simulator can then be measured at different times).

Goals (issue 19): 100 % success, true horizontal error p95 <= 0.10 m.
Writes bench/results/approach_sitl.json and .md.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests" / "integration"))

import ardupilot_sitl as ap  # noqa: E402
from approach_realistic import f, stats  # noqa: E402

from markercli.fileio import atomic_write_text  # noqa: E402
from markercli.project_init import example_text  # noqa: E402

GOALS = {"success_rate": 1.0, "h_p95_m": 0.10}
MISSION = {"link_timeout_s": 20.0}


def draw(seed: int) -> dict:
    """The drawn conditions of run `seed`: marker heading, wind, GPS drift (north, east m)."""
    rng = np.random.default_rng(seed)
    wind = float(rng.uniform(0.0, 5.0))
    drift = float(rng.uniform(0.0, 2.0))
    drift_dir = math.radians(float(rng.uniform(0.0, 360.0)))
    return {"seed": seed, "marker_yaw_deg": round(float(rng.uniform(-180.0, 180.0)), 1),
            "wind_mps": round(wind, 2), "wind_from_deg": round(float(rng.uniform(0.0, 360.0)), 1),
            "turbulence": round(wind / 4.0, 2),
            "drift_ne_m": [round(drift * math.cos(drift_dir), 3), round(drift * math.sin(drift_dir), 3)]}


def world_of(d: dict, embedded: bool) -> dict:
    w = yaml.safe_load(example_text("world.yaml"))
    w["markers"][0]["yaw_deg"] = d["marker_yaw_deg"]
    w["seed"] = d["seed"]
    if embedded:
        w["wind"] = {"speed_mps": d["wind_mps"], "from_deg": d["wind_from_deg"], "gust_mps": d["turbulence"]}
        w["gps"] = {**(w.get("gps") or {}), "drift_m": max(math.hypot(*d["drift_ne_m"]), 1e-3), "drift_tau_s": 60.0}
    return w


def _fly_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("markercli")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "markercli.cli"]


def _files(folder: Path, w: dict) -> tuple[Path, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    wp, mp = folder / "world.yaml", folder / "mission.yaml"
    wp.write_text(yaml.safe_dump(w))
    mp.write_text(yaml.safe_dump(MISSION))
    return wp, mp


def _row(d: dict, s: dict, wall_s: float) -> dict:
    tr = s.get("truth") or {}
    return {"seed": d["seed"], "success": bool(s.get("success")), "reason": s.get("reason", "no summary"),
            "horizontal_error_m": tr.get("horizontal_error_m"), "yaw_error_deg": tr.get("yaw_error_deg"),
            "mission_time_s": s.get("mission_time_s"), "wall_s": wall_s}


def run_sitl(d: dict, folder: Path, speedup: float) -> dict:
    """One square against SITL; the errors from the bench's own SIMSTATE channel."""
    w = world_of(d, embedded=False)
    wp, mp = _files(folder, w)
    port, cport = ap.free_udp_port(), ap.free_udp_port()
    params = {"SIM_WIND_SPD": d["wind_mps"], "SIM_WIND_DIR": d["wind_from_deg"], "SIM_WIND_TURB": d["turbulence"],
              "SIM_WIND_T": 1}
    t0 = time.monotonic()
    sitl = ap.Sitl(w, port, params=params, control_port=cport, speedup=speedup)
    ctl = ap.Control(cport)
    try:
        ap.drift_once_airborne(ctl, *d["drift_ne_m"], w["home"]["lat_deg"])
        subprocess.run(_fly_cmd() + ["fly", "--sitl", f"udpin:127.0.0.1:{port}", "--camera-source", "sim",
                                     "--world", str(wp), "--mission", str(mp), "--speedup", str(speedup),
                                     "--log-dir", str(folder / "log")],
                       capture_output=True, text=True, timeout=900, cwd=folder)
        end = ap.true_errors(ctl.truth_since(ctl.time_s - 0.5), w)[-1:]
    finally:
        ctl.close()
        sitl.close()
    sp = folder / "log" / "summary.json"
    row = _row(d, json.loads(sp.read_text()) if sp.exists() else {}, time.monotonic() - t0)
    row["fly_truth_error_m"], row["fly_truth_yaw_deg"] = row["horizontal_error_m"], row["yaw_error_deg"]
    if end:
        row["horizontal_error_m"], row["yaw_error_deg"] = end[0][1], end[0][2]
    return row


def run_embedded(d: dict, folder: Path, speedup: float) -> dict:
    wp, mp = _files(folder, world_of(d, embedded=True))
    t0 = time.monotonic()
    subprocess.run(_fly_cmd() + ["fly", "--world", str(wp), "--mission", str(mp), "--speedup", str(speedup),
                                 "--log-dir", str(folder / "log")], capture_output=True, text=True, timeout=900,
                   cwd=folder)
    sp = folder / "log" / "summary.json"
    return _row(d, json.loads(sp.read_text()) if sp.exists() else {}, time.monotonic() - t0)


COLS = ("vehicle", "runs", "success", "true error median (m)", "p95 (m)", "max (m)", "heading error p95 (deg)",
        "mission median / p95 (s)")


def cells(name: str, s: dict) -> list[str]:
    return [name, str(s["runs"]), f"{s['successes']}/{s['runs']}", f(s["h_median_m"]), f(s["h_p95_m"]),
            f(s["h_max_m"]), f(s["yaw_p95_deg"], 2), f"{f(s['mission_median_s'], 1)} / {f(s['mission_p95_s'], 1)}"]


def markdown(summary: dict, meta: dict) -> str:
    lines = ["# Approach accuracy against ArduCopter SITL (bench/approach_sitl.py)", "",
             f"{meta['runs']} drawn worlds (seed {meta['seed']}): wind 0-5 m/s from anywhere, turbulence a quarter "
             "of it, GPS drift 0-2 m started in flight (SITL: SIM_GPS1_GLTCH_X/Y), the thesis square, "
             "`fly --camera-source sim` rendered from SIMSTATE. True errors from SIMSTATE (SITL) and the "
             "simulator's truth (embedded).", "",
             "| " + " | ".join(COLS) + " |", "|" + "---|" * len(COLS)]
    for name, s in summary.items():
        lines.append("| " + " | ".join(cells(name, s)) + " |")
    lines += ["", f"Goals (issue 19): 100 % success, p95 <= 0.10 m. {meta['platform']}, speedup {meta['speedup']:g}.", ""]
    for name, s in summary.items():
        for fl in s["failures"]:
            lines.append(f"- {name} failure: {fl}")
    return "\n".join(lines) + "\n"


SETS = {"ArduCopter SITL": "sitl", "embedded simulator": "sim"}
RESULT = ROOT / "bench" / "results" / "approach_sitl.json"


def _earlier(meta: dict) -> dict:
    """The per-run rows of the last result, when it flew the same runs and seed."""
    if not RESULT.exists():
        return {}
    old = json.loads(RESULT.read_text())
    same = all(old.get("meta", {}).get(k) == meta[k] for k in ("runs", "seed"))
    return {k: v for k, v in old.get("per_run", {}).items() if v} if same else {}


def main(argv=None) -> int:
    ap_ = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap_.add_argument("--runs", type=int, default=20)
    ap_.add_argument("--seed", type=int, default=19)
    ap_.add_argument("--speedup", type=float, default=8.0)
    ap_.add_argument("--only", choices=("sitl", "sim"), help="fly one set, keep the other from the last result")
    ap_.add_argument("--no-write", action="store_true")
    args = ap_.parse_args(argv)
    if args.only != "sim" and not ap.available():
        print("set ARDUPILOT_SITL and ARDUPILOT_DEFAULTS (or give --only sim)", file=sys.stderr)
        return 2
    con = Console()
    meta = {"runs": args.runs, "seed": args.seed, "speedup": args.speedup, "platform": platform.platform()}
    per_run = _earlier(meta) if args.only else {}
    per_run.update({k: [] for k in SETS if args.only in (None, SETS[k])})
    with tempfile.TemporaryDirectory(prefix="approach_sitl_") as tmp:
        for i in range(args.runs):
            d = draw(args.seed + i)
            if args.only != "sim":
                per_run["ArduCopter SITL"].append({**run_sitl(d, Path(tmp) / f"sitl_{i}", args.speedup), "drawn": d})
            if args.only != "sitl":
                per_run["embedded simulator"].append({**run_embedded(d, Path(tmp) / f"sim_{i}", args.speedup),
                                                      "drawn": d})
            last = {k: v[i] for k, v in per_run.items() if len(v) > i}  # this run's rows (kept ones too)
            con.print(f"run {i + 1}/{args.runs} {d}: " + "; ".join(
                f"{k}: {'ok' if r['success'] else 'FAILED: ' + r['reason']} {f(r['horizontal_error_m'])} m"
                for k, r in last.items()))
    summary = {k: stats(v) for k, v in per_run.items() if v}
    table = Table(title="true approach error, drawn GPS drift and wind")
    for c in COLS:
        table.add_column(c)
    for name, s in summary.items():
        table.add_row(*cells(name, s))
    con.print(table)
    if not args.no_write:
        atomic_write_text(RESULT, json.dumps({"meta": meta, "goals": GOALS, "summary": summary,
                                              "per_run": per_run}, indent=1))
        atomic_write_text(RESULT.with_suffix(".md"), markdown(summary, meta))
    return 0


if __name__ == "__main__":
    sys.exit(main())

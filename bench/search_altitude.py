"""Search altitude: the example's lawnmower search at 4 m beside ``altitude_m: auto``.

20 seeded worlds (issue 24 part 2): the example world (the simulator's 640 x 480,
60 degree camera) with its 0.4 m DICT_6X6_250 marker placed uniformly over the
example mission's lawnmower area (20 m x 20 m around home, 0.5 m inside its
edges), flat on the ground, at a random heading; wind 0 to 2 m/s from a random
direction (gusts a third of that), GPS noise 0 to 0.5 m. Each world is flown
twice by ``fly`` in lockstep (markercli.cli.sweep.fly_lockstep: the same
mission code, the simulator stepped by it, so every run is reproducible): the
example mission.yaml with ``pattern: lawnmower`` at ``altitude_m: 4.0``, and
the same with ``altitude_m: auto``.

Per run: success, the true final horizontal error (simulator truth), the
searched area per minute (summary.json's search.area_per_min_m2: the plan's
footprint strip per metre of track, times the metres flown in SEARCH, per
minute of SEARCH), and whether every marker of 20 px or more was found: on
every frame the mission's detector saw, today's full-resolution search runs
beside it, and each marker the full search finds whose narrowest extent is
20 px or more must be found by the mission's detector too.

Goal (issue 24): auto searches the area at least 2x faster (m^2/min) than 4 m,
with every marker of 20 px or more still found.

    nice .venv/bin/python bench/search_altitude.py [--runs 20] [--seed 0]

Writes bench/results/search_altitude.json and .md.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import sys
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path
from statistics import median

import numpy as np
import yaml
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import markercli.mavlink_link  # noqa: E402,F401  (MAVLink 2 before pymavlink loads)
from markercli import pyramid, search_altitude, search_scale  # noqa: E402
from markercli.detect import MarkerDetector  # noqa: E402
from markercli.fileio import atomic_write_text  # noqa: E402
from markercli.project_init import example_text  # noqa: E402

RESULTS = ROOT / "bench" / "results"
FAST_SIM = {"boot_s": 2.0, "ekf_ready_s": 4.0, "rtl_alt_m": 6.0, "rtl_loiter_s": 1.0}
#: the marker is placed this far inside the lawnmower area's edges
INSIDE_M = 0.5
ALTITUDES = ("4 m", "auto")


def world(seed: int) -> dict:
    """The seeded world: the example's, its marker uniform over the example mission's lawnmower area."""
    rng = np.random.default_rng(seed)
    w = yaml.safe_load(example_text("world.yaml"))
    a = yaml.safe_load(example_text("mission.yaml"))["area"]
    m = w["markers"][0]
    m["north_m"] = float(np.round(rng.uniform(a["north_min_m"] + INSIDE_M, a["north_max_m"] - INSIDE_M), 3))
    m["east_m"] = float(np.round(rng.uniform(a["east_min_m"] + INSIDE_M, a["east_max_m"] - INSIDE_M), 3))
    m["yaw_deg"] = float(np.round(rng.uniform(-180, 180), 2))
    m["on_box_m"] = 0.0
    wind = float(np.round(rng.uniform(0, 2), 2))
    w["wind"] = {"speed_mps": wind, "from_deg": float(np.round(rng.uniform(0, 360), 1)), "gust_mps": round(wind / 3, 2)}
    w["gps_noise_m"] = float(np.round(rng.uniform(0, 0.5), 3))
    w["seed"] = seed
    w["sim"] = dict(FAST_SIM)
    return w


def mission(altitude: str) -> dict:
    m = yaml.safe_load(example_text("mission.yaml"))
    m["pattern"] = "lawnmower"
    m["altitude_m"] = 4.0 if altitude == "4 m" else "auto"
    return m


def fly_one(seed: int, altitude: str) -> dict:
    """One lockstep flight with the full search beside the mission's detector on every frame."""
    from markercli.cli.sweep import fly_lockstep
    from markercli.config import MissionConfig, VehicleConfig
    from sim.config import WorldConfig

    st = {"frames": 0, "markers_20px": 0, "found_20px": 0}
    made = search_scale.mission_detector

    def beside(markers, camera, vehicle, altitude_m):
        det, full = made(markers, camera, vehicle, altitude_m), MarkerDetector(markers, camera, vehicle)
        reduced = det.find

        def find(img):
            a, b = full.find(img), reduced(img)
            st["frames"] += 1
            agree = pyramid.agreement(a, b, search_altitude.GUARANTEED_SIDE_PX)
            st["markers_20px"] += len(agree)
            st["found_20px"] += sum(d is not None for d in agree)
            return b
        det.find = find
        return det

    search_scale.mission_detector = beside
    t0 = time.perf_counter()
    try:
        with redirect_stdout(io.StringIO()), redirect_stderr(io.StringIO()):
            s = fly_lockstep(WorldConfig.model_validate(world(seed)), MissionConfig.model_validate(mission(altitude)),
                             VehicleConfig())
    finally:
        search_scale.mission_detector = made
    tr, se = s.get("truth") or {}, s.get("search") or {}
    return {"seed": seed, "altitude": altitude, "altitude_m": se.get("altitude_m"), "success": bool(s["success"]),
            "reason": s["reason"], "horizontal_error_m": tr.get("horizontal_error_m"),
            "area_per_min_m2": se.get("area_per_min_m2"), "searched_area_m2": se.get("searched_area_m2"),
            "search_time_s": se.get("time_s"), "plan_area_m2": se.get("plan_area_m2"),
            "strip_width_m": se.get("strip_width_m"), "mission_time_s": s.get("mission_time_s"),
            "search_altitude": s.get("search_altitude"), **st, "all_20px_found": st["found_20px"] == st["markers_20px"],
            "wall_s": round(time.perf_counter() - t0, 1)}


def aggregate(rows: list[dict]) -> list[dict]:
    out = []
    for alt in ALTITUDES:
        rs = [r for r in rows if r["altitude"] == alt]
        ok = [r for r in rs if r["success"]]
        err = [r["horizontal_error_m"] for r in ok if r["horizontal_error_m"] is not None]
        rate = [r["area_per_min_m2"] for r in rs if r["area_per_min_m2"] is not None]
        out.append({"altitude": alt, "altitude_m": rs[0]["altitude_m"] if rs else None, "runs": len(rs),
                    "succeeded": len(ok), "within_0_10_m": sum(e <= 0.10 for e in err),
                    "error_median_m": median(err) if err else None, "error_max_m": max(err) if err else None,
                    "area_per_min_m2_median": median(rate) if rate else None,
                    "search_time_s_median": median([r["search_time_s"] for r in rs if r["search_time_s"] is not None] or [0]),
                    "markers_20px": sum(r["markers_20px"] for r in rs), "found_20px": sum(r["found_20px"] for r in rs),
                    "runs_all_20px_found": sum(r["all_20px_found"] for r in rs)})
    return out


def _f(x, fmt="{:.3f}") -> str:
    return "-" if x is None else fmt.format(x)


def tables(rows: list[dict], agg: list[dict]) -> list[str]:
    md = ["| altitude | runs | success | true error median / max | within 0.10 m | searched m^2/min (median) | "
          "search time median | markers >= 20 px found (frames) | runs with every one found |",
          "|---|---|---|---|---|---|---|---|---|"]
    for a in agg:
        md.append(f"| {a['altitude']} ({_f(a['altitude_m'], '{:g}')} m) | {a['runs']} | {a['succeeded']}/{a['runs']} | "
                  f"{_f(a['error_median_m'])} / {_f(a['error_max_m'])} m | {a['within_0_10_m']} | "
                  f"{_f(a['area_per_min_m2_median'], '{:.1f}')} | {_f(a['search_time_s_median'], '{:.1f}')} s | "
                  f"{a['found_20px']}/{a['markers_20px']} | {a['runs_all_20px_found']}/{a['runs']} |")
    md += ["", "| seed | marker N, E | altitude | success | true error | searched m^2/min | search time | "
               ">= 20 px found | reason |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        w = world(r["seed"])["markers"][0]
        md.append(f"| {r['seed']} | {w['north_m']:.1f}, {w['east_m']:.1f} | {_f(r['altitude_m'], '{:g}')} m | "
                  f"{'yes' if r['success'] else 'no'} | {_f(r['horizontal_error_m'])} m | "
                  f"{_f(r['area_per_min_m2'], '{:.1f}')} | {_f(r['search_time_s'], '{:.1f}')} s | "
                  f"{r['found_20px']}/{r['markers_20px']} | {r['reason'][:90]} |")
    return md


def goal(agg: list[dict]) -> str:
    by = {a["altitude"]: a for a in agg}
    r4, ra = by["4 m"]["area_per_min_m2_median"], by["auto"]["area_per_min_m2_median"]
    ratio = ra / r4 if r4 and ra else None
    found = all(a["found_20px"] == a["markers_20px"] for a in agg)
    met = ratio is not None and ratio >= 2.0 and found
    return (f"Goal (issue 24 part 2): auto searches at least 2x the m^2/min of 4 m with every marker of 20 px or more "
            f"found: {_f(ratio, '{:.2f}')}x ({_f(ra, '{:.1f}')} vs {_f(r4, '{:.1f}')} m^2/min, medians), "
            f"{'every' if found else 'NOT every'} marker of 20 px or more found: {'met' if met else 'NOT met'}.")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    args = ap.parse_args()
    import cv2

    cv2.setNumThreads(1)
    np.random.seed(args.seed)  # nothing should draw from the global generators; seeded all the same
    import random

    random.seed(args.seed)
    con = Console()
    load0 = os.getloadavg()[0]
    rows = []
    t0 = time.perf_counter()
    for seed in range(args.seed, args.seed + args.runs):
        for alt in ALTITUDES:
            r = fly_one(seed, alt)
            rows.append(r)
            con.print(f"seed {seed} {alt}: {'ok' if r['success'] else 'FAILED'} at {r['altitude_m']} m, "
                      f"error {_f(r['horizontal_error_m'])} m, {_f(r['area_per_min_m2'], '{:.1f}')} m^2/min, "
                      f"20 px {r['found_20px']}/{r['markers_20px']} ({r['wall_s']:.0f} s)", markup=False)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    agg = aggregate(rows)
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    auto = next((r["search_altitude"] for r in rows if r["altitude"] == "auto"), None) or {}
    head = ["# Search altitude (`bench/search_altitude.py`)", "",
            f"{when}, Python {platform.python_version()}, 2 shared CPUs (1-minute load {load0:.2f} -> {load1:.2f}), "
            f"{wall / 60:.1f} min. {args.runs} seeded worlds (seeds {args.seed}-{args.seed + args.runs - 1}): the example "
            "world's 0.4 m marker uniform over the example mission's 20 m x 20 m lawnmower area, wind 0-2 m/s, GPS "
            "noise 0-0.5 m; each flown by `fly` in lockstep at 4 m and with `altitude_m: auto`.", "",
            f"auto: {auto.get('why', '-')}.", ""]
    md = head + tables(rows, agg) + ["", goal(agg), ""]
    t = Table(title="search altitude")
    for c in ("altitude", "success", "error median / max", "m^2/min", ">= 20 px found", "runs all found"):
        t.add_column(c)
    for a in agg:
        t.add_row(f"{a['altitude']} ({_f(a['altitude_m'], '{:g}')} m)", f"{a['succeeded']}/{a['runs']}",
                  f"{_f(a['error_median_m'])} / {_f(a['error_max_m'])} m", _f(a["area_per_min_m2_median"], "{:.1f}"),
                  f"{a['found_20px']}/{a['markers_20px']}", f"{a['runs_all_20px_found']}/{a['runs']}")
    con.print(t)
    con.print(goal(agg), markup=False)
    RESULTS.mkdir(parents=True, exist_ok=True)
    meta = {"when": when, "python": platform.python_version(), "runs": args.runs, "first_seed": args.seed,
            "wall_s": wall, "load_before": load0, "load_after": load1}
    atomic_write_text(RESULTS / "search_altitude.json",
                      json.dumps({"meta": meta, "summary": agg, "runs": rows}, indent=1) + "\n")
    atomic_write_text(RESULTS / "search_altitude.md", "\n".join(md))
    con.print(f"wrote {RESULTS / 'search_altitude.json'} and .md")


if __name__ == "__main__":
    main()

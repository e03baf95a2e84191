"""Approach accuracy of `markercli fly` under realistic conditions, beside today's bench, in one run.

Every run is one full `markercli fly` (the real command, MAVLink over 127.0.0.1) in a seeded
world; the marker's place and heading are those of bench/approach_accuracy.py for the same
seed. Condition sets, all measured in this one run:

- **today**: bench/approach_accuracy.py's worlds (wind 0-3 m/s, gusts a third of it, the
  older GPS error `gps_noise_m` 0-1 m, no camera latency);
- **realistic** (issue 13): a u-blox M8/M9-like receiver (bias 0.3-1.0 m, 60 s correlation,
  jitter 0.03-0.10 m per fix, 5 Hz fixes 100 ms old; see examples/world.yaml), wind 0-5 m/s
  from anywhere with Dryden-like gusts of a third of it, camera latency 50-100 ms;
- **before (main REF)**: the same realistic worlds flown by the code of an earlier commit
  (`--before`, default 89e8284: main before issue 13 part 3), exported with `git archive` to a
  temporary folder and run there as a subprocess, in this same run;
- **where the error comes from**: the first `--subset` realistic worlds again with one source
  switched off (no GPS error / no wind / no camera latency) and with all three off (what is
  left: control settling and the camera's pose noise).

Per run: success, the true final horizontal and yaw errors (simulator truth), the offset the
camera measured in the frames that showed convergence, the mission time, the wall time.

Goals (issue 13, realistic set): 100 % success, horizontal error median <= 0.05 m and
p95 <= 0.10 m, |yaw error| p95 <= 2 deg.

    .venv/bin/python bench/approach_realistic.py [--runs 100] [--today-runs 30] [--subset 30] [--speedup 20]
        [--before 89e8284] [--before-runs 100] [--no-write]

Writes bench/results/approach_realistic.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import approach_accuracy as today  # noqa: E402

from markercli.fileio import atomic_write_text  # noqa: E402

GOALS = {"success_rate": 1.0, "h_median_m": 0.05, "h_p95_m": 0.10, "yaw_p95_deg": 2.0}
NO_GPS = {"drift_m": 0.0, "noise_m": 0.0}


def realistic(seed: int) -> dict:
    """The seeded realistic world: today's marker placement, u-blox GPS, wind 0-5 m/s, latency."""
    w = today.scenario(seed)
    w.pop("gps_noise_m", None)
    rng = np.random.default_rng([seed, 13])
    wind = float(np.round(rng.uniform(0.0, 5.0), 2))
    w["wind"] = {"speed_mps": wind, "from_deg": float(np.round(rng.uniform(0, 360), 1)),
                 "gust_mps": round(wind / 3.0, 2)}
    w["gps"] = {"drift_m": float(np.round(rng.uniform(0.3, 1.0), 3)), "drift_tau_s": 60.0,
                "noise_m": float(np.round(rng.uniform(0.03, 0.10), 3)), "rate_hz": 5.0, "lag_s": 0.1,
                "h_acc_m": 0.8}
    w["camera_latency_s"] = float(np.round(rng.uniform(0.05, 0.10), 3))
    return w


def variant(name: str):
    """World builders of the condition sets: seed -> world dict."""
    def build(seed: int) -> dict:
        if name == "today":
            return today.scenario(seed)
        w = realistic(seed)
        if name in ("no GPS error", "none of the three"):
            w["gps"].update(NO_GPS)
        if name in ("no wind", "none of the three"):
            w["wind"] = {"speed_mps": 0.0, "from_deg": 0.0, "gust_mps": 0.0}
        if name in ("no camera latency", "none of the three"):
            w["camera_latency_s"] = 0.0
        return w
    return build


def fly_before(ref: str, runs: int, seed: int, speedup: float, log) -> list[dict]:
    """The realistic worlds seed .. seed+runs-1 flown by the code of commit `ref`: its tree is
    exported (git archive, nothing in the repository changes) and its own bench flies them in a
    subprocess; returns its per-run rows."""
    with tempfile.TemporaryDirectory() as tmp:
        arch = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", ref],
                              check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=arch, check=True)
        env = dict(os.environ, PYTHONPATH=tmp)
        cmd = [sys.executable, str(Path(tmp) / "bench" / "approach_realistic.py"), "--runs", str(runs),
               "--today-runs", "0", "--subset", "0", "--seed", str(seed), "--speedup", str(speedup)]
        p = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, check=False)
        for line in p.stdout.splitlines():
            if " seed " in line and ("ok" in line or "FAIL" in line):
                log(f"before ({ref}) {line.strip()}")
        if p.returncode != 0:
            raise RuntimeError(f"the bench of {ref} failed: {p.stderr[-2000:]}")
        res = json.loads((Path(tmp) / "bench" / "results" / "approach_realistic.json").read_text())
        return res["per_run"]["realistic"]


def fly(build, seed: int, speedup: float, folder: Path) -> dict:
    """One `markercli fly` in the world build(seed); the row of approach_accuracy.run_one plus
    the camera's final measured offset."""
    w = build(seed)
    orig = today.scenario
    today.scenario = lambda s: w       # run_one writes and flies scenario(seed)
    try:
        row = today.run_one(seed, speedup, folder)
    finally:
        today.scenario = orig
    row["world"] = {k: w.get(k) for k in ("wind", "gps", "gps_noise_m", "camera_latency_s")}
    sp = folder / f"flight_{seed}" / "summary.json"
    if sp.exists():
        s = json.loads(sp.read_text())
        row["measured_offset_m"] = (s.get("final_offset") or {}).get("horizontal_m")
    ep = folder / f"flight_{seed}" / "events.jsonl"
    if ep.exists():
        ev = [json.loads(x) for x in ep.read_text().splitlines() if x.strip()]
        row["second_search_pass"] = any("second_pass" in e for e in ev)
        fin = [e for e in ev if e.get("state") == "DESCEND" and "converged" in e]
        if fin:
            row["final_centring_s"] = fin[-1].get("centring_s")
            row["final_goal_m"] = fin[-1].get("goal_m")
    return row


def stats(rows: list[dict]) -> dict:
    ok = [r for r in rows if r.get("success")]
    h = [r["horizontal_error_m"] for r in ok if r.get("horizontal_error_m") is not None]
    y = [abs(r["yaw_error_deg"]) for r in ok if r.get("yaw_error_deg") is not None]
    m = [r["measured_offset_m"] for r in ok if r.get("measured_offset_m") is not None]
    mt = [r["mission_time_s"] for r in ok if r.get("mission_time_s") is not None]

    def pct(xs, q):
        return float(np.percentile(xs, q)) if xs else None

    return {"runs": len(rows), "successes": len(ok), "success_rate": len(ok) / max(len(rows), 1),
            "h_median_m": pct(h, 50), "h_p95_m": pct(h, 95), "h_max_m": max(h) if h else None,
            "yaw_median_deg": pct(y, 50), "yaw_p95_deg": pct(y, 95), "yaw_max_deg": max(y) if y else None,
            "measured_median_m": pct(m, 50), "measured_p95_m": pct(m, 95),
            "mission_median_s": pct(mt, 50), "mission_p95_s": pct(mt, 95),
            "wall_total_s": sum(r["wall_s"] for r in rows),
            "second_search_passes": (sum(bool(r.get("second_search_pass")) for r in rows)
                                     if any("second_search_pass" in r for r in rows) else None),
            "failures": [f"seed {r['seed']}: {r.get('reason', '')}" for r in rows if not r.get("success")]}


def goals_met(s: dict) -> dict:
    def le(k):
        return s[k] is not None and s[k] <= GOALS[k]
    return {"success_100": s["success_rate"] >= 1.0, "h_median_le_0.05": le("h_median_m"),
            "h_p95_le_0.10": le("h_p95_m"), "yaw_p95_le_2": le("yaw_p95_deg")}


def f(v, nd=3):
    return "-" if v is None else f"{v:.{nd}f}"


COLS = ("set", "runs", "success", "h median (m)", "h p95 (m)", "h max (m)", "|yaw| p95 (deg)",
        "camera-measured median / p95 (m)", "mission median / p95 (s)", "2nd search passes")


def row_cells(name: str, s: dict) -> list[str]:
    return [name, str(s["runs"]), f"{s['successes']}/{s['runs']}", f(s["h_median_m"]), f(s["h_p95_m"]),
            f(s["h_max_m"]), f(s["yaw_p95_deg"], 2), f"{f(s['measured_median_m'])} / {f(s['measured_p95_m'])}",
            f"{f(s['mission_median_s'], 1)} / {f(s.get('mission_p95_s'), 1)}",
            "-" if s.get("second_search_passes") is None else str(s["second_search_passes"])]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100, help="realistic missions")
    ap.add_argument("--today-runs", type=int, default=30, help="missions in today's conditions")
    ap.add_argument("--subset", type=int, default=30, help="realistic worlds re-flown per switched-off source")
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--keep", type=Path, default=None, help="keep the flights' logs in this folder")
    ap.add_argument("--before", default="89e8284", help="commit whose code re-flies the realistic worlds")
    ap.add_argument("--before-runs", type=int, default=None, help="realistic worlds it flies (default --runs; 0: none)")
    ap.add_argument("--no-write", action="store_true", help="do not write bench/results (trials)")
    args = ap.parse_args(argv)
    con = Console(width=150)
    plan = [("today", args.today_runs), ("realistic", args.runs)]
    plan += [(n, min(args.subset, args.runs)) for n in ("no GPS error", "no wind",
                                                        "no camera latency", "none of the three")]
    load0 = os.getloadavg()[0]
    results: dict[str, list[dict]] = {}
    n_before = args.runs if args.before_runs is None else args.before_runs
    before_name = f"before (main {args.before})"
    if n_before > 0:
        con.print(f"flying {n_before} realistic worlds with the code of {args.before} ...")
        results[before_name] = fly_before(args.before, n_before, args.seed, args.speedup, con.print)
    with tempfile.TemporaryDirectory() as tmp, Progress(console=con) as prog:
        task = prog.add_task("flights", total=sum(n for _, n in plan))
        for name, n in plan:
            build = variant(name)
            rows = results[name] = []
            folder = (args.keep or Path(tmp)) / name.replace(" ", "_")
            folder.mkdir(parents=True, exist_ok=True)
            for k in range(n):
                r = fly(build, args.seed + k, args.speedup, folder)
                rows.append(r)
                prog.console.print(f"{name:<18} seed {r['seed']:3d}: {'ok ' if r.get('success') else 'FAIL'} "
                                   f"h {r.get('horizontal_error_m') or float('nan'):.3f} m "
                                   f"yaw {r.get('yaw_error_deg') or float('nan'):+.2f} deg wall {r['wall_s']:.1f} s "
                                   f"{'' if r.get('success') else r.get('reason', '')}")
                prog.advance(task)
    order = ["today", before_name, "realistic"]  # the before/after pair side by side
    results = {k: results[k] for k in order if k in results} | results
    summary = {name: stats(rows) for name, rows in results.items()}
    table = Table(title="markercli fly approach: today's bench beside realistic conditions (one run)")
    for c in COLS:
        table.add_column(c, justify="left" if c == "set" else "right")
    for name, s in summary.items():
        table.add_row(*row_cells(name, s))
    con.print(table)
    met = goals_met(summary["realistic"])
    con.print(f"goals (realistic): {met}")
    meta = {"python": platform.python_version(), "cpus": os.cpu_count(), "speedup": args.speedup,
            "before": args.before,
            "loadavg_1m_before_after": [round(load0, 2), round(os.getloadavg()[0], 2)],
            "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    if args.no_write:
        return 0
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "approach_realistic.json", json.dumps(
        {"meta": meta, "goals": GOALS, "goals_met": met, "summary": summary, "per_run": results},
        indent=2, default=float) + "\n")
    atomic_write_text(out / "approach_realistic.md", markdown(summary, met, meta))
    con.print(f"wrote {out / 'approach_realistic.json'} and .md")
    return 0


def markdown(summary: dict, met: dict, meta: dict) -> str:
    md = ["# approach_realistic (`bench/approach_realistic.py`)", "",
          "`markercli fly` in the embedded simulator, every set measured in the same run "
          f"({meta['date_utc']} UTC, speed-up x{meta['speedup']:g}, {meta['cpus']} shared CPUs, load "
          f"{meta['loadavg_1m_before_after'][0]:g} -> {meta['loadavg_1m_before_after'][1]:g}). "
          "**today**: bench/approach_accuracy.py's worlds (wind 0-3 m/s, older GPS error 0-1 m, no latency). "
          "**realistic**: u-blox M8/M9-like GPS (bias 0.3-1.0 m over 60 s, jitter 0.03-0.10 m, 5 Hz, 100 ms lag), "
          "wind 0-5 m/s with Dryden-like gusts, camera latency 50-100 ms. The last four rows re-fly the first "
          "realistic worlds with one error source (or all three) switched off. "
          f"**before (main {meta.get('before')})**: the realistic worlds flown by that commit's code (exported with "
          "`git archive`, run as a subprocess in this same run): the approach before issue 13 part 3.", "",
          "| " + " | ".join(COLS) + " |", "|" + "---|" * len(COLS)]
    for name, s in summary.items():
        md.append("| " + " | ".join(row_cells(name, s)) + " |")
    md += ["", f"Goals (realistic set): 100 % success {'met' if met['success_100'] else 'NOT met'}; "
           f"median <= 0.05 m {'met' if met['h_median_le_0.05'] else 'NOT met'}; "
           f"p95 <= 0.10 m {'met' if met['h_p95_le_0.10'] else 'NOT met'}; "
           f"|yaw| p95 <= 2 deg {'met' if met['yaw_p95_le_2'] else 'NOT met'}.", "",
           "\"camera-measured\" is the horizontal offset the camera saw in the frames that ended the approach "
           "(what fly knows); the true error is taken from the simulator when fly finishes. \"2nd search passes\": "
           "missions whose first search pass ended without the marker.", "",
           "What changed since main (markercli/mission_controller.py, markercli/missions.py):", "",
           "- search: when the planned pass ends without the marker, a second pass flies the tracks shifted to "
           "both sides by the GPS error budget (GPS_RAW_INT h_acc, at least 0.5 m; 1 m when unknown; capped at "
           "half the line spacing) before returning to launch;",
           "- final centring (DESCEND): aims at 0.4 x tolerance_m (0.04 m) for 20 s, then the goal rises evenly "
           "to tolerance_m, reached 20 s before the state's timeout (descend_s 60); APPROACH_VISUAL (before the "
           "yaw turn) takes tolerance_m;",
           "- convergence: the median offset of 4 fresh frames within the goal, and so the offset they predict "
           "0.3 s on from their motion in the image (the EKF's velocity follows the GPS drift, the camera does "
           "not); in the last 20 s before the timeout the older rule (3 frames, telemetry still) accepts "
           "tolerance_m.", "",
           "The price is mission time: the median and p95 mission times of the before and realistic rows.", ""]
    for name, s in summary.items():
        if s["failures"]:
            md += [f"Failed runs ({name}):", ""] + [f"- {x}" for x in s["failures"]] + [""]
    return "\n".join(md)


if __name__ == "__main__":
    sys.exit(main())

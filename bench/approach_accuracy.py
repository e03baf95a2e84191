"""Approach accuracy of `markercli fly` in the embedded simulator.

Each run is one full `markercli fly` (the real command, over MAVLink on
127.0.0.1) in a seeded world: the thesis scenario with the marker at a random
place in the area the search square sweeps (uniform over the points of
+-5.5 m within 1.2 m of the flown path: the camera footprint at 4 m, less the
marker's own size) and a random heading, wind 0 to 3 m/s from a random direction (gusts a third of
that), and GPS noise 0 to 1 m. Records success, the true final horizontal
and yaw errors (simulator truth), the mission time (vehicle s) and the wall
time of each run.

The worlds are seeded, but the simulator runs in real time (x speed-up) beside
the flying process, so two runs of the bench differ a little (thread timing).

Targets (issue 6): every run succeeds, median horizontal error <= 0.10 m,
yaw error <= 3 degrees.

    /work/venv/bin/python bench/approach_accuracy.py [--runs 30] [--speedup 20] [--seed 0]

Writes bench/results/approach_accuracy.json and .md.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import platform
import sys
import tempfile
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import yaml
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import markercli.mavlink_link  # noqa: E402,F401  (MAVLink 2 before pymavlink loads)
from markercli.cli import main  # noqa: E402
from markercli.project_init import example_text  # noqa: E402

FAST_SIM = {"boot_s": 2.0, "ekf_ready_s": 4.0, "rtl_alt_m": 6.0, "rtl_loiter_s": 1.0}


#: the path the square search flies (north, east): take-off at home, then WP1..WP5
PATH_NE = np.array([[0, 0], [4, 4], [-4, 4], [-4, -4], [4, -4], [4, 4]], dtype=float)
#: the camera sees 1.73 m either side of its track at 4 m (the short side of the 60 deg,
#: 640 x 480 footprint); a 0.4 m marker with its quiet zone must fit inside: 1.2 m
SWEPT_HALF_WIDTH_M = 1.2


def distance_to_path(p: np.ndarray) -> float:
    best = math.inf
    for a, b in zip(PATH_NE[:-1], PATH_NE[1:]):
        ab = b - a
        t = float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(p - (a + t * ab))))
    return best


def scenario(seed: int) -> dict:
    """The seeded world: the marker uniform over the part of +-5.5 m that the search sweeps."""
    rng = np.random.default_rng(seed)
    w = yaml.safe_load(example_text("world.yaml"))
    m = w["markers"][0]
    while True:
        p = rng.uniform(-5.5, 5.5, 2)
        if distance_to_path(p) <= SWEPT_HALF_WIDTH_M:
            break
    m["north_m"] = float(np.round(p[0], 3))
    m["east_m"] = float(np.round(p[1], 3))
    m["yaw_deg"] = float(np.round(rng.uniform(-180, 180), 2))
    wind = float(np.round(rng.uniform(0, 3), 2))
    w["wind"] = {"speed_mps": wind, "from_deg": float(np.round(rng.uniform(0, 360), 1)), "gust_mps": round(wind / 3, 2)}
    w["gps_noise_m"] = float(np.round(rng.uniform(0, 1.0), 3))
    w["seed"] = seed
    w["sim"] = dict(FAST_SIM)
    return w


def run_one(seed: int, speedup: float, folder: Path) -> dict:
    w = scenario(seed)
    wp = folder / f"world_{seed}.yaml"
    wp.write_text(yaml.safe_dump(w))
    log = folder / f"flight_{seed}"
    t0 = time.monotonic()
    buf, ebuf = io.StringIO(), io.StringIO()
    with redirect_stdout(buf), redirect_stderr(ebuf):
        rc = main(["fly", "--world", str(wp), "--log-dir", str(log), "--speedup", str(speedup)])
    wall = time.monotonic() - t0
    row = {"seed": seed, "rc": rc, "wall_s": wall, "marker": w["markers"][0], "wind": w["wind"],
           "gps_noise_m": w.get("gps_noise_m")}
    sp = log / "summary.json"
    if sp.exists():
        s = json.loads(sp.read_text())
        tr = s.get("truth") or {}
        row.update(success=bool(s["success"]), reason=s["reason"], mission_time_s=s.get("mission_time_s"),
                   horizontal_error_m=tr.get("horizontal_error_m"), yaw_error_deg=tr.get("yaw_error_deg"),
                   estimate_error_m=tr.get("estimate_error_m"), final_state=s["final_state"])
    else:
        row.update(success=False, reason=(buf.getvalue() + ebuf.getvalue()).strip()[-300:])
    return row


def pct(xs, q):
    return float(np.percentile(xs, q)) if xs else None


def main_(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--keep", type=Path, default=None, help="keep the flights' logs in this folder")
    args = ap.parse_args(argv)
    con = Console()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        with Progress(console=con) as prog:
            task = prog.add_task("flights", total=args.runs)
            for k in range(args.runs):
                rows.append(run_one(args.seed + k, args.speedup, folder))
                r = rows[-1]
                prog.console.print(f"seed {r['seed']}: {'ok ' if r['success'] else 'FAIL'} "
                                   f"h {r.get('horizontal_error_m') or float('nan'):.3f} m "
                                   f"yaw {r.get('yaw_error_deg') or float('nan'):+.2f} deg "
                                   f"wall {r['wall_s']:.1f} s  {'' if r['success'] else r.get('reason', '')}")
                prog.advance(task)
    ok = [r for r in rows if r["success"]]
    h = [r["horizontal_error_m"] for r in ok if r.get("horizontal_error_m") is not None]
    y = [abs(r["yaw_error_deg"]) for r in ok if r.get("yaw_error_deg") is not None]
    mt = [r["mission_time_s"] for r in ok if r.get("mission_time_s") is not None]
    wall = [r["wall_s"] for r in rows]
    res = {
        "runs": len(rows), "successes": len(ok), "success_rate": len(ok) / max(len(rows), 1),
        "horizontal_error_m": {"median": pct(h, 50), "p95": pct(h, 95), "max": max(h) if h else None},
        "yaw_error_deg": {"median": pct(y, 50), "p95": pct(y, 95), "max": max(y) if y else None},
        "mission_time_s": {"median": pct(mt, 50), "p95": pct(mt, 95)},
        "wall_time_s": {"median": pct(wall, 50), "p95": pct(wall, 95), "total": sum(wall)},
        "speedup_requested": args.speedup,
        "targets": {"all_succeed": len(ok) == len(rows), "median_horizontal_le_0.10": (pct(h, 50) or 9) <= 0.10,
                    "yaw_le_3deg": (max(y) if y else 99) <= 3.0},
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "note": "2 shared cores, other work running: wall times are noisy"},
        "per_run": rows,
    }
    t = Table(title=f"markercli fly approach accuracy ({len(rows)} seeded runs)")
    t.add_column("metric")
    t.add_column("value", justify="right")

    def f(v, nd=3):
        return "-" if v is None else f"{v:.{nd}f}"

    t.add_row("success rate", f"{len(ok)}/{len(rows)}")
    t.add_row("horizontal error median / p95 / max (m)",
              f"{f(res['horizontal_error_m']['median'])} / {f(res['horizontal_error_m']['p95'])} / {f(res['horizontal_error_m']['max'])}")
    t.add_row("|yaw error| median / p95 / max (deg)",
              f"{f(res['yaw_error_deg']['median'], 2)} / {f(res['yaw_error_deg']['p95'], 2)} / {f(res['yaw_error_deg']['max'], 2)}")
    t.add_row("mission time median / p95 (vehicle s)", f"{f(res['mission_time_s']['median'], 1)} / {f(res['mission_time_s']['p95'], 1)}")
    t.add_row("wall time median / p95 / total (s)",
              f"{f(res['wall_time_s']['median'], 1)} / {f(res['wall_time_s']['p95'], 1)} / {f(res['wall_time_s']['total'], 0)}")
    con.print(t)
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "approach_accuracy.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    md = ["# approach_accuracy", "", f"{len(rows)} seeded runs of `markercli fly` in the embedded simulator "
          f"(marker uniform over the swept search area, random heading, wind 0-3 m/s, GPS noise 0-1 m, speed-up x{args.speedup:g}).", "",
          "| metric | value |", "|---|---|"]
    md += [f"| success rate | {len(ok)}/{len(rows)} |",
           f"| horizontal error median / p95 / max (m) | {f(res['horizontal_error_m']['median'])} / {f(res['horizontal_error_m']['p95'])} / {f(res['horizontal_error_m']['max'])} |",
           f"| abs yaw error median / p95 / max (deg) | {f(res['yaw_error_deg']['median'], 2)} / {f(res['yaw_error_deg']['p95'], 2)} / {f(res['yaw_error_deg']['max'], 2)} |",
           f"| mission time median / p95 (vehicle s) | {f(res['mission_time_s']['median'], 1)} / {f(res['mission_time_s']['p95'], 1)} |",
           f"| wall time median / p95 / total (s) | {f(res['wall_time_s']['median'], 1)} / {f(res['wall_time_s']['p95'], 1)} / {f(res['wall_time_s']['total'], 0)} |",
           "", "Wall times were measured on 2 shared cores with other work running: noisy. The worlds are "
           "seeded but the simulator runs in real time beside the flying process, so runs differ a little.", ""]
    fails = [r for r in rows if not r["success"]]
    if fails:
        md += ["Failed runs:", ""] + [f"- seed {r['seed']}: {r.get('reason', '')}" for r in fails] + [""]
    (out / "approach_accuracy.md").write_text("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main_())

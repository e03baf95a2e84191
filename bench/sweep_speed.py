"""How fast `markercli sweep` flies a study: runs per minute with 1 and 2 local workers and through Ray.

The study is the shipped examples/study.yaml (marker around (-3, 5) m, wind
0 or 2 m/s, altitude 4 or 5 m; the thesis scenario with its full 640 x 480
camera) with a short simulator start (boot 2 s, EKF 4 s instead of 20 / 40 s)
and `--runs` random draws (x 2 altitudes). The same study is flown in each
mode into a fresh folder; the rows must be identical (the determinism check),
apart from the per-run wall time. Ray: a local runtime on loopback, started
before the clock starts (its start-up time is reported on its own: a cluster
is up before a study is sent to it).

    python bench/sweep_speed.py [--runs 4]

Writes bench/results/sweep_speed.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # Ray on loopback only (before import)

import markercli.mavlink_link  # noqa: E402,F401  (MAVLink 2 before pymavlink loads)
from markercli.sweep import load_study, run_study  # noqa: E402
from markercli.cli.sweep import run_one  # noqa: E402
from sim.config import WorldConfig  # noqa: E402

FAST_START = "world: {sim: {boot_s: 2.0, ekf_ready_s: 4.0}}\n"
NOT_REPRODUCIBLE = ("wall_s",)


def study_text(runs: int) -> str:
    text = (ROOT / "examples" / "study.yaml").read_text()
    return text.replace("runs: 8\n", f"runs: {runs}\n") + FAST_START


def fly(study_path: Path, out: Path, workers: int | None, ray: str | None) -> dict:
    st = load_study(study_path, WorldConfig)
    cpu0 = os.times()
    t0 = time.perf_counter()
    res = run_study(st, out, run_one, workers=workers or 1, ray=ray)
    wall = time.perf_counter() - t0
    cpu1 = os.times()
    rows = [{k: v for k, v in r.items() if k not in NOT_REPRODUCIBLE} for r in res.rows]
    return {"runs": len(res.rows), "wall_s": wall, "runs_per_min": 60.0 * len(res.rows) / wall,
            "successes": res.summary["successes"], "rows": rows,
            "cpu_s_children": (cpu1.children_user + cpu1.children_system) - (cpu0.children_user + cpu0.children_system),
            "run_wall_s_median": sorted(r["wall_s"] for r in res.rows)[len(res.rows) // 2]}


def main_(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=4, help="random draws (x 2 grid altitudes = the runs)")
    args = ap.parse_args(argv)
    con = Console()
    load_before = os.getloadavg()[0]
    modes: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        sp = Path(tmp) / "study.yaml"
        sp.write_text(study_text(args.runs))
        for name, workers in (("1 worker", 1), ("2 workers", 2)):
            con.print(f"{name} ...")
            modes[name] = fly(sp, Path(tmp) / name.replace(" ", "_"), workers, None)
        ray_start = None
        try:
            import ray

            t0 = time.perf_counter()
            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
            ray_start = time.perf_counter() - t0
            con.print("Ray (local runtime, 2 CPUs) ...")
            modes["Ray, 2 CPUs"] = fly(sp, Path(tmp) / "ray", None, "auto")
            ray.shutdown()
        except ImportError:
            con.print("Ray is not installed (pip install 'markercli[ray]'): skipped")
    serial = modes["1 worker"]
    identical = all(m["rows"] == serial["rows"] for m in modes.values())
    for m in modes.values():
        m["ratio_to_serial"] = m["runs_per_min"] / serial["runs_per_min"]
    res = {"study": "examples/study.yaml, runs %d (x 2 altitudes), boot 2 s / EKF 4 s" % args.runs,
           "modes": {k: {x: v for x, v in m.items() if x != "rows"} for k, m in modes.items()},
           "rows_identical_across_modes": identical, "ray_runtime_start_s": ray_start,
           "load_average_1min_before_after": [load_before, os.getloadavg()[0]],
           "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                       "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}}
    t = Table(title=f"markercli sweep speed ({serial['runs']} runs per mode)")
    for c in ("mode", "runs", "wall s", "runs/min", "x serial", "median s/run", "CPU s/run", "successes"):
        t.add_column(c, justify="left" if c == "mode" else "right")
    md = ["# sweep_speed", "", f"`bench/sweep_speed.py`: {res['study']}, each mode into a fresh folder. "
          f"{res['machine']['date_utc']} UTC, {os.cpu_count()} CPUs shared with other jobs (1-minute load average "
          f"{load_before:.1f} before, {os.getloadavg()[0]:.1f} after): noisy.", "",
          "| mode | runs | wall s | runs/min | x serial | median wall s per run | CPU s per run | successes |",
          "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, m in modes.items():
        cells = [name, str(m["runs"]), f"{m['wall_s']:.1f}", f"{m['runs_per_min']:.1f}",
                 f"{m['ratio_to_serial']:.2f}", f"{m['run_wall_s_median']:.1f}",
                 f"{m['cpu_s_children'] / m['runs']:.1f}" if "Ray" not in name else "-",
                 f"{m['successes']}/{m['runs']}"]
        t.add_row(*cells)
        md.append("| " + " | ".join(cells) + " |")
    con.print(t)
    verdict = "identical" if identical else "DIFFERENT"
    con.print(f"rows across modes: {verdict}; Ray runtime start: "
              f"{'-' if ray_start is None else f'{ray_start:.1f} s'}")
    md += ["", f"Rows (seeds, outcomes, errors, times) across the modes: **{verdict}** (wall time per run excluded).",
           f"Ray runtime start-up (not in its wall time): {'-' if ray_start is None else f'{ray_start:.1f} s'}.",
           "CPU s per run: the worker processes' CPU time (Ray's workers are not our children: not measured); "
           "runs/min on an idle machine is about 60 x cores / CPU s per run.", ""]
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep_speed.json").write_text(json.dumps(res, indent=2) + "\n")
    (out / "sweep_speed.md").write_text("\n".join(md))
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main_())

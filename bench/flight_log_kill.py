"""What a `kill -9` of `markercli fly` leaves of the flight's record (issue 23), and what syncing it costs.

Each run flies the embedded simulator (default: the shipped world in real time, --speedup 1: at 4x the
mission can end before the kill; the shipped mission ends about 25 s after SEARCH)
into its own log folder under one parent, waits until the mission is in SEARCH, then sleeps a
seeded random 0-20 s (the flight goes on through APPROACH, ALIGN, DESCEND) and kills the process
with SIGKILL. Then, per folder:

- lag_s: wall seconds between the kill and the last write of telemetry.jsonl.part to reach the OS
  (its mtime), the figure the issue measured (24.3 s before); events.jsonl.part is written at every
  state change, so its own lag is the time since the last transition, shown for reference;
- lag_vehicle_s: how far the last telemetry row is behind the newest vehicle time in the .tlog;
- tlog: messages pymavlink reads from flight.tlog.part;
- reported: the next run into the same parent names this folder as one that did not finish
  (markercli.flight_record.unfinished_note), and `markercli log` says NOT FINISHED (exit 1).

The sync cost: FlightLog.sync() (flush + fsync of the three streams and the .tlog) timed on a
FlightLog in --sync-dir (default: a folder beside this repository's, i.e. the disk the logs go to).

    python bench/flight_log_kill.py [--runs 20] [--seed 1] [--speedup 1] [--code DIR]

--code: run `markercli fly` from another markercli tree (PYTHONPATH=DIR), e.g. a checkout of the
revision before, to measure what it kept. Writes bench/results/flight_log_kill.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
sys.path.insert(0, str(ROOT))

from markercli import flight_record  # noqa: E402
from markercli.flight_log import FlightLog  # noqa: E402


def _newest_tlog_s(path: Path) -> float | None:
    from pymavlink import mavutil

    if not path.exists():
        return None
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    last = None
    while (m := conn.recv_msg()) is not None:
        if m.get_type() in ("ATTITUDE", "GLOBAL_POSITION_INT"):
            last = max(last or 0.0, m.time_boot_ms / 1000.0)
    conn.close()
    return last


def _wait_for_search(folder: Path, proc, limit_s: float = 180.0) -> bool:
    ev = folder / "events.jsonl.part"
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s and proc.poll() is None:
        if ev.exists() and '"to":"SEARCH"' in ev.read_text():
            return True
        time.sleep(0.05)
    return False


def one_run(parent: Path, k: int, delay_s: float, speedup: float, env: dict) -> dict:
    folder = parent / f"run{k:02d}"
    cmd = [sys.executable, "-m", "markercli.cli", "fly", "--log-dir", str(folder), "--speedup", f"{speedup:g}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=parent)
    try:
        if not _wait_for_search(folder, proc):
            why = f"exited {proc.returncode}" if proc.poll() is not None else "still running"
            return {"run": k, "error": f"never reached SEARCH in 180 s ({why})"}
        time.sleep(delay_s)
        # the mission had ended (its logs closed, summary.json written) though the process may still be plotting
        ended_first = proc.poll() is not None or (folder / "summary.json").exists()
        kill_wall = time.time()
        proc.kill()
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    tel = folder / "telemetry.jsonl.part"
    ev = folder / "events.jsonl.part"
    rows = [json.loads(x) for x in tel.read_text().splitlines() if x.strip().endswith("}")] if tel.exists() else []
    newest = _newest_tlog_s(folder / "flight.tlog.part")
    notes = flight_record.unfinished_note(parent / "next-run")
    log = subprocess.run([sys.executable, "-m", "markercli.cli", "log", str(folder)], capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    return {
        "run": k, "kill_after_search_s": round(delay_s, 2), "ended_before_kill": ended_first,
        "lag_s": round(kill_wall - tel.stat().st_mtime, 2) if tel.exists() else None,
        "events_lag_s": round(kill_wall - ev.stat().st_mtime, 2) if ev.exists() else None,
        "lag_vehicle_s": round(newest - rows[-1]["t_s"], 2) if rows and newest is not None else None,
        "telemetry_rows": len(rows), "last_state": (rows[-1].get("state") if rows else None),
        "tlog_messages": flight_record.count_tlog(folder / "flight.tlog.part")
        if (folder / "flight.tlog.part").exists() else 0,
        "reported_by_next_run": any(str(folder) in n for n in notes),
        "markercli_log_says_not_finished": log.returncode == 1 and "NOT FINISHED" in log.stdout,
    }


def sync_cost(where: Path, n: int = 200) -> dict:
    """ms of FlightLog.sync() on the mission's thread (flush, wake the syncer) and of the syncer's fsyncs
    (FlightLog._fsync_all, timed here directly), with 2 s of rows and .tlog written between syncs."""
    folder = Path(tempfile.mkdtemp(prefix="markercli-sync-", dir=where))
    log = FlightLog(folder / "f")
    tlog = open(log.tlog_part, "wb")
    loop_ms, fsync_ms = [], []
    for k in range(n):
        for j in range(10):  # 2 s of telemetry at 5 Hz
            log.telemetry.write({"t_s": k * 2 + j * 0.2, "lat": -35.36, "lon": 149.16, "rel_alt_m": 4.0,
                                 "north_m": 1.0, "east_m": 2.0, "yaw_deg": 90.0, "mode": "GUIDED",
                                 "state": "SEARCH", "armed": True}, keep=False)
        tlog.write(os.urandom(30_000))  # ~2 s of .tlog
        tlog.flush()
        t0 = time.perf_counter()
        log.sync()
        loop_ms.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        log._fsync_all()
        fsync_ms.append((time.perf_counter() - t0) * 1e3)
    tlog.close()
    log.close()

    def stats(v):
        v = sorted(v)
        return {"median_ms": round(statistics.median(v), 3), "p90_ms": round(v[int(0.9 * len(v))], 3)}

    return {"where": str(where), "calls": n, "mission_thread": stats(loop_ms), "syncer_thread": stats(fsync_ms)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--max-delay-s", type=float, default=20.0)
    ap.add_argument("--code", type=Path, default=ROOT, help="the markercli tree fly runs from")
    ap.add_argument("--sync-dir", type=Path, default=ROOT.parent)
    ap.add_argument("--out", default="flight_log_kill")
    a = ap.parse_args()
    rng = random.Random(a.seed)
    env = {**os.environ, "PYTHONPATH": str(a.code.resolve())}
    parent = Path(tempfile.mkdtemp(prefix="markercli-kill-"))
    runs = []
    for k in range(a.runs):
        r = one_run(parent, k, rng.uniform(0.0, a.max_delay_s), a.speedup, env)
        runs.append(r)
        print(json.dumps(r), flush=True)
    cost = sync_cost(a.sync_dir)
    killed = [r for r in runs if "error" not in r]
    lags = [r["lag_s"] for r in killed if r.get("lag_s") is not None and not r.get("ended_before_kill")]
    out = {"command": " ".join(sys.argv), "code": str(a.code), "speedup": a.speedup, "seed": a.seed,
           "runs": runs, "sync_cost": cost,
           "lag_s_max": max(lags) if lags else None, "lag_s_median": statistics.median(lags) if lags else None,
           "killed_runs": len(killed), "not_killed": len(runs) - len(killed),
           "all_tlogs_read": all(r.get("tlog_messages", 0) > 0 for r in killed),
           "all_reported": all(r.get("reported_by_next_run") and r.get("markercli_log_says_not_finished")
                               for r in killed)}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{a.out}.json").write_text(json.dumps(out, indent=1) + "\n")
    lines = [f"# kill -9 of markercli fly ({a.runs} runs, --speedup {a.speedup:g}, seed {a.seed}, code {a.code})", "",
             "| run | killed s after SEARCH | last state | telemetry lag s | events lag s | vehicle-s lag | "
             ".tlog msgs | next run / log report it |", "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        if "error" in r:
            lines.append(f"| {r['run']} | {r['error']} | | | | | | |")
            continue
        lines.append(f"| {r['run']} | {r['kill_after_search_s']} | {r['last_state']} | {r['lag_s']} | "
                     f"{r['events_lag_s']} | {r['lag_vehicle_s']} | {r['tlog_messages']} | "
                     f"{'yes' if r['reported_by_next_run'] and r['markercli_log_says_not_finished'] else 'NO'} |")
    lines += ["", f"{out['killed_runs']} runs killed ({out['not_killed']} never reached SEARCH, not counted); "
              f"telemetry lag: median {out['lag_s_median']:.2f} s, max {out['lag_s_max']:.2f} s; every .tlog read by "
              f"pymavlink: {out['all_tlogs_read']}; every killed run reported: {out['all_reported']}",
              f"sync cost on {cost['where']} ({cost['calls']} syncs, one every 2 s and at each state change): "
              f"the mission's thread {cost['mission_thread']['median_ms']} ms median "
              f"(p90 {cost['mission_thread']['p90_ms']}), the syncer thread's fsyncs "
              f"{cost['syncer_thread']['median_ms']} ms median (p90 {cost['syncer_thread']['p90_ms']})"]
    (RESULTS / f"{a.out}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""The camera's timing in `markercli fly`: the watchdog's reaction and geolocation at capture time.

1. **Watchdog** (embedded simulator, FlyMission over MAVLink on 127.0.0.1): the camera stops
   `after_s` into APPROACH_VISUAL for `stop_s` vehicle seconds. Measured on what the vehicle
   reports in the .tlog: vehicle time from the last frame's capture to the vehicle's
   COMMAND_ACK accepting BRAKE; whether the approach resumed and the mission succeeded.
   Target (issue 20): the hold within 1.5 s; a camera back within reopen_timeout_s resumes.
2. **Replay** (tests/data/replay, a flight recorded from the simulator while turning at
   60 deg/s): every frame handed to fly's perception path `delay_s` late; the median error of
   the marker's geolocation against the world's marker, from the pose interpolated at the
   frame's capture time and from the newest pose (a frame stamped when it is read).

    PYTHONPATH=. python bench/camera_timing.py [--runs 5]

Writes bench/results/camera_timing.json and .md.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import markercli.mavlink_link  # noqa: E402,F401  (MAVLink 2 before pymavlink loads)
from tests.integration.test_fly_camera import _fly, _vehicle_brake_time  # noqa: E402
from tests.integration.test_replay import DATA, replay_errors  # noqa: E402


def watchdog_rows(runs: int) -> list[dict]:
    rows = []
    for k in range(runs):
        after_s = 0.2 + 0.3 * k  # APPROACH_VISUAL often converges in 2 s
        with tempfile.TemporaryDirectory() as tmp:
            r, holder, link = _fly(Path(tmp), stop_s=3.0, after_s=after_s)
            brake_t = _vehicle_brake_time(Path(tmp) / "log" / "flight.tlog")
        states = [s["state"] for s in r.summary["states"]]
        hold = None if brake_t is None or "last_frame" not in holder else round(brake_t - holder["last_frame"], 3)
        rows.append({"stop_after_s": round(after_s, 2), "stop_for_s": 3.0, "hold_after_last_frame_s": hold,
                     "resumed": "CAMERA_HOLD" in states and states[states.index("CAMERA_HOLD") + 1] == "APPROACH_GPS",
                     "success": r.success, "vehicle_clock": link.clock.source})
    return rows


def replay_rows() -> list[dict]:
    rec = json.loads((DATA / "capture.json").read_text())
    rows = []
    for delay_s in (0.1, 0.25, 0.5):
        with tempfile.TemporaryDirectory() as tmp:
            cap, read, _lags = replay_errors(Path(tmp), rec, delay_s)
        rows.append({"delay_s": delay_s, "fixes": len(cap), "median_error_at_capture_m": round(statistics.median(cap), 4),
                     "median_error_newest_pose_m": round(statistics.median(read), 4)})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    t0 = time.monotonic()
    wd, rp = watchdog_rows(args.runs), replay_rows()
    con = Console()
    t1 = Table(title="camera watchdog (embedded simulator)")
    for col in ("stop after (s)", "stopped for (s)", "BRAKE after last frame (s)", "resumed", "success", "clock"):
        t1.add_column(col)
    for r in wd:
        t1.add_row(f"{r['stop_after_s']:g}", f"{r['stop_for_s']:g}", str(r["hold_after_last_frame_s"]),
                   str(r["resumed"]), str(r["success"]), r["vehicle_clock"])
    t2 = Table(title="replay: marker geolocation error, median (m)")
    for col in ("frames late (s)", "fixes", "pose at capture", "newest pose"):
        t2.add_column(col)
    for r in rp:
        t2.add_row(f"{r['delay_s']:g}", str(r["fixes"]), f"{r['median_error_at_capture_m']:.3f}",
                   f"{r['median_error_newest_pose_m']:.3f}")
    con.print(t1)
    con.print(t2)
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.platform(), "python": platform.python_version(), "wall_s": round(time.monotonic() - t0, 1),
            "date": time.strftime("%Y-%m-%d")}
    (out / "camera_timing.json").write_text(json.dumps({"watchdog": wd, "replay": rp, **meta}, indent=1) + "\n")
    md = ["# camera timing (bench/camera_timing.py)", "", f"{meta['date']}, {meta['machine']}", "",
          "| stop after (s) | stopped for (s) | BRAKE after last frame (s) | resumed | success | clock |", "|---|---|---|---|---|---|"]
    md += [f"| {r['stop_after_s']:g} | {r['stop_for_s']:g} | {r['hold_after_last_frame_s']} | {r['resumed']} | "
           f"{r['success']} | {r['vehicle_clock']} |" for r in wd]
    md += ["", "| frames late (s) | fixes | median error, pose at capture (m) | median error, newest pose (m) |",
           "|---|---|---|---|"]
    md += [f"| {r['delay_s']:g} | {r['fixes']} | {r['median_error_at_capture_m']:.3f} | {r['median_error_newest_pose_m']:.3f} |"
           for r in rp]
    (out / "camera_timing.md").write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    main()

"""Ground-station timings: the same MAVLink script against the embedded simulator or ArduCopter SITL.

Script (vehicle time from the vehicle's own time_boot_ms, so the speed-up does not matter):

1. GUIDED, arm, NAV_TAKEOFF to 4 m: seconds from the ACCEPTED to 3.8 m above home;
2. a 4-waypoint mission (corners of an 8 m square around home at 4 m): seconds from
   MISSION_START (param1 = param2 = 0, sent in GUIDED hover) to MISSION_ITEM_REACHED of the last waypoint;
3. RTL from a hover 5 m north of home at 4 m: seconds from the mode change to disarmed on the ground.

The steps are those of the SITL helper's measurement (flight scenario), so the figures compare.

ArduCopter reference figures (V4.7.0-dev SITL, copter.parm defaults, issue 9): take-off 7.0 s,
mission 15.6 s, RTL 42.5 s.

    .venv/bin/python bench/gcs_timing.py                       # embedded simulator, x4
    .venv/bin/python bench/gcs_timing.py --connect udpin:127.0.0.1:14570 --label sitl

Writes bench/results/gcs_timing_<label>.json and prints a table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from markercli import geodesy  # noqa: E402
from sim.config import WorldConfig  # noqa: E402
from markercli.mavlink import protocol as proto  # noqa: E402
from markercli.mavlink.protocol import MissionItem, mavlink  # noqa: E402
from markercli.mavlink_link import VehicleLink  # noqa: E402

ARDUCOPTER_S = {"takeoff_s": 7.0, "mission_s": 15.6, "rtl_s": 42.5}
CORNERS = [(4, 4), (-4, 4), (-4, -4), (4, -4)]


def fly_script(link: VehicleLink) -> dict:
    link.connect(60)
    link.wait_ready(120)
    link.wait_for(link.ekf_ready, 120, "EKF using GPS", resend=link.request_streams, resend_every_s=2.0)
    link.set_mode("GUIDED", 30)
    link.arm(60)
    link.takeoff(4.0, 60)
    t0 = link.now()
    link.wait_for(lambda: (t := link.telemetry()) is not None and t.rel_alt_m >= 3.8, 60, "3.8 m")
    out = {"takeoff_s": link.telemetry().time_s - t0}
    link.sleep(3.0)
    lat, lon, alt = link.home()
    items = [MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, lat, lon, alt, frame=mavlink.MAV_FRAME_GLOBAL)]
    for n, e in CORNERS:
        la, lo = geodesy.offset_ned(lat, lon, n, e)
        items.append(MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, la, lo, 4.0))
    link.upload_mission(items, 20)
    link.sleep(1.0)
    t0 = link.now()
    link.command(proto.mission_start())      # from GUIDED hover: ArduCopter switches to AUTO itself
    link.wait_for(lambda: len(items) - 1 in link.reached_items(), 120, "the last waypoint")
    out["mission_s"] = link.now() - t0
    link.set_mode("GUIDED")
    la, lo = geodesy.offset_ned(lat, lon, 5.0, 0.0)
    link.goto_global(la, lo, 4.0)
    link.wait_for(lambda: (t := link.telemetry()) is not None and t.ground_speed_mps < 0.05 and
                  geodesy.ned_from_geodetic(t.lat_deg, t.lon_deg, alt, lat, lon, alt)[0] > 4.7, 30, "5 m north")
    link.sleep(2.0)
    link.set_mode("RTL")
    t0 = link.now()
    link.wait_for(lambda: not link.armed, 180, "landed and disarmed")
    out["rtl_s"] = link.now() - t0
    return out


def embedded(speedup: float) -> dict:
    from sim.runner import EmbeddedSim

    link = VehicleLink("udpin:127.0.0.1:0", time_scale=speedup)
    port = link.conn.port.getsockname()[1]
    es = EmbeddedSim(WorldConfig(), connection=f"udpout:127.0.0.1:{port}", speedup=speedup, camera=False)
    es.start()
    try:
        return fly_script(link)
    finally:
        link.close()
        es.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", help="a vehicle's connection string (default: the embedded simulator)")
    ap.add_argument("--label", default="sim")
    ap.add_argument("--speedup", type=float, default=4.0)
    args = ap.parse_args()
    if args.connect:
        link = VehicleLink(args.connect, time_scale=args.speedup)
        try:
            res = fly_script(link)
        finally:
            link.close()
    else:
        res = embedded(args.speedup)
    table = Table(title=f"ground-station timings ({args.label}) vs ArduCopter SITL")
    for c in ("step", "this vehicle s", "ArduCopter s", "ratio"):
        table.add_column(c)
    for k, ref in ARDUCOPTER_S.items():
        table.add_row(k, f"{res[k]:.1f}", f"{ref:.1f}", f"{res[k] / ref:.2f}")
    Console().print(table)
    out = ROOT / "bench" / "results" / f"gcs_timing_{args.label}.json"
    out.write_text(json.dumps({"label": args.label, "result_s": res, "arducopter_s": ARDUCOPTER_S}, indent=2))


if __name__ == "__main__":
    main()

"""`fly --gcs`: a ground station watches the embedded mission live and can take over (issue 15).

A real pymavlink ground station on 127.0.0.1 sees HEARTBEAT and GLOBAL_POSITION_INT, downloads the
uploaded mission while fly flies it, and its mode change (RTL) stops fly's commanding."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from markercli.mavlink.connections import open_connection
from markercli.mavlink.protocol import CopterMode

from pymavlink.dialects.v20 import ardupilotmega as M


def _fly_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("markercli")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "markercli.cli"]


def test_ground_station_watches_the_mission_and_takes_over(tmp_path):
    gcs = open_connection("udpin:127.0.0.1:0", source_system=250, source_component=190)
    port = gcs.port.getsockname()[1]
    log = tmp_path / "log"
    fly = subprocess.Popen(_fly_cmd() + ["fly", "--speedup", "8", "--log-dir", str(log),
                                         "--gcs", f"udpout:127.0.0.1:{port}"],
                           cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: dict[str, object] = {}
    count = None
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and fly.poll() is None:
            m = gcs.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_type() == "BAD_DATA":
                continue
            seen[m.get_type()] = m
            hb = seen.get("HEARTBEAT")
            if count is None and hb is not None and hb.get_srcSystem() == 1 and hb.custom_mode == CopterMode.AUTO:
                gcs.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
            if m.get_type() == "MISSION_COUNT" and count is None:
                count = m.count
                gcs.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
                gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(CopterMode.RTL))
            if count is not None and m.get_type() == "HEARTBEAT" and m.custom_mode != CopterMode.RTL \
                    and m.get_srcSystem() == 1:
                gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(CopterMode.RTL))
        out, err = fly.communicate(timeout=120)
    finally:
        if fly.poll() is None:
            fly.kill()
            fly.wait()
        gcs.close()
    assert "HEARTBEAT" in seen and "GLOBAL_POSITION_INT" in seen, sorted(seen)
    planned = (log / "plan.waypoints").read_text().splitlines()[1:]  # QGC WPL 110: a header, then the items
    assert count == len(planned) >= 6, f"mission count {count}: the uploaded plan has {len(planned)} items"
    summary = json.loads((log / "summary.json").read_text())
    assert fly.returncode == 1, out + err
    assert "switched to RTL" in summary["reason"] and "no further commands" in summary["reason"], summary["reason"]

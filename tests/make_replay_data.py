"""Record the replay test's flight from the embedded simulator: tests/data/replay/.

    PYTHONPATH=. python tests/make_replay_data.py tests/data/replay

The vehicle takes off to 3 m beside the marker, then flies over it while turning at
60 deg/s (attitude and position change fast, as in a gusty approach) and the camera
records. Written (small, committed):

- ``frames.avi``: the camera's frames (MJPG, 320 x 240, as the simulator rendered them);
- ``capture.json``: each frame's capture time (vehicle s, the simulator's stamp), the camera,
  the marker and home (the world's truth) and the world the flight was made in;
- ``flight.tlog``: the MAVLink telemetry of the flight (both directions), trimmed to the
  seconds around the frames plus the HOME_POSITION before them.

tests/integration/test_replay.py replays them through fly's perception path.
"""

from __future__ import annotations

import json
import struct
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import yaml

import markercli.mavlink_link  # noqa: F401  (MAVLink 2 before pymavlink loads)
from markercli import geodesy
from markercli.project_init import example_text

SPEEDUP = 4.0
ALT_M = 3.0
RECORD_S = 2.5
#: the tlog is kept from this long before the first frame to this long after the last (vehicle s)
TLOG_MARGIN_S = 2.0


def replay_world() -> dict:
    """The shipped world with a small camera, a perfect GPS (the truth is then exact) and quick boot."""
    w = yaml.safe_load(example_text("world.yaml"))
    w.update(camera_width=320, camera_height=240, camera_hfov_deg=60.0, camera_rate_hz=10.0,
             gps={"drift_m": 0.0, "noise_m": 0.0})
    w["sim"] = {"boot_s": 1.0, "ekf_ready_s": 2.0}
    return w


def _fly_and_record(link, sim, marker_ne) -> list:
    """Take off, fly past the marker while turning; [(image, capture time s)] of the pass."""
    link.connect(30.0)
    link.request_streams()
    link.wait_ready(60.0)
    home = link.home()
    link.set_mode("GUIDED")
    link.arm(timeout_s=30.0)
    link.takeoff(ALT_M, timeout_s=30.0)
    link.wait_for(lambda: link.telemetry() is not None and link.telemetry().rel_alt_m > ALT_M - 0.2, 30.0,
                  "the take-off")

    def goto(dn, de):
        lat, lon = geodesy.offset_ned(home[0], home[1], marker_ne[0] + dn, marker_ne[1] + de)
        link.goto_global(lat, lon, ALT_M)

    goto(0.4, -0.4)
    link.sleep(8.0)
    link.condition_yaw_relative(150.0, 60.0)
    goto(-0.4, 0.4)
    frames, t_end, last = [], link.now() + RECORD_S, None
    while link.now() < t_end:
        link.sleep(0.02)
        f = sim.latest_frame()
        if f is not None and f.time_s != last:
            last = f.time_s
            frames.append((f.image.copy(), float(f.time_s)))
    link.set_mode("LAND")
    return frames


def _trim_tlog(src: Path, dst: Path, t0: float, t1: float) -> None:
    """Copy the messages from vehicle time t0 to t1 (and the HOME_POSITION before t0)."""
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(src))
    t_boot, home, out = 0.0, None, []
    while (msg := mlog.recv_match()) is not None:
        if msg.get_srcSystem() == 1 and getattr(msg, "time_boot_ms", None) is not None:
            t_boot = msg.time_boot_ms / 1000.0
        raw = struct.pack(">Q", int(msg._timestamp * 1e6)) + msg.get_msgbuf()
        if msg.get_type() == "HOME_POSITION" and t_boot < t0:
            home = raw
        elif t0 <= t_boot <= t1:
            out.append(raw)
    dst.write_bytes((home or b"") + b"".join(out))


def main(out_dir: str) -> None:
    from markercli.config import VehicleConfig
    from markercli.mavlink_link import VehicleLink
    from sim.config import WorldConfig
    from sim.runner import EmbeddedSim
    from tests.integration.test_fly_sim import _free_port

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    world = replay_world()
    m = world["markers"][0]
    port = _free_port()
    sim = EmbeddedSim(WorldConfig(**world), VehicleConfig(), connection=f"udpout:127.0.0.1:{port}",
                      speedup=SPEEDUP, camera=True)
    with tempfile.TemporaryDirectory() as tmp:
        full = Path(tmp) / "full.tlog"
        link = VehicleLink(f"udpin:127.0.0.1:{port}", tlog_path=full, time_scale=SPEEDUP)
        sim.start()
        try:
            frames = _fly_and_record(link, sim, (m["north_m"], m["east_m"]))
        finally:
            link.close()
            sim.stop()
        times = [t for _img, t in frames]
        _trim_tlog(full, out / "flight.tlog", times[0] - TLOG_MARGIN_S, times[-1] + TLOG_MARGIN_S)
    h, w = frames[0][0].shape[:2]
    vw = cv2.VideoWriter(str(out / "frames.avi"), cv2.VideoWriter_fourcc(*"MJPG"), world["camera_rate_hz"], (w, h))
    vw.set(cv2.VIDEOWRITER_PROP_QUALITY, 95)
    for img, _t in frames:
        vw.write(img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    vw.release()
    home = world["home"]
    (out / "capture.json").write_text(json.dumps({
        "capture_time_s": times, "camera": {"width": w, "height": h, "hfov_deg": world["camera_hfov_deg"]},
        "marker": {k: m[k] for k in ("id", "dictionary", "size_m", "north_m", "east_m", "yaw_deg", "on_box_m")},
        "home": [home["lat_deg"], home["lon_deg"], home["alt_m"]], "speedup": SPEEDUP,
        "made_by": "tests/make_replay_data.py", "world": world}, indent=1) + "\n")
    print(f"{len(frames)} frames, {times[0]:.2f} to {times[-1]:.2f} s, in {out}")
    assert np.isfinite(times).all()


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "tests/data/replay")

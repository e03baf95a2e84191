"""A stock ground station (MAVProxy from PyPI) flies the embedded simulator.

Starts the simulator in-process (EmbeddedSim, udpout to MAVProxy's
``--master udpin:...``), starts ``mavproxy.py`` as a subprocess, and types
MAVProxy commands into it like a user: load a waypoint file (the thesis's
5-waypoint square, QGC WPL 110), GUIDED, ``arm throttle``, ``takeoff 4``,
AUTO. It then checks the vehicle's TRUE state: it took off to 4 m and
reached the last waypoint. Prints a table, writes bench/results/mavproxy_sim.json.

    pip install MAVProxy            # into the markercli venv
    python bench/mavproxy_sim.py [--speedup 4]

Exit code 0 if the flight worked, 1 if not, 2 if MAVProxy is not installed.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from markercli import geodesy
from sim.config import WorldConfig
from markercli.fileio import atomic_write_text
from sim.runner import EmbeddedSim

CORNERS = [(4, -4), (4, 4), (-4, 4), (-4, -4), (4, -4)]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def waypoint_file(path: Path, lat0: float, lon0: float, alt_m: float = 4.0) -> Path:
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{lat0:.8f}\t{lon0:.8f}\t0.000000\t1"]
    for i, (n, e) in enumerate(CORNERS, start=1):
        lat, lon = geodesy.offset_ned(lat0, lon0, n, e)
        lines.append(f"{i}\t0\t3\t16\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t{alt_m:.6f}\t1")
    path.write_text("\n".join(lines) + "\n")
    return path


def fly(speedup: float, timeout_s: float = 60.0) -> dict:
    exe = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
    if not Path(exe).exists():
        raise FileNotFoundError("mavproxy.py not found: pip install MAVProxy")
    world = WorldConfig.model_validate({"seed": 1, "sim": {"boot_s": 2.0, "ekf_ready_s": 4.0}})
    port = free_port()
    tmp = Path(tempfile.mkdtemp(prefix="mavproxy_sim_"))
    wpf = waypoint_file(tmp / "square.txt", world.home.lat_deg, world.home.lon_deg)
    proc = subprocess.Popen([exe, f"--master=udpin:127.0.0.1:{port}", "--nowait", "--state-basedir", str(tmp),
                             "--default-modules", "cmdlong,wp,mode,arm,param,misc"],
                            stdin=subprocess.PIPE, stdout=(tmp / "mavproxy.log").open("w"),
                            stderr=subprocess.STDOUT, text=True, cwd=tmp)
    es = EmbeddedSim(world, connection=f"udpout:127.0.0.1:{port}", speedup=speedup, camera=False)
    result = {"speedup": speedup, "took_off": False, "max_alt_m": 0.0, "reached_last_wp": False}
    t0 = time.monotonic()

    def say(cmd: str) -> None:
        proc.stdin.write(cmd + "\n")
        proc.stdin.flush()

    try:
        es.start()
        while not es.sim.ap.ekf_ready and time.monotonic() - t0 < timeout_s:
            time.sleep(0.1)
        # MAVProxy may still be starting (modules, first HEARTBEAT): load until the vehicle has it
        for _ in range(5):
            say(f"wp load {wpf}")
            t_load = time.monotonic()
            while len(es.sim.ap.mission) - 1 != len(CORNERS) and time.monotonic() - t_load < 3.0:
                time.sleep(0.1)
            if len(es.sim.ap.mission) - 1 == len(CORNERS):
                break
        while es.truth().mode != "GUIDED" and time.monotonic() - t0 < timeout_s:
            say("mode GUIDED")
            time.sleep(1.0)
        while not es.truth().armed and time.monotonic() - t0 < timeout_s:
            say("arm throttle")
            time.sleep(1.0)
        say("takeoff 4")
        while -es.truth().p_ned_m[2] < 3.8 and time.monotonic() - t0 < timeout_s:
            time.sleep(0.1)
        result["took_off"] = bool(-es.truth().p_ned_m[2] >= 3.8)
        result["missions_items"] = len(es.sim.ap.mission) - 1
        say("mode AUTO")
        last_n, last_e = CORNERS[-1]
        while time.monotonic() - t0 < timeout_s:
            t = es.truth()
            result["max_alt_m"] = round(max(result["max_alt_m"], float(-t.p_ned_m[2])), 2)
            if es.sim.ap.mission_done and math.hypot(t.p_ned_m[0] - last_n, t.p_ned_m[1] - last_e) < 0.5:
                result["reached_last_wp"] = True
                break
            time.sleep(0.1)
        result["wall_s"] = round(time.monotonic() - t0, 1)
        result["sim_s"] = round(es.time_s, 1)
    finally:
        es.stop()
        try:
            say("exit")
        except (BrokenPipeError, ValueError):
            pass
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        result["mavproxy_log_tail"] = (tmp / "mavproxy.log").read_text(errors="replace").splitlines()[-15:]
        shutil.rmtree(tmp, ignore_errors=True)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=4.0)
    args = ap.parse_args(argv)
    try:
        r = fly(args.speedup)
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    atomic_write_text(out / "mavproxy_sim.json", json.dumps(r, indent=2) + "\n")
    print(f"{'check':24s} result")
    for k, v in r.items():
        if k != "mavproxy_log_tail":
            print(f"{k:24s} {v}")
    ok = r["took_off"] and r["reached_last_wp"]
    if not ok:
        print("MAVProxy said:\n  " + "\n  ".join(r["mavproxy_log_tail"]))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

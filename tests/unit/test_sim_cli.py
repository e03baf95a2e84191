"""`markercli sim`: the real command, over real UDP."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from markercli.cli import main

EXE = Path(sys.executable).with_name("markercli")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_bad_options_exit_2(tmp_path, capsys):
    w = tmp_path / "world.yaml"
    w.write_text("seed: 1\n")
    assert main(["sim", "--world", str(w), "--out", "tcp:127.0.0.1:5760"]) == 2
    assert "expected udpout:HOST:PORT" in capsys.readouterr().err
    assert main(["sim", "--world", str(w), "--out", "udpout:127.0.0.1:1", "--listen", "udpin:127.0.0.1:2"]) == 2
    assert main(["sim", "--world", str(w), "--speedup", "0"]) == 2
    assert main(["sim", "--world", str(w), "--packet-loss", "1.5"]) == 2
    assert main(["sim", "--world", str(w), "--out", "udpout:127.0.0.1:99999"]) == 2
    w.write_text("sim:\n  boot_sec: 3\n")
    assert main(["sim", "--world", str(w)]) == 2
    assert "sim.boot_sec: unknown key" in capsys.readouterr().err
    assert main(["sim", "--world", str(tmp_path / "missing.yaml")]) == 2


def test_world_values_that_crashed_are_one_line_per_field(tmp_path, capsys):
    """A 100000 x 100000 camera (MemoryError) and a negative seed (numpy ValueError) were tracebacks."""
    w = tmp_path / "world.yaml"
    w.write_text("seed: -1\ncamera_width: 100000\ncamera_height: 100000\n")
    assert main(["sim", "--world", str(w), "--duration-s", "0.5"]) == 2
    assert [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error")] == [
        f"error: {w}: seed: Input should be greater than or equal to 0",
        f"error: {w}: camera_width: Input should be less than or equal to 8192",
        f"error: {w}: camera_height: Input should be less than or equal to 8192"]


def test_bad_address_or_port_in_use_is_one_line_exit_2(tmp_path, capsys):
    w = tmp_path / "world.yaml"
    w.write_text("seed: 1\n")
    args = ["sim", "--world", str(w), "--duration-s", "0.5", "--no-camera"]

    def errors() -> list[str]:
        return [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error")]

    assert main([*args, "--out", "udpout:256.1.1.1:14550"]) == 2
    assert errors() == ["error: connection 'udpout:256.1.1.1:14550': '256.1.1.1' is not an IPv4 address or a known "
                        "host name"]
    assert main([*args, "--listen", "udpin:192.0.2.1:14550"]) == 2  # TEST-NET-1: never this machine's
    assert errors() == ["error: udpin:192.0.2.1:14550: 192.0.2.1 is not an address of this machine"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:  # a ground station already on the port
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        assert main([*args, "--listen", f"udpin:127.0.0.1:{port}"]) == 2
        assert errors() == [f"error: udpin:127.0.0.1:{port}: UDP port {port} is already in use on 127.0.0.1 "
                            "(another simulator or ground station?)"]


def test_sim_command_listens_and_answers_a_ground_station(tmp_path):
    w = tmp_path / "world.yaml"
    w.write_text("seed: 1\nsim:\n  boot_s: 0.5\n  ekf_ready_s: 1.0\n")
    port = free_port()
    proc = subprocess.Popen([str(EXE), "sim", "--world", str(w), "--listen", f"udpin:127.0.0.1:{port}",
                             "--speedup", "5", "--duration-s", "12", "--no-camera"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        hb = None
        deadline = time.monotonic() + 20
        while hb is None and time.monotonic() < deadline:
            gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        assert hb is not None and hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                  mavutil.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        assert gcs.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=5) is not None
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        gcs.close()
    assert proc.returncode == 0, err
    assert "sim stopped at t=12" in out


def test_record_saves_frames_csv_and_camera_yaml(tmp_path):
    import csv

    from markercli.config import load_camera

    w = tmp_path / "world.yaml"
    w.write_text("seed: 1\ncamera_rate_hz: 10\ncamera_width: 320\ncamera_height: 240\n")
    rec = tmp_path / "rec"
    port = free_port()
    assert main(["sim", "--world", str(w), "--out", f"udpout:127.0.0.1:{port}", "--speedup", "4",
                 "--duration-s", "1.0", "--record", str(rec)]) == 0
    rows = list(csv.DictReader((rec / "frames.csv").open()))
    assert 9 <= len(rows) <= 12                      # 10 Hz of sim time
    assert all((rec / r["file"]).exists() for r in rows)
    times = [float(r["time_s"]) for r in rows]
    assert np.allclose(np.diff(times), 0.1, atol=0.02)
    cam = load_camera(rec / "camera.yaml")
    assert (cam.width, cam.height) == (320, 240)
    # a file where the folder should be: one clear error, exit 2
    bad = tmp_path / "file.txt"
    bad.write_text("x")
    assert main(["sim", "--world", str(w), "--duration-s", "0.2", "--record", str(bad)]) == 2


def test_sigterm_stops_like_ctrl_c_with_the_summary(tmp_path):
    """`kill` (docker stop, systemd) used to end it without the summary line."""
    import signal

    w = tmp_path / "world.yaml"
    w.write_text("seed: 1\n")
    proc = subprocess.Popen([str(EXE), "sim", "--world", str(w), "--no-camera", "--out", f"udpout:127.0.0.1:{free_port()}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        line = ""
        while "Ctrl-C to stop" not in line and time.monotonic() < deadline:  # running, handler installed
            line = proc.stderr.readline()
        assert "Ctrl-C to stop" in line
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert out.startswith("sim stopped at t=")


def test_bad_address_prints_no_running_message(tmp_path, capsys):
    w = tmp_path / "world.yaml"
    w.write_text("seed: 1\n")
    assert main(["sim", "--world", str(w), "--duration-s", "0.5", "--no-camera",
                 "--listen", "udpin:192.0.2.1:14550"]) == 2
    err = capsys.readouterr().err
    assert "Ctrl-C to stop" not in err and err.strip().splitlines()[-1].startswith("error:")


def test_bare_sim_flies_the_shipped_world_and_says_so(tmp_path, monkeypatch):
    """`markercli sim` in an empty folder does what `markercli fly` does: the thesis scenario."""
    monkeypatch.chdir(tmp_path)
    proc = subprocess.run([str(EXE), "sim", "--out", f"udpout:127.0.0.1:{free_port()}", "--speedup", "10",
                           "--duration-s", "2", "--no-camera"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "world: the shipped thesis scenario" in proc.stderr
    assert "sim stopped at t=2" in proc.stdout

"""A flight's record and its safety path when the record cannot be kept (issues 23 and 26).

- a log file system that fills in flight (a 2 MB tmpfs where this process may mount one,
  else a file-size limit on the fly process): the safe action is flown and named, summary.json
  says the log is incomplete; against an external `markercli sim` the vehicle is left in the hold;
- `kill -9` of fly mid-flight: the folder keeps its rows up to the kill, the .tlog reads, and
  `markercli log` and the next run say the run did not finish;
- a second Ctrl-C still writes the summary and says where the vehicle was left.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import resource
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from markercli import flight_record
from markercli.project_init import example_text
from sim_process import markercli_sim

SPEEDUP = "25"
FAST_SIM = {"boot_s": 1.0, "ekf_ready_s": 2.0, "rtl_alt_m": 5.0, "rtl_loiter_s": 1.0, "land_alt_low_m": 3.0,
            "disarm_delay_s": 10.0}


def _cmd() -> list[str]:
    exe = Path(sys.executable).with_name("markercli")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "markercli.cli"]


def _world(tmp_path: Path, name: str = "world.yaml") -> Path:
    w = yaml.safe_load(example_text("world.yaml"))
    w["sim"] = dict(FAST_SIM)
    w["markers"][0].update(north_m=-2.0, east_m=4.2)  # on the WP1 -> WP2 leg: found early
    p = tmp_path / name
    p.write_text(yaml.safe_dump(w))
    return p


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _small_disk(where: Path, free_kb: int):
    """A 2 MB tmpfs at `where` with about `free_kb` kB left (None when this process cannot mount)."""
    where.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        yield None
        return
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(where)],
                      capture_output=True).returncode != 0:
        yield None
        return
    try:
        st = os.statvfs(where)
        fill = st.f_bavail * st.f_frsize - free_kb * 1024
        (where / "filler").write_bytes(b"\0" * max(0, fill))
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


def _file_size_limit(limit_bytes: int):
    """preexec_fn: a file-size limit (ulimit -f), SIGXFSZ ignored so a write fails with EFBIG."""
    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return apply


def _summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


def _assert_safe_action_flown_and_log_incomplete(p, folder: Path) -> dict:
    assert p.returncode == 1, (p.returncode, p.stdout, p.stderr)  # not -6 (SIGABRT)
    assert "terminate called" not in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert "warning: the flight log is incomplete from here on: cannot write" in p.stderr, p.stderr
    assert "result: FAILED: mission aborted: the flight log cannot be written" in p.stdout, p.stdout
    assert "vehicle holding position in GUIDED" in p.stdout, p.stdout  # the hold, commanded and named
    assert "logs: " in p.stdout and "(INCOMPLETE: cannot write" in p.stdout
    s = _summary(folder)
    assert s["log_complete"] is False and s["log_problems"], s
    assert s["safe_action"] == "hold" and s["final_state"] == "ABORTED"
    left = s["vehicle_left"]
    assert left["armed"] and left["mode"] == "GUIDED" and left["rel_alt_m"] > 1.0, left  # airborne (the disk may fill in the climb)
    return s


@pytest.mark.parametrize("how", ["tmpfs", "ulimit"])
def test_a_log_disk_that_fills_in_flight_flies_the_safe_action(tmp_path, how):
    """Issue 26.1: a full log disk skipped the safe action (SIGABRT, no summary.json)."""
    with _small_disk(tmp_path / "small", free_kb=150) as disk:
        if how == "tmpfs" and disk is None:
            pytest.skip("cannot mount a tmpfs here (the ulimit case covers it)")
        folder = tmp_path / "small" / "f"
        limit = _file_size_limit(50 * 1024) if how == "ulimit" else None
        p = subprocess.run(_cmd() + ["fly", "--world", str(_world(tmp_path)), "--log-dir", str(folder),
                                     "--speedup", SPEEDUP], capture_output=True, text=True, timeout=240,
                           cwd=tmp_path, preexec_fn=limit)
        _assert_safe_action_flown_and_log_incomplete(p, folder)
        r = subprocess.run(_cmd() + ["log", str(folder)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 1 and ": INCOMPLETE" in r.stdout.splitlines()[0], r.stdout + r.stderr
        assert "problem: the run said: cannot write" in r.stdout


def test_a_log_disk_that_fills_leaves_an_external_vehicle_in_the_hold(tmp_path):
    """Issue 26.1: against an external `markercli sim`, fly exited in DESCEND leaving the vehicle armed in
    GUIDED, still descending; now the hold is commanded and the vehicle is left holding."""
    port = _free_port()
    wp = _world(tmp_path)
    with markercli_sim(_cmd(), wp, port, "10", duration_s=300), _small_disk(tmp_path / "small", free_kb=150) as disk:
        folder = tmp_path / "small" / "f"
        limit = _file_size_limit(50 * 1024) if disk is None else None
        p = subprocess.run(_cmd() + ["fly", "--sitl", f"udp:127.0.0.1:{port}", "--camera-source", "sim",
                                     "--world", str(wp), "--speedup", "10", "--log-dir", str(folder)],
                           capture_output=True, text=True, timeout=240, cwd=tmp_path, preexec_fn=limit)
        s = _assert_safe_action_flown_and_log_incomplete(p, folder)
        assert s["truth"]["source"] == "SIMSTATE"  # an external vehicle: its truth came over MAVLink
        assert s["truth"]["armed"] and "holding position" in s["reason"]  # left holding, not descending


def _wait_for(path: Path, text: str, proc, limit_s: float = 120.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        if path.exists() and text in path.read_text():
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in {path} within {limit_s} s")


def _last_tlog_boot_s(path: Path) -> float:
    """The newest vehicle time_boot_ms (s) in a .tlog, read with pymavlink."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    last = 0.0
    while (m := conn.recv_msg()) is not None:
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None and m.get_type() in ("ATTITUDE", "GLOBAL_POSITION_INT"):
            last = max(last, tb / 1000.0)
    conn.close()
    return last


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_kill_9_in_flight_keeps_the_record_up_to_the_kill(tmp_path, seed):
    """Issue 23: `kill -9` left events and telemetry last written up to 24 s before the kill. Now the
    rows reach the OS at every state change and at least every 2 s: telemetry reaches to within
    2 wall s (x the speed-up, in vehicle s) of the newest vehicle time in the .tlog; the .tlog reads;
    `markercli log` says NOT FINISHED and the next run into the same parent says so too."""
    speedup = 2.0
    flights = tmp_path / "flights"
    folder = flights / "killed"
    proc = subprocess.Popen(_cmd() + ["fly", "--world", str(_world(tmp_path)), "--log-dir", str(folder),
                                      "--speedup", f"{speedup:g}"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, cwd=tmp_path)
    try:
        _wait_for(folder / "events.jsonl.part", '"to":"SEARCH"', proc)
        time.sleep(random.Random(seed).uniform(0.5, 8.0))
        proc.kill()
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    rec = flight_record.read(folder)
    assert not rec.finished and not rec.running
    assert "SEARCH" in rec.states()
    tel = rec.rows["telemetry.jsonl"]
    assert tel, rec.problems
    newest = _last_tlog_boot_s(folder / "flight.tlog.part")
    assert newest > 0
    assert tel[-1]["t_s"] >= newest - 2.0 * speedup - 0.5, (tel[-1]["t_s"], newest)
    r = subprocess.run(_cmd() + ["log", str(folder)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "NOT FINISHED: the run never ended" in r.stdout.splitlines()[0], r.stdout
    assert "problem: summary.json: missing: the run never ended" in r.stdout
    notes = flight_record.unfinished_note(flights / "next")
    assert notes and f"the earlier run in {folder} did not finish" in notes[0]


def test_the_next_run_says_the_earlier_one_did_not_finish_and_a_second_ctrl_c_still_writes_the_summary(tmp_path):
    """Issue 23: a killed run is reported by the next run into the same parent. Issue 26.6: a second
    Ctrl-C exited 130 silently; now it stops waiting for the safe action, writes the summary and says
    where the vehicle was left (exit 130)."""
    flights = tmp_path / "flights"
    (flights / "killed").mkdir(parents=True)
    (flights / "killed" / "events.jsonl.part").write_text('{"t_s":0.0,"from":"CONNECT","to":"TAKEOFF"}\n')
    folder = flights / "next"
    proc = subprocess.Popen(_cmd() + ["fly", "--world", str(_world(tmp_path)), "--log-dir", str(folder),
                                      "--speedup", "4"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp_path)
    try:
        _wait_for(folder / "events.jsonl.part", '"to":"SEARCH"', proc)
        proc.send_signal(signal.SIGINT)
        _wait_for(folder / "events.jsonl.part", '"to":"ABORTED"', proc)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert f"note: the earlier run in {flights / 'killed'} did not finish" in err, err
    assert proc.returncode == 130, (out, err)
    assert "second Ctrl-C: no longer waiting for the vehicle; writing the summary" in err
    assert "result: FAILED: " in out and "vehicle left at " in out and "armed" in out, out
    s = _summary(folder)
    assert s["quit_early"].startswith("a second Ctrl-C") and s["vehicle_left"]["armed"]
    assert s["final_state"] == "ABORTED" and s["log_complete"] is True


def test_a_vehicle_that_reboots_in_flight_is_treated_as_lost_not_as_the_same_vehicle(tmp_path):
    """Issue 26.6: the simulator killed and restarted within link_timeout_s was taken for the same
    vehicle (its hold timed out, the summary mixed the old position with the new vehicle's STABILIZE,
    disarmed). Lockstep: at 30 simulated s a fresh Simulation (boot clock from 0) takes over the port."""
    from markercli.cli.sweep import fly_adapter
    from markercli.config import MissionConfig, VehicleConfig, parse_model
    from markercli.flight_log import FlightLog
    from sim.config import WorldConfig
    from sim.lockstep import LockstepLink
    from sim.runner import Simulation

    world = parse_model(WorldConfig, yaml.safe_load(_world(tmp_path).read_text()), "world")

    class RebootingLink(LockstepLink):
        """The vehicle's simulator replaced by a fresh one (as if restarted) at reboot_at_s; the clock
        this link runs on goes on from the old one's."""

        reboot_at_s = 30.0
        fresh: Simulation | None = None
        offset_s = 0.0

        def _clock(self) -> float:
            return super()._clock() + self.offset_s

        def sleep(self, dt_s: float) -> None:
            super().sleep(dt_s)
            if self.fresh is None and self._clock() >= self.reboot_at_s:
                self.offset_s = self._sim.time_s  # the old simulator stays, silent (its frames stop)
                self.fresh = Simulation(world, VehicleConfig(), connection=f"udpout:127.0.0.1:{self.port}",
                                        camera=False)
                self._sim = self.fresh

    link = RebootingLink(link_timeout_s=3.0)
    old = Simulation(world, VehicleConfig(), connection=f"udpout:127.0.0.1:{link.port}", camera=True)
    link.attach(old)
    log = FlightLog(tmp_path / "log")
    try:
        s = fly_adapter(link, old, world, MissionConfig(), VehicleConfig(), None, log)
    finally:
        link.close()
        old.close()
        if link.fresh is not None:
            fresh_truth = link.fresh.truth()
            link.fresh.close()
    assert link.fresh is not None, s["reason"]
    assert "vehicle_rebooted" in s, (s["reason"], s["states"])
    assert s["vehicle_rebooted"]["boot_clock_before_s"] >= 29.0, s.get("vehicle_rebooted")
    assert s["vehicle_rebooted"]["boot_clock_after_s"] < 5.0
    assert s["reason"].startswith("vehicle rebooted (its boot clock went back from"), s["reason"]
    assert s["link_lost"] and s["final_state"] == "ABORTED" and not s["success"]
    left = s["vehicle_left"]
    assert left["note"] == "last known before the vehicle rebooted"
    assert left["armed"] and left["mode"] != "STABILIZE" and left["rel_alt_m"] > 2.0, left  # the vehicle flown
    assert not fresh_truth.armed and fresh_truth.mode == "STABILIZE"  # nothing was commanded to the new one
    events = [json.loads(x) for x in (tmp_path / "log" / "events.jsonl").read_text().splitlines()]
    assert any("vehicle_rebooted" in e for e in events)

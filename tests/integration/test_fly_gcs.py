"""`fly --gcs`: a ground station watches the embedded mission live and can take over (issue 15).

A real pymavlink ground station on 127.0.0.1 sees HEARTBEAT and GLOBAL_POSITION_INT, downloads the
uploaded mission while fly flies it, and its mode change (RTL) stops fly's commanding."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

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


# ---- issue 20: the vehicle check and MAVLink 2 signing, through `markercli fly` -------------------

FAST_SIM = {"boot_s": 1.0, "ekf_ready_s": 2.0, "rtl_alt_m": 5.0, "rtl_loiter_s": 1.0, "land_alt_low_m": 3.0}


def _world(tmp_path: Path, **sim) -> Path:
    import yaml

    from markercli.project_init import example_text

    w = yaml.safe_load(example_text("world.yaml"))
    w["sim"] = {**w.get("sim", {}), **FAST_SIM, **sim}
    p = tmp_path / "world.yaml"
    p.write_text(yaml.safe_dump(w))
    return p


def _run_fly(tmp_path: Path, *args: str, timeout_s: float = 300.0) -> tuple[subprocess.CompletedProcess, dict]:
    log = tmp_path / "log"
    p = subprocess.run(_fly_cmd() + ["fly", "--speedup", "8", "--log-dir", str(log), *args], cwd=tmp_path,
                       capture_output=True, text=True, timeout=timeout_s)
    summary = json.loads((log / "summary.json").read_text()) if (log / "summary.json").exists() else {}
    return p, summary


def _tlog_types(tmp_path: Path) -> tuple[set[str], set[str]]:
    """Types of the messages fly sent and received (its tlog holds both; fly's component is 191);
    a COMMAND_LONG as 'COMMAND_LONG MAV_CMD_...'."""
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(tmp_path / "log" / "flight.tlog"))
    sent, received = set(), set()
    while (m := tlog.recv_match()) is not None:
        (sent if m.get_srcComponent() == M.MAV_COMP_ID_ONBOARD_COMPUTER else received).add(
            f"COMMAND_LONG {M.enums['MAV_CMD'][m.command].name}" if m.get_type() == "COMMAND_LONG" else m.get_type())
    return sent, received


@pytest.mark.parametrize("kind, named", [("px4", "PX4 (MAV_TYPE QUADROTOR)"),
                                         ("arduplane", "ArduPilot ArduPlane (MAV_TYPE FIXED_WING)"),
                                         ("rover", "ArduPilot Rover (MAV_TYPE GROUND_ROVER)")])
def test_another_autopilot_is_refused_before_any_command(tmp_path, kind, named):
    p, summary = _run_fly(tmp_path, "--world", str(_world(tmp_path, heartbeat_as=kind)))
    assert p.returncode == 1, p.stdout + p.stderr
    line = f"vehicle 1 is {named}: fly flies only ArduCopter multicopters"
    assert [x for x in p.stdout.splitlines() if line in x], p.stdout
    assert line in summary["reason"] and summary["final_state"] == "ABORTED"
    sent, received = _tlog_types(tmp_path)
    # nothing but fly's own heartbeats and clock queries (TIMESYNC: no effect on the vehicle) went out
    assert "HEARTBEAT" in received and sent <= {"HEARTBEAT", "TIMESYNC"}


def _key_file(tmp_path: Path, passphrase: str, mode: int = 0o600) -> Path:
    k = tmp_path / f"key-{passphrase}.txt"
    k.write_text(passphrase + "\n")
    k.chmod(mode)
    return k


def test_signing_required_right_key_flies(tmp_path):
    world = _world(tmp_path, signing_passphrase="correct horse")
    p, summary = _run_fly(tmp_path, "--world", str(world), "--signing-key", str(_key_file(tmp_path, "correct horse")))
    assert p.returncode == 0, p.stdout + p.stderr
    assert summary["success"] and summary["vehicle"]["signed_by_vehicle"] and summary["vehicle"]["signing"]
    checks = {row["param"]: row["level"] for row in summary["preflight"]}
    assert checks["FS_GCS_ENABLE"] == "warn" and checks["AUTOPILOT_VERSION"] == "ok"  # ArduCopter's default: off


def test_land_without_precision_landing_is_refused_before_arming(tmp_path):
    p, summary = _run_fly(tmp_path, "--land", "--world", str(_world(tmp_path, precland_enabled=False)))
    assert p.returncode == 1, p.stdout + p.stderr
    line = "--land needs precision landing: PLND_ENABLED is 0 (set it to 1 and reboot)"
    assert [x for x in p.stderr.splitlines() if x.startswith("pre-flight REFUSED: ") and line in x], p.stderr
    assert summary["reason"] == f"pre-flight check refused the flight: {line}"
    assert {"level": "refuse", "param": "PLND_ENABLED", "value": 0.0, "text": line} in summary["preflight"]
    sent, _ = _tlog_types(tmp_path)
    # it read the vehicle (and its clock), and commanded nothing: no mode, no arming, no mission, no streams
    assert sent - {"TIMESYNC"} == {"HEARTBEAT", "COMMAND_LONG MAV_CMD_REQUEST_MESSAGE", "PARAM_REQUEST_READ"}, sent


@pytest.mark.parametrize("key, why", [
    (None, "it signs its messages, so it requires MAVLink 2 signing: give --signing-key FILE"),
    ("battery staple", "vehicle 1 ignores fly: its HEARTBEATs are signed with another key than fly's"),
])
def test_signing_required_no_or_wrong_key_is_ignored(tmp_path, key, why):
    world = _world(tmp_path, signing_passphrase="correct horse")
    extra = ["--signing-key", str(_key_file(tmp_path, key))] if key else []
    p, summary = _run_fly(tmp_path, "--world", str(world), *extra)
    assert p.returncode == 1, p.stdout + p.stderr
    said = [x for x in p.stdout.splitlines() if why in x]
    assert len(said) == 1 and "ignores fly" in said[0], p.stdout
    assert why in summary["reason"] and summary["final_state"] == "ABORTED"
    assert not summary.get("preflight")  # nothing was flown, not even the checks


def test_a_key_file_others_can_read_is_refused(tmp_path):
    key = _key_file(tmp_path, "correct horse", mode=0o644)
    p, _ = _run_fly(tmp_path, "--signing-key", str(key))
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [
        f"error: {key}: the signing key file is readable by others (mode 0644): chmod 600 {key}"], p.stderr
    assert not (tmp_path / "log").exists()


def test_the_passphrase_in_markercli_yaml_signs_and_the_file_must_be_private(tmp_path):
    world = _world(tmp_path, signing_passphrase="correct horse")
    project = tmp_path / "markercli.yaml"
    project.write_text("signing_passphrase: battery staple\n")
    project.chmod(0o644)
    p, _ = _run_fly(tmp_path, "--world", str(world))
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [
        f"error: {project}: the project file (it holds signing_passphrase) is readable by others (mode 0644): "
        f"chmod 600 {project}"], p.stderr
    project.chmod(0o600)
    p, summary = _run_fly(tmp_path, "--world", str(world))
    assert p.returncode == 1 and "its HEARTBEATs are signed with another key than fly's" in summary["reason"]

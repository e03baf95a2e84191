"""The simulator over real UDP on 127.0.0.1 with a plain pymavlink client.

Most tests run the simulator in lockstep (the client and the simulator share
this thread: send, step, read), so they are deterministic and run as fast as
the machine allows; the packet-loss test runs the threaded EmbeddedSim.
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from markercli import frames, geodesy
from sim.config import WorldConfig
from sim.runner import EmbeddedSim

from sim_gcs import FAST, Client, Lockstep, M, free_port, square_mission, upload, world  # noqa: F401


@pytest.fixture
def ls():
    run = Lockstep(world())
    yield run
    run.close()


def takeoff(run: Lockstep, alt_m: float = 4.0) -> None:
    assert run.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100000) == M.MAV_RESULT_ACCEPTED
    assert run.until(lambda: run.sim.ap.ekf_ready, 5.0)
    assert run.set_mode("GUIDED")
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert run.until(run.armed, 2.0)
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == M.MAV_RESULT_ACCEPTED
    assert run.until(lambda: abs(run.rel_alt() - alt_m) < 0.15 and np.linalg.norm(run.sim.truth().v_ned_mps) < 0.2,
                     20.0)


def test_thesis_scenario_over_udp(ls):
    """Arm, take off to 4 m, fly the thesis's square in AUTO, GUIDED BODY_OFFSET_NED move,
    CONDITION_YAW relative, RTL and land, disarm."""
    run = ls
    takeoff(run, 4.0)
    assert run.client.conn.WIRE_PROTOCOL_VERSION == "2.0"     # the vehicle speaks MAVLink 2
    hb = run.hb()
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    t = run.sim.truth()
    assert abs(-t.p_ned_m[2] - 4.05) < 0.15

    home = run.sim.home
    wps = square_mission(home.lat_deg, home.lon_deg)
    assert upload(run, wps) == M.MAV_MISSION_ACCEPTED
    # download it back: item 0 is home, the rest round-trip exactly
    run.mav.mission_request_list_send(1, 1)
    assert run.until(lambda: "MISSION_COUNT" in run.client.last, 2.0)
    assert run.client.last["MISSION_COUNT"].count == 6
    got = {}
    for seq in range(6):
        run.mav.mission_request_int_send(1, 1, seq)
        assert run.until(lambda: any(m.seq == seq for m in run.client.of("MISSION_ITEM_INT")), 2.0)
        got[seq] = [m for m in run.client.of("MISSION_ITEM_INT") if m.seq == seq][-1]
    run.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED)
    assert abs(got[0].x / 1e7 - run.sim.ap.home_lat_deg) < 1e-7 and got[0].frame == M.MAV_FRAME_GLOBAL
    for seq in range(1, 6):
        assert got[seq].x == int(round(wps[seq - 1][0] * 1e7)) and got[seq].y == int(round(wps[seq - 1][1] * 1e7))
        assert got[seq].z == pytest.approx(4.0)

    # MISSION_SET_CURRENT answers with MISSION_CURRENT (seq, total = items after home)
    run.mav.mission_set_current_send(1, 1, 3)
    assert run.until(lambda: any(m.seq == 3 for m in run.client.of("MISSION_CURRENT")), 2.0)
    assert run.client.of("MISSION_CURRENT")[-1].total == 5
    run.mav.mission_set_current_send(1, 1, 1)
    assert run.until(lambda: run.client.of("MISSION_CURRENT")[-1].seq == 1, 2.0)

    # fly it in AUTO: every waypoint reached in order, at the right place
    reached_at: dict[int, np.ndarray] = {}
    assert run.set_mode("AUTO")

    def all_reached() -> bool:
        for m in run.client.of("MISSION_ITEM_REACHED"):
            reached_at.setdefault(m.seq, run.sim.truth().p_ned_m.copy())
        return 5 in reached_at
    assert run.until(all_reached, 90.0)
    assert sorted(reached_at) == [1, 2, 3, 4, 5]
    corners = [(4, -4), (4, 4), (-4, 4), (-4, -4), (4, -4)]
    for seq, (n, e) in enumerate(corners, start=1):
        p = reached_at[seq]
        assert math.hypot(p[0] - n, p[1] - e) < 0.5, (seq, p)
        assert abs(-p[2] - 4.05) < 0.3
    assert max(abs(m.seq) for m in run.client.of("MISSION_ITEM_REACHED")) == 5

    # GUIDED: move 3 m forward and 2 m right of the current position and heading
    assert run.set_mode("GUIDED")
    run.sim.run_for(2.0)
    t0 = run.sim.truth()
    _, _, yaw0 = frames.attitude_from_R_ned_body(t0.R_ned_body)
    mask = 0b110111111000  # position only, ignore yaw and yaw rate
    run.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_BODY_OFFSET_NED, mask, 3.0, 2.0, 0.0,
                                               0, 0, 0, 0, 0, 0, 0, 0)
    expect = t0.p_ned_m + frames.rot_z(yaw0) @ np.array([3.0, 2.0, 0.0])
    assert run.until(lambda: np.linalg.norm(run.sim.truth().p_ned_m - expect) < 0.15 and
                     np.linalg.norm(run.sim.truth().v_ned_mps) < 0.1, 20.0)

    # CONDITION_YAW relative +90 deg (clockwise) at 30 deg/s
    _, _, yaw1 = frames.attitude_from_R_ned_body(run.sim.truth().R_ned_body)
    assert run.command(M.MAV_CMD_CONDITION_YAW, 90, 30, 1, 1) == M.MAV_RESULT_ACCEPTED
    run.sim.run_for(1.0)
    _, _, yaw_mid = frames.attitude_from_R_ned_body(run.sim.truth().R_ned_body)
    assert 10 < math.degrees(frames.wrap_pi(yaw_mid - yaw1)) < 50    # turning at about 30 deg/s
    run.sim.run_for(4.0)
    _, _, yaw2 = frames.attitude_from_R_ned_body(run.sim.truth().R_ned_body)
    assert math.degrees(frames.wrap_pi(yaw2 - yaw1)) == pytest.approx(90.0, abs=2.0)

    # RTL: climbs to RTL_ALT, returns, lands at home and disarms
    assert run.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    assert run.until(lambda: run.hb().custom_mode == 6, 2.0)
    peak = [0.0]

    def landed_disarmed() -> bool:
        peak[0] = max(peak[0], -run.sim.truth().p_ned_m[2])
        return not run.armed()
    assert run.until(landed_disarmed, 60.0)
    t = run.sim.truth()
    assert peak[0] == pytest.approx(6.05, abs=0.3)
    assert math.hypot(t.p_ned_m[0], t.p_ned_m[1]) < 0.3
    assert abs(t.p_ned_m[2] + 0.05) < 0.05
    texts = [m.text for m in run.client.of("STATUSTEXT")]
    assert "Land complete" in texts and any(s.startswith("Disarming motors") for s in texts)


def test_denials_and_bad_input():
    run = Lockstep(world(boot_s=2.0, ekf_ready_s=4.0))
    try:
        # start-up: arming fails, a mode change is ignored (no ACK, HEARTBEAT unchanged)
        assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        run.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        run.sim.run_for(1.2)
        run.pump()
        assert run.hb().custom_mode == 0
        assert not [m for m in run.client.of("COMMAND_ACK") if m.command == M.MAVLINK_MSG_ID_SET_MODE]
        # little streams until asked
        assert "GLOBAL_POSITION_INT" not in run.client.last and "SYS_STATUS" not in run.client.last
        assert run.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYS_STATUS, 200000) == M.MAV_RESULT_ACCEPTED
        assert run.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 500000) == M.MAV_RESULT_ACCEPTED
        assert run.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == M.MAV_RESULT_FAILED
        run.sim.run_for(0.3)
        run.pump()
        assert not run.client.last["SYS_STATUS"].onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
        # take-off while disarmed: FAILED (Mode::do_user_takeoff returns false, ArduCopter/takeoff.cpp);
        # unknown command: UNSUPPORTED
        assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4) == M.MAV_RESULT_FAILED
        assert run.command(M.MAV_CMD_DO_DIGICAM_CONTROL) == M.MAV_RESULT_UNSUPPORTED
        assert run.until(lambda: run.sim.ap.booted, 3.0)
        run.sim.run_for(0.3)
        run.pump()
        assert run.client.last["SYS_STATUS"].onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
        assert not run.client.last["SYS_STATUS"].onboard_control_sensors_health & M.MAV_SYS_STATUS_AHRS
        assert run.client.last["EKF_STATUS_REPORT"].flags & M.EKF_CONST_POS_MODE
        # GUIDED while disarmed is allowed (Copter::set_mode ignores checks while disarmed), but
        # arming in it needs a position (AP_Arming_Copter::mandatory_gps_checks): FAILED, and
        # SYS_STATUS's pre-arm bit says so, until the EKF uses GPS
        assert run.set_mode("GUIDED")
        assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        run.sim.run_for(0.6)
        run.pump()
        assert not run.client.last["SYS_STATUS"].onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        assert run.until(lambda: run.sim.ap.ekf_ready, 3.0)
        run.sim.run_for(0.6)
        run.pump()
        assert run.client.last["EKF_STATUS_REPORT"].flags & M.EKF_POS_HORIZ_ABS
        assert run.client.last["SYS_STATUS"].onboard_control_sensors_health & M.MAV_SYS_STATUS_AHRS
        assert run.client.last["SYS_STATUS"].onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        # out of range: altitude -5 FAILED ("can't takeoff downwards"), latitude 200 DENIED, never obeyed
        assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, -5) == M.MAV_RESULT_FAILED
        assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3) == M.MAV_RESULT_ACCEPTED
        assert run.until(lambda: -run.sim.truth().p_ned_m[2] > 2.9, 10.0)
        run.sim.run_for(2.0)
        p0 = run.sim.truth().p_ned_m.copy()
        n0 = len(run.client.log)
        run.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                 -1, 0, 0, 0, int(200e7), int(149e7), 5.0)
        assert run.until(lambda: any(m.get_type() == "COMMAND_ACK" for m in run.client.log[n0:]), 2.0)
        ack = [m for m in run.client.log[n0:] if m.get_type() == "COMMAND_ACK"][0]
        assert ack.command == M.MAV_CMD_DO_REPOSITION and ack.result == M.MAV_RESULT_DENIED
        run.mav.set_position_target_global_int_send(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
                                                    int(200e7), int(149e7), 5.0, 0, 0, 0, 0, 0, 0, 0, 0)
        lat, lon = geodesy.offset_ned(run.sim.home.lat_deg, run.sim.home.lon_deg, 2.0, 0.0)
        run.mav.set_position_target_global_int_send(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
                                                    int(lat * 1e7), int(lon * 1e7), -5.0, 0, 0, 0, 0, 0, 0, 0, 0)
        # garbage and a corrupted frame are dropped without harm
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rng = np.random.default_rng(0)
        for _ in range(20):
            raw.sendto(rng.integers(0, 256, 80, dtype=np.uint8).tobytes(), run.sim.endpoint.link.sock.getsockname())
        good = run.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0).pack(run.mav)
        bad = bytearray(good)
        bad[-1] ^= 0xFF
        raw.sendto(bytes(bad), run.sim.endpoint.link.sock.getsockname())
        raw.close()
        run.sim.run_for(3.0)
        assert np.linalg.norm(run.sim.truth().p_ned_m - p0) < 0.2
        assert run.sim.endpoint.bad_messages > 0 and run.sim.ap.armed
        # disarming in flight FAILS unless forced; the link still works after the garbage
        assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_FAILED
        # a mission item out of range is refused with the MAV_MISSION_RESULT of the field
        assert upload(run, [(200.0, 149.0, 4.0)]) == M.MAV_MISSION_INVALID_PARAM5_X
        assert upload(run, [(run.sim.home.lat_deg, run.sim.home.lon_deg, -5.0)]) == M.MAV_MISSION_INVALID_PARAM7
        # parameters: read, set in range, refuse out of range
        run.mav.param_set_send(1, 1, b"WPNAV_SPEED", 300.0, M.MAV_PARAM_TYPE_REAL32)
        assert run.until(lambda: "PARAM_VALUE" in run.client.last, 2.0)
        assert run.client.last["PARAM_VALUE"].param_value == pytest.approx(300.0)
        assert run.sim.ap.spec.wpnav_speed_mps == pytest.approx(3.0)
        run.mav.param_set_send(1, 1, b"WPNAV_SPEED", -5.0, M.MAV_PARAM_TYPE_REAL32)
        run.sim.run_for(0.3)
        run.pump()
        assert run.client.last["PARAM_VALUE"].param_value == pytest.approx(300.0)
        run.mav.param_request_list_send(1, 1)
        run.sim.run_for(0.3)
        run.pump()
        names = {m.param_id for m in run.client.of("PARAM_VALUE")}
        assert {"WPNAV_SPEED", "RTL_ALT", "PLND_TYPE", "FS_GCS_ENABLE"} <= names
    finally:
        run.close()


def test_default_boot_refuses_takeoff_until_ekf_uses_gps():
    """ArduCopter's start-up at speedup 1: arming in STABILIZE is accepted ~20 s after boot
    (GPS fix, home), in GUIDED only once the EKF uses GPS (~40 s,
    AP_Arming_Copter::mandatory_gps_checks "Need Position Estimate"), and then the take-off too."""
    run = Lockstep(WorldConfig.model_validate({"seed": 1}))
    try:
        ap = run.sim.ap
        assert (ap.spec.boot_s, ap.spec.ekf_ready_s) == (20.0, 40.0)
        run.sim.run_for(15.0)
        assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        assert not run.set_mode("GUIDED", timeout_s=2.5)         # ignored during start-up
        run.sim.run_for(21.0 - run.sim.time_s)
        assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED    # STABILIZE
        assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4) == M.MAV_RESULT_FAILED
        assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
        assert run.set_mode("GUIDED")
        assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        run.sim.run_for(39.0 - run.sim.time_s)
        assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        run.sim.run_for(40.5 - run.sim.time_s)
        assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4) == M.MAV_RESULT_ACCEPTED
    finally:
        run.close()


def test_mission_upload_and_download_under_packet_loss():
    """20% of datagrams lost both ways: a retrying client still uploads and reads back the mission."""
    port = free_port()
    client = Client(port)
    es = EmbeddedSim(world(), connection=f"udpout:127.0.0.1:{port}", speedup=5.0, packet_loss=0.2, camera=False)
    try:
        es.start()
        conn = client.conn
        assert conn.wait_heartbeat(timeout=10) is not None
        home = es.home
        wps = square_mission(home.lat_deg, home.lon_deg)
        items = [(home.lat_deg, home.lon_deg, 0.0)] + wps

        def send_item(seq: int) -> None:
            lat, lon, alt = items[seq]
            frame = M.MAV_FRAME_GLOBAL if seq == 0 else M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            conn.mav.mission_item_int_send(1, 1, seq, frame, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                           int(round(lat * 1e7)), int(round(lon * 1e7)), alt)

        deadline = time.monotonic() + 40.0
        acked, last_progress = None, 0.0
        while acked is None and time.monotonic() < deadline:
            if time.monotonic() - last_progress > 1.5:         # nothing heard: (re)start with MISSION_COUNT
                conn.mav.mission_count_send(1, 1, len(items))
                last_progress = time.monotonic()
            m = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True,
                                timeout=0.3)
            if m is None:
                continue
            last_progress = time.monotonic()
            if m.get_type() == "MISSION_ACK":
                acked = m.type
            else:
                send_item(m.seq)
        assert acked == M.MAV_MISSION_ACCEPTED
        # download with retries (legacy MISSION_REQUEST for a change: answered with MISSION_ITEM)
        count = None
        while count is None and time.monotonic() < deadline:
            conn.mav.mission_request_list_send(1, 1)
            m = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=0.5)
            count = m.count if m else None
        assert count == len(items)
        got = {}
        while len(got) < count and time.monotonic() < deadline:
            seq = min(set(range(count)) - set(got))
            conn.mav.mission_request_send(1, 1, seq)
            m = conn.recv_match(type="MISSION_ITEM", blocking=True, timeout=0.5)
            if m is not None:
                got[m.seq] = m
        assert len(got) == count
        for seq in range(1, count):   # MISSION_ITEM carries float32 degrees: ~1e-5 deg resolution
            assert got[seq].x == pytest.approx(items[seq][0], abs=2e-5)
            assert got[seq].y == pytest.approx(items[seq][1], abs=2e-5)
        link = es.sim.endpoint.link
        lost_in = link.dropped_in / max(link.dropped_in + link.received, 1)
        lost_out = link.dropped_out / max(link.dropped_out + link.sent, 1)
        assert 0.05 < lost_in < 0.4 and 0.1 < lost_out < 0.3
        assert es.error is None
    finally:
        es.stop()
        client.close()


def test_embedded_sim_threaded_takeoff_and_frames():
    """The background-thread simulator at a speedup: real time passes, take-off works, frames come."""
    port = free_port()
    client = Client(port)
    es = EmbeddedSim(world(), connection=f"udpout:127.0.0.1:{port}", speedup=8.0, camera=True)
    try:
        es.start()
        conn = client.conn
        assert conn.wait_heartbeat(timeout=10) is not None
        t_wall = time.monotonic()
        t_sim = es.time_s
        deadline = time.monotonic() + 30
        while not es.sim.ap.ekf_ready and time.monotonic() < deadline:
            time.sleep(0.05)
        while es.truth().mode != "GUIDED" and time.monotonic() < deadline:
            conn.set_mode("GUIDED")
            time.sleep(0.2)
        conn.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5).result == M.MAV_RESULT_ACCEPTED
        conn.mav.command_long_send(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 3.0)
        assert conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5).result == M.MAV_RESULT_ACCEPTED
        while -es.truth().p_ned_m[2] < 2.9 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert -es.truth().p_ned_m[2] >= 2.9
        rate = (es.time_s - t_sim) / (time.monotonic() - t_wall)
        assert rate < 8.8        # pacing: sim time never runs faster than the speedup
        f = es.latest_frame()
        assert f is not None and f.image.dtype == np.uint8
        cam = es.camera_model()
        assert f.image.shape == (cam.height, cam.width, 3)
        assert abs(f.time_s - es.time_s) < 1.0
    finally:
        es.stop()
        es.stop()   # idempotent
        client.close()



def test_stock_mavproxy_arms_takes_off_and_flies_a_waypoint_file():
    """MAVProxy from PyPI (if installed): wp load, GUIDED, arm throttle, takeoff 4, AUTO."""
    import importlib.util
    import shutil
    import sys
    from pathlib import Path

    exe = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
    if not Path(exe).exists():
        pytest.skip("MAVProxy is not installed (pip install MAVProxy); see bench/mavproxy_sim.py")
    path = Path(__file__).resolve().parents[2] / "bench" / "mavproxy_sim.py"
    spec = importlib.util.spec_from_file_location("mavproxy_sim", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.fly(speedup=8.0, timeout_s=90.0)
    assert r["took_off"] and r["missions_items"] == 5, r
    assert r["reached_last_wp"], r
    assert r["max_alt_m"] == pytest.approx(4.05, abs=0.4)


def _settle(run: Lockstep, expect: np.ndarray, timeout_s: float = 20.0, tol: float = 0.15) -> bool:
    return run.until(lambda: np.linalg.norm(run.sim.truth().p_ned_m - expect) < tol and
                     np.linalg.norm(run.sim.truth().v_ned_mps) < 0.1, timeout_s)


def test_guided_frames_type_mask_and_landing_target(ls):
    """SET_POSITION_TARGET_LOCAL_NED in every frame ArduCopter takes, with its type_mask
    semantics; SET_POSITION_TARGET_GLOBAL_INT; then LAND onto a LANDING_TARGET (BODY_FRD)."""
    run = ls
    takeoff(run, 4.0)
    mav = run.mav
    POS = 0b110111111000             # x y z only
    VEL = 0b110111000111             # vx vy vz only
    POS_YAW = 0b100111111000         # position and yaw
    # CONDITION_YAW absolute to 90 deg: nose east, so body frames differ from NED
    assert run.command(M.MAV_CMD_CONDITION_YAW, 90, 0, 0, 0) == M.MAV_RESULT_ACCEPTED
    run.sim.run_for(3.0)
    yaw = frames.attitude_from_R_ned_body(run.sim.truth().R_ned_body)[2]
    assert math.degrees(yaw) == pytest.approx(90, abs=1.5)
    # LOCAL_NED: absolute position from the EKF origin
    mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS, 2.0, 1.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert _settle(run, np.array([2.0, 1.0, -5.0]))
    # a position-only target turns the nose along the way (WP_YAW_BEHAVIOR 2 -> AC_PosControl's yaw
    # follows the desired velocity), undoing CONDITION_YAW, as ArduCopter does
    yaw = frames.attitude_from_R_ned_body(run.sim.truth().R_ned_body)[2]
    assert math.degrees(yaw) == pytest.approx(math.degrees(math.atan2(1.0, 2.0)), abs=2.0)
    # LOCAL_OFFSET_NED: offset in NED from the current position (north: the nose turns north)
    p = run.sim.truth().p_ned_m.copy()
    mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_OFFSET_NED, POS, 1.0, 0.0, 1.0,
                                           0, 0, 0, 0, 0, 0, 0, 0)
    assert _settle(run, p + [1.0, 0.0, 1.0])
    yaw = frames.attitude_from_R_ned_body(run.sim.truth().R_ned_body)[2]
    assert math.degrees(yaw) == pytest.approx(0.0, abs=5.0)
    assert run.command(M.MAV_CMD_CONDITION_YAW, 90, 0, 0, 0) == M.MAV_RESULT_ACCEPTED
    run.sim.run_for(3.0)
    # BODY_NED (position also an offset, rotated by the heading): 1.5 m forward = 1.5 m east
    p = run.sim.truth().p_ned_m.copy()
    mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_BODY_NED, POS, 1.5, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert _settle(run, p + [0.0, 1.5, 0.0])
    # BODY_OFFSET_NED with yaw: yaw is relative in body frames (+90 -> heading 180)
    p = run.sim.truth().p_ned_m.copy()
    mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_BODY_OFFSET_NED, POS_YAW, 0.0, -1.0, 0.0,
                                           0, 0, 0, 0, 0, 0, math.pi / 2, 0)
    assert _settle(run, p + [1.0, 0.0, 0.0])
    run.sim.run_for(2.0)
    yaw = frames.attitude_from_R_ned_body(run.sim.truth().R_ned_body)[2]
    assert abs(math.degrees(frames.wrap_pi(yaw - math.pi))) < 2.0
    # velocity only, in the body frame: forward (now south) 1 m/s, stops 3 s after the last one
    mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_BODY_NED, VEL, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0)
    run.sim.run_for(2.0)
    v = run.sim.truth().v_ned_mps
    assert v[0] == pytest.approx(-1.0, abs=0.1) and abs(v[1]) < 0.1
    run.sim.run_for(3.0)
    assert np.linalg.norm(run.sim.truth().v_ned_mps) < 0.1
    # an unsupported frame stops the vehicle where it is (ArduCopter: guided init)
    p = run.sim.truth().p_ned_m.copy()
    mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_GLOBAL, POS, 50, 50, -5, 0, 0, 0, 0, 0, 0, 0, 0)
    run.sim.run_for(2.0)
    assert np.linalg.norm(run.sim.truth().p_ned_m - p) < 0.2
    # GLOBAL_INT, relative altitude
    lat, lon = geodesy.offset_ned(run.sim.home.lat_deg, run.sim.home.lon_deg, -2.0, 3.0)
    mav.set_position_target_global_int_send(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS,
                                            int(round(lat * 1e7)), int(round(lon * 1e7)), 4.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert _settle(run, np.array([-2.0, 3.0, -4.05]), tol=0.2)
    # COMMAND_INT DO_REPOSITION (lat/lon degE7, relative altitude) in GUIDED: ACCEPTED and flown
    lat, lon = geodesy.offset_ned(run.sim.home.lat_deg, run.sim.home.lon_deg, 0.5, 1.0)
    n0 = len(run.client.log)
    mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0,
                         int(round(lat * 1e7)), int(round(lon * 1e7)), 3.0)
    assert run.until(lambda: any(m.get_type() == "COMMAND_ACK" for m in run.client.log[n0:]), 2.0)
    assert [m for m in run.client.log[n0:] if m.get_type() == "COMMAND_ACK"][0].result == M.MAV_RESULT_ACCEPTED
    assert _settle(run, np.array([0.5, 1.0, -3.05]), tol=0.2)
    # streams a ground station asks for
    assert run.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    run.sim.run_for(0.2)
    run.pump()
    hp = run.client.last["HOME_POSITION"]
    assert hp.latitude == int(round(run.sim.ap.home_lat_deg * 1e7))
    # LAND on a target 1 m north, 0.5 m west of the vehicle, told as LANDING_TARGET in BODY_FRD
    target = run.sim.truth().p_ned_m[:2] + [1.0, -0.5]
    assert run.set_mode("LAND")
    while run.armed() and run.sim.time_s < 200:
        t = run.sim.truth()
        rel_frd = t.R_ned_body.T @ (np.array([target[0], target[1], 0.0]) - t.p_ned_m)
        mav.landing_target_send(int(t.time_s * 1e6), 0, M.MAV_FRAME_BODY_FRD, 0, 0, float(np.linalg.norm(rel_frd)),
                                0, 0, float(rel_frd[0]), float(rel_frd[1]), float(rel_frd[2]), [1, 0, 0, 0],
                                M.LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1)
        run.sim.step(24)
        run.pump()
    t = run.sim.truth()
    assert not run.armed()
    assert np.linalg.norm(t.p_ned_m[:2] - target) < 0.15
    assert "PrecLand: Target Found" in [m.text for m in run.client.of("STATUSTEXT")]


@pytest.mark.parametrize("seed", [7, 42])
def test_fuzzed_messages_never_hurt_the_vehicle(ls, seed):
    """Random field values (NaN, inf, huge, negative) in every message the vehicle handles:
    each command still gets an ACK, nothing raises, and the vehicle then flies normally."""
    run = ls
    takeoff(run, 3.0)
    rng = np.random.default_rng(seed)
    specials = [math.nan, math.inf, -math.inf, 1e30, -1e30, -5.0, 0.0, 200.0, 361.0]

    def f() -> float:
        return float(rng.choice(specials)) if rng.random() < 0.6 else float(rng.normal(0, 100))

    def i32() -> int:
        return int(rng.integers(-2**31, 2**31 - 1))

    cmds = [M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_CONDITION_YAW, M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_DO_CHANGE_SPEED,
            M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_DO_SET_MISSION_CURRENT,
            M.MAV_CMD_DO_SET_HOME, M.MAV_CMD_MISSION_START, 31337]
    mav = run.mav
    n_cmd = 0
    for k in range(300):
        kind = k % 6
        if kind == 0:
            mav.command_long_send(1, 1, int(rng.choice(cmds)), 0, *[f() for _ in range(7)])
            n_cmd += 1
        elif kind == 1:
            mav.command_int_send(1, 1, int(rng.integers(0, 12)), int(rng.choice(cmds)), 0, 0, *[f() for _ in range(4)],
                                 i32(), i32(), f())
            n_cmd += 1
        elif kind == 2:
            mav.set_position_target_local_ned_send(0, 1, 1, int(rng.choice([1, 7, 8, 9, 12])),
                                                   int(rng.integers(0, 4096)), *[f() for _ in range(11)])
        elif kind == 3:
            mav.set_position_target_global_int_send(0, 1, 1, int(rng.choice([0, 3, 5, 6, 10, 11, 2])),
                                                    int(rng.integers(0, 4096)), i32(), i32(), *[f() for _ in range(9)])
        elif kind == 4:
            mav.landing_target_send(0, 0, int(rng.choice([12, 1])), f(), f(), f(), f(), f(), f(), f(), f(),
                                    [f(), f(), f(), f()], 2, int(rng.integers(0, 2)))
        else:
            mav.param_set_send(1, 1, rng.choice([b"WPNAV_SPEED", b"RTL_ALT", b"ANGLE_MAX", b"NOPE"]), f(),
                               M.MAV_PARAM_TYPE_REAL32)
        if k % 10 == 9:
            run.sim.step(3)
    run.sim.run_for(1.0)
    run.pump()
    # the fuzz may have slowed the HEARTBEAT stream (a legal request): ask for 1 Hz again
    assert run.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, 1e6) == M.MAV_RESULT_ACCEPTED
    acks = [m for m in run.client.log if m.get_type() == "COMMAND_ACK"]
    assert len(acks) >= n_cmd * 0.95          # (DO_SET_MODE is not in the mix, so every command answers)
    assert run.sim.endpoint.bad_messages == 0 and not run.sim.endpoint.errors, list(run.sim.endpoint.errors)
    # whatever state it was left in, a client can still take control: GUIDED, go somewhere, land
    assert np.all(np.isfinite(run.sim.truth().p_ned_m))
    assert run.armed() and run.sim.ap.mode.name == "GUIDED"
    if run.sim.ap.landed:      # a fuzzed descent can put it on the ground: GUIDED then needs a take-off
        assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == M.MAV_RESULT_ACCEPTED
    run.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 1.0, 1.0, -3.0,
                                               0, 0, 0, 0, 0, 0, 0, 0)
    assert _settle(run, np.array([1.0, 1.0, -3.0]), timeout_s=60.0, tol=0.3)
    p_land = run.sim.truth().p_ned_m[:2].copy()
    assert run.set_mode("LAND")
    assert run.until(lambda: not run.armed(), 60.0)
    assert np.linalg.norm(run.sim.truth().p_ned_m[:2] - p_land) < 0.2

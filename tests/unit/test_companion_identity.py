"""fly as an onboard computer (issue 20): its ids, which heartbeat is the target, whose answers are
taken, the vehicle check, the signing key and the pre-flight verdicts. Real UDP on 127.0.0.1 with a
plain pymavlink peer where a link is needed."""

from __future__ import annotations

import hashlib
import socket
import time

import pytest

from markercli.config import MissionConfig
from markercli.errors import InputError, LinkError
from markercli.mavlink import identity, signing
from markercli.mavlink.identity import AutopilotVersion, Identity
from markercli.mavlink_link import VehicleLink, mavlink as M
from markercli import preflight
from pymavlink import mavutil


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def port():
    return _free_port()


def _peer(port: int, sysid: int, compid: int):
    return mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=compid)


def _hb(conn, mav_type=M.MAV_TYPE_QUADROTOR, autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA, mode=4):
    conn.mav.heartbeat_send(mav_type, autopilot, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, M.MAV_STATE_STANDBY)


def test_the_target_is_the_autopilot_not_a_ground_station_or_companion(port):
    link = VehicleLink(f"udpin:127.0.0.1:{port}", link_timeout_s=5.0)
    gcs, companion, ap = _peer(port, 255, 190), _peer(port, 7, 191), _peer(port, 7, 1)
    try:
        _hb(gcs, M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID)
        _hb(companion, M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID)
        # a camera of the vehicle that wrongly claims an autopilot: not component 1
        cam = _peer(port, 7, M.MAV_COMP_ID_CAMERA)
        _hb(cam)
        time.sleep(0.1)
        link.poll()
        assert link.target_system == 0
        _hb(ap)
        link.connect(timeout_s=5)
        assert (link.target_system, link.target_component) == (7, 1)
        # fly is the vehicle's onboard computer: its system id, component 191
        assert (link.conn.mav.srcSystem, link.conn.mav.srcComponent) == (7, M.MAV_COMP_ID_ONBOARD_COMPUTER)
        link.sleep(1.5)  # one heartbeat a vehicle second
        hb = ap.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert hb.get_srcSystem() == 7 and (hb.type, hb.autopilot) == (M.MAV_TYPE_ONBOARD_CONTROLLER,
                                                                         M.MAV_AUTOPILOT_INVALID)
        cam.close()
    finally:
        for c in (link, gcs, companion, ap):
            c.close()


def test_acks_for_another_station_are_not_taken(port):
    link = VehicleLink(f"udpin:127.0.0.1:{port}", link_timeout_s=5.0)
    ap = _peer(port, 1, 1)
    try:
        _hb(ap)
        link.connect(timeout_s=5)
        ap.mav.command_ack_send(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
        ap.mav.command_ack_send(M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_ACCEPTED, 0, 0, 1, 191)
        ap.mav.mission_request_int_send(255, 190, 0, M.MAV_MISSION_TYPE_MISSION)
        time.sleep(0.1)
        link.poll()
        got = [(m.get_type(), getattr(m, "command", None)) for m in link.protocol]
        assert got == [("COMMAND_ACK", M.MAV_CMD_NAV_TAKEOFF)]
    finally:
        link.close()
        ap.close()


@pytest.mark.parametrize("mav_type, autopilot, words", [
    (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, "vehicle 1 is PX4 (MAV_TYPE QUADROTOR)"),
    (M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA, "vehicle 1 is ArduPilot ArduPlane (MAV_TYPE FIXED_WING)"),
    (M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA, "vehicle 1 is ArduPilot Rover (MAV_TYPE GROUND_ROVER)"),
    (M.MAV_TYPE_HELICOPTER, M.MAV_AUTOPILOT_ARDUPILOTMEGA, "traditional helicopter"),
])
def test_other_vehicles_are_refused_in_one_line_before_any_command(port, mav_type, autopilot, words):
    link = VehicleLink(f"udpin:127.0.0.1:{port}", link_timeout_s=5.0)
    ap = _peer(port, 1, 1)
    try:
        _hb(ap, mav_type, autopilot)
        with pytest.raises(LinkError, match="fly flies only ArduCopter multicopters") as e:
            link.connect(timeout_s=5)
        assert words in str(e.value) and len(str(e.value).splitlines()) == 1
        time.sleep(0.1)
        sent = set()
        while (m := ap.recv_match(blocking=False)) is not None:
            sent.add(m.get_type())
        assert sent <= {"HEARTBEAT", "BAD_DATA"}
    finally:
        link.close()
        ap.close()


@pytest.mark.parametrize("t", [M.MAV_TYPE_QUADROTOR, M.MAV_TYPE_HEXAROTOR, M.MAV_TYPE_OCTOROTOR,
                               M.MAV_TYPE_TRICOPTER, M.MAV_TYPE_COAXIAL, M.MAV_TYPE_DODECAROTOR])
def test_any_arducopter_multicopter_is_flown(t):
    assert identity.vehicle_refusal(M.MAV_AUTOPILOT_ARDUPILOTMEGA, t, 1) is None


def test_ids_that_pose_as_the_ground_station_or_autopilot_are_refused():
    with pytest.raises(InputError, match="ground station's id"):
        Identity(255).check()
    with pytest.raises(InputError, match="autopilot's own component"):
        Identity(None, 1).check()
    Identity(3, 191).check()


def test_autopilot_version_decoding():
    class V:  # AUTOPILOT_VERSION as ArduCopter 4.5.7 official sends it
        flight_sw_version = (4 << 24) | (5 << 16) | (7 << 8) | 255
        capabilities = M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    v = AutopilotVersion.from_message(V)
    assert v.version == "4.5.7" and v.major == 4
    assert v.missing() == ["SET_POSITION_TARGET_GLOBAL_INT", "COMMAND_INT"]
    assert preflight.check_version(v)[0].level == "refuse"


# ---- signing ---------------------------------------------------------------------------------


def test_the_key_is_sha256_of_the_passphrase_as_mavproxy_makes_it(tmp_path):
    assert signing.key_from_passphrase("correct horse") == hashlib.sha256(b"correct horse").digest()
    k = tmp_path / "key"
    k.write_text("correct horse\n")
    k.chmod(0o600)
    assert signing.load_key_file(k) == hashlib.sha256(b"correct horse").digest()
    k.chmod(0o640)
    with pytest.raises(InputError, match=r"readable by others \(mode 0640\): chmod 600"):
        signing.load_key_file(k)
    k.chmod(0o600)
    k.write_text("\n")
    with pytest.raises(InputError, match="empty"):
        signing.load_key_file(k)


def test_signed_link_refuses_a_vehicle_signing_with_another_key(port):
    link = VehicleLink(f"udpin:127.0.0.1:{port}", link_timeout_s=5.0, signing_key=signing.key_from_passphrase("a"))
    link.min_wall_s = 0.1
    ap = _peer(port, 1, 1)
    ap.setup_signing(signing.key_from_passphrase("b"), sign_outgoing=True)
    try:
        for _ in range(4):
            _hb(ap)
        with pytest.raises(LinkError, match="vehicle 1 ignores fly: its HEARTBEATs are signed with another key"):
            link.connect(timeout_s=5)
        assert link.target_system == 0
    finally:
        link.close()
        ap.close()


# ---- pre-flight verdicts ---------------------------------------------------------------------

ARDUCOPTER_DEFAULTS = {"FS_GCS_ENABLE": 0, "FS_THR_ENABLE": 1, "PLND_ENABLED": 0, "PLND_TYPE": 0, "FENCE_ENABLE": 0,
                       "FENCE_TYPE": 7, "FENCE_ALT_MAX": 100, "FENCE_RADIUS": 300, "WPNAV_SPEED": 1000,
                       "RTL_ALT": 1500}


def _levels(findings):
    return {f.param: f.level for f in findings}


def test_preflight_on_arducopter_defaults():
    f = preflight.check(ARDUCOPTER_DEFAULTS, MissionConfig(), land=False)
    assert _levels(f) == {"FS_GCS_ENABLE": "warn", "FS_THR_ENABLE": "ok", "FENCE_ENABLE": "warn",
                          "WPNAV_SPEED": "ok", "RTL_ALT": "ok"}
    assert not preflight.refusals(f)


def test_preflight_refuses_land_without_precision_landing():
    m = MissionConfig()
    assert preflight.refusals(preflight.check(ARDUCOPTER_DEFAULTS, m, land=True))[0].param == "PLND_ENABLED"
    p = {**ARDUCOPTER_DEFAULTS, "PLND_ENABLED": 1, "PLND_TYPE": 2}
    assert preflight.refusals(preflight.check(p, m, land=True))[0].param == "PLND_TYPE"
    p["PLND_TYPE"] = 1
    assert not preflight.refusals(preflight.check(p, m, land=True))


def test_preflight_fence_and_speeds():
    m = MissionConfig(altitude_m=4.0, speed_mps=2.0, square_side_m=8.0)
    p = {**ARDUCOPTER_DEFAULTS, "FENCE_ENABLE": 1, "FENCE_TYPE": 3, "FENCE_ALT_MAX": 3.0, "FENCE_RADIUS": 5.0,
         "WPNAV_SPEED": 150, "RTL_ALT": 400}
    f = preflight.check(p, m, land=False)
    assert {x.param for x in preflight.refusals(f)} == {"FENCE_ALT_MAX", "FENCE_RADIUS"}
    assert _levels(f)["WPNAV_SPEED"] == "warn" and _levels(f)["RTL_ALT"] == "warn"  # RTL_ALT 4 m > fence 3 m
    p.update(FENCE_ALT_MAX=30.0, FENCE_RADIUS=50.0, WPNAV_SPEED=500, FS_GCS_ENABLE=1)
    f = preflight.check(p, m, land=False)
    assert not preflight.refusals(f) and all(x.level == "ok" for x in f)
    missing = preflight.check({}, m, land=False)
    assert all(x.level == "warn" for x in missing) and len(missing) == 5


def test_signed_link_never_takes_a_wrongly_signed_heartbeat_for_the_vehicles(port):
    key = signing.key_from_passphrase("a")
    link = VehicleLink(f"udpin:127.0.0.1:{port}", link_timeout_s=5.0, signing_key=key)
    ap, spoofer = _peer(port, 1, 1), _peer(port, 1, 1)
    ap.setup_signing(key, sign_outgoing=True)
    spoofer.setup_signing(signing.key_from_passphrase("b"), sign_outgoing=True)
    try:
        _hb(ap)
        link.connect(timeout_s=5)
        assert link.mode == "GUIDED" and link.vehicle_signs
        _hb(spoofer, mode=6)  # RTL, from the vehicle's ids but not its key
        time.sleep(0.1)
        link.poll()
        assert link.mode == "GUIDED" and len(link.refused_heartbeats) == 1
    finally:
        for c in (link, ap, spoofer):
            c.close()

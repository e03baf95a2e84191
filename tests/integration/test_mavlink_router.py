"""The MAVLink router over real UDP on 127.0.0.1: the simulator on one side, a mission client and a
ground station on the other; both see the vehicle, and both reach it."""

from __future__ import annotations

import os
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from sim.config import WorldConfig  # noqa: E402
from markercli.errors import InputError  # noqa: E402
from markercli.mavlink_router import MavlinkRouter  # noqa: E402
from sim.runner import EmbeddedSim  # noqa: E402

M = mavutil.mavlink
FAST = {"boot_s": 1.0, "ekf_ready_s": 2.0}


def _pump(conn, seen: dict, until, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() != "BAD_DATA":
            seen.setdefault(m.get_type(), []).append(m)
        if until():
            return True
    return False


def test_ground_station_sees_the_vehicle_and_its_mode_change_reaches_the_mission():
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=254, source_component=190)
    gcs_port = gcs.port.getsockname()[1]
    router = MavlinkRouter("udpin:127.0.0.1:0", [f"udpout:127.0.0.1:{gcs_port}"])
    es = EmbeddedSim(WorldConfig.model_validate({"seed": 3, "sim": FAST}),
                     connection=f"udpout:127.0.0.1:{router.vehicle_port}", speedup=4.0, camera=False)
    client = mavutil.mavlink_connection(router.client_connection, source_system=255, source_component=190)
    try:
        router.start()
        es.start()
        mine: dict = {}
        theirs: dict = {}
        client.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert _pump(client, mine, lambda: "HEARTBEAT" in mine)
        client.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000, 0, 0, 0, 0, 0)
        assert _pump(gcs, theirs, lambda: "HEARTBEAT" in theirs and "GLOBAL_POSITION_INT" in theirs)
        # the ground station asks for a mode (RTL, 6) once the vehicle accepts mode changes
        def in_rtl() -> bool:
            hb = [m for m in mine.get("HEARTBEAT", []) if m.get_srcSystem() == 1]
            return bool(hb) and hb[-1].custom_mode == 6

        end = time.monotonic() + 20.0
        while not in_rtl() and time.monotonic() < end:
            gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
            _pump(client, mine, in_rtl, timeout_s=0.5)
        assert in_rtl(), "the mission's side never saw the ground station's mode change"
        acks = [m for m in theirs.get("COMMAND_ACK", [])] + [m for m in mine.get("COMMAND_ACK", [])]
        assert any(a.command == M.MAV_CMD_SET_MESSAGE_INTERVAL for a in acks)
        assert router.error is None
    finally:
        es.stop()
        router.close()
        client.close()
        gcs.close()


@pytest.mark.parametrize("bad", ["tcp:127.0.0.1:5760", "udpout:127.0.0.1", "udpout:nohost.invalid:14550",
                                 "14550"])
def test_bad_ground_station_endpoint_is_one_line(bad):
    with pytest.raises(InputError) as exc:
        MavlinkRouter("udpin:127.0.0.1:0", [bad])
    assert "--gcs" in str(exc.value) and "\n" not in str(exc.value)


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _until_text(conn, text: str, timeout_s: float = 10.0) -> list:
    """Every message `conn` gets up to (and with) the STATUSTEXT `text` (sent after what a check is about:
    one source's packets keep their order through the router, so what is not here did not come)."""
    got = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is None or m.get_type() == "BAD_DATA":
            continue
        got.append(m)
        if m.get_type() == "STATUSTEXT" and m.text == text:
            return got
    raise AssertionError(f"{text!r} never came; got {[x.get_type() for x in got]}")


def _types_from(msgs, sysid: int) -> list[str]:
    return [m.get_type() for m in msgs if m.get_srcSystem() == sysid]


def test_two_ground_stations_get_what_is_theirs_and_duplicates_are_dropped():
    """A vehicle (sysid 1), two stations (254: the router sends to it; 253: it sends first) and the mission's
    link (255), all real pymavlink peers on 127.0.0.1: answers go to the station they name, broadcasts to all,
    a station's command to the vehicle only, nothing back to its sender, a packet sent twice arrives once."""
    a = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=254, source_component=190)
    b_port = _free_udp_port()
    router = MavlinkRouter("udpin:127.0.0.1:0", [f"udpout:127.0.0.1:{a.port.getsockname()[1]}",
                                                 f"udpin:127.0.0.1:{b_port}"])
    b = mavutil.mavlink_connection(f"udpout:127.0.0.1:{b_port}", source_system=253, source_component=190)
    client = mavutil.mavlink_connection(router.client_connection, source_system=255, source_component=190)
    vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{router.vehicle_port}", source_system=1,
                                         source_component=1)
    stations = {"a": a, "b": b, "client": client}
    try:
        router.start()
        vehicle.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
        assert a.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None  # a answers to its sender
        for c in stations.values():  # each says who it is (the router learns their ids)
            c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        seen_by_vehicle = _pump_until_sources(vehicle, {253, 254, 255})
        assert not [m for m in seen_by_vehicle if m.get_srcSystem() == 1]  # no echo to the vehicle
        vehicle.mav.statustext_send(M.MAV_SEVERITY_INFO, b"ready")
        for c in stations.values():
            _until_text(c, "ready")
        # the vehicle's answers: to 254/190 only, to system 253 (any component) only, then a broadcast
        vehicle.mav.command_ack_send(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED, 0, 0, 254, 190)
        vehicle.mav.command_ack_send(M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_ACCEPTED, 0, 0, 253, 0)
        vehicle.mav.command_ack_send(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_RESULT_ACCEPTED, 0, 0, 0, 0)
        vehicle.mav.statustext_send(M.MAV_SEVERITY_INFO, b"acks sent")
        acks = {n: [m.command for m in _until_text(c, "acks sent") if m.get_type() == "COMMAND_ACK"]
                for n, c in stations.items()}
        assert acks == {"a": [M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_RETURN_TO_LAUNCH],
                        "b": [M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_NAV_RETURN_TO_LAUNCH],
                        "client": [M.MAV_CMD_NAV_RETURN_TO_LAUNCH]}
        # station a's command goes to the vehicle only; its heartbeat to everyone but a; sent twice: once
        a.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                0, 0, 0, 0, 0, 0)
        twice = a.mav.statustext_encode(M.MAV_SEVERITY_INFO, b"from a").pack(a.mav)
        a.write(twice)
        a.write(twice)
        got = _until_text(vehicle, "from a")
        assert [m.command for m in got if m.get_type() == "COMMAND_LONG"] == [M.MAV_CMD_REQUEST_MESSAGE]
        deadline = time.monotonic() + 10.0  # the router may read the second copy after the vehicle got the first
        while router.dedup.dropped == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert router.dedup.dropped == 1
        assert vehicle.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5) is None  # no second copy
        vehicle.mav.statustext_send(M.MAV_SEVERITY_INFO, b"done")
        for name in ("b", "client"):
            msgs = _until_text(stations[name], "done")
            assert _types_from(msgs, 254) == ["STATUSTEXT"], name  # a's broadcast, once; not its command
        assert _types_from(_until_text(a, "done"), 254) == []  # nothing of a's own came back to it
        assert router.error is None
    finally:
        router.close()
        for c in (a, b, client, vehicle):
            c.close()


def _pump_until_sources(conn, sources: set[int], timeout_s: float = 10.0) -> list:
    got = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not sources <= {m.get_srcSystem() for m in got}:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() != "BAD_DATA":
            got.append(m)
    assert sources <= {m.get_srcSystem() for m in got}, [(m.get_type(), m.get_srcSystem()) for m in got]
    return got

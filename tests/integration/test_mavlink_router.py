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

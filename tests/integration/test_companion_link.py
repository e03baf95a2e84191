"""fly's link as an onboard computer beside a ground station on the same link (issue 20).

A real pymavlink ground station (system id 255, component 190) and fly's VehicleLink share one
vehicle through markercli's MAVLink router, as `fly --gcs` wires them. Against the embedded
simulator always, and against ArduCopter SITL when ARDUPILOT_SITL / ARDUPILOT_DEFAULTS name one:

- fly takes the vehicle's system id and component 191; its heartbeats do not keep the vehicle's
  GCS failsafe (FS_GCS_ENABLE 1) alive: once the ground station goes quiet the vehicle says
  "GCS Failsafe" although fly keeps sending HEARTBEATs;
- each COMMAND_ACK reaches the one who asked (the station's to 255/190, fly's to fly);
- fly's mission upload works with the station connected.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from markercli.mavlink.connections import open_connection
from markercli.mavlink.protocol import MissionItem
from markercli.mavlink_link import VehicleLink, mavlink as M
from markercli.mavlink_router import MavlinkRouter

SITL = os.environ.get("ARDUPILOT_SITL")
DEFAULTS = os.environ.get("ARDUPILOT_DEFAULTS")
HOME = (-35.363261, 149.165230, 584.0)


class GroundStation:
    """A pymavlink ground station (255/190) in a thread: HEARTBEATs every `hb_wall_s` until
    :meth:`go_quiet`, and every message it receives kept."""

    def __init__(self, hb_wall_s: float):
        self.conn = open_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        self.port = self.conn.port.getsockname()[1]
        self.hb_wall_s = hb_wall_s
        self.seen: list = []
        self.beating = threading.Event()
        self.beating.set()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if self.beating.is_set() and time.monotonic() >= next_hb:
                with self._lock:
                    self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
                next_hb = time.monotonic() + self.hb_wall_s
            m = self.conn.recv_match(blocking=True, timeout=0.02)
            if m is not None and m.get_type() != "BAD_DATA":
                self.seen.append(m)

    def send_command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        with self._lock:
            self.conn.mav.command_long_send(1, 1, command, 0, *p)

    def acks_to(self, sysid: int, compid: int) -> list:
        return [m for m in list(self.seen) if m.get_type() == "COMMAND_ACK"
                and (m.target_system, m.target_component) == (sysid, compid)]

    def go_quiet(self) -> None:
        self.beating.clear()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()


class _Embedded:
    """The embedded simulator with FS_GCS_ENABLE 1 behind the router."""

    speedup = 4.0

    def __init__(self, router: MavlinkRouter):
        from markercli.config import VehicleConfig
        from sim.config import WorldConfig
        from sim.harness import EmbeddedVehicle

        world = WorldConfig.model_validate({"sim": {"fs_gcs_enable": 1, "fs_gcs_timeout_s": 5.0}})
        self.ev = EmbeddedVehicle(world, VehicleConfig(), speedup=self.speedup)
        self.ev.attach(port=router.vehicle_port)
        self.ev.start()

    def close(self) -> None:
        self.ev.stop()


class _Sitl:
    """ArduCopter SITL (ardupilot_sitl.Sitl) with FS_GCS_ENABLE 1, sending to the router's vehicle port."""

    def __init__(self, router: MavlinkRouter):
        from ardupilot_sitl import Sitl

        home = dict(zip(("lat_deg", "lon_deg", "alt_m"), HOME))
        self.sitl = Sitl({"home": home}, router.vehicle_port, params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5})

    def close(self) -> None:
        self.sitl.close()


def _have_sitl() -> bool:
    return bool(SITL and DEFAULTS and Path(SITL).is_file() and Path(DEFAULTS).is_file())


@pytest.mark.parametrize("backend", [
    "embedded",
    pytest.param("sitl", marks=pytest.mark.skipif(not _have_sitl(), reason="set ARDUPILOT_SITL and ARDUPILOT_DEFAULTS")),
])
def test_fly_beside_a_ground_station(backend):
    speedup = _Embedded.speedup if backend == "embedded" else float(os.environ.get("ARDUPILOT_SPEEDUP", "5"))
    # heartbeats often enough that the station itself never lets the failsafe fire (5 vehicle s)
    gcs = GroundStation(hb_wall_s=0.5 / speedup)
    router = MavlinkRouter("udpin:127.0.0.1:0", [f"udpout:127.0.0.1:{gcs.port}"]).start()
    link = VehicleLink(router.client_connection, time_scale=speedup, link_timeout_s=10.0)
    vehicle = _Embedded(router) if backend == "embedded" else _Sitl(router)
    try:
        link.connect(timeout_s=120.0)
        # an onboard computer of the vehicle, never the ground station's id
        assert (link.target_system, link.target_component) == (1, 1)
        assert (link.conn.mav.srcSystem, link.conn.mav.srcComponent) == (1, M.MAV_COMP_ID_ONBOARD_COMPUTER)
        assert link.autopilot_version() is not None  # fly's own REQUEST_MESSAGE was answered to fly

        # the station asks too: its ACK is addressed to it, and fly never takes it for its own
        gcs.send_command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        link.wait_for(lambda: gcs.acks_to(255, 190), 20.0, "the station's COMMAND_ACK")
        assert all(m.command == M.MAV_CMD_REQUEST_MESSAGE for m in gcs.acks_to(255, 190))
        # the router delivers an answer to the ids it names: fly's own ACK never reaches the station
        assert not gcs.acks_to(1, M.MAV_COMP_ID_ONBOARD_COMPUTER)
        assert not [m for m in link.protocol if m.get_type() == "COMMAND_ACK" and m.target_system == 255]

        # mission upload with the station connected (once the vehicle is up: ArduCopter answers
        # NO_SPACE, "Only 0 items are supported", before AP_Mission is initialised at boot)
        link.wait_ready(timeout_s=120.0)
        lat, lon, _ = HOME
        items = [MissionItem(M.MAV_CMD_NAV_WAYPOINT, lat, lon, 0.0, frame=M.MAV_FRAME_GLOBAL),
                 MissionItem(M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 4.0),
                 MissionItem(M.MAV_CMD_NAV_WAYPOINT, lat + 2e-5, lon, 4.0)]
        link.upload_mission(items, timeout_s=30.0)

        # the station goes quiet; fly keeps sending its heartbeats: the vehicle's GCS failsafe fires
        link.sleep(2.0)
        assert not any("GCS Failsafe" in t for t in link.statustext)
        gcs.go_quiet()
        hb_before = link.heartbeats
        assert link.wait_for(lambda: any("GCS Failsafe" in t for t in link.statustext), 30.0,
                             "the vehicle's GCS failsafe", on_timeout=None), list(link.statustext)
        assert link.heartbeats > hb_before  # the link was alive all along
    finally:
        link.close()
        vehicle.close()
        router.close()
        gcs.close()

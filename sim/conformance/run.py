"""Fly the conformance script (:mod:`sim.conformance.script`) against the simulator in lockstep
or against a running ArduCopter SITL; the result is the flight's tlog records."""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass, field

from pymavlink import mavutil

from sim.conformance import script
from sim.conformance.gcs import Gcs
from sim.config import WorldConfig

#: the simulator world the recordings are compared with: ArduCopter's defaults, SITL's home
SITL_HOME = {"lat_deg": -35.363261, "lon_deg": 149.165230, "alt_m": 584.0, "heading_deg": 0.0}


@dataclass
class Flight:
    """records [(vehicle s, message bytes)]; ok: the script ran to its end."""

    records: list[tuple[float, bytes]]
    ok: bool
    info: dict = field(default_factory=dict)


def conformance_world(**sim) -> WorldConfig:
    """ArduCopter's defaults (the world.yaml defaults), the SITL home, seed 1, no wind, perfect GPS."""
    return WorldConfig.model_validate({"seed": 1, "home": SITL_HOME, "sim": sim})


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly_simulator(world: WorldConfig | None = None, params: dict[str, float] | None = None) -> Flight:
    """The script against the lockstep simulator; `params` overrides sim.copter_params fields."""
    from sim.runner import Simulation

    port = _free_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                      dialect="ardupilotmega")
    sim = Simulation(world or conformance_world(), connection=f"udpout:127.0.0.1:{port}", camera=False)
    for name, value in (params or {}).items():
        setattr(sim.ap.params, name, value)
    try:
        g = Gcs(conn, sim.run_for, clock=lambda: sim.time_s)
        ok = script.fly(g)
        return Flight(g.log, ok)
    finally:
        sim.close()
        conn.close()


def fly_sitl(connection: str, speedup: float, timeout_s: float = 60.0) -> Flight:
    """The script against a running SITL at `connection` (e.g. udpin:127.0.0.1:14570)."""
    conn = mavutil.mavlink_connection(connection, source_system=255, source_component=190,
                                      dialect="ardupilotmega")
    try:
        if conn.wait_heartbeat(timeout=timeout_s) is None:
            return Flight([], False, {"error": f"no heartbeat on {connection}"})
        g = Gcs(conn, lambda dt: time.sleep(dt / speedup), speedup=speedup)
        g.target = (conn.target_system, 1)
        ok = script.fly(g)
        return Flight(g.log, ok)
    finally:
        conn.close()

"""Who the simulated vehicle takes for its ground station, and what it says it is.

The GCS failsafe (ArduCopter's ``Copter::failsafe_gcs_check``, modelled in sim.gcs_failsafe)
watches the time traffic was last seen from the ground station. As in ArduPilot that traffic is
(GCS_MAVLINK::handle_heartbeat, handle_rc_channels_override, handle_manual_control):

- a HEARTBEAT of any type whose system id is SYSID_MYGCS (255);
- RC_CHANNELS_OVERRIDE from SYSID_MYGCS;
- MANUAL_CONTROL from SYSID_MYGCS addressed to this vehicle.

Nothing from any other system id counts: a companion computer's heartbeats (the vehicle's own
system id, component 191) never keep the failsafe quiet.

``sim.heartbeat_as`` makes the vehicle send another autopilot's HEARTBEAT (PX4, ArduPlane, Rover),
to test that a client refuses it; the vehicle otherwise stays the simulated copter.
"""

from __future__ import annotations

from dataclasses import dataclass

from markercli.mavlink.protocol import mavlink
from sim.rc import SYSID_MYGCS

M = mavlink

__all__ = ["SYSID_MYGCS", "counts_as_gcs", "PosedHeartbeat"]


def counts_as_gcs(msg, this_sysid: int) -> bool:
    """The message keeps the GCS failsafe quiet (see the module docstring)."""
    if msg.get_srcSystem() != SYSID_MYGCS:
        return False
    t = msg.get_type()
    if t == "MANUAL_CONTROL":
        return msg.target == this_sysid
    return t in ("HEARTBEAT", "RC_CHANNELS_OVERRIDE")


#: (MAV_TYPE, MAV_AUTOPILOT, custom_mode) a real vehicle of each kind sends at rest
_POSES = {
    "px4": (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, (4 << 16) | (3 << 24)),  # AUTO.LOITER
    "arduplane": (M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0),      # MANUAL
    "rover": (M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0),        # MANUAL
}


@dataclass(frozen=True)
class PosedHeartbeat:
    """The HEARTBEAT of another kind of vehicle (sim.heartbeat_as)."""

    mav_type: int
    autopilot: int
    custom_mode: int

    @classmethod
    def of(cls, kind: str) -> PosedHeartbeat | None:
        """None for 'arducopter' (the simulator's own HEARTBEAT)."""
        pose = _POSES.get(kind)
        return cls(*pose) if pose is not None else None

    def send(self, mav, ap) -> None:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
        mav.heartbeat_send(self.mav_type, self.autopilot, base, self.custom_mode, M.MAV_STATE_STANDBY)

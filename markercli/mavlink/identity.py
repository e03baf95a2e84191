"""Who is who on the link: fly's own MAVLink identity, and the check that the vehicle is one fly
knows how to fly.

fly is an onboard computer, not a ground station: by default it takes the vehicle's own system
id and component MAV_COMP_ID_ONBOARD_COMPUTER (191) and sends MAV_TYPE_ONBOARD_CONTROLLER /
MAV_AUTOPILOT_INVALID heartbeats. ArduCopter's GCS failsafe counts only heartbeats whose system
id is SYSID_MYGCS (255 by default; GCS_MAVLINK::handle_heartbeat), so fly's heartbeats never keep
it alive for a ground station that is gone.

The mode numbers, mission semantics and commands fly sends are ArduCopter's
(:class:`markercli.mavlink.protocol.CopterMode`); the same numbers mean other modes on ArduPlane,
Rover or PX4, so any other autopilot or vehicle type is refused, in one line naming what was found,
until a profile for it exists.
"""

from __future__ import annotations

from dataclasses import dataclass

from markercli.errors import InputError
from markercli.mavlink.protocol import mavlink

M = mavlink

#: the system id a ground station uses by default (ArduPilot's SYSID_MYGCS / MAV_GCS_SYSID)
GCS_SYSID = 255
ONBOARD_COMPID = M.MAV_COMP_ID_ONBOARD_COMPUTER
#: before the vehicle is heard: ArduPilot's default SYSID_THISMAV (replaced by the vehicle's own id)
PROVISIONAL_SYSID = 1

#: multicopter frames ArduCopter reports (AP_MotorsMatrix::get_frame_mav_type)
MULTICOPTER_TYPES = frozenset({
    M.MAV_TYPE_QUADROTOR, M.MAV_TYPE_HEXAROTOR, M.MAV_TYPE_OCTOROTOR, M.MAV_TYPE_TRICOPTER,
    M.MAV_TYPE_COAXIAL, M.MAV_TYPE_DECAROTOR, M.MAV_TYPE_DODECAROTOR,
})
#: what an ArduPilot vehicle of a type is called (the firmware behind the MAV_TYPE)
_ARDUPILOT_FIRMWARE = {
    M.MAV_TYPE_FIXED_WING: "ArduPlane", M.MAV_TYPE_VTOL_QUADROTOR: "ArduPlane (QuadPlane)",
    M.MAV_TYPE_VTOL_TILTROTOR: "ArduPlane (QuadPlane)", M.MAV_TYPE_GROUND_ROVER: "Rover",
    M.MAV_TYPE_SURFACE_BOAT: "Rover (boat)", M.MAV_TYPE_SUBMARINE: "ArduSub",
    M.MAV_TYPE_HELICOPTER: "ArduCopter (traditional helicopter)", M.MAV_TYPE_ANTENNA_TRACKER: "AntennaTracker",
    M.MAV_TYPE_AIRSHIP: "Blimp",
}


@dataclass(frozen=True)
class Identity:
    """fly's own ids. sysid None: the vehicle's own system id (learned from its HEARTBEAT)."""

    sysid: int | None = None
    compid: int = ONBOARD_COMPID

    def check(self) -> None:
        """InputError for ids MAVLink does not allow or that pose as the ground station."""
        if self.sysid is not None and not 1 <= self.sysid <= 255:
            raise InputError(f"--sysid {self.sysid}: a MAVLink system id is 1 to 255")
        if not 1 <= self.compid <= 255:
            raise InputError(f"--compid {self.compid}: a MAVLink component id is 1 to 255")
        if self.sysid == GCS_SYSID:
            raise InputError(f"--sysid {GCS_SYSID} is the ground station's id (SYSID_MYGCS): fly's heartbeats "
                            "would keep the vehicle's GCS failsafe alive when the ground station is gone")
        if self.compid == M.MAV_COMP_ID_AUTOPILOT1:
            raise InputError("--compid 1 is the autopilot's own component id")


def enum_name(enum: str, value: int, prefix: str) -> str:
    """'QUADROTOR' for (MAV_TYPE, 2, 'MAV_TYPE_'); 'value N' when unknown."""
    e = M.enums[enum].get(value)
    return e.name.replace(prefix, "") if e is not None else f"value {value}"


def is_autopilot_heartbeat(msg) -> bool:
    """A HEARTBEAT from a flight controller: component MAV_COMP_ID_AUTOPILOT1 and a real autopilot
    (ground stations, companions, gimbals and cameras send MAV_AUTOPILOT_INVALID or another id)."""
    return (msg.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1 and msg.autopilot != M.MAV_AUTOPILOT_INVALID
            and msg.type not in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER))


def describe(autopilot: int, mav_type: int) -> str:
    """'ArduPilot ArduPlane (MAV_TYPE FIXED_WING)', 'PX4 (MAV_TYPE QUADROTOR)', ..."""
    kind = enum_name("MAV_TYPE", mav_type, "MAV_TYPE_")
    if autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        fw = "ArduCopter" if mav_type in MULTICOPTER_TYPES else _ARDUPILOT_FIRMWARE.get(mav_type, "an ArduPilot vehicle")
        return f"ArduPilot {fw} (MAV_TYPE {kind})"
    name = "PX4" if autopilot == M.MAV_AUTOPILOT_PX4 else enum_name("MAV_AUTOPILOT", autopilot, "MAV_AUTOPILOT_")
    return f"{name} (MAV_TYPE {kind})"


def vehicle_refusal(autopilot: int, mav_type: int, sysid: int) -> str | None:
    """None for an ArduCopter multicopter, else the one line that refuses it."""
    if autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and mav_type in MULTICOPTER_TYPES:
        return None
    return (f"vehicle {sysid} is {describe(autopilot, mav_type)}: fly flies only ArduCopter multicopters "
            "(its mode numbers and commands mean other things elsewhere); no command was sent to it")


@dataclass(frozen=True)
class AutopilotVersion:
    """From AUTOPILOT_VERSION: the firmware version and the capabilities fly relies on."""

    version: str          # "4.5.7" (+ " dev"/" beta" unless official)
    capabilities: int

    @classmethod
    def from_message(cls, msg) -> AutopilotVersion:
        v = int(msg.flight_sw_version)
        major, minor, patch, kind = (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF
        tag = {255: "", 192: " rc", 128: " beta", 64: " alpha", 0: " dev"}.get(kind, f" type {kind}")
        return cls(f"{major}.{minor}.{patch}{tag}", int(msg.capabilities))

    @property
    def major(self) -> int:
        return int(self.version.split(".")[0])

    def missing(self) -> list[str]:
        """The capabilities fly needs that the vehicle does not announce."""
        need = {"MAVLINK2": M.MAV_PROTOCOL_CAPABILITY_MAVLINK2, "MISSION_INT": M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                "SET_POSITION_TARGET_GLOBAL_INT": M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
                "COMMAND_INT": M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT}
        return [name for name, bit in need.items() if not self.capabilities & bit]

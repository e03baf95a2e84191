"""Pre-flight checks: the vehicle's parameters (and firmware) against the mission fly is about to fly.

Pure: the CLI reads the parameters (:meth:`markercli.mavlink_link.VehicleLink.read_params`) and the
AUTOPILOT_VERSION, this module judges them, one :class:`Finding` per check: ``refuse`` (fly does not
take off), ``warn`` (it flies, and says why it should not be trusted blindly) or ``ok``. Units as
ArduCopter keeps them: WPNAV_SPEED and RTL_ALT in cm/s and cm, FENCE_ALT_MAX and FENCE_RADIUS in m.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from markercli.config import MissionConfig
from markercli.mavlink.identity import AutopilotVersion

#: the parameters :func:`check` reads
PARAMS = ("FS_GCS_ENABLE", "FS_THR_ENABLE", "PLND_ENABLED", "PLND_TYPE", "FENCE_ENABLE", "FENCE_TYPE",
          "FENCE_ALT_MAX", "FENCE_RADIUS", "WPNAV_SPEED", "RTL_ALT")
#: FENCE_TYPE bits (AC_Fence.h)
FENCE_ALT_MAX_BIT, FENCE_CIRCLE_BIT, FENCE_POLYGON_BIT = 1, 2, 4
#: PLND_TYPE 1: a companion computer sends LANDING_TARGET (AC_PrecLand.h)
PLND_TYPE_COMPANION = 1

Level = Literal["refuse", "warn", "ok"]


@dataclass(frozen=True)
class Finding:
    """One check's verdict; `text` is the one line the user reads."""

    level: Level
    param: str
    value: float | str | None
    text: str

    def row(self) -> dict:
        return {"level": self.level, "param": self.param, "value": self.value, "text": self.text}


def _num(v: float | None) -> str:
    return "not read" if v is None else f"{v:g}"


def check(params: dict[str, float | None], mission: MissionConfig, land: bool) -> list[Finding]:
    """Every check, in :data:`PARAMS` order; a parameter the vehicle did not answer is a warning."""
    out = _failsafes(params)
    if land:
        out += _precland(params)
    out += _fence(params, mission)
    out += _speeds(params, mission)
    return out


def refusals(findings: list[Finding]) -> list[Finding]:
    return [f for f in findings if f.level == "refuse"]


def _failsafes(p: dict) -> list[Finding]:
    out = []
    gcs = p.get("FS_GCS_ENABLE")
    if gcs is None:
        out.append(Finding("warn", "FS_GCS_ENABLE", None, "FS_GCS_ENABLE not read: the GCS failsafe is unknown"))
    elif gcs == 0:
        out.append(Finding("warn", "FS_GCS_ENABLE", gcs, "no GCS failsafe (FS_GCS_ENABLE 0): if the ground "
                           "station's link dies the vehicle carries on (fly's heartbeats do not count for it)"))
    else:
        out.append(Finding("ok", "FS_GCS_ENABLE", gcs, f"GCS failsafe on (FS_GCS_ENABLE {gcs:g}): it watches "
                           "the ground station (SYSID_MYGCS), not fly"))
    thr = p.get("FS_THR_ENABLE")
    if thr is None or thr == 0:
        out.append(Finding("warn", "FS_THR_ENABLE", thr, f"no radio failsafe (FS_THR_ENABLE {_num(thr)}): "
                           "a lost RC link goes unnoticed"))
    else:
        out.append(Finding("ok", "FS_THR_ENABLE", thr, f"radio failsafe on (FS_THR_ENABLE {thr:g})"))
    return out


def _precland(p: dict) -> list[Finding]:
    en, kind = p.get("PLND_ENABLED"), p.get("PLND_TYPE")
    if en != 1:
        return [Finding("refuse", "PLND_ENABLED", en, f"--land needs precision landing: PLND_ENABLED is "
                        f"{_num(en)} (set it to 1 and reboot)")]
    if kind != PLND_TYPE_COMPANION:
        return [Finding("refuse", "PLND_TYPE", kind, f"--land needs PLND_TYPE 1 (companion computer: fly's "
                        f"LANDING_TARGET), it is {_num(kind)}")]
    return [Finding("ok", "PLND_TYPE", kind, "precision landing takes fly's LANDING_TARGET (PLND_ENABLED 1, "
                    "PLND_TYPE 1)")]


def _fence(p: dict, mission: MissionConfig) -> list[Finding]:
    en = p.get("FENCE_ENABLE")
    if en is None or en == 0:
        return [Finding("warn", "FENCE_ENABLE", en, f"no geofence on the vehicle (FENCE_ENABLE {_num(en)}): only "
                        f"fly's own limits hold it (max_distance_m {mission.max_distance_m:g})")]
    kind = int(p.get("FENCE_TYPE") or 0)
    out = []
    alt_max, radius = p.get("FENCE_ALT_MAX"), p.get("FENCE_RADIUS")
    if kind & FENCE_ALT_MAX_BIT and alt_max is not None and alt_max <= mission.altitude_m:
        out.append(Finding("refuse", "FENCE_ALT_MAX", alt_max, f"FENCE_ALT_MAX {alt_max:g} m is not above the "
                           f"mission's altitude_m {mission.altitude_m:g}: the fence would breach"))
    reach = mission.search_reach_m()
    if kind & FENCE_CIRCLE_BIT and radius is not None and radius <= reach:
        out.append(Finding("refuse", "FENCE_RADIUS", radius, f"FENCE_RADIUS {radius:g} m is not beyond the "
                           f"search's reach {reach:.1f} m from home: the fence would breach"))
    if kind & FENCE_POLYGON_BIT:
        out.append(Finding("warn", "FENCE_TYPE", kind, "a polygon fence is enabled: fly cannot check that the "
                           "search stays inside it"))
    if not out:
        out.append(Finding("ok", "FENCE_ENABLE", en, f"the geofence (FENCE_TYPE {kind}) holds the mission"))
    return out


def _speeds(p: dict, mission: MissionConfig) -> list[Finding]:
    out = []
    wp = p.get("WPNAV_SPEED")
    if wp is None or wp / 100.0 < mission.speed_mps:
        out.append(Finding("warn", "WPNAV_SPEED", wp, f"WPNAV_SPEED {_num(wp)} cm/s is below the mission's "
                           f"speed_mps {mission.speed_mps:g}: legs flown without a speed change fly slower"))
    else:
        out.append(Finding("ok", "WPNAV_SPEED", wp, f"WPNAV_SPEED {wp / 100.0:g} m/s"))
    rtl = p.get("RTL_ALT")
    if rtl is None:
        out.append(Finding("warn", "RTL_ALT", None, "RTL_ALT not read: how high RTL flies home is unknown"))
    elif p.get("FENCE_ENABLE") and int(p.get("FENCE_TYPE") or 0) & FENCE_ALT_MAX_BIT and \
            p.get("FENCE_ALT_MAX") is not None and rtl / 100.0 >= p["FENCE_ALT_MAX"]:
        out.append(Finding("warn", "RTL_ALT", rtl, f"RTL_ALT {rtl / 100.0:g} m is not below FENCE_ALT_MAX "
                           f"{p['FENCE_ALT_MAX']:g} m: an RTL would climb into the fence"))
    else:
        out.append(Finding("ok", "RTL_ALT", rtl, f"RTL flies home at {max(rtl / 100.0, 0):g} m or higher"))
    return out


def check_version(version: AutopilotVersion | None) -> list[Finding]:
    """AUTOPILOT_VERSION: ArduCopter 4 or newer, with the MAVLink capabilities fly uses."""
    if version is None:
        return [Finding("warn", "AUTOPILOT_VERSION", None, "the vehicle sent no AUTOPILOT_VERSION: its firmware "
                        "version is unknown")]
    missing = version.missing()
    if missing:
        return [Finding("refuse", "AUTOPILOT_VERSION", version.version, f"firmware {version.version} does not "
                        f"announce {', '.join(missing)}: fly needs them")]
    if version.major < 4:
        return [Finding("warn", "AUTOPILOT_VERSION", version.version, f"ArduCopter {version.version} is older than "
                        "4.0: fly is tested against 4.x")]
    return [Finding("ok", "AUTOPILOT_VERSION", version.version, f"ArduCopter {version.version}")]

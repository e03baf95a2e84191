"""The parameter protocol of the simulated vehicle (PARAM_REQUEST_LIST / _READ / SET): SimSpec
fields under ArduCopter's names, CopterParams, and a few read-only ones."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from markercli.mavlink.protocol import mavlink
from sim.copter_params import PARAM_RANGES, PARAM_TABLE

if TYPE_CHECKING:
    from sim.autopilot import Autopilot

M = mavlink


@dataclass
class _Param:
    name: str
    field: str          # SimSpec field
    scale: float        # parameter value = field value * scale
    ptype: int = M.MAV_PARAM_TYPE_REAL32


PARAMS = [
    _Param("WPNAV_SPEED", "wpnav_speed_mps", 100.0), _Param("WPNAV_SPEED_UP", "wpnav_speed_up_mps", 100.0),
    _Param("WPNAV_SPEED_DN", "wpnav_speed_dn_mps", 100.0), _Param("WPNAV_ACCEL", "wpnav_accel_mps2", 100.0),
    _Param("WPNAV_RADIUS", "wpnav_radius_m", 100.0), _Param("ANGLE_MAX", "angle_max_deg", 100.0),
    _Param("RTL_ALT", "rtl_alt_m", 100.0), _Param("RTL_LOIT_TIME", "rtl_loiter_s", 1000.0),
    _Param("LAND_SPEED", "land_speed_mps", 100.0), _Param("LAND_ALT_LOW", "land_alt_low_m", 100.0),
    _Param("DISARM_DELAY", "disarm_delay_s", 1.0, M.MAV_PARAM_TYPE_INT8),
    _Param("FS_GCS_ENABLE", "fs_gcs_enable", 1.0, M.MAV_PARAM_TYPE_INT8),
    _Param("FS_GCS_TIMEOUT", "fs_gcs_timeout_s", 1.0),
    _Param("WP_YAW_BEHAVIOR", "wp_yaw_behavior", 1.0, M.MAV_PARAM_TYPE_INT8),
    _Param("PLND_ENABLED", "precland_enabled", 1.0, M.MAV_PARAM_TYPE_INT8),
    _Param("ATC_SLEW_YAW", "yaw_rate_deg_s", 100.0),
]
#: ArduCopter parameters beyond SimSpec (sim.copter_params.CopterParams), all REAL32 here
COPTER_PARAMS = {name: (fieldname, scale) for name, (fieldname, scale) in PARAM_TABLE.items()}
#: read-only: ArduCopter's defaults for what the simulator does not model (Parameters.cpp, AC_Fence.cpp,
#: GCS.cpp), and PLND_TYPE 1 (companion computer: the one precision-landing source it simulates)
_FIXED_PARAMS = {"SYSID_THISMAV": (None, M.MAV_PARAM_TYPE_UINT8), "PLND_TYPE": (1.0, M.MAV_PARAM_TYPE_INT8),
                 "ARMING_CHECK": (1.0, M.MAV_PARAM_TYPE_INT32), "FRAME_CLASS": (1.0, M.MAV_PARAM_TYPE_INT8),
                 "FRAME_TYPE": (1.0, M.MAV_PARAM_TYPE_INT8),
                 "SYSID_MYGCS": (255.0, M.MAV_PARAM_TYPE_INT16), "FS_THR_ENABLE": (1.0, M.MAV_PARAM_TYPE_INT8),
                 "FENCE_ENABLE": (0.0, M.MAV_PARAM_TYPE_INT8), "FENCE_TYPE": (7.0, M.MAV_PARAM_TYPE_INT8),
                 "FENCE_ACTION": (1.0, M.MAV_PARAM_TYPE_INT8), "FENCE_ALT_MAX": (100.0, M.MAV_PARAM_TYPE_REAL32),
                 "FENCE_RADIUS": (300.0, M.MAV_PARAM_TYPE_REAL32), "FENCE_MARGIN": (2.0, M.MAV_PARAM_TYPE_REAL32)}


class ParamProtocol:
    """Answers the parameter messages for one endpoint: the vehicle `ap` whose parameters they
    are, the endpoint's MAVLink sender `mav` and its system id `sysid` (SYSID_THISMAV)."""

    def __init__(self, ap: Autopilot, mav, sysid: int):
        self.ap = ap
        self.mav = mav
        self.sysid = sysid

    def param_list(self) -> list[tuple[str, float, int]]:
        spec = self.ap.spec
        out = [(p.name, float(getattr(spec, p.field)) * p.scale, p.ptype) for p in PARAMS]
        for name, (value, ptype) in _FIXED_PARAMS.items():
            out.append((name, float(self.sysid if value is None else value), ptype))
        for name, (fieldname, scale) in COPTER_PARAMS.items():
            out.append((name, float(getattr(self.ap.params, fieldname)) * scale, M.MAV_PARAM_TYPE_REAL32))
        return sorted(out)

    def _send_param(self, index: int, plist: list) -> None:
        name, value, ptype = plist[index]
        self.mav.param_value_send(name.encode(), value, ptype, len(plist), index)

    def handle(self, msg, t: str) -> None:
        plist = self.param_list()
        names = [p[0] for p in plist]
        if t == "PARAM_REQUEST_LIST":
            for i in range(len(plist)):
                self._send_param(i, plist)
            return
        pid = msg.param_id.decode(errors="replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
        pid = pid.rstrip("\x00")
        if t == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index < len(plist):
                    self._send_param(msg.param_index, plist)
            elif pid in names:
                self._send_param(names.index(pid), plist)
            return
        # PARAM_SET: validated by the schema; a rejected value answers with the old one
        if pid in COPTER_PARAMS and math.isfinite(msg.param_value):
            fieldname, scale = COPTER_PARAMS[pid]
            lo, hi = PARAM_RANGES[fieldname]
            value = msg.param_value / scale
            if lo <= value <= hi:
                setattr(self.ap.params, fieldname, type(getattr(self.ap.params, fieldname))(value))
            else:
                self.ap.text(f"Param {pid}: value out of range", M.MAV_SEVERITY_WARNING)
        spec_param = next((p for p in PARAMS if p.name == pid), None)
        if spec_param is not None and math.isfinite(msg.param_value):
            field = type(self.ap.spec).model_fields[spec_param.field]
            value = msg.param_value / spec_param.scale
            if field.annotation is bool:
                value = bool(round(value))
            elif spec_param.ptype != M.MAV_PARAM_TYPE_REAL32:
                value = int(round(value))
            try:
                setattr(self.ap.spec, spec_param.field, value)
                if spec_param.field == "wpnav_speed_mps":
                    self.ap.set_speed_xy(float(value))
            except Exception:  # noqa: BLE001 - pydantic ValidationError: out of range
                self.ap.text(f"Param {pid}: value out of range", M.MAV_SEVERITY_WARNING)
        plist = self.param_list()
        names = [p[0] for p in plist]
        if pid in names:
            self._send_param(names.index(pid), plist)

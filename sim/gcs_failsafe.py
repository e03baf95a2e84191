"""The GCS failsafe of the simulated copter: ArduCopter's ``Copter::failsafe_gcs_check`` and
``failsafe_gcs_on_event`` / ``_off_event`` (ArduCopter/events.cpp).

Runs every outer step, armed or not. Disabled (FS_GCS_ENABLE 0), or no ground-station traffic
ever seen: nothing. Otherwise, when the last traffic from SYSID_MYGCS (sim.gcs_traffic; the
autopilot's ``_last_gcs_hb``) is older than FS_GCS_TIMEOUT the failsafe starts:

- disarmed: only announced ("GCS Failsafe");
- armed and landed: disarm ("GCS Failsafe - Disarming");
- in flight: the FS_GCS_ENABLE action (1, 2, 6 RTL; 3 SmartRTL, not simulated: RTL; 4, 5, 7
  land: SmartRTL / brake first are not simulated), unless already landing (RTL, LAND).

Traffic again within FS_GCS_TIMEOUT ends it ("GCS Failsafe Cleared"); the mode is not changed back.
"""

from __future__ import annotations

from markercli.mavlink.protocol import CopterMode, mavlink

#: FS_GCS_ENABLE -> the mode the failsafe switches to in flight
ACTIONS = {1: CopterMode.RTL, 2: CopterMode.RTL, 3: CopterMode.RTL, 4: CopterMode.LAND, 5: CopterMode.LAND,
           6: CopterMode.RTL, 7: CopterMode.LAND}


def check(ap) -> None:
    """One failsafe_gcs_check on autopilot `ap` (sim.autopilot.Autopilot)."""
    enable = int(ap.spec.fs_gcs_enable)
    if not enable or ap._last_gcs_hb is None:
        return
    late = ap.time_s - ap._last_gcs_hb > ap.spec.fs_gcs_timeout_s
    if not late:
        if ap.failsafe_gcs:
            ap.failsafe_gcs = False
            ap.text("GCS Failsafe Cleared", mavlink.MAV_SEVERITY_WARNING)
        return
    if ap.failsafe_gcs:
        return
    ap.failsafe_gcs = True
    if not ap.armed:
        ap.text("GCS Failsafe", mavlink.MAV_SEVERITY_WARNING)
    elif ap.landed:
        ap.text("GCS Failsafe - Disarming", mavlink.MAV_SEVERITY_WARNING)
        ap.disarm(force=True, reason="GCS failsafe")
    else:
        ap.text("GCS Failsafe", mavlink.MAV_SEVERITY_WARNING)
        if ap.mode not in (CopterMode.RTL, CopterMode.LAND):
            ap._enter(ACTIONS.get(enable, CopterMode.RTL))

"""ArduCopter parameters the simulator models beyond world.yaml's ``sim:`` block, with
ArduCopter's defaults (units converted to SI; the parameter names are ArduCopter's).

Each default is taken from the parameter table named next to it (ArduPilot source, master):
these shape the timing a ground station sees (spool-up, take-off climb, the vertical and
horizontal acceleration and jerk limits, the pilot's climb rate in LOITER / ALT_HOLD / POSHOLD).
"""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass
class CopterParams:
    """Mutable (PARAM_SET). Speeds m/s, accelerations m/s^2, jerks m/s^3, times s, PWM us."""

    #: libraries/AC_WPNav/AC_WPNav.cpp var_info: WPNAV_ACCEL_Z 100 cm/s/s (vertical acceleration)
    wpnav_accel_z_mps2: float = 1.0
    #: AC_WPNav.cpp var_info: WPNAV_JERK 1 m/s/s/s (horizontal S-curve jerk)
    wpnav_jerk_mps3: float = 1.0
    #: libraries/AC_AttitudeControl/AC_PosControl.cpp var_info: PSC_JERK_Z 5 m/s/s/s
    psc_jerk_z_mps3: float = 5.0
    #: AC_PosControl.cpp var_info: PSC_POSZ_P 1.0 (vertical position gain; shapes the end of a climb)
    psc_posz_p: float = 1.0
    #: libraries/AP_Motors/AP_MotorsMulticopter.cpp var_info: MOT_SPOOL_TIME 0.5 s
    mot_spool_time_s: float = 0.5
    #: ArduCopter/Parameters.cpp: PILOT_SPEED_UP 250 cm/s; PILOT_SPEED_DN 0 = use PILOT_SPEED_UP
    pilot_speed_up_mps: float = 2.5
    pilot_speed_dn_mps: float = 0.0
    #: ArduCopter/Parameters.cpp: PILOT_ACCEL_Z 250 cm/s/s
    pilot_accel_z_mps2: float = 2.5
    #: ArduCopter/Parameters.cpp: THR_DZ 100 (of 0..1000 throttle) around mid stick
    thr_dz: float = 100.0
    #: RC3_MIN / RC3_MAX (libraries/RC_Channel/RC_Channel.cpp defaults 1100 / 1900; SITL's copter.parm
    #: and most radios use 1000 / 2000, as here)
    rc3_min_us: int = 1000
    rc3_max_us: int = 2000
    #: ArduCopter/takeoff.cpp auto_takeoff / Parameters.cpp: TKOFF_SLEW_TIME 2 s (0 -> full throttle ramp)
    tkoff_slew_time_s: float = 2.0
    #: ArduCopter/land_detector.cpp: LAND_DETECTOR_TRIGGER_SEC 1.0 s of landed conditions
    land_detector_trigger_s: float = 1.0
    #: ArduCopter/mode_brake.cpp: BRAKE slows with the position controller; the speed decays with
    #: this time constant (fits ArduCopter SITL: 2.8 m/s -> < 0.3 m/s in 3.3 s over 4.2 m)
    brake_tau_s: float = 1.5

    def names(self) -> list[str]:
        return [f.name for f in fields(self)]


#: AC_PosControl::calculate_yaw_and_rate_yaw (libraries/AC_AttitudeControl/AC_PosControl.cpp): the
#: position controller's yaw (what WP_YAW_BEHAVIOR 1/2 follow in GUIDED) turns along the desired
#: velocity once its horizontal speed exceeds this fraction of the maximum (WPNAV_SPEED)
POS_YAW_MIN_SPEED_FRACTION = 0.05

#: ArduCopter/config.h ARMING_DELAY_SEC (motors.cpp: no motor interlock, so no take-off, for this
#: long after arming; the motors turn at ground idle)
ARMING_DELAY_S = 2.0

#: libraries/AC_AttitudeControl/AC_AttitudeControl.h: ATC_INPUT_TC default 0.15 s (the attitude
#: input shaping's time constant) and ATC_ACCEL_Y_MAX default 27000 cdeg/s/s (yaw acceleration)
ATC_INPUT_TC_S = 0.15
ATC_ACCEL_Y_MAX_DEG_S2 = 270.0

#: PARAM name -> (field, scale: parameter value = field value * scale)
PARAM_TABLE: dict[str, tuple[str, float]] = {
    "WPNAV_ACCEL_Z": ("wpnav_accel_z_mps2", 100.0),
    "WPNAV_JERK": ("wpnav_jerk_mps3", 1.0),
    "PSC_JERK_Z": ("psc_jerk_z_mps3", 1.0),
    "PSC_POSZ_P": ("psc_posz_p", 1.0),
    "MOT_SPOOL_TIME": ("mot_spool_time_s", 1.0),
    "PILOT_SPEED_UP": ("pilot_speed_up_mps", 100.0),
    "PILOT_SPEED_DN": ("pilot_speed_dn_mps", 100.0),
    "PILOT_ACCEL_Z": ("pilot_accel_z_mps2", 100.0),
    "THR_DZ": ("thr_dz", 1.0),
    "RC3_MIN": ("rc3_min_us", 1.0),
    "RC3_MAX": ("rc3_max_us", 1.0),
    "TKOFF_SLEW_TIME": ("tkoff_slew_time_s", 1.0),
}
#: physical or accepted ranges for PARAM_SET (in field units)
PARAM_RANGES: dict[str, tuple[float, float]] = {
    "wpnav_accel_z_mps2": (0.5, 5.0), "wpnav_jerk_mps3": (1.0, 20.0), "psc_jerk_z_mps3": (5.0, 50.0), "psc_posz_p": (0.5, 5.0),
    "mot_spool_time_s": (0.05, 2.0), "pilot_speed_up_mps": (0.5, 10.0), "pilot_speed_dn_mps": (0.0, 10.0),
    "pilot_accel_z_mps2": (0.5, 5.0), "thr_dz": (0.0, 300.0), "rc3_min_us": (800, 1200),
    "rc3_max_us": (1800, 2200), "tkoff_slew_time_s": (0.25, 5.0),
}

"""RC input as the simulated vehicle sees it: SITL's idle receiver, plus RC_CHANNELS_OVERRIDE.

ArduCopter (libraries/GCS_MAVLink/GCS_Common.cpp, GCS_MAVLINK::handle_rc_channels_override):
only the ground station whose system id is SYSID_MYGCS (255) may override; channels 1-8 take
any value but UINT16_MAX (0 releases the channel), channels 9-18 ignore 0 and UINT16_MAX and
release on UINT16_MAX - 1. An override lapses RC_OVERRIDE_TIME (3 s) after it was last set
(libraries/RC_Channel/RC_Channels.cpp).

Without overrides the channels read what ArduCopter SITL's simulated receiver gives a ground
station that flies no sticks (measured on SITL, master 90700977c553: RC_CHANNELS chancount 8,
1500 1500 1000 1500 1800 1000 1000 1800, rssi 255): sticks centred, throttle (RC3) at 1000 =
low, so the pilot-throttle modes descend.
"""

from __future__ import annotations

import math

from markercli.mavlink.protocol import RC_CHANNELS, RC_OVERRIDE_TIME_S

SYSID_MYGCS = 255
UINT16_MAX = 65535
#: SITL's receiver with nobody on the sticks (channels 1-8)
SITL_RADIO_US = (1500, 1500, 1000, 1500, 1800, 1000, 1000, 1800)
RSSI_SITL = 255


class RcInput:
    """Channel values in PWM microseconds (0 = no signal), by 1-based channel number.

    radio_us: what the receiver gives without overrides (SITL's by default; () = no receiver)."""

    def __init__(self, radio_us: tuple[int, ...] = SITL_RADIO_US) -> None:
        self.radio = list(radio_us) + [0] * (RC_CHANNELS - len(radio_us))
        self.radio_count = len(radio_us)
        self._value = [0] * RC_CHANNELS
        self._set_at = [-math.inf] * RC_CHANNELS

    def override(self, sysid: int, values: list[int], time_s: float) -> bool:
        """Apply one RC_CHANNELS_OVERRIDE (values: chan1_raw .. chan18_raw); False if not from our GCS."""
        if sysid != SYSID_MYGCS:
            return False
        for i, v in enumerate(values[:RC_CHANNELS]):
            v = int(v)
            if i < 8:
                if v == UINT16_MAX:
                    continue
            else:
                if v in (0, UINT16_MAX):
                    continue
                if v == UINT16_MAX - 1:
                    v = 0
            self._value[i] = v
            self._set_at[i] = time_s if v else -math.inf
        return True

    def pwm(self, channel: int, time_s: float) -> int:
        """The value of a 1-based channel now: an active override, else the receiver's (0: none)."""
        i = channel - 1
        if self._value[i] and time_s - self._set_at[i] <= RC_OVERRIDE_TIME_S:
            return self._value[i]
        return self.radio[i]

    def channels(self, time_s: float) -> tuple[int, list[int]]:
        """(channel count, the 18 values) for RC_CHANNELS: the receiver's channel count
        (RC_Channels::get_valid_channel_count), more if overrides reach further."""
        values = [self.pwm(c, time_s) for c in range(1, RC_CHANNELS + 1)]
        count = max([self.radio_count] + [i + 1 for i, v in enumerate(values) if v and i >= self.radio_count])
        return count, values


def throttle_control(pwm: int, rc3_min_us: int, rc3_max_us: int) -> float:
    """RC3 PWM -> ArduCopter's 0..1000 throttle (no signal and below minimum = 0)."""
    if pwm <= 0:
        return 0.0
    return min(max((pwm - rc3_min_us) / (rc3_max_us - rc3_min_us) * 1000.0, 0.0), 1000.0)


def pilot_climb_rate_mps(throttle: float, speed_up_mps: float, speed_dn_mps: float, deadzone: float) -> float:
    """Desired climb rate (m/s, + up) for a 0..1000 throttle: Copter::get_pilot_desired_climb_rate
    (ArduCopter/Attitude.cpp). Mid stick (500) +- THR_DZ is zero; full down is -PILOT_SPEED_DN
    (PILOT_SPEED_UP when PILOT_SPEED_DN is 0); full up is +PILOT_SPEED_UP."""
    throttle = min(max(throttle, 0.0), 1000.0)
    top, bottom = 500.0 + deadzone, 500.0 - deadzone
    down = speed_dn_mps if speed_dn_mps > 0 else speed_up_mps
    if throttle < bottom:
        return down * (throttle - bottom) / bottom
    if throttle > top:
        return speed_up_mps * (throttle - top) / (1000.0 - top)
    return 0.0

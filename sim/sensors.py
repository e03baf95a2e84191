"""The simulated GNSS receiver and what the autopilot's EKF makes of it.

Error model of a real receiver (u-blox M8/M9 class), per horizontal axis (NED north, east):

- a slowly drifting bias: a first-order Gauss-Markov process, standard deviation
  ``drift_m``, correlation time ``drift_tau_s`` (multipath, ionosphere, satellite
  geometry), updated every physics step;
- white noise of standard deviation ``noise_m`` on each fix (receiver jitter);
- fixes at ``rate_hz`` (SIM_GPS1_HZ, 5 by default) that report the position
  ``lag_s`` old (SIM_GPS1_LAG_MS, 100 ms by default).

That is the structure of PX4's SITL GPS model (sitl_gazebo ``gazebo_gps_plugin.cpp``:
``gps_bias += random_walk * dt - gps_bias / gps_corellation_time`` plus white
``noise_gps_pos``); ArduPilot's SITL (libraries/SITL/SIM_GPS.cpp ``GPS::update``)
takes the rate, the lag (``interpolate_data`` over its fix history) and the
reported accuracy (SIM_GPS1_ACC) from its parameters, but models the wander as a
deterministic circle (SIM_GPS1_HNSE, 12.6 s period), which a seeded random bias
replaces here.

What the vehicle reports (ArduCopter):

- GPS_RAW_INT is the receiver's own fix (``AP_GPS::send_mavlink_gps_raw``): truth
  ``lag_s`` ago plus bias plus white noise, at the fix rate;
- GLOBAL_POSITION_INT / LOCAL_POSITION_NED are the EKF's estimate
  (``AP_AHRS::get_location`` / ``get_relative_position_NED_origin``). EKF3 fuses each
  fix on its delayed time horizon and predicts forward with the IMU, so its output
  is not late; it smooths the fix noise with a gain set by the position variance
  R = max(h_acc, EK3_POSNE_M_NSE 0.5 m)^2 (AP_NavEKF3_PosVelFusion.cpp
  ``NavEKF3_core::FuseVelPosNED``, R_OBS[3]: the reported accuracy floored by the
  parameter) against the IMU's EK3_ACC_P_NSE (0.35 m/s/s; AP_NavEKF3.cpp defaults).
  Modelled as the steady-state Kalman
  (alpha-beta) filter of those two noises at the fix rate, run on the receiver's error:
  the bias passes through (no filter can tell it from motion), the jitter is damped.

Frames and units: local NED metres; every call takes the sim time in seconds.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

#: EK3_POSNE_M_NSE default (m): the GPS horizontal position noise the EKF assumes
EK3_POSNE_M_NSE = 0.5
#: EK3_ACC_P_NSE default (m/s/s): the accelerometer process noise of its prediction
EK3_ACC_P_NSE = 0.35


def alpha_beta_gains(accel_noise_mps2: float, meas_noise_m: float, period_s: float) -> tuple[float, float]:
    """Steady-state gains (alpha, beta) of the position-velocity Kalman filter (Kalata 1984).

    Tracking index lambda = accel_noise * T^2 / meas_noise; beta is per update (velocity
    gain times T).
    """
    lam = accel_noise_mps2 * period_s * period_s / meas_noise_m
    r = (4.0 + lam - math.sqrt(8.0 * lam + lam * lam)) / 4.0
    alpha = 1.0 - r * r
    beta = 2.0 * (2.0 - alpha) - 4.0 * math.sqrt(1.0 - alpha)
    return alpha, beta


@dataclass(frozen=True)
class GpsFix:
    """One receiver fix: time_s (sim s it was output), p_ned_m (3,) the reported position
    (local NED, m), h_acc_m the accuracy it reports."""

    time_s: float
    p_ned_m: np.ndarray
    h_acc_m: float


class GpsReceiver:
    """Seeded receiver + EKF error model (see the module docstring).

    drift_m, drift_tau_s: the bias; noise_m: the white jitter of one fix; rate_hz, lag_s:
    fix rate and age; h_acc_m: the accuracy the receiver reports (GPS_RAW_INT h_acc).
    `step(t, dt, p_true)` every physics step; `ekf_error_ned` is what the autopilot adds
    to the truth for its estimate; `fix` is the newest raw fix (None before the first).
    """

    def __init__(self, rng: np.random.Generator, drift_m: float = 0.0, drift_tau_s: float = 60.0,
                 noise_m: float = 0.0, rate_hz: float = 5.0, lag_s: float = 0.1, h_acc_m: float = 0.3):
        self.rng = rng
        self.drift_m = drift_m
        self.drift_tau_s = drift_tau_s
        self.noise_m = noise_m
        self.period_s = 1.0 / rate_hz
        self.lag_s = lag_s
        self.h_acc_m = h_acc_m
        self.bias_ned = np.zeros(3)
        self.ekf_error_ned = np.zeros(3)
        self._ekf_rate = np.zeros(3)     # the filter's error velocity (m/s)
        self._alpha, self._beta = alpha_beta_gains(EK3_ACC_P_NSE, max(EK3_POSNE_M_NSE, h_acc_m), self.period_s)
        self._next_fix_s = 0.0
        self._last_fix_s = 0.0
        #: (time_s, true position) history for the lag
        self._hist: deque = deque()
        self.fix: GpsFix | None = None
        self._phi_dt = None
        self.enabled = drift_m > 0 or noise_m > 0

    def step(self, time_s: float, dt: float, p_true_ned: np.ndarray) -> None:
        """Advance the bias by dt and output a fix when one is due."""
        if self.drift_m > 0:
            if self._phi_dt != dt:
                phi = math.exp(-dt / self.drift_tau_s)
                self._phi_dt, self._phi, self._sig = dt, phi, self.drift_m * math.sqrt(1.0 - phi * phi)
            self.bias_ned[:2] = self._phi * self.bias_ned[:2] + self._sig * self.rng.standard_normal(2)
        if self.lag_s > 0:
            self._hist.append((time_s, p_true_ned.copy()))
        if time_s + 1e-6 < self._next_fix_s:
            return
        self._next_fix_s += self.period_s
        if self._next_fix_s <= time_s:
            self._next_fix_s = time_s + self.period_s
        err = self.bias_ned.copy()
        if self.noise_m > 0:
            err[:2] += self.noise_m * self.rng.standard_normal(2)
        self._fuse(time_s, err)
        self.fix = GpsFix(time_s, self._lagged(time_s, p_true_ned) + err, self.h_acc_m)

    def _fuse(self, time_s: float, err_ned: np.ndarray) -> None:
        """One alpha-beta update of the EKF's error with the fix error (predict, then correct)."""
        T = time_s - self._last_fix_s
        self._last_fix_s = time_s
        pred = self.ekf_error_ned + self._ekf_rate * T
        r = err_ned - pred
        self.ekf_error_ned = pred + self._alpha * r
        self._ekf_rate = self._ekf_rate + (self._beta / self.period_s) * r

    def _lagged(self, time_s: float, p_true_ned: np.ndarray) -> np.ndarray:
        """The true position lag_s ago, interpolated (like SIM_GPS's interpolate_data)."""
        h = self._hist
        if not h:
            return p_true_ned.copy()
        t_want = time_s - self.lag_s
        while len(h) > 2 and h[1][0] <= t_want:
            h.popleft()
        if h[0][0] >= t_want or len(h) < 2:
            return h[0][1].copy()
        (t0, p0), (t1, p1) = h[0], h[1]
        f = (t_want - t0) / (t1 - t0) if t1 > t0 else 1.0
        return p0 + f * (p1 - p0)

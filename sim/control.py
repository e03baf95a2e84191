"""Cascaded flight controller in ArduCopter's style.

    waypoint / target  ->  WPNav-like reference (speed and acceleration limited)
    position P         ->  velocity target      (AC_PosControl: POSXY_P, POSZ_P)
    velocity PI        ->  acceleration target  (VELXY_P/I, VELZ_P/I)
    acceleration       ->  thrust vector: lean angle (<= ANGLE_MAX) and collective
    attitude P         ->  body-rate target     (ATC_ANG_*_P, rate limited)
    rate P             ->  body torques         (ATC_RAT_*_P, scaled by inertia)

Everything is in local NED (metres, m/s, m/s^2) with an FRD body; angles in
radians. The reference generator is a kinematic point moving toward the
destination with the WPNAV speed limits (horizontal, up, down) and WPNAV_ACCEL,
decelerating so it stops at the destination, like AC_WPNav's target point.
"""

from __future__ import annotations

import math

import numpy as np

from markercli import frames
from sim.config import QuadSpec, SimSpec
from sim.copter_params import CopterParams
from sim.dynamics import GRAVITY_MPS2


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors (np.cross is slow for one pair)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = math.sqrt(float(v @ v))
    return v * (limit / n) if n > limit > 0 else v


class Reference:
    """The moving target point (AC_WPNav / AC_PosControl-like). Units: NED m, m/s, m/s^2.

    Either flies to a destination (`set_destination`) or follows a velocity
    (`set_velocity`), always within the speed, acceleration and jerk limits: horizontal
    WPNAV_SPEED / WPNAV_ACCEL / WPNAV_JERK, vertical WPNAV_SPEED_UP / _DN / WPNAV_ACCEL_Z /
    PSC_JERK_Z (ArduCopter's S-curves: acceleration ramps at the jerk limit, so short legs
    and every start and stop take longer than a constant-acceleration profile).
    `set_climb` (pilot throttle) keeps the horizontal destination and drives the height by
    a climb rate with its own acceleration limit (PILOT_ACCEL_Z).
    """

    def __init__(self, spec: SimSpec, params: CopterParams | None = None):
        self.spec = spec
        self.params = params or CopterParams()
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.dest: np.ndarray | None = None
        self.vel_target = np.zeros(3)
        self.vz_cmd: float | None = None     # pilot climb (NED, + down) in the throttle modes
        self._z_shaped = False
        self.v_des = np.zeros(3)             # the velocity steered toward (along the track to dest)
        self.speed_xy = spec.wpnav_speed_mps

    @property
    def speed_up(self) -> float:
        return self.spec.wpnav_speed_up_mps

    @property
    def speed_dn(self) -> float:
        return self.spec.wpnav_speed_dn_mps

    def reset(self, p_ned: np.ndarray, v_ned: np.ndarray | None = None) -> None:
        self.p = np.array(p_ned, dtype=float)
        self.v = np.zeros(3) if v_ned is None else np.array(v_ned, dtype=float)
        self.a = np.zeros(3)
        self.dest = self.p.copy()
        self.vz_cmd = None

    def set_destination(self, dest_ned: np.ndarray) -> None:
        self.dest = np.array(dest_ned, dtype=float)
        self.vz_cmd = None

    def set_velocity(self, v_ned: np.ndarray) -> None:
        self.dest = None
        self.vz_cmd = None
        self.vel_target = np.array(v_ned, dtype=float)

    def set_climb(self, vz_ned_mps: float) -> None:
        """Hold the horizontal destination (the current point if none) and climb at -vz."""
        if self.dest is None:
            self.dest = self.p.copy()
        self.vz_cmd = float(vz_ned_mps)

    def _limits(self, u: np.ndarray) -> tuple[float, float]:
        """Speed and acceleration along the unit direction u within the limits."""
        s, k = self.spec, self.params
        smax = amax = math.inf
        nxy = math.hypot(u[0], u[1])
        if nxy > 1e-9:
            smax, amax = self.speed_xy / nxy, s.wpnav_accel_mps2 / nxy
        if abs(u[2]) > 1e-9:
            vz = self.speed_dn if u[2] > 0 else self.speed_up
            smax = min(smax, vz / abs(u[2]))
            amax = min(amax, k.wpnav_accel_z_mps2 / abs(u[2]))
        return smax, amax

    def reached(self, tol_m: float = 0.05) -> bool:
        """True when the reference point has stopped at the destination."""
        return self.dest is not None and float(np.linalg.norm(self.dest - self.p)) < tol_m and \
            float(np.linalg.norm(self.v)) < 0.05

    def _desired_velocity(self, dt: float) -> np.ndarray | None:
        """The velocity to steer toward; None when parked exactly on the destination. Sets
        `_z_shaped` when the vertical is shaped as AC_PosControl's U axis (a mostly vertical move)."""
        self._z_shaped = False
        if self.dest is None:
            v_des = self.vel_target.copy()
            nxy = math.hypot(v_des[0], v_des[1])
            if nxy > self.speed_xy:
                v_des[:2] *= self.speed_xy / nxy
            v_des[2] = min(max(v_des[2], -self.speed_up), self.speed_dn)
            return v_des
        if self.vz_cmd is not None:
            self.dest[2] = self.p[2]
        d_vec = self.dest - self.p
        d = float(np.linalg.norm(d_vec))
        climbing = self.vz_cmd is not None and abs(self.vz_cmd) > 1e-6
        if d < 1e-3 and not climbing and float(np.linalg.norm(self.v)) < 0.02 and float(np.linalg.norm(self.a)) < 0.05:
            return None
        u = d_vec / max(d, 1e-9)
        smax, amax = self._limits(u)
        # stop at the destination: v = sqrt(2 a d), with a margin so the accel limit can follow
        v_des = u * min(smax, sqrt_controller(d, math.inf, 0.8 * amax), d / dt)
        if self.vz_cmd is not None:
            v_des[2] = self.vz_cmd
        elif self._vertical_move(u):
            v_des[2] = self._shaped_climb(float(d_vec[2]), dt)
            self._z_shaped = True
        return v_des

    @staticmethod
    def _vertical_move(u: np.ndarray) -> bool:
        """A move mostly up or down (a take-off, RTL's climb, a landing's approach)."""
        return abs(u[2]) > 0.7

    def _shaped_climb(self, err_down_m: float, dt: float) -> float:
        """The vertical velocity (NED, m/s) toward a height `err_down_m` away, as AC_PosControl's
        input_pos_vel_accel_U shapes it (libraries/AP_Math/control.cpp, shape_pos_vel_accel):
        sqrt_controller with half the acceleration limit and KPv = jerk / (2 accel), within the
        climb and descent speeds."""
        az, jz = self.params.wpnav_accel_z_mps2, self.params.psc_jerk_z_mps3
        v = math.copysign(sqrt_controller(abs(err_down_m), 0.5 * jz / az, 0.5 * az), err_down_m)
        v = math.copysign(min(abs(v), abs(err_down_m) / dt), err_down_m)
        return min(max(v, -self.speed_up), self.speed_dn)

    def update(self, dt: float) -> None:
        v_des = self._desired_velocity(dt)
        self.v_des = np.zeros(3) if v_des is None else v_des
        if v_des is None:
            self.p, self.v, self.a = self.dest.copy(), np.zeros(3), np.zeros(3)
            return
        s, k = self.spec, self.params
        az = k.pilot_accel_z_mps2 if self.vz_cmd is not None else k.wpnav_accel_z_mps2
        self.a[:2] = _shape(v_des[:2] - self.v[:2], self.v[:2], self.a[:2], s.wpnav_accel_mps2,
                            k.wpnav_jerk_mps3, dt)
        if self._z_shaped:
            self.a[2] = shape_vel_accel(float(v_des[2] - self.v[2]), float(self.a[2]), az, k.psc_jerk_z_mps3, dt)
        else:
            self.a[2:] = _shape(v_des[2:] - self.v[2:], self.v[2:], self.a[2:], az, k.psc_jerk_z_mps3, dt)
        self.v = self.v + self.a * dt
        self.p = self.p + self.v * dt


def sqrt_controller(error: float, p: float, second_ord_lim: float) -> float:
    """ArduPilot's sqrt_controller (libraries/AP_Math/control.cpp) for error >= 0: p * error
    near zero, sqrt(2 a (error - a / 2p^2)) beyond a / p^2 (p = inf: the pure square root)."""
    if math.isinf(p):
        return math.sqrt(2.0 * second_ord_lim * error)
    linear = second_ord_lim / (p * p)
    if error > linear:
        return math.sqrt(2.0 * second_ord_lim * (error - linear / 2.0))
    return error * p


def shape_vel_accel(vel_error: float, accel: float, accel_max: float, jerk_max: float, dt: float) -> float:
    """The next acceleration (one axis) toward a velocity `vel_error` away, as ArduPilot's
    shape_vel_accel (libraries/AP_Math/control.cpp): a sqrt_controller on the velocity error
    (KPa = jerk / accel, limit the jerk), within +-accel_max, reached at most at the jerk limit."""
    target = math.copysign(sqrt_controller(abs(vel_error), jerk_max / accel_max, jerk_max), vel_error)
    target = min(max(target, -accel_max), accel_max)
    return accel + min(max(target - accel, -jerk_max * dt), jerk_max * dt)


def _shape(dv: np.ndarray, v: np.ndarray, a: np.ndarray, amax: float, jmax: float, dt: float) -> np.ndarray:
    """Next acceleration toward a velocity change dv (one axis group).

    Speeding up, the acceleration grows at most at the jerk limit (the S-curve starts of
    AC_WPNav / AC_PosControl); braking and easing off are only acceleration-limited, so
    the reference never overshoots its destination (a simplification of ArduPilot's
    jerk-limited braking, which ends a little later)."""
    target = _clip_norm(dv / dt, amax)
    # "at rest" tolerates a residual speed against the target (a hover's few cm/s): without it a
    # start from a hover would skip the jerk limit and take the whole acceleration at once
    at_rest_mps = 0.05 * float(np.linalg.norm(target))
    speeding = float(target @ v) >= -at_rest_mps and float(target @ a) >= 0 and \
        float(np.linalg.norm(target)) > float(np.linalg.norm(a))
    if speeding:
        return a + _clip_norm(target - a, jmax * dt)
    return target


class PositionController:
    """AC_PosControl-like: position P -> velocity PI -> acceleration (NED)."""

    def __init__(self, spec: SimSpec, params: CopterParams | None = None):
        self.spec = spec
        self.params = params or CopterParams()
        self.kp_pos = np.array([1.0, 1.0, self.params.psc_posz_p])  # PSC_POSXY_P 1, PSC_POSZ_P
        self.kp_vel = np.array([2.0, 2.0, 4.0])
        self.ki_vel = np.array([0.6, 0.6, 1.5])
        self.integ = np.zeros(3)
        self.max_lean = math.radians(spec.angle_max_deg)

    def reset(self) -> None:
        self.integ[:] = 0.0

    def update(self, dt: float, p_ned: np.ndarray, v_ned: np.ndarray, p_ref: np.ndarray,
               v_ref: np.ndarray, a_ref: np.ndarray, hold_xy: bool = True) -> np.ndarray:
        """Acceleration command (3,) NED m/s^2. hold_xy False (ALT_HOLD without sticks):
        no horizontal position or velocity control, the airframe stays level and drifts."""
        self.kp_pos[2] = self.params.psc_posz_p  # a PARAM_SET takes effect at once
        err = p_ref - p_ned
        # a leash, so a far target does not ask for more than the speed limit
        err[:2] = _clip_norm(err[:2], 2.0 * self.spec.wpnav_speed_mps)
        err[2] = min(max(err[2], -2.0), 2.0)
        v_cmd = v_ref + self.kp_pos * err
        v_err = v_cmd - v_ned
        self.integ += self.ki_vel * v_err * dt
        self.integ[:2] = _clip_norm(self.integ[:2], 3.0)
        self.integ[2] = min(max(self.integ[2], -4.0), 4.0)
        a = a_ref + self.kp_vel * v_err + self.integ
        a[:2] = _clip_norm(a[:2], GRAVITY_MPS2 * math.tan(self.max_lean))
        a[2] = min(max(a[2], -8.0), 0.7 * GRAVITY_MPS2)
        if not hold_xy:
            a[:2] = 0.0
            self.integ[:2] = 0.0
        return a


def thrust_vector_attitude(a_ned: np.ndarray, yaw_rad: float, mass_kg: float, max_lean_rad: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Force (3,) NED N the rotors must give for acceleration a_ned, and the
    desired attitude R_ned_body (3, 3) with that thrust direction and heading
    `yaw_rad`. The lean is limited to `max_lean_rad` keeping the vertical part."""
    f = mass_kg * (np.asarray(a_ned, dtype=float) - np.array([0.0, 0.0, GRAVITY_MPS2]))
    f[2] = min(f[2], -0.1 * mass_kg * GRAVITY_MPS2)
    fxy = math.hypot(f[0], f[1])
    lim = -f[2] * math.tan(max_lean_rad)
    if fxy > lim:
        f[:2] *= lim / fxy
    b3 = -f / np.linalg.norm(f)
    b1c = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    b2 = _cross(b3, b1c)
    b2 /= np.linalg.norm(b2)
    b1 = _cross(b2, b3)
    return f, np.column_stack([b1, b2, b3])


class AttitudeController:
    """Attitude P -> body-rate target -> rate P (times inertia) -> torque (FRD, N m)."""

    def __init__(self, quad: QuadSpec):
        self.J = np.array(quad.inertia_kgm2, dtype=float)
        self.kp_ang = np.array([7.0, 7.0, 4.5])
        self.kp_rate = np.array([22.0, 22.0, 10.0])
        self.max_rate = np.array([math.radians(220), math.radians(220), math.radians(120)])
        self._J, self._kp_ang = self.J.tolist(), self.kp_ang.tolist()
        self._kp_rate, self._max_rate = self.kp_rate.tolist(), self.max_rate.tolist()

    def torque(self, R_ned_body: np.ndarray, w_body: np.ndarray, R_des: np.ndarray,
               yaw_rate_ff: float = 0.0) -> np.ndarray:
        """Body torques (3,) N m to turn R_ned_body toward R_des.

        The attitude error is the geometric controller's (Lee et al.):
        e = vee(E - E^T) / 2 with E = R^T R_des, i.e. sin(angle) * axis. It
        equals the rotation vector for small errors; the heading target is
        slewed (ATC_SLEW_YAW) so errors stay well below 90 degrees.
        """
        R, Rd, w = R_ned_body.tolist(), R_des.tolist(), w_body.tolist()

        def col_dot(i: int, j: int) -> float:      # (R^T R_des)[i, j] = R[:, i] . R_des[:, j]
            return R[0][i] * Rd[0][j] + R[1][i] * Rd[1][j] + R[2][i] * Rd[2][j]

        # scalar arithmetic: this runs every physics step, numpy's overhead on 3-vectors dominates
        err = (0.5 * (col_dot(2, 1) - col_dot(1, 2)), 0.5 * (col_dot(0, 2) - col_dot(2, 0)),
               0.5 * (col_dot(1, 0) - col_dot(0, 1)))
        J, kp, kr, mx = self._J, self._kp_ang, self._kp_rate, self._max_rate
        # P on the error plus the heading-rate feed-forward (R^T (0, 0, r) = r times R's last row), rate limited
        w_des = [min(max(kp[i] * err[i] + yaw_rate_ff * R[2][i], -mx[i]), mx[i]) for i in range(3)]
        Jw = [J[i] * w[i] for i in range(3)]
        gyro = (w[1] * Jw[2] - w[2] * Jw[1], w[2] * Jw[0] - w[0] * Jw[2], w[0] * Jw[1] - w[1] * Jw[0])
        return np.array([J[i] * kr[i] * (w_des[i] - w[i]) + gyro[i] for i in range(3)])


class FlightController:
    """Ties the loops together: reference -> position -> attitude -> motors."""

    def __init__(self, spec: SimSpec, params: CopterParams | None = None):
        self.spec = spec
        self.quad = spec.quad
        self.ref = Reference(spec, params)
        self.pos = PositionController(spec, self.ref.params)
        self.att = AttitudeController(spec.quad)
        self.max_lean = math.radians(spec.angle_max_deg)
        self.R_des = np.eye(3)
        self.f_ned = np.zeros(3)
        self.yaw_rate_ff = 0.0

    def update_position(self, dt: float, p_ned: np.ndarray, v_ned: np.ndarray, yaw_rad: float,
                        yaw_rate_ff: float = 0.0, hold_xy: bool = True) -> None:
        """Outer loops (run at the position-controller rate): new R_des and force.
        hold_xy False: horizontal reference follows the vehicle, airframe level (ALT_HOLD)."""
        if not hold_xy:
            self.ref.p[:2], self.ref.v[:2], self.ref.a[:2] = p_ned[:2], v_ned[:2], 0.0
            if self.ref.dest is not None:
                self.ref.dest[:2] = p_ned[:2]
        self.ref.update(dt)
        a = self.pos.update(dt, p_ned, v_ned, self.ref.p, self.ref.v, self.ref.a, hold_xy)
        self.f_ned, self.R_des = thrust_vector_attitude(a, yaw_rad, self.quad.mass_kg, self.max_lean)
        self.yaw_rate_ff = yaw_rate_ff

    def level(self, yaw_rad: float, thrust_n: float) -> None:
        """Manual-style: level attitude at heading `yaw_rad`, collective `thrust_n` (up)."""
        self.R_des = frames.rot_z(yaw_rad)
        self.f_ned = np.array([0.0, 0.0, -thrust_n])
        self.yaw_rate_ff = 0.0

    def body_command(self, R_ned_body: np.ndarray, w_body: np.ndarray) -> tuple[float, np.ndarray]:
        """Inner loops (every physics step): collective thrust N and torques (3,) N m."""
        f, b3 = self.f_ned, R_ned_body[:, 2]
        thrust = -float(f[0] * b3[0] + f[1] * b3[1] + f[2] * b3[2])
        thrust = min(max(thrust, 0.0), 4.0 * self.quad.max_thrust_per_motor_n)
        return thrust, self.att.torque(R_ned_body, w_body, self.R_des, self.yaw_rate_ff)

"""What the simulated autopilot does every outer-loop tick: spool-up and lift-off, the per-mode
behaviour (GUIDED, AUTO, RTL, LAND, BRAKE and the pilot-throttle modes), the GCS failsafe, the
land detector and auto-disarm. A mixin of :class:`sim.autopilot.Autopilot` (its state and
commands live there); split out so each file has one job."""

from __future__ import annotations

import math

import numpy as np

from markercli.mavlink.protocol import PILOT_THROTTLE_MODES, CopterMode
from sim.ap_types import IDLE_THRUST_FRACTION, PRECLAND_TIMEOUT_S, GuidedKind, hover_fraction
from sim import gcs_failsafe


class AutopilotSteps:
    """Per-tick behaviour (see the module docstring)."""

    def physics_step(self) -> None:
        """One physics step: outer loops when due, then the rate loop and the rigid body."""
        if self.steps % self.outer_every == 0:
            self._outer(self.outer_dt)
        self.steps += 1
        s = self.dyn.state
        idle = IDLE_THRUST_FRACTION * self.spec.quad.max_thrust_per_motor_n
        if not self.armed:
            motors = np.zeros(4)
        elif self.landed:
            motors = np.full(4, idle + (self.dyn.hover_thrust_n() / 4 - idle) * self._spool_fraction())
        else:
            thrust, torque = self.fc.body_command(s.R_ned_body, s.w_body_rps)
            motors = self.dyn.mix(thrust, torque)
        self.dyn.step(motors)

    def _spool_fraction(self) -> float:
        """0 at ground idle .. 1 at hover thrust, during a take-off's spool-up and throttle ramp."""
        t = self.takeoff_state
        if t is None:
            return 0.0
        ramp = self.params.mot_spool_time_s + hover_fraction(self.dyn) * self.params.tkoff_slew_time_s
        return min(max(1.0 - (t.climb_at - self.time_s) / max(ramp, 1e-6), 0.0), 0.95)

    def _outer(self, dt: float) -> None:
        self._update_gps(dt)
        if not self._booted_msg and self.booted:
            self._booted_msg = True
            self.set_home_here()
            self.text("GPS 1: detected as u-blox, 3D fix")
            self.text("EKF3 IMU0 initialised")
        if not self._ekf_msg and self.ekf_ready:
            self._ekf_msg = True
            self.text("EKF3 IMU0 is using GPS")
        p, v = self.est_p_ned, self.est_v_ned
        self._failsafes()
        if not self.armed:
            self.fc.ref.reset(p)
            self.yaw.hold(self.yaw_rad)
            return
        if self.takeoff_state is not None and self.landed and not self.taking_off:
            self._lift_off()
        self._run_mode(dt, p, v)
        # the heading follows the velocity steered toward (ArduCopter: AC_PosControl's yaw along the
        # S-curve's track), not the reference's own, which carries what is left of the last move
        self.yaw.update(dt, self.yaw_rad, self.landed, self.fc.ref.v_des, self.time_s)
        if self.landed:
            self.yaw_shaper.reset(self.yaw_rad)
        else:
            self.yaw_shaper.update(dt, self.yaw.target, self.yaw.rate_ff())
        if self.mode == CopterMode.STABILIZE:
            self.fc.level(self.yaw.target, 0.0)
        else:
            self.fc.update_position(dt, p, v, self.yaw_shaper.heading, self.yaw_shaper.rate,
                                    hold_xy=self.mode != CopterMode.ALT_HOLD)
        self._land_detector(dt)
        self._auto_disarm()

    def _update_gps(self, dt: float) -> None:
        self.gps.step(self.time_s, dt, self.dyn.state.p_ned_m)

    def _failsafes(self) -> None:
        gcs_failsafe.check(self)  # armed or not, as Copter::failsafe_gcs_check

    def _land_detector(self, dt: float) -> None:
        """Copter::update_land_detector (ArduCopter/land_detector.cpp): descending, on the
        ground and still for LAND_DETECTOR_TRIGGER_SEC."""
        if self.landed:
            return
        s = self.dyn.state
        if self._commanding_descent() and self.dyn.on_ground() and float(np.linalg.norm(s.v_ned_mps)) < 0.3:
            self._landed_timer += dt
            if self._landed_timer >= self.params.land_detector_trigger_s:
                self.landed = True
                self.takeoff_state = None
                landing_mode = self.mode in (CopterMode.LAND, CopterMode.RTL, CopterMode.AUTO)
                self.text("Land complete" if landing_mode else "Landed")
        else:
            self._landed_timer = 0.0

    def _commanding_descent(self) -> bool:
        if self.mode == CopterMode.STABILIZE:
            return True
        r = self.fc.ref
        if r.vz_cmd is not None:
            return r.vz_cmd > 0
        return (r.dest is None and r.vel_target[2] > 0) or (r.dest is not None and r.dest[2] >= -0.05) \
            or self.land_xy is not None

    def _auto_disarm(self) -> None:
        if not self.armed or not self.landed or self.taking_off:
            return
        if self.mode == CopterMode.LAND:          # LAND disarms as soon as it is on the ground
            self.disarm(force=True, reason="landed")
            return
        if self._took_off:
            if self.mode == CopterMode.RTL or (self.mode == CopterMode.AUTO and self.auto.landing):
                if self.mode == CopterMode.AUTO:
                    self.auto.finish_landing()
                self.disarm(force=True, reason="landed")
            else:
                # landed in GUIDED/LOITER/ALT_HOLD/...: DISARM_DELAY counts from the touch-down
                self._took_off = False
                self._armed_at = self.time_s
        elif self.time_s - self._armed_at > self.spec.disarm_delay_s:
            self.disarm(force=True, reason="auto-disarm (DISARM_DELAY)")

    # ------------------------------------------------------------------ per-mode run
    def _run_mode(self, dt: float, p: np.ndarray, v: np.ndarray) -> None:
        m = self.mode
        if m == CopterMode.GUIDED:
            g = self.guided
            if g.kind == GuidedKind.VELOCITY and self.time_s > g.until:
                self.fc.ref.set_velocity(np.zeros(3))
                g.kind = GuidedKind.VELOCITY_STOPPED
        elif m == CopterMode.AUTO:
            self.auto.run(p)
        elif m == CopterMode.RTL:
            self.rtl.run(p)
        elif m == CopterMode.LAND:
            if not self.landed:
                self.land_step(self.land_xy)
        elif m == CopterMode.BRAKE:
            self._run_brake(dt)
        elif m in PILOT_THROTTLE_MODES:
            self._run_pilot_throttle()

    def _run_brake(self, dt: float) -> None:
        """ModeBrake::run (ArduCopter/mode_brake.cpp): zero desired velocity, height held."""
        ref = self.fc.ref
        if self.landed or ref.dest is not None:
            return
        v = ref.v * math.exp(-dt / self.params.brake_tau_s)
        v[2] = 0.0
        if float(np.linalg.norm(v)) < 0.02:
            ref.set_destination(ref.p.copy())
        else:
            ref.set_velocity(v)

    def _run_pilot_throttle(self) -> None:
        """LOITER / POSHOLD / ALT_HOLD: the height follows the throttle stick
        (ModeLoiter::run, ModePosHold::run, ModeAltHold::run with
        get_pilot_desired_climb_rate); horizontally LOITER and POSHOLD hold position."""
        if self.takeoff_state is not None and not self.landed:
            t = self.takeoff_state    # a NAV_TAKEOFF in a pilot mode (takeoff.start): climb first
            if self.fc.ref.reached(0.1) or self.height_above_home_m() >= t.alt_m - 0.05:
                self.takeoff_state = None
            return
        if self.taking_off:
            return
        climb = self.pilot_climb_rate_mps()
        if self.landed:
            if climb > 0:
                self.start_takeoff(self.height_above_home_m() + 1.0)
            return
        self.fc.ref.set_climb(-climb)

    def land_step(self, xy: np.ndarray) -> None:
        """Descend over xy (or the precision-landing target) at the landing speeds
        (ModeLand, land_run_vertical_control: WPNAV_SPEED_DN above LAND_ALT_LOW, LAND_SPEED below)."""
        if self.landed:
            return
        self.land_xy = xy
        pl = self.precland
        if self.spec.precland_enabled and pl is not None and self.time_s - pl.t <= PRECLAND_TIMEOUT_S:
            xy = pl.xy
        height = self.height_above_home_m()
        vz = self.spec.wpnav_speed_dn_mps if height > self.spec.land_alt_low_m else self.spec.land_speed_mps
        vxy = xy - self.fc.ref.p[:2]
        n = float(np.linalg.norm(vxy))
        if n > self.spec.wpnav_speed_mps:
            vxy *= self.spec.wpnav_speed_mps / n
        self.fc.ref.set_velocity(np.array([vxy[0], vxy[1], vz]))

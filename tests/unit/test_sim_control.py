"""The cascaded controller and the autopilot's modes, in lockstep (no MAVLink)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from markercli import frames
from sim.config import WorldConfig
from markercli.mavlink.protocol import CopterMode
from sim.runner import Simulation

FAST = {"boot_s": 0.5, "ekf_ready_s": 1.0, "rtl_alt_m": 5.0, "rtl_loiter_s": 0.5, "land_alt_low_m": 2.0}


def make(**kw) -> Simulation:
    sim_over = kw.pop("sim", {})
    return Simulation(WorldConfig.model_validate({"seed": 2, "sim": {**FAST, **sim_over}, **kw}),
                      connection=None, camera=False)


def airborne(sim: Simulation, alt: float = 4.0) -> None:
    ap = sim.ap
    sim.run_for(1.1)
    assert ap.set_mode("GUIDED") == 0 and ap.arm() == 0 and ap.takeoff(alt) == 0
    assert sim.run_until(lambda s: abs(-s.truth().p_ned_m[2] - alt - 0.05) < 0.05 and
                         np.linalg.norm(s.truth().v_ned_mps) < 0.05, 15.0)


def test_waypoint_flight_respects_wpnav_limits():
    sim = make(sim={"wpnav_speed_mps": 4.0, "wpnav_accel_mps2": 2.0})
    try:
        airborne(sim)
        ap = sim.ap
        ap.guided_target(np.array([20.0, 0.0, -4.05]), None)
        vmax = tilt_max = 0.0
        t_end = sim.time_s + 15
        while sim.time_s < t_end:
            sim.step(6)
            t = sim.truth()
            vmax = max(vmax, math.hypot(*t.v_ned_mps[:2]))
            roll, pitch, _ = frames.attitude_from_R_ned_body(t.R_ned_body)
            tilt_max = max(tilt_max, math.degrees(max(abs(roll), abs(pitch))))
        p = sim.truth().p_ned_m
        assert np.linalg.norm(p - [20, 0, -4.05]) < 0.1
        assert 3.6 < vmax < 4.4             # WPNAV_SPEED, with a small overshoot
        assert tilt_max < 30.5              # ANGLE_MAX
        # faced the target (WP_YAW_BEHAVIOR 2: look at the next waypoint), so stays north
        assert abs(ap.yaw_rad) < math.radians(2)
    finally:
        sim.close()


def test_lockstep_is_deterministic_with_wind_and_gps_noise():
    def run() -> np.ndarray:
        sim = make(wind={"speed_mps": 4.0, "from_deg": 45.0, "gust_mps": 1.5}, gps_noise_m=0.7)
        try:
            airborne(sim, 3.0)
            sim.ap.guided_target(np.array([5.0, 5.0, -3.05]), None)
            sim.run_for(6.0)
            return np.concatenate([sim.truth().p_ned_m, sim.ap.est_p_ned])
        finally:
            sim.close()
    a, b = run(), run()
    np.testing.assert_array_equal(a, b)
    assert np.linalg.norm(a[:2] - a[3:5]) > 0.01       # the EKF (GPS) error makes truth differ
    assert np.linalg.norm(a[3:5] - [5.0, 5.0]) < 0.3    # the controller holds the ESTIMATE on target


def test_condition_yaw_absolute_relative_and_direction():
    sim = make()
    try:
        airborne(sim, 3.0)
        ap = sim.ap
        assert ap.condition_yaw(90, 0, 0, 0) == 0          # absolute, shortest way
        sim.run_for(3.0)
        assert math.degrees(ap.yaw_rad) == pytest.approx(90, abs=1.5)
        assert ap.condition_yaw(45, 45, -1, 1) == 0        # relative, counter-clockwise
        sim.run_for(2.5)
        assert math.degrees(ap.yaw_rad) == pytest.approx(45, abs=1.5)
        # absolute 30 deg, but clockwise: the long way round (345 deg), at 90 deg/s capped at
        # ATC_SLEW_YAW's 60 deg/s (Mode::AutoYaw::set_fixed_yaw_rad)
        assert ap.condition_yaw(30, 90, 1, 0) == 0
        sim.run_for(1.0)
        assert 60 < math.degrees(ap.yaw_rad) < 120          # went clockwise first, at 60 deg/s
        sim.run_for(5.5)
        assert math.degrees(ap.yaw_rad) == pytest.approx(30, abs=1.5)
        assert ap.condition_yaw(400, 0, 0, 0) != 0 and ap.condition_yaw(10, 0, 0, 2) != 0
    finally:
        sim.close()


def test_guided_velocity_times_out_after_3s():
    sim = make()
    try:
        airborne(sim, 3.0)
        sim.ap.guided_target(None, np.array([1.0, 0.0, 0.0]))
        sim.run_for(2.0)
        assert sim.truth().v_ned_mps[0] > 0.8
        sim.run_for(3.0)
        assert abs(sim.truth().v_ned_mps[0]) < 0.1
    finally:
        sim.close()


def test_land_with_landing_target_lands_on_it_and_disarms():
    sim = make()
    try:
        airborne(sim, 4.0)
        ap = sim.ap
        target = np.array([1.5, -1.0, 0.0])
        assert ap.set_mode("LAND") == 0
        while ap.armed and sim.time_s < 40:
            # what a camera sees: the target's direction in FRD, like LANDING_TARGET position_valid
            t = sim.truth()
            los_frd = t.R_ned_body.T @ (target - t.p_ned_m)
            ap.landing_target(los_frd, float(np.linalg.norm(los_frd)))
            sim.step(24)
        t = sim.truth()
        assert not ap.armed and ap.landed
        assert np.linalg.norm(t.p_ned_m[:2] - target[:2]) < 0.15
    finally:
        sim.close()


def test_gcs_failsafe_rtl_when_heartbeats_stop():
    sim = make(sim={"fs_gcs_enable": 1, "fs_gcs_timeout_s": 2.0})
    try:
        ap = sim.ap
        airborne(sim, 3.0)
        ap.gcs_heartbeat()          # the failsafe watches once a ground station has been heard
        ap.guided_target(np.array([6.0, 0.0, -3.05]), None)
        for _ in range(4):
            ap.gcs_heartbeat()
            sim.run_for(1.0)
        assert ap.mode == CopterMode.GUIDED
        sim.run_for(2.5)
        assert ap.failsafe_gcs and ap.mode == CopterMode.RTL
        assert sim.run_until(lambda s: not s.ap.armed, 40.0)
        assert np.linalg.norm(sim.truth().p_ned_m[:2]) < 0.3
    finally:
        sim.close()


def test_auto_mission_with_takeoff_loiter_and_land():
    from pymavlink.dialects.v20 import ardupilotmega as m

    from markercli import geodesy
    from markercli.mavlink.protocol import MissionItem

    sim = make()
    try:
        ap = sim.ap
        sim.run_for(1.1)
        h = sim.world.home
        lat, lon = geodesy.offset_ned(h.lat_deg, h.lon_deg, 3.0, 3.0)
        items = [ap.home_item(),
                 MissionItem(m.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 3.0, seq=1),
                 MissionItem(m.MAV_CMD_NAV_LOITER_TIME, lat, lon, 3.0, param1=2.0, seq=2),
                 MissionItem(m.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, seq=3)]
        ap.set_mission(items)
        assert ap.arm() == 0
        assert ap.set_mode("AUTO") == 0              # starts with a take-off, so AUTO is allowed landed
        assert ap.mission_start() == 0
        assert sim.run_until(lambda s: not s.ap.armed, 40.0)
        assert list(ap.events.reached) == [1, 2, 3]
        assert np.linalg.norm(sim.truth().p_ned_m[:2] - [3.0, 3.0]) < 0.3
        assert ap.mission_done
    finally:
        sim.close()


@pytest.mark.parametrize("behavior, expect_deg", [(0, 0.0), (1, 90.0), (3, 90.0)])
def test_wp_yaw_behavior(behavior, expect_deg):
    sim = make(sim={"wp_yaw_behavior": behavior})
    try:
        airborne(sim, 3.0)
        sim.ap.guided_target(np.array([0.0, 6.0, -3.05]), None)     # 6 m east
        sim.run_for(6.0)    # 1, 3: the heading follows the desired velocity once it moves (AC_PosControl)
        assert math.degrees(sim.ap.yaw_rad) == pytest.approx(expect_deg, abs=2.0)
    finally:
        sim.close()

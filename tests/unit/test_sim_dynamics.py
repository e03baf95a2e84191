"""The PyBullet rigid body: forces, torques, the mixer, frames at the PyBullet boundary."""

from __future__ import annotations

import math

import numpy as np
import pytest

from markercli import frames
from sim.config import QuadSpec, SimSpec, WorldConfig
from markercli.errors import ConfigError
from markercli.config import parse_model
from sim.dynamics import GRAVITY_MPS2, QuadDynamics, Wind


@pytest.fixture
def dyn():
    d = QuadDynamics(QuadSpec(), 240.0)
    yield d
    d.close()


def test_rests_on_the_ground_disarmed(dyn):
    for _ in range(240):
        s = dyn.step(np.zeros(4))
    assert s.p_ned_m[2] == pytest.approx(-dyn.rest_height_m, abs=2e-3)
    assert np.linalg.norm(s.v_ned_mps) < 1e-2
    assert dyn.on_ground()


def test_hover_thrust_balances_weight_and_full_thrust_climbs(dyn):
    hover = np.full(4, dyn.hover_thrust_n() / 4)
    dyn.motor_n[:] = hover     # spun up already
    for _ in range(120):
        s = dyn.step(hover)
    assert abs(s.v_ned_mps[2]) < 0.01        # neither climbs nor sinks
    full = np.full(4, dyn.quad.max_thrust_per_motor_n)
    for _ in range(48):           # the motors spin up (first-order lag)
        s = dyn.step(full)
    v0 = s.v_ned_mps[2]
    for _ in range(24):
        s = dyn.step(full)
    # a = (4 Tmax - m g - drag) / m upward
    q = dyn.quad
    drag = q.drag_n_per_mps * abs(0.5 * (v0 + s.v_ned_mps[2])) / q.mass_kg
    a_expect = 4 * q.max_thrust_per_motor_n / q.mass_kg - GRAVITY_MPS2 - drag
    assert -(s.v_ned_mps[2] - v0) / 0.1 == pytest.approx(a_expect, rel=0.05)


def test_mixer_produces_the_asked_thrust_and_torques(dyn):
    T, tau = 16.0, np.array([0.3, -0.2, 0.05])
    m = dyn.mix(T, tau)
    assert np.all(m >= 0) and np.all(m <= dyn.quad.max_thrust_per_motor_n)
    np.testing.assert_allclose(dyn.A @ m, [T, *tau], atol=1e-9)
    # saturation: yaw gives way first, roll and pitch are kept
    m = dyn.mix(24.0, np.array([0.5, 0.0, 2.0]))
    out = dyn.A @ m
    assert out[1] == pytest.approx(0.5, abs=1e-6) and out[3] < 2.0


def test_roll_torque_rolls_right_in_frd(dyn):
    """Positive body x torque (FRD) raises the left side: roll right, +roll in MAVLink terms."""
    dyn.motor_n[:] = dyn.hover_thrust_n() / 4
    for _ in range(72):
        s = dyn.step(dyn.mix(dyn.hover_thrust_n(), np.array([0.05, 0.0, 0.0])))
    roll, pitch, yaw = frames.attitude_from_R_ned_body(s.R_ned_body)
    assert roll > 0.02 and abs(pitch) < 1e-3 and abs(yaw) < 1e-3
    assert s.w_body_rps[0] > 0


def test_initial_heading_and_yaw_torque_sign():
    d = QuadDynamics(QuadSpec(), 240.0, heading_rad=math.radians(30))
    try:
        _, _, yaw = frames.attitude_from_R_ned_body(d.state.R_ned_body)
        assert math.degrees(yaw) == pytest.approx(30.0, abs=1e-6)
        d.motor_n[:] = d.hover_thrust_n() / 4
        for _ in range(48):
            s = d.step(d.mix(d.hover_thrust_n(), np.array([0.0, 0.0, 0.05])))
        _, _, yaw = frames.attitude_from_R_ned_body(s.R_ned_body)
        assert math.degrees(yaw) > 30.0      # positive yaw torque turns clockwise seen from above
    finally:
        d.close()


def test_wind_pushes_a_hovering_quad_downwind():
    rng = np.random.default_rng(0)
    d = QuadDynamics(QuadSpec(), 240.0, wind=Wind(5.0, 0.0, 0.0, rng))   # from the north
    try:
        hover = np.full(4, d.hover_thrust_n() / 4)
        d.motor_n[:] = hover
        for _ in range(240):
            s = d.step(hover)
        assert s.v_ned_mps[0] < -0.3 and abs(s.v_ned_mps[1]) < 0.01    # blown south
    finally:
        d.close()


def test_gusts_are_seeded():
    a = Wind(3.0, 90.0, 1.5, np.random.default_rng(5))
    b = Wind(3.0, 90.0, 1.5, np.random.default_rng(5))
    va = [a.step(0.01) for _ in range(500)]
    vb = [b.step(0.01) for _ in range(500)]
    np.testing.assert_array_equal(va, vb)
    mean = np.mean(va, axis=0)
    assert mean[1] == pytest.approx(-3.0, abs=1.0)      # blowing toward the west


def test_sim_schema_checks():
    with pytest.raises(ConfigError, match="ekf_ready_s"):
        parse_model(WorldConfig, {"sim": {"boot_s": 30, "ekf_ready_s": 10}}, "world.yaml")
    with pytest.raises(ConfigError, match="weight"):
        parse_model(WorldConfig, {"sim": {"quad": {"mass_kg": 5.0}}}, "world.yaml")
    with pytest.raises(ConfigError, match="unknown key"):
        parse_model(WorldConfig, {"sim": {"wpnav_sped_mps": 3}}, "world.yaml")
    assert SimSpec().boot_s == 20.0 and SimSpec().ekf_ready_s == 40.0

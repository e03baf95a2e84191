"""The simulator's realistic error sources: GNSS receiver + EKF (sim/sensors.py), Dryden-like
gusts (sim/wind.py), camera latency (sim/runner.py), and the world.yaml settings."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from markercli.config import parse_model
from sim.config import GpsSpec, WorldConfig
from markercli.project_init import example_text
from sim.sensors import GpsReceiver, alpha_beta_gains
from sim.wind import Wind, dryden_scales


def _run_receiver(rx: GpsReceiver, seconds: float, dt: float = 1 / 80, truth=lambda t: np.zeros(3)):
    """Step a receiver; per new fix: (time, raw error (2,), EKF error (2,), fix position (3,))."""
    out, last = [], None
    t = 0.0
    for _ in range(int(round(seconds / dt))):
        t += dt
        rx.step(t, dt, truth(t))
        if rx.fix is not None and rx.fix is not last:
            last = rx.fix
            out.append((t, rx.fix.p_ned_m[:2] - truth(t - rx.lag_s)[:2], rx.ekf_error_ned[:2].copy(), rx.fix.p_ned_m))
    return out


def test_receiver_bias_drifts_with_its_sigma_and_correlation_and_jitter_is_white():
    rx = GpsReceiver(np.random.default_rng(3), drift_m=0.5, drift_tau_s=20.0, noise_m=0.1, lag_s=0.0)
    fixes = _run_receiver(rx, 2000.0)
    t = np.array([f[0] for f in fixes])
    raw = np.array([f[1] for f in fixes])
    assert np.diff(t).mean() == pytest.approx(0.2, abs=1e-3)            # 5 Hz fixes
    assert np.all(np.abs(np.diff(t) - 0.2) < 1 / 80 + 1e-6)
    # total error: bias (0.5) and jitter (0.1) add in variance
    assert raw.std(0) == pytest.approx([math.hypot(0.5, 0.1)] * 2, rel=0.2)
    # fix-to-fix differences are mostly jitter: sqrt(2) * 0.1, plus a little drift
    assert np.diff(raw, axis=0).std(0) == pytest.approx([0.1 * math.sqrt(2)] * 2, rel=0.25)
    # correlation of the error after one correlation time ~ exp(-1) * bias share
    k = int(20.0 / 0.2)
    r = np.mean([np.corrcoef(raw[:-k, i], raw[k:, i])[0, 1] for i in (0, 1)])
    assert r == pytest.approx(math.exp(-1) * 0.25 / (0.25 + 0.01), abs=0.15)


def test_ekf_follows_the_bias_and_smooths_the_jitter():
    rx = GpsReceiver(np.random.default_rng(5), drift_m=0.5, drift_tau_s=60.0, noise_m=0.2, lag_s=0.0)
    fixes = _run_receiver(rx, 1500.0)
    raw = np.array([f[1] for f in fixes])
    ekf = np.array([f[2] for f in fixes])
    assert ekf.std(0) == pytest.approx([0.5, 0.5], rel=0.3)                   # the bias passes
    assert np.diff(ekf, axis=0).std() < 0.4 * np.diff(raw, axis=0).std()       # the jitter does not
    assert np.abs(ekf - raw).std() < 0.2                                        # close to the fixes


def test_fix_is_the_truth_lag_s_ago_and_a_perfect_receiver_adds_nothing():
    rx = GpsReceiver(np.random.default_rng(0), lag_s=0.1)
    fixes = _run_receiver(rx, 5.0, truth=lambda t: np.array([2.0 * t, 0.0, -4.0]))   # 2 m/s north
    for t, _err, ekf, p in fixes[3:]:
        assert p[0] == pytest.approx(2.0 * (t - 0.1), abs=1e-6)
        assert np.all(ekf == 0.0)


def test_alpha_beta_gains_of_ek3_defaults():
    a, b = alpha_beta_gains(0.35, 0.5, 0.2)
    assert 0.1 < a < 0.3 and 0 < b < a
    # more measurement noise: the filter trusts the fixes less
    assert alpha_beta_gains(0.35, 1.0, 0.2)[0] < a


def test_dryden_scales_and_gusts():
    L_uv, L_w, ratio = dryden_scales(4.0)
    assert 25 < L_uv < 35 and L_w == pytest.approx(4.0)
    assert 0.4 < ratio < 0.6
    w = Wind(5.0, 90.0, 1.5, np.random.default_rng(1))
    air = np.array([w.step(0.05, 4.0, np.zeros(3)) for _ in range(20 * 3000)])   # rate-independent model
    # from the east: blows toward the west (-E); mean within 3 standard errors (tau ~ 6 s)
    assert air[:, 1].mean() == pytest.approx(-5.0, abs=3 * 1.5 * math.sqrt(2 * 6.0 / 3000))
    along, across = -air[:, 1] - 5.0, air[:, 0]
    assert along.std() == pytest.approx(1.5, rel=0.25) and across.std() == pytest.approx(1.5, rel=0.25)
    assert air[:, 2].std() == pytest.approx(1.5 * ratio, rel=0.25)
    # correlated over L / V (about 6 s), far longer than a physics step
    lag = 20
    assert np.corrcoef(along[:-lag], along[lag:])[0, 1] > 0.7
    # seeded
    a, b = Wind(3.0, 10.0, 1.0, np.random.default_rng(9)), Wind(3.0, 10.0, 1.0, np.random.default_rng(9))
    assert all(np.array_equal(a.step(0.01, 4.0), b.step(0.01, 4.0)) for _ in range(50))


def test_world_yaml_gps_block_legacy_alias_and_latency():
    w = parse_model(WorldConfig, yaml.safe_load(example_text("world.yaml")), "world.yaml")
    assert w.gps.drift_m > 0 and w.gps.noise_m > 0 and w.gps.rate_hz == 5.0 and w.camera_latency_s > 0
    legacy = parse_model(WorldConfig, {"gps_noise_m": 0.7}, "world.yaml")
    assert legacy.gps == GpsSpec(drift_m=0.7, drift_tau_s=30.0, lag_s=0.0)
    both = parse_model(WorldConfig, {"gps_noise_m": 0.7, "gps": {"noise_m": 0.1}}, "world.yaml")
    assert both.gps.drift_m == 0.0 and both.gps.noise_m == 0.1
    assert WorldConfig().gps.drift_m == 0.0 and WorldConfig().camera_latency_s == 0.0
    with pytest.raises(Exception):
        parse_model(WorldConfig, {"camera_latency_s": -0.1}, "world.yaml")


def test_frames_arrive_late_with_their_capture_time():
    from sim.runner import Simulation

    world = WorldConfig(camera_latency_s=0.08, camera_rate_hz=10.0, sim={"boot_s": 0.5, "ekf_ready_s": 1.0})
    sim = Simulation(world, connection=None, camera=True)
    try:
        seen = []
        while sim.time_s < 1.0:
            sim.step(1)
            f = sim.latest_frame()
            if f is not None and (not seen or f.time_s != seen[-1][1]):
                seen.append((sim.time_s, f.time_s))
        assert len(seen) >= 8
        for now, captured in seen:
            assert now - captured == pytest.approx(0.08, abs=sim.ap.outer_dt + 1e-6)
    finally:
        sim.close()


def test_gps_raw_int_is_the_receivers_fix_and_the_ekf_is_smoother():
    from sim.runner import Simulation

    world = WorldConfig(gps={"drift_m": 0.3, "noise_m": 0.3, "lag_s": 0.1}, seed=4,
                        sim={"boot_s": 0.5, "ekf_ready_s": 1.0})
    sim = Simulation(world, connection=None, camera=False)
    try:
        raw, est = [], []
        for _ in range(100):
            sim.run_for(0.2)
            p = sim.truth().p_ned_m
            raw.append(sim.ap.gps_raw_ned()[:2] - p[:2])
            est.append(sim.ap.est_p_ned[:2] - p[:2])
        raw, est = np.array(raw), np.array(est)
        assert np.diff(est, axis=0).std() < 0.5 * np.diff(raw, axis=0).std()
        assert not np.allclose(raw, est)
    finally:
        sim.close()

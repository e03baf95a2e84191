"""The fly mission's small decisions, without I/O: confirmation, visual steps, search end; logs and frames."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from markercli import frames
from markercli.config import parse_model
from sim.config import WorldConfig
from markercli.flight_log import FlightLog
from markercli.mission_controller import (
    Sighting, TargetTracker, heading_error_deg, search_finished, visual_step,
)
from markercli.sim_truth import markers_from_world, truth_markers_of
from markercli.project_init import example_text
import yaml


def S(t, n, e, mid=7, off=(0.0, 0.0)):
    return Sighting(t, mid, n, e, off, 4.0, 0.0)


def test_confirmation_needs_consecutive_consistent_frames():
    tr = TargetTracker(confirm_frames=3, gate_m=0.5)
    tr.update([S(0, 5.0, 2.0)])
    tr.update([S(1, 5.1, 2.0)])
    assert not tr.confirmed
    tr.update([])  # a frame without the marker breaks the streak
    tr.update([S(3, 5.0, 2.1)])
    tr.update([S(4, 5.05, 2.0)])
    assert not tr.confirmed
    tr.update([S(5, 5.0, 1.95)])
    assert tr.confirmed and tr.confirmed_id == 7
    n, e = tr.estimate_ne()
    assert n == pytest.approx(5.0167, abs=1e-3) and e == pytest.approx(2.0167, abs=1e-3)


def test_confirmation_rejects_inconsistent_geolocation():
    tr = TargetTracker(confirm_frames=3, gate_m=0.5)
    tr.update([S(0, 5.0, 2.0)])
    tr.update([S(1, 5.1, 2.0)])
    tr.update([S(2, 9.0, 2.0)])  # jumps 4 m: starts a new streak
    assert not tr.confirmed
    assert len(tr.streak) == 1
    tr.update([S(3, 9.1, 2.0)])
    tr.update([S(4, 9.0, 2.1)])
    assert tr.confirmed and tr.estimate_ne()[0] == pytest.approx(9.033, abs=1e-2)


def test_confirmation_streak_of_one_id_only():
    tr = TargetTracker(confirm_frames=3, gate_m=2.0)
    tr.update([S(0, 5.0, 2.0, mid=1)])
    tr.update([S(1, 5.0, 2.0, mid=2)])
    tr.update([S(2, 5.0, 2.0, mid=1)])
    assert not tr.confirmed


def test_confirmed_target_ignores_outliers_and_other_ids():
    tr = TargetTracker(confirm_frames=1, gate_m=0.5)
    assert tr.update([S(0, 5.0, 2.0)]) is not None and tr.confirmed
    assert tr.update([S(1, 50.0, 2.0)]) is None
    assert tr.update([S(2, 5.0, 2.0, mid=3)]) is None
    assert tr.misses == 2
    assert tr.estimate_ne() == pytest.approx((5.0, 2.0))
    tr.reset_confirmation()
    assert not tr.confirmed and tr.estimate_ne() is None


def test_visual_step():
    st = visual_step([(0.5, -0.2), (0.52, -0.21), (3.0, 3.0)], tolerance_m=0.1, max_step_m=3.0,
                     rel_alt_m=4.0, target_alt_m=4.0)
    assert not st.done
    assert st.forward_m == pytest.approx(0.52) and st.right_m == pytest.approx(-0.2)  # median, outlier ignored
    assert st.down_m == pytest.approx(0.0)
    st = visual_step([(0.03, 0.04)] * 3, 0.1, 3.0, 4.05, 4.0)
    assert st.done and "0.050" in st.reason
    st = visual_step([(0.03, 0.04)] * 3, 0.1, 3.0, 4.0, 2.0)
    assert not st.done and st.down_m == pytest.approx(2.0)  # descend: positive down
    st = visual_step([(6.0, 8.0)], 0.1, 2.0, 4.0, 4.0)
    assert math.hypot(st.forward_m, st.right_m) == pytest.approx(2.0)
    assert st.forward_m / st.right_m == pytest.approx(0.75)
    with pytest.raises(ValueError):
        visual_step([], 0.1, 1.0, 4.0, 4.0)


def test_horizontal_offset_levels_roll_and_pitch():
    # vehicle pitched nose-up 10 deg, marker straight below in the world
    roll, pitch = 0.0, math.radians(10)
    R = frames.R_ned_body_from_attitude(roll, pitch, 0.3)
    below_ned = np.array([0.0, 0.0, 4.0])
    p_body_marker_m = R.T @ below_ned
    f, r, d = frames.level_from_body(p_body_marker_m, roll, pitch)
    assert abs(f) < 1e-9 and abs(r) < 1e-9 and d == pytest.approx(4.0)
    # 1 m ahead along the heading, level vehicle
    assert frames.level_from_body([1.0, 0.0, 4.0], 0.0, 0.0)[:2] == pytest.approx((1.0, 0.0))


def test_search_finished():
    assert search_finished({1, 2, 3, 4, 5}, 5, 5, False)
    assert not search_finished({1, 2}, 3, 5, True)
    assert search_finished({1, 2, 3, 4}, 5, 5, True)  # the last ITEM_REACHED was lost
    assert not search_finished({1, 2, 3, 4}, 5, 5, False)


def test_heading_error_wraps():
    assert heading_error_deg(math.radians(179), math.radians(-179)) == pytest.approx(-2.0)
    assert heading_error_deg(math.radians(10), math.radians(5)) == pytest.approx(5.0)


def test_world_markers():
    w = parse_model(WorldConfig, yaml.safe_load(example_text("world.yaml")), "world.yaml")
    mk = markers_from_world(w)
    assert mk.dictionary == "DICT_6X6_250" and mk.size_of(7) == pytest.approx(0.4) and mk.is_wanted(7)
    tm = truth_markers_of(w)
    assert tm[0].marker_id == 7 and tm[0].north_m == pytest.approx(-3.0)


def test_flight_log_outputs(tmp_path):
    log = FlightLog(tmp_path / "f")
    for k in range(20):
        log.telemetry.write({"t_s": k * 0.2, "north_m": math.sin(k / 3), "east_m": k * 0.1, "rel_alt_m": 4.0,
                             "true_north_m": math.sin(k / 3) + 0.01, "true_east_m": k * 0.1})
    log.detections.write({"t_s": 1.0, "marker_north_m": 5.5, "marker_east_m": 2.5})
    log.event({"t_s": 0.0, "from": "CONNECT", "to": "TAKEOFF", "reason": "ready"})
    assert (tmp_path / "f" / "telemetry.jsonl.part").exists()
    assert not (tmp_path / "f" / "telemetry.jsonl").exists()
    log.close()
    plan = np.array([[4, 4], [-4, 4], [-4, -4], [4, -4], [4, 4]], dtype=float)
    png = log.plot(plan, (5.5, 2.5), [(5.52, 2.49)])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    log.write_summary({"success": True, "x": float("nan")})
    s = json.loads((tmp_path / "f" / "summary.json").read_text())
    assert s == {"success": True, "x": None}
    rows = [json.loads(x) for x in (tmp_path / "f" / "telemetry.jsonl").read_text().splitlines()]
    assert len(rows) == 20
    # the same folder cannot hold two flights
    from markercli.errors import InputError

    with pytest.raises(InputError, match="already holds a flight"):
        FlightLog(tmp_path / "f")


def test_callback_frames_hand_out_each_frame_once():
    from types import SimpleNamespace

    from markercli.config import Camera
    from markercli.fly import CallbackFrames

    cur = {"f": None}
    src = CallbackFrames(lambda: cur["f"], Camera.from_fov(64, 48, 60.0))
    assert src.read() is None
    cur["f"] = SimpleNamespace(image=np.zeros((48, 64, 3), np.uint8), time_s=1.0, p_ned_m=np.zeros(3),
                               R_ned_body=np.eye(3))
    f = src.read()
    assert f is not None and f.time_s == 1.0 and f.image.shape == (48, 64, 3)
    assert src.read() is None  # the same frame again: nothing new
    cur["f"] = SimpleNamespace(image=np.zeros((48, 64, 3), np.uint8), time_s=1.1)
    assert src.read().time_s == 1.1


def test_rendered_world_is_placed_on_the_vehicles_home():
    from types import SimpleNamespace

    from markercli import geodesy
    from markercli.config import Camera
    from markercli.fly import TelemetryRenderFrames

    world_home = (-35.363261, 149.165230, 584.0)
    seen = []

    class Link:
        def __init__(self, tel):
            self.tel = tel

        def telemetry(self):
            return self.tel

        def now(self):
            return self.tel.time_s

    # the vehicle's home is 0.69 m east of world.yaml's (SITL started from its own parameters)
    vlat, vlon = geodesy.offset_ned(world_home[0], world_home[1], 0.0, 0.69)
    tel = SimpleNamespace(time_s=5.0, lat_deg=vlat, lon_deg=vlon, alt_amsl_m=590.0, roll_rad=0.0, pitch_rad=0.0,
                          yaw_rad=0.0)
    src = TelemetryRenderFrames(lambda p, R: seen.append(p) or np.zeros((48, 64, 3), np.uint8),
                                Camera.from_fov(64, 48, 60.0), Link(tel), world_home)
    assert src.read() is None  # no home yet: nothing is rendered
    placed = src.on_home((vlat, vlon, 584.0))
    assert placed["world_yaml_home_offset_m"] == pytest.approx(0.69, abs=1e-3)
    assert "world.yaml's home is 0.69 m from the vehicle's HOME_POSITION" in placed["note"]
    assert src.read() is not None
    assert seen[-1] == pytest.approx([0.0, 0.0, -6.0], abs=1e-6)  # at the vehicle's home, 6 m up
    near = src.on_home(geodesy.offset_ned(world_home[0], world_home[1], 0.3, 0.0) + (584.0,))
    assert "note" not in near

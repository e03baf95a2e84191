"""Issue 13 part 3: the search's second pass and the final centring's goal (bench/approach_realistic.py).

Driven by the kinematic Bench of test_mission_controller.py: no sockets, no simulator, no clock.
"""

from __future__ import annotations

import math

import pytest
from test_mission_controller import CAM, Bench, states

import markercli.mission_controller as mc
from markercli.config import MissionConfig
from markercli.mission_controller import MoveBody, UploadMission, VehicleState


class EventsBench(Bench):
    """A Bench that keeps the controller's event rows."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.events: list[dict] = []
        orig = self.ctl.step

        def step(obs):
            d = orig(obs)
            self.events.extend(d.events)
            return d
        self.ctl.step = step

    def final_converged(self) -> dict:
        return [e for e in self.events if e.get("state") == "DESCEND" and "converged" in e][-1]


class ShortBench(EventsBench):
    """Its position hold ends `short_m` north of every visual target (a push the hover does not
    take out, as a gust or a drifting GPS does): the camera sees that offset after each correction."""

    def __init__(self, *a, short_m=0.07, **kw):
        super().__init__(*a, **kw)
        self.short_m = short_m

    def command(self, c) -> None:
        super().command(c)
        if isinstance(c, MoveBody) and self.mode == "GUIDED":
            self.target[0] += self.short_m


def test_a_marker_the_first_pass_misses_is_found_by_the_second():
    # 2 m from the square's nearest legs, 2.8 m from the diagonal: outside the 1.7 m the camera
    # sees (a GPS drift moved the real track away from it); the old mission returned to launch
    b = EventsBench(marker=(-2.0, 2.0, 30.0))
    ctl = b.run()
    assert ctl.success, ctl.reason
    ups = b.of_type(UploadMission)
    assert len(ups) == 2 and len(ups[1].items) == 2 + 10  # home, speed, inner and outer square
    second = [e for e in b.events if "second_pass" in e]
    assert second and second[0]["shift_m"] > 1.0 and second[0]["gps_h_acc_m"] is None  # half a line spacing
    assert any("(second pass)" in s["reason"] for s in ctl.state_times)
    assert math.hypot(b.p[0] + 2.0, b.p[1] - 2.0) < 0.05


def test_no_marker_anywhere_still_returns_to_launch_after_the_second_pass():
    b = Bench(marker=None)
    ctl = b.run()
    assert ctl.reason == "marker not found: returned to launch" and states(ctl)[-1] == "RTL"
    assert len(b.of_type(UploadMission)) == 2


def test_the_final_centring_aims_below_the_tolerance():
    b = EventsBench()  # a vehicle that hovers exactly where it is sent
    ctl = b.run()
    assert ctl.success, ctl.reason
    ev = b.final_converged()
    assert ev["goal_m"] == mc.FINAL_AIM * ctl.m.tolerance_m
    assert ctl.final_sighting.horizontal_m <= mc.FINAL_AIM * ctl.m.tolerance_m


def test_an_offset_within_the_tolerance_is_not_accepted_while_time_allows():
    # the hover stays 7 cm off after every correction: within tolerance_m 0.10 but above the
    # aim. The old loop accepted it after TIGHT_STEPS corrections (a few seconds); now it keeps
    # correcting for TIGHT_S, and accepts it once the rising goal reaches 7 cm: accuracy tried
    # for, mission time paid
    b = ShortBench(short_m=0.07)
    ctl = b.run()
    assert ctl.success, ctl.reason
    ev = b.final_converged()
    assert 0.07 <= ev["goal_m"] < 0.08 and ev["centring_s"] >= mc.TIGHT_S
    assert ev["corrections"] > 12
    assert 0.04 < ctl.final_sighting.horizontal_m <= 0.10


def test_a_small_steady_offset_is_accepted_at_once():
    b = ShortBench(short_m=0.03)
    ctl = b.run()
    assert ctl.success, ctl.reason
    ev = b.final_converged()
    assert ev["goal_m"] < ctl.m.tolerance_m and ev["centring_s"] < 10.0


def test_the_first_centring_takes_the_configured_tolerance():
    # APPROACH_VISUAL only brings the marker under the camera for the yaw turn; DESCEND re-centres
    b = ShortBench(MissionConfig(), short_m=0.07)
    b.run()
    ev = next(e for e in b.events if e.get("state") == "APPROACH_VISUAL" and "converged" in e)
    assert ev["goal_m"] == b.ctl.m.tolerance_m and ev["centring_s"] < 10.0


# ---------------------------------------------------------------------------
# The convergence rule, on the visual loop alone
# ---------------------------------------------------------------------------

HOME = (-35.363261, 149.165230, 584.0)


def _loop(state=mc.State.DESCEND, limit_s=60.0):
    ctl = mc.MissionController(MissionConfig(), CAM)
    ctl.home = HOME
    ctl.obs = mc.Observation(0.0, _still(0.0))
    return ctl, mc._VisualLoop(ctl, 2.0, state, limit_s)


def _still(t: float) -> VehicleState:
    """Telemetry of a vehicle at rest over home at 2 m (what an EKF following a GPS drift reports)."""
    return VehicleState(t, HOME[0], HOME[1], HOME[2] + 2.0, 2.0, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, "GUIDED", True, 0.0)


def _feed(ctl, loop, t0: float, offsets: list[tuple[float, float]], dt: float = 0.1):
    """Frames at t0, t0 + dt, ... with these (forward, right) offsets; the loop's last verdict."""
    verdict = None
    for k, (f, r) in enumerate(offsets):
        t = t0 + k * dt
        ctl.obs = mc.Observation(t, _still(t))
        ctl._out = mc.Decision()
        verdict = loop.take(mc.Sighting(t, 7, f, r, (f, r), 2.0, 0.0))
        if verdict is True:
            return True
    return verdict


def test_offset_rate_is_the_slope_of_the_camera_offsets():
    rows = [mc.Sighting(0.1 * k, 7, 0, 0, (0.02 * k, -0.01 * k), 2.0, 0.0) for k in range(5)]
    assert mc.offset_rate_mps(rows) == pytest.approx(math.hypot(0.2, 0.1))
    assert mc.offset_rate_mps(rows[:1]) == 0.0
    assert mc.offset_rate_mps([mc.Sighting(1.0, 7, 0, 0, (0.01, 0.0), 2.0, 0.0)] * 3) == 0.0


def test_predicted_offset_moves_the_median_along_the_rate():
    rows = [mc.Sighting(0.1 * k, 7, 0, 0, (0.0, 0.01 * k), 2.0, 0.0) for k in range(5)]  # 0.1 m/s right
    # median 0.02 m at t 0.2; newest at 0.4; 0.3 s on: 0.02 + 0.1 x 0.5
    assert mc.predicted_offset_m(rows, 0.3) == pytest.approx(0.07)
    assert mc.predicted_offset_m([mc.Sighting(0.0, 7, 0, 0, (0.03, 0.04), 2.0, 0.0)] * 4, 0.3) == pytest.approx(0.05)


def test_a_vehicle_sliding_over_the_marker_is_not_converged_though_its_telemetry_is_still():
    # the camera sees the marker move at 0.2 m/s through the goal: the old rule (3 frames, EKF
    # velocity) accepted the moment the median passed under the goal
    ctl, loop = _loop()
    sliding = [(0.0, -0.06 + 0.02 * k) for k in range(7)]  # -6 cm .. +6 cm in 0.6 s
    assert _feed(ctl, loop, 1.0, sliding) is not True
    ctl, loop = _loop()
    assert _feed(ctl, loop, 1.0, [(0.01, 0.012)] * 8) is True


def test_near_the_timeout_the_looser_rule_accepts_the_tolerance():
    ctl, loop = _loop(limit_s=60.0)
    drifting = [(0.0, 0.07 + 0.015 * (k % 2)) for k in range(6)]  # within 0.10, jittering in the image
    assert _feed(ctl, loop, 10.0, drifting) is not True          # tight goal: 0.04
    assert _feed(ctl, loop, 50.0, drifting) is True               # last 20 s: tolerance_m, 3 frames


def test_the_final_goal_holds_the_aim_then_rises_to_the_tolerance():
    ctl, loop = _loop(limit_s=60.0)
    tol = ctl.m.tolerance_m

    def goal_at(t):
        ctl.obs = mc.Observation(t, _still(t))
        return loop.goal_m()
    assert goal_at(0.0) == goal_at(19.9) == pytest.approx(mc.FINAL_AIM * tol)  # TIGHT_S 20
    assert goal_at(30.0) == pytest.approx((mc.FINAL_AIM + 1.0) / 2 * tol)  # halfway to 40 s
    assert goal_at(40.0) == goal_at(59.0) == pytest.approx(tol)  # the last LAST_CHANCE_S 20
    ctl, loop = _loop(state=mc.State.APPROACH_VISUAL)
    assert loop.goal_m() == tol
    ctl, loop = _loop(limit_s=10.0)  # a short descend_s: the aim for half of it, the tolerance in the last third
    assert goal_at(4.0) == pytest.approx(mc.FINAL_AIM * tol) and goal_at(8.0) == pytest.approx(tol)

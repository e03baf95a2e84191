"""Issue 19 part 5: the aligned heading is held to the end.

Every GUIDED position target after ALIGN carries the aligned heading (without one ArduCopter
applies WP_YAW_BEHAVIOR, ModeGuided::set_yaw_state_rad, and undoes the alignment); DONE is
declared only within yaw_tolerance_deg, else the end is reported as not aligned. Driven by the
kinematic Bench of test_mission_controller.py; the wire format by a pymavlink peer on 127.0.0.1.
"""

from __future__ import annotations

import math
import time

from test_mavlink_link import _hb, pair  # noqa: F401  (the fixture)
from test_mission_controller import DT, Bench

from markercli import frames
from markercli.mavlink_link import mavlink
from markercli.mission_controller import GotoGlobal, MoveBody

#: how fast the bench's heading wanders without a yaw target (deg/s; issue 19 saw 1-1.7 in SITL wind)
WANDER_DPS = 1.5


class YawBench(Bench):
    """A Bench whose heading wanders at WANDER_DPS while its GUIDED target holds no yaw (a copter
    applying its default yaw behaviour in wind), and turns to a target's yaw when it has one.
    ignore_yaw: it never takes a target's yaw (a vehicle that cannot hold the heading);
    wander_dps: how fast the heading wanders then (deg/s)."""

    def __init__(self, *a, ignore_yaw: bool = False, wander_dps: float = WANDER_DPS, **kw):
        super().__init__(*a, **kw)
        self.ignore_yaw = ignore_yaw
        self.wander_dps = wander_dps
        self.yaw_target: float | None = None
        self.aligned_at: float | None = None
        self.hooks.append(YawBench._wander)

    def command(self, c) -> None:
        super().command(c)
        if isinstance(c, (GotoGlobal, MoveBody)) and self.mode == "GUIDED":
            self.yaw_target = None if self.ignore_yaw else c.yaw_rad

    def answer(self, c):
        ack = super().answer(c)
        if type(c).__name__ == "ConditionYaw":
            self.yaw_target = None  # CONDITION_YAW turned it; the next target decides what it holds
        return ack

    def _wander(self) -> None:
        if self.aligned_at is None and str(self.ctl.state) == "ALIGN":
            self.aligned_at = self.t
        if self.aligned_at is None or self.mode != "GUIDED":
            return
        if self.yaw_target is not None:
            self.yaw = self.yaw_target
        else:
            self.yaw = frames.wrap_pi(self.yaw + math.radians(self.wander_dps) * DT)


def _targets_after_align(b: Bench) -> list:
    t_align = next(s["t_s"] for s in b.ctl.state_times if s["state"] == "ALIGN")
    return [c for t, c in b.sent if t > t_align and isinstance(c, (GotoGlobal, MoveBody))]


def test_every_position_target_after_align_carries_the_aligned_heading():
    b = YawBench(marker=(-3.0, 5.0, 30.0))
    ctl = b.run()
    assert ctl.success, ctl.reason
    after = _targets_after_align(b)
    assert after and all(c.yaw_rad is not None for c in after)
    assert all(abs(frames.wrap_180(math.degrees(c.yaw_rad) - 30.0)) <= ctl.m.yaw_tolerance_deg for c in after)
    assert abs(frames.wrap_180(math.degrees(b.yaw) - 30.0)) <= ctl.m.yaw_tolerance_deg
    s = ctl.summary()
    assert s["aligned"] and abs(s["final_yaw_error_deg"]) <= ctl.m.yaw_tolerance_deg
    assert abs(frames.wrap_180(s["held_yaw_deg"] - 30.0)) <= ctl.m.yaw_tolerance_deg


def test_targets_before_align_leave_the_yaw_to_the_vehicle():
    b = YawBench(marker=(-3.0, 5.0, 30.0))
    b.run()
    t_align = next(s["t_s"] for s in b.ctl.state_times if s["state"] == "ALIGN")
    before = [c for t, c in b.sent if t < t_align and isinstance(c, (GotoGlobal, MoveBody))]
    assert before and all(c.yaw_rad is None for c in before)


def test_a_heading_that_cannot_be_held_is_reported_not_aligned():
    b = YawBench(marker=(-3.0, 5.0, 30.0), ignore_yaw=True, wander_dps=6.0)
    ctl = b.run()
    assert not ctl.success
    assert ctl.reason.startswith("not aligned: the heading is") and "yaw_tolerance_deg 3" in ctl.reason
    assert str(ctl.state) == "ABORTED" and "DONE" not in [s["state"] for s in ctl.state_times]
    assert ctl.summary()["aligned"] is False


def test_a_target_with_a_heading_on_the_wire(pair):  # noqa: F811
    link, v = pair
    _hb(v)
    link.connect(timeout_s=5)
    v.mav.attitude_send(1000, 0.0, 0.0, math.radians(90.0), 0, 0, 0)
    time.sleep(0.05)
    link.poll()
    link.move_body_offset(1.0, 0.5, 0.25, yaw_rad=math.radians(92.0))
    link.goto_global(-35.0, 149.0, 4.0, yaw_rad=math.radians(-30.0))
    got = {}
    t0 = time.monotonic()
    while len(got) < 2 and time.monotonic() - t0 < 2:
        m = v.recv_match(type=["SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"],
                         blocking=True, timeout=0.1)
        if m is not None:
            got[m.get_type()] = m
    loc, glo = got["SET_POSITION_TARGET_LOCAL_NED"], got["SET_POSITION_TARGET_GLOBAL_INT"]
    yaw_used = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    # facing east: 1 m forward is east, 0.5 m right is south; the yaw absolute (not body-relative)
    assert loc.coordinate_frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED
    assert math.isclose(loc.x, -0.5, abs_tol=1e-6) and math.isclose(loc.y, 1.0, abs_tol=1e-6) and loc.z == 0.25
    assert not loc.type_mask & yaw_used and loc.type_mask & 0b111 == 0
    assert math.isclose(loc.yaw, math.radians(92.0), rel_tol=1e-6)
    assert not glo.type_mask & yaw_used and math.isclose(glo.yaw, math.radians(-30.0), rel_tol=1e-6)

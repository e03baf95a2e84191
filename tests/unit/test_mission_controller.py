"""The mission controller's decisions, fed made-up observations (no sockets, no simulator).

A tiny kinematic vehicle (:class:`Bench`) turns the controller's commands into the next
observation: it flies toward position targets and waypoints at a fixed speed, answers
commands as a test tells it to (refuse BRAKE, drop the link, ...), and its "camera" sees
the marker when it is within the footprint. A whole flight takes milliseconds, so every
safety rule gets its own test. The end-to-end flights are in tests/integration/test_fly_sim.py.
"""

from __future__ import annotations

import math
import re

import pytest

from markercli import frames, geodesy
from markercli.config import Camera, MissionConfig
from markercli.mission_controller import (
    Ack,
    Arm,
    ConditionYaw,
    Connect,
    Disarm,
    GotoGlobal,
    LandingTarget,
    MarkerFix,
    MissionController,
    MoveBody,
    Observation,
    SetMode,
    StartMission,
    State,
    Takeoff,
    UploadMission,
    VehicleState,
    landing_target_of,
    rc_problem,
)

HOME = (-35.363261, 149.165230, 584.0)
CAM = Camera.from_fov(640, 480, 60.0)
DT = 0.05


class Bench:
    """A kinematic copter answering the controller. refuse: {mode or command class name: kind}."""

    def __init__(self, mission: MissionConfig | None = None, marker=(-3.0, 5.0, 30.0), *, refuse=None,
                 rc_throttle_us=None, land=None, footprint_m=1.7):
        self.m = mission or MissionConfig()
        self.ctl = MissionController(self.m, CAM, land=land)
        self.marker = marker  # north, east, yaw_deg (None: no marker)
        self.refuse = dict(refuse or {})
        self.rc = rc_throttle_us
        self.footprint_m = footprint_m
        self.t = 0.0
        self.p = [0.0, 0.0, 0.0]  # north, east, up (rel alt)
        self.v = [0.0, 0.0, 0.0]
        self.yaw = 0.0
        self.mode, self.armed = "STABILIZE", False
        self.target = None
        self.items: list = []
        self.seq = 0
        self.reached: set[int] = set()
        self.ack = None
        self.link_lost = False
        self.heartbeats = 0
        self.interrupted = False
        self.sent: list = []  # every command, with the time
        self.hooks = []  # callables (bench) run every tick
        self.camera_on = True

    def cut_link(self, state: str, for_s: float, after_s: float = 0.0) -> dict:
        """Lose the link for `for_s` seconds once `after_s` seconds into `state`; the
        returned dict gets the time of the cut, "t"."""
        cut = {}

        def hook(bench):
            if str(bench.ctl.state) == state and "t" not in cut and bench.ctl.now - bench.ctl.state_t0 >= after_s:
                cut["t"] = bench.t
                bench.link_lost = True
            if "t" in cut and bench.t - cut["t"] > for_s:
                bench.link_lost = False
        self.hooks.append(hook)
        return cut

    # ---- the vehicle --------------------------------------------------------------
    def lat_lon(self, n, e):
        return geodesy.offset_ned(HOME[0], HOME[1], n, e)

    def state(self) -> VehicleState:
        lat, lon = self.lat_lon(self.p[0], self.p[1])
        return VehicleState(self.t, lat, lon, HOME[2] + self.p[2], self.p[2], (self.v[0], self.v[1], -self.v[2]),
                            0.0, 0.0, self.yaw, self.mode, self.armed, 0.0)

    def fixes(self):
        if self.marker is None or not self.camera_on or self.p[2] < 1.0:
            return ()
        mn, me, myaw = self.marker
        dn, de = mn - self.p[0], me - self.p[1]
        if math.hypot(dn, de) > self.footprint_m:
            return ()
        f, r, _ = frames.level_from_ned([dn, de, 0.0], self.yaw)
        lat, lon = self.lat_lon(self.p[0], self.p[1])
        mlat, mlon = self.lat_lon(mn, me)
        return (MarkerFix(self.t, 7, lat, lon, (dn, de), (f, r), self.p[2],
                          frames.wrap_180(myaw - math.degrees(self.yaw)), mlat, mlon, (f, r, self.p[2])),)

    def observe(self) -> Observation:
        return Observation(self.t, self.state(), self.armed, self.mode, HOME, True, self.link_lost, 3.0,
                           self.heartbeats, self.interrupted, self.seq if self.mode == "AUTO" else None,
                           frozenset(self.reached), self.rc, self.fixes() if round(self.t / DT) % 2 == 0 else None,
                           self.ack)

    def answer(self, c) -> Ack:
        key = c.mode if isinstance(c, SetMode) else type(c).__name__
        kind = self.refuse.get(key)
        if kind is not None:
            return Ack(c, kind, f"vehicle refused {key}: DENIED" if kind == "refused" else f"timed out: {key}")
        if isinstance(c, SetMode):
            self.mode = c.mode
            if c.mode in ("GUIDED", "BRAKE"):
                self.target = list(self.p)
        elif isinstance(c, Arm):
            self.armed = True
        elif isinstance(c, Disarm):
            self.armed = False
        elif isinstance(c, Takeoff):
            self.target = [self.p[0], self.p[1], c.alt_m]
        elif isinstance(c, UploadMission):
            self.items = list(c.items)
        elif isinstance(c, StartMission):
            self.mode, self.seq = "AUTO", 2
        elif isinstance(c, ConditionYaw):
            self.yaw = frames.wrap_pi(self.yaw + math.radians(c.delta_deg))
        return Ack(c)

    def command(self, c) -> None:
        if isinstance(c, GotoGlobal) and self.mode == "GUIDED":
            n, e, _ = geodesy.ned_from_geodetic(c.lat_deg, c.lon_deg, HOME[2], *HOME)
            self.target = [n, e, c.rel_alt_m]
        elif isinstance(c, MoveBody) and self.mode == "GUIDED":
            dn, de, _ = _ned_from_fr(c.forward_m, c.right_m, self.yaw)
            self.target = [self.p[0] + dn, self.p[1] + de, self.p[2] - c.down_m]

    def fly(self) -> None:
        if self.mode == "AUTO" and self.seq < len(self.items):
            it = self.items[self.seq]
            n, e, _ = geodesy.ned_from_geodetic(it.lat_deg, it.lon_deg, HOME[2], *HOME)
            self.target = [n, e, it.alt_m]
            if math.dist(self.p, self.target) < 0.2:
                self.reached.add(self.seq)
                self.seq += 1
        if self.mode == "RTL":
            self.target = [0.0, 0.0, self.p[2] if math.hypot(*self.p[:2]) > 0.3 else 0.0]
        if self.mode == "LAND":
            self.target = [self.p[0], self.p[1], 0.0]
        if self.mode == "LOITER" and not rc_problem(self.rc) is None:
            self.target = [self.p[0], self.p[1], 0.0]  # ModeLoiter without throttle: descends
        old = list(self.p)
        if self.armed and self.target is not None:
            d = [b - a for a, b in zip(self.p, self.target)]
            h = math.hypot(d[0], d[1])
            k = min(1.0, 2.0 * DT / h) if h > 0 else 0.0
            self.p[0] += d[0] * k
            self.p[1] += d[1] * k
            self.p[2] += max(-1.0 * DT, min(1.0 * DT, d[2]))
        self.v = [(a - b) / DT for a, b in zip(self.p, old)]
        if self.armed and self.p[2] <= 0.0 and self.mode in ("LAND", "RTL", "LOITER") and self.t > 1:
            self.armed = False

    def run(self, max_s: float = 400.0):
        """Fly until the controller is done; returns the controller."""
        while self.t < max_s:
            dec = self.ctl.step(self.observe())
            self.ack = None
            if dec.done:
                return self.ctl
            for c in dec.commands:
                self.sent.append((self.t, c))
                if getattr(c, "needs_ack", False):
                    self.ack = self.answer(c)
                else:
                    self.command(c)
            if not self.link_lost:
                self.heartbeats += 1
            for h in self.hooks:
                h(self)
            self.fly()
            self.t += DT
        raise AssertionError(f"the mission did not end within {max_s} s (state {self.ctl.state})")

    def modes_sent(self) -> list[str]:
        return [c.mode for _t, c in self.sent if isinstance(c, SetMode)]

    def of_type(self, cls) -> list:
        return [c for _t, c in self.sent if isinstance(c, cls)]


def _ned_from_fr(f: float, r: float, yaw: float) -> tuple[float, float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return f * c - r * s, f * s + r * c, 0.0


def states(ctl) -> list[str]:
    return [s["state"] for s in ctl.state_times]


# ---------------------------------------------------------------------------
# A whole mission
# ---------------------------------------------------------------------------


def test_square_search_finds_approaches_aligns_and_descends():
    b = Bench(marker=(-3.0, 5.0, 30.0))
    ctl = b.run()
    assert ctl.success, ctl.reason
    assert states(ctl) == ["CONNECT", "TAKEOFF", "SEARCH", "APPROACH_GPS", "APPROACH_VISUAL", "ALIGN", "DESCEND",
                           "DONE"]
    assert math.hypot(b.p[0] + 3.0, b.p[1] - 5.0) < 0.1 and b.p[2] == pytest.approx(2.0, abs=0.16)
    assert abs(frames.wrap_180(math.degrees(b.yaw) - 30.0)) < 3.0
    up = b.of_type(UploadMission)[0]
    assert [i.command for i in up.items] == [16, 178, 16, 16, 16, 16, 16]
    # before arming: GUIDED; nothing armed before the plan was checked
    assert isinstance(b.sent[0][1], Connect) and b.modes_sent()[0] == "GUIDED"
    assert ctl.summary()["final_state"] == "DONE" and ctl.summary()["marker_id"] == 7


def test_lawnmower_and_land_send_landing_targets():
    m = MissionConfig(pattern="lawnmower", area={"north_min_m": -5, "north_max_m": 5, "east_min_m": -5,
                                                 "east_max_m": 5})
    b = Bench(m, marker=(-3.0, -2.0, -120.0), land=True)
    ctl = b.run()
    assert ctl.success and "LAND" in states(ctl) and b.of_type(LandingTarget) and not b.armed
    # issue 23.5: what is known, not "landed on marker 7": where, how far from the estimate, PLND unverified
    m = re.fullmatch(r"landed at (-?\d+\.\d\d) N, (-?\d+\.\d\d) E of home \(the vehicle's estimate\), "
                     r"(\d+\.\d\d) m from marker 7's estimate; precision landing not verified \(PLND_ENABLED "
                     r"was not read: LANDING_TARGET was sent, the vehicle may have ignored it\)", ctl.reason)
    assert m, ctl.reason
    est = ctl.tracker.estimate_ne()
    n, e, d = float(m[1]), float(m[2]), float(m[3])
    assert (n, e) == (pytest.approx(b.p[0], abs=0.01), pytest.approx(b.p[1], abs=0.01))
    assert d == pytest.approx(math.hypot(est[0] - b.p[0], est[1] - b.p[1]), abs=0.01) and d < 0.5


def test_marker_absent_returns_to_launch():
    b = Bench(marker=None)
    ctl = b.run()
    assert not ctl.success and ctl.reason == "marker not found: returned to launch"
    assert b.modes_sent()[-1] == "RTL" and states(ctl)[-1] == "RTL"


def test_landing_target_angles():
    lt = landing_target_of((0.0, 1.0, 1.0))
    assert lt.angle_x_rad == pytest.approx(math.radians(45)) and lt.angle_y_rad == pytest.approx(0.0)
    lt = landing_target_of((1.0, 0.0, 1.0))
    assert lt.angle_y_rad == pytest.approx(-math.radians(45)) and lt.distance_m == pytest.approx(math.sqrt(2))
    assert landing_target_of((1.0, 0.0, -1.0)) is None


# ---------------------------------------------------------------------------
# Safe actions
# ---------------------------------------------------------------------------


def _hold_sent(b: Bench, after_t: float) -> tuple[list[str], list]:
    modes = [c.mode for t, c in b.sent if isinstance(c, SetMode) and t >= after_t]
    gotos = [c for t, c in b.sent if isinstance(c, GotoGlobal) and t >= after_t]
    return modes, gotos


def test_a_refused_command_holds_with_brake_then_guided_at_the_stopping_point():
    b = Bench(refuse={"ConditionYaw": "refused"})
    ctl = b.run()
    assert not ctl.success and "vehicle refused ConditionYaw" in ctl.reason
    assert "holding position in GUIDED after BRAKE" in ctl.reason
    t_abort = next(s["t_s"] for s in ctl.state_times if s["state"] == "ABORTED")
    modes, gotos = _hold_sent(b, t_abort)
    assert modes == ["BRAKE", "GUIDED"]
    n, e, _ = geodesy.ned_from_geodetic(gotos[-1].lat_deg, gotos[-1].lon_deg, HOME[2], *HOME)
    assert math.hypot(n - b.p[0], e - b.p[1]) < 0.05 and gotos[-1].rel_alt_m == pytest.approx(b.p[2], abs=0.05)
    assert b.mode == "GUIDED" and b.armed and ctl.safe_action == "hold"


def test_hold_without_brake_goes_to_guided():
    b = Bench(refuse={"ConditionYaw": "refused", "BRAKE": "refused"})
    ctl = b.run()
    assert "holding position in GUIDED (" in ctl.reason
    assert b.modes_sent()[-2:] == ["BRAKE", "GUIDED"] and b.mode == "GUIDED"


def test_interrupt_in_every_state_leaves_the_vehicle_holding_or_returning():
    for state in ("TAKEOFF", "SEARCH", "APPROACH_GPS", "APPROACH_VISUAL", "ALIGN", "DESCEND"):
        b = Bench()

        def hook(bench, state=state):
            if str(bench.ctl.state) == state and bench.p[2] > 1.5:
                bench.interrupted = True
        b.hooks.append(hook)
        ctl = b.run()
        assert ctl.reason.startswith("interrupted (Ctrl-C / SIGTERM)"), (state, ctl.reason)
        assert "holding position" in ctl.reason and b.mode == "GUIDED" and b.armed, state
        assert b.p[2] > 1.0, state  # still in the air, not descending


@pytest.mark.parametrize("action, mode", [("rtl", "RTL"), ("land", "LAND"), ("loiter", "LOITER")])
def test_other_safe_actions(action, mode):
    b = Bench(MissionConfig(on_interrupt=action), rc_throttle_us=1500)
    b.hooks.append(lambda bench: setattr(bench, "interrupted", str(bench.ctl.state) == "SEARCH" or bench.interrupted))
    ctl = b.run()
    assert f"vehicle switched to {mode}" in ctl.reason and b.modes_sent()[-1] == mode


def test_loiter_without_rc_is_warned_about():
    b = Bench(MissionConfig(failsafe="loiter"), rc_throttle_us=None)
    notes = []
    orig = b.ctl.step
    b.ctl.step = lambda obs: (d := orig(obs), notes.extend(d.notes))[0]
    b.run()
    assert any("loiter is chosen" in n and "no RC seen" in n for n in notes)
    assert rc_problem(1000) and rc_problem(1500) is None


def test_interrupt_before_the_vehicle_answers_sends_nothing():
    b = Bench(refuse={"Connect": "interrupted"})
    ctl = b.run()
    assert ctl.state is State.ABORTED and "interrupted" in ctl.reason
    assert [type(c) for _t, c in b.sent] == [Connect]


def test_no_vehicle_is_a_link_error():
    b = Bench(refuse={"Connect": "link"})
    ctl = b.run()
    assert ctl.state is State.ABORTED and ctl.reason == "timed out: Connect"
    assert len(b.sent) == 1


def test_link_lost_then_back_holds():
    b = Bench()
    cut = b.cut_link("SEARCH", for_s=2.0, after_s=1.0)
    ctl = b.run()
    assert ctl.link_was_lost and "link came back, vehicle holding position" in ctl.reason
    # nothing but the hold was sent while the link was down
    assert not [c for t, c in b.sent if cut["t"] < t < cut["t"] + 2.0]


def test_link_lost_while_returning_keeps_returning():
    b = Bench(marker=None)
    b.cut_link("RTL", for_s=1.0)
    ctl = b.run()
    assert "link came back, vehicle switched to RTL" in ctl.reason


def test_pilot_override_stops_all_commands():
    b = Bench()
    took = {}

    def hook(bench):
        if str(bench.ctl.state) == "SEARCH" and bench.t > 8 and "t" not in took:
            took["t"] = bench.t
            bench.mode = "LOITER"
    b.hooks.append(hook)
    b.rc = 1500
    ctl = b.run()
    assert "switched to LOITER" in ctl.reason and "no further commands" in ctl.reason
    assert not [c for t, c in b.sent if t > took["t"] + DT]


# ---------------------------------------------------------------------------
# Pre-flight refusals, retries, timeouts
# ---------------------------------------------------------------------------


def test_preflight_refusals_come_before_arming():
    m = MissionConfig.model_construct(**{**MissionConfig().model_dump(), "altitude_m": 130.0,
                                         "timeouts": MissionConfig().timeouts, "area": MissionConfig().area})
    b = Bench(m)
    ctl = b.run()
    assert "pre-flight check" in ctl.reason and "max_altitude_m 120" in ctl.reason
    assert not b.of_type(Arm) and not b.of_type(Takeoff) and not b.armed
    m = MissionConfig.model_construct(**{**MissionConfig().model_dump(), "max_distance_m": 5.0,
                                         "timeouts": MissionConfig().timeouts, "area": MissionConfig().area})
    ctl = (b := Bench(m)).run()
    assert "pre-flight check: the search plan is outside the geofence" in ctl.reason and not b.of_type(Arm)


def test_mission_config_refuses_what_the_fence_cannot_hold():
    with pytest.raises(ValueError, match="above max_altitude_m"):
        MissionConfig(altitude_m=150)
    with pytest.raises(ValueError, match="square search reaches 7.1 m"):
        MissionConfig(square_side_m=10, max_distance_m=7)
    with pytest.raises(ValueError, match="lawnmower search reaches 14.1 m"):
        MissionConfig(pattern="lawnmower", max_distance_m=12)
    assert MissionConfig(altitude_m=100).max_altitude_m == 120.0


def test_upload_timeouts_are_retried_and_refusals_are_not():
    b = Bench(refuse={"UploadMission": "timeout"})

    def hook(bench):
        if bench.of_type(UploadMission):  # the first one timed out
            bench.refuse.pop("UploadMission", None)
    b.hooks.append(hook)
    ctl = b.run()
    assert ctl.success and len(b.of_type(UploadMission)) == 2
    b = Bench(refuse={"UploadMission": "refused"})
    ctl = b.run()
    assert "mission aborted" in ctl.reason and len(b.of_type(UploadMission)) == 1


def test_state_timeout_returns_to_launch():
    m = MissionConfig(timeouts={"approach_gps_s": 0.5})
    b = Bench(m)
    ctl = b.run()
    assert "APPROACH_GPS took longer than 0.5 s: returned to launch" in ctl.reason
    assert states(ctl)[-1] == "RTL"


def test_marker_lost_for_good_returns_to_launch():
    b = Bench(MissionConfig(timeouts={"reacquire_s": 4.0}))
    b.hooks.append(lambda bench: setattr(bench, "camera_on", str(bench.ctl.state) not in
                                         ("APPROACH_VISUAL", "REACQUIRE", "RTL")
                                         and not any(s["state"] == "REACQUIRE" for s in bench.ctl.state_times)))
    ctl = b.run()
    assert "not re-acquired within 4 s" in ctl.reason and states(ctl)[-2:] == ["REACQUIRE", "RTL"]


def test_marker_lost_then_reacquired():
    b = Bench()
    def hook(bench):
        lost = any(s["state"] == "REACQUIRE" for s in bench.ctl.state_times)
        bench.camera_on = not (str(bench.ctl.state) == "APPROACH_VISUAL" and not lost)
    b.hooks.append(hook)
    ctl = b.run()
    st = states(ctl)
    assert ctl.success and "REACQUIRE" in st and st[st.index("REACQUIRE") + 1] == "APPROACH_GPS"


def test_sightings_beyond_the_fence_are_discarded():
    b = Bench(MissionConfig(max_distance_m=6.0), marker=(-4.6, 4.6, 30.0))  # 6.5 m out, seen from WP2
    rows = []
    orig = b.ctl.step
    b.ctl.step = lambda obs: (d := orig(obs), rows.extend(d.detections))[0]
    ctl = b.run()
    assert rows and all("beyond max_distance_m 6" in r["discarded"] for r in rows)
    assert ctl.tracker.confirmed_id is None and ctl.reason == "marker not found: returned to launch"


def test_link_lost_on_the_ground_commands_nothing_when_it_returns():
    b = Bench()
    cut = b.cut_link("TAKEOFF", for_s=1.0)
    ctl = b.run()
    assert "link came back, the vehicle is on the ground" in ctl.reason
    assert not [c for t, c in b.sent if t > cut["t"]] and not b.armed


def test_an_unanswered_yaw_turn_is_measured_again_not_repeated():
    b = Bench()
    answered = {"n": 0}

    def hook(bench):  # the first CONDITION_YAW gets no COMMAND_ACK (and no turn)
        if bench.of_type(ConditionYaw) and answered["n"] == 0:
            answered["n"] = 1
            bench.refuse.pop("ConditionYaw", None)
    b.refuse["ConditionYaw"] = "timeout"
    b.hooks.append(hook)
    ctl = b.run()
    assert ctl.success, ctl.reason
    assert abs(frames.wrap_180(math.degrees(b.yaw) - 30.0)) < 3.0


def test_survey_flies_the_plan_only_and_surveys_what_it_sees():
    b = Bench(marker=(-3.0, 5.0, 30.0))
    b.ctl = MissionController(b.m, CAM, survey=True)
    surveyed = []
    step = b.ctl.step

    def stepped(obs):
        dec = step(obs)
        surveyed.extend(dec.surveyed)
        return dec
    b.ctl.step = stepped
    ctl = b.run()
    assert ctl.success, ctl.reason
    assert states(ctl) == ["CONNECT", "TAKEOFF", "SEARCH", "RTL", "DONE"]
    assert ctl.reason == "survey: 1 markers surveyed, returned to launch"
    assert len(b.of_type(UploadMission)) == 1  # one pass, no second one
    assert [m.marker_id for m in surveyed] == [7]  # named once, when first surveyed
    (m,) = ctl.survey.markers()
    assert math.hypot(m.north_m + 3.0, m.east_m - 5.0) < 0.01 and m.sightings > m.rejected
    assert ctl.summary()["survey"]["markers_found"] == 1

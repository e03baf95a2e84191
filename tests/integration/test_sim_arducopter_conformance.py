"""The simulator refuses what ArduCopter refuses and its modes mean what ArduCopter's mean.

Two kinds of test. The first flies the simulator through the script that was recorded against
ArduCopter SITL (sim/conformance/script.py; the recording and what made it are in
tests/data/sitl/) and compares its figures with the recording's: timings within 15 %, paths and
headings within the bounds sim/conformance/metrics.py states, the same ACK results and modes.
Nothing there compares the simulator with a number stored in the simulator. The others check
refusals that ArduPilot's source decides (each names the function it mirrors; docs/sim.md has
the conformance table). A plain pymavlink ground station over real UDP, the simulator in lockstep.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from markercli import geodesy
from markercli.mavlink.protocol import CopterMode
from sim.conformance import tlog
from sim.conformance.metrics import Row, compare, metrics
from sim.conformance.run import fly_simulator
from sim.conformance.series import FlightLog
from sim_gcs import M, Lockstep, world

RECORDING = Path(__file__).resolve().parents[1] / "data" / "sitl" / "arducopter_script.tlog.gz"


def _airborne(run: Lockstep, alt_m: float = 5.0) -> None:
    assert run.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100000) == 0
    assert run.until(lambda: run.sim.ap.ekf_ready, 5.0)
    assert run.set_mode("GUIDED")
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == M.MAV_RESULT_ACCEPTED
    assert run.until(lambda: run.rel_alt() > alt_m - 0.1 and np.linalg.norm(run.sim.truth().v_ned_mps) < 0.1, 30.0)


def _upload_square(run: Lockstep, alt_m: float = 5.0) -> None:
    from sim_gcs import upload
    h = run.sim.home
    items = [(*geodesy.offset_ned(h.lat_deg, h.lon_deg, n, e), alt_m) for n, e in ((6, 0), (6, 6))]
    assert upload(run, items) == M.MAV_MISSION_ACCEPTED


@pytest.fixture
def run():
    r = Lockstep(world())
    yield r
    r.close()


def test_mission_start_with_nonzero_params_is_denied_before_the_mode_is_looked_at(run):
    """GCS_MAVLINK_Copter::handle_MAV_CMD_MISSION_START (ArduCopter/GCS_MAVLink_Copter.cpp):
    non-zero param1/param2 ("first-item/last item not supported") -> DENIED, in GUIDED and in AUTO;
    NaN counts as non-zero (is_zero)."""
    _airborne(run)
    _upload_square(run)
    assert run.command(M.MAV_CMD_MISSION_START, 1, 0) == M.MAV_RESULT_DENIED
    assert run.command(M.MAV_CMD_MISSION_START, 0, 2) == M.MAV_RESULT_DENIED
    assert run.command(M.MAV_CMD_MISSION_START, math.nan, 0) == M.MAV_RESULT_DENIED
    assert run.sim.ap.mode == CopterMode.GUIDED
    assert run.set_mode("AUTO")
    assert run.command(M.MAV_CMD_MISSION_START, 1, 0) == M.MAV_RESULT_DENIED


def test_mission_start_zero_in_guided_switches_to_auto_and_flies_item_1(run):
    """handle_MAV_CMD_MISSION_START with 0, 0: copter.set_mode(AUTO), set_auto_armed(true),
    mission.start_or_resume() (libraries/AP_Mission/AP_Mission.cpp) -> ACCEPTED, flies item 1."""
    _airborne(run)
    _upload_square(run)
    assert run.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
    assert run.until(lambda: run.hb().custom_mode == CopterMode.AUTO, 1.5)
    assert run.until(lambda: any(m.seq == 1 for m in run.client.of("MISSION_ITEM_REACHED")), 20.0)
    assert np.linalg.norm(run.sim.truth().p_ned_m[:2] - [6.0, 0.0]) < 0.5


def test_mission_start_without_a_mission_fails(run):
    """handle_MAV_CMD_MISSION_START: set_mode(AUTO) refused (ModeAuto::init: no mission) -> FAILED."""
    _airborne(run)
    assert run.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_FAILED
    assert run.sim.ap.mode == CopterMode.GUIDED


def test_guided_with_no_target_holds_position_and_height(run):
    """ModeGuided::init -> pva_control_start / pos hold at the stopping point (ArduCopter/mode_guided.cpp):
    without sticks and without a new target GUIDED holds."""
    _airborne(run, 5.0)
    p0 = run.sim.truth().p_ned_m.copy()
    run.sim.run_for(20.0)
    assert np.linalg.norm(run.sim.truth().p_ned_m - p0) < 0.15


def test_mode_changes_refused_like_arducopter(run):
    """GCS_MAVLINK::_set_mode_common (GCS_Common.cpp): no MAV_MODE_FLAG_CUSTOM_MODE_ENABLED -> DENIED;
    Copter::set_mode refusing (a mode it does not fly, AUTO with no mission) -> FAILED;
    armed without a position, a mode that requires_GPS -> FAILED."""
    assert run.until(lambda: run.sim.ap.booted, 3.0)
    assert run.command(M.MAV_CMD_DO_SET_MODE, 0, 4) == M.MAV_RESULT_DENIED
    assert run.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 99) == M.MAV_RESULT_FAILED
    assert run.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3) == M.MAV_RESULT_FAILED
    assert not run.sim.ap.ekf_ready
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED     # STABILIZE
    assert run.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5) == M.MAV_RESULT_FAILED


def test_arming_and_takeoff_refused_like_arducopter(run):
    """Mode::allows_arming false for AUTO/RTL/LAND/BRAKE (ArduCopter/mode.h) -> arming FAILED;
    Mode::do_user_takeoff (ArduCopter/takeoff.cpp): not armed, a mode without user take-off
    (STABILIZE), or already flying -> handle_MAV_CMD_NAV_TAKEOFF answers FAILED."""
    assert run.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100000) == 0
    assert run.until(lambda: run.sim.ap.ekf_ready, 5.0)
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4) == M.MAV_RESULT_FAILED       # disarmed
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4) == M.MAV_RESULT_FAILED       # STABILIZE
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    assert run.set_mode("BRAKE")
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED               # not armable
    assert run.set_mode("GUIDED")
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3) == M.MAV_RESULT_ACCEPTED
    assert run.until(lambda: run.rel_alt() > 1.0, 10.0)
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3) == M.MAV_RESULT_FAILED       # flying


def test_vehicle_link_hold_brakes_then_holds_in_guided():
    """VehicleLink.hold: BRAKE (ModeBrake::run) until still, then GUIDED (ModeGuided::init holds at
    the stopping point): a stop that needs no RC, flown by the client against the threaded simulator."""
    from markercli.mavlink_link import VehicleLink
    from sim.runner import EmbeddedSim

    link = VehicleLink("udpin:127.0.0.1:0", time_scale=4.0)
    port = link.conn.port.getsockname()[1]
    es = EmbeddedSim(world(), connection=f"udpout:127.0.0.1:{port}", speedup=4.0, camera=False)
    es.start()
    try:
        link.connect(20)
        link.wait_ready(20)
        link.wait_for(link.ekf_ready, 20, "EKF", resend=link.request_streams)
        link.set_mode("GUIDED")
        link.arm()
        link.takeoff(5.0)
        link.wait_for(lambda: link.telemetry().rel_alt_m > 4.8, 20, "5 m")
        lat, lon, _ = link.home()
        far = geodesy.offset_ned(lat, lon, 40.0, 0.0)
        link.goto_global(far[0], far[1], 5.0)
        link.wait_for(lambda: link.telemetry().ground_speed_mps > 3.0, 20, "speed")
        link.hold()
        assert link.mode == "GUIDED"
        link.sleep(5.0)
        t = es.truth()
        assert np.linalg.norm(t.v_ned_mps) < 0.1 and abs(-t.p_ned_m[2] - 5.0) < 0.3 and t.armed
    finally:
        link.close()
        es.stop()


def test_reposition_outside_guided_needs_the_change_mode_flag(run):
    """GCS_MAVLINK_Copter::handle_command_int_do_reposition: not in GUIDED and no
    MAV_DO_REPOSITION_FLAGS_CHANGE_MODE -> DENIED before the location is looked at; with the flag
    it switches to GUIDED and flies there."""
    _airborne(run, 5.0)
    assert run.set_mode("LOITER")
    h = run.sim.home
    lat, lon = geodesy.offset_ned(h.lat_deg, h.lon_deg, 5.0, 0.0)

    def reposition(flags: int) -> int | None:
        n0 = len(run.client.log)
        run.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                 -1, flags, 0, 0, int(lat * 1e7), int(lon * 1e7), 5.0)
        run.until(lambda: any(m.get_type() == "COMMAND_ACK" for m in run.client.log[n0:]), 2.0)
        acks = [m for m in run.client.log[n0:] if m.get_type() == "COMMAND_ACK"]
        return acks[0].result if acks else None

    assert reposition(0) == M.MAV_RESULT_DENIED
    assert reposition(M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE) == M.MAV_RESULT_ACCEPTED
    assert run.sim.ap.mode == CopterMode.GUIDED
    assert run.sim.run_until(lambda s: abs(s.truth().p_ned_m[0] - 5.0) < 0.3, 15.0)


# ---------------------------------------------------------------- against the recorded ArduCopter SITL
@pytest.fixture(scope="module")
def recorded() -> dict:
    return metrics(FlightLog(tlog.read(RECORDING)))


@pytest.fixture(scope="module")
def rows(recorded) -> list[Row]:
    flight = fly_simulator()
    assert flight.ok, "the simulator never accepted the take-off"
    return compare(recorded, metrics(FlightLog(tlog.parse(b"".join(tlog.pack(flight.records))))))


#: figures where the simulator is known to differ from the recording (figure -> what differs). Each is
#: still compared: one that starts to hold fails its test until it is taken off this list, so the
#: list only ever shrinks. bench/sim_vs_sitl.py prints them all; docs/sim.md's conformance table says why.
KNOWN_DIVERGENCES = {
    "mission.leg_2_heading_deg": "stops at each corner and then turns; SITL's S-curves blend the corner "
                                 "(0.64 m inside on leg 3), so its heading turns through it: 184 deg halfway "
                                 "along leg 2, the simulator 147",
    "yaw_relative.to_90pct_s": "a 45 deg CONDITION_YAW reaches 90 % in 0.82 s, SITL in 0.98 s (16 %): the "
                               "attitude input shaping is modelled (ATC_INPUT_TC, ATC_ACCEL_Y_MAX), the "
                               "airframe's slower yaw response (ATC_RAT_YAW_P 0.3) is not",
}


def _holds(rows: list[Row], *prefixes: str) -> None:
    mine = [r for r in rows if r.name.startswith(prefixes)]
    assert mine, f"the recording has no figure {prefixes}"
    bad = [f"{r.name}: ArduCopter {r.recorded}, simulator {r.simulated} ({r.rule.kind} {r.rule.tol:g})"
           for r in mine if not r.ok and r.name not in KNOWN_DIVERGENCES]
    fixed = [f"{r.name} now holds (ArduCopter {r.recorded}, simulator {r.simulated}): take it off KNOWN_DIVERGENCES"
             for r in mine if r.ok and r.name in KNOWN_DIVERGENCES]
    assert not bad and not fixed, "\n".join(bad + fixed)


def test_every_known_divergence_is_a_figure_of_the_recording(rows):
    assert set(KNOWN_DIVERGENCES) <= {r.name for r in rows}
    assert len(KNOWN_DIVERGENCES) <= 2  # of 83 figures: the list only ever shrinks


def test_startup_is_armable_when_it_says_so_like_arducopter(rows):
    """AP_Arming_Copter::mandatory_gps_checks: in GUIDED the pre-arm check (SYS_STATUS
    MAV_SYS_STATUS_PREARM_CHECK, GCS_MAVLINK::send_sys_status) is healthy only once the EKF has
    a position; a client that arms and takes off when it says so is accepted at once."""
    _holds(rows, "startup.")


def test_takeoff_timing_matches_the_recording(rows):
    """Mode::auto_takeoff_run (ArduCopter/takeoff.cpp): spool-up, throttle ramp, climb, the end of
    the climb; both take-offs of the script (0.5, 2.5, 4.75 m, climb rate, overshoot)."""
    _holds(rows, "takeoff.", "retakeoff.")


def test_mission_acks_timings_path_and_end_state_match_the_recording(rows):
    """handle_MAV_CMD_MISSION_START refusals (FAILED without a mission, DENIED for 1,0 and 0,4),
    the square's MISSION_ITEM_REACHED times, headings (WP_YAW_BEHAVIOR) and path, the modes
    seen, and MISSION_CURRENT (seq, total, mission_state) once it is complete."""
    _holds(rows, "mission.")


def test_brake_from_speed_matches_the_recording(rows):
    """ModeBrake::run (ArduCopter/mode_brake.cpp) from 3 m/s: time to 0.3 m/s, distance, height."""
    _holds(rows, "brake.")


def test_guided_body_offsets_and_their_heading_match_the_recording(rows):
    """handle_message_set_position_target_local_ned, BODY_OFFSET_NED, position only: where the
    vehicle goes, how long it takes, and the heading WP_YAW_BEHAVIOR gives it
    (ModeGuided::set_yaw_state_rad -> auto_yaw default -> AC_PosControl's yaw)."""
    _holds(rows, "offset_")


def test_condition_yaw_matches_the_recording(rows):
    """handle_MAV_CMD_CONDITION_YAW -> auto_yaw.set_fixed_yaw: the ACK, the final heading, the time."""
    _holds(rows, "yaw_")


def test_rc_overrides_and_pilot_throttle_match_the_recording(rows):
    """RC_CHANNELS with nobody on the sticks; LOITER climb rates from RC3 overrides 1500 / 1650 /
    1800 (Copter::get_pilot_desired_climb_rate: THR_DZ, PILOT_SPEED_UP, RC3_MIN/MAX); the override
    lapsing (RC_OVERRIDE_TIME), the descent with the throttle low, landing and auto-disarm."""
    _holds(rows, "rc.", "rc_", "loiter.")


def test_rtl_matches_the_recording(rows):
    """ModeRTL (ArduCopter/mode_rtl.cpp): climb to RTL_ALT, return, loiter, land, disarm."""
    _holds(rows, "rtl.")


@pytest.mark.parametrize("mode", ["ALT_HOLD", "POSHOLD"])
def test_other_pilot_throttle_modes_sink_like_recorded_loiter(mode, recorded):
    """ModeAltHold::run / ModePosHold::run take the climb rate from the same
    Copter::get_pilot_desired_climb_rate as LOITER: with no RC they sink at the recorded LOITER
    rate (within 10 %) and land."""
    run = Lockstep(world())
    try:
        _airborne(run, 10.0)
        assert run.set_mode(mode)
        run.sim.run_for(3.0)
        vz = float(run.sim.truth().v_ned_mps[2])
        assert vz == pytest.approx(recorded["rc_lapse.max_descent_mps"], rel=0.10)
        assert run.until(lambda: run.sim.ap.landed, 10.0)
    finally:
        run.close()

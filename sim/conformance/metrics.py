"""The figures of a conformance flight (:mod:`sim.conformance.script`) and how the simulator's
must compare with the recorded ArduCopter's.

:func:`metrics` reduces a :class:`~sim.conformance.series.FlightLog` to named figures (vehicle
seconds, metres, degrees, MAV_RESULT numbers); :data:`RULES` says for each how close the
simulator's must be to the recording's: ``eq`` the same value, ``rel`` within a fraction of
the recorded value (timings: 15 %), ``abs`` within a stated bound in the figure's unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.conformance.gcs import M
from sim.conformance.script import GUIDED, TAKEOFF_M
from sim.conformance.series import FlightLog, crossing, wrap_deg


@dataclass(frozen=True)
class Rule:
    kind: str            # "eq", "rel", "abs" or "deg" (abs on the circle)
    tol: float = 0.0     # rel: fraction; abs: in the figure's unit
    what: str = ""

    def holds(self, ref, got) -> bool:
        if ref is None or got is None:
            return ref is None and got is None
        if self.kind == "eq":
            return ref == got
        if self.kind == "rel":
            return abs(got - ref) <= self.tol * abs(ref)
        if self.kind == "deg":
            return abs(wrap_deg(got - ref)) <= self.tol
        return abs(got - ref) <= self.tol


def _first_accepted(log: FlightLog, cmd: int, step: str) -> float | None:
    return next((t for t, r in log.acks(cmd, step) if r == M.MAV_RESULT_ACCEPTED), None)


def _prearm_ok_in_guided(log: FlightLog) -> float | None:
    """First SYS_STATUS with the pre-arm check healthy while the heartbeat shows GUIDED."""
    for t, m in log.of("SYS_STATUS"):
        hb = [h for tt, h in log.of("HEARTBEAT") if tt <= t]
        if hb and hb[-1].custom_mode == GUIDED and m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK:
            return t
    return None


def _since(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else round(b - a, 3)


def startup(log: FlightLog) -> dict:
    arm = _first_accepted(log, M.MAV_CMD_COMPONENT_ARM_DISARM, "startup")
    tko = _first_accepted(log, M.MAV_CMD_NAV_TAKEOFF, "startup")
    healthy = _prearm_ok_in_guided(log)
    refused = [r for t, r in log.acks(M.MAV_CMD_NAV_TAKEOFF, "startup") if arm is not None and t > arm
               and r != M.MAV_RESULT_ACCEPTED]
    return {"startup.prearm_healthy_to_arm_s": _since(healthy, arm),
            "startup.arm_to_takeoff_accepted_s": _since(arm, tko),
            "startup.ekf_gps_to_takeoff_accepted_s": _since(log.ekf_uses_gps_at(), tko),
            "startup.takeoffs_refused_once_armed": len(refused),
            **_climb(log, tko, log.step("startup")[1], "takeoff")}


def _climb(log: FlightLog, t_start: float | None, t_end: float, name: str) -> dict:
    """A NAV_TAKEOFF to TAKEOFF_M accepted at t_start: when it passed 0.5, 2.5, 4.75 and 4.95 m
    (the last: the end of the climb, AC_PosControl's sqrt_controller with PSC_POSZ_P)."""
    s = log.series
    if t_start is None:
        return {}
    w = s.window(t_start, t_end)
    t, up = s.t[w] - t_start, s.up[w]
    out = {f"{name}.to_{h}m_s": crossing(t, up, h) for h in (0.5, 2.5, TAKEOFF_M - 0.25, TAKEOFF_M - 0.05)}
    out[f"{name}.max_climb_mps"] = round(float(-s.v_ned[w, 2].min()), 2) if w.any() else None
    out[f"{name}.overshoot_m"] = round(float(up.max() - TAKEOFF_M), 2) if w.any() else None
    return out


def mission(log: FlightLog) -> dict:
    out = {"mission.start_without_mission": _results(log, M.MAV_CMD_MISSION_START, "mission_empty")}
    acks = log.in_step("MISSION_ACK", "upload")
    out["mission.upload"] = acks[0][1].type if acks else None
    out["mission.start_1_0_and_0_4"] = _results(log, M.MAV_CMD_MISSION_START, "mission_refusals")
    out["mission.start_0_0"] = _results(log, M.MAV_CMD_MISSION_START, "mission")
    t0, t1 = log.step("mission")
    reached = {m.seq: t for t, m in reversed(log.of("MISSION_ITEM_REACHED", t0, t1))}
    for seq in range(1, 5):
        out[f"mission.reached_{seq}_s"] = _since(t0, reached.get(seq))
    out["mission.modes"] = log.modes("mission")
    s = log.series
    w = s.window(t0, t1)
    moved = np.linalg.norm(s.ne[w] - s.ne[s.at(t0)], axis=1)
    out["mission.leg_1_to_0.5m_s"] = crossing(s.t[w] - t0, moved, 0.5)   # the S-curve's start (WPNAV_JERK)
    cur = log.of("MISSION_CURRENT", t1 - 1.5, t1)
    out["mission.current_at_end"] = [cur[-1][1].seq, cur[-1][1].total, cur[-1][1].mission_state] if cur else None
    out.update(_legs(log, t0, reached))
    return out


def _legs(log: FlightLog, t_start: float, reached: dict[int, float]) -> dict:
    """Per leg: the heading halfway along it, and the path's largest distance from the straight leg."""
    from sim.conformance.script import SQUARE_NE_M
    s, out, prev_t, prev_p = log.series, {}, t_start, np.zeros(2)
    for seq, corner in enumerate(SQUARE_NE_M, start=1):
        if seq not in reached:
            break
        w = s.window(prev_t, reached[seq])
        c = np.array(corner)
        d = (c - prev_p) / np.linalg.norm(c - prev_p)
        rel = s.ne[w] - prev_p
        off = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0])
        out[f"mission.leg_{seq}_offtrack_m"] = round(float(off.max()), 2) if off.size else None
        out[f"mission.leg_{seq}_heading_deg"] = round(float(s.hdg[s.at((prev_t + reached[seq]) / 2)]), 1)
        prev_t, prev_p = reached[seq], c
    return out


def _results(log: FlightLog, cmd: int, step: str) -> list[int]:
    return [r for _, r in log.acks(cmd, step)]


def brake(log: FlightLog) -> dict:
    s = log.series
    t0, t1 = log.step("brake")
    i0 = s.at(t0)
    w = s.window(t0, t1)
    speed = s.speed()
    stop = crossing(s.t[w] - t0, -speed[w], -0.3)
    i_stop = s.at(t0 + stop) if stop is not None else len(s.t) - 1
    return {"brake.mode_result": _results(log, M.MAV_CMD_DO_SET_MODE, "brake"),
            "brake.speed_at_brake_mps": round(float(speed[i0]), 2),
            "brake.heading_at_brake_deg": round(float(s.hdg[i0]), 1),
            "brake.to_0.3mps_s": stop,
            "brake.distance_m": round(float(np.linalg.norm(s.ne[i_stop] - s.ne[i0])), 2),
            "brake.height_change_m": round(float(np.abs(s.up[w] - s.up[i0]).max()), 2),
            "brake.modes": log.modes("brake")}


def offset(log: FlightLog, name: str) -> dict:
    """A body-offset target: where the vehicle went (forward / right of its heading at the start),
    how its heading changed, and how long it took to come within 0.3 m of where it stopped."""
    s = log.series
    t0, t1 = log.step(name)
    i0, i1 = s.at(t0), s.at(t1 - 0.5)
    h = math.radians(s.hdg[i0])
    d = s.ne[i1] - s.ne[i0]
    fwd, right = d[0] * math.cos(h) + d[1] * math.sin(h), -d[0] * math.sin(h) + d[1] * math.cos(h)
    w = s.window(t0, t1)
    far = np.linalg.norm(s.ne[w] - s.ne[i1], axis=1)
    near = crossing(s.t[w] - t0, -far, -0.3)
    return {f"{name}.forward_m": round(float(fwd), 2), f"{name}.right_m": round(float(right), 2),
            f"{name}.heading_change_deg": round(wrap_deg(float(s.hdg[i1] - s.hdg[i0])), 1),
            f"{name}.within_0.3m_s": near}


def yaw(log: FlightLog, name: str) -> dict:
    s = log.series
    t0, t1 = log.step(name)
    i0, i1 = s.at(t0), s.at(t1 - 0.2)
    w = s.window(t0, t1)
    turn = wrap_deg(float(s.hdg[i1] - s.hdg[i0]))
    done = np.abs([wrap_deg(x - s.hdg[i0]) for x in s.hdg[w]])
    t90 = crossing(s.t[w] - t0, done, 0.9 * abs(turn)) if abs(turn) > 1.0 else None
    return {f"{name}.result": _results(log, M.MAV_CMD_CONDITION_YAW, name),
            f"{name}.final_heading_deg": round(float(s.hdg[i1]), 1),
            f"{name}.to_90pct_s": t90}


def _mean_climb(log: FlightLog, step: str, last_s: float = 2.0) -> float:
    s = log.series
    _, t1 = log.step(step)
    w = s.window(t1 - last_s, t1)
    return round(float(-s.v_ned[w, 2].mean()), 2)


def loiter_rc(log: FlightLog) -> dict:
    s = log.series
    rc = log.of("RC_CHANNELS", *log.step("startup"))
    out = {"rc.idle_channels": [rc[-1][1].chancount] + [getattr(rc[-1][1], f"chan{i}_raw") for i in range(1, 9)]
           if rc else None,
           "loiter.mode_result": _results(log, M.MAV_CMD_DO_SET_MODE, "loiter")}
    for name in ("rc_1500", "rc_1650", "rc_1800"):
        out[f"{name}.climb_mps"] = _mean_climb(log, name)
    t0, t1 = log.step("rc_lapse")
    w = s.window(t0, t1)
    vz = s.v_ned[w, 2]
    out["rc_lapse.to_descending_s"] = crossing(s.t[w] - t0, vz, 0.3)
    out["rc_lapse.0.3_to_2mps_s"] = _since(out["rc_lapse.to_descending_s"], crossing(s.t[w] - t0, vz, 2.0))
    out["rc_lapse.max_descent_mps"] = round(float(vz.max()), 2) if vz.size else None
    out.update(_touchdown(log, t0, t1, "rc_lapse"))
    return out


def _touchdown(log: FlightLog, t0: float, t1: float, name: str) -> dict:
    """Touch-down (the first sample below 0.2 m going down) to the first disarmed heartbeat."""
    s = log.series
    w = s.window(t0, t1)
    down = crossing(s.t[w], s.up[w], 0.2, rising=False)
    off = next((t for t, m in log.of("HEARTBEAT", t0, t1)
                if not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and m.type != M.MAV_TYPE_GCS), None)
    return {f"{name}.touchdown_to_disarm_s": _since(down, off), f"{name}.armed_to_disarm_s": _since(t0, off)}


def rtl(log: FlightLog) -> dict:
    s = log.series
    t0, t1 = log.step("retakeoff")
    out = {"retakeoff.arm": _results(log, M.MAV_CMD_COMPONENT_ARM_DISARM, "retakeoff"),
           "retakeoff.takeoff": _results(log, M.MAV_CMD_NAV_TAKEOFF, "retakeoff"),
           **_climb(log, _first_accepted(log, M.MAV_CMD_NAV_TAKEOFF, "retakeoff"), t1, "retakeoff")}
    armed_at = s.ne[s.at(t0)]        # arming set home here
    t0, t1 = log.step("rtl")
    w = s.window(t0, t1)
    top = float(s.up[w].max())
    out.update({"rtl.mode_result": _results(log, M.MAV_CMD_DO_SET_MODE, "rtl"), "rtl.max_height_m": round(top, 2),
                "rtl.to_top_s": crossing(s.t[w] - t0, s.up[w], top - 0.3),
                "rtl.home_distance_at_end_m": round(float(np.linalg.norm(s.ne[s.at(t1 - 0.5)] - armed_at)), 2),
                "rtl.modes": log.modes("rtl")})
    out.update(_touchdown(log, t0, t1, "rtl"))
    return out


def metrics(log: FlightLog) -> dict:
    """Every figure of the flight, by name (None where the flight never got there)."""
    out = {**startup(log), **mission(log), **brake(log)}
    for name in ("offset_forward", "offset_right", "offset_diagonal", "offset_out"):
        out.update(offset(log, name))
    for name in ("yaw_absolute", "yaw_relative"):
        out.update(yaw(log, name))
    out.update(loiter_rc(log))
    out.update(rtl(log))
    return out


TIMING = Rule("rel", 0.15, "timing within 15 %")
#: stated bounds where a figure is not a timing or an exact answer (units of the figure)
BOUNDS: dict[str, Rule] = {
    "startup.prearm_healthy_to_arm_s": Rule("abs", 2.0, "armable when it says so: ARM accepted within 2 s of "
                                                        "SYS_STATUS pre-arm healthy in GUIDED (tries once a second)"),
    "startup.arm_to_takeoff_accepted_s": Rule("abs", 2.0, "NAV_TAKEOFF accepted within 2 s of the arming"),
    "startup.ekf_gps_to_takeoff_accepted_s": Rule("abs", 3.0, "take-off accepted once EKF_STATUS_REPORT says GPS"),
    "takeoff.overshoot_m": Rule("abs", 0.15), "retakeoff.overshoot_m": Rule("abs", 0.15),
    "takeoff.max_climb_mps": Rule("rel", 0.10), "retakeoff.max_climb_mps": Rule("rel", 0.10),
    "brake.speed_at_brake_mps": Rule("abs", 0.3), "brake.height_change_m": Rule("abs", 0.2),
    "brake.distance_m": Rule("rel", 0.15, "stopping distance within 15 %"),
    "rc_1500.climb_mps": Rule("abs", 0.1, "mid stick: no climb"),
    "rc_1650.climb_mps": Rule("rel", 0.15), "rc_1800.climb_mps": Rule("rel", 0.15),
    "rc_lapse.max_descent_mps": Rule("rel", 0.10), "rtl.max_height_m": Rule("abs", 0.5),
    "rtl.home_distance_at_end_m": Rule("abs", 0.5),
}


def rule_for(name: str, value) -> Rule:
    if name in BOUNDS:
        return BOUNDS[name]
    if isinstance(value, (list, int)) and not isinstance(value, bool) and not name.endswith(("_s", "_m")):
        return Rule("eq", what="the same answer")
    if name.endswith("_deg"):
        return Rule("deg", 3.0 if "final" in name else 10.0, "heading")
    if name.endswith("_offtrack_m"):
        return Rule("abs", 0.5, "path within 0.5 m of ArduCopter's")
    if name.endswith("_m"):
        return Rule("abs", 0.3, "where it went, within 0.3 m")
    return TIMING


@dataclass(frozen=True)
class Row:
    name: str
    recorded: object
    simulated: object
    rule: Rule
    ok: bool


def compare(recorded: dict, simulated: dict) -> list[Row]:
    """One row per recorded figure: does the simulator's hold the figure's rule?"""
    rows = []
    for name, ref in recorded.items():
        rule = rule_for(name, ref)
        got = simulated.get(name)
        rows.append(Row(name, ref, got, rule, rule.holds(ref, got)))
    return rows

"""The fixed ground-station script the conformance recordings fly (vehicle seconds throughout).

1. start-up as a third-party client does it: once a second, GUIDED until the heartbeat shows it,
   then ARM, then NAV_TAKEOFF 5 m, until the take-off is ACCEPTED (each ACK is in the log);
2. MISSION_START 0,0 with no mission (FAILED), the 4-waypoint square (8 m, 5 m up, corners
   around home), MISSION_START 1,0 and 0,4 (DENIED), 0,0 (ACCEPTED), until the last item + 4 s;
3. BRAKE from 3 m/s: GUIDED velocity targets north for 5 s, BRAKE, 8 s;
4. GUIDED body offsets, position only (forward 6 m, right 6 m, diagonal 4/4 m), CONDITION_YAW
   0 deg absolute at 30 deg/s and 45 deg relative counter-clockwise;
5. LOITER with RC3 overrides 1500, 1650, 1800 (3 s each), then none: the override lapses, the
   vehicle descends with the throttle low, lands and disarms itself;
6. GUIDED, ARM, NAV_TAKEOFF 5 m, 8 m forward, RTL until disarmed.

Each step starts with a marker (``Gcs.mark``) that :mod:`sim.conformance.metrics` finds.
"""

from __future__ import annotations

from markercli import geodesy
from sim.conformance.gcs import Gcs, M

TAKEOFF_M = 5.0
SQUARE_NE_M = [(4.0, 4.0), (-4.0, 4.0), (-4.0, -4.0), (4.0, -4.0)]
GUIDED, LOITER, RTL, BRAKE = 4, 5, 6, 17
POS_ONLY = 0b110111111000       # SET_POSITION_TARGET type_mask: position only
VEL_ONLY = 0b110111000111       # velocity only


def set_mode(g: Gcs, mode: int) -> int | None:
    return g.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)


def startup(g: Gcs, timeout_s: float = 240.0) -> bool:
    """Streams, then GUIDED / ARM / NAV_TAKEOFF once a second until the take-off is accepted."""
    g.mark("step startup")
    g.until(lambda: g.heartbeat() is not None, 60.0)
    g.request_streams()
    end = g.now() + timeout_s
    while g.now() < end:
        if "GLOBAL_POSITION_INT" not in g.last:
            g.request_streams()          # asked too early (SITL still starting): ask again
        if g.mode() != GUIDED:
            set_mode(g, GUIDED)
        elif not g.armed():
            g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        elif g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M) == M.MAV_RESULT_ACCEPTED:
            return settle(g, 30.0, lambda: g.rel_alt_m() > TAKEOFF_M - 0.15)
        g.wait(1.0)
    return False


def settle(g: Gcs, timeout_s: float, also=lambda: True, speed_mps: float = 0.1) -> bool:
    """Until the vehicle is still (speed below speed_mps for 1 s) and `also()` holds."""
    still_since: list[float] = []

    def still() -> bool:
        if g.speed_mps() >= speed_mps or not also():
            still_since.clear()
            return False
        if not still_since:
            still_since.append(g.now())
        return g.now() - still_since[0] >= 1.0
    return g.until(still, timeout_s)


def home(g: Gcs) -> tuple[float, float]:
    g.until(lambda: "HOME_POSITION" in g.last, 10.0)
    h = g.last["HOME_POSITION"]
    return h.latitude / 1e7, h.longitude / 1e7


def upload(g: Gcs, items: list[tuple[float, float, float]], timeout_s: float = 20.0) -> int | None:
    """Mission upload (item 0 = home); the MISSION_ACK type, None if none came."""
    lat0, lon0 = home(g)
    n0 = len(g.received)
    g.send(g.conn.mav.mission_count_encode(*g.target, len(items) + 1, M.MAV_MISSION_TYPE_MISSION))
    served, end = n0, g.now() + timeout_s
    while g.now() < end:
        g.wait(0.05)
        for _, m in g.received[served:]:
            if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                lat, lon, alt = (lat0, lon0, 0.0) if m.seq == 0 else items[m.seq - 1]
                frame = M.MAV_FRAME_GLOBAL if m.seq == 0 else M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                g.send(g.conn.mav.mission_item_int_encode(
                    *g.target, m.seq, frame, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                    int(round(lat * 1e7)), int(round(lon * 1e7)), alt, M.MAV_MISSION_TYPE_MISSION))
            elif m.get_type() == "MISSION_ACK":
                return m.type
        served = len(g.received)
    return None


def mission(g: Gcs) -> None:
    g.mark("step mission_empty")
    g.command(M.MAV_CMD_MISSION_START, 0, 0)
    lat0, lon0 = home(g)
    items = [(*geodesy.offset_ned(lat0, lon0, n, e), TAKEOFF_M) for n, e in SQUARE_NE_M]
    g.mark("step upload")
    upload(g, items)
    g.mark("step mission_refusals")
    g.command(M.MAV_CMD_MISSION_START, 1, 0)
    g.command(M.MAV_CMD_MISSION_START, 0, 4)
    g.mark("step mission")
    g.command(M.MAV_CMD_MISSION_START, 0, 0)
    last = len(items)
    g.until(lambda: any(m.get_type() == "MISSION_ITEM_REACHED" and m.seq == last for _, m in g.received), 120.0)
    g.wait(4.0)


def brake(g: Gcs) -> None:
    g.mark("step brake_accel")
    set_mode(g, GUIDED)
    for _ in range(50):
        g.send(g.conn.mav.set_position_target_local_ned_encode(
            0, *g.target, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0, 3.0, 0, 0, 0, 0, 0, 0, 0))
        g.wait(0.1)
    g.mark("step brake")
    set_mode(g, BRAKE)
    g.wait(8.0)


def body_offset(g: Gcs, name: str, fwd_m: float, right_m: float, down_m: float = 0.0) -> None:
    g.mark(f"step {name}")
    g.send(g.conn.mav.set_position_target_local_ned_encode(
        0, *g.target, M.MAV_FRAME_BODY_OFFSET_NED, POS_ONLY, fwd_m, right_m, down_m, 0, 0, 0, 0, 0, 0, 0, 0))
    g.wait(1.0)
    settle(g, 20.0)
    g.wait(1.0)


def guided_offsets_and_yaw(g: Gcs) -> None:
    g.mark("step guided_hold")
    set_mode(g, GUIDED)
    settle(g, 15.0)
    body_offset(g, "offset_forward", 6.0, 0.0)
    body_offset(g, "offset_right", 0.0, 6.0)
    g.mark("step yaw_absolute")
    g.command(M.MAV_CMD_CONDITION_YAW, 0.0, 30.0, 0, 0)
    g.wait(10.0)
    g.mark("step yaw_relative")
    g.command(M.MAV_CMD_CONDITION_YAW, 45.0, 0.0, -1, 1)
    g.wait(6.0)
    body_offset(g, "offset_diagonal", 4.0, 4.0)


def rc_override(g: Gcs, throttle_us: int) -> None:
    g.send(g.conn.mav.rc_channels_override_encode(*g.target, 1500, 1500, throttle_us, 1500,
                                                    65535, 65535, 65535, 65535))


def loiter_rc(g: Gcs) -> None:
    g.mark("step loiter")
    set_mode(g, LOITER)
    for name, thr in (("rc_1500", 1500), ("rc_1650", 1650), ("rc_1800", 1800)):
        g.mark(f"step {name}")
        for _ in range(30):
            rc_override(g, thr)
            g.wait(0.1)
    g.mark("step rc_lapse")
    g.until(lambda: not g.armed(), 60.0)
    g.wait(1.0)


def rtl(g: Gcs) -> None:
    g.mark("step retakeoff")
    set_mode(g, GUIDED)
    g.until(lambda: g.mode() == GUIDED, 5.0)
    g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M)
    settle(g, 30.0, lambda: g.rel_alt_m() > TAKEOFF_M - 0.15)
    body_offset(g, "offset_out", 8.0, 0.0)
    g.mark("step rtl")
    set_mode(g, RTL)
    g.until(lambda: not g.armed(), 150.0)
    g.wait(1.0)
    g.mark("step end")


def fly(g: Gcs) -> bool:
    """The whole script; False if the vehicle never accepted the take-off."""
    if not startup(g):
        return False
    mission(g)
    brake(g)
    guided_offsets_and_yaw(g)
    loiter_rc(g)
    rtl(g)
    return True

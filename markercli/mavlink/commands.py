"""Commands to the vehicle: COMMAND_LONG with COMMAND_ACK handling, modes, arming, take-off,
yaw, position targets and LANDING_TARGET. A mixin of :class:`markercli.mavlink_link.VehicleLink`
(uses its `conn`, `protocol` queue, `wait_for`, `latest`, `armed`, `telemetry`)."""

from __future__ import annotations

from typing import Callable

from markercli import frames
from markercli.errors import MissionError
from markercli.mavlink import protocol as proto
from markercli.mavlink.protocol import CopterMode, mavlink

#: telemetry the mission needs, and the rate asked for (Hz); each one is read (LOCAL_POSITION_NED
#: and SYS_STATUS were asked for and never read: GLOBAL_POSITION_INT and EKF_STATUS_REPORT say it)
STREAMS_HZ: dict[str, float] = {
    "ATTITUDE": 20.0,
    "GLOBAL_POSITION_INT": 10.0,
    "GPS_RAW_INT": 2.0,
    "EKF_STATUS_REPORT": 1.0,
    "MISSION_CURRENT": 1.0,
    "HOME_POSITION": 0.5,
    "SYSTEM_TIME": 1.0,
    "RC_CHANNELS": 1.0,
}

#: a position and the heading to hold there (yaw rate ignored: the autopilot's own slew rate)
TYPE_MASK_POSITION_YAW = proto.type_mask(position=True, yaw=True)


class CommandsMixin:
    """COMMAND_LONG / ACK, modes, arming, take-off, targets (see the module docstring)."""

    def _send(self, c: proto.Command, confirmation: int = 0) -> None:
        c.send_long(self.conn.mav, self.target_system, self.target_component, confirmation)

    def request_streams(self, streams: dict[str, float] | None = None) -> None:
        """Ask for each message at its rate with MAV_CMD_SET_MESSAGE_INTERVAL (fire and forget:
        call again while a stream is missing), and for HOME_POSITION once."""
        for name, hz in (streams or STREAMS_HZ).items():
            self._send(proto.set_message_interval(getattr(mavlink, f"MAVLINK_MSG_ID_{name}"), hz))
        self._send(proto.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION))

    def command(self, cmd: int | proto.Command, *params: float, timeout_s: float = 3.0, retries: int = 5,
                accept: tuple[int, ...] = (mavlink.MAV_RESULT_ACCEPTED,)) -> int:
        """COMMAND_LONG, re-sent (confirmation field counting up) until a COMMAND_ACK
        for it arrives. Returns the MAV_RESULT; MissionError if none came or it is not in `accept`."""
        c = cmd if isinstance(cmd, proto.Command) else proto._cmd(cmd, *params)
        name = proto.command_name(c.command)
        self._drop_acks(c.command)
        for attempt in range(retries):
            self._send(c, attempt)
            ack = self.wait_for(lambda: self._find_ack(c.command), timeout_s / retries if retries > 1 else timeout_s,
                                f"COMMAND_ACK for {name}", on_timeout=None)
            if ack is not None:
                if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    ack = self.wait_for(lambda: self._find_ack(c.command, final=True), timeout_s,
                                        f"COMMAND_ACK for {name}", on_timeout=None)
                    if ack is None:
                        continue
                if ack.result not in accept:
                    raise MissionError(f"vehicle refused {name}: {proto.result_name(ack.result)}"
                                       + self._last_statustext())
                return int(ack.result)
        raise MissionError(self.ignored(f"no COMMAND_ACK for {name} after {retries} tries"))

    def ignored(self, what: str) -> str:
        """One line for a vehicle that does not answer: `what`, and, while its HEARTBEATs still
        arrive, that it ignores fly and the likely cause (signing, ids)."""
        if self.link_lost() or not self.heartbeats:
            return what
        if self.signing and self.conn.mav.signing.badsig_count:
            cause = "its messages are signed with another key than --signing-key"
        elif not self.signing and self.vehicle_signs:
            cause = ("it signs its messages, so it requires MAVLink 2 signing: give --signing-key FILE "
                     "(or signing_passphrase in markercli.yaml)")
        else:
            cause = ("it may require MAVLink 2 signing (give --signing-key FILE), or fly's ids "
                     f"({self.conn.mav.srcSystem}/{self.conn.mav.srcComponent}) are not routed to it (--sysid/--compid)")
        return f"the vehicle ignores fly ({what} while its HEARTBEATs arrive): {cause}"

    def _find_ack(self, cmd: int, final: bool = False):
        """The newest unconsumed COMMAND_ACK for `cmd` (consumed: removed from the queue)."""
        for i in range(len(self.protocol) - 1, -1, -1):
            m = self.protocol[i]
            if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                if final and m.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    continue
                del self.protocol[i]
                return m
        return None

    def _last_statustext(self) -> str:
        return f" ({self.statustext[-1]})" if self.statustext else ""

    def _drop_acks(self, cmd: int) -> None:
        for m in [m for m in self.protocol if m.get_type() == "COMMAND_ACK" and m.command == cmd]:
            self.protocol.remove(m)

    def set_mode(self, mode: str | CopterMode, timeout_s: float = 8.0) -> None:
        """Switch flight mode; MAV_CMD_DO_SET_MODE re-sent until HEARTBEAT.custom_mode shows it
        (ArduCopter ignores mode changes during start-up)."""
        try:
            num = CopterMode.of(mode)
        except ValueError:
            raise MissionError(f"unknown flight mode {mode}") from None
        c = proto.set_mode(num)
        self._drop_acks(c.command)

        def done():
            ack = self._find_ack(c.command)
            if ack is not None and ack.result not in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS):
                raise MissionError(f"vehicle refused mode {num.name}: {proto.result_name(ack.result)}"
                                   + self._last_statustext())
            hb = self.latest.get("HEARTBEAT")
            return hb is not None and hb.custom_mode == num

        self.wait_for(done, timeout_s, f"mode {num.name}", resend=lambda: self._send(c), resend_every_s=0.5)

    def arm(self, timeout_s: float = 20.0) -> None:
        """Arm, retrying while the vehicle says FAILED/TEMPORARILY_REJECTED (pre-arm checks,
        EKF not ready); MissionError on DENIED or when it never arms."""
        self._retry_until(proto.arm_disarm(True), lambda: self.armed, timeout_s, "arming")

    def disarm(self, timeout_s: float = 5.0) -> None:
        self._retry_until(proto.arm_disarm(False), lambda: not self.armed, timeout_s, "disarming")

    def takeoff(self, alt_m: float, timeout_s: float = 20.0) -> None:
        """MAV_CMD_NAV_TAKEOFF to `alt_m` above home, retried while MAV_RESULT_FAILED
        (ArduPilot refuses until the EKF is ready). Returns once accepted."""
        state = {"accepted": False}

        def accepted():
            # ACCEPTED, or (its ACK lost and a re-send refused as "already flying") climbing
            tel = self.telemetry()
            return state["accepted"] or (self.armed and tel is not None and tel.rel_alt_m > min(0.5, 0.5 * alt_m))
        self._retry_until(proto.takeoff(alt_m), accepted, timeout_s, f"take-off to {alt_m:g} m", state)

    def _retry_until(self, c: proto.Command, done: Callable[[], bool], timeout_s: float, what: str,
                     accepted: dict | None = None) -> None:
        self._drop_acks(c.command)
        state = {"n": 0, "last": None}

        def send():
            self._send(c, state["n"])
            state["n"] += 1

        def check():
            ack = self._find_ack(c.command)
            if ack is not None:
                state["last"] = ack.result
                if ack.result == mavlink.MAV_RESULT_ACCEPTED and accepted is not None:
                    accepted["accepted"] = True
                elif ack.result in (mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED):
                    raise MissionError(f"vehicle refused {what}: {proto.result_name(ack.result)}"
                                       + self._last_statustext())
            return done()

        try:
            self.wait_for(check, timeout_s, what, resend=send, resend_every_s=1.0)
        except MissionError as exc:
            if "timed out" in str(exc) and state["last"] is not None:
                raise MissionError(f"vehicle did not complete {what} within {timeout_s:g} s "
                                   f"(last answer {proto.result_name(state['last'])}){self._last_statustext()}"
                                   ) from None
            raise

    def hold(self, timeout_s: float = 15.0, still_mps: float = 0.3) -> None:
        """Stop and hold without a pilot: BRAKE (ModeBrake: zero velocity, height held) until
        slower than `still_mps`, then GUIDED, which holds at the stopping point (ModeGuided::init).
        Neither needs RC, unlike LOITER / ALT_HOLD / POSHOLD (throttle low = descend)."""
        self.set_mode(CopterMode.BRAKE, timeout_s)
        self.wait_for(lambda: (t := self.telemetry()) is not None and
                      max(t.ground_speed_mps, abs(t.v_ned_mps[2])) < still_mps,
                      timeout_s, "the vehicle to stop in BRAKE")
        self.set_mode(CopterMode.GUIDED, timeout_s)

    def rc_channel_count(self) -> int | None:
        """RC_CHANNELS.chancount (0: no receiver and no override; SITL reports 8), None before any."""
        rc = self.latest.get("RC_CHANNELS")
        return int(rc.chancount) if rc is not None else None

    def rc_throttle_us(self) -> int | None:
        """RC3 (throttle) PWM from RC_CHANNELS: 0 or RC3_MIN-ish (SITL: 1000) means no pilot
        throttle, so LOITER / ALT_HOLD / POSHOLD would descend. None before any RC_CHANNELS."""
        rc = self.latest.get("RC_CHANNELS")
        return int(rc.chan3_raw) if rc is not None else None

    def condition_yaw_relative(self, delta_deg: float, rate_dps: float = 30.0) -> None:
        """MAV_CMD_CONDITION_YAW relative (param4 = 1): turn by |delta| clockwise (delta > 0)
        or counter-clockwise (delta < 0). Needs GUIDED on ArduPilot."""
        self.command(proto.condition_yaw(abs(delta_deg), rate_dps, 1 if delta_deg >= 0 else -1, True))

    # ---- position targets (streamed: no ACK) --------------------------------

    def goto_global(self, lat_deg: float, lon_deg: float, rel_alt_m: float, yaw_rad: float | None = None) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: a position, and the heading
        to hold there when `yaw_rad` is given (rad, clockwise from north). Without a yaw ArduCopter applies
        WP_YAW_BEHAVIOR (ModeGuided::set_yaw_state_rad: its default yaw), which turns the vehicle."""
        mask = proto.TYPE_MASK_POSITION_ONLY if yaw_rad is None else TYPE_MASK_POSITION_YAW
        self.conn.mav.set_position_target_global_int_send(
            0, self.target_system, self.target_component, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mask, proto.deg_to_e7(lat_deg), proto.deg_to_e7(lon_deg), float(rel_alt_m),
            0, 0, 0, 0, 0, 0, float(yaw_rad or 0.0), 0)

    def move_body_offset(self, forward_m: float, right_m: float, down_m: float, yaw_rad: float | None = None) -> None:
        """Move by this offset (forward, right along the current heading, down; metres) from the current position.

        Without `yaw_rad`: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_OFFSET_NED (9), position only.
        With it (the heading to hold, rad clockwise from north, absolute): the offset is turned into
        north/east with ATTITUDE's yaw (the rotation ArduCopter's rotate_body_frame_to_NE does with its
        own) and sent in MAV_FRAME_LOCAL_OFFSET_NED, whose yaw is absolute; in the body frames ArduCopter
        takes the yaw as relative to its current yaw target (set_fixed_yaw_rad), which re-sent targets
        would add up."""
        if yaw_rad is None:
            self.conn.mav.set_position_target_local_ned_send(
                0, self.target_system, self.target_component, proto.MAV_FRAME_BODY_OFFSET_NED,
                proto.TYPE_MASK_POSITION_ONLY, float(forward_m), float(right_m), float(down_m), 0, 0, 0, 0, 0, 0, 0, 0)
            return
        a = self.latest.get("ATTITUDE")
        heading = float(a.yaw) if a is not None else float(yaw_rad)
        n, e, d = frames.ned_from_level([forward_m, right_m, down_m], heading)
        self.conn.mav.set_position_target_local_ned_send(
            0, self.target_system, self.target_component, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
            TYPE_MASK_POSITION_YAW, float(n), float(e), float(d), 0, 0, 0, 0, 0, 0, float(yaw_rad), 0)

    def landing_target(self, angle_x_rad: float, angle_y_rad: float, distance_m: float,
                       p_body_target_m: tuple[float, float, float] | None = None, time_usec: int = 0) -> None:
        """LANDING_TARGET in MAV_FRAME_BODY_FRD (see protocol.send_landing_target)."""
        proto.send_landing_target(self.conn.mav, angle_x_rad, angle_y_rad, distance_m, p_body_target_m, time_usec)

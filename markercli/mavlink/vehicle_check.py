"""Reading the vehicle before flying it: AUTOPILOT_VERSION and parameters (PARAM_REQUEST_READ /
PARAM_VALUE, re-sent until answered). A mixin of :class:`markercli.mavlink_link.VehicleLink`
(uses its `conn`, `protocol` queue, `wait_for`, `latest`, `command`)."""

from __future__ import annotations

import math

from markercli.mavlink import protocol as proto
from markercli.mavlink.identity import AutopilotVersion
from markercli.mavlink.protocol import mavlink

#: a parameter the vehicle does not have is not answered: give up on it after this many requests
PARAM_SENDS = 6


class VehicleCheckMixin:
    """AUTOPILOT_VERSION and parameter reads (see the module docstring)."""

    def autopilot_version(self, timeout_s: float = 8.0) -> AutopilotVersion | None:
        """MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION) (a MissionError saying the vehicle ignores fly
        when no COMMAND_ACK comes), then the message itself; None when the vehicle has none."""
        self.latest.pop("AUTOPILOT_VERSION", None)
        # 8 tries: on a lossy radio a refusal for "no answer" must not be a lost packet's doing
        result = self.command(proto.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), timeout_s=timeout_s,
                              retries=8, accept=(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_UNSUPPORTED,
                                      mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_DENIED))
        if result != mavlink.MAV_RESULT_ACCEPTED:
            return None
        msg = self.wait_for(lambda: self.latest.get("AUTOPILOT_VERSION"), timeout_s, "AUTOPILOT_VERSION",
                            on_timeout=None)
        return AutopilotVersion.from_message(msg) if msg is not None else None

    def read_params(self, names: list[str], timeout_s: float = 6.0) -> dict[str, float | None]:
        """{name: value} of each parameter (None: no answer, the vehicle has no such parameter).
        PARAM_REQUEST_READ by name, re-sent for the unanswered ones every half vehicle second."""
        values: dict[str, float | None] = {n: None for n in names}
        sends = {n: 0 for n in names}

        def take():
            for m in [m for m in self.protocol if m.get_type() == "PARAM_VALUE"]:
                self.protocol.remove(m)
                name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
                if name in values and math.isfinite(m.param_value):
                    values[name] = float(m.param_value)
            return all(values[n] is not None or sends[n] >= PARAM_SENDS for n in names)

        def ask():
            for n in names:
                if values[n] is None and sends[n] < PARAM_SENDS:
                    self.conn.mav.param_request_read_send(self.target_system, self.target_component, n.encode(), -1)
                    sends[n] += 1

        self.wait_for(take, timeout_s, "parameters", on_timeout=None, resend=ask, resend_every_s=0.5)
        return values

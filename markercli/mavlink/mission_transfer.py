"""The mission protocol (upload, MISSION_SET_CURRENT, MISSION_START, progress). A mixin of
:class:`markercli.mavlink_link.VehicleLink`.

Every message goes to the target autopilot's system and component; the link keeps only the
MISSION_REQUEST / MISSION_ACK addressed to fly's own ids (or to none), so a ground station's
transfer on the same link never steers fly's upload."""

from __future__ import annotations

from dataclasses import replace

from markercli.errors import MissionError
from markercli.mavlink import protocol as proto
from markercli.mavlink.protocol import MissionItem, mavlink

_REQUESTS = ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK")


class MissionTransferMixin:
    """Upload, start and follow a mission (see the module docstring)."""

    def upload_mission(self, items: list[MissionItem], timeout_s: float = 15.0) -> None:
        """Mission protocol upload. `items[0]` is home (seq 0). Answers MISSION_REQUEST_INT and
        legacy MISSION_REQUEST with MISSION_ITEM_INT; MISSION_COUNT re-sent until the first
        request, items re-sent when asked again (packet loss). MissionError on a refusing
        MISSION_ACK or a timeout."""
        items = [replace(it, seq=i) for i, it in enumerate(items)]
        n = len(items)
        for m in [m for m in self.protocol if m.get_type() in _REQUESTS]:
            self.protocol.remove(m)
        state = {"sent_any": False, "last": -1}

        def send_count():
            # nothing asked yet: (re)announce the count; the last item sent but no ACK
            # (lost on the way back): send it again, the vehicle re-ACKs
            if not state["sent_any"]:
                self.conn.mav.mission_count_send(self.target_system, self.target_component, n,
                                                 mavlink.MAV_MISSION_TYPE_MISSION)
            elif state["last"] == n - 1:
                send_item(n - 1)

        def send_item(seq: int):
            proto.send_mission_item_int(self.conn.mav, self.target_system, self.target_component, items[seq],
                                        1 if seq == 0 else 0)

        def step():
            while True:
                m = next((m for m in self.protocol if m.get_type() in _REQUESTS), None)
                if m is None:
                    return False
                self.protocol.remove(m)
                if getattr(m, "mission_type", 0) != mavlink.MAV_MISSION_TYPE_MISSION:
                    continue
                if m.get_type() == "MISSION_ACK":
                    if m.type != mavlink.MAV_MISSION_ACCEPTED:
                        raise MissionError(f"vehicle refused the mission upload: {proto.mission_result_name(m.type)}"
                                           + self._last_statustext())
                    if state["sent_any"] or n == 0:
                        return True
                    continue  # a stale ACK from an earlier transaction
                if 0 <= m.seq < n:
                    state["sent_any"] = True
                    state["last"] = m.seq
                    send_item(m.seq)

        self.wait_for(step, timeout_s, f"the vehicle to take the {n}-item mission", resend=send_count,
                      resend_every_s=1.0)

    def set_current_mission_item(self, seq: int) -> None:
        self.conn.mav.mission_set_current_send(self.target_system, self.target_component, seq)

    def start_mission(self, first: int = 1, timeout_s: float = 5.0) -> None:
        """AUTO from item `first`: MISSION_SET_CURRENT, mode AUTO, then MAV_CMD_MISSION_START
        with param1 = param2 = 0 (ArduCopter DENIES any other: GCS_MAVLink_Copter.cpp,
        handle_MAV_CMD_MISSION_START; AUTO already runs from the current item)."""
        self.set_current_mission_item(first)
        self.set_mode("AUTO", timeout_s)
        self.command(proto.mission_start(), timeout_s=timeout_s,
                     accept=(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_UNSUPPORTED))

    def mission_current(self) -> int | None:
        m = self.latest.get("MISSION_CURRENT")
        return int(m.seq) if m is not None else None

    def reached_items(self) -> set[int]:
        """Sequence numbers of every MISSION_ITEM_REACHED seen so far (kept across polls)."""
        for m in [m for m in self.protocol if m.get_type() == "MISSION_ITEM_REACHED"]:
            self._reached.add(int(m.seq))
            self.protocol.remove(m)
        return self._reached

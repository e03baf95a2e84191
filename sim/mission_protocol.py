"""The mission protocol of the simulated vehicle (GCS_MAVLINK / MissionItemProtocol in
ArduPilot): upload with MISSION_REQUEST_INT (re-requests, timeout), download, clear, set current."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from markercli.mavlink import protocol as proto
from markercli.mavlink.protocol import MissionItem, mavlink
from sim.auto_mission import check_mission_item

if TYPE_CHECKING:
    from sim.autopilot import Autopilot

M = mavlink
#: mission upload: re-request an item after this long, give up after that long without progress (sim s)
MISSION_RETRY_S = 1.0
MISSION_ABANDON_S = 8.0
MAX_MISSION_ITEMS = 700


class MissionProtocol:
    """Mission transfers for one endpoint: the vehicle `ap` whose mission it is, the endpoint's
    MAVLink sender `mav` (pymavlink's MAVLink object) and `send_message(msgid)`, which sends one
    telemetry message now (MISSION_CURRENT after a MISSION_SET_CURRENT). :meth:`handle` is told
    who sent each message (system, component): answers go there outside an upload."""

    def __init__(self, ap: Autopilot, mav, send_message: Callable[[int], bool]):
        self.ap = ap
        self.mav = mav
        self.send_message = send_message
        self.sender: tuple[int, int] = (0, 0)
        self._upload: dict | None = None
        self._last_upload_done: dict | None = None

    def _send_item(self, seq: int, as_int: bool) -> None:
        ap = self.ap
        item = ap.home_item() if seq == 0 else ap.mission[seq]
        current = 1 if seq == ap.mission_current else 0
        if as_int:
            proto.send_mission_item_int(self.mav, *self._dest(), item, current)
        else:
            self.mav.mission_item_send(*self._dest(), seq, item.frame, item.command, current,
                                       item.autocontinue, item.param1, item.param2, item.param3, item.param4,
                                       item.lat_deg, item.lon_deg, item.alt_m, M.MAV_MISSION_TYPE_MISSION)

    def _mission_ack(self, result: int, mission_type: int = M.MAV_MISSION_TYPE_MISSION) -> None:
        self.mav.mission_ack_send(*self._dest(), result, mission_type)

    def _dest(self) -> tuple[int, int]:
        """Where mission messages go: the uploader during an upload, else who asked."""
        return self._upload["dest"] if self._upload is not None else self.sender

    def _request_item(self, seq: int) -> None:
        self.mav.mission_request_int_send(*self._dest(), seq, M.MAV_MISSION_TYPE_MISSION)
        if self._upload is not None:
            self._upload["sent_t"] = self.ap.time_s

    def handle(self, msg, t: str, sender: tuple[int, int]) -> None:
        self.sender = sender
        ap = self.ap
        mtype = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if self._upload is not None and self.sender != self._upload["dest"] and t in (
                "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT"):
            # MissionItemProtocol::handle_mission_count / _item: another station's upload is refused
            self.mav.mission_ack_send(*self.sender, M.MAV_MISSION_DENIED, mtype)
            return
        if t != "MISSION_ACK" and mtype != M.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if t == "MISSION_COUNT":
            if msg.count == 0:
                ap.set_mission([ap.home_item()])
                self._upload = None
                self._mission_ack(M.MAV_MISSION_ACCEPTED)
            elif msg.count > MAX_MISSION_ITEMS:
                self._mission_ack(M.MAV_MISSION_NO_SPACE)
            else:
                self._upload = {"count": msg.count, "items": [], "progress_t": self.ap.time_s,
                                "dest": self.sender}
                self._last_upload_done = None
                self._request_item(0)
        elif t in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            self._item(msg)
        elif t == "MISSION_REQUEST_LIST":
            self.mav.mission_count_send(*self._dest(), max(len(ap.mission), 1),
                                        M.MAV_MISSION_TYPE_MISSION)
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if 0 <= msg.seq < max(len(ap.mission), 1):
                self._send_item(msg.seq, t == "MISSION_REQUEST_INT")
            else:
                self._mission_ack(M.MAV_MISSION_INVALID_SEQUENCE)
        elif t == "MISSION_CLEAR_ALL":
            ap.set_mission([ap.home_item()])
            self._upload = None
            self._mission_ack(M.MAV_MISSION_ACCEPTED)
        elif t == "MISSION_SET_CURRENT":
            if ap.set_mission_current(msg.seq):
                self.send_message(M.MAVLINK_MSG_ID_MISSION_CURRENT)
                ap.events.mission_current_changed = False
            else:
                ap.text(f"Mission: no item {msg.seq}", M.MAV_SEVERITY_WARNING)
        # MISSION_ACK from the ground station ends a download: nothing to do

    def upload_timeouts(self) -> None:
        up = self._upload
        if up is None:
            return
        now = self.ap.time_s
        if now - up["progress_t"] > MISSION_ABANDON_S:
            self._upload = None
            self.mav.mission_ack_send(*up["dest"], M.MAV_MISSION_OPERATION_CANCELLED, M.MAV_MISSION_TYPE_MISSION)
            self.ap.text("Mission upload timed out", M.MAV_SEVERITY_WARNING)
        elif now - up.get("sent_t", 0.0) > MISSION_RETRY_S:
            self._request_item(len(up["items"]))

    def _item(self, msg) -> None:
        """One uploaded item: the next one is checked (check_mission_item) and stored, any other
        re-requests the next; a repeated last item after the upload re-ACKs it (our ACK was lost)."""
        ap = self.ap
        up = self._upload
        if up is None:
            done = self._last_upload_done
            if done is not None and msg.seq == done["count"] - 1:
                self._mission_ack(M.MAV_MISSION_ACCEPTED)   # our ACK was lost: say it again
            return
        nxt = len(up["items"])
        if msg.seq != nxt:
            self._request_item(nxt)
            return
        item = MissionItem.from_message(msg)
        result = check_mission_item(item)
        if result != M.MAV_MISSION_ACCEPTED:
            self._upload = None
            self._mission_ack(result)
            ap.text(f"Mission item {item.seq} rejected", M.MAV_SEVERITY_WARNING)
            return
        up["items"].append(item)
        up["progress_t"] = self.ap.time_s
        if len(up["items"]) == up["count"]:
            ap.set_mission(up["items"])
            self._upload = None
            self._last_upload_done = {"count": up["count"]}
            self._mission_ack(M.MAV_MISSION_ACCEPTED)
            ap.text(f"Flight plan received: {up['count'] - 1} items")
        else:
            self._request_item(len(up["items"]))

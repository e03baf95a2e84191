"""Telling that the vehicle rebooted (issue 26.6): a vehicle restarted within link_timeout_s is a
new vehicle (disarmed, STABILIZE, at its home), not the one the mission flies.

The sign is the boot clock: ``time_boot_ms`` of ATTITUDE, GLOBAL_POSITION_INT, SYSTEM_TIME, ...
going back. One late packet out of order is not a reboot: REBOOT_MESSAGES in a row more than
REBOOT_BACK_S behind the newest are. A rebooted vehicle's first HEARTBEAT may come before any
of its timed messages (a rebooted vehicle streams nothing until asked), so a HEARTBEAT that
disarms an armed vehicle is held back, and the vehicle asked for SYSTEM_TIME, until a message
of the same boot follows (then it is taken in; at most HOLD_HEARTBEATS are held); a held disarm
and one message whose clock went back are a reboot.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

#: a boot clock this far (s) behind the newest, REBOOT_MESSAGES messages in a row: the vehicle rebooted
REBOOT_BACK_S = 2.0
REBOOT_MESSAGES = 3
#: disarming HEARTBEATs held back at most (a vehicle that sends no timed messages still disarms)
HOLD_HEARTBEATS = 3


def _armed(hb) -> bool:
    return bool(hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


class RebootWatch:
    """Watches one vehicle component's messages. :attr:`rebooted`: None, or what was seen
    (boot_clock_before_s, boot_clock_after_s) once it rebooted."""

    def __init__(self):
        self.rebooted: dict | None = None
        self._back = 0  # timed messages in a row behind the newest
        self._hb_on_clock = None  # the newest HEARTBEAT known to be of the boot being flown
        self._held = None  # a disarming HEARTBEAT not yet taken in
        self._held_count = 0
        #: set when a HEARTBEAT is held back: ask the vehicle for its boot clock (SYSTEM_TIME) now
        self.probe = False
        self._same_boot = False  # a timed message of the flown boot came since the last release()

    def skip(self, msg, newest_boot_s: float | None, latest: dict) -> bool:
        """True for a message not to take in (late, or of a rebooted vehicle, or a held HEARTBEAT).
        newest_boot_s: the newest boot clock taken in (None before any); latest: newest message by type
        (its HEARTBEAT is put back to the flown boot's when a reboot is found)."""
        if self.rebooted is not None:
            return True
        if msg.get_type() == "HEARTBEAT":
            return self._heartbeat(msg, newest_boot_s, latest)
        tb = getattr(msg, "time_boot_ms", None)
        if tb is None or newest_boot_s is None or msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
            return False
        if tb / 1000.0 >= newest_boot_s - REBOOT_BACK_S:
            self._back = 0
            self._hb_on_clock = latest.get("HEARTBEAT")
            self._same_boot = True
            return False
        self._back += 1
        # a disarm while armed and a clock gone back are two signs: one late message then suffices
        if self._back >= (1 if self._held is not None else REBOOT_MESSAGES):
            self.rebooted = {"boot_clock_before_s": round(newest_boot_s, 3), "boot_clock_after_s": tb / 1000.0}
            self._held = None
            if self._hb_on_clock is not None:
                latest["HEARTBEAT"] = self._hb_on_clock
        return True

    def _heartbeat(self, msg, newest_boot_s: float | None, latest: dict) -> bool:
        if self._back > 0:
            return True
        if (newest_boot_s is not None and _armed(latest.get("HEARTBEAT")) and not _armed(msg)
                and self._held_count < HOLD_HEARTBEATS):
            self._held, self._held_count = msg, self._held_count + 1
            self.probe = True
            return True
        self._held, self._held_count = None, 0
        return False

    def release(self):
        """The held HEARTBEAT to take in now (a timed message of the same boot came after it), or None."""
        if not self._same_boot or self.rebooted is not None:
            return None
        self._same_boot = False
        hb, self._held, self._held_count = self._held, None, 0
        return hb

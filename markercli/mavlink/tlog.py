"""The .tlog telemetry log: every MAVLink packet in both directions, each preceded by a
big-endian 64-bit microsecond timestamp (the layout MAVProxy and MAVExplorer read)."""

from __future__ import annotations

import struct
import time
from pathlib import Path


class TlogWriter:
    """Append-only .tlog writer. `write(msg)` takes any pymavlink message (sent or received)."""

    def __init__(self, path: str | Path):
        self._f = open(path, "wb")

    def write(self, msg, *args) -> None:
        """Also usable as pymavlink's send callback (extra arguments ignored)."""
        if not self._f.closed:
            usec = int(time.time() * 1.0e6) & ~3
            self._f.write(struct.pack(">Q", usec) + msg.get_msgbuf())

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    @property
    def closed(self) -> bool:
        return self._f.closed

"""The .tlog telemetry log: every MAVLink packet in both directions, each preceded by a
big-endian 64-bit microsecond timestamp (the layout MAVProxy and MAVExplorer read)."""

from __future__ import annotations

import struct
import time
from pathlib import Path

#: the writer hands its buffer to the OS at least this often (wall s): a killed process loses no more
FLUSH_EVERY_S = 0.5


class TlogWriter:
    """Append-only .tlog writer. `write(msg)` takes any pymavlink message (sent or received).

    A write error (a full disk) never raises: the log stops there (whole packets only up to
    the last flush) and :attr:`problem` says why; the link it records goes on."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._f = open(path, "wb")
        self.problem: str | None = None
        self._next_flush = time.monotonic() + FLUSH_EVERY_S

    def write(self, msg, *args) -> None:
        """Also usable as pymavlink's send callback (extra arguments ignored)."""
        if self._f.closed or self.problem is not None:
            return
        usec = int(time.time() * 1.0e6) & ~3
        try:
            self._f.write(struct.pack(">Q", usec) + msg.get_msgbuf())
            now = time.monotonic()
            if now >= self._next_flush:
                self._next_flush = now + FLUSH_EVERY_S
                self._f.flush()
        except OSError as exc:
            self.problem = f"cannot write {self.path.name.removesuffix('.part')}: {exc.strerror or exc}"

    def close(self) -> None:
        if not self._f.closed:
            try:
                self._f.close()
            except OSError as exc:  # the last flush
                if self.problem is None:
                    self.problem = f"cannot write {self.path.name.removesuffix('.part')}: {exc.strerror or exc}"

    @property
    def closed(self) -> bool:
        return self._f.closed

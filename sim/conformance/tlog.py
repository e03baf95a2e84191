"""Telemetry logs (tlog): each record an 8-byte big-endian timestamp in microseconds, then
one MAVLink message's bytes (pymavlink's and MAVProxy's format; ``mavlogdump.py`` reads it).

The conformance recordings stamp each record with VEHICLE time (seconds since the
vehicle booted, from its own ``time_boot_ms``), not wall time, so recordings made at any
SITL speed-up compare directly. ``.gz`` files are gzip-compressed.
"""

from __future__ import annotations

import gzip
import os
import struct
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_HEADER = struct.Struct(">Q")


def _open(path: Path, mode: str, gz: bool):
    return gzip.open(path, mode) if gz else open(path, mode)


def write(path: str | Path, records: list[tuple[float, bytes]]) -> None:
    """Write (time s, message bytes) records; through a temporary file, then renamed."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with _open(tmp, "wb", path.suffix == ".gz") as f:
        f.write(b"".join(pack(records)))
    os.replace(tmp, path)


def pack(records: list[tuple[float, bytes]]) -> list[bytes]:
    """Each record as tlog bytes (timestamp + message)."""
    return [_HEADER.pack(int(round(t * 1e6))) + buf for t, buf in records]


def read(path: str | Path) -> list[tuple[float, object]]:
    """The (time s, pymavlink message) records of a tlog, in file order (bad bytes skipped)."""
    path = Path(path)
    with _open(path, "rb", path.suffix == ".gz") as f:
        data = f.read()
    return parse(data)


def parse(data: bytes) -> list[tuple[float, object]]:
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    out: list[tuple[float, object]] = []
    i = 0
    while i + _HEADER.size < len(data):
        (t_us,) = _HEADER.unpack_from(data, i)
        i += _HEADER.size
        n = _frame_length(data, i)
        if n is None:
            break
        msgs = mav.parse_buffer(data[i:i + n]) or []
        out.extend((t_us / 1e6, m) for m in msgs if m.get_type() != "BAD_DATA")
        i += n
    return out


def _frame_length(data: bytes, i: int) -> int | None:
    """Bytes of the MAVLink frame starting at data[i] (v1 0xFE or v2 0xFD, signed or not)."""
    if i + 3 > len(data):
        return None
    if data[i] == 0xFD:
        return 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
    if data[i] == 0xFE:
        return 8 + data[i + 1]
    return None

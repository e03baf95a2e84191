"""What a `markercli fly` log folder holds, read back: for `markercli log DIR` and for the next run.

A run that ended (also by an error, a full disk or Ctrl-C) leaves ``summary.json``; its
streamed files have their final names when every row reached them, else they stay
``NAME.part`` (see :mod:`markercli.flight_log`). A run that never ended (killed, crashed,
the power cut) leaves ``NAME.part`` files and no ``summary.json``: the rows synced before
the end are there (the log syncs every state change and at least every 2 s).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from markercli.errors import InputError
from markercli.flight_log import LOCK_NAME, LOG_FILES

STREAMS = ("events.jsonl", "telemetry.jsonl", "detections.jsonl")


@dataclass
class Record:
    """One log folder, read. rows: stream name -> its rows; problems: one line each (a missing,
    cut or unreadable part); summary: summary.json or None; tlog_messages: None when there is no .tlog."""

    folder: Path
    summary: dict | None = None
    rows: dict[str, list[dict]] = field(default_factory=dict)
    tlog_messages: int | None = None
    running: bool = False
    problems: list[str] = field(default_factory=list)

    @property
    def finished(self) -> bool:
        """The run ended and wrote its summary."""
        return self.summary is not None

    @property
    def complete(self) -> bool:
        return self.finished and not self.problems and self.summary.get("log_complete", True) is not False

    def states(self) -> list[str]:
        """The states entered, in order (from events.jsonl)."""
        return [str(e["to"]) for e in self.rows.get("events.jsonl", []) if "to" in e]

    def duration_s(self) -> float | None:
        """Vehicle seconds from the first to the last telemetry row."""
        ts = [r["t_s"] for r in self.rows.get("telemetry.jsonl", []) if isinstance(r.get("t_s"), (int, float))]
        return ts[-1] - ts[0] if ts else None


def _read_jsonl(path: Path, problems: list[str]) -> list[dict]:
    rows, lines = [], path.read_bytes().split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    for k, line in enumerate(lines, 1):
        try:
            rows.append(json.loads(line))
        except ValueError:
            if k == len(lines):
                problems.append(f"{path.name}: the last line is cut short (the write was interrupted)")
            else:
                problems.append(f"{path.name}: line {k} is not JSON")
    return rows


def _stream(folder: Path, name: str, rec: Record) -> None:
    """Read stream `name` (final or .part) into rec, noting why it is incomplete."""
    final, part = folder / name, folder / (name + ".part")
    path = final if final.exists() else part if part.exists() else None
    if path is None:
        rec.problems.append(f"{name}: missing")
        return
    if path is part and not rec.running:
        rec.problems.append(f"{name}: only {part.name} (not finished: its last rows may be missing)")
    try:
        rec.rows[name] = _read_jsonl(path, rec.problems)
    except OSError as exc:
        rec.problems.append(f"{path.name}: cannot be read ({exc.strerror})")


def _tlog(folder: Path, rec: Record) -> None:
    final, part = folder / "flight.tlog", folder / "flight.tlog.part"
    path = final if final.exists() else part if part.exists() else None
    if path is None:
        rec.problems.append("flight.tlog: missing")
        return
    if path is part and not rec.running:
        rec.problems.append(f"flight.tlog: only {part.name} (not finished)")
    rec.tlog_messages = count_tlog(path)
    if rec.tlog_messages == 0 and path.stat().st_size > 0:
        rec.problems.append(f"{path.name}: pymavlink reads no message from it")


def count_tlog(path: Path) -> int:
    """MAVLink messages pymavlink reads from the .tlog `path` (it stops at a cut-short last packet)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    n = 0
    try:
        while conn.recv_msg() is not None:
            n += 1
    finally:
        conn.close()
    return n


def is_running(folder: Path) -> bool:
    """A run holds the folder's lock now (never creates the lock file)."""
    lock_path = folder / LOCK_NAME
    if not lock_path.exists():
        return False
    from filelock import FileLock, Timeout

    lock = FileLock(lock_path, timeout=0)
    try:
        lock.acquire()
    except Timeout:
        return True
    except (OSError, NotImplementedError):
        return False
    lock.release()
    return False


def read(folder: str | os.PathLike) -> Record:
    """The record in `folder`. InputError when it is not a flight log folder at all."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder" if not folder.exists() else f"{folder}: not a folder")
    if not any((folder / n).exists() or (folder / (n + ".part")).exists() for n in LOG_FILES):
        raise InputError(f"{folder}: not a markercli fly log folder (no events.jsonl, telemetry.jsonl, "
                         "summary.json, ...)")
    rec = Record(folder, running=is_running(folder))
    sp = folder / "summary.json"
    if sp.exists():
        try:
            rec.summary = json.loads(sp.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            rec.problems.append(f"summary.json: cannot be read ({exc})")
    elif not rec.running:
        rec.problems.append("summary.json: missing: the run never ended (killed, crashed or the power was cut)")
    for name in STREAMS:
        _stream(folder, name, rec)
    _tlog(folder, rec)
    for p in (rec.summary or {}).get("log_problems", []):
        rec.problems.append(f"the run said: {p}")
    return rec


def looks_unfinished(folder: Path) -> bool:
    """A log folder whose run never ended: NAME.part files or a lock file, no summary.json, no run in it now."""
    try:
        if not folder.is_dir() or (folder / "summary.json").exists():
            return False
        started = any((folder / (n + ".part")).exists() for n in LOG_FILES) or (folder / LOCK_NAME).exists()
    except OSError:
        return False
    return started and not is_running(folder)


def unfinished_note(folder: str | os.PathLike, most: int = 3) -> list[str]:
    """Notes for the earlier runs beside `folder` (in its parent) that never ended, newest first."""
    folder = Path(folder)
    try:
        siblings = [p for p in folder.parent.iterdir() if p != folder and p.is_dir()]
    except OSError:
        return []
    found = sorted((p for p in siblings if looks_unfinished(p)), key=lambda p: p.stat().st_mtime, reverse=True)
    lines = [f"note: the earlier run in {p} did not finish (no summary.json: killed, crashed or the power "
             f"was cut); 'markercli log {p}' tells what it holds" for p in found[:most]]
    if len(found) > most:
        lines.append(f"note: {len(found) - most} more unfinished runs in {folder.parent}")
    return lines

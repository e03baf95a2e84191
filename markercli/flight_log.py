"""The outputs of one `markercli fly` run, all in one folder.

- ``telemetry.jsonl``: one JSON object a line: t_s (vehicle time), lat, lon,
  rel_alt_m, north_m, east_m (from home), yaw_deg, mode, state, armed, and in
  the simulator the true position (true_north_m, true_east_m, true_down_m).
- ``flight.tlog``: the MAVLink telemetry log (both directions), which
  MAVExplorer, MAVProxy and pymavlink's mavlogdump read.
- ``detections.jsonl``: every detection with its geolocation and the state.
- ``plan.waypoints``: the search plan (QGC WPL 110).
- ``events.jsonl``: every state transition with its reason.
- ``summary.json``: result, reason, state timestamps, final offset, the safe action the
  vehicle was left with, which home was used (and where a rendered world was placed), true errors.
- ``flight.png``: map (plan, path, detections, estimated and true marker; thesis Fig. 5.1) and
  height over time with the states; the title gives the outcome and why it ended.

Streamed files are written as ``NAME.part`` and renamed when the run ends,
so a file with its final name is always complete.

A folder in use is locked (``flock`` on the folder itself, held from opening to
:meth:`FlightLog.close`, released by the OS if the process dies): a second run
on the same --log-dir is refused at once, rather than given another folder,
because the user named that folder and scripts will look for the logs there.
A folder holding any of these files already (a finished or killed run, a user's
file of the same name) is refused too, so nothing in it is overwritten; that
also keeps a second run out after close, while flight.png and summary.json are
still being written.
"""

from __future__ import annotations

import datetime as _dt
import fcntl
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from markercli.errors import InputError
from markercli.fileio import atomic_write_text


def default_log_dir(base: str | Path = "flights") -> Path:
    """./flights/YYYYmmdd-HHMMSS (a suffix -2, -3, ... if taken)."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    p = Path(base) / stamp
    k = 2
    while p.exists():
        p = Path(base) / f"{stamp}-{k}"
        k += 1
    return p


def _clean(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, np.floating):
        return _clean(float(v))
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.ndarray):
        return [_clean(x) for x in v.tolist()]
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


class _Stream:
    def __init__(self, path: Path):
        self.path = path
        self.part = path.with_name(path.name + ".part")
        self.f = open(self.part, "w", encoding="utf-8")
        self.rows: list[dict] = []

    def write(self, row: dict, keep: bool = True) -> None:
        row = _clean(row)
        self.f.write(json.dumps(row, separators=(",", ":")) + "\n")
        if keep:
            self.rows.append(row)

    def close(self) -> None:
        if not self.f.closed:
            self.f.flush()
            os.fsync(self.f.fileno())
            self.f.close()
            os.replace(self.part, self.path)


#: what a run writes into its folder (streamed files also as NAME.part)
LOG_FILES = ("telemetry.jsonl", "detections.jsonl", "events.jsonl", "flight.tlog", "plan.waypoints",
             "summary.json", "flight.png")


def lock_folder(folder: Path, busy: str) -> int:
    """An exclusive, non-blocking lock on `folder` (an flock on the folder), held by the returned
    descriptor until it is closed (the OS releases it if the process dies). InputError(busy) if
    another process holds it. `markercli fly`'s --log-dir and `markercli sweep`'s --out use it."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise InputError(busy) from None
    except OSError:  # a file system without locks (some network mounts): go on unlocked
        pass
    return fd


def _lock_folder(folder: Path) -> int:
    """Lock `folder` for this run (:func:`lock_folder`) and check it holds no log files.
    Returns the descriptor that holds the lock. InputError if another run holds it or files are there."""
    fd = lock_folder(folder, f"{folder}: another markercli fly run is writing its logs there; give another "
                             "--log-dir")
    found = [n for name in LOG_FILES for n in (name, name + ".part") if os.path.lexists(folder / n)]
    if found:
        os.close(fd)
        raise InputError(f"{folder}: already holds {found[0]} (of an earlier run, or yours); nothing is "
                         "overwritten: give another --log-dir")
    return fd


class FlightLog:
    """Writes one run's outputs into `folder` (created; must be empty of a previous run's summary)."""

    def __init__(self, folder: str | Path):
        self.dir = Path(folder)
        if self.dir.exists() and not self.dir.is_dir():
            raise InputError(f"{self.dir}: --log-dir is a file, expected a folder")
        if (self.dir / "summary.json").exists():
            raise InputError(f"{self.dir}: already holds a flight (summary.json); choose another --log-dir")
        # folders this log creates (the log folder and missing parents), removed again by discard()
        self._made_dirs = [d for d in (self.dir, *self.dir.parents) if not d.exists()]
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{self.dir}: cannot create the log folder ({exc.strerror})") from exc
        self._lock_fd = _lock_folder(self.dir)
        self.telemetry = _Stream(self.dir / "telemetry.jsonl")
        self.detections = _Stream(self.dir / "detections.jsonl")
        self.events = _Stream(self.dir / "events.jsonl")
        self.tlog_part = self.dir / "flight.tlog.part"
        self.tlog_path = self.dir / "flight.tlog"
        self.plan_path = self.dir / "plan.waypoints"
        self.summary_path = self.dir / "summary.json"
        self.png_path = self.dir / "flight.png"
        self.closed = False

    def event(self, row: dict) -> None:
        self.events.write(row)
        self.events.f.flush()  # state changes are visible while flying (tail -f events.jsonl.part)

    def close(self) -> None:
        """Finish the streamed files (idempotent)."""
        if self.closed:
            return
        self.closed = True
        for s in (self.telemetry, self.detections, self.events):
            s.close()
        if self.tlog_part.exists():
            os.replace(self.tlog_part, self.tlog_path)
        self._unlock()

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None

    def discard(self) -> None:
        """Remove what this log wrote (a flight that never started: the link did
        not open), and its folder if this log made it and it is now empty."""
        if self.closed:
            return
        self.closed = True
        for s in (self.telemetry, self.detections, self.events):
            s.f.close()
            s.part.unlink(missing_ok=True)
        self.tlog_part.unlink(missing_ok=True)
        self._unlock()
        for d in self._made_dirs:  # innermost first
            try:
                d.rmdir()
            except OSError:  # not empty: something else is in it
                break

    def write_summary(self, summary: dict) -> Path:
        return atomic_write_text(self.summary_path, json.dumps(_clean(summary), indent=2) + "\n")

    def plot(self, plan_ne: np.ndarray, estimate_ne: tuple[float, float] | None,
             truth_ne: list[tuple[float, float]] | None = None, title: str = "") -> Path:
        """flight.png from this run's rows: map and altitude over time (see markercli.flight_plot)."""
        from markercli.flight_plot import plot_flight

        return plot_flight(self.png_path, plan_ne, self.telemetry.rows, self.detections.rows, self.events.rows,
                           estimate_ne, truth_ne, outcome=title or "markercli fly")

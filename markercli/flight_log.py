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
so a file with its final name is always complete. Their rows reach the OS at
every event row (a state change) and at least every :data:`SYNC_EVERY_S` (a
``kill -9`` loses nothing older), and a background thread then fsyncs them and
the .tlog (a power cut loses nothing older either). A run that never ended
leaves its ``.part`` files and no summary.json (:mod:`markercli.flight_record`
reads such a folder back, for ``markercli log`` and the next run).

Writing never raises once the folder is open: a write error (a full disk, a
file-size limit) stops that file, keeps its rows in memory (for the plot) and is
listed in :attr:`FlightLog.problems`; the runner then makes the vehicle safe.
Room for summary.json (:data:`RESERVE_BYTES`) is kept from the start in a hidden
file, freed just before the summary is written, so that a disk the streams
filled still takes the summary that says so.

A folder in use is locked (a lock file in it, through ``filelock``: ``flock`` on
POSIX, ``LockFileEx`` on Windows; held from opening to :meth:`FlightLog.close`,
released by the OS if the process dies): a second run on the same --log-dir is
refused at once, rather than given another folder, because the user named that
folder and scripts will look for the logs there. A folder holding any of these
files already (a finished or killed run, a user's file of the same name) is
refused too, so nothing in it is overwritten; that also keeps a second run out
after close, while flight.png and summary.json are still being written.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import os
import threading
import time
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


#: how often (wall s) the streamed files are flushed to the OS and fsynced at the latest (also at
#: every event row: a state change is on the disk before the next command)
SYNC_EVERY_S = 2.0
#: bytes kept free for summary.json (a hidden file deleted just before the summary is written), so that a
#: disk the streams filled still takes the summary that says so
RESERVE_BYTES = 32 * 1024
RESERVE_NAME = ".markercli-reserve"
LOCK_NAME = ".markercli-fly.lock"


class _Stream:
    """A JSON-lines file written as NAME.part. A write error (a full disk, a file-size limit) never
    raises: the stream stops writing, keeps its rows in memory (for the plot) and says why in `problem`."""

    def __init__(self, path: Path):
        self.path = path
        self.part = path.with_name(path.name + ".part")
        self.f = open(self.part, "w", encoding="utf-8")
        self.rows: list[dict] = []
        self.problem: str | None = None

    def write(self, row: dict, keep: bool = True) -> None:
        row = _clean(row)
        if keep:
            self.rows.append(row)
        if self.problem is None:
            try:
                self.f.write(json.dumps(row, separators=(",", ":")) + "\n")
            except OSError as exc:
                self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        self.problem = f"cannot write {self.path.name}: {exc.strerror or exc}"

    def flush(self) -> None:
        """Hand the buffered rows to the OS (they then survive a kill of this process)."""
        if self.problem is None and not self.f.closed:
            try:
                self.f.flush()
            except OSError as exc:
                self._fail(exc)

    def fsync(self) -> None:
        """Put what the OS has of this file on the disk (it then survives a power cut)."""
        if self.problem is None and not self.f.closed:
            try:
                os.fsync(self.f.fileno())
            except (OSError, ValueError) as exc:  # ValueError: closed meanwhile
                if isinstance(exc, OSError):
                    self._fail(exc)

    def sync(self) -> None:
        self.flush()
        self.fsync()

    def close(self) -> None:
        """Finish the file: renamed to its final name only when every row reached it."""
        if self.f.closed:
            return
        self.sync()
        try:
            self.f.close()
        except OSError as exc:  # the buffer's last flush
            if self.problem is None:
                self._fail(exc)
        if self.problem is None:
            os.replace(self.part, self.path)


class _Syncer:
    """A daemon thread that runs `work` (the fsyncs) each time :meth:`request` is called, off the
    caller's thread; :meth:`stop` waits for the work under way and ends the thread."""

    def __init__(self, work):
        self._work = work
        self._wake = threading.Event()
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="markercli-log-sync", daemon=True)
        self._thread.start()

    def request(self) -> None:
        self._wake.set()

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._stopping:
                return
            self._work()

    def stop(self) -> None:
        self._stopping = True
        self._wake.set()
        self._thread.join(timeout=30.0)


#: what a run writes into its folder (streamed files also as NAME.part)
LOG_FILES = ("telemetry.jsonl", "detections.jsonl", "events.jsonl", "flight.tlog", "plan.waypoints",
             "summary.json", "flight.png")


def lock_folder(folder: Path, busy: str, name: str = LOCK_NAME):
    """An exclusive, non-blocking lock on `folder`: a lock file `name` in it, through filelock (flock
    on POSIX, LockFileEx on Windows; the OS releases it if the process dies). Returns the held lock,
    or None on a file system without locks (some network mounts: go on unlocked). InputError(busy)
    if another process holds it. `markercli fly`'s --log-dir and `markercli sweep`'s --out use it;
    :func:`release_folder` lets go."""
    from filelock import FileLock, Timeout

    lock = FileLock(folder / name, timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise InputError(busy) from None
    except (OSError, NotImplementedError):
        return None
    return lock


def release_folder(lock, folder: Path, name: str = LOCK_NAME) -> None:
    """Release a :func:`lock_folder` lock and remove its file (a run that opens the folder later finds
    the log files and refuses, so the lock file is not needed to keep it out)."""
    if lock is not None:
        lock.release()
    with contextlib.suppress(OSError):
        (folder / name).unlink()


def _lock_folder(folder: Path):
    """Lock `folder` for this run (:func:`lock_folder`) and check it holds no log files.
    Returns the held lock (or None). InputError if another run holds it or files are there."""
    lock = lock_folder(folder, f"{folder}: another markercli fly run is writing its logs there; give another "
                               "--log-dir")
    found = [n for name in LOG_FILES for n in (name, name + ".part") if os.path.lexists(folder / n)]
    if found:
        release_folder(lock, folder)
        raise InputError(f"{folder}: already holds {found[0]} (of an earlier run, or yours); nothing is "
                         "overwritten: give another --log-dir")
    return lock


def _reserve(folder: Path) -> Path:
    """Write the reserve that keeps room for summary.json. InputError if even that does not fit."""
    path = folder / RESERVE_NAME
    try:
        with open(path, "wb") as f:
            f.write(b"\0" * RESERVE_BYTES)
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        with contextlib.suppress(OSError):
            path.unlink()
        raise InputError(f"{folder}: cannot write the flight log there ({exc.strerror or exc})") from exc
    return path


class FlightLog:
    """Writes one run's outputs into `folder` (created; must be empty of a previous run's summary).

    Writing never raises once the folder is open: a write error (a full disk) is kept in
    :attr:`problems` and the flight goes on (the runner makes the vehicle safe and says so)."""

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
        self._lock = _lock_folder(self.dir)
        try:
            self._reserve_path: Path | None = _reserve(self.dir)
        except InputError:
            self._discard_dirs()
            raise
        self.telemetry = _Stream(self.dir / "telemetry.jsonl")
        self.detections = _Stream(self.dir / "detections.jsonl")
        self.events = _Stream(self.dir / "events.jsonl")
        self.tlog_part = self.dir / "flight.tlog.part"
        self.tlog_path = self.dir / "flight.tlog"
        self.plan_path = self.dir / "plan.waypoints"
        self.summary_path = self.dir / "summary.json"
        self.png_path = self.dir / "flight.png"
        self.closed = False
        self._other_problems: list[str] = []
        self._next_sync = time.monotonic() + SYNC_EVERY_S
        self._syncer = _Syncer(self._fsync_all)

    @property
    def streams(self) -> tuple[_Stream, ...]:
        return self.telemetry, self.detections, self.events

    @property
    def problems(self) -> list[str]:
        """Why the record is incomplete, one line each ([] while every write succeeded)."""
        return [s.problem for s in self.streams if s.problem] + self._other_problems

    def add_problem(self, line: str) -> None:
        """Another part of the record could not be written (the .tlog, a plan file)."""
        if line not in self._other_problems:
            self._other_problems.append(line)

    def event(self, row: dict) -> None:
        """An event row; everything streamed so far is then synced (a state change is on the disk)."""
        self.events.write(row)
        self.sync()

    def maybe_sync(self) -> None:
        """Sync when SYNC_EVERY_S wall seconds passed since the last sync (call every tick)."""
        if time.monotonic() >= self._next_sync:
            self.sync()

    def sync(self) -> None:
        """Flush the streamed files to the OS now (a kill loses nothing flushed) and have them and the
        .tlog (whose writer flushes it itself) fsynced by a background thread (the fsync, ~10-30 ms on
        a real disk, must not stall the mission's loop)."""
        self._next_sync = time.monotonic() + SYNC_EVERY_S
        for s in self.streams:
            s.flush()
        self._syncer.request()

    def _fsync_all(self) -> None:
        """The syncer thread's work: fsync every stream and the .tlog."""
        for s in self.streams:
            s.fsync()
        try:
            fd = os.open(self.tlog_part, os.O_RDONLY)
        except OSError:
            return  # no .tlog (yet)
        try:
            os.fsync(fd)
        except OSError:
            pass  # a write error of the .tlog is its writer's to report
        finally:
            os.close(fd)

    def close(self) -> None:
        """Finish the streamed files (idempotent; never raises). A file that lost rows keeps its
        NAME.part name (a file with its final name is complete)."""
        if self.closed:
            return
        self.closed = True
        self._syncer.stop()
        for s in self.streams:
            s.close()
        tlog_ok = not any("flight.tlog" in p for p in self._other_problems)
        if tlog_ok and self.tlog_part.exists():
            os.replace(self.tlog_part, self.tlog_path)
        self._free_reserve()
        release_folder(self._lock, self.dir)
        self._lock = None

    def _free_reserve(self) -> None:
        if self._reserve_path is not None:
            with contextlib.suppress(OSError):
                self._reserve_path.unlink()
            self._reserve_path = None

    def discard(self) -> None:
        """Remove what this log wrote (a flight that never started: the link did
        not open), and its folder if this log made it and it is now empty."""
        if self.closed:
            return
        self.closed = True
        self._syncer.stop()
        for s in self.streams:
            with contextlib.suppress(OSError):
                s.f.close()
            s.part.unlink(missing_ok=True)
        self.tlog_part.unlink(missing_ok=True)
        self._free_reserve()
        release_folder(self._lock, self.dir)
        self._lock = None
        self._discard_dirs()

    def _discard_dirs(self) -> None:
        if self._lock is not None:
            release_folder(self._lock, self.dir)
            self._lock = None
        for d in self._made_dirs:  # innermost first
            try:
                d.rmdir()
            except OSError:  # not empty: something else is in it
                break

    def write_summary(self, summary: dict) -> Path:
        """summary.json, atomically (fsynced); it takes the room the reserve kept. OSError or InputError
        when it cannot be written even so."""
        self._free_reserve()
        return atomic_write_text(self.summary_path, json.dumps(_clean(summary), indent=2) + "\n")

    def plot(self, plan_ne: np.ndarray, estimate_ne: tuple[float, float] | None,
             truth_ne: list[tuple[float, float]] | None = None, title: str = "") -> Path:
        """flight.png from this run's rows: map and altitude over time (see markercli.flight_plot)."""
        from markercli.flight_plot import plot_flight

        return plot_flight(self.png_path, plan_ne, self.telemetry.rows, self.detections.rows, self.events.rows,
                           estimate_ne, truth_ne, outcome=title or "markercli fly")

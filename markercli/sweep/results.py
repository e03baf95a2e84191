"""A study's output folder: the run journal (resume), results.csv / .parquet, summary.json.

DIR/runs.jsonl is appended (and flushed to disk) as each run finishes: it is
what Ctrl-C or a crash leaves behind, and what a re-run reads to skip the
runs already done (rows keyed by the run's parameters, seed and base
scenario and the markercli version; rows that crashed with an ``error`` are
tried again). DIR/failed/run-N keeps the flight log of each run that failed
or crashed (a run flown again replaces it); while a run flies its log is in
DIR/failed/.run-N.flying, removed if the sweep is interrupted (the run flies
again on resume). The folder is locked while a sweep runs in it (a second
sweep there is refused). Every other
file is written whole, atomically, from the journal. DIR/.markercli-sweep.json
names the journal as sweep's. The tables and pictures follow the project's
output rule (markercli.outputs: a file is replaced only if `markercli sweep`
wrote it and it is unchanged since, or with --force); every file is checked
before anything runs (InputError, exit 2).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np

from markercli.errors import InputError
from markercli.fileio import atomic_write_text, check_writable
from markercli.flight_log import lock_folder, release_folder
from markercli.outputs import Outputs

JOURNAL = "runs.jsonl"
MANIFEST = ".markercli-sweep.json"
SWEEP_LOCK = ".markercli-sweep.lock"  # held while a sweep runs (flight_log.lock_folder)
#: DIR/failed/run-N: the flight log of each failed run (fly's log folder: events, telemetry, tlog, summary)
FAILED = "failed"
TABLES = ("results.csv", "results.parquet", "summary.json")
#: row columns before the varied parameters, and after them
HEAD = ("run", "seed")
TAIL = ("success", "final_state", "horizontal_error_m", "yaw_error_deg", "estimate_error_m", "mission_time_s",
        "sim_time_s", "frames", "marker_north_m", "marker_east_m", "reason", "error", "log_dir", "wall_s", "markercli_version",
        "key")


class OutputDir:
    """The study's folder. `force`: replace files sweep did not write (the tables and pictures only)."""

    def __init__(self, folder: str | Path, force: bool = False):
        self.dir = Path(folder)
        self.outputs = Outputs("sweep", force=force)
        self.outputs.check_folder(self.dir, "--out")
        self.made_folder = not os.path.lexists(self.dir)  # removed again if the sweep never starts
        check_writable(self.dir, folder=True)
        self._lock = None  # the held folder lock (flight_log.lock_folder)
        m = self.dir / MANIFEST
        try:
            self.made = set(json.loads(m.read_text())["made"]) if m.exists() else set()
        except (ValueError, KeyError, TypeError, OSError):
            raise InputError(f"{m}: not a markercli sweep manifest (broken JSON): move it away") from None

    def lock(self) -> None:
        """Hold the folder for this sweep until :meth:`release` (or the process ends): a second
        sweep on the same --out is refused at once, instead of flying every run again."""
        if self._lock is None:
            self._lock = lock_folder(self.dir, f"{self.dir}: another markercli sweep is running there "
                                               "(it resumes into this folder); wait for it, or give another --out",
                                     SWEEP_LOCK)

    def release(self) -> None:
        if self._lock is not None:
            release_folder(self._lock, self.dir, SWEEP_LOCK)
            self._lock = None

    def claim(self, names, record: bool = True) -> None:
        """InputError if one of `names` may not be written here: the journal unless sweep made it
        (its manifest), any other file by the output rule. Then (`record`) record the journal as sweep's."""
        if JOURNAL in names and (self.dir / JOURNAL).exists() and JOURNAL not in self.made:
            raise InputError(f"{self.dir / JOURNAL} exists and markercli sweep did not write it: "
                             f"choose another --out folder or move it")
        for n in names:
            if n != JOURNAL:
                self.outputs.check(self.dir / n)
        if record and JOURNAL in names and JOURNAL not in self.made:
            self.made.add(JOURNAL)
            atomic_write_text(self.dir / MANIFEST, json.dumps({"made": sorted(self.made)}, indent=1) + "\n")

    def unmake(self) -> None:
        """Remove the folder if this sweep created it and left it empty (it never started)."""
        self.release()
        if self.made_folder:
            try:
                self.dir.rmdir()
            except OSError:
                pass

    # ---- failed runs' flight logs -------------------------------------------

    def flying_log(self, run: int) -> Path:
        """Where run `run` writes its flight log while it flies (kept only if it fails)."""
        return self.dir / FAILED / f".run-{run}.flying"

    def drop_flying(self) -> None:
        """Remove the flight logs of the runs still flying (failed/.run-N.flying) when the sweep is
        interrupted: those runs are not in the journal and fly again on resume, so a partial log would
        only be a half-written folder; failed/ goes too if that leaves it empty."""
        failed = self.dir / FAILED
        try:
            flying = [p for p in failed.iterdir() if p.name.startswith(".run-") and p.name.endswith(".flying")]
        except OSError:
            return
        for p in flying:
            shutil.rmtree(p, ignore_errors=True)
        try:
            failed.rmdir()
        except OSError:
            pass  # it holds the logs of failed runs (or cannot be removed): kept

    def keep_log(self, run: int, success: bool) -> str | None:
        """Delete a successful run's flight log; move a failed one's to failed/run-N (replacing the
        log of an earlier failed try of that run). Returns the kept folder relative to --out, or None."""
        tmp = self.flying_log(run)
        if success or not tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
            return None
        final = self.dir / FAILED / f"run-{run}"
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        return f"{FAILED}/run-{run}"

    def writing(self, name: str):
        """Context manager: a temporary path to write `name` to; renamed into place and recorded."""
        return self.outputs.writing(self.dir / name)

    def path(self, name: str) -> Path:
        return self.dir / name

    # ---- the journal -------------------------------------------------------

    def finished(self) -> dict[str, dict]:
        """key -> row of the runs in the journal that did not crash (the newest row of a key wins)."""
        return {k: r for k, r in self.journal_rows().items() if not r.get("error")}

    def journal_rows(self) -> dict[str, dict]:
        """key -> the newest row of each run in the journal, crashed ones included."""
        p = self.path(JOURNAL)
        rows: dict[str, dict] = {}
        if not p.exists():
            return rows
        for line in p.read_text(encoding="utf-8").splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue  # a line cut short by a crash
            if isinstance(row, dict) and "key" in row:
                rows[row["key"]] = row
        return rows

    def append(self, row: dict) -> None:
        """Add one finished run to the journal, on disk before this returns."""
        with open(self.path(JOURNAL), "a+b") as f:
            torn = False
            if f.tell() > 0:
                f.seek(-1, os.SEEK_END)
                torn = f.read(1) != b"\n"
            # a line cut short by a crash stays alone on its line (skipped), not glued to this row
            f.write((b"\n" if torn else b"") + json.dumps(_clean(row)).encode("utf-8") + b"\n")
            f.flush()
            os.fsync(f.fileno())


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def columns(varied: list[str], rows: list[dict]) -> list[str]:
    """Column order: run, seed, the varied parameters, the outcome, anything else."""
    cols = list(HEAD) + list(varied) + list(TAIL)
    extra = sorted({k for r in rows for k in r} - set(cols))
    return cols + extra


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


def write_csv(out: OutputDir, name: str, rows: list[dict], cols: list[str]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    with out.writing(name) as tmp:
        tmp.write_text(buf.getvalue(), encoding="utf-8")


def write_parquet(out: OutputDir, name: str, rows: list[dict], cols: list[str]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        if any(isinstance(v, (list, dict)) for v in vals):
            vals = [None if v is None else json.dumps(v) for v in vals]
        elif any(isinstance(v, str) for v in vals) and not all(isinstance(v, str) or v is None for v in vals):
            vals = [None if v is None else str(v) for v in vals]
        data[c] = vals
    table = pa.table(data)
    with out.writing(name) as tmp:
        pq.write_table(table, tmp)


def _pct(xs: list[float]) -> dict | None:
    if not xs:
        return None
    a = np.asarray(xs, dtype=float)
    return {"p50": float(np.percentile(a, 50)), "p90": float(np.percentile(a, 90)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def summary_of(rows: list[dict], planned: int, varied: list[str], source: str, complete: bool) -> dict:
    """summary.json: runs, successes, error percentiles (successful runs), failures by final state."""
    ok = [r for r in rows if r.get("success")]
    errs = [r for r in rows if r.get("error")]
    states: dict[str, int] = {}
    for r in rows:
        if not r.get("success"):
            states[r.get("final_state") or "?"] = states.get(r.get("final_state") or "?", 0) + 1
    def vals(key, f=float):
        return [f(r[key]) for r in ok if r.get(key) is not None]
    return {
        "study": source, "planned_runs": planned, "runs": len(rows), "complete": complete,
        "successes": len(ok), "success_rate": len(ok) / len(rows) if rows else None,
        "crashed": len(errs), "failures_by_final_state": states, "varied": varied,
        "horizontal_error_m": _pct(vals("horizontal_error_m")),
        "abs_yaw_error_deg": _pct(vals("yaw_error_deg", lambda v: abs(float(v)))),
        "mission_time_s": _pct(vals("mission_time_s")),
    }

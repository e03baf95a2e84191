"""The flight log keeps what it wrote (issue 23: records that can be lost; issue 26.1: a full disk).

Real files in tmp_path; a full disk is /dev/full (every write fails with ENOSPC)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from markercli import fileio, flight_record
from markercli.flight_log import LOCK_NAME, RESERVE_NAME, SYNC_EVERY_S, FlightLog, _Stream


def _on_disk(path: Path) -> list[dict]:
    """The rows another process would read now (what reached the OS)."""
    return [json.loads(x) for x in path.read_text().splitlines()]


def test_every_event_puts_all_streamed_rows_on_the_disk(tmp_path):
    log = FlightLog(tmp_path / "f")
    log.telemetry.write({"t_s": 1.0, "north_m": 2.0})
    log.detections.write({"t_s": 1.0, "marker_id": 7})
    assert _on_disk(log.telemetry.part) == []  # buffered until a sync
    log.event({"t_s": 1.1, "from": "SEARCH", "to": "APPROACH_GPS"})
    assert _on_disk(log.telemetry.part) == [{"t_s": 1.0, "north_m": 2.0}]
    assert _on_disk(log.detections.part) == [{"t_s": 1.0, "marker_id": 7}]
    assert _on_disk(log.events.part)[0]["to"] == "APPROACH_GPS"
    log.close()


def test_rows_reach_the_disk_at_least_every_sync_period_without_events(tmp_path):
    log = FlightLog(tmp_path / "f")
    log.telemetry.write({"t_s": 1.0})
    log.maybe_sync()
    assert _on_disk(log.telemetry.part) == []  # not yet due
    time.sleep(SYNC_EVERY_S + 0.1)
    log.maybe_sync()
    assert _on_disk(log.telemetry.part) == [{"t_s": 1.0}]
    log.close()


def test_a_stream_that_cannot_be_written_says_why_and_never_raises(tmp_path):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    (tmp_path / "x.jsonl.part").symlink_to("/dev/full")
    s = _Stream(tmp_path / "x.jsonl")
    for k in range(2000):  # several buffers full
        s.write({"t_s": k, "pad": "x" * 40})
    s.sync()
    s.close()
    assert s.problem == "cannot write x.jsonl: No space left on device"
    assert len(s.rows) == 2000  # kept for the plot
    assert not (tmp_path / "x.jsonl").exists()  # a file with its final name is complete


def test_close_leaves_no_lock_or_reserve_and_the_reserve_makes_room_for_the_summary(tmp_path):
    log = FlightLog(tmp_path / "f")
    assert (tmp_path / "f" / LOCK_NAME).exists() and (tmp_path / "f" / RESERVE_NAME).stat().st_size > 0
    log.close()
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == ["detections.jsonl", "events.jsonl",
                                                                   "telemetry.jsonl"]
    log.write_summary({"success": True})
    assert json.loads((tmp_path / "f" / "summary.json").read_text()) == {"success": True}


def test_atomic_writes_fsync_the_file_before_the_rename_and_the_folder_after(tmp_path, monkeypatch):
    """Issue 23: renamed without fsync, a power cut can leave the new name on an empty file."""
    calls = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        calls.append(("fsync", os.path.realpath(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(a, b):
        calls.append(("replace", str(b)))
        return real_replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    target = tmp_path / "out.json"
    fileio.atomic_write_text(target, "{}\n")
    kinds = [c[0] for c in calls]
    assert kinds == ["fsync", "replace", "fsync"], calls
    assert calls[0][1].startswith(str(tmp_path / ".out.")) and calls[2][1] == str(tmp_path)


def test_the_writing_commands_import_without_fcntl():
    """Issue 23: `fcntl` at import made every writing command fail on Windows; the locks are filelock's."""
    code = ("import sys; sys.modules['fcntl'] = None\n"
            "import markercli.outputs, markercli.flight_log, markercli.flight_record\n"
            "print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert r.stdout.strip() == "ok", r.stderr


def _unfinished(folder: Path) -> None:
    """What a killed run leaves: .part files, its lock file, no summary.json."""
    folder.mkdir(parents=True)
    rows = [{"t_s": 0.2 * k, "north_m": 0.1 * k, "east_m": 0.0, "rel_alt_m": 4.0, "mode": "GUIDED", "armed": True}
            for k in range(50)]
    (folder / "telemetry.jsonl.part").write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"t_s": 10.')
    ev = [{"t_s": 0.0, "from": "CONNECT", "to": "TAKEOFF"}, {"t_s": 3.0, "from": "TAKEOFF", "to": "SEARCH"}]
    (folder / "events.jsonl.part").write_text("".join(json.dumps(e) + "\n" for e in ev))
    (folder / "detections.jsonl.part").write_text("")
    (folder / LOCK_NAME).write_text("")


def test_a_killed_runs_folder_is_read_back_and_reported_by_the_next_run(tmp_path):
    _unfinished(tmp_path / "flights" / "a")
    rec = flight_record.read(tmp_path / "flights" / "a")
    assert not rec.finished and not rec.complete and not rec.running
    assert rec.states() == ["TAKEOFF", "SEARCH"] and rec.duration_s() == pytest.approx(9.8)
    assert len(rec.rows["telemetry.jsonl"]) == 50
    assert any("summary.json: missing: the run never ended" in p for p in rec.problems)
    assert any("telemetry.jsonl.part: the last line is cut short" in p for p in rec.problems)
    assert "flight.tlog: missing" in rec.problems
    notes = flight_record.unfinished_note(tmp_path / "flights" / "b")
    assert len(notes) == 1 and f"the earlier run in {tmp_path / 'flights' / 'a'} did not finish" in notes[0]
    # a folder a run is writing now is not an unfinished one
    live = FlightLog(tmp_path / "flights" / "c")
    assert not flight_record.looks_unfinished(tmp_path / "flights" / "c")
    assert flight_record.read(tmp_path / "flights" / "c").running
    live.close()
    live.write_summary({"success": False, "reason": "r", "log_complete": True})
    assert len(flight_record.unfinished_note(tmp_path / "flights" / "b")) == 1


def test_markercli_log_tells_what_a_record_holds(tmp_path, run_cli):
    _unfinished(tmp_path / "a")
    r = run_cli("log", str(tmp_path / "a"))
    assert r.code == 1
    lines = r.out.splitlines()
    assert lines[0] == f"{tmp_path / 'a'}: NOT FINISHED: the run never ended"
    assert "states: TAKEOFF -> SEARCH" in lines and "last state: SEARCH" in lines
    assert "duration: 9.8 s (vehicle time, first to last telemetry row)" in lines
    assert "counts: 50 telemetry rows, 0 detections, 2 events, - .tlog messages" in lines
    assert "last position: 4.90 N, 0.00 E of home, 4.0 m above home, mode GUIDED, armed (at 9.8 s)" in lines
    assert sum(x.startswith("problem: ") for x in lines) == 6, lines  # no summary, 3 .part, a cut line, no .tlog
    r = run_cli("log", str(tmp_path / "nothing"))
    assert r.code == 2 and r.err.strip() == f"error: {tmp_path / 'nothing'}: no such folder"
    (tmp_path / "empty").mkdir()
    r = run_cli("log", str(tmp_path / "empty"))
    assert r.code == 2 and "not a markercli fly log folder" in r.err

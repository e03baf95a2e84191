"""markercli sweep end to end: real lockstep simulator missions over loopback MAVLink.

The same 8-run study gives identical rows with 1 and 2 local worker processes
and on a local Ray runtime; an interrupted study resumes without repeating
its finished runs; bad studies and foreign files in --out get one line, exit 2.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

#: a short study: the marker near the first leg of the search square, a fast simulator start,
#: a quick search, a 320 x 240 camera (a quarter of the rendering); 4 random draws x 2 grid values = 8 runs
FAST_STUDY = """\
runs: {runs}
seed: 11
world:
  sim: {{boot_s: 2.0, ekf_ready_s: 4.0}}
  camera_width: 320
  camera_height: 240
  markers:
    - {{id: 7, dictionary: DICT_6X6_250, size_m: 0.4, north_m: 2.5, east_m: 2.0, yaw_deg: 30.0}}
mission:
  speed_mps: 5.0
vary:
  marker.north_m: {{uniform: [2.0, 3.0]}}
  marker.yaw_deg: {{uniform: [0.0, 60.0]}}
  wind.speed_mps: {{grid: [0.0, 2.0]}}
"""
#: the only entry of a row that is not reproducible
NOT_REPRODUCIBLE = ("wall_s",)


def study_file(folder: Path, runs: int = 4) -> Path:
    p = folder / "study.yaml"
    p.write_text(FAST_STUDY.format(runs=runs))
    return p


def rows_of(folder: Path) -> list[dict]:
    import pyarrow.parquet as pq

    rows = pq.read_table(folder / "results.parquet").to_pylist()
    return [{k: v for k, v in r.items() if k not in NOT_REPRODUCIBLE} for r in rows]


def journal(folder: Path) -> list[dict]:
    """The journal's rows (a line torn by the Ctrl-C, if any, is skipped, as sweep skips it)."""
    rows = []
    for line in (folder / "runs.jsonl").read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            pass
    return rows


def start_sweep(study: Path, out: Path, *args: str) -> subprocess.Popen:
    """`markercli sweep STUDY --out OUT ARGS` in a child process that Ctrl-C (SIGINT) stops: a test run
    started in the background (nohup, CI) inherits SIGINT ignored, and Python keeps it so; the child
    gets the default action back, as a terminal's Ctrl-C would find it."""
    cmd = [sys.executable, "-m", "markercli.cli", "sweep", str(study), "--out", str(out), *args]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def ctrl_c(proc: subprocess.Popen, sig: int = signal.SIGINT) -> str:
    """Ctrl-C (or `sig`) the child (once more if it has not stopped after 90 s: e.g. still starting its
    worker; writing the tables and pictures of what finished can take 20 s on a loaded machine); its
    stderr. Killed if it still runs."""
    try:
        proc.send_signal(sig)
        try:
            return proc.communicate(timeout=90)[1]
        except subprocess.TimeoutExpired:
            proc.send_signal(sig)
            return proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The reference: the study with one worker process."""
    from markercli.cli import main

    d = tmp_path_factory.mktemp("sweep")
    assert main(["sweep", str(study_file(d)), "--out", str(d / "w1"), "--workers", "1"]) == 0
    return d


def test_one_worker_writes_every_output(serial):
    out = serial / "w1"
    rows = rows_of(out)
    assert [r["run"] for r in rows] == list(range(8))
    for col in ("run", "seed", "marker.north_m", "marker.yaw_deg", "wind.speed_mps", "success", "final_state",
                "horizontal_error_m", "yaw_error_deg", "mission_time_s"):
        assert col in rows[0]
    # the grid multiplies the draws: runs 2k and 2k+1 share draw k's seed and values
    for k in range(4):
        a, b = rows[2 * k], rows[2 * k + 1]
        assert a["seed"] == b["seed"] and a["marker.north_m"] == b["marker.north_m"]
        assert (a["wind.speed_mps"], b["wind.speed_mps"]) == (0.0, 2.0)
    assert len({r["seed"] for r in rows}) == 4
    assert all(2.0 <= r["marker.north_m"] <= 3.0 and r["marker_north_m"] == r["marker.north_m"] for r in rows)
    ok = [r for r in rows if r["success"]]
    assert len(ok) >= 6, [r["reason"] for r in rows]  # an easy scenario: the approach works
    assert all(r["final_state"] == "DONE" and r["horizontal_error_m"] < 0.2 for r in ok)
    s = json.loads((out / "summary.json").read_text())
    assert s["runs"] == s["planned_runs"] == 8 and s["successes"] == len(ok) and s["complete"]
    assert s["horizontal_error_m"]["p50"] <= s["horizontal_error_m"]["p90"]
    csv_lines = (out / "results.csv").read_text().splitlines()
    assert len(csv_lines) == 9 and csv_lines[0].startswith("run,seed,marker.north_m,marker.yaw_deg,wind.speed_mps")
    for name in ("vs_marker.north_m.png", "vs_marker.yaw_deg.png", "vs_wind.speed_mps.png", "error_cdf.png",
                 "marker_map.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_two_workers_give_identical_rows(serial, run_cli):
    r = run_cli("sweep", serial / "study.yaml", "--out", serial / "w2", "--workers", "2")
    assert r.code == 0, r.err
    assert rows_of(serial / "w2") == rows_of(serial / "w1")


@pytest.fixture
def local_ray(monkeypatch):
    """A Ray runtime on this machine, loopback only (Ray's single-machine switch)."""
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    try:
        assert ray.util.get_node_ip_address() == "127.0.0.1"
        yield ray
    finally:
        ray.shutdown()


def test_ray_gives_identical_rows(serial, run_cli, local_ray):
    r = run_cli("sweep", serial / "study.yaml", "--out", serial / "ray", "--ray", "auto")
    assert r.code == 0, r.err
    assert local_ray.is_initialized()  # joined the test's runtime, left it running
    assert rows_of(serial / "ray") == rows_of(serial / "w1")


def test_interrupted_study_resumes_without_repeating_runs(serial, tmp_path, run_cli):
    """The serial study itself (its 8 runs, the same keys): Ctrl-C after the first run has finished, with
    at least 7 runs still to fly (a quiet machine flies a run in ~2 s: 2 draws could end before the signal)."""
    out = tmp_path / "out"
    study = study_file(tmp_path)
    proc = start_sweep(study, out, "--workers", "1")
    deadline = time.monotonic() + 300
    while not ((out / "runs.jsonl").exists() and len(journal(out)) >= 1):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"no run finished: {proc.communicate()}")
        time.sleep(0.1)
    err = ctrl_c(proc)
    assert proc.returncode == 130, err
    assert "run the same command again" in err
    first = (out / "runs.jsonl").read_text()
    done = journal(out)
    assert 1 <= len(done) < 8
    assert len((out / "results.csv").read_text().splitlines()) == len(done) + 1  # what finished is kept
    r = run_cli("sweep", study, "--out", out, "--workers", "2")
    assert r.code == 0, r.err
    assert f"({len(done)} from before)" in r.out and f"{8 - len(done)} to fly" in r.err
    again = journal(out)
    assert (out / "runs.jsonl").read_text().startswith(first)
    assert len(again) == 8 and len({j["key"] for j in again}) == 8  # nothing flown twice
    assert rows_of(out) == rows_of(serial / "w1")
    r = run_cli("sweep", study, "--out", out)  # all done: nothing to fly
    assert r.code == 0 and "(8 from before)" in r.out and len(journal(out)) == 8
    (out / "summary.json").write_text("{}")  # the user's edit: kept, unless --force
    r = run_cli("sweep", study, "--out", out)
    assert r.code == 2 and "summary.json: was changed since `markercli sweep` wrote it" in r.err_lines[-1]
    assert (out / "summary.json").read_text() == "{}"
    assert run_cli("sweep", study, "--out", out, "--force").code == 0
    assert json.loads((out / "summary.json").read_text())["runs"] == 8


def test_a_file_the_user_owns_is_never_overwritten(tmp_path, run_cli):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.csv").write_text("mine\n")
    r = run_cli("sweep", study_file(tmp_path), "--out", out)
    assert r.code == 2
    assert r.err_lines == [f"error: {out / 'results.csv'}: exists and was not made by `markercli sweep`; "
                           "not overwritten (use --force to replace it, or another name)"]
    assert (out / "results.csv").read_text() == "mine\n"
    assert sorted(p.name for p in out.iterdir()) == ["results.csv"]
    (out / "results.csv").unlink()
    (out / "runs.jsonl").write_text("{}\n")
    r = run_cli("sweep", study_file(tmp_path), "--out", out, "--force")  # --force never covers a journal
    assert r.code == 2 and "runs.jsonl exists and markercli sweep did not write it" in r.err_lines[-1]
    assert (out / "runs.jsonl").read_text() == "{}\n"


def test_bad_study_files_get_one_line_per_problem(tmp_path, run_cli):
    bad = tmp_path / "bad.yaml"
    bad.write_text("runs: 0\nvary:\n  marker.nort_m: {uniform: [1, 0]}\n  gps_noise_m: {grid: [1], choice: [2]}\n")
    r = run_cli("sweep", bad, "--out", tmp_path / "o")
    assert r.code == 2
    assert r.err_lines == [f"error: {bad}: runs: Input should be greater than or equal to 1",
                           f"error: {bad}: vary.marker.nort_m: uniform: [low, high] needs low < high",
                           f"error: {bad}: vary.gps_noise_m: give exactly one of grid, uniform, normal, choice "
                           "(got grid, choice)"]
    assert not (tmp_path / "o").exists()
    bad.write_text("vary:\n  marker.nort_m: {uniform: [0, 1]}\n  mission.speed: {grid: [1]}\n")
    r = run_cli("sweep", bad, "--out", tmp_path / "o")
    assert r.code == 2
    assert r.err_lines[0].startswith(f"error: {bad}: vary.marker.nort_m: no field 'nort_m' in markers.0 (fields: id,")
    assert r.err_lines[1].startswith(f"error: {bad}: vary.mission.speed: no field 'speed' in mission (fields: ")
    bad.write_text("runs: 3\nvary:\n  gps_noise_m: {normal: [0.0, 1.0]}\n")
    r = run_cli("sweep", bad, "--out", tmp_path / "o")
    assert r.code == 2 and "gps_noise_m: Input should be greater than or equal to 0" in r.err_lines[0]
    assert r.err_lines[0].startswith(f"error: {bad}: run ")
    r = run_cli("sweep", tmp_path / "missing.yaml")
    assert r.code == 2 and r.err_lines == [f"error: {tmp_path / 'missing.yaml'}: study file not found"]


def test_a_ray_address_where_nothing_listens_is_one_line(tmp_path, run_cli):
    pytest.importorskip("ray")
    import socket

    with socket.socket() as s:  # a port nothing listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = run_cli("sweep", study_file(tmp_path), "--out", tmp_path / "o", "--ray", f"127.0.0.1:{port}")
    assert r.code == 2
    assert r.err_lines[-1] == f"error: --ray 127.0.0.1:{port}: no Ray head answers there (Connection refused)"
    assert not (tmp_path / "o").exists()  # nothing left behind: no journal, no manifest, no folder
    (tmp_path / "mine").mkdir()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        r = run_cli("sweep", study_file(tmp_path), "--out", tmp_path / "mine", "--ray", f"127.0.0.1:{port}")
    assert r.code == 2 and list((tmp_path / "mine").iterdir()) == []  # the user's folder is kept, empty
    r = run_cli("sweep", study_file(tmp_path), "--out", tmp_path / "o", "--ray", "nowhere")
    assert r.code == 2 and "expected auto, HOST:PORT" in r.err_lines[-1]


def test_a_ray_address_where_something_else_listens_is_one_line(tmp_path, run_cli):
    """A web server or ssh at the address: refused at once (ray.init retried for minutes, with Ray's
    own lines on stderr)."""
    pytest.importorskip("ray")
    import socket
    import threading

    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        port = srv.getsockname()[1]

        def ssh_like() -> None:
            conn, _ = srv.accept()
            with conn:
                conn.sendall(b"SSH-2.0-OpenSSH_9.6\r\n")
                conn.recv(100)

        threading.Thread(target=ssh_like, daemon=True).start()
        r = run_cli("sweep", study_file(tmp_path), "--out", tmp_path / "o", "--ray", f"127.0.0.1:{port}")
    assert r.code == 2
    assert r.err_lines[-1] == (f"error: --ray 127.0.0.1:{port}: what answers there is not a Ray head "
                               "(no gRPC server: it answered 'SSH-2.0-O')")
    assert not (tmp_path / "o").exists()


#: one quick success and one quick failure (a 2 s search: the marker is not reached in time)
FAIL_STUDY = """\
runs: 1
seed: 11
world:
  sim: {boot_s: 2.0, ekf_ready_s: 4.0}
  camera_width: 320
  camera_height: 240
  markers:
    - {id: 7, dictionary: DICT_6X6_250, size_m: 0.4, north_m: 2.5, east_m: 2.0, yaw_deg: 30.0}
mission:
  speed_mps: 5.0
vary:
  mission.timeouts.search_s: {grid: [300, 2]}
"""


def test_a_failed_run_keeps_its_flight_log_under_its_run_number(tmp_path, run_cli):
    from pymavlink import mavutil

    study = tmp_path / "fail.yaml"
    study.write_text(FAIL_STUDY)
    out = tmp_path / "out"
    r = run_cli("sweep", study, "--out", out, "--workers", "1")
    assert r.code == 0, r.err
    rows = {j["run"]: j for j in journal(out)}
    assert rows[0]["success"] and rows[0]["log_dir"] is None
    assert not rows[1]["success"] and rows[1]["final_state"] == "RTL" and rows[1]["log_dir"] == "failed/run-1"
    assert sorted(p.name for p in (out / "failed").iterdir()) == ["run-1"]  # a success keeps nothing
    log = out / "failed" / "run-1"
    summary = json.loads((log / "summary.json").read_text())
    assert summary["final_state"] == "RTL" and summary["reason"] == rows[1]["reason"]
    events = [json.loads(line) for line in (log / "events.jsonl").read_text().splitlines()]
    assert any(e.get("to") == "RTL" for e in events)
    assert (log / "telemetry.jsonl").read_text().count("\n") > 10
    tlog = mavutil.mavlink_connection(str(log / "flight.tlog"))
    assert tlog.recv_match(type="HEARTBEAT") is not None
    assert all(rows[k]["markercli_version"] for k in rows)


def test_a_study_past_the_run_limit_is_refused_before_anything(tmp_path, run_cli):
    grid = ", ".join(str(i) for i in range(1000))
    study = tmp_path / "huge.yaml"
    study.write_text(f"runs: 1000\nvary:\n  gps_noise_m: {{uniform: [0, 1]}}\n  wind.speed_mps: {{grid: [{grid}]}}\n")
    r = run_cli("sweep", study, "--out", tmp_path / "o")
    assert r.code == 2
    assert r.err_lines[-1] == (f"error: {study}: 1,000,000 runs (1,000 draws x 1,000 grid points) is more than "
                               "the limit of 100,000: give --max-runs 1000000 to fly them all")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["Ctrl-C", "SIGTERM"])
def test_ctrl_c_while_a_big_study_is_checked_says_so(tmp_path, sig):
    """100,000 runs (the limit) take a while to check: Ctrl-C (or `kill`) then ends with one line, exit
    130, and the --out folder made for the sweep is gone again."""
    study = tmp_path / "big.yaml"
    study.write_text("runs: 100000\nvary:\n  gps_noise_m: {uniform: [0, 1]}\n")
    proc = start_sweep(study, tmp_path / "o")
    first = proc.stderr.readline()  # said at once, before the runs are checked
    if first.strip() != f"sweep {study}: 100,000 runs":
        proc.kill()
        pytest.fail(f"first line: {first!r}")
    time.sleep(1.0)  # into the check (~20 s on a quiet machine)
    err = ctrl_c(proc, sig)
    assert proc.returncode == 130, err
    by = "SIGTERM" if sig == signal.SIGTERM else "Ctrl-C"  # what stopped it, not always "Ctrl-C"
    assert err.splitlines()[-1] in (f"error: interrupted ({by}) while checking the study's 100,000 runs: "
                                    "nothing was flown or written",
                                    f"interrupted: stopped by {by}; nothing half-written was kept"), err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["Ctrl-C", "SIGTERM"])
def test_a_run_interrupted_in_flight_leaves_no_scratch_log(tmp_path, sig):
    """Ctrl-C (or `kill`) while a run flies: its partial flight log (failed/.run-N.flying) goes (the run
    flies again on resume; it was left behind until then), and the last line names what stopped it."""
    out = tmp_path / "out"
    proc = start_sweep(study_file(tmp_path), out, "--workers", "1")
    deadline = time.monotonic() + 300
    while not (out / "failed" / ".run-0.flying").is_dir():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"run 0 never started flying: {proc.communicate()}")
        time.sleep(0.05)
    time.sleep(0.5)  # into the flight: its log has files
    err = ctrl_c(proc, sig)
    assert proc.returncode == 130, err
    by = "SIGTERM" if sig == signal.SIGTERM else "Ctrl-C"
    assert err.splitlines()[-1].startswith(f"interrupted by {by}: "), err
    assert "run the same command again" in err
    left = [p.name for p in (out / "failed").iterdir()] if (out / "failed").exists() else []
    assert not [n for n in left if n.endswith(".flying")], left


def test_a_second_sweep_on_a_folder_in_use_is_refused(tmp_path, run_cli):
    from markercli.sweep.results import OutputDir

    out = tmp_path / "out"
    busy = OutputDir(out)
    busy.lock()  # as a running sweep holds it
    try:
        r = run_cli("sweep", study_file(tmp_path), "--out", out)
    finally:
        busy.release()
    assert r.code == 2
    assert r.err_lines == [f"error: {out}: another markercli sweep is running there (it resumes into this "
                           "folder); wait for it, or give another --out"]
    assert list(out.iterdir()) == []

"""markercli.sweep without the simulator: study files, sampling, the process pool, the journal."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from markercli.errors import ConfigError, InputError
from markercli.sweep.execute import call_safely, run_local
from markercli.sweep.results import OutputDir
from markercli.sweep.study import load_study as load_study_with, split_path
from sim.config import WorldConfig


def load_study(path):
    """The study with the simulator's world schema, as the CLI loads it, every run checked."""
    st = load_study_with(path, WorldConfig)
    st.check()
    return st


def runs_of(st):
    """Every run of a (small) study, made at once."""
    return list(st.plan())


ISSUE_STUDY = """\
# study.yaml
runs: 8
seed: 7
vary:
  marker.north_m: {uniform: [-3.6, -2.4]}
  marker.east_m: {uniform: [4.6, 5.4]}
  wind.speed_mps: {choice: [0.0, 2.0]}
  mission.altitude_m: {grid: [4.0, 5.0]}
"""


def write(folder: Path, text: str, name: str = "study.yaml") -> Path:
    p = folder / name
    p.write_text(text)
    return p


def test_the_issue_study_makes_16_runs(tmp_path, examples_dir):
    st = load_study(write(tmp_path, ISSUE_STUDY))
    assert len(runs_of(st)) == 16 and [r.run for r in runs_of(st)] == list(range(16))
    assert st.varied == ["marker.north_m", "marker.east_m", "wind.speed_mps", "mission.altitude_m"]
    for k in range(8):  # each random draw flown at both grid altitudes, same seed and values
        a, b = runs_of(st)[2 * k], runs_of(st)[2 * k + 1]
        assert (a.params["mission.altitude_m"], b.params["mission.altitude_m"]) == (4.0, 5.0)
        assert a.seed == b.seed and a.key != b.key
        assert {p: v for p, v in a.params.items() if p != "mission.altitude_m"} == \
               {p: v for p, v in b.params.items() if p != "mission.altitude_m"}
    assert len({r.seed for r in runs_of(st)}) == 8
    for r in runs_of(st):
        w, m = r.task["world"], r.task["mission"]
        assert -3.6 <= r.params["marker.north_m"] <= -2.4 and 4.6 <= r.params["marker.east_m"] <= 5.4
        assert w["markers"][0]["north_m"] == r.params["marker.north_m"]
        assert w["markers"][0]["east_m"] == r.params["marker.east_m"]
        assert w["wind"]["speed_mps"] == r.params["wind.speed_mps"] in (0.0, 2.0)
        assert m["altitude_m"] == r.params["mission.altitude_m"]
        assert w["seed"] == r.seed
        assert w["markers"][0]["id"] == 7 and w["home"]["lat_deg"] == -35.363261  # the shipped scenario
    assert {r.params["wind.speed_mps"] for r in runs_of(st)} == {0.0, 2.0}
    # the shipped example is this study
    shipped = load_study(examples_dir / "study.yaml")
    assert [r.params for r in runs_of(shipped)] == [r.params for r in runs_of(st)]


def test_draws_are_reproducible_and_independent_per_parameter(tmp_path):
    a = load_study(write(tmp_path, ISSUE_STUDY, "a.yaml"))
    b = load_study(write(tmp_path, ISSUE_STUDY, "b.yaml"))
    assert [(r.seed, r.key, r.params) for r in runs_of(a)] == [(r.seed, r.key, r.params) for r in runs_of(b)]
    more = load_study(write(tmp_path, ISSUE_STUDY + "  gps_noise_m: {uniform: [0.0, 1.0]}\n", "c.yaml"))
    assert [r.params["marker.north_m"] for r in runs_of(more)] == [r.params["marker.north_m"] for r in runs_of(a)]
    other = load_study(write(tmp_path, ISSUE_STUDY.replace("seed: 7", "seed: 8"), "d.yaml"))
    assert {r.seed for r in runs_of(other)}.isdisjoint({r.seed for r in runs_of(a)})


def test_normal_draws_are_clipped_and_choice_keeps_its_values(tmp_path):
    st = load_study(write(tmp_path, "runs: 50\nvary:\n  gps_noise_m: {normal: [0.2, 0.5], min: 0.0, max: 0.6}\n"
                                    "  mission.pattern: {choice: [square, lawnmower]}\n"))
    noise = [r.params["gps_noise_m"] for r in runs_of(st)]
    assert min(noise) == 0.0 and max(noise) == 0.6 and len(set(noise)) > 10
    assert {r.task["mission"]["pattern"] for r in runs_of(st)} == {"square", "lawnmower"}


def test_paths_name_the_first_marker_mission_vehicle_or_world_fields(tmp_path):
    assert split_path("marker.size_m") == ("world", ["markers", 0, "size_m"])
    assert split_path("mission.timeouts.search_s") == ("mission", ["timeouts", "search_s"])
    assert split_path("vehicle.mount.pitch_deg")[0] == "vehicle"
    assert split_path("camera_distortion.0") == ("world", ["camera_distortion", 0])
    st = load_study(write(tmp_path, "vary:\n  camera_distortion.0: {grid: [-0.1, 0.1]}\n"
                                    "  mission.timeouts.search_s: {grid: [100]}\n  sim.boot_s: {grid: [2.0]}\n"))
    assert [r.task["world"]["camera_distortion"][:2] for r in runs_of(st)] == [[-0.1, 0.0], [0.1, 0.0]]
    assert runs_of(st)[0].task["mission"]["timeouts"]["search_s"] == 100
    assert runs_of(st)[0].task["world"]["sim"]["boot_s"] == 2.0


def test_the_base_is_the_shipped_scenario_changed_by_a_mapping_or_a_file(tmp_path):
    st = load_study(write(tmp_path, "world: {gps_noise_m: 0.5, wind: {speed_mps: 3.0}}\nmission: {speed_mps: 4.0}\n"))
    w = runs_of(st)[0].task["world"]
    assert w["gps_noise_m"] == 0.5 and w["wind"]["speed_mps"] == 3.0 and w["wind"]["from_deg"] == 0.0
    assert w["markers"][0]["id"] == 7 and runs_of(st)[0].task["mission"]["speed_mps"] == 4.0
    (tmp_path / "sub").mkdir()
    write(tmp_path / "sub", "markers: [{id: 3, north_m: 1.0, east_m: 2.0}]\n", "w.yaml")
    st2 = load_study(write(tmp_path, "world: sub/w.yaml\n", "s2.yaml"))
    assert runs_of(st2)[0].task["world"]["markers"][0]["id"] == 3
    # another base scenario: other keys (a finished run of the old base is not reused)
    assert runs_of(st2)[0].key != runs_of(load_study(write(tmp_path, "runs: 1\n", "s3.yaml")))[0].key


@pytest.mark.parametrize("text, line", [
    ("runs: -1\n", "runs: Input should be greater than or equal to 1"),
    ("vary:\n  wind.speed_mps: {uniform: [2, 1]}\n", "vary.wind.speed_mps: uniform: [low, high] needs low < high"),
    ("vary:\n  wind.speed_mps: {normal: [2, 0]}\n", "vary.wind.speed_mps: normal: [mean, std] needs std > 0"),
    ("vary:\n  wind.speed_mps: {}\n", "vary.wind.speed_mps: give exactly one of grid, uniform, normal, choice (got none)"),
    ("vary:\n  wind.speed_mps: {choice: [1], min: 0}\n", "vary.wind.speed_mps: min / max clip uniform or normal draws only"),
    ("vary:\n  wind: {grid: [1]}\n", "vary.wind: 'wind' is a group of fields, vary one of them"),
    ("vary:\n  mission: {grid: [1]}\n", "vary.mission: 'mission' names a whole section, not a field"),
    ("vary:\n  wnd.speed_mps: {grid: [1]}\n", "vary.wnd.speed_mps: no field 'wnd' in world (fields: home, markers,"),
    ("vary:\n  camera_distortion.9: {grid: [1]}\n", "vary.camera_distortion.9: no element 9: camera_distortion has 5 items"),
    ("world: {markers: []}\nvary:\n  marker.size_m: {grid: [1]}\n", "vary.marker.size_m: no element 0: the world has no markers"),
    ("world: {gps_noise_m: -1}\n", "world: gps_noise_m: Input should be greater than or equal to 0"),
    ("mission: nope.yaml\n", "nope.yaml: mission file not found"),
    ("colour: red\n", "colour: unknown key (check the spelling)"),
    ("vary:\n  mission.altitude_m: {grid: [4.0, -1.0]}\n",
     "run 1 (mission.altitude_m = -1.0): mission: altitude_m: must be above 0 m (or 'auto'), not -1"),
])
def test_bad_studies_name_each_problem(tmp_path, text, line):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_study(p)
    assert any(line in got for got in e.value.lines), e.value.lines
    assert e.value.exit_code == 2


def crashy(task: dict) -> dict:
    """A per-run function for the pool test (importable by name from this module)."""
    if task["x"] == 1:
        os._exit(3)
    if task["x"] == 2:
        raise ValueError("no good")
    return {"success": True, "y": task["x"] * 2}


def test_a_crashing_worker_fails_only_its_run(tmp_path):
    got: dict[int, dict] = {}
    tasks = [(i, {"x": x}) for i, x in enumerate([0, 1, 2, 3, 0])]
    assert run_local(crashy, tasks, 2, lambda i, row: got.__setitem__(i, row)) == "done"
    assert sorted(got) == [0, 1, 2, 3, 4]
    assert got[0] == got[4] == {"success": True, "y": 0} and got[3]["y"] == 6
    assert got[1]["final_state"] == "ERROR" and got[1]["error"] == "the worker process died (exit code 3)"
    assert got[2]["error"].startswith("ValueError: no good (test_sweep_study.py:")
    assert call_safely(crashy, {"x": 4}) == {"success": True, "y": 8}
    with pytest.raises(InputError):
        run_local(crashy, tasks, 0, lambda i, row: None)


def test_the_journal_skips_torn_lines_and_retries_crashed_runs(tmp_path):
    out = OutputDir(tmp_path / "o")
    out.claim(["runs.jsonl"])
    out.append({"key": "a", "run": 0, "success": True})
    out.append({"key": "b", "run": 1, "success": False, "error": "the worker process died (exit code 9)"})
    with open(out.path("runs.jsonl"), "a") as f:
        f.write('{"key": "c", "run": 2, "succ')  # cut short by a crash
    assert set(out.finished()) == {"a"}
    out.append({"key": "d", "run": 3, "success": True})  # after the torn line, on a line of its own
    assert set(out.finished()) == {"a", "d"} and set(out.journal_rows()) == {"a", "b", "d"}
    lines = out.path("runs.jsonl").read_text().splitlines()
    assert len(lines) == 4 and lines[2].startswith('{"key": "c"') and json.loads(lines[3])["key"] == "d"
    assert json.loads((tmp_path / "o" / ".markercli-sweep.json").read_text()) == {"made": ["runs.jsonl"]}
    (tmp_path / "o" / "summary.json").write_text("{}")
    with pytest.raises(InputError, match="summary.json: exists and was not made by `markercli sweep`"):
        OutputDir(tmp_path / "o").claim(["runs.jsonl", "summary.json"])
    OutputDir(tmp_path / "o", force=True).claim(["runs.jsonl", "summary.json"])


def test_a_camera_calibration_is_shipped_to_the_workers_as_plain_data(tmp_path, examples_dir):
    from markercli.config import CameraFile, camera_from_file, load_camera

    st = load_study(write(tmp_path, f"camera: {examples_dir / 'sim_camera.yaml'}\nruns: 2\n"))
    json.dumps(runs_of(st)[0].task)  # plain data: what a process pool or a Ray cluster ships
    cam = camera_from_file(CameraFile.model_validate(runs_of(st)[1].task["camera"]))
    ref = load_camera(examples_dir / "sim_camera.yaml")
    assert (cam.width, cam.height) == (ref.width, ref.height)
    assert (cam.K == ref.K).all() and (cam.dist == ref.dist).all()
    with pytest.raises(ConfigError, match="missing.yaml: camera file not found"):
        load_study(write(tmp_path, "camera: missing.yaml\n", "s2.yaml"))


def test_a_huge_study_is_counted_not_made_and_refused_past_the_limit(tmp_path):
    from markercli.sweep import check_size

    grid = ", ".join(str(i) for i in range(1000))
    p = write(tmp_path, f"runs: 1000\nvary:\n  gps_noise_m: {{uniform: [0, 1]}}\n  wind.speed_mps: {{grid: [{grid}]}}\n")
    st = load_study_with(p, WorldConfig)  # made no run yet: a plan of 1,000,000
    assert st.count == 1_000_000
    with pytest.raises(InputError) as e:
        check_size(st)
    assert str(e.value) == (f"{p}: 1,000,000 runs (1,000 draws x 1,000 grid points) is more than the limit of "
                            "100,000: give --max-runs 1000000 to fly them all")
    check_size(st, max_runs=1_000_000)
    plan = st.plan()
    first = [next(plan) for _ in range(3)]  # made one at a time
    assert [r.run for r in first] == [0, 1, 2] and first[1].params["wind.speed_mps"] == 1
    keys = st.keys()
    assert [next(keys) for _ in range(3)] == [r.key for r in first]


def test_the_pool_takes_tasks_from_a_generator_as_workers_free_up():
    pulled = []

    def tasks():
        for i in range(6):
            pulled.append(i)
            yield i, {"x": 0}

    unfinished = []  # tasks made but not yet finished, as each row lands
    status = run_local(crashy, tasks(), 2, lambda i, row: unfinished.append(len(pulled) - len(unfinished)))
    assert status == "done" and pulled == list(range(6)) and len(unfinished) == 6
    assert max(unfinished) <= 3  # never more than the two busy workers and one look-ahead


def test_the_resume_key_holds_the_markercli_version(tmp_path, monkeypatch):
    import markercli.sweep as sweep_mod
    import markercli.sweep.study as study_mod

    st = load_study(write(tmp_path, ISSUE_STUDY))
    now = list(st.keys())
    monkeypatch.setattr(study_mod, "__version__", "99.0.0")
    assert set(st.keys()).isdisjoint(now)  # another version: no finished run is reused
    assert sweep_mod.other_versions({"k": {"markercli_version": sweep_mod.__version__}}) is None
    line = sweep_mod.other_versions({"a": {"markercli_version": "0.1.0"}, "b": {}})
    assert line == (f"note: 2 earlier runs here were flown by another version (1 of markercli 0.1.0, 1 of an "
                    f"earlier version; this is {sweep_mod.__version__}): they are not reused, and the tables hold "
                    "this version's runs only")


def test_a_second_sweep_on_the_same_folder_is_refused(tmp_path):
    first = OutputDir(tmp_path / "o")
    first.lock()
    with pytest.raises(InputError, match="another markercli sweep is running there"):
        OutputDir(tmp_path / "o").lock()
    first.release()
    second = OutputDir(tmp_path / "o")
    second.lock()
    second.release()

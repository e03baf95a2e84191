"""``markercli sweep``: Monte Carlo studies of a mission (many seeded lockstep simulator runs).

The core side: the study file (:mod:`.study`), running the tasks locally or on
Ray (:mod:`.execute`), the output folder and tables (:mod:`.results`) and the
pictures (:mod:`.plots`). It never imports the simulator: the per-run
function (``sim.lockstep.run_one``) is handed in by the CLI.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                           TimeRemainingColumn)

from markercli import __version__
from markercli.errors import InputError, MarkercliError, stopped_by
from markercli.sweep.execute import RunFn, connect_ray, run_local, run_ray
from markercli.sweep.plots import picture_names, write_pictures
from markercli.sweep.results import JOURNAL, TABLES, OutputDir, columns, summary_of, write_csv, write_parquet
from markercli.sweep.study import RunSpec, Study, load_study

__all__ = ["MAX_RUNS", "SweepResult", "load_study", "run_study"]


@dataclass
class SweepResult:
    """status: "done" | "interrupted"; ran: runs flown now; skipped: finished before (resume)."""

    status: str
    ran: int
    skipped: int
    rows: list[dict]
    summary: dict
    outputs: list[Path]


#: the most runs a study may make unless the user raises the limit (--max-runs): past it a typo in a
#: grid is more likely than a real plan (100,000 runs are ~55 core-hours of the fast test study)
MAX_RUNS = 100_000


def _row(spec: RunSpec, outcome: dict) -> dict:
    return {"run": spec.run, "seed": spec.seed, **spec.params, **outcome, "markercli_version": __version__,
            "key": spec.key}


def _progress(console: Console | None) -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TextColumn("ETA"), TimeRemainingColumn(), console=console, transient=False,
                    disable=console is None)


def check_size(study: Study, max_runs: int = MAX_RUNS) -> None:
    """InputError if the study makes more than `max_runs` runs (counted, not made)."""
    if study.count > max_runs:
        draws, g = study.file.runs, study.count // study.file.runs
        raise InputError(f"{study.source}: {study.count:,} runs ({draws:,} draw{'' if draws == 1 else 's'} x "
                         f"{g:,} grid point{'' if g == 1 else 's'}) "
                         f"is more than the limit of {max_runs:,}: give --max-runs {study.count} to fly them all")


def other_versions(journal: dict[str, dict]) -> str | None:
    """One line if the journal holds runs of another markercli version (they are not reused), else None."""
    old: dict[str, int] = {}
    for r in journal.values():
        v = r.get("markercli_version")
        if v != __version__:
            old[v or "an earlier version"] = old.get(v or "an earlier version", 0) + 1
    if not old:
        return None
    which = ", ".join(f"{n} of markercli {v}" if v[0].isdigit() else f"{n} of {v}" for v, n in sorted(old.items()))
    return (f"note: {sum(old.values())} earlier runs here were flown by another version ({which}; this is "
            f"{__version__}): they are not reused, and the tables hold this version's runs only")


def run_study(study: Study, out_dir: str | Path, run_fn: RunFn, *, workers: int = 1, ray: str | None = None,
              console: Console | None = None, announce=None, force: bool = False, max_runs: int = MAX_RUNS,
              notice=None) -> SweepResult:
    """Run every run of `study` not already in `out_dir`, then write the tables and pictures there.

    run_fn(task) -> outcome dict (importable by name: it crosses process
    boundaries); task["log_dir"]: where the run writes its flight log (kept
    in out_dir/failed/run-N if the run fails). ray: None (local processes),
    "auto" or a cluster address. Ctrl-C: stops the workers, writes what
    finished, returns status "interrupted". announce(to_fly, done_before):
    called once the folder and every run are checked, before any run.
    notice(line): other things worth one line. force: replace tables and
    pictures in `out_dir` that sweep did not write (or that were edited).
    The runs are made one at a time as they are handed out; out_dir is locked throughout.
    """
    check_size(study, max_runs)
    out = OutputDir(out_dir, force=force)
    out.lock()
    try:
        try:
            done, before = _prepare(study, out, console, announce, notice)
        except KeyboardInterrupt as exc:
            out.unmake()  # a folder made for this sweep goes again: nothing is left behind
            raise MarkercliError(f"interrupted ({stopped_by(exc)}) while checking the study's {study.count:,} runs: "
                                 "nothing was flown or written", exit_code=130) from None
        except BaseException:
            out.unmake()  # a run refused while checking: no empty --out folder left behind
            raise
        return _run_prepared(study, out, done, before, run_fn, workers, ray, console)
    finally:
        out.release()


def _prepare(study: Study, out: OutputDir, console, announce, notice) -> tuple[set[str], int]:
    """Check the folder's files and every run (writing nothing); the keys of the finished runs in
    the journal and how many of the study's runs they are."""
    out.claim(_names(study), record=False)
    if notice is not None and (line := other_versions(out.journal_rows())) is not None:
        notice(line)
    done = set(out.finished())
    _check_runs(study, console)
    before = sum(1 for k in study.keys() if k in done)
    if announce is not None:
        announce(study.count - before, before)
    return done, before


def _names(study: Study) -> list[str]:
    return [JOURNAL, *TABLES, *picture_names(study.varied)]


def _run_prepared(study: Study, out: OutputDir, done: set[str], before: int, run_fn: RunFn, workers, ray,
                  console) -> SweepResult:
    """Fly what is left (joining Ray first, if asked), then write the tables from the journal."""
    planned = study.count
    owned = False
    if ray is not None and planned > before:
        try:  # before the journal is claimed: a bad address leaves nothing behind
            owned = connect_ray(ray, workers)
        except BaseException:
            out.unmake()
            raise
    out.claim(_names(study))
    try:
        status = _fly(study, done, run_fn, workers, ray, out, before, console)
    finally:
        if owned:
            import ray as ray_mod

            ray_mod.shutdown()
    # the tables come from the journal: a row is in them exactly when it is on disk (even if
    # Ctrl-C came between the journal and the bookkeeping here)
    journal = out.journal_rows()
    ordered = [journal[k] for k in study.keys() if k in journal]
    summary = summary_of(ordered, planned, study.varied, study.source, complete=len(ordered) == planned)
    outputs = write_outputs(out, ordered, study.varied, summary)
    return SweepResult(status, len(ordered) - before, before, ordered, summary, outputs)


def _check_runs(study: Study, console: Console | None) -> None:
    """Every run's configs validated (ConfigError), with a bar when there are many."""
    with _progress(console if study.count > 1000 else None) as prog:
        bar = prog.add_task(f"checking {study.count:,} runs", total=study.count)
        study.check(tick=lambda n: prog.update(bar, completed=n))


def _fly(study: Study, done: set[str], run_fn: RunFn, workers: int | None, ray: str | None, out: OutputDir,
         before: int, console: Console | None) -> str:
    """Fly the runs not in `done`, made one at a time as the executor asks; journal each row as it
    lands (and keep a failed run's flight log); the executor's status."""
    flying: dict[int, RunSpec] = {}

    def tasks():
        for spec in study.plan():
            if spec.key not in done:
                flying[spec.run] = spec
                yield spec.run, {**spec.task, "log_dir": str(out.flying_log(spec.run))}

    with _progress(console) as prog:
        bar = prog.add_task("sweep", total=study.count, completed=before)

        def on_row(run: int, outcome: dict) -> None:
            kept = out.keep_log(run, bool(outcome.get("success")))
            row = _row(flying.pop(run), {**outcome, "log_dir": kept})
            out.append(row)
            ok = "ok" if row.get("success") else ("crashed" if row.get("error") else "failed")
            prog.update(bar, advance=1, description=f"sweep: run {row['run']} {ok}")

        if ray is not None:
            status = run_ray(run_fn, tasks(), ray, on_row, num_cpus=workers)
        else:
            status = run_local(run_fn, tasks(), workers or 1, on_row)
    if status == "interrupted":
        out.drop_flying()  # the runs cut short fly again on resume: their partial logs go
    return status


def write_outputs(out: OutputDir, rows: list[dict], varied: list[str], summary: dict) -> list[Path]:
    """results.csv, results.parquet, summary.json and the pictures, each written atomically."""
    cols = columns(varied, rows)
    write_csv(out, "results.csv", rows, cols)
    write_parquet(out, "results.parquet", rows, cols)
    with out.writing("summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return [out.path(n) for n in TABLES] + write_pictures(rows, varied, out)

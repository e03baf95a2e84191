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

from markercli.sweep.execute import RunFn, connect_ray, run_local, run_ray
from markercli.sweep.plots import picture_names, write_pictures
from markercli.sweep.results import JOURNAL, TABLES, OutputDir, columns, summary_of, write_csv, write_parquet
from markercli.sweep.study import RunSpec, Study, load_study

__all__ = ["SweepResult", "load_study", "run_study"]


@dataclass
class SweepResult:
    """status: "done" | "interrupted"; ran: runs flown now; skipped: finished before (resume)."""

    status: str
    ran: int
    skipped: int
    rows: list[dict]
    summary: dict
    outputs: list[Path]


def _row(spec: RunSpec, outcome: dict) -> dict:
    return {"run": spec.run, "seed": spec.seed, **spec.params, **outcome, "key": spec.key}


def _progress(console: Console | None) -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TextColumn("ETA"), TimeRemainingColumn(), console=console, transient=False,
                    disable=console is None)


def run_study(study: Study, out_dir: str | Path, run_fn: RunFn, *, workers: int = 1, ray: str | None = None,
              console: Console | None = None, announce=None, force: bool = False) -> SweepResult:
    """Run every run of `study` not already in `out_dir`, then write the tables and pictures there.

    run_fn(task) -> outcome dict (importable by name: it crosses process
    boundaries). ray: None (local processes), "auto" or a cluster address.
    Ctrl-C: stops the workers, writes what finished, returns status "interrupted".
    announce(to_fly, done_before): called once the folder is checked, before any run.
    force: replace tables and pictures in `out_dir` that sweep did not write (or that were edited).
    """
    out = OutputDir(out_dir, force=force)
    out.claim([JOURNAL, *TABLES, *picture_names(study.varied)])
    done = out.finished()
    rows = {s.key: done[s.key] for s in study.runs if s.key in done}
    todo = [s for s in study.runs if s.key not in rows]
    if announce is not None:
        announce(len(todo), len(rows))
    owned = connect_ray(ray, workers) if ray is not None and todo else False  # before the bar: a bad address
    try:
        status = _fly(todo, run_fn, workers, ray, out, rows, len(study.runs), console)
    finally:
        if owned:
            import ray as ray_mod

            ray_mod.shutdown()
    # the tables come from the journal: a row is in them exactly when it is on disk (even if
    # Ctrl-C came between the journal and the bookkeeping here)
    journal = out.journal_rows()
    ordered = [journal[s.key] for s in study.runs if s.key in journal]
    summary = summary_of(ordered, len(study.runs), study.varied, study.source,
                         complete=len(ordered) == len(study.runs))
    outputs = write_outputs(out, ordered, study.varied, summary)
    return SweepResult(status, len(ordered) - (len(study.runs) - len(todo)), len(study.runs) - len(todo),
                       ordered, summary, outputs)


def _fly(todo: list[RunSpec], run_fn: RunFn, workers: int | None, ray: str | None, out: OutputDir,
         rows: dict, planned: int, console: Console | None) -> str:
    """Fly the runs still to do, journal and collect each row as it lands; the executor's status."""
    with _progress(console) as prog:
        bar = prog.add_task("sweep", total=planned, completed=len(rows))

        def on_row(index: int, outcome: dict) -> None:
            row = _row(todo[index], outcome)
            out.append(row)
            rows[row["key"]] = row
            ok = "ok" if row.get("success") else ("crashed" if row.get("error") else "failed")
            prog.update(bar, advance=1, description=f"sweep: run {row['run']} {ok}")

        tasks = [(i, s.task) for i, s in enumerate(todo)]
        status = "done"
        if tasks:
            if ray is not None:
                status = run_ray(run_fn, tasks, ray, on_row, num_cpus=workers)
            else:
                status = run_local(run_fn, tasks, workers or 1, on_row)
    return status


def write_outputs(out: OutputDir, rows: list[dict], varied: list[str], summary: dict) -> list[Path]:
    """results.csv, results.parquet, summary.json and the pictures, each written atomically."""
    cols = columns(varied, rows)
    write_csv(out, "results.csv", rows, cols)
    write_parquet(out, "results.parquet", rows, cols)
    with out.writing("summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return [out.path(n) for n in TABLES] + write_pictures(rows, varied, out)

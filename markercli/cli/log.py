"""`markercli log DIR`: what a fly log folder holds (complete or not, the flight's course, problems)."""

from pathlib import Path
from typing import Annotated

import typer

from markercli.cli.app import app, out


@app.command("log")
def log_cmd(
    folder: Annotated[Path, typer.Argument(help="A `markercli fly` log folder (--log-dir).", metavar="DIR")],
) -> None:
    """Tell what a flight's log folder holds: complete or not, duration, states, outcome, counts, last position.

    One line per problem for a folder a run left unfinished (killed, crashed, power cut) or could not
    write in full (a full disk). Exit 0 for a complete record, 1 for an incomplete one.
    """
    from markercli import flight_record

    rec = flight_record.read(folder)
    for line in describe(rec):
        out.print(line, markup=False)
    if not rec.complete:
        raise typer.Exit(1)


def describe(rec) -> list[str]:
    """The lines `markercli log` prints for a flight_record.Record."""
    s = rec.summary or {}
    status = ("being written by a running flight now" if rec.running else "complete" if rec.complete
              else "INCOMPLETE" if rec.finished else "NOT FINISHED: the run never ended")
    lines = [f"{rec.folder}: {status}"]
    if rec.finished:
        lines.append(f"outcome: {'SUCCESS' if s.get('success') else 'FAILED'}: {s.get('reason', '?')}")
    else:
        lines.append("outcome: unknown (no summary.json)")
    dur = rec.duration_s()
    lines.append(f"duration: {'-' if dur is None else f'{dur:.1f} s'} (vehicle time, first to last telemetry row)")
    states = rec.states()
    lines.append(f"states: {' -> '.join(states) if states else '-'}")
    lines.append(f"last state: {s.get('final_state') or (states[-1] if states else '-')}")
    n = {k: len(v) for k, v in rec.rows.items()}
    tl = "-" if rec.tlog_messages is None else rec.tlog_messages
    lines.append(f"counts: {n.get('telemetry.jsonl', 0)} telemetry rows, {n.get('detections.jsonl', 0)} detections, "
                 f"{n.get('events.jsonl', 0)} events, {tl} .tlog messages")
    lines.append(f"last position: {_last_position(rec)}")
    lines += [f"problem: {p}" for p in rec.problems]
    return lines


def _last_position(rec) -> str:
    tel = rec.rows.get("telemetry.jsonl") or []
    r = tel[-1] if tel else None
    if r is None or not all(isinstance(r.get(k), (int, float)) for k in ("north_m", "east_m", "rel_alt_m")):
        return "-"
    return (f"{r['north_m']:.2f} N, {r['east_m']:.2f} E of home, {r['rel_alt_m']:.1f} m above home, "
            f"mode {r.get('mode', '?')}, {'armed' if r.get('armed') else 'disarmed'} (at {r.get('t_s', 0):.1f} s)")

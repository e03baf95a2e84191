"""The simulator against recorded ArduCopter SITL: one ground-station script, both vehicles.

The script (sim/conformance/script.py): take-off, MISSION_START refusals, a 4-waypoint square,
BRAKE from 3 m/s, GUIDED body offsets, CONDITION_YAW, LOITER with and without RC overrides,
RTL, and the start-up as a third-party client sees it. With a SITL binary named
(--sitl-binary or ARDUPILOT_SITL, and --defaults / ARDUPILOT_DEFAULTS = copter.parm) it first
(re)records ArduCopter SITL into tests/data/sitl/arducopter_script.tlog.gz (+ manifest.json);
then it flies the same script against the simulator in lockstep and compares the figures.

    .venv/bin/python bench/sim_vs_sitl.py                                  # compare with the recording
    .venv/bin/python bench/sim_vs_sitl.py --sitl-binary build/sitl/bin/arducopter \\
        --defaults Tools/autotest/default_params/copter.parm -I 2          # re-record, then compare

Writes bench/results/sim_vs_sitl.{md,json} and prints the table.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.conformance import tlog  # noqa: E402
from sim.conformance.metrics import compare, metrics  # noqa: E402
from sim.conformance.run import SITL_HOME, fly_simulator, fly_sitl  # noqa: E402
from sim.conformance.series import FlightLog  # noqa: E402

DATA = ROOT / "tests" / "data" / "sitl"
RECORDING = DATA / "arducopter_script.tlog.gz"
RESULTS = ROOT / "bench" / "results"
#: no TCP listeners on SITL's other serial ports
QUIET_SERIALS = [a for n in (1, 2, 5, 6, 7, 8) for a in (f"--serial{n}", "none")]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def record_sitl(binary: str, defaults: str, instance: int, speedup: float) -> dict:
    """Start SITL (fresh EEPROM in a temp folder), fly the script, write the recording + manifest."""
    port = _free_port()
    h = SITL_HOME
    args = [binary, "--model", "+", "--speedup", str(speedup), "--defaults", defaults, "-I", str(instance),
            "--home", f"{h['lat_deg']},{h['lon_deg']},{h['alt_m']},{h['heading_deg']}",
            "--serial0", f"udpclient:127.0.0.1:{port}", *QUIET_SERIALS]
    with tempfile.TemporaryDirectory(prefix="sim_vs_sitl_") as d, open(Path(d) / "sitl.out", "w") as out:
        proc = subprocess.Popen(args, cwd=d, stdout=out, stderr=subprocess.STDOUT)
        try:
            flight = fly_sitl(f"udpin:127.0.0.1:{port}", speedup)
        finally:
            proc.kill()
            proc.wait(10)
    if not flight.ok:
        raise SystemExit(f"SITL flight did not complete: {flight.info or 'take-off never accepted'}")
    DATA.mkdir(parents=True, exist_ok=True)
    tlog.write(RECORDING, flight.records)
    manifest = {"recording": RECORDING.name, "binary": binary, "version": _version(RECORDING),
                "source_commit": _git_head(Path(binary).resolve().parents[3]),
                "args": ["--model", "+", "--speedup", str(speedup), "--defaults", Path(defaults).name,
                         "--home", args[args.index("--home") + 1]],
                "recorded_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "script_commit": _git_head(), "bytes": RECORDING.stat().st_size}
    (DATA / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def _version(path: Path) -> str | None:
    """ArduCopter's version line from the boot STATUSTEXTs (e.g. 'ArduCopter V4.7.0-dev (90700977)')."""
    for _, m in tlog.read(path):
        if m.get_type() == "STATUSTEXT" and re.match(r"Ardu\w+ V\d", m.text):
            return m.text
    return None


def _git_head(repo: Path = ROOT) -> str | None:
    """The short commit of a git checkout (the binary's build/sitl/bin/ lies three folders below its own)."""
    try:
        return subprocess.run(["git", "-C", str(repo), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def table(rows) -> str:
    lines = ["| figure | ArduCopter SITL (recorded) | simulator | rule | holds |", "|---|---|---|---|---|"]
    for r in rows:
        rule = r.rule.kind if r.rule.kind == "eq" else (
            f"{r.rule.kind} {r.rule.tol:g}" if r.rule.kind != "rel" else f"within {r.rule.tol:.0%}")
        lines.append(f"| {r.name} | {_fmt(r.recorded)} | {_fmt(r.simulated)} | {rule} | {'yes' if r.ok else '**no**'} |")
    return "\n".join(lines)


def _fmt(v) -> str:
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sitl-binary", default=os.environ.get("ARDUPILOT_SITL"))
    ap.add_argument("--defaults", default=os.environ.get("ARDUPILOT_DEFAULTS"))
    ap.add_argument("-I", "--instance", type=int, default=int(os.environ.get("ARDUPILOT_INSTANCE", "2")))
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--record-only", action="store_true")
    a = ap.parse_args()
    if a.sitl_binary:
        if not a.defaults:
            print("bench/sim_vs_sitl.py: --defaults (copter.parm) is needed with --sitl-binary", file=sys.stderr)
            return 2
        print(json.dumps(record_sitl(a.sitl_binary, a.defaults, a.instance, a.speedup), indent=2))
        if a.record_only:
            return 0
    if not RECORDING.exists():
        print(f"bench/sim_vs_sitl.py: no recording {RECORDING}; name a SITL binary to make one", file=sys.stderr)
        return 2
    recorded = metrics(FlightLog(tlog.read(RECORDING)))
    sim = fly_simulator()
    simulated = metrics(FlightLog(tlog.parse(b"".join(tlog.pack(sim.records)))))
    rows = compare(recorded, simulated)
    md = table(rows)
    print(md)
    held = sum(r.ok for r in rows)
    print(f"\n{held} of {len(rows)} figures hold")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "sim_vs_sitl.md").write_text(
        f"# Simulator vs recorded ArduCopter SITL ({RECORDING.name})\n\n`bench/sim_vs_sitl.py`: "
        f"{held} of {len(rows)} figures hold.\n\n{md}\n")
    (RESULTS / "sim_vs_sitl.json").write_text(json.dumps(
        {"recording": RECORDING.name, "held": held, "total": len(rows),
         "rows": [{"figure": r.name, "recorded": r.recorded, "simulated": r.simulated, "rule": r.rule.kind,
                   "tol": r.rule.tol, "ok": r.ok} for r in rows]}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Do the conformance comparisons notice a wrong constant? Each field of sim/copter_params.py
is scaled by 0.8 and by 1.2 in turn, the simulator flies the recorded script
(sim/conformance/script.py) and the figures are compared with the recording of ArduCopter SITL
(tests/data/sitl/arducopter_script.tlog.gz), exactly as
tests/integration/test_sim_arducopter_conformance.py compares them. A mutation is caught when at
least one figure stops holding.

    .venv/bin/python bench/conformance_mutations.py [--only brake_tau_s,mot_spool_time_s]

Writes bench/results/conformance_mutations.{md,json} and prints the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.conformance import tlog  # noqa: E402
from sim.conformance.metrics import compare, metrics  # noqa: E402
from sim.conformance.run import fly_simulator  # noqa: E402
from sim.conformance.series import FlightLog  # noqa: E402
from sim.copter_params import CopterParams  # noqa: E402

RECORDING = ROOT / "tests" / "data" / "sitl" / "arducopter_script.tlog.gz"
RESULTS = ROOT / "bench" / "results"
FACTORS = (0.8, 1.2)


def failing(recorded: dict, params: dict) -> list[str]:
    flight = fly_simulator(params=params)
    if not flight.ok:
        return ["(take-off never accepted)"]
    got = metrics(FlightLog(tlog.parse(b"".join(tlog.pack(flight.records)))))
    return [r.name for r in compare(recorded, got) if not r.ok]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated field names (default: all)")
    a = ap.parse_args()
    recorded = metrics(FlightLog(tlog.read(RECORDING)))
    base = CopterParams()
    names = [f.name for f in fields(base) if not a.only or f.name in a.only.split(",")]
    baseline = failing(recorded, {})
    out = {"baseline_failing": baseline, "mutations": []}
    lines = ["| constant | default | x0.8 fails | x1.2 fails |", "|---|---|---|---|"]
    for name in names:
        value = getattr(base, name)
        if value == 0:
            lines.append(f"| {name} | 0 | (zero: not scaled) | (zero: not scaled) |")
            continue
        cells = []
        for k in FACTORS:
            new = type(value)(round(value * k)) if isinstance(value, int) else value * k
            bad = sorted(set(failing(recorded, {name: new})) - set(baseline))
            out["mutations"].append({"field": name, "factor": k, "value": new, "newly_failing": bad})
            cells.append(", ".join(bad[:3]) + (f" (+{len(bad) - 3})" if len(bad) > 3 else "") if bad else "**none**")
            print(name, k, bad, flush=True)
        lines.append(f"| {name} | {value} | {cells[0]} | {cells[1]} |")
    caught = sum(bool(m["newly_failing"]) for m in out["mutations"])
    md = "\n".join(lines)
    summary = (f"{caught} of {len(out['mutations'])} mutations caught; figures failing with the defaults: "
               f"{', '.join(baseline) or 'none'}")
    print(md + "\n\n" + summary)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "conformance_mutations.md").write_text(
        f"# Mutation sweep of sim/copter_params.py against {RECORDING.name}\n\n"
        f"`bench/conformance_mutations.py`: {summary}.\n\n{md}\n")
    (RESULTS / "conformance_mutations.json").write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Start-up cost of the command line (issue 13): what `markercli ...` in a shell loop pays.

Each case runs as a fresh process, alternately with its reference (so load hits both alike),
and the table gives medians over --repeat runs:

- `--help` (the root and some commands') against a bare Typer app with the same command names,
  each taking typed options like ours (Typer builds its pydantic adapters for them): the cost of
  markercli itself is the ratio;
- `gen marker` and `detect IMAGE` against "the work itself": a plain script that imports
  what the work needs (OpenCV, NumPy) and does the same job (draws the marker and writes a PNG;
  reads the photo and runs ArucoDetector.detectMarkers). The difference is markercli's overhead.

    python bench/cli_startup.py [--repeat 9]

Writes bench/results/cli_startup.json and .md.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
PHOTO = ROOT / "tests" / "data" / "detect" / "singlemarkersoriginal.jpg"

BARE_APP = """
from pathlib import Path
from typing import Annotated, Optional
import typer
app = typer.Typer(add_completion=False, rich_markup_mode=None)

def command(inputs: Annotated[list[str], typer.Argument(help="inputs")],
            camera: Annotated[Optional[Path], typer.Option(help="a file")] = None,
            size_m: Annotated[Optional[float], typer.Option(help="a length")] = None,
            name: Annotated[str, typer.Option(help="a name")] = "x",
            json_out: Annotated[bool, typer.Option("--json", help="a flag")] = False,
            count: Annotated[int, typer.Option(min=1, help="a count")] = 1) -> None:
    pass

for name in ("init", "gen", "calibrate", "detect", "geolocate", "sim", "fly", "sweep"):
    app.command(name)(command)
app()
"""
BARE_GEN = """
import sys, cv2
d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)
img = cv2.aruco.generateImageMarker(d, 7, 600)
img = cv2.copyMakeBorder(img, 100, 100, 100, 100, cv2.BORDER_CONSTANT, value=255)
cv2.imwrite(sys.argv[1], img)
"""

BARE_DETECT = """
import sys, cv2
img = cv2.imread(sys.argv[1])
det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250))
corners, ids, _ = det.detectMarkers(img)
print(len(corners))
"""


def _time(cmd: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {p.stderr.strip()[-300:]}")
    return dt


def _pair(ours: list[str], ref: list[str], cwd: Path, repeat: int) -> tuple[float, float]:
    a, b = [], []
    for _ in range(repeat):
        a.append(_time(ours, cwd))
        b.append(_time(ref, cwd))
    return statistics.median(a), statistics.median(b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=9)
    args = ap.parse_args()
    py = sys.executable
    mk = [py, "-c", "from markercli.cli import run; run()"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        for sub in ([], ["detect"], ["fly"], ["gen", "marker"], ["calibrate"]):
            ours, bare = _pair(mk + sub + ["--help"], [py, "-c", BARE_APP] + sub[:1] + ["--help"], cwd, args.repeat)
            rows.append({"case": " ".join(["markercli", *sub, "--help"]), "reference": "bare Typer app",
                         "ours_s": ours, "reference_s": bare})
        k = 0

        def gen_cmd() -> list[str]:
            nonlocal k
            k += 1
            return mk + ["gen", "marker", "--id", "7", "--size-mm", "50", "-o", f"m{k}.png"]

        a, b = [], []
        for i in range(args.repeat):
            a.append(_time(gen_cmd(), cwd))
            b.append(_time([py, "-c", BARE_GEN, f"bare{i}.png"], cwd))
        rows.append({"case": "markercli gen marker -o m.png", "reference": "cv2 draw + imwrite",
                     "ours_s": statistics.median(a), "reference_s": statistics.median(b)})
        ours, bare = _pair(mk + ["detect", str(PHOTO), "--dictionary", "DICT_6X6_250"],
                           [py, "-c", BARE_DETECT, str(PHOTO)], cwd, args.repeat)
        rows.append({"case": "markercli detect photo.jpg", "reference": "cv2 imread + detectMarkers",
                     "ours_s": ours, "reference_s": bare})
    for r in rows:
        r["ratio"] = r["ours_s"] / r["reference_s"]
        r["overhead_s"] = r["ours_s"] - r["reference_s"]
    table = Table(title=f"CLI start-up, median of {args.repeat} fresh processes")
    for col in ("case", "ours s", "reference", "reference s", "ratio", "overhead s"):
        table.add_column(col, justify="left" if col in ("case", "reference") else "right")
    for r in rows:
        table.add_row(r["case"], f"{r['ours_s']:.3f}", r["reference"], f"{r['reference_s']:.3f}",
                      f"{r['ratio']:.2f}x", f"{r['overhead_s']:+.3f}")
    Console().print(table)
    RESULTS.mkdir(parents=True, exist_ok=True)
    meta = {"python": platform.python_version(), "machine": platform.machine(), "repeat": args.repeat,
            "date": time.strftime("%Y-%m-%d")}
    (RESULTS / "cli_startup.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    md = ["| case | markercli s | reference | reference s | ratio | overhead s |", "|---|---|---|---|---|---|"]
    md += [f"| `{r['case']}` | {r['ours_s']:.3f} | {r['reference']} | {r['reference_s']:.3f} | {r['ratio']:.2f}x | "
           f"{r['overhead_s']:+.3f} |" for r in rows]
    (RESULTS / "cli_startup.md").write_text(f"# CLI start-up ({meta['date']}, Python {meta['python']})\n\n"
                                            + "\n".join(md) + "\n")


if __name__ == "__main__":
    main()

"""Start-up cost of the command line (issue 13): what `markercli ...` in a shell loop pays.

Every case runs as a fresh process, in turn with its reference and with the baseline (another
revision of markercli, "today"), so that load from other work hits all three alike; the table gives
medians over --repeat rounds, and the machine's load average before and after.

- `--help` (the root's and some commands') against a bare Typer app with the same command tree
  (init, gen marker|chessboard|charuco, calibrate run|rescale, detect, ...), every command taking six
  typed options as ours do (Typer builds its pydantic adapters for them). Goal: at most 1.5x the bare app.
- `gen marker` and `detect IMAGE` against the work itself, done by a bare script that imports only
  what the work needs:
  - gen: draw marker 7 of DICT_6X6_250 with its quiet zone and label on the page markercli makes
    (175 x 183 mm at 300 dpi), write the PNG with its DPI (Pillow) and the markers YAML beside it;
  - detect: read the photo, ArucoDetector with sub-pixel corners, print ids and corners; with
    --camera/--markers --json also read the camera YAML, pose (IPPE + LM refinement) per marker and
    print a JSON line.
  Goal: at most 0.3 s over the bare script.

Both markercli trees are compiled to bytecode first (``compileall``, as ``pip install`` does): a run with
PYTHONDONTWRITEBYTECODE set (this machine's shells have it) otherwise recompiles every markercli module
on every start, ~0.1 s that no installed copy pays.

    python bench/cli_startup.py [--repeat 9] [--baseline 89e8284 | --baseline none]

The baseline is `git archive REV` of this repository unpacked in a temporary folder and run with the same
Python (PYTHONPATH points at the tree under test). Writes bench/results/cli_startup.json and .md.
"""

from __future__ import annotations

import argparse
import compileall
import json
import os
import platform
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
DATA = ROOT / "tests" / "data" / "detect"
PHOTO = DATA / "singlemarkersoriginal.jpg"
CAMERA = DATA / "camera_tutorial.yaml"
MARKERS = DATA / "markers_single.yaml"
DEFAULT_BASELINE = "89e8284"  # main before issue 13 part 2
HELP_GOAL_RATIO = 1.5
WORK_GOAL_S = 0.3

BARE_APP = """
from pathlib import Path
from typing import Annotated, Optional
import typer

def command(inputs: Annotated[list[str], typer.Argument(help="inputs")],
            camera: Annotated[Optional[Path], typer.Option(help="a file")] = None,
            size_m: Annotated[Optional[float], typer.Option(help="a length")] = None,
            name: Annotated[str, typer.Option(help="a name")] = "x",
            json_out: Annotated[bool, typer.Option("--json", help="a flag")] = False,
            count: Annotated[int, typer.Option(min=1, help="a count")] = 1) -> None:
    "A command."

app = typer.Typer(add_completion=False, rich_markup_mode=None, no_args_is_help=True)
groups = {"gen": ("marker", "chessboard", "charuco"), "calibrate": ("run", "rescale")}
for name in ("init", "gen", "calibrate", "detect", "geolocate", "sim", "fly", "sweep"):
    if name in groups:
        sub = typer.Typer(help="A group.", no_args_is_help=True)
        for leaf in groups[name]:
            sub.command(leaf)(command)
        app.add_typer(sub, name=name)
    else:
        app.command(name)(command)
app()
"""

#: marker 7 of DICT_6X6_250, 140 mm, on the page `markercli gen marker` makes for it (175 x 183 mm:
#: the marker, a quiet zone of one module, the label band), at 300 dpi, PNG with its DPI, and the YAML
BARE_GEN = """
import sys
import cv2, numpy as np, yaml
from PIL import Image
out = sys.argv[1]
ppm = 300 / 25.4
w, h = round(175.0 * ppm), round(183.0 * ppm)
side, q = round(140.0 * ppm), round(17.5 * ppm)
img = np.full((h, w), 255, np.uint8)
d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)
x0 = (w - side) // 2
img[q:q + side, x0:x0 + side] = cv2.aruco.generateImageMarker(d, 7, side)
cv2.putText(img, "DICT_6X6_250, id 7, 140 mm", (w // 4, round(179.0 * ppm)), cv2.FONT_HERSHEY_SIMPLEX, 1.2, 0, 2,
            cv2.LINE_AA)
Image.fromarray(img, mode="L").save(out, format="PNG", dpi=(300.0, 300.0))
with open(out[:-4] + ".yaml", "w") as f:
    f.write("# markers file\\n" + yaml.safe_dump({"dictionary": "DICT_6X6_250", "size_m": 0.14, "target_ids": [7]},
                                               sort_keys=False))
print("wrote", out)
"""

BARE_DETECT = """
import sys
import cv2
img = cv2.imread(sys.argv[1])
params = cv2.aruco.DetectorParameters()
params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250), params)
corners, ids, _ = det.detectMarkers(img)
print(f"{sys.argv[1]}: {len(corners)} markers")
for c, i in zip(corners, ids.ravel()):
    print(f"  id {i}: " + " ".join(f"({u:.1f},{v:.1f})" for u, v in c.reshape(4, 2)))
"""

BARE_DETECT_POSE = """
import json, sys
import cv2, numpy as np, yaml
photo, camera, markers = sys.argv[1:4]
cam = yaml.safe_load(open(camera))
size_m = yaml.safe_load(open(markers))["size_m"]
K = np.array(cam["camera_matrix"]["data"], float).reshape(3, 3)
dist = np.array(cam["distortion_coefficients"]["data"], float)
img = cv2.imread(photo)
params = cv2.aruco.DetectorParameters()
params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250), params)
corners, ids, _ = det.detectMarkers(img)
s = size_m / 2
obj = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], float)
dets = []
for c, i in zip(corners, ids.ravel()):
    c = c.reshape(4, 2).astype(float)
    n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, c, K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    r, t = cv2.solvePnPRefineLM(obj, c, K, dist, rvecs[0].copy(), tvecs[0].copy())
    dets.append({"id": int(i), "corners_px": c.round(3).tolist(), "rvec": r.ravel().round(6).tolist(),
                 "tvec": t.ravel().round(6).tolist(), "distance_m": round(float(np.linalg.norm(t)), 5),
                 "reprojection_error_px": round(float(errs[0][0]), 4)})
print(json.dumps({"source": photo, "frame": 0, "width": img.shape[1], "height": img.shape[0], "detections": dets}))
"""


def _time(cmd: list[str], cwd: Path, env: dict) -> float:
    """Wall seconds of one fresh process (SystemExit if it fails)."""
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {p.stderr.strip()[-300:]}")
    return dt


def _tree_env(tree: Path, cwd: Path) -> dict:
    """The environment that runs the markercli in `tree` from `cwd` (checked: an editable install must not win)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    where = subprocess.run([sys.executable, "-c", "import markercli; print(markercli.__file__)"], env=env, cwd=cwd,
                           capture_output=True, text=True, check=True).stdout.strip()
    if not Path(where).resolve().is_relative_to(tree.resolve()):
        raise SystemExit(f"PYTHONPATH={tree} imports markercli from {where}")
    return env


def _baseline_tree(rev: str, into: Path) -> Path:
    """`git archive rev` of markercli/ and sim/ unpacked in `into`."""
    tar = into / "baseline.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(tar), rev, "markercli", "sim"], check=True)
    tree = into / f"markercli-{rev}"
    with tarfile.open(tar) as tf:
        tf.extractall(tree, filter="data")
    return tree


def _compile(tree: Path) -> None:
    """Bytecode for every module of the tree (what an installed copy has)."""
    for pkg in ("markercli", "sim"):
        if not compileall.compile_dir(tree / pkg, quiet=1):
            raise SystemExit(f"compileall {tree / pkg} failed")


def _cases(py: str) -> list[dict]:
    """The cases: name, the markercli arguments (a function of the run number: gen writes a new file each
    time), the reference command, its label and the goal."""
    def gen_args(k: int) -> list[str]:
        return ["gen", "marker", "--dictionary", "DICT_6X6_250", "--id", "7", "--size-mm", "140", "-o", f"m{k}.png"]

    cases = []
    for sub in ([], ["detect"], ["fly"], ["gen", "marker"], ["calibrate"], ["sweep"]):
        cases.append({"case": " ".join(["markercli", *sub, "--help"]), "args": lambda k, s=sub: [*s, "--help"],
                      "reference": "bare Typer app", "ref": lambda k, s=sub: [py, "-c", BARE_APP, *s, "--help"],
                      "goal": f"<= {HELP_GOAL_RATIO}x"})
    cases.append({"case": "markercli gen marker --id 7 --size-mm 140 -o m.png", "args": gen_args,
                  "reference": "cv2 draw + Pillow PNG (dpi) + YAML", "ref": lambda k: [py, "-c", BARE_GEN,
                                                                                      f"bare{k}.png"],
                  "goal": f"<= +{WORK_GOAL_S} s"})
    cases.append({"case": "markercli detect photo.jpg", "args": lambda k: ["detect", str(PHOTO)],
                  "reference": "cv2 imread + detectMarkers + print",
                  "ref": lambda k: [py, "-c", BARE_DETECT, str(PHOTO)], "goal": f"<= +{WORK_GOAL_S} s"})
    cases.append({"case": "markercli detect photo.jpg --camera --markers --json",
                  "args": lambda k: ["detect", str(PHOTO), "--camera", str(CAMERA), "--markers", str(MARKERS),
                                     "--json"],
                  "reference": "yaml + imread + detectMarkers + pose + JSON",
                  "ref": lambda k: [py, "-c", BARE_DETECT_POSE, str(PHOTO), str(CAMERA), str(MARKERS)],
                  "goal": f"<= +{WORK_GOAL_S} s"})
    return cases


def _typer_floor(py: str, cwd: Path, env: dict, repeat: int) -> dict:
    """What Typer alone costs a command that runs: the bare app running `detect` with its typed options
    against `python -c pass` (medians, in turn)."""
    run = [py, "-c", BARE_APP, "detect", "x", "--camera", "a.yaml", "--size-m", "0.1", "--json"]
    app_s, pass_s = [], []
    for _ in range(repeat):
        app_s.append(_time(run, cwd, env))
        pass_s.append(_time([py, "-c", "pass"], cwd, env))
    return {"bare_typer_run_s": statistics.median(app_s), "python_pass_s": statistics.median(pass_s),
            "typer_s": statistics.median(app_s) - statistics.median(pass_s)}


def _met(row: dict, key: str) -> bool:
    if row["goal"].endswith("x"):
        return row[key] / row["reference_s"] <= HELP_GOAL_RATIO
    return row[key] - row["reference_s"] <= WORK_GOAL_S


def _fmt_vs(row: dict, key: str) -> str:
    if row["goal"].endswith("x"):
        return f"{row[key] / row['reference_s']:.2f}x"
    return f"{row[key] - row['reference_s']:+.3f} s"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=9, help="fresh processes per case and command (median)")
    ap.add_argument("--baseline", default=DEFAULT_BASELINE, help="revision to run beside this tree, or 'none'")
    args = ap.parse_args()
    py = sys.executable
    mk = [py, "-c", "from markercli.cli import run; run()"]
    load_before = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        trees = {"now": ROOT}
        if args.baseline != "none":
            trees["today"] = _baseline_tree(args.baseline, tmp_path)
        for tree in trees.values():
            _compile(tree)
        cwd = tmp_path / "run"
        cwd.mkdir()
        envs = {label: _tree_env(tree, cwd) for label, tree in trees.items()}
        plain_env = dict(os.environ)
        k = 0
        for case in _cases(py):
            times: dict[str, list[float]] = {"reference": [], **{label: [] for label in trees}}
            for _ in range(args.repeat):
                for label in times:  # in turn: load hits each alike
                    k += 1
                    if label == "reference":
                        times[label].append(_time(case["ref"](k), cwd, plain_env))
                    else:
                        times[label].append(_time(mk + case["args"](k), cwd, envs[label]))
            row = {"case": case["case"], "reference": case["reference"], "goal": case["goal"],
                   "reference_s": statistics.median(times["reference"]),
                   "now_s": statistics.median(times["now"]), "now_min_s": min(times["now"])}
            if "today" in times:
                row["today_s"] = statistics.median(times["today"])
            rows.append(row)
            print(f"{row['case']}: {row['now_s']:.3f} s (reference {row['reference_s']:.3f})", file=sys.stderr)
        typer_floor = _typer_floor(py, cwd, plain_env, args.repeat)
    load_after = os.getloadavg()
    for r in rows:
        r["now_vs_reference"] = _fmt_vs(r, "now_s")
        r["now_met"] = _met(r, "now_s")
        if "today_s" in r:
            r["today_vs_reference"] = _fmt_vs(r, "today_s")
            r["today_met"] = _met(r, "today_s")
    meta = {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
            "repeat": args.repeat, "date": time.strftime("%Y-%m-%d %H:%M"), "baseline": args.baseline,
            "load_avg_before": [round(x, 2) for x in load_before], "load_avg_after": [round(x, 2) for x in load_after],
            "bytecode": "compiled (compileall) for both trees", "typer_floor": typer_floor}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "cli_startup.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    md = _markdown(rows, meta)
    (RESULTS / "cli_startup.md").write_text(md)
    print(md)


def _markdown(rows: list[dict], meta: dict) -> str:
    base = meta["baseline"] != "none"
    head = ["case", "reference", "reference s"]
    if base:
        head += [f"today ({meta['baseline']}) s", "today vs ref"]
    head += ["now s", "now vs ref", "goal", "met"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [f"`{r['case']}`", r["reference"], f"{r['reference_s']:.3f}"]
        if base:
            cells += [f"{r['today_s']:.3f}", r["today_vs_reference"]]
        cells += [f"{r['now_s']:.3f}", r["now_vs_reference"], r["goal"], "yes" if r["now_met"] else "**no**"]
        lines.append("| " + " | ".join(cells) + " |")
    floor = meta["typer_floor"]
    load = (f"load average {meta['load_avg_before'][0]:.2f} before, {meta['load_avg_after'][0]:.2f} after "
            f"({meta['cpus']} CPUs)")
    return (f"# CLI start-up ({meta['date']}, Python {meta['python']})\n\n"
            f"Median of {meta['repeat']} fresh processes per command, markercli, its reference and "
            f"{'the baseline ' + meta['baseline'] + ' ' if base else ''}run in turn; {load}. "
            "Both markercli trees compiled to bytecode first (as installed). `python bench/cli_startup.py`.\n\n"
            + "\n".join(lines) + "\n\n"
            f"Of the overhead, Typer itself takes {floor['typer_s']:.3f} s: a bare Typer app running one command "
            f"with six typed options takes {floor['bare_typer_run_s']:.3f} s, `python -c pass` "
            f"{floor['python_pass_s']:.3f} s (its pydantic adapters for the options: pydantic, asyncio and ssl "
            "are imported for them).\n")


if __name__ == "__main__":
    main()

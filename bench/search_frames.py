"""Search frames (no marker in view): the full-resolution search beside the
reduced-scale search (markercli/pyramid.py), and what the reduced one still finds.

Issue 13 part 1. Measured side by side in one run:

- **speed**: rendered search frames (tests/marker_scenes: grass, distorted
  70 deg camera, 4-15 m up, seeded attitudes) with no marker, at 1920x1080,
  1280x720 and 640x480, grey and BGR input. Per frame, every mode in turn
  (so load hits them alike): *today* = ``MarkerDetector.find`` as on main
  (full resolution), *reduced* = the same with ``min_marker_side_px`` 20 /
  40 / 80, and OpenCV's own ArUco3 set for 20 px (minSideLengthCanonicalImg
  10, minMarkerLengthRatioOriginalImg 10 / L: its scale is then 1/2, the
  reduced search's). ArUco dictionary (OpenCV backend) and tag36h11 (the
  AprilTag library); median ms per frame.
- **recall**: every marker the full search finds whose narrowest extent
  (markercli.pyramid.width_px) is at least the guaranteed side, found by
  the reduced search with the same id and corners within 3 px (max corner
  difference reported): on the real photos of ../shared/data (Duckietown
  tag36h11: 26 images; OpenCV's DICT_6X6_250 ArUco photos) and on a rendered
  1080p flight (a 0.4 m marker entering and leaving the view at 6-22 m, plus
  seeded frames with sides from the guarantee to 4x it).

    .venv/bin/python bench/search_frames.py [--quick]

Writes bench/results/search_frames.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from marker_scenes import SceneMarker, distorted_camera, flight_path, marker_planes, render_scene  # noqa: E402

from markercli import pyramid  # noqa: E402
from markercli.config import MarkersConfig  # noqa: E402
from markercli.detect import MarkerDetector  # noqa: E402
from markercli.fileio import atomic_write_text  # noqa: E402
from markercli.pyramid import width_px  # noqa: E402

RESULTS = ROOT / "bench" / "results"
SHARED = ROOT.parent / "shared" / "data"
SIZES = [(1920, 1080), (1280, 720), (640, 480)]
SIDES = (20.0, 40.0)
console = Console(width=160)


def _aruco3_for(side_px: float):
    """OpenCV's ArUco3 set so that its scale is 1/2 for `side_px` markers (a
    detector per image size: the ratio is of the larger side)."""
    made = {}

    def find(img):
        L = max(img.shape[:2])
        if L not in made:
            p = cv2.aruco.DetectorParameters()
            p.useAruco3Detection = True
            p.minSideLengthCanonicalImg = int(side_px / 2)
            p.minMarkerLengthRatioOriginalImg = (side_px / 2) / L
            made[L] = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250), p)
        return made[L].detectMarkers(img)
    return find


def _search_frames(w: int, h: int, n: int) -> list[np.ndarray]:
    cam = distorted_camera(w, h, 70.0)
    rng = np.random.default_rng([w, h])
    return [render_scene([], cam, (0, 0, -rng.uniform(4, 15)), rng.uniform(-8, 8), rng.uniform(-8, 8),
                         rng.uniform(-180, 180), seed=k, noise_sigma=2.0).image for k in range(n)]


def _time_modes(modes: dict, frames: list[np.ndarray], repeats: int) -> dict[str, float]:
    times = {name: [] for name in modes}
    for _ in range(repeats):
        for img in frames:
            for name, f in modes.items():
                t0 = time.perf_counter()
                f(img)
                times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) * 1e3 for name, t in times.items()}


def speed(n_frames: int, repeats: int, progress: Progress) -> list[dict]:
    rows = []
    task = progress.add_task("speed", total=len(SIZES) * 2 * 2)
    for w, h in SIZES:
        bgr = _search_frames(w, h, n_frames)
        for family in ("DICT_6X6_250", "tag36h11"):
            mk = MarkersConfig(dictionary=family)
            modes = {"today": MarkerDetector(mk).find}
            modes.update({f"reduced {s:g} px": MarkerDetector(mk, min_marker_side_px=s).find for s in SIDES})
            if family == "DICT_6X6_250":
                modes["OpenCV ArUco3 (20 px)"] = _aruco3_for(20.0)
            for colour in ("grey", "BGR"):
                frames = bgr if colour == "BGR" else [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in bgr]
                ms = _time_modes(modes, frames, repeats)
                for name, v in ms.items():
                    rows.append({"size": f"{w}x{h}", "family": family, "input": colour, "mode": name, "ms": v,
                                 "speedup": ms["today"] / v})
                progress.advance(task)
    return rows


class _ArUco3:
    """OpenCV's ArUco3 (as in speed) behind MarkerDetector.find's result shape."""

    def __init__(self, side_px: float):
        self._find = _aruco3_for(side_px)

    def find(self, img):
        corners, ids, _ = self._find(img)
        ids = [] if ids is None else ids.ravel().tolist()
        c = np.concatenate(corners).reshape(-1, 4, 2).astype(float) if ids else np.zeros((0, 4, 2))
        return type("F", (), {"ids": ids, "corners": c})()


def _recall(markers: MarkersConfig, images, side_px: float, truth_ids=None, aruco3: bool = False) -> dict:
    full = MarkerDetector(markers)
    red = _ArUco3(side_px) if aruco3 else MarkerDetector(markers, min_marker_side_px=side_px)
    agree, extra = [], 0
    for img in images:
        a, b = full.find(img), red.find(img)
        agree += pyramid.agreement(a, b, side_px)
        ok = set(a.ids) if truth_ids is None else set(truth_ids)
        extra += sum(1 for j in b.ids if j not in ok)
    diff = [d for d in agree if d is not None]
    want_n, found = len(agree), len(diff)
    return {"markers": want_n, "found": found, "wrong_ids": extra, "corner_diff_max_px": max(diff) if diff else 0.0}


def _flight_1080p(n: int) -> list[np.ndarray]:
    cam = distorted_camera(1920, 1080, 70.0)
    markers = [SceneMarker(7, 0.4, 0.0, 0.0, 30.0)]
    planes = marker_planes(markers, "grass", 0)
    out = []
    for k, (p, roll, pitch, yaw) in enumerate(flight_path(n, altitude_m=14.0, speed_mps=3.0, seed=3)):
        p = p.copy()
        p[2] = -(6.0 + 16.0 * k / max(n - 1, 1))  # 6 m to 22 m: sides of about 90 to 25 px
        out.append(render_scene(markers, cam, p, roll, pitch, yaw, planes=planes, seed=k, noise_sigma=2.0).image)
    return out


def _sized_1080p(side_px: float, n: int) -> list[np.ndarray]:
    cam = distorted_camera(1920, 1080, 70.0)
    rng = np.random.default_rng(int(side_px))
    out = []
    for k in range(n):
        alt = 0.4 * cam.fx / rng.uniform(side_px * 0.8, side_px * 4)
        m = SceneMarker(7, 0.4, rng.uniform(-0.35, 0.35) * alt, rng.uniform(-0.6, 0.6) * alt, rng.uniform(-180, 180))
        out.append(render_scene([m], cam, (0, 0, -alt), rng.uniform(-8, 8), rng.uniform(-8, 8),
                                rng.uniform(-30, 30), seed=1000 + k, noise_sigma=2.0).image)
    return out


def fly_missions(seeds: range, progress: Progress) -> dict:
    """Lockstep `fly` missions (bench/approach_accuracy.py's worlds: the simulator's 640x480
    camera, the thesis's 4 m search) whose detector runs today's full search beside fly's
    reduced one on every frame: markers the full search finds that the reduced one misses."""
    from approach_accuracy import scenario

    from markercli import search_scale
    from markercli.cli.sweep import fly_lockstep
    from markercli.config import MissionConfig, VehicleConfig
    from sim.config import WorldConfig

    st = {"missions": 0, "succeeded": 0, "frames": 0, "markers": 0, "found": 0, "wrong_ids": 0,
          "least_width_px": None, "guaranteed_side_px": None}
    made = search_scale.mission_detector

    def beside(markers, camera, vehicle, altitude_m):
        det, full = made(markers, camera, vehicle, altitude_m), MarkerDetector(markers, camera, vehicle)
        reduced = det.find
        st["guaranteed_side_px"] = det.min_marker_side_px

        def find(img):
            a, b = full.find(img), reduced(img)
            st["frames"] += 1
            agree = pyramid.agreement(a, b, 0.0)  # every marker the full search finds
            st["markers"] += len(agree)
            st["found"] += sum(d is not None for d in agree)
            for w in map(width_px, a.corners):
                st["least_width_px"] = w if st["least_width_px"] is None else min(st["least_width_px"], w)
            st["wrong_ids"] += sum(1 for j in b.ids if j not in a.ids)
            return b
        det.find = find
        return det

    task = progress.add_task("fly missions", total=len(seeds))
    search_scale.mission_detector = beside
    try:
        for seed in seeds:
            s = fly_lockstep(WorldConfig.model_validate(scenario(seed)), MissionConfig(), VehicleConfig())
            st["missions"] += 1
            st["succeeded"] += bool(s.get("success"))
            progress.advance(task)
    finally:
        search_scale.mission_detector = made
    return st


def recall(n_flight: int, n_sized: int, progress: Progress) -> list[dict]:
    duck = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((SHARED / "duckietown_apriltag").glob("*.png"))]
    aruco = [cv2.imread(str(SHARED / "opencv_aruco" / n), cv2.IMREAD_GRAYSCALE) for n in
             ("singlemarkersoriginal.jpg", "choriginal.jpg", "chocclusion_original.jpg", "img_00.jpg", "img_01.jpg",
              "img_02.jpg", "img_03.jpg")]
    flight = _flight_1080p(n_flight)
    sets = [("Duckietown photos (tag36h11, real)", "tag36h11", duck, None),
            ("OpenCV ArUco photos (DICT_6X6_250, real)", "DICT_6X6_250", aruco, None),
            ("rendered 1080p flight, 6-22 m", "DICT_6X6_250", flight, {7})]
    rows = []
    task = progress.add_task("recall", total=len(SIDES) * (len(sets) + 1))
    for s in SIDES:
        for name, family, imgs, truth in sets:
            rows.append({"set": name, "side_px": s, **_recall(MarkersConfig(dictionary=family), imgs, s, truth)})
            progress.advance(task)
        sized = _sized_1080p(s, n_sized)
        rows.append({"set": f"rendered 1080p, sides {s:g}-{4 * s:g} px", "side_px": s,
                     **_recall(MarkersConfig(dictionary="DICT_6X6_250"), sized, s, {7})})
        if s == SIDES[0]:
            rows.append({"set": f"rendered 1080p, sides {s:g}-{4 * s:g} px: OpenCV ArUco3 set for {s:g} px",
                         "side_px": s, **_recall(MarkersConfig(dictionary="DICT_6X6_250"), sized, s, {7}, True)})
        progress.advance(task)
    return rows


def _goal(sp: list[dict], rc: list[dict]) -> str:
    pick = {(r["input"], r["mode"]): r for r in sp if r["size"] == "1920x1080" and r["family"] == "DICT_6X6_250"}
    fast = [pick[(c, "reduced 20 px")]["speedup"] for c in ("grey", "BGR")]
    at20 = [r for r in rc if r["side_px"] == 20.0 and "ArUco3" not in r["set"]]
    all_found = all(r["found"] == r["markers"] and r["wrong_ids"] == 0 for r in at20)
    n = sum(r["markers"] for r in at20)
    met = min(fast) >= 3.0 and all_found
    return (f"Goal (issue 13 part 1): frames without a marker >= 3x faster than today's full search at 1080p with every "
            f"marker >= 20 px across still found: {fast[0]:.2f}x (grey) / {fast[1]:.2f}x (BGR), "
            f"{sum(r['found'] for r in at20)}/{n} markers of 20 px or more found: {'met' if met else 'NOT met'}.")


def _fly_line(fm: dict) -> str:
    return (f"`fly` in lockstep, {fm['missions']} missions of bench/approach_accuracy.py (seeds 0-{fm['missions'] - 1}; "
            f"{fm['succeeded']} succeeded), the full search beside fly's reduced one on all {fm['frames']} frames: "
            f"{fm['found']} of the {fm['markers']} markers the full search found were found by the reduced one, "
            f"{fm['wrong_ids']} wrong ids (guaranteed side {fm['guaranteed_side_px']:.1f} px; the narrowest marker "
            f"seen {fm['least_width_px'] or 0:.1f} px).")


def _tables(sp: list[dict], rc: list[dict]) -> list[str]:
    md = ["| size | family | input | " + " | ".join(dict.fromkeys(r["mode"] for r in sp)) + " |"]
    modes = list(dict.fromkeys(r["mode"] for r in sp))
    md.append("|---|---|---|" + "---|" * len(modes))
    for key in dict.fromkeys((r["size"], r["family"], r["input"]) for r in sp):
        by = {r["mode"]: r for r in sp if (r["size"], r["family"], r["input"]) == key}
        cells = [f"{by[m]['ms']:.2f} ms" + ("" if m == "today" else f" ({by[m]['speedup']:.2f}x)") if m in by else "-"
                 for m in modes]
        md.append(f"| {key[0]} | {key[1]} | {key[2]} | " + " | ".join(cells) + " |")
    md += ["", "| set | guaranteed side | markers at least that wide (full search) | found by the reduced search | "
               "wrong ids | corner difference max |", "|---|---|---|---|---|---|"]
    for r in rc:
        md.append(f"| {r['set']} | {r['side_px']:g} px | {r['markers']} | {r['found']} | {r['wrong_ids']} | "
                  f"{r['corner_diff_max_px']:.3f} px |")
    return md


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames and repeats")
    args = ap.parse_args()
    cv2.setNumThreads(1)  # one core, as on a companion computer's detection thread
    n_frames, repeats, n_flight, n_sized, n_fly = (3, 3, 20, 10, 1) if args.quick else (8, 10, 80, 40, 4)
    load0 = os.getloadavg()[0]
    with Progress(console=console) as progress:
        sp = speed(n_frames, repeats, progress)
        rc = recall(n_flight, n_sized, progress)
        fm = fly_missions(range(n_fly), progress)
    load1 = os.getloadavg()[0]
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    head = ["# Search frames (`bench/search_frames.py`)", "",
            f"{when}, OpenCV {cv2.__version__}, one OpenCV thread, 2 shared CPUs (1-minute load {load0:.2f} -> "
            f"{load1:.2f}). Median ms per frame with no marker in view; in brackets the speed-up over today's "
            "full-resolution search, measured on the same frames in the same run. Then recall against the full "
            "search.", ""]
    md = head + _tables(sp, rc) + ["", _fly_line(fm), "", _goal(sp, rc), ""]
    table = Table(title="search frames")
    for col in ("size", "family", "input", "mode", "ms", "speed-up"):
        table.add_column(col)
    for r in sp:
        table.add_row(r["size"], r["family"], r["input"], r["mode"], f"{r['ms']:.2f}", f"{r['speedup']:.2f}x")
    console.print(table)
    for line in _tables(sp, rc)[-len(rc) - 2:]:
        console.print(line, markup=False)
    console.print(_fly_line(fm), markup=False)
    console.print(_goal(sp, rc), markup=False)
    RESULTS.mkdir(parents=True, exist_ok=True)
    meta = {"when": when, "opencv": cv2.__version__, "python": platform.python_version(), "quick": args.quick,
            "load_before": load0, "load_after": load1}
    atomic_write_text(RESULTS / "search_frames.json", json.dumps({"meta": meta, "speed": sp, "recall": rc, "fly": fm},
                                                                 indent=1) + "\n")
    atomic_write_text(RESULTS / "search_frames.md", "\n".join(md))
    console.print(f"wrote {RESULTS / 'search_frames.json'} and .md")


if __name__ == "__main__":
    main()

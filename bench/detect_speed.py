"""Detection speed: markercli's whole detect path against bare OpenCV, and
tracking on a synthetic flight video.

Part 1, overhead. Frames are rendered ground-truth scenes (tests/marker_scenes:
markers on grass, distorted camera, 4 m up) at 640x480, 1280x720 and
1920x1080 with 1 and 10 markers. Per frame we time

- bare: ``cv2.aruco.ArucoDetector.detectMarkers`` (the same DetectorParameters
  markercli uses: sub-pixel corner refinement on), and
- ours: ``MarkerDetector.detect(frame, attitude)`` (ids, corners, the pose of
  every marker, offset, bearing, yaw_to_align) plus reading the offset and
  yaw_to_align of every detection (what the flight loop uses);
- ours + JSON: the same plus ``to_json()`` of every detection (the CLI path,
  which also derives rvec and the thesis's angles).

The two are called alternately on the same frame (so machine load hits both
alike); the ratio is median(ours) / median(bare), "min ratio" the ratio
of the fastest runs (the least load-dependent). "pose only" times the
pose part alone (corners given), a load-insensitive view of the overhead:
pose / bare.

Part 2, tracking. A seeded flight over one 0.5 m marker at 6 m (1280x720,
10 Hz, 200 frames, 0.2 m/s with attitude wobble and slow yaw). Modes: full-frame search every frame; ROI tracking
(search around the last detection, fall back to the full frame, full search
at least every 15 frames); OpenCV's ArUco3 (useAruco3Detection,
minSideLengthCanonicalImg 32, markers down to 3 % of the
image width); both. Recall (truth) = frames with the marker found / frames
with the marker and its quiet zone in view (ArUco itself misses markers within
~10 px of the image border); recall (vs full search) = frames where the mode
finds what the full-frame search finds. (OpenCV 5.1's ArUco3 loses markers here, and its recall
swings with minSideLengthCanonicalImg / minMarkerLengthRatioOriginalImg: a
known sensitivity, see opencv/opencv PR 28645. `detect --track` therefore
uses the ROI search alone.) Recall = frames with the marker found /
frames with the marker fully in view; speed-up = mean time of full search /
mean time of the mode.

The machine is shared (2 cores, other jobs running): figures are noisy.

    /work/venv/bin/python bench/detect_speed.py [--quick]

Writes bench/results/detect_speed.json and .md.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from marker_scenes import SceneMarker, distorted_camera, flight_path, marker_planes, render_scene  # noqa: E402

from markercli.config import MarkersConfig  # noqa: E402
from markercli.detect import MarkerDetector  # noqa: E402

RESULTS = ROOT / "bench" / "results"
console = Console(width=150)
SIZES = [(640, 480), (1280, 720), (1920, 1080)]


def _markers(n: int, rng) -> list[SceneMarker]:
    if n == 1:
        return [SceneMarker(7, 0.4, rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-180, 180))]
    out = []
    for i in range(n):
        row, col = divmod(i, 5)
        out.append(SceneMarker(10 + i, 0.3, (row - 0.5) * 1.3 + rng.uniform(-0.1, 0.1),
                               (col - 2) * 1.05 + rng.uniform(-0.1, 0.1), rng.uniform(-180, 180)))
    return out


def overhead(n_scenes: int, repeats: int, progress: Progress) -> list[dict]:
    rows = []
    task = progress.add_task("overhead", total=len(SIZES) * 2 * n_scenes)
    for w, h in SIZES:
        cam = distorted_camera(w, h, 70.0)
        for n_markers in (1, 10):
            rng = np.random.default_rng([w, n_markers])
            det = MarkerDetector(MarkersConfig(size_m=0.3, sizes_m={7: 0.4}), cam)
            bare = cv2.aruco.ArucoDetector(det.dictionary, det.params)
            t_bare, t_ours, t_json, t_pose, found = [], [], [], [], []
            for _ in range(n_scenes):
                roll, pitch = rng.uniform(-5, 5), rng.uniform(-5, 5)
                scene = render_scene(_markers(n_markers, rng), cam, (0, 0, -4.0), roll, pitch, rng.uniform(-30, 30),
                                     seed=int(rng.integers(1 << 30)), noise_sigma=2.0)
                img, att = scene.image, (scene.roll_rad, scene.pitch_rad)
                found.append(len(det.detect(img, att)))
                corners, ids, _ = bare.detectMarkers(img)
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    bare.detectMarkers(img)
                    t1 = time.perf_counter()
                    for d in det.detect(img, att):
                        d.marker_offset_frd_m, d.yaw_to_align_deg
                    t2 = time.perf_counter()
                    for d in det.detect(img, att):
                        d.to_json()
                    t3 = time.perf_counter()
                    t_bare.append(t1 - t0)
                    t_ours.append(t2 - t1)
                    t_json.append(t3 - t2)
                # the pose part alone: corners given
                given = det.backend.detect(img)
                det.find = lambda _img, f=given: f
                try:
                    for _ in range(repeats):
                        t0 = time.perf_counter()
                        for d in det.detect(img, att):
                            d.marker_offset_frd_m, d.yaw_to_align_deg
                        t_pose.append(time.perf_counter() - t0)
                finally:
                    del det.find
                progress.advance(task)
            mb, mo, mj, mp = (statistics.median(x) * 1e3 for x in (t_bare, t_ours, t_json, t_pose))
            # the fastest of many runs is the least load-dependent estimate of the cost
            nb, no = min(t_bare) * 1e3, min(t_ours) * 1e3
            rows.append({
                "width": w, "height": h, "markers": n_markers, "found_mean": float(np.mean(found)),
                "bare_ms": mb, "ours_ms": mo, "ours_json_ms": mj, "pose_only_ms": mp,
                "ratio": mo / mb, "ratio_json": mj / mb, "pose_overhead": mp / mb,
                "bare_min_ms": nb, "ours_min_ms": no, "ratio_min": no / nb,
                "samples": len(t_bare),
            })
    return rows


def tracking(n_frames: int, progress: Progress) -> list[dict]:
    cam = distorted_camera(1280, 720, 70.0)
    markers = [SceneMarker(7, 0.5, 0.0, 0.0, 30.0)]
    planes = marker_planes(markers, "grass", 0)
    frames = []
    task = progress.add_task("render flight", total=n_frames)
    for p, roll, pitch, yaw in flight_path(n_frames, altitude_m=6.0, speed_mps=0.2, seed=5):
        s = render_scene(markers, cam, p, roll, pitch, yaw, planes=planes, seed=len(frames), noise_sigma=2.0)
        frames.append((s.image, (s.roll_rad, s.pitch_rad), s.truth[7]))
        progress.advance(task)
    modes = {"full search": dict(), "ROI tracking": dict(tracking=True), "ArUco3": dict(aruco3=True),
             "ROI tracking + ArUco3": dict(tracking=True, aruco3=True)}
    dets = {name: MarkerDetector(MarkersConfig(size_m=0.5), cam, **kw) for name, kw in modes.items()}
    times = {name: [] for name in modes}
    hits = {name: 0 for name in modes}
    corner_err = {name: [] for name in modes}
    seen = {name: [] for name in modes}  # per frame: marker found?
    in_view = 0
    task = progress.add_task("tracking modes", total=2 * len(frames))
    for rep in range(2):  # the second pass is the one kept (warm caches)
        for name in modes:
            dets[name].reset_tracking()
            times[name].clear()
            hits[name] = 0
            corner_err[name].clear()
            seen[name].clear()
        in_view = 0
        for img, att, truth in frames:
            in_view += truth.in_view
            # the modes take turns on each frame, so machine load hits them alike
            for name, det in dets.items():
                t0 = time.perf_counter()
                found = det.detect(img, att)
                times[name].append(time.perf_counter() - t0)
                d = [x for x in found if x.id == 7]
                seen[name].append(bool(d))
                if truth.in_view and d:
                    hits[name] += 1
                    corner_err[name].append(float(np.abs(d[0].corners_px - truth.corners_px).max()))
            progress.advance(task)
    rows = []
    full = seen["full search"]
    for name in modes:
        t = times[name]
        both = sum(1 for a, b in zip(full, seen[name]) if a and b)
        rows.append({"mode": name, "mean_ms": float(np.mean(t)) * 1e3, "median_ms": statistics.median(t) * 1e3,
                     "recall": hits[name] / max(in_view, 1), "frames_in_view": in_view, "frames": len(frames),
                     "recall_vs_full": both / max(sum(full), 1), "frames_found_by_full": sum(full),
                     "corner_err_median_px": statistics.median(corner_err[name]) if corner_err[name] else math.nan,
                     "roi_hits": dets[name].stats["roi_hits"] // 2})
    base = rows[0]["mean_ms"]
    for r in rows:
        r["speedup"] = base / r["mean_ms"]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer scenes and repeats (CI smoke run)")
    args = ap.parse_args()
    n_scenes, repeats, n_frames = (2, 8, 60) if args.quick else (4, 25, 200)
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), console=console) as progress:
        over = overhead(n_scenes, repeats, progress)
        track = tracking(n_frames, progress)

    t = Table(title="detect overhead over bare cv2.aruco.ArucoDetector.detectMarkers (median ms per frame)")
    for col in ("size", "markers", "found", "bare", "ours", "ratio", "min ratio", "ours+json", "ratio",
                "pose only", "pose/bare"):
        t.add_column(col, justify="right")
    for r in over:
        t.add_row(f"{r['width']}x{r['height']}", str(r["markers"]), f"{r['found_mean']:.1f}", f"{r['bare_ms']:.2f}",
                  f"{r['ours_ms']:.2f}", f"{r['ratio']:.3f}", f"{r['ratio_min']:.3f}", f"{r['ours_json_ms']:.2f}",
                  f"{r['ratio_json']:.3f}", f"{r['pose_only_ms']:.3f}", f"{100 * r['pose_overhead']:.1f} %")
    console.print(t)
    t2 = Table(title=f"tracking on a synthetic flight (1280x720, {track[0]['frames']} frames, "
                     f"{track[0]['frames_in_view']} with the marker in view)")
    for col in ("mode", "mean ms", "median ms", "speed-up", "recall (truth)", "recall (vs full search)",
                "corner err px", "ROI hits"):
        t2.add_column(col, justify="right")
    for r in track:
        t2.add_row(r["mode"], f"{r['mean_ms']:.2f}", f"{r['median_ms']:.2f}", f"{r['speedup']:.2f}x",
                   f"{100 * r['recall']:.1f} %", f"{100 * r['recall_vs_full']:.1f} %",
                   f"{r['corner_err_median_px']:.2f}", str(r["roi_hits"]))
    console.print(t2)

    RESULTS.mkdir(parents=True, exist_ok=True)
    meta = {"opencv": cv2.__version__, "python": platform.python_version(), "machine": platform.machine(),
            "quick": args.quick, "note": "shared 2-core machine with other jobs running: timings are noisy"}
    (RESULTS / "detect_speed.json").write_text(json.dumps({"meta": meta, "overhead": over, "tracking": track},
                                                          indent=1) + "\n")
    md = ["# detect speed", "", f"OpenCV {cv2.__version__}; {meta['note']}.", "",
          "## Overhead over bare detectMarkers (median ms per frame)", "",
          "| size | markers | found | bare | ours | ratio | min ratio | ours+json | ratio | pose only | pose/bare |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in over:
        md.append(f"| {r['width']}x{r['height']} | {r['markers']} | {r['found_mean']:.1f} | {r['bare_ms']:.2f} | "
                  f"{r['ours_ms']:.2f} | {r['ratio']:.3f} | {r['ratio_min']:.3f} | {r['ours_json_ms']:.2f} | "
                  f"{r['ratio_json']:.3f} | "
                  f"{r['pose_only_ms']:.3f} | {100 * r['pose_overhead']:.1f} % |")
    md += ["", "## Tracking (synthetic flight, 1280x720)", "",
           f"{track[0]['frames']} frames, {track[0]['frames_in_view']} with the marker and its quiet zone in view, "
           f"{track[0]['frames_found_by_full']} found by the full search.", "",
           "| mode | mean ms | median ms | speed-up | recall (truth) | recall (vs full search) | corner err px | ROI hits |",
           "|---|---|---|---|---|---|---|---|"]
    for r in track:
        md.append(f"| {r['mode']} | {r['mean_ms']:.2f} | {r['median_ms']:.2f} | {r['speedup']:.2f}x | "
                  f"{100 * r['recall']:.1f} % | {100 * r['recall_vs_full']:.1f} % | {r['corner_err_median_px']:.2f} | "
                  f"{r['roi_hits']} |")
    (RESULTS / "detect_speed.md").write_text("\n".join(md) + "\n")
    console.print(f"wrote {RESULTS / 'detect_speed.json'} and .md")


if __name__ == "__main__":
    main()

"""Pose and geolocation accuracy of `detect` on rendered ground-truth scenes.

Scenes (tests/marker_scenes): one 0.4 m DICT_6X6_250 marker lying on grass,
seen by a distorted 640x480 camera (70 deg HFOV, barrel distortion) through
the default down-looking mount, with Gaussian pixel noise (sigma 2 grey
levels). Per altitude (1 to 10 m) the seeded samples vary

- the horizontal offset of the marker (up to ~70 % of the half field of view),
- the vehicle attitude: level, or roll/pitch up to +-10 deg, yaw any,
- the marker's yaw (any).

Per altitude: median and 95th percentile of the error of
marker_offset_frd_m relative to the distance, bearing_deg (only where the
marker is at least min(0.5 m, 0.3 x altitude) off the nadir: the bearing of
a point under the vehicle is not defined), yaw_to_align_deg, and the geolocation error in
metres (geolocate_offset with the true attitude, WGS84). "Flipped" counts
detections whose pose is the wrong one of the two IPPE solutions, with the
attitude known (the default) and, for contrast, with the attitude unknown
(flat prior from the body's up axis) and with the lowest-error choice.

    /work/venv/bin/python bench/pose_accuracy.py [--quick]

Writes bench/results/pose_accuracy.json and .md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from marker_scenes import SceneMarker, distorted_camera, render_scene  # noqa: E402

from markercli import frames, geodesy  # noqa: E402
from markercli.config import MarkersConfig  # noqa: E402
from markercli.detect import MarkerDetector, ippe_square  # noqa: E402
from markercli.geolocate import geolocate_offset  # noqa: E402

RESULTS = ROOT / "bench" / "results"
console = Console(width=160)
ALTITUDES = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0]
SIZE_M = 0.4
LAT, LON = -35.363261, 149.165230


def _flipped(det, truth_T_cam_marker, cam) -> bool:
    """True if the chosen pose is the IPPE solution farther from the truth."""
    und = cv2.undistortPoints(det.corners_px.reshape(-1, 1, 2), cam.K, cam.dist).reshape(8).tolist()
    sols = [np.array(R).reshape(3, 3) for R, _, _ in ippe_square(und)]
    z_true = truth_T_cam_marker[:3, 2]
    right = max(sols, key=lambda R: float(R[:, 2] @ z_true))
    wrong = min(sols, key=lambda R: float(R[:, 2] @ z_true))
    chosen = det.R_cam_marker
    return bool(np.abs(chosen - wrong).max() < np.abs(chosen - right).max())


def _stats(x) -> dict:
    x = np.asarray(x, float)
    if x.size == 0:
        return {"median": math.nan, "p95": math.nan, "n": 0}
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "n": int(x.size)}


def run(samples: int, progress: Progress) -> list[dict]:
    cam = distorted_camera(640, 480, 70.0)
    half_h = math.atan(cam.height / 2 / cam.fy)
    mk = MarkersConfig(size_m=SIZE_M)
    det = MarkerDetector(mk, cam)
    det_lowest = MarkerDetector(mk, cam, pose_prior="lowest_error")
    rows = []
    task = progress.add_task("scenes", total=len(ALTITUDES) * samples)
    for alt in ALTITUDES:
        rng = np.random.default_rng([int(alt * 10), 7])
        off_rel, bearing_err, yaw_err, geo_err = [], [], [], []
        flips_known = flips_unknown = flips_lowest = missed = ambiguous = 0
        for k in range(samples):
            level = k % 3 == 0
            roll, pitch = (0.0, 0.0) if level else (rng.uniform(-10, 10), rng.uniform(-10, 10))
            yaw = rng.uniform(-180, 180)
            # marker somewhere in the view (on the ground, through the tilted camera)
            while True:
                r = rng.uniform(0.0, 0.7) * alt * math.tan(half_h)
                a = rng.uniform(-math.pi, math.pi)
                m = SceneMarker(5, SIZE_M, r * math.cos(a), r * math.sin(a), rng.uniform(-180, 180))
                scene = render_scene([m], cam, (0.0, 0.0, -alt), roll, pitch, yaw,
                                     seed=int(rng.integers(1 << 30)), noise_sigma=2.0)
                if scene.truth[5].in_view:
                    break
            truth = scene.truth[5]
            att = (scene.roll_rad, scene.pitch_rad)
            found = [d for d in det.detect(scene.image, att) if d.id == 5]
            progress.advance(task)
            if not found:
                missed += 1
                continue
            d = found[0]
            dist = float(np.linalg.norm(truth.p_body_marker_m))
            flipped = _flipped(d, truth.T_cam_marker, cam)
            flips_known += flipped
            ambiguous += d.ambiguity > 0.5
            d_unknown = det.pose_from_corners(d.corners_px, 5, None)
            flips_unknown += _flipped(d_unknown, truth.T_cam_marker, cam)
            flips_lowest += _flipped(det_lowest.pose_from_corners(d.corners_px, 5, att), truth.T_cam_marker, cam)
            off_rel.append(float(np.linalg.norm(d.marker_offset_frd_m - truth.p_body_marker_m)) / dist)
            if math.hypot(m.north_m, m.east_m) >= min(0.5, 0.3 * alt):
                bearing_err.append(abs(frames.wrap_180(d.bearing_deg - truth.bearing_deg)))
            yaw_err.append(abs(frames.wrap_180(d.yaw_to_align_deg - truth.yaw_to_align_deg)))
            fix = geolocate_offset(d.marker_offset_frd_m, LAT, LON, scene.roll_rad, scene.pitch_rad, scene.yaw_rad)
            lat_t, lon_t = geodesy.offset_ned(LAT, LON, m.north_m, m.east_m)
            geo_err.append(geodesy.inverse(fix.lat_deg, fix.lon_deg, lat_t, lon_t)[0])
        rows.append({
            "altitude_m": alt, "samples": samples, "missed": missed,
            "offset_rel": _stats(off_rel), "bearing_deg": _stats(bearing_err), "yaw_to_align_deg": _stats(yaw_err),
            "geolocation_m": _stats(geo_err), "flipped_attitude_known": flips_known,
            "flipped_attitude_unknown": flips_unknown, "flipped_lowest_error": flips_lowest,
            "ambiguous_gt_0.5": ambiguous,
        })
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples per altitude")
    args = ap.parse_args()
    samples = 12 if args.quick else 60
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), console=console) as progress:
        rows = run(samples, progress)

    t = Table(title=f"pose accuracy: {SIZE_M} m marker, 640x480 distorted camera, noise 2 grey levels "
                    f"({samples} scenes per altitude)")
    for col in ("alt m", "missed", "offset err / dist\nmedian  p95", "bearing deg\nmedian  p95",
                "yaw_to_align deg\nmedian  p95", "geolocation m\nmedian  p95",
                "flipped\natt. known", "flipped\natt. unknown", "flipped\nlowest err", "ambiguity\n> 0.5"):
        t.add_column(col, justify="right")

    def ms(s, fmt):
        return f"{format(s['median'], fmt)}  {format(s['p95'], fmt)}"

    for r in rows:
        t.add_row(f"{r['altitude_m']:.0f}", str(r["missed"]), ms({k: 100 * v for k, v in r["offset_rel"].items() if k != 'n'}, ".2f") + " %",
                  ms(r["bearing_deg"], ".2f"), ms(r["yaw_to_align_deg"], ".2f"), ms(r["geolocation_m"], ".3f"),
                  str(r["flipped_attitude_known"]), str(r["flipped_attitude_unknown"]), str(r["flipped_lowest_error"]),
                  str(r["ambiguous_gt_0.5"]))
    console.print(t)
    total_flips = sum(r["flipped_attitude_known"] for r in rows)
    console.print(f"flipped poses with the attitude known: {total_flips} (must be 0)")

    RESULTS.mkdir(parents=True, exist_ok=True)
    meta = {"marker_size_m": SIZE_M, "camera": "640x480, 70 deg HFOV, dist [-0.12, 0.05, 0.0008, -0.0005, -0.01]",
            "noise_sigma_grey": 2.0, "samples_per_altitude": samples, "opencv": cv2.__version__,
            "flipped_attitude_known_total": total_flips}
    (RESULTS / "pose_accuracy.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    md = ["# pose accuracy", "",
          f"{SIZE_M} m marker on grass; {meta['camera']}; pixel noise sigma 2; {samples} seeded scenes per "
          "altitude (a third level, the rest roll/pitch up to 10 deg; any yaw; marker anywhere in view).", "",
          "| alt m | missed | offset err/dist median | p95 | bearing deg median | p95 | yaw_to_align deg median | p95 "
          "| geolocation m median | p95 | flipped (attitude known) | flipped (unknown) | flipped (lowest error) |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        o, b, y, g = r["offset_rel"], r["bearing_deg"], r["yaw_to_align_deg"], r["geolocation_m"]
        md.append(f"| {r['altitude_m']:.0f} | {r['missed']} | {100 * o['median']:.2f} % | {100 * o['p95']:.2f} % | "
                  f"{b['median']:.2f} | {b['p95']:.2f} | {y['median']:.2f} | {y['p95']:.2f} | {g['median']:.3f} | "
                  f"{g['p95']:.3f} | {r['flipped_attitude_known']} | {r['flipped_attitude_unknown']} | "
                  f"{r['flipped_lowest_error']} |")
    md += ["", f"Flipped poses with the attitude known: **{total_flips}**."]
    (RESULTS / "pose_accuracy.md").write_text("\n".join(md) + "\n")
    console.print(f"wrote {RESULTS / 'pose_accuracy.json'} and .md")


if __name__ == "__main__":
    main()

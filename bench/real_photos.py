"""Detection on real photos, per backend and preset, against the AprilTag library.

Data (../shared/data, see its MANIFEST.md):

- duckietown_apriltag/: real photos of printed tag36h11 tags. ``multiple`` =
  test_image.png and test_image_multiple_01..10.png (many tags, small and
  oblique ones); ``rotation`` = test_image_rotation_-70..70.png (one upright
  tag turned about its vertical axis by the file's angle). K and tag_size
  (0.065 m) from test_info.yaml, zero distortion.
- opencv_aruco/: OpenCV's tutorial photos (DICT_6X6_250) with OpenCV's gold
  corners (expected_gold.json): singlemarkersoriginal.jpg, choriginal.jpg,
  chocclusion_original.jpg.

Reference: the AprilTag library through apriltag-python's own Python class
(``apriltag.apriltag('tag36h11', ...)``), at its defaults (decimate 2) and at
decimate 1 ("best"). Truth for recall = the tags the library finds at
decimate 1 (it finds every tag a person sees in these photos). False ids =
ids not in that set. Corner agreement = distance of each corner to the
library's decimate-1 corners (moved to OpenCV's pixel convention, -0.5 px).

Pose (rotation set): our distance against the library's own
``estimate_tag_pose`` distance (per image, %); the turn of the tag relative
to each detector's own 0-degree pose (angle about the tag's vertical axis,
its sign fitted once per detector) against the file's angle.

Time: ms per image for ``MarkerDetector.detect`` without a camera (ids,
corners, refinement: the detection; median over the images of the fastest
of 11 runs, the least load-dependent figure on a shared machine); "x own":
the median, over images and runs, of its time divided by that of the
backend's own call at the same settings (apriltag-python's detect, or bare
``ArucoDetector.detectMarkers``) run right after it; "pose ms": the median
of what the pose adds per marker (with the camera).

    .venv/bin/python bench/real_photos.py [--quick]

Writes bench/results/real_photos.json and .md.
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
import yaml
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from markercli.config import Camera, MarkersConfig  # noqa: E402
from markercli.detect import MarkerDetector  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
if not DATA.is_dir():
    DATA = Path("/work/shared/data")
DUCK = DATA / "duckietown_apriltag"
ARUCO = DATA / "opencv_aruco"
OUT = ROOT / "bench" / "results"


def _camera(t: dict) -> Camera:
    return Camera(np.array(t["K"], float).reshape(3, 3), np.zeros(5), int(t["width"]), int(t["height"]))


def load_sets():
    info = yaml.safe_load((DUCK / "test_info.yaml").read_text())
    multiple = [(DUCK / info["sample_test"]["file"], _camera(info["sample_test"]))]
    multiple += [(DUCK / f, _camera(info["multiple_tags_test"])) for f in info["multiple_tags_test"]["files"]]
    rot = sorted(((int(f.split("_")[-1].split(".")[0]), DUCK / f) for f in info["rotation_test"]["files"]))
    return multiple, rot, _camera(info["rotation_test"]), float(info["rotation_test"]["tag_size"])


def library(decimate: float):
    import apriltag

    return apriltag.apriltag("tag36h11", decimate=decimate)


def library_corners(det) -> np.ndarray:
    """The library's corners in our order (official TL, TR, BR, BL) and OpenCV's pixel convention."""
    return np.asarray(det["lb-rb-rt-lt"], float)[::-1] - 0.5


def turn_deg(R0: np.ndarray, R: np.ndarray) -> float:
    """Turn of R relative to R0 about the tag's vertical axis (tag frame), degrees."""
    Rr = R0.T @ R
    return math.degrees(math.atan2(Rr[0, 2], Rr[0, 0]))


def _median_ms(fn, img, runs=3) -> float:
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn(img)
        ts.append(time.perf_counter() - t0)
    return 1000 * statistics.median(ts)


def configs():
    """(label, backend, preset, opencv overrides) rows for tag36h11; the last rows
    compare OpenCV's corner refinements (the default is the one that measures best)."""
    rows = [(f"markercli {b} {p}", b, p, {}) for b in ("apriltag", "opencv") for p in ("default", "small", "fast")]
    return rows + [(f"markercli opencv default, corner_refinement {m}", "opencv", "default", {"corner_refinement": m})
                   for m in ("contour", "apriltag", "none")]


def _markers(size_m, overrides) -> MarkersConfig:
    return MarkersConfig(dictionary="tag36h11", size_m=size_m, on_ground=False,
                         detector={"opencv": overrides} if overrides else {})


def own_call(det: MarkerDetector):
    """The backend's own detection at the same settings as `det`."""
    if det.backend_name == "apriltag":
        import apriltag

        p = det.backend.params
        lib = apriltag.apriltag("tag36h11", threads=int(p["nthreads"]), decimate=float(p["quad_decimate"]),
                                blur=float(p["quad_sigma"]), refine_edges=bool(p["refine_edges"]),
                                maxhamming=det.backend.detector.max_hamming)
        return lambda img: lib.detect(img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    bare = cv2.aruco.ArucoDetector(det.backend.aruco_dictionary, det.backend.params)
    return bare.detectMarkers


def bench_multiple(multiple, truth, quick: bool, progress) -> dict:
    rows = {}
    imgs = [(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), cam) for p, cam in multiple]
    n_truth = sum(len(t) for t in truth)
    task = progress.add_task("tag36h11 photos", total=2 + len(configs()))
    for label, dec in (("AprilTag library, defaults (decimate 2)", 2.0), ("AprilTag library, decimate 1", 1.0)):
        lib = library(dec)
        found = false = 0
        errs, ms = [], []
        for (img, _), t in zip(imgs, truth):
            dets = lib.detect(img)
            ms.append(_median_ms(lib.detect, img, 1 if quick else 3))
            for d in dets:
                if d["id"] in t:
                    found += 1
                    errs += np.linalg.norm(library_corners(d) - t[d["id"]], axis=1).tolist()
                else:
                    false += 1
        rows[label] = dict(recall=found / n_truth, found=found, truth=n_truth, false_ids=false,
                           corner_median_px=float(np.median(errs)), corner_max_px=float(np.max(errs)),
                           ms=statistics.median(ms), x_own=None)
        progress.advance(task)
    for label, backend, preset, ov in configs():
        found = false = unrefined = 0
        errs, ours_ms, ratios, pose_ms = [], [], [], []
        for (img, cam), t in zip(imgs, truth):
            det = MarkerDetector(_markers(0.065, ov), cam, backend=backend, preset=preset)
            bare = MarkerDetector(_markers(None, ov), backend=backend, preset=preset)
            own = own_call(det)
            dets = det.detect(img)
            ours_i = []
            for _ in range(1 if quick else 11):  # alternately, so machine load hits all alike
                a, b, c = (_median_ms(f, img, 1) for f in (bare.detect, own, det.detect))
                ours_i.append(a)
                ratios.append(a / b)
                if dets:
                    pose_ms.append((c - a) / len(dets))
            ours_ms.append(min(ours_i))
            for d in dets:
                unrefined += d.refined is False
                if d.id in t:
                    found += 1
                    errs += np.linalg.norm(d.corners_px - t[d.id], axis=1).tolist()
                else:
                    false += 1
        rows[label] = dict(recall=found / n_truth, found=found, truth=n_truth, false_ids=false,
                           unrefined=unrefined,
                           corner_median_px=float(np.median(errs)), corner_max_px=float(np.max(errs)),
                           ms=statistics.median(ours_ms), x_own=statistics.median(ratios),
                           pose_ms_per_marker=statistics.median(pose_ms))
        progress.advance(task)
    return rows


def bench_rotation(rot, cam: Camera, tag_m: float, progress) -> dict:
    """Distance vs the library's pose, turn vs the file's angle, per detector."""
    lib = library(1.0)
    imgs = {a: cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for a, p in rot}
    task = progress.add_task("rotation set", total=1 + len(configs()))
    ref_R, ref_d = {}, {}
    for a, img in imgs.items():
        dets = lib.detect(img)
        if dets:
            pose = lib.estimate_tag_pose(dets[0], tag_m, cam.fx, cam.fy, cam.cx, cam.cy)
            ref_R[a], ref_d[a] = np.asarray(pose["R"]), float(np.linalg.norm(pose["t"]))
    progress.advance(task)
    out = {"AprilTag library (estimate_tag_pose)": _turn_stats(ref_R, ref_d, ref_d, len(imgs))}
    for label, backend, preset, ov in configs():
        det = MarkerDetector(_markers(tag_m, ov), cam, backend=backend, preset=preset)
        R, dist, amb = {}, {}, []
        for a, img in imgs.items():
            ds = [d for d in det.detect(img) if d.has_pose]
            if ds:
                R[a], dist[a] = ds[0].R_cam_marker, ds[0].distance_m
                if ds[0].pose_ambiguous:
                    amb.append(a)
        out[label] = _turn_stats(R, dist, ref_d, len(imgs))
        out[label]["ambiguous_at_deg"] = amb
        progress.advance(task)
    return out


def _turn_stats(R: dict, dist: dict, ref_d: dict, n: int) -> dict:
    if 0 not in R:
        return dict(found=len(R), of=n)
    turns = {a: turn_deg(R[0], Ra) for a, Ra in R.items()}
    sign = 1.0 if sum(a * t for a, t in turns.items()) >= 0 else -1.0
    terr = {a: abs(sign * t - a) for a, t in turns.items()}
    derr = {a: 100 * abs(dist[a] - ref_d[a]) / ref_d[a] for a in dist if a in ref_d}
    return dict(found=len(R), of=n, distance_m_median=statistics.median(dist.values()),
                distance_err_pct_max=max(derr.values()), turn_err_deg_mean=statistics.mean(terr.values()),
                turn_err_deg_max=max(terr.values()), worst_turn_at_deg=max(terr, key=terr.get),
                turn_err_by_angle={int(a): round(e, 2) for a, e in sorted(terr.items())})


def bench_aruco(progress) -> dict:
    gold = json.loads((ARUCO / "expected_gold.json").read_text())
    files = {"singlemarkersoriginal.jpg": "singlemarkersoriginal.jpg", "choriginal.jpg": "choriginal.jpg (== img_01.jpg)",
             "chocclusion_original.jpg": "chocclusion_original.jpg"}
    out = {}
    task = progress.add_task("OpenCV aruco photos", total=3)
    for preset in ("default", "small", "fast"):
        found = false = n = 0
        errs, ms = [], []
        for f, key in files.items():
            img = cv2.imread(str(ARUCO / f))
            truth = {int(k): np.array(v, float).reshape(4, 2) for k, v in gold[key]["markers"].items()}
            n += len(truth)
            det = MarkerDetector(MarkersConfig(dictionary="DICT_6X6_250"), preset=preset)
            ms.append(_median_ms(det.detect, img))
            for d in det.detect(img):
                if d.id in truth:
                    found += 1
                    errs += np.linalg.norm(d.corners_px - truth[d.id], axis=1).tolist()
                else:
                    false += 1
        out[f"markercli opencv {preset}"] = dict(recall=found / n, found=found, truth=n, false_ids=false,
                                                 corner_median_px=float(np.median(errs)),
                                                 corner_max_px=float(np.max(errs)), ms=statistics.median(ms))
        progress.advance(task)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one timing run per image")
    args = ap.parse_args()
    console = Console()
    multiple, rot, rot_cam, tag_m = load_sets()
    ref = library(1.0)
    truth = [{d["id"]: library_corners(d) for d in ref.detect(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE))}
             for p, _ in multiple]
    with Progress(console=console, transient=True) as progress:
        photos = bench_multiple(multiple, truth, args.quick, progress)
        rotation = bench_rotation(rot, rot_cam, tag_m, progress)
        aruco = bench_aruco(progress)
    result = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {platform.python_version()}, "
              f"OpenCV {cv2.__version__}", "tag36h11_photos": photos, "rotation": rotation, "aruco_photos": aruco}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "real_photos.json").write_text(json.dumps(result, indent=1) + "\n")
    md = _markdown(result)
    (OUT / "real_photos.md").write_text(md)
    _print(console, result)


def _fmt(v, f):
    return "-" if v is None else format(v, f)


def _markdown(r: dict) -> str:
    lines = [f"# Real photos ({r['date']}, {r['machine']})", "",
             "## tag36h11 photos (duckietown: 11 images, truth = the AprilTag library's tags at decimate 1)", "",
             "| detector | recall | false ids | unrefined | corner median / max px | ms / image | x own | pose ms / marker |",
             "|---|---|---|---|---|---|---|---|"]
    for k, v in r["tag36h11_photos"].items():
        lines.append(f"| {k} | {v['recall']:.3f} ({v['found']}/{v['truth']}) | {v['false_ids']} | "
                     f"{v.get('unrefined', '-')} | {v['corner_median_px']:.2f} / {v['corner_max_px']:.2f} | "
                     f"{v['ms']:.1f} | {_fmt(v['x_own'], '.2f')} | {_fmt(v.get('pose_ms_per_marker'), '.2f')} |")
    lines += ["", "## Rotation set (15 images, -70..70 deg; distance vs the library's estimate_tag_pose)", "",
              "| detector | found | distance m | distance err max % | turn err mean / max deg (worst at) | ambiguous at |",
              "|---|---|---|---|---|---|"]
    for k, v in r["rotation"].items():
        if "distance_m_median" not in v:
            lines.append(f"| {k} | {v['found']}/{v['of']} | - | - | - | - |")
            continue
        lines.append(f"| {k} | {v['found']}/{v['of']} | {v['distance_m_median']:.4f} | {v['distance_err_pct_max']:.2f} | "
                     f"{v['turn_err_deg_mean']:.2f} / {v['turn_err_deg_max']:.2f} ({v['worst_turn_at_deg']:+d}) | "
                     f"{', '.join(f'{a:+d}' for a in v.get('ambiguous_at_deg', [])) or '-'} |")
    lines += ["", "## OpenCV's ArUco photos (DICT_6X6_250, OpenCV's gold corners)", "",
              "| detector | recall | false ids | corner median / max px | ms / image |", "|---|---|---|---|---|"]
    for k, v in r["aruco_photos"].items():
        lines.append(f"| {k} | {v['recall']:.3f} ({v['found']}/{v['truth']}) | {v['false_ids']} | "
                     f"{v['corner_median_px']:.2f} / {v['corner_max_px']:.2f} | {v['ms']:.1f} |")
    return "\n".join(lines) + "\n"


def _print(console: Console, r: dict) -> None:
    t = Table(title="tag36h11 photos")
    for c in ("detector", "recall", "false", "unrefined", "corner med/max px", "ms", "x own"):
        t.add_column(c)
    for k, v in r["tag36h11_photos"].items():
        t.add_row(k, f"{v['recall']:.3f}", str(v["false_ids"]), str(v.get("unrefined", "-")),
                  f"{v['corner_median_px']:.2f}/{v['corner_max_px']:.2f}", f"{v['ms']:.1f}", _fmt(v["x_own"], ".2f"))
    console.print(t)
    t = Table(title="rotation set")
    for c in ("detector", "found", "dist m", "dist err max %", "turn err mean/max", "ambiguous at"):
        t.add_column(c)
    for k, v in r["rotation"].items():
        if "distance_m_median" in v:
            t.add_row(k, f"{v['found']}/{v['of']}", f"{v['distance_m_median']:.4f}", f"{v['distance_err_pct_max']:.2f}",
                      f"{v['turn_err_deg_mean']:.2f}/{v['turn_err_deg_max']:.2f}",
                      ",".join(map(str, v.get("ambiguous_at_deg", []))))
    console.print(t)
    t = Table(title="OpenCV aruco photos")
    for c in ("detector", "recall", "false", "corner med/max px", "ms"):
        t.add_column(c)
    for k, v in r["aruco_photos"].items():
        t.add_row(k, f"{v['recall']:.3f}", str(v["false_ids"]),
                  f"{v['corner_median_px']:.2f}/{v['corner_max_px']:.2f}", f"{v['ms']:.1f}")
    console.print(t)


if __name__ == "__main__":
    main()

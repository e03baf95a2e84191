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

Corner agreement of a row that runs the same library at the same settings as the truth (markercli's
AprilTag default and small presets: the library at decimate 1) is zero by construction, and is
printed as such, not as a measured agreement.

Time: every row is measured the same way in one run (:func:`time_rows`): on each image, 11 rounds in
which every row runs once, rows in turn; a row's ms per image is the median of its 11 runs, and its
figure the median over the images. For markercli rows that is ``MarkerDetector.detect`` without a
camera (ids, corners, refinement); "x own": the median, over images and runs, of its time divided by
that of the backend's own call at the same settings (apriltag-python's detect, or bare
``ArucoDetector.detectMarkers``) run right after it; "pose ms": the median of what the pose adds per
marker (with the camera).

    .venv/bin/python bench/real_photos.py [--quick] [--readme]

Writes bench/results/real_photos.json and .md; --readme rewrites README.md's table between
``<!-- bench:real_photos -->`` and ``<!-- /bench:real_photos -->`` from the same results.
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
#: timing rounds per image: every row runs once per round, rows in turn
ROUNDS = 11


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


def _ms(fn, img) -> float:
    """One call's time, ms."""
    t0 = time.perf_counter()
    fn(img)
    return 1000 * (time.perf_counter() - t0)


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


def _timers(imgs, quick: bool) -> dict:
    """label -> {"calls": [callable per image ...], ...}: what each row times on each image. The library
    rows time apriltag-python's detect; a markercli row times MarkerDetector.detect without a camera
    ("ms"), the backend's own call at the same settings right after it ("own"), and with the camera
    ("pose")."""
    rows = {}
    for label, dec in (("AprilTag library, defaults (decimate 2)", 2.0), ("AprilTag library, decimate 1", 1.0)):
        lib = library(dec)
        rows[label] = {"ms": [lib.detect] * len(imgs)}
    for label, backend, preset, ov in configs():
        r = rows[label] = {"ms": [], "own": [], "pose": [], "det": []}
        for img, cam in imgs:
            det = MarkerDetector(_markers(0.065, ov), cam, backend=backend, preset=preset)
            r["ms"].append(MarkerDetector(_markers(None, ov), backend=backend, preset=preset).detect)
            r["own"].append(own_call(det))
            r["pose"].append(det.detect)
            r["det"].append(det)
    return rows


def time_rows(imgs, rounds: int) -> dict:
    """label -> {"ms": per-image medians, "ratios": ms / own per run, "pose": pose ms per marker per run}.

    Every row is measured the same way in one run: on each image, `rounds` rounds in which every row's
    calls run once, rows in turn (interleaved, so that machine load hits all alike), and a row's figure
    for the image is the median of its `rounds` runs (issue 23: the library rows were the median of 3,
    markercli's the fastest of 11)."""
    timers = _timers(imgs, rounds <= 1)
    out = {k: {"ms": [], "ratios": [], "pose": []} for k in timers}
    for i, (img, _) in enumerate(imgs):
        n_dets = {k: len(t["det"][i].detect(img)) for k, t in timers.items() if "det" in t}
        runs: dict = {k: [] for k in timers}
        for r in range(rounds):
            order = list(timers)[r % len(timers):] + list(timers)[:r % len(timers)]
            for k in order:
                t = timers[k]
                a = _ms(t["ms"][i], img)
                runs[k].append(a)
                if "own" in t:
                    out[k]["ratios"].append(a / _ms(t["own"][i], img))
                    if n_dets[k]:
                        out[k]["pose"].append((_ms(t["pose"][i], img) - a) / n_dets[k])
        for k in timers:
            out[k]["ms"].append(statistics.median(runs[k]))
    return out


def bench_multiple(multiple, truth, quick: bool, progress) -> dict:
    """Recall, false ids and corners of each row against the truth, and its time (:func:`time_rows`)."""
    rows = {}
    imgs = [(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), cam) for p, cam in multiple]
    n_truth = sum(len(t) for t in truth)
    task = progress.add_task("tag36h11 photos", total=3 + len(configs()))
    times = time_rows(imgs, 1 if quick else ROUNDS)
    progress.advance(task)
    for label, dec in (("AprilTag library, defaults (decimate 2)", 2.0), ("AprilTag library, decimate 1", 1.0)):
        lib = library(dec)
        dets = [[(d["id"], library_corners(d)) for d in lib.detect(img)] for img, _ in imgs]
        rows[label] = _accuracy(dets, truth, n_truth) | dict(ms=statistics.median(times[label]["ms"]), x_own=None)
        progress.advance(task)
    for label, backend, preset, ov in configs():
        dets, unrefined = [], 0
        for img, cam in imgs:
            found = MarkerDetector(_markers(0.065, ov), cam, backend=backend, preset=preset).detect(img)
            unrefined += sum(d.refined is False for d in found)
            dets.append([(d.id, d.corners_px) for d in found])
        t = times[label]
        rows[label] = _accuracy(dets, truth, n_truth) | dict(
            unrefined=unrefined, ms=statistics.median(t["ms"]), x_own=statistics.median(t["ratios"]),
            pose_ms_per_marker=statistics.median(t["pose"]))
        progress.advance(task)
    return rows


def _accuracy(dets: list, truth: list, n_truth: int) -> dict:
    """Recall, false ids and corner distances of per-image [(id, (4, 2) corners)] against the truth."""
    found = false = 0
    errs = []
    for image_dets, t in zip(dets, truth):
        for mid, corners in image_dets:
            if mid in t:
                found += 1
                errs += np.linalg.norm(corners - t[mid], axis=1).tolist()
            else:
                false += 1
    return dict(recall=found / n_truth, found=found, truth=n_truth, false_ids=false,
                corner_median_px=float(np.median(errs)), corner_max_px=float(np.max(errs)))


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
            ms.append(statistics.median(_ms(det.detect, img) for _ in range(ROUNDS)))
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
    ap.add_argument("--readme", action="store_true", help="rewrite README.md's real-photos table from the results")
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
              f"OpenCV {cv2.__version__}", "rounds": 1 if args.quick else ROUNDS, "tag36h11_photos": photos, "rotation": rotation, "aruco_photos": aruco}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "real_photos.json").write_text(json.dumps(result, indent=1) + "\n")
    md = _markdown(result)
    (OUT / "real_photos.md").write_text(md)
    if args.readme:
        update_readme(ROOT / "README.md", readme_table(result))
    _print(console, result)


#: README rows: (results key, the name shown); the first markercli row is the default
README_ROWS = (
    ("AprilTag library, defaults (decimate 2)", "AprilTag library, its defaults (decimate 2)"),
    ("AprilTag library, decimate 1", "AprilTag library, decimate 1"),
    ("markercli apriltag default", "**markercli, auto = apriltag, default**"),
    ("markercli apriltag small", "markercli apriltag small"),
    ("markercli apriltag fast", "markercli apriltag fast"),
    ("markercli opencv default", "markercli opencv default (sub-pixel)"),
    ("markercli opencv small", "markercli opencv small"),
    ("markercli opencv fast", "markercli opencv fast"),
    ("markercli opencv default, corner_refinement contour", "opencv, `corner_refinement: contour`"),
    ("markercli opencv default, corner_refinement apriltag", "opencv, `corner_refinement: apriltag`"),
    ("markercli opencv default, corner_refinement none", "opencv, `corner_refinement: none`"),
)


def _corners(key: str, v: dict, unrefined: bool = True) -> str:
    """A row's corner agreement in words: the truth itself, identical by construction, or measured."""
    if key == "AprilTag library, decimate 1":
        return "the truth"
    if v["corner_max_px"] == 0.0:
        return "identical: the same library and settings as the truth"
    text = f"{v['corner_median_px']:.2f} / {v['corner_max_px']:.2f}"
    if unrefined and key == "markercli opencv default" and v.get("unrefined"):
        text += f" ({v['unrefined']} of {v['found']} unrefined, flagged)"
    return text


def readme_table(r: dict) -> str:
    """README.md's real-photos table, from the results."""
    lines = ["| detector (tag36h11) | recall | false ids | corners vs the truth, median / max px | rotation set: "
             "distance vs library, max | turn error mean / max | ms / image, median of "
             f"{r['rounds']} interleaved runs (x the backend's own) |", "|---|---|---|---|---|---|---|"]
    lib_rot = r["rotation"]["AprilTag library (estimate_tag_pose)"]
    for key, name in README_ROWS:
        v = r["tag36h11_photos"][key]
        rot = r["rotation"].get(key) or (lib_rot if key == "AprilTag library, decimate 1" else None)
        if rot is None or "distance_m_median" not in rot:
            dist = turn = "-"
        elif key == "AprilTag library, decimate 1":
            dist, turn = f"reference ({rot['distance_m_median']:.3f} m)", \
                f"{rot['turn_err_deg_mean']:.2f} / {rot['turn_err_deg_max']:.2f} deg"
        else:
            dist, turn = f"{rot['distance_err_pct_max']:.2f} %", \
                f"{rot['turn_err_deg_mean']:.2f} / {rot['turn_err_deg_max']:.2f} deg"
        ms = f"{v['ms']:.3g}" + (f" ({v['x_own']:.2f}x)" if v["x_own"] is not None else "")
        cells = [name, f"{v['recall']:.3f}", str(v["false_ids"]), _corners(key, v), dist, turn, ms]
        if name.startswith("**"):
            cells = [cells[0]] + [f"**{c}**" for c in cells[1:]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def update_readme(readme: Path, table: str) -> None:
    """Replace the table between the bench:real_photos markers of `readme`."""
    text = readme.read_text(encoding="utf-8")
    start, end = "<!-- bench:real_photos -->\n", "<!-- /bench:real_photos -->"
    i, j = text.index(start) + len(start), text.index(end)
    readme.write_text(text[:i] + table + text[j:], encoding="utf-8")


def _fmt(v, f):
    return "-" if v is None else format(v, f)


def _markdown(r: dict) -> str:
    lines = [f"# Real photos ({r['date']}, {r['machine']})", "",
             "## tag36h11 photos (duckietown: 11 images, truth = the AprilTag library's tags at decimate 1)", "",
             "| detector | recall | false ids | unrefined | corner median / max px | ms / image | x own | pose ms / marker |",
             "|---|---|---|---|---|---|---|---|"]
    for k, v in r["tag36h11_photos"].items():
        lines.append(f"| {k} | {v['recall']:.3f} ({v['found']}/{v['truth']}) | {v['false_ids']} | "
                     f"{v.get('unrefined', '-')} | {_corners(k, v, unrefined=False)} | "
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

"""Calibration accuracy: recovered vs true intrinsics over seeds and view counts.

Synthetic views (tests/calib_synth.py: a 9x6 chessboard rendered by a known
distorted 640x480 camera from random poses, blur 0.6 px, noise 2 grey levels)
are detected and calibrated with markercli.calibrate exactly as the CLI does.
For each view count (5, 10, 20, 40) and seed it records the errors of fx, fy
(%), cx, cy (px), k1, the RMS, and the time of the solve alone (outlier
rejection included). The real-photo checks (OpenCV's own photos and reference
calibrations) are added at the end.

    /work/venv/bin/python bench/calibration_accuracy.py [--seeds 5] [--counts 5,10,20,40]

Writes bench/results/calibration_accuracy.json and .md.
"""

from __future__ import annotations

import argparse
import json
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

import calib_synth  # noqa: E402

from markercli import calibrate as cal  # noqa: E402
from markercli.config import CharucoTarget, ChessboardTarget, load_camera  # noqa: E402

CHESS = ChessboardTarget(kind="chessboard", cols=9, rows=6, square_size_m=0.025)
DATA = ROOT / "tests" / "data" / "calibrate"


def synthetic_case(n_views: int, seed: int, corrupted: int = 0) -> dict:
    """One solve; `corrupted` > 0 adds that many bad views (alternately bent images and other-camera photos)."""
    true = calib_synth.true_camera()
    synth = calib_synth.synthetic_views(n_views, seed=seed)
    det = cal.Detector(CHESS)
    images = [v.image for v in synth]
    names = [f"v{i}" for i in range(n_views)]
    for k in range(corrupted):
        if k % 2 == 0:
            images.append(calib_synth.corrupt_warp(synth[k], seed=seed + k, amplitude_px=4.0))
        else:
            images.append(calib_synth.other_camera_view(seed=seed + 100 + k).image)
        names.append(f"bad{k}")
    t0 = time.perf_counter()
    views = []
    for name, img in zip(names, images):
        found = det.detect(img)
        if not isinstance(found, str):
            views.append(cal.View(name, *found))
    t_detect = time.perf_counter() - t0
    t0 = time.perf_counter()
    sol = cal.solve(views, (true.width, true.height), min_views=min(5, n_views))
    t_solve = time.perf_counter() - t0
    c = sol.camera
    dropped = sorted(v.source for v, _e, _w in sol.outliers)
    return {
        "views": n_views, "corrupted": corrupted, "seed": seed, "detected": len(views), "used": len(sol.views),
        "corrupted_all_dropped": all(f"bad{k}" in dropped for k in range(corrupted)),
        "good_views_dropped": sum(not d.startswith("bad") for d in dropped),
        "fx_err_pct": 100 * (c.fx - true.fx) / true.fx, "fy_err_pct": 100 * (c.fy - true.fy) / true.fy,
        "cx_err_px": c.cx - true.cx, "cy_err_px": c.cy - true.cy, "k1_err": float(c.dist[0] - true.dist[0]),
        "std_fx_px": float(sol.std_intrinsics[0]), "rms_px": sol.rms_px,
        "detect_s": t_detect, "solve_s": t_solve,
    }


def real_cases() -> list[dict]:
    rows = []
    t0 = time.perf_counter()
    run = cal.calibrate(sorted(DATA.glob("left*.jpg")), CHESS)
    dt = time.perf_counter() - t0
    ref = {"fx": 536.07, "fy": 536.02, "cx": 342.37, "cy": 235.54}  # MANIFEST: OpenCV 5.1, default flags
    c = run.camera
    rows.append({"set": "OpenCV left01..14 chessboard (13 views)", "reference": "OpenCV 5.1 default flags",
                 **{f"{k}_err_pct": 100 * (getattr(c, k) - v) / v for k, v in ref.items()},
                 "rms_px": run.solution.rms_px, "total_s": dt})
    tgt = CharucoTarget(kind="charuco", squares_x=5, squares_y=7, square_size_m=0.04, marker_size_m=0.02,
                        dictionary="DICT_6X6_250")
    t0 = time.perf_counter()
    run = cal.calibrate(sorted(DATA.glob("img_0*.jpg")), tgt, cal.CalibrateOptions(min_views=4))
    dt = time.perf_counter() - t0
    r = load_camera(DATA / "tutorial_camera_charuco.yml")
    c = run.camera
    rows.append({"set": "OpenCV ChArUco img_00..03 (4 views)", "reference": "tutorial_camera_charuco.yml",
                 **{f"{k}_err_pct": 100 * (getattr(c, k) - getattr(r, k)) / getattr(r, k)
                    for k in ("fx", "fy", "cx", "cy")},
                 "rms_px": run.solution.rms_px, "total_s": dt})
    return rows


def summarise(cases: list[dict]) -> list[dict]:
    out = []
    for n, bad in sorted({(c["views"], c["corrupted"]) for c in cases}):
        cs = [c for c in cases if c["views"] == n and c["corrupted"] == bad]

        def worst(key):
            return max(abs(c[key]) for c in cs)

        out.append({
            "views": n, "corrupted": bad, "seeds": len(cs),
            "corrupted_all_dropped": all(c["corrupted_all_dropped"] for c in cs),
            "good_views_dropped": sum(c["good_views_dropped"] for c in cs),
            "max_abs_fx_err_pct": worst("fx_err_pct"), "max_abs_fy_err_pct": worst("fy_err_pct"),
            "max_abs_cx_err_px": worst("cx_err_px"), "max_abs_cy_err_px": worst("cy_err_px"),
            "max_abs_k1_err": worst("k1_err"), "median_rms_px": statistics.median(c["rms_px"] for c in cs),
            "median_solve_s": statistics.median(c["solve_s"] for c in cs),
            "meets_issue_targets": all(abs(c["fx_err_pct"]) < 0.5 and abs(c["fy_err_pct"]) < 0.5
                                       and abs(c["cx_err_px"]) < 2 and abs(c["cy_err_px"]) < 2
                                       and abs(c["k1_err"]) < 0.02 for c in cs),
        })
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--counts", default="5,10,20,40")
    args = ap.parse_args()
    counts = [int(x) for x in args.counts.split(",")]
    console = Console() if sys.stdout.isatty() else Console(width=140)
    cases = []
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("synthetic calibrations", total=(len(counts) + 1) * args.seeds)
        for n, bad in [(n, 0) for n in counts] + [(20, 2)]:
            for seed in range(args.seeds):
                cases.append(synthetic_case(n, 1000 + seed, bad))
                progress.advance(task)
    real = real_cases()
    summary = summarise(cases)
    true = calib_synth.true_camera()

    t = Table(title=f"synthetic: recovered - true (fx {true.fx}, fy {true.fy}, cx {true.cx}, cy {true.cy}, "
              f"k1 {true.dist[0]}), worst over {args.seeds} seeds")
    for col in ("views", "+bad", "bad dropped", "|fx| %", "|fy| %", "|cx| px", "|cy| px", "|k1|", "median RMS px", "median solve s",
                "issue targets"):
        t.add_column(col, justify="right")
    for s in summary:
        t.add_row(str(s["views"]), str(s["corrupted"]),
                  ("all" if s["corrupted_all_dropped"] else "NOT all") if s["corrupted"] else "-",
                  f"{s['max_abs_fx_err_pct']:.3f}", f"{s['max_abs_fy_err_pct']:.3f}",
                  f"{s['max_abs_cx_err_px']:.2f}", f"{s['max_abs_cy_err_px']:.2f}", f"{s['max_abs_k1_err']:.4f}",
                  f"{s['median_rms_px']:.3f}", f"{s['median_solve_s']:.3f}", "met" if s["meets_issue_targets"] else "NOT met")
    console.print(t)
    t2 = Table(title="real photos vs OpenCV's reference calibrations")
    for col in ("set", "reference", "fx %", "fy %", "cx %", "cy %", "RMS px", "total s"):
        t2.add_column(col)
    for r in real:
        t2.add_row(r["set"], r["reference"], *(f"{r[k]:+.2f}" for k in ("fx_err_pct", "fy_err_pct", "cx_err_pct",
                                                                       "cy_err_pct")),
                   f"{r['rms_px']:.3f}", f"{r['total_s']:.2f}")
    console.print(t2)

    res = ROOT / "bench" / "results"
    res.mkdir(parents=True, exist_ok=True)
    meta = {"opencv": cv2.__version__, "numpy": np.__version__, "python": platform.python_version(),
            "machine": platform.machine(), "note": "solve times measured on a shared 2-core machine: noisy",
            "true_camera": {"K": true.K.tolist(), "dist": true.dist.tolist(), "size": [true.width, true.height]}}
    (res / "calibration_accuracy.json").write_text(json.dumps(
        {"meta": meta, "summary": summary, "cases": cases, "real": real}, indent=1))
    md = ["# Calibration accuracy (`bench/calibration_accuracy.py`)", "",
          f"OpenCV {cv2.__version__}. Synthetic camera 640x480, fx {true.fx}, fy {true.fy}, cx {true.cx}, "
          f"cy {true.cy}, dist {true.dist.tolist()}; 9x6 chessboard, random poses, blur 0.6 px, noise 2 grey levels. "
          f"Worst absolute error over {args.seeds} seeds. Solve times are noisy (shared 2-core machine).", "",
          "| views | + corrupted | corrupted dropped | good dropped | fx % | fy % | cx px | cy px | k1 | median RMS px "
          "| median solve s | issue targets |",
          "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for s in summary:
        dropped = ("all" if s["corrupted_all_dropped"] else "NOT all") if s["corrupted"] else "-"
        md.append(f"| {s['views']} | {s['corrupted']} | {dropped} | {s['good_views_dropped']} | "
                  f"{s['max_abs_fx_err_pct']:.3f} | {s['max_abs_fy_err_pct']:.3f} | "
                  f"{s['max_abs_cx_err_px']:.2f} | {s['max_abs_cy_err_px']:.2f} | {s['max_abs_k1_err']:.4f} | "
                  f"{s['median_rms_px']:.3f} | {s['median_solve_s']:.3f} | "
                  f"{'met' if s['meets_issue_targets'] else 'NOT met'} |")
    md += ["", "Issue targets (20 views, also with 2 corrupted views added: one image bent by a smooth 4 px "
           "displacement field, one photo from another camera): fx, fy within 0.5 %, cx, cy within 2 px, "
           "k1 within 0.02.", "",
           "## Real photos", "", "| set | reference | fx % | fy % | cx % | cy % | RMS px |", "|---|---|---:|---:|---:|---:|---:|"]
    for r in real:
        md.append(f"| {r['set']} | {r['reference']} | {r['fx_err_pct']:+.2f} | {r['fy_err_pct']:+.2f} | "
                  f"{r['cx_err_pct']:+.2f} | {r['cy_err_pct']:+.2f} | {r['rms_px']:.3f} |")
    (res / "calibration_accuracy.md").write_text("\n".join(md) + "\n")
    console.print(f"wrote {res / 'calibration_accuracy.json'} and .md")


if __name__ == "__main__":
    main()

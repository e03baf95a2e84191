"""The calibration report picture (``markercli calibrate --report report.png``).

One PNG a person can judge at a glance:

1. corner coverage: every used corner over the image rectangle, the union
   of the views' outlines, and a grid of corner counts (empty cells are where
   the distortion model is extrapolated);
2. per-view reprojection RMS as bars (used views, and the outliers that were
   dropped, with the rejection limit);
3. the distortion field: arrows from the ideal pinhole position of a pixel
   to where the lens puts it, over a map of the displacement magnitude.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Patch, Polygon  # noqa: E402
import cv2  # noqa: E402
import numpy as np  # noqa: E402

from markercli.calibrate import CalibrationRun, distortion_field  # noqa: E402
from markercli.fileio import atomic_path  # noqa: E402


def _short(source: str) -> str:
    name = Path(source.split("#")[0]).name
    return name + ("#" + source.split("#")[1].replace("frame", "") if "#" in source else "")


def _coverage_panel(ax, run: CalibrationRun) -> list[np.ndarray]:
    """Every used corner, each view's outline and the grid of corner counts; returns the outlines (N_i, 2)."""
    sol = run.solution
    w, h = run.image_size
    cells = run.coverage.cells
    gy, gx = cells.shape
    ax.imshow(cells > 0, extent=(0, w, h, 0), cmap="Greens", vmin=0, vmax=3, alpha=0.6, interpolation="nearest")
    cmap = plt.get_cmap("tab20")
    hulls = []
    for i, v in enumerate(sol.views):
        p = v.image_points
        hull = cv2.convexHull(p.reshape(-1, 1, 2).astype(np.float32)).reshape(-1, 2)
        hulls.append(hull)
        ax.add_patch(Polygon(hull, closed=True, fill=False, ec=cmap(i % 20), lw=0.6, alpha=0.7))
        ax.plot(p[:, 0], p[:, 1], ".", ms=2.5, color=cmap(i % 20))
    for v, _e, _w in sol.outliers:
        ax.plot(v.image_points[:, 0], v.image_points[:, 1], "x", ms=3, color="C3", alpha=0.6)
    for x in np.linspace(0, w, gx + 1):
        ax.axvline(x, color="0.8", lw=0.5)
    for y in np.linspace(0, h, gy + 1):
        ax.axhline(y, color="0.8", lw=0.5)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_aspect("equal")
    cov = run.coverage
    ax.set_title(f"corner coverage: {cov.area_fraction:.0%} of the area, {cov.cell_fraction:.0%} of cells",
                 color="C3" if cov.warnings else "black")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    return hulls


def _error_panel(ax, run: CalibrationRun) -> None:
    """Per-view reprojection RMS as bars: used views, and the outliers that were dropped."""
    sol = run.solution
    labels = [_short(v.source) for v in sol.views]
    errs = list(sol.per_view_rms_px)
    colours = ["C0"] * len(errs)
    for v, e, _why in sol.outliers:
        labels.append(_short(v.source))
        errs.append(e)
        colours.append("C3")
    x = np.arange(len(errs))
    ax.bar(x, errs, color=colours)
    med = float(np.median(sol.per_view_rms_px))
    ax.axhline(sol.rms_px, color="k", lw=1, label=f"overall RMS {sol.rms_px:.3f} px")
    ax.axhline(med, color="C2", lw=1, ls="--", label=f"median {med:.3f} px")
    handles, _ = ax.get_legend_handles_labels()
    if sol.outliers:
        handles.append(Patch(color="C3", label="dropped as outlier"))
    ax.set_xticks(x)
    ax.set_xticklabels(labels, rotation=70, fontsize=7 if len(x) < 30 else 5, ha="right")
    ax.set_ylabel("reprojection RMS [px]")
    ax.set_title(f"per-view error ({len(sol.views)} used, {len(sol.outliers)} outliers)")
    ax.legend(handles=handles, fontsize=8, loc="best")
    if errs and max(errs) > 8 * max(med, 1e-9):
        ax.set_yscale("log")


def _distortion_panel(fig, ax, run: CalibrationRun, hulls: list[np.ndarray]) -> None:
    """Arrows from a pixel's ideal pinhole position to where the lens puts it, over its magnitude;
    red dashes around the area the views covered (outside it the model is extrapolated)."""
    cam = run.solution.camera
    w, h = run.image_size
    step = max(8, int(max(w, h) / 24))
    u, v, du, dv = distortion_field(cam, step)
    mag = np.hypot(du, dv)
    im = ax.imshow(mag, extent=(0, w, h, 0), cmap="viridis", interpolation="bilinear")
    gain = 0.9 * step / max(float(mag.max()), 1e-9)  # longest arrow = 0.9 grid steps
    ax.quiver(u, v, du, dv, color="white", angles="xy", scale_units="xy", scale=1.0 / gain, width=0.004)
    ax.plot([cam.cx], [cam.cy], "r+", ms=12, mew=2)
    mask = np.zeros((h, w), np.uint8)
    for hull in hulls:
        cv2.fillConvexPoly(mask, np.round(hull).astype(np.int32), 1)
    if mask.any():
        ax.contour(np.arange(w), np.arange(h), mask, levels=[0.5], colors="red", linewidths=1.0, linestyles="--")
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_aspect("equal")
    fig.colorbar(im, ax=ax, shrink=0.8, label="distortion [px]")
    d = ", ".join(f"{c:.3g}" for c in cam.dist)
    ax.set_title(f"distortion field: max {mag.max():.1f} px, arrows x{gain:.2g}\n"
                 f"red dashes: area the views covered\n[{d}]", fontsize=9)


def write_report(run: CalibrationRun, path: str | Path, dpi: int = 110) -> Path:
    """Draw the report of a calibration run into a PNG at `path` (atomically)."""
    sol, cam = run.solution, run.solution.camera
    notes = [f"warning: {t}" for t in run.warnings]
    fig = plt.figure(figsize=(15, 5.6 + 0.25 * len(notes)), constrained_layout=True)
    gs = fig.add_gridspec(2, 3, width_ratios=[1.0, 1.15, 1.0], height_ratios=[1.0, 0.02 + 0.05 * len(notes)])
    note_ax = fig.add_subplot(gs[1, :])
    note_ax.axis("off")
    note_ax.text(0.0, 1.0, "\n".join(notes) if notes else "coverage: corners reach every image edge",
                 va="top", ha="left", fontsize=9, color="C3" if notes else "C2", transform=note_ax.transAxes)
    hulls = _coverage_panel(fig.add_subplot(gs[0, 0]), run)
    _error_panel(fig.add_subplot(gs[0, 1]), run)
    _distortion_panel(fig, fig.add_subplot(gs[0, 2]), run, hulls)
    fig.suptitle(f"{run.image_size[0]}x{run.image_size[1]}  fx {cam.fx:.1f}  fy {cam.fy:.1f}  "
                 f"cx {cam.cx:.1f}  cy {cam.cy:.1f}  RMS {sol.rms_px:.3f} px  ({sol.model})")
    out = Path(path)
    try:
        with atomic_path(out) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return out

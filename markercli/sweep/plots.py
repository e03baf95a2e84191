"""A study's pictures (matplotlib, no display): outcome against each varied parameter, error CDF, marker map.

- ``vs_<path>.png``: success rate (top) and horizontal-error p50 / p90 of the
  successful runs (bottom) against one varied parameter: its values when it
  has at most 8 distinct ones, else 8 quantile bins.
- ``error_cdf.png``: CDF of the horizontal and absolute yaw errors (successful runs).
- ``marker_map.png``: each run's marker (north, east of home) coloured by outcome.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

MAX_LEVELS = 8
COLOURS = {"success": "tab:green", "failed": "tab:red", "crashed": "tab:gray"}


def picture_names(varied: list[str]) -> list[str]:
    return [f"vs_{p}.png" for p in varied] + ["error_cdf.png", "marker_map.png"]


def _save(fig: Figure, out, name: str) -> Path:
    """Write the figure as `name` through `out` (a results.OutputDir: the output rule, atomic)."""
    with out.writing(name) as tmp:
        fig.savefig(tmp, dpi=110)
    return out.path(name)


def _groups(values: list) -> tuple[list[str], list[np.ndarray]]:
    """(labels, masks): one group per distinct value, or quantile bins of a numeric parameter."""
    distinct = sorted({repr(v) for v in values}) if not _numeric(values) else sorted(set(values))
    if len(distinct) <= MAX_LEVELS:
        keys = [repr(v) for v in values] if not _numeric(values) else values
        labels = [str(d) for d in distinct]
        return labels, [np.array([k == d for k in keys]) for d in distinct]
    x = np.asarray(values, dtype=float)
    edges = np.unique(np.quantile(x, np.linspace(0, 1, MAX_LEVELS + 1)))
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    labels = [f"{(edges[i] + edges[i + 1]) / 2:.3g}" for i in range(len(edges) - 1)]
    return labels, [idx == i for i in range(len(edges) - 1)]


def _numeric(values: list) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def plot_vs(rows: list[dict], path_name: str) -> Figure:
    labels, masks = _groups([r.get(path_name) for r in rows])
    ok = np.array([bool(r.get("success")) for r in rows])
    err = np.array([r["horizontal_error_m"] if r.get("success") and r.get("horizontal_error_m") is not None
                    else np.nan for r in rows], dtype=float)
    x = np.arange(len(labels))
    fig = Figure(figsize=(7, 5.5))
    a1, a2 = fig.subplots(2, 1, sharex=True)
    rate = [ok[m].mean() if m.any() else np.nan for m in masks]
    a1.bar(x, rate, color="tab:green")
    for xi, m in zip(x, masks):
        a1.text(xi, 0.02, f"n={int(m.sum())}", ha="center", fontsize=8)
    a1.set_ylim(0, 1.05)
    a1.set_ylabel("success rate")
    a1.set_title(f"outcome against {path_name}")
    for q, style in ((50, "o-"), (90, "s--")):
        ys = [np.nanpercentile(err[m], q) if np.isfinite(err[m]).any() else np.nan for m in masks]
        a2.plot(x, ys, style, label=f"p{q}")
    a2.set_ylabel("horizontal error (m), successes")
    a2.set_xticks(x, labels, rotation=30 if len(labels) > 4 else 0)
    a2.set_xlabel(path_name)
    a2.legend()
    a2.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_cdf(rows: list[dict]) -> Figure:
    fig = Figure(figsize=(9, 3.8))
    axes = fig.subplots(1, 2)
    for ax, key, unit, f in ((axes[0], "horizontal_error_m", "horizontal error (m)", float),
                             (axes[1], "yaw_error_deg", "|yaw error| (deg)", lambda v: abs(float(v)))):
        xs = np.sort([f(r[key]) for r in rows if r.get("success") and r.get(key) is not None])
        if xs.size:
            ax.step(xs, np.arange(1, xs.size + 1) / xs.size, where="post")
        ax.set_xlabel(unit)
        ax.set_ylabel("fraction of successful runs")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    ok = sum(1 for r in rows if r.get("success"))
    fig.suptitle(f"error CDF ({ok} of {len(rows)} runs succeeded)")
    fig.tight_layout()
    return fig


def plot_map(rows: list[dict]) -> Figure:
    fig = Figure(figsize=(6, 6))
    ax = fig.subplots()
    for name, colour in COLOURS.items():
        pick = [r for r in rows if r.get("marker_north_m") is not None and _outcome(r) == name]
        if pick:
            ax.scatter([r["marker_east_m"] for r in pick], [r["marker_north_m"] for r in pick], s=22,
                       c=colour, label=f"{name} ({len(pick)})", alpha=0.8, edgecolors="none")
    ax.plot([0], [0], "k^", label="home")
    ax.set_xlabel("east of home (m)")
    ax.set_ylabel("north of home (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("marker positions by outcome")
    fig.tight_layout()
    return fig


def _outcome(r: dict) -> str:
    if r.get("error"):
        return "crashed"
    return "success" if r.get("success") else "failed"


def write_pictures(rows: list[dict], varied: list[str], out) -> list[Path]:
    """Every picture of the study through `out` (a results.OutputDir); their paths (none without rows)."""
    if not rows:
        return []
    paths = [_save(plot_vs(rows, p), out, f"vs_{p}.png") for p in varied]
    paths.append(_save(plot_cdf(rows), out, "error_cdf.png"))
    paths.append(_save(plot_map(rows), out, "marker_map.png"))
    return paths

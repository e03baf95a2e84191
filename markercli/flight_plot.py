"""flight.png: one fly run as a picture (thesis Fig. 5.1, plus altitude over time).

Left: the map, east (x) and north (y) in metres from home: the planned mission
(black line, red WP labels), home, the path from telemetry (orange dots), the
simulator's true path (teal line, simulator only), marker geolocations (blue x),
the marker's estimated (purple triangle) and true (green star) position.
Right: height above home over vehicle time, from telemetry (and the simulator's
truth), with the mission's states marked where they begin.
The title says the outcome and the last state's reason, so an aborted flight
tells why.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from markercli.fileio import atomic_path

_STATE_COLOURS = ("#e8e8e8", "#dbe9f6")  # alternate bands for the states in the altitude panel


def _plot_map(ax, plan_ne: np.ndarray, telemetry: list[dict], detections: list[dict],
              estimate_ne: tuple[float, float] | None, truth_ne: list[tuple[float, float]]) -> None:
    if len(plan_ne):
        ax.plot(plan_ne[:, 1], plan_ne[:, 0], "-", color="black", lw=1.5, label="planned mission")
        labels: dict[tuple[float, float], list[str]] = {}
        for i, (n, e) in enumerate(plan_ne, start=1):
            labels.setdefault((round(n, 2), round(e, 2)), []).append(f"WP{i}")
        for (n, e), names in labels.items():  # one label per place ("WP1/WP5" closes the square)
            ax.plot(e, n, "o", color="red", ms=5)
            ax.annotate("/".join(names), (e, n), textcoords="offset points", xytext=(6, 6), color="red",
                        fontsize=9)
    tel = [r for r in telemetry if r.get("north_m") is not None]
    if tel:
        ax.plot([r["east_m"] for r in tel], [r["north_m"] for r in tel], ".", color="tab:orange", ms=3,
                label="estimated path (telemetry)")
    true = [r for r in tel if r.get("true_north_m") is not None]
    if true:
        ax.plot([r["true_east_m"] for r in true], [r["true_north_m"] for r in true], "-", color="teal",
                lw=0.9, alpha=0.9, label="true path (simulator truth, SIMSTATE)")
    dets = [r for r in detections if r.get("marker_north_m") is not None]
    if dets:
        ax.plot([r["marker_east_m"] for r in dets], [r["marker_north_m"] for r in dets], "x", color="tab:blue",
                ms=4, alpha=0.6, label="marker geolocations")
    ax.plot(0, 0, "s", color="white", mec="black", ms=12, label="home")
    if estimate_ne is not None:
        ax.plot(estimate_ne[1], estimate_ne[0], "^", color="purple", ms=12, label="marker (estimated)")
    for k, (n, e) in enumerate(truth_ne):
        ax.plot(e, n, "*", color="green", ms=14, mec="black", label="marker (true)" if k == 0 else None)
    ax.set_xlabel("east of home (m)")
    ax.set_ylabel("north of home (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.85)


def _plot_altitude(ax, telemetry: list[dict], events: list[dict]) -> None:
    tel = [r for r in telemetry if r.get("rel_alt_m") is not None and r.get("t_s") is not None]
    if tel:
        ax.plot([r["t_s"] for r in tel], [r["rel_alt_m"] for r in tel], ".", color="tab:orange", ms=2.5,
                label="height (telemetry)")
    true = [r for r in tel if r.get("true_down_m") is not None]
    if true:
        ax.plot([r["t_s"] for r in true], [-r["true_down_m"] for r in true], "-", color="teal", lw=0.9,
                label="height (simulator truth)")
    starts = [(e["t_s"], e["to"]) for e in events if e.get("t_s") is not None and e.get("to")]
    t_end = max([r["t_s"] for r in tel] + [t for t, _ in starts] + [0.0])
    for k, (t0, state) in enumerate(starts):
        t1 = starts[k + 1][0] if k + 1 < len(starts) else t_end
        ax.axvspan(t0, max(t1, t0), color=_STATE_COLOURS[k % 2], zorder=0, lw=0)
        ax.annotate(state, (t0, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -2),
                    textcoords="offset points", rotation=90, va="top", fontsize=7, color="dimgray")
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xlabel("vehicle time (s)")
    ax.set_ylabel("height above home (m)")
    ax.grid(True, alpha=0.3)
    if tel:
        ax.legend(loc="lower right", fontsize=8, framealpha=0.85)


def flight_title(outcome: str, events: list[dict]) -> str:
    """`outcome` and, on a second line, the reason of the last state change (why it ended)."""
    last = next((e for e in reversed(events) if e.get("reason")), None)
    if last is None:
        return outcome
    reason = str(last["reason"])
    return f"{outcome}\n{last.get('to', '')}: {reason[:140]}{'...' if len(reason) > 140 else ''}"


def plot_flight(png_path: str | Path, plan_ne: np.ndarray, telemetry: list[dict], detections: list[dict],
                events: list[dict], estimate_ne: tuple[float, float] | None = None,
                truth_ne: list[tuple[float, float]] | None = None, outcome: str = "markercli fly") -> Path:
    """Write flight.png (atomically) and return its path.

    plan_ne: (N, 2) planned waypoints [north, east] in metres from home; telemetry, detections,
    events: the rows of telemetry.jsonl, detections.jsonl, events.jsonl; estimate_ne / truth_ne:
    the marker's estimated and true [north, east] in metres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_map, ax_alt) = plt.subplots(1, 2, figsize=(13, 6.2), dpi=110, layout="constrained",
                                         gridspec_kw={"width_ratios": [1.25, 1.0]})
    try:
        _plot_map(ax_map, plan_ne, telemetry, detections, estimate_ne, truth_ne or [])
        _plot_altitude(ax_alt, telemetry, events)
        fig.suptitle(flight_title(outcome, events), fontsize=11)
        with atomic_path(Path(png_path)) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return Path(png_path)

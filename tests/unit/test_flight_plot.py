"""flight.png: the map, the altitude panel and a title that says why a flight ended."""

from __future__ import annotations

import cv2
import numpy as np

from markercli.flight_plot import flight_title, plot_flight


def _rows():
    tel = [{"t_s": 20.0 + 0.5 * k, "north_m": 0.1 * k, "east_m": 0.0, "rel_alt_m": min(4.0, 0.4 * k),
            "true_down_m": -min(4.0, 0.4 * k)} for k in range(40)]
    events = [{"t_s": 20.0, "from": "CONNECT", "to": "TAKEOFF", "reason": "EKF uses GPS"},
              {"t_s": 30.0, "from": "TAKEOFF", "to": "SEARCH", "reason": "at 4.0 m"},
              {"t_s": 35.0, "from": "SEARCH", "to": "ABORTED", "reason": "vehicle refused MAV_CMD_MISSION_START: DENIED"}]
    return tel, events


def test_title_gives_the_reason_of_the_last_state():
    _tel, events = _rows()
    title = flight_title("markercli fly: no success (ABORTED)", events)
    assert title.splitlines() == ["markercli fly: no success (ABORTED)",
                                  "ABORTED: vehicle refused MAV_CMD_MISSION_START: DENIED"]
    assert flight_title("x", []) == "x"


def test_plot_has_map_and_altitude_panels(tmp_path):
    tel, events = _rows()
    plan = np.array([[4.0, 4.0], [-4.0, 4.0], [-4.0, -4.0], [4.0, -4.0], [4.0, 4.0]])
    png = plot_flight(tmp_path / "flight.png", plan, tel, [], events, estimate_ne=(1.0, 2.0),
                      truth_ne=[(1.1, 2.1)], outcome="markercli fly: no success (ABORTED)")
    img = cv2.imread(str(png))
    assert img is not None and img.shape[1] > img.shape[0]  # two panels side by side
    assert not list(tmp_path.glob("*.tmp*"))  # written atomically
    # the altitude panel (right half) holds the orange telemetry dots; the map (left half) too
    orange = np.all(np.abs(img.astype(int) - [14, 127, 255]) < 40, axis=2)  # BGR of tab:orange
    half = img.shape[1] // 2
    assert orange[:, :half].sum() > 0 and orange[:, half:].sum() > 0

"""The conformance framework's own parts: tlog records round-trip with their vehicle time, step
markers split a log, crossings interpolate, and the comparison rules say what they state."""

from __future__ import annotations

import numpy as np
import pytest

from sim.conformance import tlog
from sim.conformance.gcs import MARK_SYSID, M
from sim.conformance.metrics import Rule, compare, rule_for
from sim.conformance.series import FlightLog, crossing


def _msg(mav, build) -> bytes:
    return build(mav).pack(mav)


def test_tlog_roundtrip_keeps_vehicle_time_and_steps(tmp_path):
    vehicle, gcs = M.MAVLink(None, srcSystem=1, srcComponent=1), M.MAVLink(None, srcSystem=MARK_SYSID)
    recs = [(0.5, _msg(gcs, lambda m: m.statustext_encode(6, b"step one"))),
            (0.5, _msg(gcs, lambda m: m.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))),
            (0.6, _msg(gcs, lambda m: m.statustext_encode(6, b"step two"))),
            (0.6, _msg(vehicle, lambda m: m.command_ack_encode(400, 0))),      # answers step one's command
            (1.25, _msg(vehicle, lambda m: m.heartbeat_encode(2, 3, 0, 4, 3)))]
    path = tmp_path / "x.tlog.gz"
    tlog.write(path, recs)
    got = tlog.read(path)
    assert [round(t, 6) for t, _ in got] == [0.5, 0.5, 0.6, 0.6, 1.25]
    log = FlightLog(got)
    assert [name for _, name in log.marks] == ["one", "two"]
    assert log.step("one") == (0.5, 0.6)
    assert log.acks(400, "two") == [(0.6, 0)]          # in file order, after the marker
    assert log.modes("two") == [4]
    with pytest.raises(KeyError):
        log.step("three")


def test_crossing_interpolates_between_samples():
    t, y = np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 3.0])
    assert crossing(t, y, 2.0) == pytest.approx(1.5)
    assert crossing(t, y, 5.0) is None
    assert crossing(t, -y, -0.5, rising=False) == pytest.approx(0.5)


def test_rules_state_their_bounds():
    assert Rule("rel", 0.15).holds(10.0, 11.4) and not Rule("rel", 0.15).holds(10.0, 11.6)
    assert Rule("deg", 10.0).holds(355.0, 3.0) and not Rule("deg", 3.0).holds(355.0, 3.0)
    assert Rule("eq").holds([2, 2], [2, 2]) and not Rule("eq").holds([2, 2], [2, 0])
    assert not Rule("rel", 0.15).holds(1.0, None) and Rule("abs", 1.0).holds(None, None)
    assert rule_for("mission.reached_1_s", 3.0).kind == "rel"
    assert rule_for("mission.start_0_0", [0]).kind == "eq"
    assert rule_for("offset_right.heading_change_deg", 90.0).kind == "deg"
    rows = compare({"a_s": 10.0, "b": [0]}, {"a_s": 12.0, "b": [0]})
    assert [(r.name, r.ok) for r in rows] == [("a_s", False), ("b", True)]

"""sim.harness: the embedded vehicle the CLI flies (real UDP on 127.0.0.1, a real VehicleLink)."""

from __future__ import annotations

from markercli.config import VehicleConfig
from sim.config import WorldConfig
from markercli.mavlink_link import VehicleLink
from markercli.sim_truth import SimTruth
from sim.harness import EmbeddedVehicle, SimVehicle, listening_port


def _world() -> WorldConfig:
    return WorldConfig.model_validate({"markers": [{"id": 3, "north_m": 4.0, "east_m": -2.0, "size_m": 0.5,
                                                    "yaw_deg": 30.0}]})


def test_embedded_vehicle_talks_mavlink_to_the_link_and_gives_frames_and_truth():
    world = _world()
    link = VehicleLink(EmbeddedVehicle.connection, time_scale=8.0, log=lambda s: None)
    ev = EmbeddedVehicle(world, VehicleConfig(), speedup=8.0)
    try:
        assert listening_port(link) > 0
        ev.attach(link)
        ev.start()
        link.connect(timeout_s=30.0)
        assert link.mode  # a HEARTBEAT came back over the port the OS chose
        assert link.wait_for(lambda: ev.latest_frame() is not None, 30.0, "a camera frame", check_link=False)
        cam = ev.camera_model()
        assert ev.latest_frame().image.shape[:2] == (cam.height, cam.width)
        truth = ev.truth()
        assert isinstance(truth, SimTruth)
        s = truth.summary(3, (4.1, -2.0))
        assert s["marker_id"] == 3 and abs(s["marker_north_m"] - 4.0) < 1e-9 and not s["armed"]
        assert abs(s["estimate_error_m"] - 0.1) < 1e-9
        assert ev.markers().size_of(3) == 0.5
    finally:
        link.close()
        ev.stop()
        ev.stop()  # idempotent


def test_a_vehicle_never_attached_stops_quietly():
    EmbeddedVehicle(_world()).stop()
    assert SimVehicle(WorldConfig()).markers().target_ids in (None, [], ())

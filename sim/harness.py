"""The simulator as the CLI sees it: a vehicle with a connection, camera frames and ground truth.

`markercli fly` (without --sitl) and `markercli sweep` ask this module, and
only this module, for the simulated vehicle; :mod:`markercli.fly` then flies
it over MAVLink like any other vehicle and knows nothing of worlds or truth:

- :class:`EmbeddedVehicle`: the simulator in a background thread at N x real
  time, sending MAVLink to a client link listening on an OS-chosen loopback
  port (``markercli fly``).
- :class:`SimVehicle`: what both modes share: the simulator's camera model,
  its latest frame, the world's markers and a truth object for summary.json
  (:class:`markercli.sim_truth.SimTruth`); ``markercli sweep`` wraps the
  lockstep simulation of :func:`sim.lockstep.lockstep_vehicle` in one.
- :class:`TelemetryCamera`: the world rendered from a real vehicle's
  telemetry (``fly --sitl ... --camera-source sim``).
"""

from __future__ import annotations

from typing import Any

from markercli.config import MarkersConfig, VehicleConfig
from sim.config import WorldConfig
from markercli.sim_truth import SimTruth, markers_from_world

#: where the client link listens for the embedded simulator: loopback, a port the OS picks
#: (no race for a "free" port); the simulator is then pointed at it (:meth:`EmbeddedVehicle.attach`)
LISTEN_CONNECTION = "udpin:127.0.0.1:0"


def listening_port(link) -> int:
    """The UDP port a VehicleLink opened on ``udpin:127.0.0.1:0`` was given by the OS."""
    return link.conn.port.getsockname()[1]


def camera_model(world: WorldConfig):
    """The simulator's camera (markercli Camera) for `world`: intrinsics and image size."""
    from sim.camera import sim_camera_model

    return sim_camera_model(world)


class SimVehicle:
    """A simulation (sim.runner.Simulation or EmbeddedSim) and its world, as the mission's caller needs them.

    latest_frame() -> the newest rendered SimFrame or None (the camera frames);
    truth() -> a SimTruth (true pose and errors for the logs, never for decisions).
    """

    def __init__(self, world: WorldConfig, sim: Any = None):
        self.world = world
        self.sim = sim

    def camera_model(self):
        return camera_model(self.world)

    def markers(self) -> MarkersConfig:
        """A markers config matching the world (its markers' dictionary and sizes, any id wanted)."""
        return markers_from_world(self.world)

    def latest_frame(self):
        return self.sim.latest_frame()

    def truth(self) -> SimTruth:
        return SimTruth.of_world(self.sim.truth, self.world)

    @property
    def time_s(self) -> float:
        """Simulated seconds since boot."""
        return self.sim.time_s


class EmbeddedVehicle(SimVehicle):
    """The embedded simulator in a thread (sim.runner.EmbeddedSim), over real UDP on 127.0.0.1.

    Life cycle: open the client link on :data:`LISTEN_CONNECTION`, :meth:`attach` it
    (the simulator is built, sending to that link's port), :meth:`start`, fly, :meth:`stop`
    (idempotent; also when never attached).
    """

    connection = LISTEN_CONNECTION

    def __init__(self, world: WorldConfig, vehicle: VehicleConfig | None = None, *, speedup: float = 4.0,
                 packet_loss: float = 0.0):
        super().__init__(world)
        self.vehicle = vehicle or VehicleConfig()
        self.speedup = speedup
        self.packet_loss = packet_loss

    def attach(self, link=None, *, port: int | None = None) -> None:
        """Build the simulator, sending MAVLink to `link` (a VehicleLink listening on LISTEN_CONNECTION),
        or to a UDP `port` on 127.0.0.1 (a router's vehicle side, for ground stations)."""
        from sim.runner import EmbeddedSim

        port = listening_port(link) if port is None else port
        self.sim = EmbeddedSim(self.world, self.vehicle, connection=f"udpout:127.0.0.1:{port}",
                               speedup=self.speedup, packet_loss=self.packet_loss, camera=True)

    def start(self) -> None:
        self.sim.start()

    def stop(self) -> None:
        if self.sim is not None:
            self.sim.stop()


class TelemetryCamera:
    """The world rendered from a vehicle's telemetry (for a real vehicle or SITL flown over a simulated world).

    render(p_ned_m, R_ned_body) -> image; home: (lat_deg, lon_deg, alt_m) of the world's
    origin; rate_hz: the camera's frame rate; latency_s: capture to delivery (s), as the embedded
    simulator's camera. close() frees the renderer.
    """

    def __init__(self, world: WorldConfig, vehicle: VehicleConfig):
        from sim.camera import SimCamera

        self._cam = SimCamera(world, vehicle)
        self.render = self._cam.render
        self.home = (world.home.lat_deg, world.home.lon_deg, world.home.alt_m)
        self.rate_hz = world.camera_rate_hz
        self.latency_s = world.camera_latency_s

    def close(self) -> None:
        self._cam.close()

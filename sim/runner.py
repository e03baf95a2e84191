"""The embedded simulator: dynamics + autopilot + MAVLink endpoint + camera, and its clocks.

Two ways to run it:

- :class:`Simulation` is the lockstep core: nothing moves until you call
  :meth:`Simulation.step`. For a given world (seed) and the same commands at
  the same sim times it is deterministic. The MAVLink endpoint (if any) is
  polled inside ``step``, so a client in the same thread sends, steps, reads.
- :class:`EmbeddedSim` runs a Simulation in a background thread with sim time
  advancing at ``speedup`` x wall time (physics in fixed steps, sleeping to
  keep pace; if the machine cannot keep up it runs flat out and
  :attr:`EmbeddedSim.achieved_speedup` says how fast it really went).

Physics runs at ``world.sim.physics_hz`` (240 Hz by default), the outer
loops and the MAVLink endpoint at about 80 Hz, and the camera at
``world.camera_rate_hz``, all in SIM time.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from markercli.config import Camera, VehicleConfig
from sim.config import HomeSpec, WorldConfig
from markercli.errors import InputError
from sim.autopilot import Autopilot
from sim.dynamics import QuadDynamics
from sim.mavlink_endpoint import MavlinkEndpoint
from sim.wind import Wind


@dataclass(frozen=True)
class VehicleTruth:
    """The vehicle's true state at `time_s` (sim seconds since boot).

    p_ned_m (3,) body origin in local NED at the world's home, metres;
    v_ned_mps (3,); R_ned_body (3, 3) FRD body -> NED; armed; mode name.
    """

    time_s: float
    p_ned_m: np.ndarray
    v_ned_mps: np.ndarray
    R_ned_body: np.ndarray
    armed: bool
    mode: str


@dataclass(frozen=True)
class SimFrame:
    """A rendered camera frame: image (h, w, 3) uint8 BGR, the sim time it
    shows (the capture time; it is delivered world.camera_latency_s later), and the
    vehicle's true pose then (p_ned_m (3,), R_ned_body (3, 3)).

    Different by purpose from :class:`markercli.sources.Frame` (a file or device
    frame) and :class:`markercli.fly.Frame` (what the runner sees): it carries the
    simulator's ground truth, which the flight code must never read."""

    image: np.ndarray
    time_s: float
    p_ned_m: np.ndarray
    R_ned_body: np.ndarray


def _make_camera(world: WorldConfig, vehicle: VehicleConfig):
    """The camera helper's SimCamera, or None if sim.camera is not there."""
    try:
        from sim.camera import SimCamera
    except ImportError:
        return None
    return SimCamera(world, vehicle)


class Simulation:
    """Lockstep simulator core (see the module docstring).

    connection: ``udpout:HOST:PORT`` / ``udpin:HOST:PORT`` for a MAVLink
    endpoint, or None for none. camera: render frames (needs sim.camera).
    """

    def __init__(self, world: WorldConfig, vehicle: VehicleConfig | None = None,
                 connection: str | None = "udpout:127.0.0.1:14550", packet_loss: float = 0.0,
                 camera: bool = True, record_dir: Path | None = None, record_force: bool = False):
        self.world = world.model_copy(deep=True)
        self.vehicle = vehicle or VehicleConfig()
        seeds = np.random.SeedSequence(self.world.seed).spawn(3)
        w = self.world.wind
        wind = Wind(w.speed_mps, w.from_deg, w.gust_mps, np.random.default_rng(seeds[0]), w.gust_tau_s)
        self.dyn = QuadDynamics(self.world.sim.quad, self.world.sim.physics_hz,
                                math.radians(self.world.home.heading_deg), wind)
        self.ap = Autopilot(self.world, self.dyn, np.random.default_rng(seeds[1]))
        self.endpoint: MavlinkEndpoint | None = None
        self.camera = None
        self._frame: SimFrame | None = None
        self._in_flight: deque[SimFrame] = deque()   # taken, not yet delivered (camera latency)
        self._next_frame_t = 0.0
        self.frames_rendered = 0
        self.record_dir = Path(record_dir) if record_dir is not None else None
        self.record_force = record_force
        self._recorder = None
        try:
            if connection:
                self.endpoint = MavlinkEndpoint(self.ap, connection, packet_loss,
                                                seed=int(seeds[2].generate_state(1)[0]))
            if camera:
                self.camera = _make_camera(self.world, self.vehicle)
            if self.record_dir is not None:
                self._start_recording()
        except BaseException:
            self.close()
            raise
        self._truth = self._make_truth()
        self._closed = False

    # ------------------------------------------------------------------ public
    @property
    def time_s(self) -> float:
        return self.dyn.time_s

    @property
    def dt(self) -> float:
        return self.dyn.dt

    @property
    def home(self) -> HomeSpec:
        return self.world.home

    def step(self, n: int = 1) -> None:
        """Advance n physics steps (1 / physics_hz seconds each)."""
        ap = self.ap
        every = ap.outer_every
        for _ in range(n):
            ap.physics_step()
            if ap.steps % every == 0:
                if self.endpoint is not None:
                    self.endpoint.poll()
                self._truth = self._make_truth()
                if self.camera is not None and self.time_s + 1e-9 >= self._next_frame_t:
                    self._render()
                if self._in_flight and self._in_flight[0].time_s + self.world.camera_latency_s <= self.time_s + 1e-9:
                    self._deliver()

    def run_for(self, seconds: float) -> None:
        """Advance `seconds` of sim time."""
        self.step(max(0, int(round(seconds / self.dt))))

    def run_until(self, predicate, timeout_s: float, check_every_s: float = 0.05) -> bool:
        """Step until predicate(self) is true or timeout_s of sim time passed; True if it became true."""
        end = self.time_s + timeout_s
        n = max(1, int(round(check_every_s / self.dt)))
        while self.time_s < end:
            if predicate(self):
                return True
            self.step(n)
        return bool(predicate(self))

    def truth(self) -> VehicleTruth:
        return self._truth

    def latest_frame(self) -> SimFrame | None:
        """The newest delivered frame (taken camera_latency_s or more ago), or None."""
        return self._frame

    def camera_model(self) -> Camera:
        """The camera matching the frames (from the renderer when there is one)."""
        if self.camera is not None:
            return self.camera.camera_model()
        try:
            from sim.camera import sim_camera_model
        except ImportError:
            pass
        else:
            return sim_camera_model(self.world)
        w = self.world
        cam = Camera.from_fov(w.camera_width, w.camera_height, w.camera_hfov_deg, name="sim")
        return Camera(K=cam.K, dist=np.asarray(w.camera_distortion, dtype=float), width=cam.width,
                      height=cam.height, name="sim")

    def close(self) -> None:
        if getattr(self, "_closed", False):
            return
        self._closed = True
        if self.endpoint is not None:
            self.endpoint.close()
        self.dyn.close()
        if self.camera is not None and hasattr(self.camera, "close"):
            self.camera.close()
        if self._recorder is not None:
            self._recorder.close()

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ internals
    def _make_truth(self) -> VehicleTruth:
        s = self.dyn.state
        return VehicleTruth(self.time_s, s.p_ned_m.copy(), s.v_ned_mps.copy(), s.R_ned_body.copy(),
                            self.ap.armed, self.ap.mode.name)

    def _render(self) -> None:
        s = self.dyn.state
        t = self.time_s
        image = self.camera.render(s.p_ned_m.copy(), s.R_ned_body.copy())
        frame = SimFrame(image, t, s.p_ned_m.copy(), s.R_ned_body.copy())
        self._in_flight.append(frame)
        self.frames_rendered += 1
        self._next_frame_t += 1.0 / self.world.camera_rate_hz
        if self._next_frame_t <= t:   # never queue a backlog of frames
            self._next_frame_t = t + 1.0 / self.world.camera_rate_hz
        if self._recorder is not None:
            self._recorder.write(image, t, frame.p_ned_m, frame.R_ned_body)

    def _deliver(self) -> None:
        """Hand out the frames whose latency has passed (the newest of them is latest_frame)."""
        due = self.time_s + 1e-9 - self.world.camera_latency_s
        while self._in_flight and self._in_flight[0].time_s <= due:
            self._frame = self._in_flight.popleft()

    def _start_recording(self) -> None:
        if self.camera is None:
            raise InputError("--record needs the camera (sim.camera), but the camera is off")
        from sim.camera import FrameRecorder

        self._recorder = FrameRecorder(self.record_dir, force=self.record_force)
        with self._recorder.writing("camera.yaml") as tmp:
            self.camera.write_camera_yaml(tmp)

    @property
    def recorder(self):
        """The sim.camera.FrameRecorder of --record (its saved / dropped counts), or None."""
        return self._recorder


class EmbeddedSim:
    """The simulator in a background thread, at `speedup` x real time, over real UDP.

    ``start()`` launches it; ``stop()`` joins the thread and closes the sockets
    (idempotent); also a context manager. `speedup` may be ``math.inf`` (as
    fast as the machine goes).
    """

    def __init__(self, world: WorldConfig, vehicle: VehicleConfig | None = None,
                 connection: str = "udpout:127.0.0.1:14550", speedup: float = 1.0, packet_loss: float = 0.0,
                 camera: bool = True, record_dir: Path | None = None, record_force: bool = False):
        if not speedup > 0:
            raise InputError(f"speedup must be positive, got {speedup}")
        self.speedup = float(speedup)
        self.sim = Simulation(world, vehicle, connection, packet_loss, camera, record_dir, record_force)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self.achieved_speedup = 0.0
        self._stopped = False
        #: sim time at which the thread stops by itself (None: never)
        self.stop_at_s: float | None = None

    @property
    def home(self) -> HomeSpec:
        return self.sim.home

    @property
    def time_s(self) -> float:
        return self.sim.time_s

    def start(self) -> EmbeddedSim:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="markercli-sim", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        self.sim.close()

    def __enter__(self) -> EmbeddedSim:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def step(self, n: int = 1) -> None:
        """Lockstep use without the thread: advance n physics steps (deterministic for a seed)."""
        if self._thread is not None:
            raise RuntimeError("EmbeddedSim.step() is for lockstep use; the simulator thread is running")
        self.sim.step(n)

    def truth(self) -> VehicleTruth:
        return self.sim.truth()

    def latest_frame(self) -> SimFrame | None:
        return self.sim.latest_frame()

    def camera_model(self) -> Camera:
        return self.sim.camera_model()

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the simulator thread, if one did."""
        return self._error

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        sim = self.sim
        dt = sim.dt
        chunk = sim.ap.outer_every
        wall0, sim0 = time.monotonic(), sim.time_s
        win_wall, win_sim = wall0, sim0
        try:
            while not self._stop.is_set():
                if self.stop_at_s is not None and sim.time_s >= self.stop_at_s - 1e-9:
                    break
                now = time.monotonic()
                target = sim0 + self.speedup * (now - wall0) if math.isfinite(self.speedup) else math.inf
                if target - sim.time_s >= dt * chunk:
                    n = chunk
                    if self.stop_at_s is not None:
                        n = max(1, min(chunk, int(round((self.stop_at_s - sim.time_s) / dt))))
                    sim.step(n)
                    # too far behind: drop the debt instead of sprinting forever
                    if target - sim.time_s > 0.5 * max(self.speedup, 1.0) and math.isfinite(self.speedup):
                        wall0, sim0 = time.monotonic(), sim.time_s
                else:
                    wait = (sim.time_s + dt * chunk - target) / self.speedup
                    self._stop.wait(min(max(wait, 0.0005), 0.01))
                if now - win_wall >= 1.0:
                    self.achieved_speedup = (sim.time_s - win_sim) / (now - win_wall)
                    win_wall, win_sim = now, sim.time_s
        except BaseException as exc:  # noqa: BLE001 - reported through .error, the thread must end cleanly
            self._error = exc
        finally:
            elapsed = time.monotonic() - wall0
            if self.achieved_speedup == 0.0 and elapsed > 0:
                self.achieved_speedup = (sim.time_s - sim0) / elapsed


def serve(world: WorldConfig, vehicle: VehicleConfig | None, connection: str, speedup: float = 1.0,
          packet_loss: float = 0.0, camera: bool = True, record_dir: Path | None = None,
          duration_s: float | None = None, status=None, status_every_s: float = 5.0,
          on_start=None, record_force: bool = False) -> EmbeddedSim:
    """Run the simulator until `duration_s` of sim time (None: until Ctrl-C).

    `on_start()` is called once the endpoint is open and the simulation runs
    (so a bad address is reported before any "running" message).
    `status(sim)` is called every `status_every_s` wall seconds. Returns the
    stopped EmbeddedSim (for its figures). KeyboardInterrupt stops it cleanly.
    """
    es = EmbeddedSim(world, vehicle, connection, speedup, packet_loss, camera, record_dir, record_force)
    es.stop_at_s = duration_s
    try:
        es.start()
        if on_start is not None:
            on_start()
        last = time.monotonic()
        while es.running:
            time.sleep(0.02)
            if es.error is not None:
                break
            if status is not None and time.monotonic() - last >= status_every_s:
                last = time.monotonic()
                status(es)
    except KeyboardInterrupt:
        pass
    finally:
        es.stop()
    if es.error is not None:
        raise es.error
    return es

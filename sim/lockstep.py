"""The embedded simulator in lockstep with a real MAVLink client: a mission reproducible from its seed.

`markercli fly` runs the simulator in a thread at N x real time; its result
then depends a little on thread timing. Here nothing moves unless the
mission waits: :class:`LockstepLink` is the real MAVLink client
(:class:`~markercli.mavlink_link.VehicleLink`, real UDP on 127.0.0.1 to the
simulator's real :class:`~sim.mavlink_endpoint.MavlinkEndpoint`) whose clock
is the simulation's, and whose ``sleep(dt)`` steps the simulation by `dt`
instead of sleeping. Packets sent during a step are in the other socket's
buffer when the step returns (loopback UDP delivers at once), so the same
seed gives the same flight, bit for bit, on any machine load.

:func:`lockstep_vehicle` opens both ends; ``markercli sweep`` flies fly's
mission over them (markercli/cli/sweep.py: the simulator never imports the
mission controller).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from typing import Any

from markercli.config import VehicleConfig
from sim.config import WorldConfig
from markercli.errors import LinkError, MissionError
from markercli.mavlink_link import MIN_SENDS, VehicleLink, WaitInterrupted
from sim.runner import Simulation


class LockstepLink(VehicleLink):
    """A VehicleLink on simulation time: every clock the base class reads from the wall
    (receipt times, link-loss silence, waits) reads the simulation's time instead, and
    ``sleep`` advances the simulation. Call :meth:`attach` with the Simulation before use."""

    def __init__(self, connection: str = "udpin:127.0.0.1:0", **kw: Any):
        super().__init__(connection, time_scale=1.0, **kw)
        self._sim: Simulation | None = None

    def attach(self, sim: Simulation) -> None:
        self._sim = sim

    @property
    def port(self) -> int:
        """The UDP port this link listens on (the OS chose it)."""
        from sim.harness import listening_port

        return listening_port(self)

    def _clock(self) -> float:
        return self._sim.time_s if self._sim is not None else 0.0

    # ---- the base class's wall clock, replaced by simulation time ----------

    def now(self) -> float:
        if self._vt is None:
            return self._clock()
        vt, t_rx = self._vt
        return vt + (self._clock() - t_rx)

    def _handle(self, msg) -> None:
        before = (self._last_rx_wall, self._last_hb_wall, self._vt)
        super()._handle(msg)
        t = self._clock()
        if self._last_rx_wall is not before[0]:
            self._last_rx_wall = t
        if self._last_hb_wall is not before[1]:
            self._last_hb_wall = t
        if self._vt is not before[2] and self._vt is not None:
            self._vt = (self._vt[0], t)

    def _measure_rate(self, vt: float, wall: float) -> None:
        pass  # lockstep: exactly one vehicle second per clock second

    def sleep(self, dt_s: float) -> None:
        """Read messages while the simulation advances `dt_s` (at least one endpoint tick if dt_s > 0)."""
        end = self._clock() + max(0.0, dt_s)
        while True:
            self.poll()
            if self._clock() >= end - 1e-9 or self._sim is None:
                return
            self._sim.step(self._sim.ap.outer_every)

    def seconds_since_message(self) -> float:
        return math.inf if self._last_rx_wall is None else self._clock() - self._last_rx_wall

    def seconds_since_heartbeat(self) -> float:
        return math.inf if self._last_hb_wall is None else self._clock() - self._last_hb_wall

    def link_lost(self) -> bool:
        return self._last_rx_wall is not None and self._clock() - self._last_rx_wall > self.link_timeout_s

    def wait_for(self, pred, timeout_s: float, what: str, *, on_timeout=MissionError, resend=None,
                 resend_every_s: float = 1.0, check_link: bool = True):
        """VehicleLink.wait_for on simulation time (same rules: re-sends, MIN_SENDS before a timeout)."""
        t0 = self.now()
        next_send, sends = t0, 0
        while True:
            self.poll()
            v = pred()
            if v:
                return v
            if self.interrupt is not None and self.interrupt.is_set():
                raise WaitInterrupted(f"interrupted while waiting for {what}")
            now = self.now()
            if check_link and self.link_lost():
                raise LinkError(f"link lost while waiting for {what} (no message for {self.link_timeout_s:g} s)")
            enough = now - t0 > self.min_wait_wall_s and (resend is None or sends >= MIN_SENDS)
            if now - t0 > timeout_s and enough:
                if on_timeout is None:
                    return None
                raise on_timeout(f"timed out after {timeout_s:g} s waiting for {what}")
            if resend is not None and now >= next_send:
                resend()
                sends += 1
                next_send = now + max(resend_every_s, self.min_wait_wall_s)
            self.sleep(0.02)


@contextlib.contextmanager
def lockstep_vehicle(world: WorldConfig, vehicle: VehicleConfig | None = None,
                     link_timeout_s: float = 3.0) -> Iterator[tuple[LockstepLink, Simulation]]:
    """(link, sim): a LockstepLink listening on an OS-chosen 127.0.0.1 port and a camera-rendering
    Simulation whose MAVLink endpoint sends to it; both closed on exit."""
    link = LockstepLink(link_timeout_s=link_timeout_s)
    sim = None
    try:
        sim = Simulation(world, vehicle or VehicleConfig(), connection=f"udpout:127.0.0.1:{link.port}", camera=True)
        link.attach(sim)
        yield link, sim
    finally:
        link.close()
        if sim is not None:
            sim.close()

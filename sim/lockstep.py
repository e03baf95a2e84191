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
from collections.abc import Iterator
from typing import Any

from markercli.config import VehicleConfig
from sim.config import WorldConfig
from markercli.mavlink_link import VehicleLink
from sim.runner import Simulation


class LockstepLink(VehicleLink):
    """A VehicleLink on simulation time: every clock the base class reads from the wall
    (receipt times, link-loss silence, waits) reads the simulation's time instead, and
    ``sleep`` advances the simulation. Call :meth:`attach` with the Simulation before use."""

    def __init__(self, connection: str = "udpin:127.0.0.1:0", **kw: Any):
        super().__init__(connection, time_scale=1.0, **kw)
        self._sim: Simulation | None = None
        self._wall0 = 0.0  # the simulation's clock starts at 0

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

    def _wall(self) -> float:
        return self._clock()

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


@contextlib.contextmanager
def lockstep_vehicle(world: WorldConfig, vehicle: VehicleConfig | None = None, link_timeout_s: float = 3.0,
                     tlog_path=None) -> Iterator[tuple[LockstepLink, Simulation]]:
    """(link, sim): a LockstepLink listening on an OS-chosen 127.0.0.1 port and a camera-rendering
    Simulation whose MAVLink endpoint sends to it; both closed on exit. tlog_path: the link's .tlog."""
    link = LockstepLink(link_timeout_s=link_timeout_s, tlog_path=tlog_path)
    sim = None
    try:
        sim = Simulation(world, vehicle or VehicleConfig(), connection=f"udpout:127.0.0.1:{link.port}", camera=True)
        link.attach(sim)
        yield link, sim
    finally:
        link.close()
        if sim is not None:
            sim.close()

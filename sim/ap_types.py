"""Small state types of the simulated autopilot (shared by sim.autopilot and sim.autopilot_steps)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import Enum, auto

import numpy as np

from sim.dynamics import QuadDynamics

GUIDED_VEL_TIMEOUT_S = 3.0
PRECLAND_TIMEOUT_S = 1.0
IDLE_THRUST_FRACTION = 0.08   # MOT_SPIN_ARM-like: spinning when armed on the ground


class GuidedKind(Enum):
    POSITION = auto()
    VELOCITY = auto()
    VELOCITY_STOPPED = auto()
    TAKEOFF = auto()


class RtlState(Enum):
    STARTING = auto()
    CLIMB = auto()
    RETURN = auto()
    LOITER = auto()
    LAND = auto()


@dataclass
class GuidedState:
    kind: GuidedKind = GuidedKind.POSITION
    until: float = 0.0          # VELOCITY: when the target lapses


@dataclass
class TakeoffState:
    """A take-off in progress: spool-up until `climb_at`, then the climb to `alt_m` above home."""

    alt_m: float
    climb_at: float


@dataclass
class PrecLandTarget:
    xy: np.ndarray
    t: float


@dataclass
class Events:
    """What happened since the endpoint last looked (it drains these)."""

    statustext: deque = field(default_factory=deque)          # (severity, text)
    reached: deque = field(default_factory=deque)              # mission seq
    home_changed: bool = False
    mission_current_changed: bool = False


def hover_fraction(dyn: QuadDynamics) -> float:
    """Hover throttle as a fraction of full thrust (VFR_HUD throttle)."""
    return dyn.hover_thrust_n() / (4 * dyn.quad.max_thrust_per_motor_n)


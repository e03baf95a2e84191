"""The embedded simulator: a PyBullet quadcopter that speaks MAVLink like ArduCopter SITL.

- :mod:`sim.dynamics`: the rigid body (PyBullet, headless, fixed-rate physics).
- :mod:`sim.control`: ArduCopter-style cascaded position/velocity/attitude/rate control.
- :mod:`sim.autopilot`: flight modes, arming, missions, precision landing, failsafes.
- :mod:`sim.mavlink_endpoint`: MAVLink 2 (ardupilotmega) over UDP.
- :mod:`sim.runner`: :class:`~sim.runner.Simulation` (lockstep) and
  :class:`~sim.runner.EmbeddedSim` (background thread at a speedup).
- :mod:`sim.camera`, :mod:`sim.world`: the rendered camera and its scene.
"""

import os as _os
import sys as _sys


def _import_pybullet_quietly() -> None:
    """Import pybullet with stderr pointed at /dev/null: its C module prints a
    "pybullet build time" banner to stderr on import, noise in every
    command's output. Runs once, when `sim` is imported."""
    if "pybullet" in _sys.modules:
        return
    try:
        fd = _sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # stderr replaced (pytest capture, IDEs)
        return
    _sys.stderr.flush()
    saved = _os.dup(fd)
    try:
        with open(_os.devnull, "w") as devnull:
            _os.dup2(devnull.fileno(), fd)
            try:
                import pybullet  # noqa: F401
            except ImportError:  # reported where pybullet is used
                pass
    finally:
        _os.dup2(saved, fd)
        _os.close(saved)


_import_pybullet_quietly()

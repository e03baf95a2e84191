"""The embedded simulator: a PyBullet quadcopter that speaks MAVLink like ArduCopter SITL.

- :mod:`sim.dynamics`: the rigid body (PyBullet, headless, fixed-rate physics).
- :mod:`sim.control`: ArduCopter-style cascaded position/velocity/attitude/rate control.
- :mod:`sim.autopilot`: flight modes, arming, missions, precision landing, failsafes.
- :mod:`sim.mavlink_endpoint`: MAVLink 2 (ardupilotmega) over UDP.
- :mod:`sim.runner`: :class:`~sim.runner.Simulation` (lockstep) and
  :class:`~sim.runner.EmbeddedSim` (background thread at a speedup).
- :mod:`sim.camera`, :mod:`sim.world`: the rendered camera and its scene.
"""

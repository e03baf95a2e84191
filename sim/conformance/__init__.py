"""Conformance of the simulator with recorded ArduCopter SITL flights.

One fixed ground-station script (:mod:`sim.conformance.script`) is flown by a plain pymavlink
ground station (:mod:`sim.conformance.gcs`) against ArduCopter SITL (``bench/sim_vs_sitl.py``
records it into ``tests/data/sitl/``) and against the simulator in lockstep; both flights are
kept as tlogs (:mod:`sim.conformance.tlog`) and reduced to the same figures
(:mod:`sim.conformance.metrics`), which are compared row by row.
"""

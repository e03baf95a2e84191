"""The `markercli` command line: one small module per command (see app.py for the shared parts).

``markercli.cli:main`` is the console script; importing this package registers every command.
"""

from markercli.cli import calibrate, detect, fly, gen, geolocate, init, log, sim, sweep  # noqa: F401  (each registers its commands)
from markercli.cli.app import app, main, run

__all__ = ["app", "main", "run"]

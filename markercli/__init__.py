"""markercli: find a printed fiducial marker with a drone's camera and fly to it."""

#: the one place the version is written (pyproject.toml reads it: [tool.setuptools.dynamic]);
#: a literal, because importlib.metadata costs ~70 ms of every CLI start
__version__ = "0.2.0"

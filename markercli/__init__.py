"""markercli: find a printed fiducial marker with a drone's camera and fly to it."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("markercli")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

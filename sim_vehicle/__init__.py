"""Bundled software vehicle: a PX4-like autopilot, airframe and world over MAVLink/UDP.

Stands in for the hardware; never imports ``companion``.
"""

from importlib import metadata as _metadata

DISTRIBUTION = "planar-cbf-companion"

try:
    __version__ = _metadata.version(DISTRIBUTION)
except _metadata.PackageNotFoundError:  # a clone on PYTHONPATH that was never installed
    __version__ = "0+unknown"

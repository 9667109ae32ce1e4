"""MAVLink offboard companion controller: EKF + sequential CLF-CBF-QP for a (planar) quadrotor."""

from importlib import metadata as _metadata

DISTRIBUTION = "planar-cbf-companion"

try:
    __version__ = _metadata.version(DISTRIBUTION)
except _metadata.PackageNotFoundError:  # a clone on PYTHONPATH that was never installed
    __version__ = "0+unknown"

"""Opt-in tests against real PX4 SIH (marker ``sitl``): skipped unless PX4_SITL_BUILD names a PX4 build directory
(.../PX4-Autopilot/build/px4_sitl_default) and we may create network namespaces (root, ``ip``)."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))


def pytest_collection_modifyitems(config, items):
    build = os.environ.get("PX4_SITL_BUILD")
    reason = None
    if not build:
        reason = "PX4_SITL_BUILD is not set (the PX4 build dir, .../build/px4_sitl_default)"
    elif not (Path(build) / "bin" / "px4").exists():
        reason = f"PX4_SITL_BUILD={build}: no bin/px4 there"
    elif os.geteuid() != 0 or shutil.which("ip") is None:
        reason = "needs root and iproute2 (ip netns) for a loopback-only network namespace"
    here = Path(__file__).resolve().parent
    for item in items:
        path = Path(str(item.fspath)).resolve()
        if path.parent == here and path.name != "test_ardupilot.py":  # the ArduPilot tests skip on their own variable
            item.add_marker(pytest.mark.sitl)
            if reason:
                item.add_marker(pytest.mark.skip(reason=reason))


@pytest.fixture
def px4_build() -> Path:
    return Path(os.environ["PX4_SITL_BUILD"])

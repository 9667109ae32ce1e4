"""The ArduPilot personality's ``companion demo`` command as tests/test_ardupilot_demo.py types it (a module of its
own name, as tests/procgroups.py: tests/sitl has a conftest too), shared by that file and tests/conftest.py's
session flight of the README's command (issue 18: flown once for the tests that assert on it)."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def ardupilot_demo(out: pathlib.Path, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "companion", "demo", "--vehicle-config", "config/vehicle_ardupilot.yaml",
                           "--tcp", "--out", str(out), *extra], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=400, start_new_session=True)

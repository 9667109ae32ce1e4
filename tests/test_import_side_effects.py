"""Importing the product, the lab or the bundled vehicle changes no process-global state (issue 12): in
particular not the environment (pymavlink's MAVLINK20 switch is set only when a link opens)."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MODULES = ["companion.mavlink.link", "companion.mavlink.session", "companion.cli.fly", "companion.lab.echo",
           "companion.lab.fuzz", "companion.lab.bench", "companion.lab.demo", "sim_vehicle.server", "sim_vehicle.cli"]


def _run_without_mavlink20(code: str) -> str:
    """The last line ``code`` prints, run in a fresh interpreter whose environment lacks MAVLINK20."""
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=120, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_imports_leave_the_environment_alone():
    code = (
        "import json, os, sys\n"
        "before = dict(os.environ)\n"
        f"for m in {MODULES!r}:\n"
        "    __import__(m)\n"
        "after = dict(os.environ)\n"
        "print(json.dumps(sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))))\n"
    )
    assert json.loads(_run_without_mavlink20(code)) == []


def test_a_link_speaks_mavlink_2_without_the_variable_set_beforehand():
    code = (
        "import os\n"
        "from companion.mavlink.link import Link, LinkConfig\n"
        "class H:\n"
        "    pass\n"
        "link = Link(LinkConfig('udpin:127.0.0.1:0', 1, 191, 1, 1), H())\n"
        "link.open()\n"
        "print(type(link.mav).__module__)\n"
        "link.close()\n"
    )
    assert _run_without_mavlink20(code) == "pymavlink.dialects.v20.common"

"""The ArduPilot SITL harness (tests/sitl/ardupilot.py) runs the README's own commands: the ``companion fly``
command of "Pointing it at PX4 or ArduPilot" (direct TCP, and with what the README says to add for MAVProxy)
and the README's MAVProxy command line, to which the harness adds only the flags for running without a
terminal and the place of its log. Read from README.md itself, so an edit of either side that makes them
disagree fails here (no SITL needed)."""

from __future__ import annotations

import re
import shlex
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "sitl"))
import ardupilot  # noqa: E402  (tests/sitl is not a package)


def _ardupilot_section() -> str:
    text = (REPO / "README.md").read_text()
    start = text.index("**ArduPilot**", text.index("## Pointing it at PX4 or ArduPilot"))
    return text[start:text.index("\n## ", start)]


def _readme_fly() -> list[str]:
    sec = _ardupilot_section()
    m = re.search(r"^ {4}(companion fly .*?)(?:\n\n|\Z)", sec, re.S | re.M)
    assert m, "no indented `companion fly` block in the README's ArduPilot paragraph"
    return shlex.split(m.group(1).replace("\\\n", " "))


def _readme_mavproxy() -> tuple[list[str], list[str]]:
    sec = _ardupilot_section()
    m = re.search(r"`(mavproxy\.py [^`]*)`\s+and add\s+`([^`]*)`", sec, re.S)
    assert m, "no `mavproxy.py ...` and add `...` in the README's ArduPilot paragraph"
    return shlex.split(m.group(1)), shlex.split(m.group(2))


def _defaults():
    a = ardupilot.parser().parse_args(["--run", "x", "--ap", "x"])
    return a


def test_harness_direct_tcp_runs_the_readme_fly_command():
    readme = _readme_fly()
    a = _defaults()
    out = readme[readme.index("--out") + 1]
    cmd = ardupilot.fly_command(a.config, a.airframe, a.scenario, out, mavproxy=False, rate_hz=a.rate_hz,
                                controller_config=a.controller_config)
    assert cmd == readme


def test_harness_mavproxy_route_is_the_readme_command_plus_what_it_says_to_add():
    readme = _readme_fly()
    mav, added = _readme_mavproxy()
    a = _defaults()
    out = readme[readme.index("--out") + 1]
    rate = float(added[added.index("--set") + 1].split("=", 1)[1])  # the rate the README gives (control.rate_hz=R)
    cmd = ardupilot.fly_command(a.config, a.airframe, a.scenario, out, mavproxy=True, rate_hz=rate,
                                controller_config=a.controller_config)
    assert cmd == readme + added
    harness = ardupilot.mavproxy_command("STATE")
    assert harness[:len(mav)] == mav  # the README's line, verbatim and in order
    assert harness[len(mav):] == [*ardupilot.MAVPROXY_HEADLESS, "--state-basedir", "STATE"]
    assert set(ardupilot.MAVPROXY_HEADLESS) == {"--daemon", "--non-interactive"}  # console only, no link option


def test_fly_command_changes_with_its_inputs():
    """fly_command is not a copy of the README: another scenario, rate or controller file shows in it."""
    cmd = ardupilot.fly_command(REPO / "config" / "companion_ardupilot.yaml",
                                REPO / "config" / "airframes" / "arducopter_quad.yaml",
                                REPO / "config" / "scenarios" / "b_sitl.yaml", "o", mavproxy=True, rate_hz=25.0,
                                controller_config=REPO / "config" / "controller.yaml")
    assert cmd[cmd.index("--scenario") + 1] == "config/scenarios/b_sitl.yaml"
    assert cmd[-2:] == ["--set", "control.rate_hz=25"]
    assert cmd[cmd.index("--controller-config") + 1] == "config/controller.yaml"
    assert "--set-controller" not in cmd  # fly runs at the companion file's rate; one setting

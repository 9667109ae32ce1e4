"""companion/lab/spawn.py: forked children run the same entry point as the exec'd command and behave like
subprocess.Popen for the calls run_demo makes; a forked lockstep flight gives the exec'd flight's truth."""

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.config import load_scenario
from companion.lab.demo import _python_cmd, read_csv_columns
from companion.lab.spawn import ForkedProcess, entry_of, fork_popen

ROOT = Path(__file__).resolve().parents[1]


def test_entry_of_reads_the_demo_command_forms():
    assert entry_of(_python_cmd("companion.cli") + ["fly", "--x"]) == ("companion.cli", ["fly", "--x"])
    assert entry_of([sys.executable, "-m", "sim_vehicle.relay", "--listen", "1"]) == ("sim_vehicle.relay", ["--listen", "1"])
    assert entry_of(["/bin/echo", "hi"]) is None
    assert entry_of([sys.executable, "-c", "print(1)"]) is None


def test_a_forked_child_writes_to_its_log_and_returns_main_s_code(tmp_path):
    log = tmp_path / "out.log"
    with open(log, "wb") as fh:
        p = fork_popen(_python_cmd("companion.cli") + ["no-such-command"], stdout=fh, stderr=subprocess.STDOUT,
                       env={"PATH": "/usr/bin:/bin", "X_FORKED": "1"}, cwd=str(tmp_path))
        assert isinstance(p, ForkedProcess)
        assert p.wait(timeout=60) == 2  # companion's usage error
    assert "unknown command 'no-such-command'" in log.read_text()
    assert p.poll() == 2 and p.returncode == 2


def test_a_forked_child_can_be_signalled_and_killed(tmp_path):
    with open(tmp_path / "o.log", "wb") as fh:
        p = fork_popen(["/bin/sh", "-c", "echo plain exec; exit 3"], stdout=fh, stderr=subprocess.STDOUT)
    assert isinstance(p, subprocess.Popen)  # not a Python entry point: exec'd as usual
    assert p.wait(timeout=60) == 3 and "plain exec" in (tmp_path / "o.log").read_text()
    with open(tmp_path / "s.log", "wb") as fh:
        p = ForkedProcess("companion.lab.spawn", [], stdout=fh, stderr=subprocess.STDOUT)
    # companion.lab.spawn has no main: the child reports the error and exits 1
    assert p.wait(timeout=60) == 1
    assert "main" in (tmp_path / "s.log").read_text()
    (tmp_path / "spawn_sleeper.py").write_text("import time\ndef main(argv):\n    time.sleep(600)\n    return 0\n")
    sys.path.insert(0, str(tmp_path))
    try:
        with open(tmp_path / "k.log", "wb") as fh:
            p = ForkedProcess("spawn_sleeper", [], stdout=fh, stderr=subprocess.STDOUT)
    finally:
        sys.path.remove(str(tmp_path))
    try:
        assert p.poll() is None
        with pytest.raises(subprocess.TimeoutExpired):
            p.wait(timeout=0.05)
        p.terminate()  # SIGTERM's default action in the child (the parent's handlers are reset)
        assert p.wait(timeout=30) == -signal.SIGTERM
    finally:
        p.kill()


@pytest.mark.xdist_group("lockstep_a")  # shares tests/conftest.py's lockstep_a flights (one worker)
@pytest.mark.integration
@pytest.mark.timeout(600)
def test_a_forked_lockstep_flight_has_the_exec_d_flight_s_ground_truth(lockstep_a):
    """Every truth row of the mission, bit for bit. Left out, as in issue 19's repeatability test
    (tests/test_defects_19.py): time_boot_ms, which counts the wall-clock start-up before the first setpoint
    (a fresh interpreter takes longer than a fork), and the rows after the mission, which end when the demo
    stops the vehicle at a wall-clock time. The exec'd flight is `companion demo`'s (the first of
    test_defects_19's pair), the forked one run_demo's with fork_popen: both flown once per session
    (tests/conftest.py, LockstepFlights: seed 3, lockstep timeout 10 s)."""
    sc = load_scenario(ROOT / "config" / "scenarios" / "a.yaml")
    mission = []
    for out, res in (lockstep_a.cli(1), lockstep_a.fork()):
        assert res.companion_exit == 0 and res.vehicle_exit == 0
        assert res.summary["vehicle"]["lockstep_timeouts"] == 0
        t = read_csv_columns(out / "vehicle" / "truth.csv")
        sel = (t["t_s"] >= 0.0) & (t["t_s"] <= sc.duration_s + 1e-9)
        mission.append({k: v[sel] for k, v in t.items() if k != "time_boot_ms"})
    a, b = mission
    assert list(a) == list(b) and len(a["t_s"]) == int(round(sc.duration_s * 1000)) + 1
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)

"""``companion demo`` and signals, as a terminal sends them: Ctrl-C goes to the whole foreground process group.

The demo shields its children (their own sessions), passes the signal to the companion, which holds the
vehicle and writes its logs, and only then stops the vehicle, which writes its truth log; it exits 130 / 143.
Also: the demo's exit code is its children's cause (3, ...), and --help lists every exit code.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.exit_codes import ExitCode
from companion.lab import demo as demo_cli

ROOT = Path(__file__).resolve().parents[1]


def _start_demo(out: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), MPLBACKEND="Agg")
    # a process group of its own, as a shell gives a foreground job
    return subprocess.Popen([sys.executable, "-m", "companion", "demo", "--realtime", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=out.parent,
                            start_new_session=True)


def _wait_for(pred, timeout_s: float, proc: subprocess.Popen) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.1)
    return False


def _interrupt_mid_flight(tmp_path: Path, sig: int, to_group: bool) -> tuple[int, Path, str]:
    out = tmp_path / "run"
    proc = _start_demo(out)
    try:
        clog = out / "companion.log"
        started = _wait_for(lambda: clog.exists() and b"mission start" in clog.read_bytes(), 180.0, proc)
        assert started, f"no mission start; rc {proc.poll()}"
        steps_seen = _wait_for(lambda: (out / "vehicle.log").exists(), 10.0, proc)
        assert steps_seen
        time.sleep(1.0)  # about a second into the 12 s mission (real time)
        assert proc.poll() is None, "the demo ended before it could be interrupted"
        if to_group:
            os.killpg(proc.pid, sig)
        else:
            os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=120)
        return proc.returncode, out, err.decode(errors="replace")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the children die with it (PR_SET_PDEATHSIG)
            proc.wait(timeout=10)


def setpoint_count(tlog: Path) -> int:
    """SET_ATTITUDE_TARGET frames in a .tlog, read with pymavlink."""
    from pymavlink import mavutil

    conn, n = mavutil.mavlink_connection(str(tlog), dialect="common"), 0
    while (msg := conn.recv_msg()) is not None:
        n += msg.get_type() == "SET_ATTITUDE_TARGET"
    conn.close()
    return n


def _check_clean_hold(out: Path, sig_name: str) -> None:
    for f in ("companion/steps.csv", "companion/summary.json", "vehicle/truth.csv", "vehicle/truth_summary.json",
              "summary.json", "companion.log", "vehicle.log"):
        assert (out / f).is_file(), f
    comp = json.loads((out / "companion/summary.json").read_text())
    assert comp["exit_reason"].startswith("stop requested"), comp["exit_reason"]
    assert comp["steps"] > 0
    truth = json.loads((out / "vehicle/truth_summary.json").read_text())
    assert truth["collided"] is False
    merged = json.loads((out / "summary.json").read_text())
    assert merged["interrupted"] == sig_name and merged["clearance_source"] == "truth"
    assert merged["vehicle_exit_code"] == 0
    vlog = (out / "vehicle.log").read_text()
    # the vehicle was handed over (hold) before it was stopped, and the terminal's signal never reached it
    hold_at, stop_at = vlog.find("-> HOLD"), vlog.find("stopped (SIGTERM)")
    assert 0 <= hold_at < stop_at, vlog[-1500:]
    assert "SIGINT" not in vlog
    # both sides' console logs and .tlogs, flushed: every setpoint the companion sent is in both .tlogs
    for f in ("companion/console.log", "vehicle/console.log"):
        assert b"mission start" in (out / f).read_bytes(), f
    assert setpoint_count(out / "companion/companion.tlog") == comp["setpoints_sent"] == truth["accepted_setpoints"]
    assert setpoint_count(out / "vehicle/vehicle.tlog") == comp["setpoints_sent"]


@pytest.mark.integration
@pytest.mark.timeout(400)
def test_ctrl_c_to_the_process_group_holds_keeps_both_logs_and_exits_130(tmp_path):
    rc, out, err = _interrupt_mid_flight(tmp_path, signal.SIGINT, to_group=True)
    assert rc == ExitCode.INTERRUPTED == 130, err
    _check_clean_hold(out, "SIGINT")


@pytest.mark.integration
@pytest.mark.timeout(400)
def test_sigterm_to_the_demo_holds_keeps_both_logs_and_exits_143(tmp_path):
    rc, out, err = _interrupt_mid_flight(tmp_path, signal.SIGTERM, to_group=False)
    assert rc == ExitCode.TERMINATED == 143, err
    _check_clean_hold(out, "SIGTERM")


def test_child_cause_passes_the_childs_code_on():
    assert demo_cli.child_cause(3) == 3 and demo_cli.child_cause(7) == 7 and demo_cli.child_cause(1) == 1
    for rc in (None, 0, -9, -15, 8, 130, 255):
        assert demo_cli.child_cause(rc) == ExitCode.PROCESS


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_a_vehicle_configuration_error_is_exit_3_not_8(tmp_path, capsys):
    bad = tmp_path / "vehicle.yaml"
    bad.write_text("vehicle:\n  mass_kg: -1.0\n")
    rc = demo_cli.main(["--vehicle-config", str(bad), "--out", str(tmp_path / "o"), "--timeout", "60"])
    assert rc == ExitCode.CONFIG
    assert "mass_kg" in capsys.readouterr().err


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_a_companion_configuration_error_is_exit_3_not_8(tmp_path, capsys):
    bad = tmp_path / "companion.yaml"
    bad.write_text("link: {connect: 42}\n")
    rc = demo_cli.main(["--config", str(bad), "--out", str(tmp_path / "o"), "--timeout", "60"])
    assert rc == ExitCode.CONFIG, capsys.readouterr().err


def test_help_lists_every_exit_code(capsys):
    with pytest.raises(SystemExit):
        demo_cli.main(["--help"])
    text = capsys.readouterr().out
    listed = {int(line.split()[0]) for line in text.split("exit codes:")[1].splitlines() if line.strip()[:1].isdigit()}
    assert listed == {int(c) for c in ExitCode}


def test_a_closed_stderr_does_not_end_the_demo(monkeypatch):
    # Ctrl-C reaches the whole foreground group: a pipe reader of the demo's stderr (| tee) dies with it, and the
    # demo's next progress line must not raise out of its signal handler or the flight loop
    import io

    class Broken(io.TextIOBase):
        def write(self, _s):
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(sys, "stderr", Broken())
    demo_cli._note("mission start")  # no exception
    closed = io.StringIO()
    closed.close()
    monkeypatch.setattr(sys, "stderr", closed)
    demo_cli._note("companion ended")  # ValueError: I/O operation on closed file, swallowed

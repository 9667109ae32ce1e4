"""``companion demo`` starts the vehicle once the companion is ready (its "waiting for HEARTBEAT" line: the
udpin port is bound), not after a fixed sleep; a companion that dies or never gets ready is a clear error.

The children here are stand-ins (a few lines of Python each) so that the start-up order is what is tested,
in a second or two, without a flight."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.config import load_scenario
from companion.lab import demo

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "config" / "scenarios" / "a.yaml"


def _fake(script: str) -> list[str]:
    return [sys.executable, "-c", script]


def _companion(delay_s: float, *, ready: bool = True, exit_code: int | None = None) -> list[str]:
    """A stand-in that prints the companion's readiness line after ``delay_s`` (or exits with ``exit_code``)."""
    lines = ["import sys, time", f"time.sleep({delay_s})"]
    if exit_code is not None:
        lines.append(f"print('configuration error', flush=True); sys.exit({exit_code})")
    elif ready:
        lines.append("print('INFO companion.runtime.lifecycle: link open: waiting for HEARTBEAT from 1/1', "
                     "flush=True)")
    lines.append("time.sleep(60)")
    return _fake("; ".join(lines))


class _Spawned:
    """The demo's ``spawn`` hook: subprocess.Popen, recording for each child whether the companion's log held
    its readiness line at the moment the child was started."""

    def __init__(self, clog: Path):
        self.clog = clog
        self.started: list[tuple[str, bool]] = []
        self.procs: list[subprocess.Popen] = []

    def __call__(self, cmd, **kw):
        text = self.clog.read_bytes() if self.clog.exists() else b""
        self.started.append((cmd[-1], demo.COMPANION_READY in text))
        p = subprocess.Popen(cmd, **kw)  # start_new_session=True: each its own group
        self.procs.append(p)
        return p

    def kill_all(self):
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
            p.wait(timeout=10)


def _start(tmp_path, companion_cmd, **kw):
    """demo._start with the two children replaced by stand-ins; returns (spawned, flight or the DemoError)."""
    opts = dataclasses.replace(demo.DemoOptions(scenario_path=SCEN, out_dir=tmp_path / "out"), **kw)
    plan = demo._plan(opts, load_scenario(SCEN))
    spawned = _Spawned(plan.clog)
    opts = dataclasses.replace(opts, spawn=spawned)
    plan = dataclasses.replace(plan, vehicle_cmd=_fake("import time; time.sleep(60)") + ["vehicle"],
                               companion_cmd_for=lambda _out: companion_cmd + ["companion"])
    with open(plan.vlog, "wb") as vfh, open(plan.clog, "wb") as cfh, open(plan.rlog, "wb") as rfh:
        try:
            return spawned, demo._start(opts, plan, vfh, cfh, rfh, time.monotonic())
        except demo.DemoError as exc:
            return spawned, exc
        finally:
            spawned.alive_after_start = [p.poll() is None for p in spawned.procs]
            spawned.kill_all()


@pytest.mark.timeout(60)
def test_the_vehicle_starts_only_once_the_companion_is_ready(tmp_path):
    spawned, fl = _start(tmp_path, _companion(1.0))  # ready 1 s after its start (the old fixed sleep: 0.3 s)
    assert not isinstance(fl, demo.DemoError), fl
    assert spawned.started == [("companion", False), ("vehicle", True)]


@pytest.mark.timeout(60)
def test_a_companion_that_dies_before_it_is_ready_is_reported_with_its_own_code(tmp_path):
    spawned, err = _start(tmp_path, _companion(0.8, exit_code=3))
    assert isinstance(err, demo.DemoError), err
    assert err.code == 3 and "companion exited at start with code 3" in str(err)
    assert "configuration error" in str(err)  # its log's tail
    assert [name for name, _ in spawned.started] == ["companion"]  # no vehicle was started


@pytest.mark.timeout(60)
def test_a_companion_that_never_gets_ready_times_out_and_is_stopped(tmp_path):
    spawned, err = _start(tmp_path, _companion(0.0, ready=False), ready_timeout_s=1.5)
    assert isinstance(err, demo.DemoError), err
    assert err.code == demo.ExitCode.PROCESS
    assert "companion was not ready within 1.5 s" in str(err) and "waiting for HEARTBEAT" in str(err)
    assert [name for name, _ in spawned.started] == ["companion"]
    assert spawned.alive_after_start == [False]  # the demo stopped it


@pytest.mark.timeout(120)
def test_a_forked_companion_logs_its_readiness_line_whatever_the_parent_s_logging(tmp_path, monkeypatch):
    """The campaign's fork mode: the parent's root logger (here pytest's capture handlers, at WARNING) is not the
    child's; a forked ``companion fly`` logs its start-up stages to its own output as the exec'd one does, so
    that demo's readiness wait sees "waiting for HEARTBEAT" (it did not: the child's INFO lines were dropped)."""
    import logging

    from companion.lab.spawn import ForkedProcess, fork_popen

    monkeypatch.setattr(logging.getLogger(), "level", logging.WARNING)
    port = demo.free_udp_port()
    log = tmp_path / "companion.log"
    cmd = demo._python_cmd("companion.cli") + ["fly", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", str(SCEN),
                                               "--out", str(tmp_path / "c"), "--no-tlog",
                                               "--set", "session.heartbeat_timeout_s=1"]
    with open(log, "wb") as fh:
        p = fork_popen(cmd, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
        assert isinstance(p, ForkedProcess)
        try:
            assert p.wait(timeout=100) == demo.ExitCode.NO_HEARTBEAT
        finally:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    assert demo.COMPANION_READY in log.read_bytes(), log.read_text()[-2000:]

"""Hand-shake fixes: TEMPORARILY_REJECTED is retried with back-off for session.retry_rejected_s (a vehicle
that wants seconds of setpoints before OFFBOARD), then refused; and the real-time scheduling option, its
success path (we may run as root) and its refusal path (an unprivileged process)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from companion.exit_codes import ExitCode
from companion.mavlink.session import OffboardSession, SessionError
from companion.mavlink.telemetry import VehicleHeartbeat
from companion.runtime.realtime import RealtimeRequest, apply_realtime

ROOT = Path(__file__).resolve().parents[1]
HOLD = VehicleHeartbeat(0x81, (4 << 16) | (3 << 24), 3, True, 4, 3, 12, 2)
OFFBOARD = VehicleHeartbeat(0x81, 6 << 16, 4, True, 6, 0, 12, 2)


class ScriptedVehicle:
    """A fake link + pump: rejects DO_SET_MODE with TEMPORARILY_REJECTED until ``ready_at_s`` (fake clock),
    then accepts it and shows OFFBOARD in its next HEARTBEAT."""

    def __init__(self, ready_at_s: float) -> None:
        self.t = 0.0
        self.ready_at_s = ready_at_s
        self.sent: list[float] = []
        self.session: OffboardSession | None = None
        self._answer: int | None = None

    def clock(self) -> float:
        return self.t

    def command_long(self, command: int, *params: float) -> None:
        self.sent.append(self.t)
        self._answer = 0 if self.t >= self.ready_at_s else 1

    def pump(self, timeout_s: float) -> None:
        self.t += timeout_s
        s = self.session
        if self._answer is not None:
            s.on_command_ack(176, self._answer)
            s.on_heartbeat(OFFBOARD if self._answer == 0 else HOLD, self.t)
            self._answer = None


def _session(vehicle: ScriptedVehicle, retry_s: float) -> OffboardSession:
    s = OffboardSession(vehicle, vehicle.pump, vehicle.clock, 2.0, 3, retry_rejected_s=retry_s)  # type: ignore[arg-type]
    vehicle.session = s
    s.on_heartbeat(HOLD, 0.0)
    return s


def test_temporarily_rejected_is_retried_with_back_off_until_the_vehicle_is_ready():
    v = ScriptedVehicle(ready_at_s=3.0)
    s = _session(v, retry_s=5.0)
    s.set_offboard()
    assert s.vehicle.heartbeat.offboard
    gaps = [b - a for a, b in zip(v.sent, v.sent[1:])]
    assert len(v.sent) > 3  # more than the three attempts a non-answering vehicle gets
    assert gaps == sorted(gaps) and gaps[-1] <= 1.0 + 0.1  # back-off grows, capped at 1 s (+ the wait's step)
    assert v.sent[-1] >= 3.0


def test_temporarily_rejected_beyond_the_configured_time_is_a_refusal():
    v = ScriptedVehicle(ready_at_s=1e9)
    s = _session(v, retry_s=2.0)
    with pytest.raises(SessionError) as e:
        s.set_offboard()
    assert e.value.code == ExitCode.REFUSED and "TEMPORARILY_REJECTED" in str(e.value)
    assert "session.retry_rejected_s = 2" in str(e.value)
    assert 2.0 <= v.t <= 2.0 + 1.0 + 0.1


def test_no_retry_time_refuses_at_the_first_rejection():
    v = ScriptedVehicle(ready_at_s=1e9)
    s = _session(v, retry_s=0.0)
    with pytest.raises(SessionError):
        s.set_offboard()
    assert len(v.sent) == 1


def _sleeper():
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], start_new_session=True)


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root or CAP_SYS_NICE")
def test_realtime_success_puts_the_process_under_sched_fifo_and_pins_it():
    proc = _sleeper()
    try:
        st = apply_realtime(RealtimeRequest(priority=10, cpu=0), pid=proc.pid)
        assert st["policy"] == "SCHED_FIFO" and st["priority"] == 10 and st["cpu"] == 0 and not st["refused"]
        assert os.sched_getscheduler(proc.pid) == os.SCHED_FIFO
        assert os.sched_getparam(proc.pid).sched_priority == 10
        assert os.sched_getaffinity(proc.pid) == {0}
    finally:
        os.killpg(proc.pid, 9)
        proc.wait()


def test_realtime_refused_is_one_line_and_the_process_goes_on(tmp_path):
    """An unprivileged process (uid 65534, RLIMIT_RTPRIO 0) asking for SCHED_FIFO and mlockall: refused,
    one warning line each, exit normally at normal scheduling."""
    code = (
        "import os, resource, logging, sys, ctypes, ctypes.util\n"
        "from companion.runtime.realtime import RealtimeRequest, apply_realtime\n"
        "resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))\n"
        "resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))\n"
        "if os.geteuid() == 0:\n"
        "    os.setgid(65534); os.setuid(65534)\n"
        "logging.basicConfig(level=logging.INFO, stream=sys.stdout, format='%(levelname)s %(message)s')\n"
        "st = apply_realtime(RealtimeRequest(priority=20, lock_memory=True))\n"
        "print('STATUS', st['policy'], len(st['refused']), os.sched_getscheduler(0) == os.SCHED_OTHER)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd="/",
                         timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert "STATUS normal 2 True" in lines
    warnings = [ln for ln in lines if ln.startswith("WARNING real time refused")]
    assert len(warnings) == 2 and "SCHED_FIFO priority 20" in warnings[0] and "mlockall" in warnings[1]


def test_fly_refuses_a_priority_out_of_range_before_opening_anything(capsys):
    from companion.cli.fly import main

    rc = main(["--scenario", str(ROOT / "config" / "scenarios" / "a.yaml"), "--out", "/nonexistent/x",
               "--rt-priority", "100"])
    assert rc == ExitCode.USAGE and "--rt-priority 100: must be in [0, 99]" in capsys.readouterr().err


def test_the_realtime_config_section_is_validated(tmp_path):
    import yaml

    from companion.config.companion import load_companion_config
    from companion.config.errors import ConfigError

    data = yaml.safe_load((ROOT / "config" / "companion.yaml").read_text())
    assert load_companion_config(ROOT / "config" / "companion.yaml").realtime.priority == 0  # off by default
    data["realtime"] = {"priority": 40, "cpu": 0, "lock_memory": True}
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(data))
    rt = load_companion_config(p).realtime
    assert (rt.priority, rt.cpu, rt.lock_memory) == (40, 0, True)
    data["realtime"] = {"priority": 120}
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="realtime.priority"):
        load_companion_config(p)
    data["realtime"] = {"prio": 5}
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="prio"):
        load_companion_config(p)

"""Session tests: `companion fly` and the bundled vehicle as two real processes on loopback UDP.

Each test ends in the documented state and exit code (companion/runtime/flight.py) with a clear message;
the vehicle's own truth_summary.json says what state the vehicle was left in.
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
import yaml

from companion.exit_codes import ExitCode
import procgroups
from procgroups import wait_for_text
from sim_vehicle.testing import free_udp_port, vehicle_command

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "config" / "scenarios"

pytestmark = [pytest.mark.integration]

# Start-up of the companion under load can take seconds (imports); the vehicle is started when the companion
# says it listens, not after a fixed sleep.
READY_TIMEOUT_S = 60.0


def _config(tmp_path: Path, **overrides: dict) -> Path:
    data = yaml.safe_load((ROOT / "config" / "companion.yaml").read_text())
    for section, values in overrides.items():
        data[section].update(values)
    p = tmp_path / "companion.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


class Run:
    def __init__(self, tmp_path: Path, scenario: str = "a", *, vehicle: tuple[str, ...] | None = ("--lockstep",),
                 config: Path | None = None, companion_args: tuple[str, ...] = ()) -> None:
        self.tmp = tmp_path
        self.port = free_udp_port()
        self.cdir, self.vdir = tmp_path / "companion", tmp_path / "vehicle"
        self.scenario = SCEN / f"{scenario}.yaml"
        cmd = [sys.executable, "-m", "companion.cli", "fly", "--connect", f"udpin:127.0.0.1:{self.port}",
               "--scenario", str(self.scenario), "--out", str(self.cdir), *companion_args]
        if config is not None:
            cmd += ["--config", str(config)]
        self.clog = tmp_path / "companion.log"
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        groups = procgroups.ACTIVE[-1]  # killed with its group at teardown, also on failure or timeout
        with open(self.clog, "wb") as fh:
            self.companion = groups.start(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT, env=env)
        self.vehicle = None
        if vehicle is not None:
            if not wait_for_text(self.clog, "waiting for HEARTBEAT", READY_TIMEOUT_S, self.companion):
                raise AssertionError(f"the companion never said it listens:\n{self.log()}")
            self.vdir.mkdir(parents=True, exist_ok=True)
            with open(self.vdir / "vehicle.log", "wb") as vfh:
                self.vehicle = groups.start(
                    vehicle_command(self.scenario, f"udpout:127.0.0.1:{self.port}", self.vdir, "--seed", "3",
                                    "--duration", "60", *vehicle),
                    stdout=vfh, stderr=subprocess.STDOUT, cwd=ROOT, env=env)

    def wait_log(self, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.clog.read_text(errors="replace"):
                return
            if self.companion.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"{text!r} not in the companion log:\n{self.log()}")

    def finish(self, timeout_s: float = 60.0) -> int:
        try:
            rc = self.companion.wait(timeout_s)
        finally:
            if self.companion.poll() is None:
                self.companion.kill()
                self.companion.wait()
            if self.vehicle is not None:
                if self.vehicle.poll() is None:
                    self.vehicle.send_signal(signal.SIGTERM)
                try:
                    self.vehicle.wait(20)
                except subprocess.TimeoutExpired:
                    self.vehicle.kill()
                    self.vehicle.wait()
        return rc

    def log(self) -> str:
        return self.clog.read_text(errors="replace")

    def summary(self) -> dict:
        return json.loads((self.cdir / "summary.json").read_text())

    def truth(self) -> dict:
        return json.loads((self.vdir / "truth_summary.json").read_text())


@pytest.mark.timeout(60)
def test_refused_arming_exits_refused_and_leaves_the_vehicle_disarmed(tmp_path):
    r = Run(tmp_path, vehicle=("--lockstep", "--inject", "refuse_arm"))
    rc = r.finish()
    out = r.log()
    assert rc == ExitCode.REFUSED, out
    assert "arming refused by the vehicle: COMMAND_ACK DENIED" in out
    assert "refuse_arm" in out  # the vehicle's STATUSTEXT reason is passed on
    s = r.summary()
    assert s["exit_code"] == ExitCode.REFUSED and s["steps"] == 0 and s["mission_start_time_boot_ms"] is None
    t = r.truth()
    assert t["final_armed"] is False and t["final_mode"] != "OFFBOARD"


@pytest.mark.timeout(60)
def test_refused_offboard_exits_refused_and_disarms_again(tmp_path):
    r = Run(tmp_path, vehicle=("--lockstep", "--inject", "refuse_mode"))
    rc = r.finish()
    out = r.log()
    assert rc == ExitCode.REFUSED, out
    assert "switch to OFFBOARD refused by the vehicle: COMMAND_ACK DENIED" in out
    t = r.truth()
    assert t["final_armed"] is False, "the companion armed it and must disarm it again"
    assert t["final_mode"] != "OFFBOARD" and t["accepted_setpoints"] > 0  # it streamed, and was refused


@pytest.mark.timeout(60)
@pytest.mark.parametrize("fault,missing", [("mute_position", "LOCAL_POSITION_NED"), ("mute_attitude", "ATTITUDE")])
def test_missing_telemetry_stream_exits_telemetry_and_never_arms(tmp_path, fault, missing):
    cfg = _config(tmp_path, session={"telemetry_timeout_s": 1.5})
    r = Run(tmp_path, vehicle=("--lockstep", "--inject", fault), config=cfg)
    rc = r.finish()
    out = r.log()
    assert rc == ExitCode.TELEMETRY, out
    assert f"telemetry missing: no {missing} from vehicle 1/1" in out
    t = r.truth()
    assert t["final_armed"] is False and t["final_mode"] != "OFFBOARD"


@pytest.mark.timeout(30)
def test_no_vehicle_exits_no_heartbeat(tmp_path):
    cfg = _config(tmp_path, session={"heartbeat_timeout_s": 1.0})
    r = Run(tmp_path, vehicle=None, config=cfg)
    rc = r.finish()
    assert rc == ExitCode.NO_HEARTBEAT, r.log()
    assert f"no HEARTBEAT from vehicle 1/1 on udpin:127.0.0.1:{r.port} within 1 s" in r.log()


@pytest.mark.timeout(120)
def test_vehicle_going_silent_in_flight_trips_the_telemetry_watchdog(tmp_path):
    # Real time, so that the silence (1 s of wall time after mission start, whatever the start-up took on a
    # loaded machine) falls inside the 12 s mission.
    r = Run(tmp_path, vehicle=("--realtime", "--inject", "silence_after_mission_s=1"))
    r.wait_log("mission start", 60)
    rc = r.finish()
    out = r.log()
    assert rc == ExitCode.WATCHDOG, out
    assert "watchdog: telemetry stale: no ATTITUDE for" in out
    assert "STATUSTEXT: companion: abort: telemetry stale" in out
    s = r.summary()
    assert 0 < s["steps"] < 12 * 250
    # Streaming stopped at once: nothing after the abort was answered (the vehicle went silent first).
    assert s["exit_code"] == ExitCode.WATCHDOG


@pytest.mark.timeout(120)
def test_lost_heartbeat_trips_its_own_watchdog(tmp_path):
    # Telemetry staleness set beyond the heartbeat limit: the lost heartbeat is what the companion reports.
    cfg = _config(tmp_path, watchdog={"telemetry_stale_s": 10.0, "heartbeat_lost_s": 1.5})
    r = Run(tmp_path, vehicle=("--realtime", "--inject", "silence_after_mission_s=1"), config=cfg)
    r.wait_log("mission start", 60)
    rc = r.finish()
    assert rc == ExitCode.WATCHDOG, r.log()
    assert "watchdog: vehicle heartbeat lost for" in r.log()


@pytest.mark.timeout(60)
def test_sigterm_in_flight_switches_to_hold_and_exits_143(tmp_path):
    r = Run(tmp_path, vehicle=("--realtime",))
    r.wait_log("mission start", 20)
    time.sleep(1.0)
    r.companion.send_signal(signal.SIGTERM)
    rc = r.finish()
    out = r.log()
    assert rc == ExitCode.TERMINATED, out  # 143: stopped after a clean hold, not a completed mission
    assert "stop requested (SIGINT/SIGTERM): switched to hold, streaming stopped" in out
    assert "-> switch to hold (AUTO.LOITER)" in out
    t = r.truth()
    assert t["final_mode"] == "HOLD" and t["failsafes"] == 0  # hold by request, not by offboard loss
    assert 0 < r.summary()["steps"] < 12 * 250


@pytest.mark.timeout(60)
def test_sigint_before_the_vehicle_is_heard_exits_130(tmp_path):
    r = Run(tmp_path, vehicle=None)
    r.wait_log("waiting for HEARTBEAT", READY_TIMEOUT_S)  # its signal handlers are in place: readiness, not a sleep
    r.companion.send_signal(signal.SIGINT)
    rc = r.finish()
    assert rc == ExitCode.INTERRUPTED, r.log()  # 130
    assert "stop requested (SIGINT/SIGTERM): vehicle never heard: nothing to hold, streaming stopped" in r.log()


@pytest.mark.timeout(60)
def test_sigterm_after_the_flight_ended_keeps_the_flights_exit_code(tmp_path):
    # The race the fuzz test met in CI: the flight ends by itself (here: no vehicle, exit 4), and a SIGTERM lands
    # while the process prints its summary and shuts down. It must exit with the flight's code, not die of the
    # signal (-15) with its handlers already gone.
    cfg = _config(tmp_path, session={"heartbeat_timeout_s": 0.5})
    r = Run(tmp_path, vehicle=None, config=cfg)
    assert wait_for_text(r.clog, "(exit 4 NO_HEARTBEAT)", READY_TIMEOUT_S, r.companion), r.log()
    r.companion.send_signal(signal.SIGTERM)
    rc = r.finish()
    assert rc == ExitCode.NO_HEARTBEAT, (rc, r.log())  # 4


@pytest.mark.timeout(90)
def test_end_action_land_holds_then_lands_and_waits_for_disarm(tmp_path):
    cfg = _config(tmp_path, session={"end_action": "land", "land_timeout_s": 60.0})
    # Lockstep while we stream; once streaming stops the vehicle runs at 20x so the descent is quick.
    r = Run(tmp_path, vehicle=("--lockstep", "--speedup", "20"), config=cfg)
    rc = r.finish(timeout_s=80)
    out = r.log()
    assert rc == ExitCode.OK, out
    assert out.index("-> switch to hold (AUTO.LOITER)") < out.index("-> switch to AUTO.LAND")
    assert "mission complete; end action land confirmed" in out
    t = r.truth()
    assert t["final_mode"] == "LAND" and t["final_armed"] is False and not t["collided"]


def _vehicle_config(tmp_path: Path, **sections: dict) -> Path:
    data = yaml.safe_load((ROOT / "config" / "vehicle.yaml").read_text())
    for section, values in sections.items():
        data[section].update(values)
    p = tmp_path / "vehicle.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.mark.timeout(60)
def test_message_interval_is_set_and_the_rate_it_gives_is_verified(tmp_path):
    # The vehicle starts with LOCAL_POSITION_NED at 50 Hz; the companion asks for 250 Hz and gets it.
    vcfg = _vehicle_config(tmp_path, sensors={"position_rate_hz": 50.0})
    r = Run(tmp_path, vehicle=("--lockstep", "--config", str(vcfg), "--inject", "refuse_arm"))
    rc = r.finish()
    out = r.log()
    assert rc == ExitCode.REFUSED, out  # it got as far as arming: the rates were accepted
    assert "LOCAL_POSITION_NED rate 250.0 Hz (vehicle clock)" in out


@pytest.mark.timeout(60)
def test_a_vehicle_that_cannot_give_the_rate_is_refused_with_telemetry_exit(tmp_path):
    vcfg = _vehicle_config(tmp_path, timing={"control_rate_hz": 100.0},
                           sensors={"position_rate_hz": 100.0, "attitude_rate_hz": 100.0})
    r = Run(tmp_path, vehicle=("--lockstep", "--config", str(vcfg)))
    rc = r.finish()
    out = r.log()
    assert rc == ExitCode.TELEMETRY, out
    assert "telemetry too slow: ATTITUDE at 100.0 Hz on the vehicle clock, need >= 200.0 Hz" in out
    assert r.truth()["final_armed"] is False

"""``companion demo``: the bundled vehicle and the companion, two processes on loopback, one scenario.

Orchestrates a loopback flight: the bundled vehicle and the companion as two real processes.

The two meet only over MAVLink (UDP on 127.0.0.1). This module starts them, watches them, stops them,
and merges the companion's summary with the vehicle's ground truth: every safety figure in the merged
summary (``min_clearance_m``, ``collided``, tracking errors) comes from the vehicle's truth log.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from companion.config.scenario import Scenario
from companion.lab.metrics import (
    reference_safe_mask,
    settle_time_s,
    tracking_error_median_where_safe_m,
    tracking_error_where_safe_m,
)
import argparse
from companion.config import ConfigError, load_scenario
from companion.exit_codes import ExitCode, help_epilog
from companion.resources import config_path
from sim_vehicle.errors import VehicleConfigError

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SCENARIO = config_path("scenarios/a.yaml")


class DemoError(RuntimeError):
    """The demo could not run: a port was taken, a process died or hung. The message says which.

    ``code`` is the exit code ``companion demo`` ends with: the child's own cause when a child ended with one
    of the ExitCode values 1..7 (a configuration error 3, a watchdog abort 7, ...), else ExitCode.PROCESS."""

    def __init__(self, message: str, code: int = ExitCode.PROCESS) -> None:
        super().__init__(message)
        self.code = int(code)


def child_cause(rc: int | None) -> int:
    """A child's exit code as the demo's: its own cause if it is one of 1..7, else 8 (killed, hung, unknown)."""
    if rc is not None and int(ExitCode.FAILURE) <= rc <= int(ExitCode.WATCHDOG):
        return int(rc)
    return int(ExitCode.PROCESS)


COMPANION_READY = b"waiting for HEARTBEAT"  # companion fly's "link open" stage: its link is open (bound)
RELAY_READY = b"relay: listening"  # sim_vehicle.relay, once its sockets are bound


@dataclass
class DemoOptions:
    scenario_path: Path
    out_dir: Path
    realtime: bool = False
    cbf: bool = True
    seed: int = 1
    port: int | None = None
    timeout_s: float = 180.0
    companion_config: Path | None = None
    controller_config: Path | None = None
    vehicle_config: Path | None = None
    extra_vehicle_args: list[str] = field(default_factory=list)
    extra_companion_args: list[str] = field(default_factory=list)
    # Link impairment: when not None, a ``python -m sim_vehicle.relay`` process sits between the two with
    # these arguments (e.g. ["--loss", "0.05", "--seed", "3"]); its counters go to OUT/relay.json.
    relay_args: list[str] | None = None
    # Kill -9 the companion this many wall seconds after it logged its mission start (= mission time in
    # real-time mode) and start a new one on the same port, writing to OUT/companion-restart.
    restart_at_s: float | None = None
    # A companion that ends with a non-zero code (a watchdog abort) is a result, not a demo failure.
    allow_companion_failure: bool = False
    # Keep the vehicle running this long (wall) after the last companion exited: what happens next counts.
    linger_s: float = 0.0
    # "udp" (PX4 SITL's onboard link: the vehicle sends to the companion's udpin port) or "tcp" (ArduPilot SITL:
    # the vehicle serves tcpin, the companion connects with tcp:)
    transport: str = "udp"
    # how the processes start: None = subprocess.Popen (a fresh interpreter each); the campaign passes
    # companion.lab.spawn.fork_popen (a fork of a worker that has imported everything already)
    spawn: Callable[..., Any] | None = None
    # draw OUT/plots/*.png (about 2 s of matplotlib a run: a campaign, which keeps only the figures, does not)
    plots: bool = True
    # each side writes a .tlog of its link (OUT/companion/companion.tlog, OUT/vehicle/vehicle.tlog); False: --no-tlog
    tlog: bool = True
    # one line per stage (children started, mission start, companion ended, outputs written); None: silent
    progress: Callable[[str], None] | None = None
    # Polled while the flight runs: a signal number once SIGINT/SIGTERM reached the demo, else None. The demo
    # then forwards it to the companion (which holds the vehicle and writes its logs), waits up to
    # ``handover_timeout_s`` for it to end, and only then stops the vehicle (which writes its truth log).
    stop_signal: Callable[[], int | None] | None = None
    handover_timeout_s: float = 30.0
    # Start-up readiness: the vehicle starts once the companion has printed COMPANION_READY (its udpin port is
    # bound) and the relay RELAY_READY; a child not ready within this many wall seconds is an error (exit 8).
    ready_timeout_s: float = 60.0


@dataclass
class DemoResult:
    summary: dict
    out_dir: Path
    vehicle_exit: int
    companion_exit: int
    wall_time_s: float
    plots: list[Path]
    restart: dict | None = None
    relay: dict | None = None
    interrupted: int | None = None  # the signal that stopped the flight early


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def check_udp_port_free(port: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            raise DemoError(f"UDP port 127.0.0.1:{port} is taken ({exc.strerror}); choose another with --port") from None


def _python_cmd(entry: str) -> list[str]:
    # ``-c`` keeps the children independent of console scripts being on PATH
    return [sys.executable, "-c", f"import sys; from {entry} import main; sys.exit(main(sys.argv[1:]))"]


def _own_session_child() -> None:
    """In each child before exec: die with the demo (SIGTERM when the demo's process ends, even by SIGKILL).

    The children also get a session of their own (``start_new_session``), so the terminal's Ctrl-C (SIGINT to
    the foreground process group) reaches only the demo, which stops them in order: the companion first (it
    holds the vehicle), the vehicle after it."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG (Linux)
    except (OSError, AttributeError):
        pass


def _spawn(cmd: list[str], out, env: dict, cwd: Path, popen: Callable[..., Any] | None = None) -> subprocess.Popen:
    """Start one child (``popen``: subprocess.Popen, or the campaign's fork_popen) in a session of its own."""
    return (popen or subprocess.Popen)(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=cwd,
                                       start_new_session=True, preexec_fn=_own_session_child)


def _tail(path: Path, lines: int = 15) -> str:
    try:
        text = path.read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(text[-lines:])


def _stop(proc: subprocess.Popen, timeout_s: float) -> int | None:
    if proc.poll() is not None:
        return proc.returncode
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)
        return None


def read_csv_columns(path: Path) -> dict[str, np.ndarray]:
    """Read a CSV with a header into float columns (non-numeric cells become NaN)."""
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    cols: dict[str, np.ndarray] = {}
    whole = rows and all(len(r) == len(header) for r in rows)
    by_col = list(zip(*rows)) if whole else []
    for i, name in enumerate(header):
        if whole:
            try:  # a column of numbers, converted at once (every truth and step column but 'mode')
                cols[name] = np.array(list(map(float, by_col[i])), dtype=float)
                continue
            except ValueError:
                pass
        vals = np.empty(len(rows))
        for j, r in enumerate(rows):
            try:
                vals[j] = float(r[i])
            except (ValueError, IndexError):
                vals[j] = math.nan
        cols[name] = vals
    return cols


def truth_metrics(scenario: Scenario, truth: dict[str, np.ndarray], reference) -> dict:
    """Tracking figures from the vehicle's truth log over the mission (0 <= t <= duration)."""
    t = truth["t_s"]
    sel = (t >= 0.0) & (t <= scenario.duration_s + 1e-9)
    t = t[sel]
    p = np.stack([truth["x_m"][sel], truth["y_m"][sel]], axis=1)
    ref = np.array([reference.sample(float(ti)).position_m for ti in t]) if t.size else np.zeros((0, 2))
    err = np.hypot(p[:, 0] - ref[:, 0], p[:, 1] - ref[:, 1]) if t.size else np.zeros(0)
    out: dict = {
        "final_error_m": float(err[-1]) if err.size else None,
        "max_error_m": float(err.max()) if err.size else None,
    }
    if scenario.reference.type == "setpoint":
        out["settle_time_s"] = settle_time_s(t, err, 0.05)
    else:
        out["settle_time_s"] = None
        centers = {
            o.id: np.stack([truth[f"obs_{o.id}_x_m"][sel], truth[f"obs_{o.id}_y_m"][sel]], axis=1)
            for o in scenario.obstacles
        }
        radii = {o.id: o.radius_m for o in scenario.obstacles}
        mask = reference_safe_mask(t, ref, centers, radii)
        out["tracking_error_where_safe_m"] = tracking_error_where_safe_m(err, mask)
        out["tracking_error_median_where_safe_m"] = tracking_error_median_where_safe_m(err, mask)
        out["tracking_safe_fraction"] = float(mask.mean()) if mask.size else 0.0
    return out


def _absolute_paths(opts: DemoOptions) -> DemoOptions:
    """The options with every path absolute: the children run in REPO_ROOT, not in the caller's directory."""
    def absolute(p: Path | None) -> Path | None:
        return None if p is None else Path(p).resolve()

    return replace(opts, out_dir=absolute(opts.out_dir), scenario_path=absolute(opts.scenario_path),
                   companion_config=absolute(opts.companion_config),
                   controller_config=absolute(opts.controller_config), vehicle_config=absolute(opts.vehicle_config))


@dataclass
class _Plan:
    """What run_demo starts and where each side writes (every path absolute)."""

    out: Path
    vdir: Path
    cdir: Path
    port: int
    vehicle_cmd: list[str]
    relay_cmd: list[str] | None
    companion_cmd_for: Callable[[Path], list[str]]
    env: dict
    vlog: Path
    clog: Path
    rlog: Path


@dataclass
class _Flight:
    """The children of one flight and what watching them found."""

    companion: Any
    vehicle: Any
    relay: Any
    procs: list
    cfh: Any  # the companion's log (the demo writes its own notes into it too)
    t_start: float
    cdir: Path  # the companion's --out (companion-restart after a restart)
    c_rc: int | None = None
    v_rc: int | None = None
    interrupted: int | None = None
    restart: dict | None = None
    mission_wall_s: float | None = None
    handover_deadline: float = math.inf
    announced_mission: bool = False
    next_look_s: float = 0.0


def run_demo(opts: DemoOptions, scenario: Scenario) -> DemoResult:
    """Plan the processes, start them, watch the flight, stop them in order (the companion first: it holds the
    vehicle), then check their exits and merge both sides' outputs."""
    opts = _absolute_paths(opts)
    plan = _plan(opts, scenario)
    say = opts.progress or (lambda _msg: None)
    t_start = time.monotonic()
    with open(plan.vlog, "wb") as vfh, open(plan.clog, "wb") as cfh, \
            (open(plan.rlog, "wb") if plan.relay_cmd else open(os.devnull, "wb")) as rfh:
        fl = _start(opts, plan, vfh, cfh, rfh, t_start)
        fl.announced_mission = opts.progress is None
        say(f"companion and vehicle started ({'real time' if opts.realtime else 'lockstep'}, {opts.transport} port "
            f"{plan.port}); logs in {plan.out}")
        try:
            _watch(opts, scenario, plan, fl, say)
        except BaseException:
            for p_ in fl.procs:
                _stop(p_, 5.0)
            raise
        say(f"companion ended (exit {fl.c_rc}); stopping the vehicle")
        fl.v_rc = _stop(fl.vehicle, 20.0)
        if fl.relay is not None:
            _stop(fl.relay, 10.0)
    wall = time.monotonic() - t_start
    if fl.interrupted is not None:
        return _interrupted_result(opts, scenario, fl.interrupted, fl.c_rc, fl.v_rc, wall, fl.restart, fl.cdir,
                                   plan.vdir)
    return _finish(opts, scenario, plan, fl, wall, say)


def _plan(opts: DemoOptions, scenario: Scenario) -> _Plan:
    """Ports and command lines: the vehicle, the companion (for a given --out), the relay when asked for."""
    out = opts.out_dir
    out.mkdir(parents=True, exist_ok=True)
    vdir = out / "vehicle"
    if opts.port is not None:
        check_udp_port_free(opts.port)
        port = opts.port
    else:
        port = free_udp_port()
    # with a relay: the vehicle sends to the relay's port, the relay forwards to the companion's ``port``
    vehicle_port = port if opts.relay_args is None else free_udp_port()
    relay_cmd = None
    if opts.transport not in ("udp", "tcp"):
        raise DemoError(f"transport must be udp or tcp, got {opts.transport!r}")
    if opts.transport == "tcp" and opts.relay_args is not None:
        raise DemoError("the impairment relay is UDP only: use transport udp with relay_args")
    if opts.relay_args is not None:
        relay_cmd = [sys.executable, "-m", "sim_vehicle.relay", "--listen", str(vehicle_port), "--forward",
                     str(port), "--stats", str(out / "relay.json"), *opts.relay_args]
    vehicle_cmd = _python_cmd("sim_vehicle.cli") + [
        "--scenario", str(opts.scenario_path),
        "--connect", f"udpout:127.0.0.1:{vehicle_port}" if opts.transport == "udp" else f"tcpin:127.0.0.1:{vehicle_port}",
        "--realtime" if opts.realtime else "--lockstep",
        "--out", str(vdir),
        "--seed", str(opts.seed),
        # the vehicle stops itself a little after the mission if the companion never ends it: 30 s for the end
        # action (a park or hover of up to 30 s), and the linger after the companion ended
        "--duration", f"{scenario.duration_s + 30.0 + opts.linger_s + (opts.restart_at_s or 0.0):.3f}",
    ]
    if opts.vehicle_config:
        vehicle_cmd += ["--config", str(opts.vehicle_config)]
    if not opts.tlog:
        vehicle_cmd.append("--no-tlog")
    vehicle_cmd += opts.extra_vehicle_args

    def companion_cmd_for(cout: Path) -> list[str]:
        cmd = _python_cmd("companion.cli") + [
            "fly",
            "--connect", f"udpin:127.0.0.1:{port}" if opts.transport == "udp" else f"tcp:127.0.0.1:{port}",
            "--scenario", str(opts.scenario_path),
            "--out", str(cout),
        ]
        if not opts.cbf:
            cmd.append("--no-cbf")
        if not opts.tlog:
            cmd.append("--no-tlog")
        if opts.companion_config:
            cmd += ["--config", str(opts.companion_config)]
        if opts.controller_config:
            cmd += ["--controller-config", str(opts.controller_config)]
        return cmd + opts.extra_companion_args

    env = dict(os.environ)
    env.setdefault("MPLBACKEND", "Agg")
    return _Plan(out, vdir, out / "companion", port, vehicle_cmd, relay_cmd, companion_cmd_for, env,
                 out / "vehicle.log", out / "companion.log", out / "relay.log")


def _start(opts: DemoOptions, plan: _Plan, vfh, cfh, rfh, t_start: float) -> _Flight:
    """The companion first (and the relay), so that its port is bound before the vehicle's first datagram."""
    companion_cmd = plan.companion_cmd_for(plan.cdir)
    log.info("starting companion: %s", " ".join(companion_cmd[3:]))
    companion = _spawn(companion_cmd, cfh, plan.env, REPO_ROOT, opts.spawn)
    procs, relay = [companion], None
    if plan.relay_cmd is not None:
        log.info("starting relay: %s", " ".join(plan.relay_cmd[1:]))
        relay = _spawn(plan.relay_cmd, rfh, plan.env, REPO_ROOT, opts.spawn)
        procs.append(relay)
    # Over UDP the vehicle sends first, to the companion's udpin port (through the relay's): start it only once
    # that port is bound, so that no early vehicle datagram is lost. Over TCP the vehicle serves and the
    # companion connects (pymavlink retries): the companion cannot be ready before the vehicle is started.
    deadline = min(time.monotonic() + opts.ready_timeout_s, t_start + opts.timeout_s)
    try:
        if opts.transport == "udp":
            _wait_ready("companion", companion, plan.clog, COMPANION_READY, deadline, opts)
        if relay is not None:
            _wait_ready("relay", relay, plan.rlog, RELAY_READY, deadline, opts)
    except BaseException:
        for p_ in procs:
            _stop(p_, 5.0)
        raise
    log.info("starting vehicle: %s", " ".join(plan.vehicle_cmd[3:]))
    vehicle = _spawn(plan.vehicle_cmd, vfh, plan.env, REPO_ROOT, opts.spawn)
    procs.append(vehicle)
    return _Flight(companion, vehicle, relay, procs, cfh, t_start, plan.cdir)


def _wait_ready(name: str, proc: Any, log_path: Path, text: bytes, deadline: float, opts: DemoOptions) -> None:
    """Readiness, not a sleep: until ``text`` is in ``log_path`` (the child's own output). DemoError when the
    child ends first (with its own cause), at ``deadline`` (monotonic), or when a stop signal reached the demo."""
    while True:
        try:
            if text in log_path.read_bytes():
                return
        except OSError:
            pass
        rc = proc.poll()
        if rc is not None:
            raise DemoError(f"{name} exited at start with code {rc} before it was ready (no {text.decode()!r} in "
                            f"its log); its log ({log_path}):\n{_tail(log_path)}",
                            child_cause(rc) if name == "companion" else ExitCode.PROCESS)
        sig = opts.stop_signal() if opts.stop_signal is not None else None
        if sig is not None:
            raise DemoError(f"{signal.Signals(sig).name} while waiting for the {name} to start; nothing flew",
                            128 + int(sig))
        if time.monotonic() >= deadline:
            raise DemoError(f"the {name} was not ready within {opts.ready_timeout_s:g} s of its start (no "
                            f"{text.decode()!r} in its log; ready_timeout_s {opts.ready_timeout_s:g} s, demo "
                            f"timeout {opts.timeout_s:g} s); its log ({log_path}):\n{_tail(log_path)}")
        time.sleep(0.02)


def _watch(opts: DemoOptions, scenario: Scenario, plan: _Plan, fl: _Flight, say: Callable[[str], None]) -> None:
    """Until the companion has ended (or its handover after a signal timed out); then linger. DemoError when the
    vehicle ends first or the demo times out."""
    while True:
        fl.c_rc, fl.v_rc = fl.companion.poll(), fl.vehicle.poll()
        if not fl.announced_mission and time.monotonic() >= fl.next_look_s:
            fl.next_look_s = time.monotonic() + 0.5
            if b"mission start" in plan.clog.read_bytes():
                fl.announced_mission = True
                say(f"mission start, {time.monotonic() - fl.t_start:.1f} s after launch; "
                    f"{scenario.duration_s:g} s of mission")
        if _pass_on_signal(opts, fl):
            break
        if _restart_if_due(opts, plan, fl):
            continue
        if fl.c_rc is not None:
            break
        if fl.v_rc is not None:
            _stop(fl.companion, 10.0)
            raise DemoError(f"vehicle exited early with code {fl.v_rc}; its log ({plan.vlog}):\n{_tail(plan.vlog)}",
                            child_cause(fl.v_rc))
        if time.monotonic() - fl.t_start > opts.timeout_s and fl.interrupted is None:
            _stop(fl.companion, 10.0)
            _stop(fl.vehicle, 10.0)
            raise DemoError(
                f"timed out after {opts.timeout_s:.0f} s; companion log ({plan.clog}):\n{_tail(plan.clog)}\n"
                f"vehicle log ({plan.vlog}):\n{_tail(plan.vlog)}"
            )
        time.sleep(0.05)
    if opts.linger_s > 0.0 and fl.interrupted is None:
        t_end = time.monotonic() + opts.linger_s
        while time.monotonic() < t_end and fl.vehicle.poll() is None:
            time.sleep(0.05)


def _pass_on_signal(opts: DemoOptions, fl: _Flight) -> bool:
    """A SIGINT/SIGTERM that reached the demo goes to the companion (which holds the vehicle and writes its logs);
    True when the companion has not ended within ``handover_timeout_s`` of it (then it is stopped)."""
    sig = opts.stop_signal() if opts.stop_signal is not None else None
    if sig is not None and fl.interrupted is None:
        fl.interrupted = sig
        fl.handover_deadline = time.monotonic() + opts.handover_timeout_s
        fl.cfh.write(f"\n==== demo: {signal.Signals(sig).name} received; passed on to the companion, "
                     f"the vehicle runs until the companion has ended ====\n".encode())
        fl.cfh.flush()
        if fl.c_rc is None:
            fl.companion.send_signal(sig)
    if fl.interrupted is not None and fl.c_rc is None and time.monotonic() > fl.handover_deadline:
        log.error("the companion did not end within %.0f s of %s; stopping it",
                  opts.handover_timeout_s, signal.Signals(fl.interrupted).name)
        fl.c_rc = _stop(fl.companion, 10.0)
        return True
    return False


def _restart_if_due(opts: DemoOptions, plan: _Plan, fl: _Flight) -> bool:
    """``restart_at_s``: kill -9 the companion that long after its mission start and start a new one on the same
    port, writing to OUT/companion-restart (once). True when it did."""
    if opts.restart_at_s is None or fl.restart is not None or fl.c_rc is not None or fl.interrupted is not None:
        return False
    if fl.mission_wall_s is None and b"mission start" in plan.clog.read_bytes():
        fl.mission_wall_s = time.monotonic()
    if fl.mission_wall_s is None or time.monotonic() - fl.mission_wall_s < opts.restart_at_s:
        return False
    fl.companion.kill()  # SIGKILL: no safe stop, no logs, as a crash would leave it
    fl.companion.wait(timeout=10)
    killed = time.monotonic()
    cdir2 = plan.out / "companion-restart"
    cmd2 = plan.companion_cmd_for(cdir2)
    fl.cfh.write(f"\n==== demo: companion killed (SIGKILL) {killed - fl.mission_wall_s:.3f} s after its "
                 f"mission start; restarting ====\n".encode())
    fl.cfh.flush()
    log.info("companion killed; restarting: %s", " ".join(cmd2[3:]))
    fl.companion = _spawn(cmd2, fl.cfh, plan.env, REPO_ROOT, opts.spawn)
    fl.procs.append(fl.companion)
    fl.restart = {"killed_after_mission_start_s": killed - fl.mission_wall_s, "out_dir": str(cdir2),
                  "restarted_wall_s": time.monotonic() - killed}
    fl.cdir = cdir2
    return True


def _finish(opts: DemoOptions, scenario: Scenario, plan: _Plan, fl: _Flight, wall: float,
            say: Callable[[str], None]) -> DemoResult:
    """Both sides ended: their exit codes checked (a child's own cause passed on), their outputs merged."""
    c_rc, v_rc, clog, vlog, rlog = fl.c_rc, fl.v_rc, plan.clog, plan.vlog, plan.rlog
    if opts.restart_at_s is not None and fl.restart is None:
        raise DemoError(f"the companion was to be restarted {opts.restart_at_s} s after its mission start, but it "
                        f"ended (code {c_rc}) before; its log ({clog}):\n{_tail(clog)}")
    if c_rc != 0 and not opts.allow_companion_failure:
        raise DemoError(f"companion failed with exit code {c_rc}; its log ({clog}):\n{_tail(clog)}",
                        child_cause(c_rc))
    if v_rc is None:
        raise DemoError(f"vehicle did not stop within 20 s of SIGTERM; its log ({vlog}):\n{_tail(vlog)}")
    if v_rc != 0:
        raise DemoError(f"vehicle exited with code {v_rc}; its log ({vlog}):\n{_tail(vlog)}", child_cause(v_rc))
    relay_stats = None
    if plan.relay_cmd is not None:
        try:
            relay_stats = json.loads((plan.out / "relay.json").read_text())
        except (OSError, ValueError) as exc:
            raise DemoError(f"the relay's counters are missing or unreadable: {exc}; its log ({rlog}):\n{_tail(rlog)}")
    try:
        comp_summary = json.loads((fl.cdir / "summary.json").read_text())
        truth_summary = json.loads((plan.vdir / "truth_summary.json").read_text())
    except (OSError, ValueError) as exc:
        raise DemoError(f"a run output is missing or unreadable: {exc}") from None
    truth = read_csv_columns(plan.vdir / "truth.csv")
    say("merging the companion's summary with the vehicle's ground truth" + (", drawing the plots" if opts.plots else ""))
    summary, plots = _merge(opts, scenario, comp_summary, truth_summary, truth, wall, c_rc, fl.restart, relay_stats,
                            plan.out, fl.cdir / "steps.csv")
    return DemoResult(summary, plan.out, v_rc, c_rc, wall, plots, fl.restart, relay_stats)


def _merge(opts: DemoOptions, scenario: Scenario, comp_summary: dict, truth_summary: dict, truth: dict,
           wall: float, c_rc: int | None, restart: dict | None, relay_stats: dict | None,
           out: Path, steps_csv: Path | None = None) -> tuple[dict, list[Path]]:
    """The companion's summary with the vehicle's ground truth over it; writes OUT/summary.json and the plots."""

    from companion.control.reference import reference_from_scenario

    reference = reference_from_scenario(scenario.reference)
    summary = dict(comp_summary)
    summary.update(
        {
            "scenario": scenario.name,
            "cbf": opts.cbf,
            "mode": "realtime" if opts.realtime else "lockstep",
            "min_clearance_m": truth_summary["min_clearance_m"],
            "min_clearance_by_obstacle_m": truth_summary.get("min_clearance_by_obstacle_m"),
            "collided": truth_summary["collided"],
            "clearance_source": "truth",
            "min_clearance_m_estimated": comp_summary.get("min_clearance_m"),
            "vehicle": truth_summary,
            "wall_time_s": wall,
            "companion_exit_code": c_rc,
        }
    )
    if restart is not None:
        summary["restart"] = restart
    if relay_stats is not None:
        summary["relay"] = relay_stats
    # no tracking figures or plots when the mission never started (a companion that refused to fly)
    flew = bool((truth["t_s"] >= 0.0).any())
    if flew:
        summary.update(truth_metrics(scenario, _mission_clock(truth, restart, comp_summary, summary), reference))
    plots = _plots(scenario, truth, out / "plots", comp_summary, steps_csv) if (flew and opts.plots) else []
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default))
    return summary, plots


def _mission_clock(truth: dict, restart: dict | None, comp_summary: dict, summary: dict) -> dict:
    """The truth on the clock of the mission that was flown to its end. The vehicle's ``t_s`` counts from its
    first OFFBOARD entry; after a restart the new companion flies a mission of its own from its own t = 0
    (``mission_start_time_boot_ms`` of its summary, comp_summary here), and the tracking figures (final error,
    settle time, ...) are that mission's: the truth re-timed to it (``summary["truth_metrics_mission"]``)."""
    t0_ms = comp_summary.get("mission_start_time_boot_ms")
    if restart is None or t0_ms is None:
        return truth
    summary["truth_metrics_mission"] = {"companion": "restarted", "mission_start_time_boot_ms": int(t0_ms)}
    return {**truth, "t_s": (truth["time_boot_ms"] - float(t0_ms)) / 1000.0}


def _interrupted_result(opts: DemoOptions, scenario: Scenario, sig: int, c_rc: int | None, v_rc: int | None,
                        wall: float, restart: dict | None, cdir: Path, vdir: Path) -> DemoResult:
    """A flight stopped by SIGINT/SIGTERM: merge whatever both sides wrote; never raises for a missing part."""
    out = opts.out_dir
    extra = {"interrupted": signal.Signals(sig).name, "companion_exit_code": c_rc, "vehicle_exit_code": v_rc}
    relay_stats = None
    try:
        relay_stats = json.loads((out / "relay.json").read_text()) if opts.relay_args is not None else None
    except (OSError, ValueError):
        pass
    try:
        comp_summary = json.loads((cdir / "summary.json").read_text())
        truth_summary = json.loads((vdir / "truth_summary.json").read_text())
        truth = read_csv_columns(vdir / "truth.csv")
    except (OSError, ValueError, StopIteration) as exc:
        summary = {"scenario": scenario.name, "cbf": opts.cbf, "mode": "realtime" if opts.realtime else "lockstep",
                   "wall_time_s": wall, "missing": str(exc), **extra}
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default))
        return DemoResult(summary, out, v_rc if v_rc is not None else -1, c_rc if c_rc is not None else -1, wall,
                          [], restart, relay_stats, interrupted=sig)
    try:
        summary, plots = _merge(opts, scenario, comp_summary, truth_summary, truth, wall, c_rc, restart,
                                relay_stats, out, cdir / "steps.csv")
    except Exception as exc:  # a partial flight must not lose the logs that are there
        log.exception("merging the interrupted flight's logs")
        summary, plots = {**comp_summary, "vehicle": truth_summary, "merge_error": repr(exc)}, []
    summary.update(extra)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default))
    return DemoResult(summary, out, v_rc if v_rc is not None else -1, c_rc if c_rc is not None else -1, wall,
                      plots, restart, relay_stats, interrupted=sig)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o).__name__)


def companion_series_on(t_s: np.ndarray, steps_csv: Path | None, ids: list[str]):
    """ĥ per obstacle and θ_c from the companion's steps.csv, on the truth's time grid (linear interpolation in
    mission time; NaN outside the companion's steps). (None, None) when the file is missing or lacks them."""
    if steps_csv is None or not steps_csv.is_file():
        return None, None
    try:
        st = read_csv_columns(steps_csv)
    except (OSError, StopIteration):
        return None, None
    ts = st.get("t_s")
    if ts is None or ts.size < 2:
        return None, None
    order = np.argsort(ts, kind="stable")
    ts = ts[order]

    def on_grid(v: np.ndarray) -> np.ndarray:
        return np.interp(t_s, ts, v[order], left=np.nan, right=np.nan)

    h = {i: on_grid(st[f"h_{i}"]) for i in ids if f"h_{i}" in st}
    # θ_c unwrapped before interpolating, so that a wrap at ±π does not draw a false sweep
    theta_c = on_grid(np.unwrap(st["theta_c_rad"][order])[np.argsort(order)]) if "theta_c_rad" in st else None
    return (h or None), theta_c


def _plots(scenario: Scenario, truth: dict[str, np.ndarray], out_dir: Path, comp_summary: dict,
           steps_csv: Path | None = None) -> list[Path]:
    from companion.lab.plots import RunTrace, plot_run

    sel = truth["t_s"] >= 0.0
    state = np.stack(
        [truth[k][sel] for k in ("x_m", "y_m", "theta_rad", "vx_m_s", "vy_m_s", "theta_rate_rad_s")], axis=1
    )
    centers = {
        o.id: np.stack([truth[f"obs_{o.id}_x_m"][sel], truth[f"obs_{o.id}_y_m"][sel]], axis=1)
        for o in scenario.obstacles
    }
    h, theta_c = companion_series_on(truth["t_s"][sel], steps_csv, [o.id for o in scenario.obstacles])
    trace = RunTrace(
        t_s=truth["t_s"][sel],
        state=state,
        thrust_n=truth["thrust_n"][sel],
        moment_nm=truth["moment_nm"][sel],
        obstacle_centers_m=centers,
        h=h,  # the companion's ĥ (from its estimate): the quantity the barrier keeps positive
        theta_c_rad=theta_c,
    )
    limits = comp_summary.get("limits", {})
    return plot_run(
        scenario,
        trace,
        out_dir,
        max_thrust_n=float(limits.get("max_thrust_n", 40.0)),
        max_moment_nm=float(limits.get("max_moment_nm", 20.0)),
        title=f"scenario ({scenario.name}){'' if comp_summary.get('cbf', True) else ', baseline without CBF,'} over "
              "MAVLink, vehicle ground truth",
    )


# ---- command line

EXIT_CODES = {
    ExitCode.OK: "ok: flown, no collision in the vehicle's ground truth",
    ExitCode.FAILURE: "failure: a collision with the CBF on (ground truth), or a child's unexpected error",
    ExitCode.USAGE: "usage: bad command line",
    ExitCode.CONFIG: "configuration: a scenario, companion, controller or vehicle file is invalid (either side)",
    ExitCode.NO_HEARTBEAT: "the companion never heard the vehicle",
    ExitCode.REFUSED: "the vehicle refused arming or the mode change",
    ExitCode.TELEMETRY: "telemetry missing or too slow",
    ExitCode.WATCHDOG: "the companion's watchdog aborted the flight (it held the vehicle first)",
    ExitCode.PROCESS: "a child process was killed or hung, the demo timed out, or the port is taken",
    ExitCode.INTERRUPTED: "SIGINT (Ctrl-C): the companion held the vehicle, then the vehicle was stopped; "
                          "both sides' logs and OUT/summary.json written",
    ExitCode.TERMINATED: "SIGTERM: the same",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=help_epilog(EXIT_CODES) + "\n  (3 to 7 are the cause a child ended with)")
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO, help="scenario file (default: (a))")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: runs/demo-<scenario>)")
    p.add_argument("--realtime", action="store_true", help="fly in real time instead of lockstep")
    p.add_argument("--no-cbf", action="store_true", help="fly the baseline controller without the CBF rows")
    p.add_argument("--seed", type=int, default=1, help="vehicle noise seed (default 1)")
    p.add_argument("--port", type=int, default=None, help="loopback UDP port (default: a free one)")
    p.add_argument("--timeout", type=float, default=180.0, help="give up after this many seconds (default 180)")
    p.add_argument("--config", type=Path, default=None, help="companion configuration YAML")
    p.add_argument("--controller-config", type=Path, default=None, help="controller configuration YAML")
    p.add_argument("--vehicle-config", type=Path, default=None, help="bundled vehicle configuration YAML")
    p.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE", dest="sets",
                   help="change one key of the companion configuration (companion fly --set; repeatable)")
    p.add_argument("--set-controller", action="append", default=[], metavar="KEY.PATH=VALUE",
                   dest="controller_sets", help="change one key of the controller configuration")
    p.add_argument("--set-vehicle", action="append", default=[], metavar="KEY.PATH=VALUE", dest="vehicle_sets",
                   help="change one key of the vehicle configuration (sim-vehicle --set)")
    p.add_argument("--tcp", action="store_true",
                   help="the vehicle serves TCP (tcpin, like ArduPilot SITL) and the companion connects to it")
    p.add_argument("--no-tlog", action="store_true",
                   help="write no .tlog (by default OUT/companion/companion.tlog and OUT/vehicle/vehicle.tlog: every "
                        "MAVLink frame of the link, both directions, as each side saw it)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _fmt(v) -> str:
    """As every command's table (companion/cli/report.py): 4 significant digits, yes/no, '-' for None and NaN."""
    from companion.cli.report import fmt_value

    return fmt_value(v)


ROWS = [
    ("min clearance (truth)", "min_clearance_m", "m"),
    ("collided (truth)", "collided", ""),
    ("final error (truth)", "final_error_m", "m"),
    ("settle time, 5 cm (truth)", "settle_time_s", "s"),
    ("tracking error where safe (truth)", "tracking_error_where_safe_m", "m"),
    ("control steps", "steps", ""),
    ("infeasible steps", "infeasible_steps", ""),
    ("fallback steps", "fallback_steps", ""),
    ("position barrier steps", "position_barrier_steps", ""),
    ("max CBF residual", "max_cbf_residual", ""),
    ("thrust range", None, "N"),
    ("max |moment|", "max_abs_moment_nm", "N m"),
    ("controller step median / p99", None, "us"),
    ("lockstep timeouts (vehicle)", None, ""),
    ("rejected setpoints (vehicle)", None, ""),
    ("wall time", "wall_time_s", "s"),
]


def format_table(s: dict) -> str:
    lines = [f"scenario ({s.get('scenario')}), {'CBF' if s.get('cbf') else 'baseline, no CBF'}, {s.get('mode')}"]
    veh = s.get("vehicle", {})
    for label, key, unit in ROWS:
        if label == "thrust range":
            val = f"{_fmt(s.get('min_thrust_n'))} .. {_fmt(s.get('max_thrust_n'))}"
        elif label.startswith("controller step"):
            val = f"{_fmt(s.get('step_time_us_median'))} / {_fmt(s.get('step_time_us_p99'))}"
        elif label.startswith("lockstep timeouts"):
            val = _fmt(veh.get("lockstep_timeouts"))
        elif label.startswith("rejected setpoints"):
            val = _fmt(veh.get("rejected_setpoints"))
        else:
            if key not in s:
                continue
            val = _fmt(s.get(key))
        lines.append(f"  {label:<36} {val} {unit if val != '-' else ''}".rstrip())
    return "\n".join(lines)


def _check_sets(args: argparse.Namespace) -> None:
    """Validate the --set* assignments here, with the files they change, before any process starts."""
    from companion.config.companion import DEFAULT_COMPANION_CONFIG, load_companion_config
    from companion.config.controller import DEFAULT_CONTROLLER_CONFIG, load_controller_config
    from sim_vehicle.config import load_vehicle_config

    if args.sets:
        load_companion_config(args.config or DEFAULT_COMPANION_CONFIG, sets=args.sets)
    if args.controller_sets:
        load_controller_config(args.controller_config or DEFAULT_CONTROLLER_CONFIG, sets=args.controller_sets)
    if args.vehicle_sets:
        load_vehicle_config(args.vehicle_config, sets=args.vehicle_sets)


CONSOLE_LOG = "console.log"  # in --out: what the demo itself printed (its progress lines and its table)
_console: dict[str, Any] = {"file": None}


def _open_console_log(out: Path) -> None:
    """Copy what the demo prints into OUT/console.log (as companion fly and sim-vehicle do into theirs); a folder
    that cannot be written is said once and the demo goes on (run_demo then reports the folder's error)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        _console["file"] = open(out / CONSOLE_LOG, "w", buffering=1)  # line-buffered: each line at once
    except OSError as exc:
        _console["file"] = None
        _note(f"--out {out}: cannot write {CONSOLE_LOG} ({exc.strerror or exc})")


def _close_console_log() -> None:
    fh, _console["file"] = _console["file"], None
    if fh is not None:
        fh.close()


def _to_console_log(text: str) -> None:
    fh = _console["file"]
    if fh is not None:
        try:
            fh.write(text + "\n")
        except (OSError, ValueError):
            pass


def _note(msg: str) -> None:
    """A progress line on stderr (and in OUT/console.log). A closed stderr (a pipe whose reader died with the
    terminal's Ctrl-C) must not end the demo: the flight and its handover go on, and the logs are written as always."""
    line = f"companion demo: {msg}"
    _to_console_log(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {line}")
    try:
        print(line, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


def _say(text: str) -> None:
    """What the demo prints on stdout (its table), also into OUT/console.log; a closed stdout is no error."""
    _to_console_log(text)
    try:
        print(text, flush=True)
    except (OSError, ValueError):
        pass


# Long (about 65 lines): the command line in its order (parse, check, signals, fly, report); a third of it is the
# DemoOptions list, one argument a line.
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        scenario = load_scenario(args.scenario)
        _check_sets(args)
    except (ConfigError, VehicleConfigError) as exc:
        _note(str(exc))
        return ExitCode.CONFIG
    out = args.out or Path("runs") / f"demo-{scenario.name}{'' if not args.no_cbf else '-nocbf'}"
    _open_console_log(out)
    try:
        return _main(args, scenario, out)
    finally:
        _close_console_log()


def _main(args: argparse.Namespace, scenario: Scenario, out: Path) -> int:
    stop: dict[str, int | None] = {"signal": None}

    def _on_signal(signum: int, _frame: object) -> None:
        if stop["signal"] is None:
            stop["signal"] = signum
            _note(f"{signal.Signals(signum).name}: stopping; the companion holds the vehicle and writes its logs first")
    opts = DemoOptions(
        scenario_path=args.scenario,
        out_dir=out,
        realtime=args.realtime,
        cbf=not args.no_cbf,
        seed=args.seed,
        port=args.port,
        timeout_s=args.timeout,
        companion_config=args.config,
        controller_config=args.controller_config,
        vehicle_config=args.vehicle_config,
        transport="tcp" if args.tcp else "udp",
        stop_signal=lambda: stop["signal"],
        # the --set* assignments checked above reach the processes they change (companion fly --set /
        # --set-controller, sim-vehicle --set)
        extra_companion_args=[a for v in args.sets for a in ("--set", v)]
        + [a for v in args.controller_sets for a in ("--set-controller", v)],
        extra_vehicle_args=[a for v in args.vehicle_sets for a in ("--set", v)],
        tlog=not args.no_tlog,
        progress=_note,
    )
    old = {}
    try:
        if threading.current_thread() is threading.main_thread():
            old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            result = run_demo(opts, scenario)
        except DemoError as exc:
            _note(str(exc))
            return exc.code
        except KeyboardInterrupt:  # only where no handler could be installed
            _note("interrupted; both processes stopped")
            return ExitCode.INTERRUPTED
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if result.interrupted is not None:
        if "steps" in result.summary:
            _say(format_table(result.summary))
        _say(f"  summary: {out / 'summary.json'}")
        _note(f"interrupted by {signal.Signals(result.interrupted).name}: companion exit {result.companion_exit}, "
              f"vehicle exit {result.vehicle_exit}; both sides' logs are in {out}")
        return 128 + int(result.interrupted)
    _say(format_table(result.summary))
    _say(f"  summary: {out / 'summary.json'}")
    for p in result.plots:
        _say(f"  plot:    {p}")
    if opts.cbf and (result.summary.get("collided") or not result.summary.get("min_clearance_m", -1) > 0):
        _note("the vehicle's ground truth shows a collision with the CBF on")
        return ExitCode.FAILURE
    return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())

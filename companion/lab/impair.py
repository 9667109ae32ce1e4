"""``companion impair [--levels L ...] [--scenario PATH ...] [--out DIR]``: fly the demo pair through the
impairment relay, one run per level, in real time; write DIR/impair.json and DIR/impair.md (a table of
ground-truth minimum clearance, collisions, failsafes engaged and infeasible steps per level).

Levels: none, loss=P, delay=MS, jitter=MS, blackout=S, restart, mixed, cpu=N, flood=RATE (see
companion/lab/impair.py). --repeat K flies each level K times; --rt-priority N flies the companion under
SCHED_FIFO priority N, and the bundled vehicle and the relay with it (an autopilot has its own CPU).
Exit codes: 0 every run met the goal, 1 a run collided against the goal or failed, 2 usage, 3 configuration.

The link-impairment campaign: the demo pair flown through the impairment relay, one run per level.

Each level flies one scenario end to end (bundled vehicle + companion, real processes on loopback) in
real time (``DemoOptions.realtime``: the vehicle is paced to the wall clock; lockstep would stall on every
lost datagram), with ``python -m sim_vehicle.relay`` between the two, and reports from the vehicle's
ground truth: minimum clearance, collision, failsafes engaged, plus the companion's infeasible steps.

Levels (``parse_level``): ``none`` (through the relay, nothing impaired), ``loss=P`` (drop probability
per datagram, both directions), ``delay=MS`` (one-way delay in each direction, so the round trip is twice
that), ``jitter=MS`` (20 ms delay ± MS), ``blackout=S`` (both directions silent for S seconds from the
event time), ``restart`` (SIGKILL the companion at the event time, start a new one on the same port),
``mixed`` (loss 5 %, delay 20 ms ± 5 ms, duplication 1 %, reordering 1 %), ``cpu=N`` (N busy-loop
processes beside the flight, ``python3 -c 'while True: pass'``, each in its own process group, started
before the companion and killed with their group after the run), ``flood=RATE`` (junk datagrams at RATE per
second at the companion's UDP port for the whole run: frames of another system, MAVLink 1 frames, frames of
ids the companion does not read, random bytes; a process of its own, killed with its group after the run).

Goal: inside the envelope (``Level.nominal``: loss <= 20 %, delay <= 20 ms, cpu, flood, none) the mission
must start, complete (companion exit 0) and never collide (ground truth): an aborted flight is never "met".
Beyond it (blackouts, a restart, more loss or delay) the documented failsafe must engage before any
collision; such a run is reported as "safe (failsafe first)", not "met", when the companion aborted.

Event time: the blackout starts, and the restart happens, at mission time ``at_s`` (default per scenario:
just before the closest approach to an obstacle, where an outage hurts most). The relay times its
blackout from the vehicle's first OFFBOARD heartbeat (one telemetry period before mission t = 0); the
demo times the restart from the companion's "mission start" log line; both on the wall clock, which is
mission time in real-time mode. The tracking figures (``final_error_m``, ``settle_time_s``, from the truth)
are those of the mission flown to its end: after a restart, the new companion's, on its own clock (its t = 0
is its own OFFBOARD entry; ``companion.lab.demo._mission_clock``).

"Failsafes engaged" counts two mechanisms (docs: companion/runtime/flight.py, sim_vehicle/autopilot.py):
the vehicle's offboard-loss failsafe (no setpoint for ``offboard_loss_timeout_s`` = 0.5 s: HOLD, then
LAND after 3 s) and the companion's watchdog (no telemetry for ``telemetry_stale_s`` = 0.5 s, heartbeat
lost 3 s, ...: it requests HOLD, stops streaming and exits 7).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import random
import shlex
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion.config.scenario import Scenario
from companion.lab.demo import DemoError, DemoOptions, free_udp_port, run_demo
import argparse
from companion.config import ConfigError, load_scenario
from companion.exit_codes import ExitCode, help_epilog
from companion.resources import config_path

log = logging.getLogger(__name__)

DEFAULT_LEVELS = ("none", "loss=0.05", "loss=0.2", "delay=20", "delay=50", "blackout=0.3", "blackout=1",
                  "blackout=3", "restart")
# mission time just before each shipped scenario's closest approach (a: 2.3 s; c: first encounter t ~ 2 pi)
DEFAULT_EVENT_S = {"a": 2.0, "b": 1.0, "c": 5.8}
# The vehicle flies on after the companion ends (its failsafe hold, then land, counts too): 4 s, and with a
# moving obstacle 16 s, more than one revolution of (c)'s obstacle (4 pi = 12.6 s): a vehicle holding on the
# obstacle's path is hit only when it comes round again.
LINGER_S = 4.0
LINGER_MOVING_S = 16.0


@dataclass(frozen=True)
class Level:
    name: str
    relay_args: tuple[str, ...] = ()
    blackout_s: float | None = None
    restart: bool = False
    loss: float = 0.0
    delay_ms: float = 0.0
    cpu: int = 0  # busy-loop processes beside the flight
    flood_hz: float = 0.0  # junk datagrams per second at the companion's port

    @property
    def nominal(self) -> bool:
        """Inside the goal's envelope (loss <= 20 %, delay <= 20 ms, no blackout, no restart): no collision
        allowed at all. Beyond it, the documented failsafe must engage before any collision."""
        return self.blackout_s is None and not self.restart and self.loss <= 0.2 + 1e-12 and self.delay_ms <= 20.0


def _num(text: str, what: str, lo: float, hi: float) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"impairment level {what}={text!r}: not a number") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"impairment level {what}={text!r}: must be in [{lo:g}, {hi:g}]")
    return v


def parse_level(text: str) -> Level:
    """``none`` | ``loss=P`` | ``delay=MS`` | ``jitter=MS`` | ``blackout=S`` | ``restart`` | ``mixed``."""
    kind, _, val = text.strip().partition("=")
    if kind == "none" and not val:
        return Level("none")
    if kind == "restart" and not val:
        return Level("restart", restart=True)
    if kind == "mixed" and not val:
        return Level("mixed", ("--loss", "0.05", "--delay-ms", "20", "--jitter-ms", "5", "--dup", "0.01",
                               "--reorder", "0.01"), loss=0.05, delay_ms=25.0)
    if kind == "loss" and val:
        p = _num(val, kind, 0.0, 1.0)
        return Level(f"loss {100 * p:g} %", ("--loss", repr(p)), loss=p)
    if kind == "delay" and val:
        d = _num(val, kind, 0.0, 10000.0)
        return Level(f"delay {d:g} ms", ("--delay-ms", repr(d)), delay_ms=d)
    if kind == "jitter" and val:
        j = _num(val, kind, 0.0, 20.0)
        return Level(f"delay 20 ± {j:g} ms", ("--delay-ms", "20", "--jitter-ms", repr(j)), delay_ms=20.0 + j)
    if kind == "blackout" and val:
        s = _num(val, kind, 0.0, 600.0)
        return Level(f"blackout {s:g} s", (), blackout_s=s)
    if kind == "cpu" and val:
        n = _num(val, kind, 1, 64)
        if n != int(n):
            raise ValueError(f"impairment level cpu={val!r}: must be a whole number of processes")
        return Level(f"cpu {int(n)} busy", (), cpu=int(n))
    if kind == "flood" and val:
        r = _num(val, kind, 1.0, 100000.0)
        return Level(f"flood {r:g}/s", (), flood_hz=r)
    raise ValueError(
        f"impairment level {text!r}: expected none, loss=P (0..1), delay=MS, jitter=MS (0..20), blackout=S, "
        f"restart, mixed, cpu=N (1..64) or flood=RATE (1..100000 datagrams/s)"
    )


@dataclass
class CampaignOptions:
    scenario_path: Path
    out_dir: Path
    levels: list[Level] = field(default_factory=lambda: [parse_level(x) for x in DEFAULT_LEVELS])
    seed: int = 1
    at_s: float | None = None  # event time (mission s); None: DEFAULT_EVENT_S[scenario.name] or 2 s
    timeout_s: float = 240.0
    companion_config: Path | None = None
    # The start-up rate check (session.min_rate_fraction, default 0.8 of 250 Hz) refuses a link that loses
    # 20 % (measured: ATTITUDE at 197.6 Hz < 200 Hz, exit 6, never armed). The campaign flies with this
    # fraction instead (written into OUT/companion-campaign.yaml); None keeps the configuration's own.
    min_rate_fraction: float | None = 0.6
    linger_s: float | None = None  # None: LINGER_S, or LINGER_MOVING_S with a moving obstacle
    repeat: int = 1  # fly each level this many times
    rt_priority: int | None = None  # companion fly --rt-priority N
    # the bundled vehicle's and the relay's --rt-priority; None: the companion's (vehicle_rt_args)
    vehicle_rt_priority: int | None = None


def campaign_companion_config(opts: CampaignOptions) -> Path | None:
    """The companion configuration the campaign flies with: the given one (or the shipped default) with
    ``session.min_rate_fraction`` replaced, written to OUT/companion-campaign.yaml."""
    if opts.min_rate_fraction is None:
        return opts.companion_config
    import yaml

    src = opts.companion_config or config_path("companion.yaml")
    data = yaml.safe_load(src.read_text())
    data.setdefault("session", {})["min_rate_fraction"] = float(opts.min_rate_fraction)
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    dst = opts.out_dir / "companion-campaign.yaml"
    dst.write_text(f"# {src} with session.min_rate_fraction = {opts.min_rate_fraction:g} (companion impair)\n"
                   + yaml.safe_dump(data, sort_keys=False))
    return dst


def truth_windows(truth_csv: Path, duration_s: float) -> dict:
    """From the vehicle's truth log (mission time t >= 0): the first collision (clearance < 0), the first
    mode other than OFFBOARD (a failsafe or the end action), and the minimum clearance while the companion
    flew (0 <= t < that moment, at most the mission's duration) and afterwards (the autopilot's hold or
    land, while the vehicle flew on)."""
    t_coll = t_left = None
    during = after = None
    with open(truth_csv, newline="") as fh:
        for row in csv.DictReader(fh):
            t = float(row["t_s"])
            if t < 0.0:
                continue
            if t_left is None and row["mode"] != "OFFBOARD":
                t_left = t
            try:
                c = float(row["clearance_m"])
            except ValueError:
                continue
            if t_coll is None and c < 0.0:
                t_coll = t
            if t_left is None and t <= duration_s + 1e-9:
                during = c if during is None else min(during, c)
            else:
                after = c if after is None else min(after, c)
    return {"first_collision_t_s": t_coll, "left_offboard_t_s": t_left, "min_clearance_companion_m": during,
            "min_clearance_after_m": after}


def _junk_datagrams() -> list[bytes]:
    """What a flood sends, in turn: frames of another system, a MAVLink 1 HEARTBEAT "from the vehicle" (in
    OFFBOARD), a frame of an id the companion does not read, random bytes. None of it is a usable frame."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v10 import common as v1
    from pymavlink.dialects.v20 import common as v2

    other = v2.MAVLink(None, srcSystem=2, srcComponent=1)
    target = v2.MAVLink(None, srcSystem=1, srcComponent=1)
    old = v1.MAVLink(None, srcSystem=1, srcComponent=1)
    return [
        bytes(other.attitude_encode(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(other)),
        bytes(old.heartbeat_encode(2, 12, 0x81, 6 << 16, 4).pack(old)),
        bytes(target.sys_status_encode(0, 0, 0, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0).pack(target)),
        random.Random(7).randbytes(64),
    ]


def flood_main(port: int, rate_hz: float, stats_path: str) -> int:
    """The flood process: junk datagrams at ``rate_hz`` to 127.0.0.1:``port`` until SIGTERM, paced in 1 ms
    batches; writes what it achieved to ``stats_path``."""
    junk = _junk_datagrams()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    t0 = time.monotonic()
    sent = errors = 0
    while not stop["now"]:
        due = int((time.monotonic() - t0) * rate_hz)
        while sent < due:
            try:
                sock.sendto(junk[sent % len(junk)], ("127.0.0.1", port))
            except OSError:
                errors += 1  # nobody bound yet (ICMP port unreachable): counted, sent on
            sent += 1
        time.sleep(0.001)
    elapsed = time.monotonic() - t0
    Path(stats_path).write_text(json.dumps({"sent": sent, "send_errors": errors, "elapsed_s": elapsed,
                                            "rate_hz": sent / elapsed if elapsed > 0 else 0.0}))
    return 0


class BesideTheFlight:
    """The processes a ``cpu=N`` or ``flood=RATE`` level runs beside the flight, each in its own process group
    (``start_new_session``), killed with its group on exit, also when the run fails."""

    def __init__(self, level: Level, port: int, run_dir: Path) -> None:
        self.level, self.port, self.run_dir = level, port, run_dir
        self.procs: list[subprocess.Popen] = []
        self.flood: dict | None = None

    def __enter__(self) -> "BesideTheFlight":
        try:
            for _ in range(self.level.cpu):
                self.procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"],
                                                   start_new_session=True, stdin=subprocess.DEVNULL))
            if self.level.flood_hz > 0.0:
                self.run_dir.mkdir(parents=True, exist_ok=True)
                code = ("import sys; from companion.lab.impair import flood_main; "
                        f"sys.exit(flood_main({self.port}, {self.level.flood_hz!r}, {str(self._stats)!r}))")
                self.procs.append(subprocess.Popen([sys.executable, "-c", code], start_new_session=True,
                                                   stdin=subprocess.DEVNULL, cwd=Path(__file__).resolve().parents[2]))
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    @property
    def _stats(self) -> Path:
        return self.run_dir / "flood.json"

    def __exit__(self, *exc) -> None:
        for p in self.procs:  # SIGTERM first: the flooder writes its counts
            _signal_group(p, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)
                p.wait(timeout=5.0)
            _signal_group(p, signal.SIGKILL)  # anything its group left behind
        if self.level.flood_hz > 0.0 and self._stats.exists():
            self.flood = json.loads(self._stats.read_text())


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _answered_gap_ms(run_dir: Path) -> float | None:
    """The longest gap in vehicle time between two answered periods (companion/steps.csv): what the companion
    skipped. A longer wall-clock gap than this is the vehicle's (it sent nothing meanwhile)."""
    try:
        with open(run_dir / "companion" / "steps.csv", newline="") as fh:
            t = [int(float(r["time_boot_ms"])) for r in csv.DictReader(fh)]
    except (OSError, KeyError, ValueError):
        return None
    return float(max((b - a for a, b in zip(t, t[1:])), default=0)) if len(t) > 1 else None


def _loop_figures(s: dict, run_dir: Path) -> dict:
    """From the companion's summary: the setpoint rate achieved over the mission (control steps per second of
    vehicle time), the longest wall-clock gap between two setpoints in the mission (companion side), the
    longest vehicle-time gap between answered periods, the p99 latency."""
    steps, dur = s.get("steps") or 0, s.get("duration_s") or 0.0
    rate = steps / dur if dur and dur > 0 else None
    hz = s.get("control_rate_hz")
    return {
        "setpoint_rate_hz": rate,
        "setpoint_rate_fraction": rate / hz if (rate is not None and hz) else None,
        "setpoint_gap_ms_max": s.get("setpoint_gap_ms_max"),
        "answered_gap_ms_max": _answered_gap_ms(run_dir),
        "latency_us_p99": s.get("latency_us_p99"),
        "skipped_stale_periods": s.get("skipped_stale_periods"),
        "estimator_reacquisitions": (s.get("estimator") or {}).get("reacquisitions"),
        "backlog_drains": s.get("backlog_drains"),
        "realtime": s.get("realtime"),
    }


def _vehicle_priority(opts: CampaignOptions) -> int | None:
    return opts.vehicle_rt_priority if opts.vehicle_rt_priority is not None else opts.rt_priority


def vehicle_rt_args(rt_priority: int | None) -> list[str]:
    """``--rt-priority N`` for the bundled vehicle and the relay whenever the companion flies with it, else none.

    The vehicle stands in for an autopilot, which has a CPU of its own (a flight controller) or runs its modules
    at real-time priority (PX4): at normal priority on a loaded machine it is the *vehicle* that stalls (no
    telemetry, no pacing for half a second), and the companion's watchdog then aborts for a reason that is not
    the companion's (docs/realtime.md, 2026-12-18 08:12). The relay stands in for the network (a kernel path
    no busy process can starve). Both get the companion's priority; each sleeps in ``select`` between its
    periods or datagrams, so the CPU-load level's busy loops and the flooder, at normal priority, still run.
    Without ``--rt-priority`` all run at normal priority, the companion's starvation included;
    ``--vehicle-rt-priority N`` gives the vehicle and the relay a priority of their own (0: normal), e.g. to
    measure a companion at normal priority beside an autopilot that is never starved."""
    return ["--rt-priority", str(rt_priority)] if rt_priority else []


def run_level(opts: CampaignOptions, scenario: Scenario, level: Level, run_dir: Path,
              companion_config: Path | None = None) -> dict:
    """One run; ``companion_config`` None: :func:`campaign_companion_config`."""
    if companion_config is None:
        companion_config = campaign_companion_config(opts)
    at_s = opts.at_s if opts.at_s is not None else DEFAULT_EVENT_S.get(scenario.name, 2.0)
    relay_args = list(level.relay_args) + ["--seed", str(opts.seed)] + vehicle_rt_args(_vehicle_priority(opts))
    if level.blackout_s is not None:
        relay_args += ["--blackout", f"{at_s:g}:{level.blackout_s:g}"]
    dopts_linger = opts.linger_s if opts.linger_s is not None else (
        LINGER_MOVING_S if scenario.moving_obstacles else LINGER_S)
    port = free_udp_port()
    rt = ["--rt-priority", str(opts.rt_priority)] if opts.rt_priority else []
    dopts = DemoOptions(
        scenario_path=opts.scenario_path,
        out_dir=run_dir,
        port=port,
        # with the companion under SCHED_FIFO the vehicle and the relay are too (vehicle_rt_args)
        extra_companion_args=list(rt),
        extra_vehicle_args=vehicle_rt_args(_vehicle_priority(opts)),
        realtime=True,
        seed=opts.seed,
        timeout_s=opts.timeout_s,
        companion_config=companion_config,
        relay_args=relay_args,
        restart_at_s=at_s if level.restart else None,
        allow_companion_failure=True,
        linger_s=dopts_linger,
    )
    row: dict = {"scenario": scenario.name, "level": level.name, "nominal": level.nominal, "event_at_s": at_s,
                 "relay_args": relay_args, "out_dir": str(run_dir), "companion_config": str(companion_config),
                 "min_rate_fraction": opts.min_rate_fraction, "linger_s": dopts_linger, "cpu": level.cpu,
                 "flood_hz": level.flood_hz, "rt_priority": opts.rt_priority,
                 "vehicle_rt_priority": _vehicle_priority(opts)}
    try:
        with BesideTheFlight(level, port, run_dir) as beside:
            res = run_demo(dopts, scenario)
        row["flood"] = beside.flood
    except DemoError as exc:
        row.update({"error": str(exc).splitlines()[0], "goal_met": False})
        return row
    except Exception as exc:  # one broken run must not lose the campaign's other rows
        log.exception("run %s failed", run_dir)
        row.update({"error": f"internal error: {exc!r}", "goal_met": False})
        return row
    row.update(_result_row(res.summary, level, scenario, run_dir))
    return row


def _result_row(s: dict, level: Level, scenario: Scenario, run_dir: Path) -> dict:
    """One run's figures: ground truth (clearance, collision, when the vehicle left OFFBOARD), the failsafes,
    the companion's outcome and loop figures, and whether the goal was met."""
    row: dict = {}
    veh = s.get("vehicle", {})
    win = truth_windows(run_dir / "vehicle" / "truth.csv", scenario.duration_s)
    t_coll, t_left = win["first_collision_t_s"], win["left_offboard_t_s"]
    rel = s.get("relay") or {}
    up, down = rel.get("vehicle_to_companion", {}), rel.get("companion_to_vehicle", {})
    code = s.get("companion_exit_code")
    watchdog = code == 7
    vehicle_failsafes = int(veh.get("failsafes", 0))
    engaged = vehicle_failsafes > 0 or watchdog
    collided = bool(s.get("collided"))
    started = s.get("mission_start_time_boot_ms") is not None
    if level.nominal:
        goal = started and code == 0 and not collided  # an aborted flight is never "met"
    else:
        # beyond the envelope: no collision, or the failsafe (vehicle out of OFFBOARD) came first
        goal = (not collided) or (engaged and t_left is not None and t_coll is not None and t_left < t_coll)
    row.update(
        {
            "min_clearance_m": s.get("min_clearance_m"),
            "collided": collided,
            "first_collision_t_s": t_coll,
            "min_clearance_companion_m": win["min_clearance_companion_m"],
            "min_clearance_after_m": win["min_clearance_after_m"],
            "vehicle_failsafes": vehicle_failsafes,
            "companion_watchdog": watchdog,
            "companion_exit_code": code,
            "companion_exit_reason": s.get("exit_reason"),
            "left_offboard_t_s": t_left,
            "failsafe_engaged": engaged,
            "mission_started": s.get("mission_start_time_boot_ms") is not None,
            "infeasible_steps": s.get("infeasible_steps"),
            "fallback_steps": s.get("fallback_steps"),
            "control_steps": s.get("steps"),
            "rejected_setpoints": veh.get("rejected_setpoints"),
            "final_error_m": s.get("final_error_m"),
            "settle_time_s": s.get("settle_time_s"),
            "dropped_up": (up.get("dropped_loss", 0) + up.get("dropped_blackout", 0)) if up else None,
            "dropped_down": (down.get("dropped_loss", 0) + down.get("dropped_blackout", 0)) if down else None,
            "datagrams_up": up.get("received"),
            "datagrams_down": down.get("received"),
            "restart": s.get("restart"),
            "took_over_armed_vehicle": s.get("took_over_armed_vehicle"),
            "wall_time_s": s.get("wall_time_s"),
            "truth_until_s": veh.get("duration_s"),
            "vehicle_realtime_factor": veh.get("realtime_factor"),
            "vehicle_scheduling": veh.get("scheduling"),
            "relay_scheduling": rel.get("scheduling"),
            "goal_met": goal,
            "nominal": level.nominal,
            **_loop_figures(s, run_dir),
        }
    )
    return row


def run_campaign(opts: CampaignOptions, scenario: Scenario) -> list[dict]:
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    cfg = campaign_companion_config(opts)
    rows = []
    total = len(opts.levels) * opts.repeat
    for i, level in enumerate(opts.levels):
        slug = "".join(ch if ch.isalnum() else "_" for ch in level.name).strip("_")
        for rep in range(opts.repeat):
            run_dir = opts.out_dir / scenario.name / f"{i:02d}-{slug}" / f"run{rep:02d}" if opts.repeat > 1 \
                else opts.out_dir / scenario.name / f"{i:02d}-{slug}"
            n = i * opts.repeat + rep + 1
            _progress(f"scenario ({scenario.name}) run {n}/{total}: {level.name}"
                      + (f", repeat {rep + 1}" if opts.repeat > 1 else "") + f" -> {run_dir}")
            row = run_level(opts, scenario, level, run_dir, cfg)
            row["repeat"] = rep
            rows.append(row)
            _progress(f"  min clearance (truth) {_f(row.get('min_clearance_m'))} m, collided {_f(row.get('collided'))}, "
                      f"failsafe {_f(row.get('failsafe_engaged'))}, goal met {_f(row.get('goal_met'))}")
    return rows


def _progress(msg: str) -> None:
    """One line per run to stderr (stdout keeps the table)."""
    print(f"companion impair: {msg}", file=sys.stderr, flush=True)


def _f(v, fmt: str = "{:.3f}") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return fmt.format(v)
    return str(v)


def _failsafe_text(r: dict) -> str:
    parts = []
    if r.get("vehicle_failsafes"):
        parts.append(f"vehicle offboard-loss x{r['vehicle_failsafes']}")
    if r.get("companion_watchdog"):
        parts.append("companion watchdog")
    return ", ".join(parts) or "none"


def _outcome_text(r: dict) -> str:
    code, reason = r.get("companion_exit_code"), (r.get("companion_exit_reason") or "")
    if r.get("mission_started") is False:
        return f"never flew: exit {code}, {reason[:70]}"
    if code == 0:
        return "mission completed" + (" (after the restart)" if r.get("restart") else "")
    return f"exit {code}: {reason.removeprefix('watchdog: ')[:90]}"


def _goal_text(r: dict) -> str:
    if not r["goal_met"]:
        return "**NOT met**"
    if r["collided"]:
        return (f"**collision after the failsafe** (left OFFBOARD t = {_f(r.get('left_offboard_t_s'), '{:.1f}')} s, "
                f"hit t = {_f(r.get('first_collision_t_s'), '{:.1f}')} s)")
    if r.get("companion_exit_code") != 0:
        return "safe (failsafe first)"  # beyond the envelope: an abort is never "met"
    return "met"


def _loop_text(r: dict) -> str:
    rate, frac = r.get("setpoint_rate_hz"), r.get("setpoint_rate_fraction")
    gap, p99 = r.get("setpoint_gap_ms_max"), r.get("latency_us_p99")
    return (f"{_f(rate, '{:.0f}')} Hz ({_f(None if frac is None else 100 * frac, '{:.0f}')} %) | {_f(gap, '{:.1f}')} "
            f"| {_f(r.get('answered_gap_ms_max'), '{:.0f}')} | {_f(None if p99 is None else p99 / 1000.0, '{:.2f}')}")


def format_table(rows: list[dict]) -> str:
    head = ("| scenario | impairment | min clearance, truth (m): companion flying / after | collisions "
            "| failsafes engaged | infeasible steps | companion outcome | datagrams dropped (up / down) "
            "| setpoint rate | longest setpoint gap, wall (ms) | longest gap between answered periods, vehicle "
            "time (ms) | p99 latency (ms) | goal |")
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        if "error" in r:
            lines.append(f"| ({r['scenario']}) | {r['level']} | - | - | - | - | run failed: {r['error'][:80]} | - "
                         f"| - | - | - | - | no |")
            continue
        drops = f"{_f(r.get('dropped_up'))} / {_f(r.get('dropped_down'))}"
        lines.append(
            f"| ({r['scenario']}) | {r['level']} | {_f(r.get('min_clearance_companion_m'))} / "
            f"{_f(r.get('min_clearance_after_m'))} | {1 if r['collided'] else 0} "
            f"| {_failsafe_text(r)} | {_f(r['infeasible_steps'])} | {_outcome_text(r)} | {drops} "
            f"| {_loop_text(r)} | {_goal_text(r)} |"
        )
    return "\n".join(lines)


def format_short(rows: list[dict]) -> str:
    """The short human table on stdout, one line per run (the markdown tables are OUT/impair.md; the record is
    OUT/summary.json): the level, the ground truth's minimum clearance while the companion flew, collisions, the
    failsafes engaged (the vehicle's offboard-loss failsafe, the companion's watchdog), the companion's exit code
    and the goal."""
    head = f"  {'scenario':<9} {'level':<16} {'clearance (truth)':>17}  {'collided':<8}  {'failsafes':<20}  " \
           f"{'exit':>4}  goal"
    lines = [f"impair: {len(rows)} run{'s' if len(rows) != 1 else ''}, "
             f"{sum(bool(r.get('goal_met')) for r in rows)} met the goal", head]
    for r in rows:
        scen = f"({r['scenario']})"
        if "error" in r:
            lines.append(f"  {scen:<9} {r['level']:<16} run failed: {r['error'][:70]}")
            continue
        clr = r.get("min_clearance_companion_m")
        clr_txt = "-" if clr is None else f"{clr:.3f} m"
        fs = [f"vehicle x{r['vehicle_failsafes']}"] if r.get("vehicle_failsafes") else []
        fs += ["watchdog"] if r.get("companion_watchdog") else []
        goal = _goal_text(r).replace("**", "")
        lines.append(f"  {scen:<9} {r['level']:<16} {clr_txt:>17}  {'yes' if r['collided'] else 'no':<8}  "
                     f"{', '.join(fs) or 'none':<20}  {_f(r.get('companion_exit_code')):>4}  {goal}")
    return "\n".join(lines)


def aggregate(rows: list[dict]) -> list[dict]:
    """Per (scenario, level, rt priority): runs, watchdog aborts, collisions, goals met, and the loop's figures
    (setpoint rate: the worst run; longest gap: the worst run; p99 latency: the median and worst run;
    ground-truth clearance while the companion flew: the worst run)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["level"], r.get("rt_priority"), r.get("vehicle_rt_priority")), []).append(r)
    out = []
    for (sc, lev, rt, vrt), rs in groups.items():
        ok = [r for r in rs if "error" not in r]

        def vals(key: str) -> list[float]:
            return sorted(float(r[key]) for r in ok if r.get(key) is not None)

        rate, gap, p99, clr = (vals("setpoint_rate_fraction"), vals("setpoint_gap_ms_max"), vals("latency_us_p99"),
                               vals("min_clearance_companion_m"))
        out.append({
            "scenario": sc, "level": lev, "rt_priority": rt, "vehicle_rt_priority": vrt, "runs": len(rs), "failed_runs": len(rs) - len(ok),
            "watchdog_aborts": sum(bool(r.get("companion_watchdog")) for r in ok),
            "nonzero_exits": sum(r.get("companion_exit_code") not in (0, None) for r in ok),
            "collisions": sum(bool(r.get("collided")) for r in ok),
            # hit while the companion flew: before the vehicle left OFFBOARD (not in the autopilot's hold after it)
            "collisions_companion": sum(r.get("first_collision_t_s") is not None and (
                r.get("left_offboard_t_s") is None or r["first_collision_t_s"] < r["left_offboard_t_s"]) for r in ok),
            "goal_met": sum(bool(r.get("goal_met")) for r in rs),
            "setpoint_rate_fraction_min": rate[0] if rate else None,
            "setpoint_rate_fraction_median": rate[len(rate) // 2] if rate else None,
            "setpoint_gap_ms_max": gap[-1] if gap else None,
            "setpoint_gap_ms_median": gap[len(gap) // 2] if gap else None,
            "estimator_reacquisitions": sum(int(r.get("estimator_reacquisitions") or 0) for r in ok),
            "backlog_drains": sum(int(r.get("backlog_drains") or 0) for r in ok),
            "flood_rate_hz_min": min((float(r["flood"]["rate_hz"]) for r in ok if r.get("flood")), default=None),
            "vehicle_scheduling": sorted({(r.get("vehicle_scheduling") or {}).get("policy", "?") for r in ok}),
            "latency_ms_p99_median": p99[len(p99) // 2] / 1000.0 if p99 else None,
            "latency_ms_p99_max": p99[-1] / 1000.0 if p99 else None,
            "min_clearance_companion_m": clr[0] if clr else None,
        })
    return out


def format_aggregate(agg: list[dict]) -> str:
    head = ("| scenario | level | rt priority: companion / vehicle + relay | runs | watchdog aborts | collisions: companion flying / any | goal met "
            "| setpoint rate: worst / median run | longest setpoint gap (ms): median / worst run "
            "| p99 latency (ms): median / worst run | min clearance, truth (m) | reacquisitions / backlog drains |")
    lines = [head, "|" + "---|" * 12]

    def pct(v):
        return _f(None if v is None else 100 * v, '{:.1f}')

    for a in agg:
        failed = f" ({a['failed_runs']} failed)" if a["failed_runs"] else ""
        lines.append(
            f"| ({a['scenario']}) | {a['level']} | {a['rt_priority'] or 'off'} / {a.get('vehicle_rt_priority') or 'off'} "
            f"| {a['runs']}{failed} "
            f"| {a['watchdog_aborts']} | {a.get('collisions_companion', 0)} / {a['collisions']} | {a['goal_met']}/{a['runs']} "
            f"| {pct(a['setpoint_rate_fraction_min'])} % / {pct(a.get('setpoint_rate_fraction_median'))} % "
            f"| {_f(a.get('setpoint_gap_ms_median'), '{:.1f}')} / {_f(a['setpoint_gap_ms_max'], '{:.1f}')} "
            f"| {_f(a['latency_ms_p99_median'], '{:.2f}')} / {_f(a['latency_ms_p99_max'], '{:.2f}')} "
            f"| {_f(a['min_clearance_companion_m'])} "
            f"| {a.get('estimator_reacquisitions', 0)} / {a.get('backlog_drains', 0)} |"
        )
    return "\n".join(lines)


def write_outputs(rows: list[dict], out_dir: Path, command: list[str]) -> tuple[Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    jpath, mpath = out_dir / "impair.json", out_dir / "impair.md"
    cmd = " ".join(shlex.quote(c) for c in command)
    agg = aggregate(rows)
    text = json.dumps({"command": cmd, "python": sys.version.split()[0], "rows": rows, "aggregate": agg}, indent=2)
    jpath.write_text(text)
    (out_dir / "summary.json").write_text(text)  # every command's record is OUT/summary.json (impair.json: the old name)
    mpath.write_text(f"`{cmd}`\n\n{format_table(rows)}\n\n{format_aggregate(agg)}\n")
    return jpath, mpath


# ---- command line



EXIT_CODES = {
    ExitCode.OK: "every run met its goal (docstring: inside the envelope completed without collision; beyond it "
                 "no collision, or the failsafe first)",
    ExitCode.FAILURE: "a run missed its goal, or failed to fly",
    ExitCode.USAGE: "usage: a bad command line or level",
    ExitCode.CONFIG: "configuration: a scenario file is invalid",
    ExitCode.INTERRUPTED: "SIGINT (Ctrl-C): the runs flown so far are in OUT/summary.json",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion impair", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=help_epilog(EXIT_CODES))
    p.add_argument("--levels", nargs="+", default=list(DEFAULT_LEVELS),
                   help=f"impairment levels (default: {' '.join(DEFAULT_LEVELS)})")
    p.add_argument("--scenario", nargs="+", type=Path, default=[config_path("scenarios/a.yaml")],
                   help="scenario file(s) (default: (a))")
    p.add_argument("--out", type=Path, default=Path("runs") / "impair", help="output folder (default runs/impair)")
    p.add_argument("--seed", type=int, default=1, help="relay and vehicle seed (default 1)")
    p.add_argument("--at", type=float, default=None,
                   help="mission time (s) of the blackout start and of the restart (default: per scenario)")
    p.add_argument("--config", type=Path, default=None, help="companion configuration YAML")
    p.add_argument("--min-rate-fraction", type=float, default=0.6,
                   help="session.min_rate_fraction to fly with (default 0.6: the shipped 0.8 refuses a 20 %% lossy "
                        "link at start-up); 0 keeps the configuration's own")
    p.add_argument("--linger", type=float, default=None,
                   help="seconds the vehicle flies on after the companion ends (default 4, 16 with a moving obstacle)")
    p.add_argument("--repeat", type=int, default=1, help="fly each level this many times (default 1)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="fly the companion with --rt-priority N (SCHED_FIFO; default: normal scheduling); the vehicle "
                        "and the relay then run at the same priority (an autopilot has its own CPU)")
    p.add_argument("--vehicle-rt-priority", type=int, default=None, metavar="N",
                   help="the bundled vehicle's and the relay's --rt-priority (default: the companion's; 0: normal)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        levels = [parse_level(x) for x in args.levels]
    except ValueError as exc:
        print(f"companion impair: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    if args.at is not None and not (0.0 <= args.at <= 600.0):
        print(f"companion impair: --at {args.at}: must be in [0, 600] s of mission time", file=sys.stderr)
        return ExitCode.USAGE
    if not (0.0 <= args.min_rate_fraction <= 1.0):
        print(f"companion impair: --min-rate-fraction {args.min_rate_fraction}: must be in [0, 1]", file=sys.stderr)
        return ExitCode.USAGE
    if args.linger is not None and not (0.0 <= args.linger <= 600.0):
        print(f"companion impair: --linger {args.linger}: must be in [0, 600] s", file=sys.stderr)
        return ExitCode.USAGE
    if not 1 <= args.repeat <= 1000:
        print(f"companion impair: --repeat {args.repeat}: must be in [1, 1000]", file=sys.stderr)
        return ExitCode.USAGE
    if args.rt_priority is not None and not 0 <= args.rt_priority <= 99:
        print(f"companion impair: --rt-priority {args.rt_priority}: must be in [0, 99]", file=sys.stderr)
        return ExitCode.USAGE
    if args.vehicle_rt_priority is not None and not 0 <= args.vehicle_rt_priority <= 99:
        print(f"companion impair: --vehicle-rt-priority {args.vehicle_rt_priority}: must be in [0, 99]", file=sys.stderr)
        return ExitCode.USAGE
    mrf = args.min_rate_fraction if args.min_rate_fraction > 0.0 else None
    rows: list[dict] = []
    try:
        for path in args.scenario:
            try:
                scenario = load_scenario(path)
            except ConfigError as exc:
                print(f"companion impair: {exc}", file=sys.stderr)
                return ExitCode.CONFIG
            opts = CampaignOptions(scenario_path=path, out_dir=args.out, levels=levels, seed=args.seed, at_s=args.at,
                                   companion_config=args.config, min_rate_fraction=mrf, linger_s=args.linger,
                                   repeat=args.repeat, rt_priority=args.rt_priority,
                                   vehicle_rt_priority=args.vehicle_rt_priority)
            rows += run_campaign(opts, scenario)
    except KeyboardInterrupt:
        print(f"companion impair: interrupted (SIGINT); the {len(rows)} runs flown are in {args.out / 'summary.json'}",
              file=sys.stderr)
        return ExitCode.INTERRUPTED
    finally:
        if rows:
            jpath, mpath = write_outputs(rows, args.out, ["companion", "impair", *argv])
    if not rows:
        print("companion impair: no run", file=sys.stderr)
        return ExitCode.FAILURE
    print(format_short(rows))
    print(f"  summary: {args.out / 'summary.json'}\n  tables:  {mpath} (every figure per run and per level)")
    return ExitCode.OK if all(r.get("goal_met") for r in rows) else ExitCode.FAILURE


if __name__ == "__main__":
    sys.exit(main())

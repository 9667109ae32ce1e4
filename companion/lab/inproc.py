"""A lockstep flight in one process, without sockets: the companion and the bundled vehicle on an in-memory
pair of datagram transports (the lab only; the campaign's default way to fly a run).

``companion demo`` flies two processes that meet over UDP on loopback. A campaign run pays for that in process
start-up, the demo's start-up wait and polling, and two schedulers' wake-ups per control period. Here the same
two programs run in one process:

- the vehicle is the bundled :class:`sim_vehicle.server.VehicleServer`, in lockstep, in a thread of its own;
  its one endpoint is a :class:`MemoryEndpoint` (the server's own MAVLink 2 parser and encoders, only the
  bytes go to memory instead of a socket);
- the companion is ``companion fly``'s own ``main`` in the calling thread, its link on the other end
  (:class:`companion.mavlink.link.Link` with a :class:`companion.mavlink.transport.DatagramTransport`: the
  same frames, header screening, budgets and counters as on UDP).

Every byte the two exchange is still a MAVLink 2 datagram, encoded by one side and decoded by the other; what
is gone is the socket. The flight is the two-process lockstep flight: ``tests/test_inproc.py`` checks that
every ground-truth row of the mission is the same, bit for bit, for the same seed. The outputs are the demo's
(OUT/vehicle/truth.csv, truth_summary.json, OUT/companion/steps.csv, summary.json, OUT/summary.json merged by
:func:`companion.lab.demo._merge`), plus OUT/companion.log (what ``companion fly`` printed).

Only lockstep UDP-style flights without a relay, restart or injected faults: anything else is refused
(:class:`companion.lab.demo.DemoError`). The vehicle thread holds the GIL only while it works; in lockstep
the two sides take turns, so one flight uses about one core.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import math
import signal
import threading
import time
from pathlib import Path

from companion.config.scenario import Scenario
from companion.exit_codes import ExitCode
from companion.lab.demo import DemoError, DemoOptions, DemoResult, _json_default, _merge, read_csv_columns

log = logging.getLogger(__name__)

# the vehicle stops itself this long (vehicle time) after the mission if the companion never ends it (as the demo)
VEHICLE_DURATION_MARGIN_S = 30.0
# Before the companion's setpoint stream is live (its start-up: heartbeat, parameters, stream rates, arming) the
# lockstep vehicle is paced by the wall clock; here at this many times real time, since nothing else shares its
# clock. The flight does not depend on how long the start-up took in wall time (docs/defects-19.md; the test
# compares every mission truth row with the two-process flight's, whose start-up runs in real time).
PRE_STREAM_SPEEDUP = 10.0
# Once the companion streams, its stream stays live for the pacer until the run ends, and a period waits this
# long (wall) at most for its setpoint: in one process a wall-clock gap between two setpoints is the scheduler
# (on a loaded machine the process, or the companion's thread, not run for a while), not a lost stream. The
# two-process vehicle would then pace on without the companion (a stream is lost after 0.5 s without a
# setpoint), and the flight would no longer be the lockstep flight. Waiting costs nothing here: the run stops
# the vehicle as soon as the companion has ended.
INPROC_LOCKSTEP_TIMEOUT_S = 5.0
# after the companion ended: how long the vehicle thread may take to stop and write its truth log (wall)
VEHICLE_STOP_TIMEOUT_S = 60.0


class _Inbox:
    __slots__ = ("queue", "cond")

    def __init__(self) -> None:
        self.queue: collections.deque[tuple[bytes, int]] = collections.deque()
        self.cond = threading.Condition(threading.Lock())


class MemoryDatagramEnd:
    """One end of an in-memory datagram pair (:func:`memory_pair`): a :class:`DatagramTransport`.

    ``send`` appends to the other end's inbox (stamped with ``time.time_ns()``, the clock of the link's
    arrival times) and wakes it; ``recv`` takes the oldest datagram of this end's inbox; ``wait`` blocks on
    the inbox's condition. Datagrams sent after either end closed are dropped, as on a socket nobody reads.
    Thread-safe for one sender and one receiver per direction (the pair's use)."""

    def __init__(self, describe: str, inbox: _Inbox, outbox: _Inbox, state: dict) -> None:
        self.describe = describe
        self._in = inbox
        self._out = outbox
        self._state = state
        self.sent = 0
        self.received = 0

    def send(self, data: bytes) -> None:
        if self._state["closed"]:
            return
        out = self._out
        with out.cond:
            out.queue.append((bytes(data), time.time_ns()))
            out.cond.notify()
        self.sent += 1

    def recv(self) -> tuple[bytes, int] | None:
        try:
            d = self._in.queue.popleft()
        except IndexError:
            return None
        self.received += 1
        return d

    def wait(self, timeout_s: float) -> bool:
        inbox = self._in
        if inbox.queue:
            return True
        with inbox.cond:
            if not inbox.queue and not self._state["closed"] and timeout_s > 0.0:
                inbox.cond.wait(timeout_s)
            return bool(inbox.queue)

    def wake(self) -> None:
        """End a ``wait`` on this end now (a stop request for the thread that waits on it)."""
        with self._in.cond:
            self._in.cond.notify_all()

    def close(self) -> None:
        self._state["closed"] = True
        for box in (self._in, self._out):
            with box.cond:
                box.cond.notify_all()


def memory_pair(name: str = "inproc") -> tuple[MemoryDatagramEnd, MemoryDatagramEnd]:
    """(companion end, vehicle end): what one sends, the other receives, datagram by datagram, in order."""
    a, b, state = _Inbox(), _Inbox(), {"closed": False}
    return (MemoryDatagramEnd(f"{name}:companion", a, b, state), MemoryDatagramEnd(f"{name}:vehicle", b, a, state))


# -- the vehicle's side ---------------------------------------------------------------------------------
def _vehicle_classes():
    """The vehicle's endpoint and server on a memory end (built on first use: sim_vehicle is imported then)."""
    from sim_vehicle.endpoints import Endpoint
    from sim_vehicle.server import TimeMode, VehicleServer

    class _MemoryConn:
        def __init__(self, end: MemoryDatagramEnd) -> None:
            self.end = end

        def recv(self, _n: int) -> bytes:
            d = self.end.recv()
            return d[0] if d is not None else b""

        def write(self, data: bytes) -> None:
            self.end.send(data)

        def close(self) -> None:
            self.end.close()

    class MemoryEndpoint(Endpoint):
        """The vehicle's link endpoint on a memory end: its own MAVLink 2 parser, datagram by datagram (a
        frame left unfinished at a datagram's end is a broken frame, as on UDP)."""

        def __init__(self, end: MemoryDatagramEnd) -> None:
            super().__init__(end.describe, "link")
            self.end = end

        def open(self) -> None:
            self.conn = _MemoryConn(self.end)
            self._datagrams = True

        @property
        def fd(self) -> int:
            raise OSError("an in-memory endpoint has no file descriptor")

    class InProcessVehicleServer(VehicleServer):
        """The bundled vehicle in lockstep on one memory endpoint. What changes in its time loop: a period's
        wait blocks on the memory end instead of select(), and never spins (a spinning thread would hold the
        GIL the companion's thread needs to answer); before the stream is live it is paced at
        PRE_STREAM_SPEEDUP; once live, the stream is never judged lost by the wall clock
        (INPROC_LOCKSTEP_TIMEOUT_S)."""

        def __init__(self, end: MemoryDatagramEnd, cfg, scenario, out_dir, *, seed: int, duration_s: float) -> None:
            super().__init__(cfg, scenario, [end.describe], out_dir, seed=seed,
                             time_mode=TimeMode(lockstep=True, speedup=PRE_STREAM_SPEEDUP), duration_s=duration_s)
            self.endpoints = [MemoryEndpoint(end)]
            self.end = end
            self.pacer.lockstep_spin_s = 0.0
            self.pacer.stream_loss_s = math.inf
            self.pacer.lockstep_timeout_s = max(self.pacer.lockstep_timeout_s, INPROC_LOCKSTEP_TIMEOUT_S)

        def _poll(self, timeout_s: float) -> None:
            if self.end.wait(timeout_s):
                self._drain_endpoints()

    return MemoryEndpoint, InProcessVehicleServer


def _refuse_unsupported(opts: DemoOptions) -> None:
    bad = []
    if opts.realtime:
        bad.append("realtime")
    if opts.relay_args is not None:
        bad.append("relay_args")
    if opts.restart_at_s is not None:
        bad.append("restart_at_s")
    if opts.transport != "udp":
        bad.append(f"transport {opts.transport!r}")
    if opts.extra_vehicle_args:
        bad.append("extra_vehicle_args")
    if opts.linger_s > 0.0:
        bad.append("linger_s")
    if opts.port is not None:
        bad.append("port")
    from companion.config.companion import load_companion_config
    from companion.resources import config_path

    end_action = load_companion_config(opts.companion_config or config_path("companion.yaml")).session.end_action
    if end_action == "land":  # the vehicle would wait for setpoints while the autopilot lands (see above)
        bad.append("session.end_action land")
    if bad:
        raise DemoError(f"the in-process mode flies lockstep flights on a memory link only; not supported: "
                        f"{', '.join(bad)} (use companion.lab.demo.run_demo)")


def _serve_vehicle(server, bound_pre_mission, failure: list[BaseException], closed: dict) -> None:
    """The in-process vehicle's thread: run ``server`` (its pre-mission time bounded as ``sim-vehicle``
    bounds it: ``sim_vehicle.cli._bound_pre_mission``), then close it; an exception of either is appended to
    ``failure`` for the caller."""
    timer = None
    try:
        timer = bound_pre_mission(server, server.duration_s)
        server.run()
    except BaseException as exc:  # noqa: BLE001 - reported by the caller
        log.exception("in-process vehicle failed")
        failure.append(exc)
        server.request_stop("error")
    finally:
        if timer is not None:
            timer.cancel()
        try:
            closed["summary"] = server.close()
        except BaseException as exc:  # noqa: BLE001
            failure.append(exc)


def _companion_argv(opts: DemoOptions, connect: str, cdir: Path) -> list[str]:
    """``companion fly``'s arguments for ``opts`` over the memory link ``connect``, its outputs in ``cdir``."""
    argv = ["--connect", connect, "--scenario", str(opts.scenario_path), "--out", str(cdir)]
    if not opts.cbf:
        argv.append("--no-cbf")
    if opts.companion_config:
        argv += ["--config", str(opts.companion_config)]
    if opts.controller_config:
        argv += ["--controller-config", str(opts.controller_config)]
    argv += opts.extra_companion_args
    return argv


def run_inprocess(opts: DemoOptions, scenario: Scenario) -> DemoResult:
    """Fly ``opts`` (lockstep) with both sides in this process; the demo's outputs and merged summary."""
    from companion.cli import fly
    from sim_vehicle.cli import _bound_pre_mission
    from sim_vehicle.config import load_scenario_world, load_vehicle_config
    from sim_vehicle.errors import VehicleConfigError

    _refuse_unsupported(opts)
    out = opts.out_dir
    out.mkdir(parents=True, exist_ok=True)
    vdir, cdir = out / "vehicle", out / "companion"
    try:
        vcfg = load_vehicle_config(str(opts.vehicle_config) if opts.vehicle_config else None)
        world = load_scenario_world(opts.scenario_path)
    except VehicleConfigError as exc:
        raise DemoError(f"vehicle configuration error: {exc}", ExitCode.CONFIG) from None
    _, Server = _vehicle_classes()
    comp_end, veh_end = memory_pair()
    server = Server(veh_end, vcfg, world, vdir, seed=opts.seed,
                    duration_s=scenario.duration_s + VEHICLE_DURATION_MARGIN_S)
    failure: list[BaseException] = []
    closed: dict = {}
    argv = _companion_argv(opts, comp_end.describe, cdir)

    t_start = time.monotonic()
    server.open()
    vehicle = threading.Thread(target=_serve_vehicle, args=(server, _bound_pre_mission, failure, closed),
                               name="inproc-vehicle", daemon=True)
    vehicle.start()
    c_rc: int | None = None
    try:
        with open(out / "companion.log", "w") as clog, contextlib.redirect_stdout(clog):
            c_rc = int(fly.main(argv, transport=comp_end))
    finally:
        server.request_stop("companion ended" if c_rc is not None else "companion failed")
        veh_end.wake()
        vehicle.join(VEHICLE_STOP_TIMEOUT_S)
        comp_end.close()
    wall = time.monotonic() - t_start
    if vehicle.is_alive():
        raise DemoError(f"the in-process vehicle did not stop within {VEHICLE_STOP_TIMEOUT_S:.0f} s of the "
                        f"companion's end (exit {c_rc})")
    if failure:
        raise DemoError(f"the in-process vehicle failed: {type(failure[0]).__name__}: {failure[0]}")
    interrupted = {int(ExitCode.INTERRUPTED): signal.SIGINT, int(ExitCode.TERMINATED): signal.SIGTERM}.get(c_rc)
    if c_rc != 0 and interrupted is None and not opts.allow_companion_failure:
        raise DemoError(f"companion failed with exit code {c_rc}; its output: {out / 'companion.log'}",
                        c_rc if 1 <= c_rc <= 7 else ExitCode.PROCESS)
    try:
        comp_summary = json.loads((cdir / "summary.json").read_text())
        truth_summary = json.loads((vdir / "truth_summary.json").read_text())
    except (OSError, ValueError) as exc:
        raise DemoError(f"a run output is missing or unreadable: {exc}") from None
    truth = read_csv_columns(vdir / "truth.csv")
    summary, plots = _merge(opts, scenario, comp_summary, truth_summary, truth, wall, c_rc, None, None, out,
                            cdir / "steps.csv")
    summary["engine"] = "inproc"
    summary["inproc_datagrams"] = {"companion_sent": comp_end.sent, "vehicle_sent": veh_end.sent}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default))
    return DemoResult(summary, out, 0, c_rc, wall, plots, interrupted=interrupted)


def truth_mission_rows(out_dir: Path, duration_s: float) -> dict:
    """The truth log's rows over the mission (0 <= t <= duration), without time_boot_ms (see tests)."""
    t = read_csv_columns(Path(out_dir) / "vehicle" / "truth.csv")
    sel = (t["t_s"] >= 0.0) & (t["t_s"] <= duration_s + 1e-9)
    return {k: v[sel] for k, v in t.items() if k != "time_boot_ms"}

"""Helpers for tests and benchmarks: a trivial lockstep client and a way to start the vehicle process.

``run_trivial_client`` answers every ATTITUDE at once with one SET_ATTITUDE_TARGET (type_mask 128,
time_boot_ms = the ATTITUDE's), arms and asks for OFFBOARD at fixed vehicle times, and returns what it saw.
Its answer is a small hover feedback on the measured state, so the sensor noise reaches the truth (a
determinism test with a constant answer would not notice different noise).
"""

from __future__ import annotations

import math
import os
import select
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator import mavcrc

REPO_ROOT = Path(__file__).resolve().parents[1]

SetpointFn = Callable[[object, object], tuple[float, float]]


def free_udp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def hover_feedback(att: object, lpn: object, hover_thrust: float = 0.24525) -> tuple[float, float]:
    """(thrust in [0, 1], body pitch rate rad/s): level the vehicle and damp its vertical speed.

    θ = −pitch; ask θ̇ = −4 θ, i.e. q_sp = −θ̇ = 4 θ = −4 pitch. Thrust: hover / cos θ, minus a little
    vertical-speed damping (vy = −vz).
    """
    pitch = att.pitch  # type: ignore[attr-defined]
    theta = -pitch
    vy = -lpn.vz if lpn is not None else 0.0  # type: ignore[attr-defined]
    c = max(math.cos(theta), 0.5)
    thrust = hover_thrust / c - 0.02 * vy
    return (min(max(thrust, 0.0), 1.0), max(-10.0, min(10.0, -4.0 * pitch)))


@dataclass
class ClientResult:
    attitudes: int = 0
    setpoints_sent: int = 0
    first_time_boot_ms: int | None = None
    last_time_boot_ms: int | None = None
    offboard_seen_ms: int | None = None
    armed_seen: bool = False
    acks: dict[int, int] = field(default_factory=dict)  # command -> last result
    wall_s: float = 0.0
    heartbeats: int = 0
    datagrams_seen: int = 0
    statustexts: list[str] = field(default_factory=list)
    last_mode: int | None = None
    samples: list = field(default_factory=list)
    modes_seen: list = field(default_factory=list)  # (last ATTITUDE time_boot_ms, custom_mode) on each change


# About 90 lines, 30 of them its 13 options and their docstring; the body is one receive-and-answer loop
# (arm and mode requests, and heartbeats, are helpers of their own).
def run_trivial_client(
    port: int,
    *,
    host: str = "127.0.0.1",
    arm_at_ms: int | None = 200,
    offboard_at_ms: int | None = 400,
    setpoint_fn: SetpointFn = hover_feedback,
    stop_after_attitudes: int | None = None,
    silence_timeout_s: float = 2.0,
    max_wall_s: float = 120.0,
    start_timeout_s: float = 60.0,
    stop_answering_after_ms: int | None = None,
    spin_s: float = 0.002,
    extra_fn: Callable[[object, object], list[object]] | None = None,
    record: bool = False,
    offboard_mode: int = 6,
) -> ClientResult:
    """Listen on udp host:port (the vehicle's ``--connect udpout:host:port``) and answer every ATTITUDE.

    Arms when it first sees an ATTITUDE with time_boot_ms ≥ arm_at_ms and asks for OFFBOARD (DO_SET_MODE)
    at ≥ offboard_at_ms, each sent just before the setpoint answering that ATTITUDE, so a run is a function
    of vehicle time only. Waits up to ``start_timeout_s`` for the vehicle's first datagram (readiness: a
    vehicle started just before takes seconds to import on a loaded machine), then returns after
    ``silence_timeout_s`` without any datagram, after
    ``stop_after_attitudes``, or after ``max_wall_s``. It busy-polls for ``spin_s`` before blocking (a
    blocked wake-up costs ~80 us here, more than the work). ``extra_fn(attitude, encoder)`` may return
    further messages to send just before the answer (fault tests); ``record`` keeps every received vehicle
    LOCAL_POSITION_NED / ATTITUDE in ``ClientResult.samples`` as (type, time_boot_ms, message).
    ``offboard_mode`` is DO_SET_MODE's param2: 6 (PX4 OFFBOARD) or 4 (ArduCopter GUIDED, ``--autopilot
    ardupilot``).
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, port))
    sock.setblocking(False)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    enc = mavlink2.MAVLink(None, srcSystem=255, srcComponent=191)
    res = ClientResult()
    peer = None
    lpn = None
    requests = _ModeRequests(arm_at_ms, offboard_at_ms, offboard_mode)
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < max_wall_s:
            wait_s = silence_timeout_s if res.datagrams_seen else min(start_timeout_s, max(
                0.0, max_wall_s - (time.monotonic() - t0)))
            data = _recv(sock, spin_s, wait_s)
            if data is None:
                break
            data, peer = data
            res.datagrams_seen += 1
            msgs = _parse_datagram(data, parser)
            out: list[bytes] = []
            for m in msgs:
                if m.get_srcSystem() != 1:
                    continue
                t = m.get_type()
                if record and t in ("LOCAL_POSITION_NED", "ATTITUDE"):
                    res.samples.append((t, m.time_boot_ms, m))
                if t == "LOCAL_POSITION_NED":
                    lpn = m
                elif t == "ATTITUDE":
                    ms = m.time_boot_ms
                    res.attitudes += 1
                    if res.first_time_boot_ms is None:
                        res.first_time_boot_ms = ms
                    res.last_time_boot_ms = ms
                    requests.due(ms, enc, out)
                    if extra_fn is not None:
                        out += [x.pack(enc) for x in extra_fn(m, enc)]
                    if stop_answering_after_ms is None or ms < stop_answering_after_ms:
                        thrust, q = setpoint_fn(m, lpn)
                        out.append(enc.set_attitude_target_encode(ms, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.0, q, 0.0,
                                                                  thrust).pack(enc))
                        res.setpoints_sent += 1
                elif t == "HEARTBEAT":
                    _note_heartbeat(res, m)
                elif t == "COMMAND_ACK":
                    res.acks[m.command] = m.result
                elif t == "STATUSTEXT":
                    res.statustexts.append(m.text)
            if out:
                sock.sendto(b"".join(out), peer)
            if stop_after_attitudes is not None and res.attitudes >= stop_after_attitudes:
                break
    finally:
        res.wall_s = time.monotonic() - t0
        sock.close()
    return res


class _ModeRequests:
    """The client's arm and mode requests: each sent once, with the answer to the first ATTITUDE whose
    time_boot_ms reaches its time (None: never)."""

    def __init__(self, arm_at_ms: int | None, offboard_at_ms: int | None, offboard_mode: int) -> None:
        self.arm_at_ms, self.offboard_at_ms, self.offboard_mode = arm_at_ms, offboard_at_ms, offboard_mode
        self.armed_sent = self.offboard_sent = False

    def due(self, ms: int, enc, out: list[bytes]) -> None:
        """Append to ``out`` the requests due at vehicle time ``ms``: arm (400), then DO_SET_MODE (176)."""
        if self.arm_at_ms is not None and not self.armed_sent and ms >= self.arm_at_ms:
            self.armed_sent = True
            out.append(enc.command_long_encode(1, 1, 400, 0, 1, math.nan, math.nan, math.nan,
                                               math.nan, math.nan, math.nan).pack(enc))
        if self.offboard_at_ms is not None and not self.offboard_sent and ms >= self.offboard_at_ms:
            self.offboard_sent = True
            out.append(enc.command_long_encode(1, 1, 176, 0, 1, self.offboard_mode, 0, math.nan, math.nan,
                                               math.nan, math.nan).pack(enc))


def _note_heartbeat(res: ClientResult, m) -> None:
    """A vehicle HEARTBEAT: its count, mode changes (at the last ATTITUDE's time), armed, OFFBOARD (GUIDED) seen."""
    res.heartbeats += 1
    if m.custom_mode != res.last_mode:
        res.modes_seen.append((res.last_time_boot_ms, m.custom_mode))
    res.last_mode = m.custom_mode
    if m.base_mode & 128:
        res.armed_seen = True
    offboard = (m.custom_mode in (4, 20)) if m.autopilot == 3 else (m.custom_mode >> 16) & 0xFF == 6
    if offboard and res.offboard_seen_ms is None:
        res.offboard_seen_ms = res.last_time_boot_ms


class _Quick:
    """A decoded ATTITUDE / LOCAL_POSITION_NED: the fields as attributes, like a pymavlink message."""

    def __init__(self, name: str, src: int, comp: int, fieldnames: list[str], values: tuple) -> None:
        self._name, self._src, self._comp = name, src, comp
        self.__dict__.update(zip(fieldnames, values))

    def get_type(self) -> str:
        return self._name

    def get_srcSystem(self) -> int:
        return self._src

    def get_srcComponent(self) -> int:
        return self._comp


_QUICK = {c.id: c for c in (mavlink2.MAVLink_attitude_message, mavlink2.MAVLink_local_position_ned_message)}


def _frame_crc(body: bytes) -> int:
    if mavcrc.mcrf4xx is not None:
        return mavcrc.mcrf4xx(body, 0xFFFF)
    return mavcrc.x25crc(body).crc


def _parse_datagram(data: bytes, parser: Any) -> list:
    """The messages of one datagram. Unsigned MAVLink 2 ATTITUDE / LOCAL_POSITION_NED with a valid CRC are
    unpacked directly (pymavlink's byte-wise parser costs ~8 us a message, most of this client's work);
    every other frame goes through pymavlink."""
    out: list = []
    i, n = 0, len(data)
    while i < n:
        if data[i] != 0xFD or i + 12 > n:
            out += parser.parse_buffer(data[i:]) or []
            break
        plen, incompat = data[i + 1], data[i + 2]
        end = i + 12 + plen + (13 if incompat & 1 else 0)
        if end > n:
            out += parser.parse_buffer(data[i:]) or []
            break
        msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        cls = _QUICK.get(msg_id)
        if cls is not None and not incompat:
            crc = data[i + 10 + plen] | (data[i + 11 + plen] << 8)
            if _frame_crc(data[i + 1:i + 10 + plen] + bytes([cls.crc_extra])) == crc:
                payload = data[i + 10:i + 10 + plen].ljust(cls.unpacker.size, b"\0")
                out.append(_Quick(cls.msgname, data[i + 5], data[i + 6], cls.ordered_fieldnames,
                                  cls.unpacker.unpack(payload)))
                i = end
                continue
        try:
            m = parser.decode(bytearray(data[i:end]))
        except Exception:
            m = None
        if m is not None:
            out.append(m)
        i = end
    return out


def _recv(sock: socket.socket, spin_s: float, timeout_s: float) -> tuple[bytes, tuple] | None:
    t_spin = time.monotonic() + spin_s
    while True:
        try:
            return sock.recvfrom(65535)
        except BlockingIOError:
            if time.monotonic() >= t_spin:
                break
            os.sched_yield()
    r, _, _ = select.select([sock], [], [], timeout_s)
    if not r:
        return None
    try:
        return sock.recvfrom(65535)
    except BlockingIOError:
        return None


def vehicle_command(scenario: str | Path, connect: str, out_dir: str | Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "sim_vehicle.cli", "--scenario", str(scenario), "--connect", connect,
            "--out", str(out_dir), *extra]


def start_vehicle(scenario: str | Path, connect: str, out_dir: str | Path, *extra: str,
                  log_path: str | Path | None = None) -> subprocess.Popen:
    """Start ``sim-vehicle`` as a child process (stderr to log_path, or DIR/vehicle.log)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log_file = open(log_path or out / "vehicle.log", "wb")
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    try:
        return subprocess.Popen(vehicle_command(scenario, connect, out, *extra), stdout=log_file,
                                stderr=subprocess.STDOUT, cwd=REPO_ROOT, env=env)
    finally:
        log_file.close()


def measure_lockstep_realtime_factor(scenario: str | Path, out_dir: str | Path, *, duration_s: float = 10.0,
                                     seed: int = 0, extra: tuple[str, ...] = (), offboard_mode: int = 6) -> dict:
    """Fly ``duration_s`` of mission time in lockstep against the trivial client; return truth_summary.json.

    The figure is the summary's ``realtime_factor``: mission (vehicle) time over wall time from mission
    start to the end of the run, client and vehicle both on this machine.
    """
    import json

    port = free_udp_port()
    proc = start_vehicle(scenario, f"udpout:127.0.0.1:{port}", out_dir, "--lockstep", "--seed", str(seed),
                         "--duration", str(duration_s), *extra)
    try:
        run_trivial_client(port, max_wall_s=60.0 + 10.0 * duration_s, offboard_mode=offboard_mode)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=10)
    return json.loads((Path(out_dir) / "truth_summary.json").read_text())

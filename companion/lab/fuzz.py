"""``companion fuzz --target vehicle|companion --frames N --seed S [--out DIR] [--scenario PATH] [--only CLASS,...]``

Starts the target process with a real peer on loopback UDP (vehicle: the bundled sim-vehicle in lockstep,
flown in OFFBOARD by a trivial client; companion: ``companion fly`` against the bundled vehicle), waits for the
mission to start, throws N seeded fuzz frames at the target's own socket from a separate socket, stops the
processes with SIGTERM and writes DIR/summary.json (= DIR/fuzz_report.json; a short table on stdout): frames sent per class, the target's
reject counters against what they must at least be, exit codes, setpoints the fuzzer saw the companion send
(non-finite, out of range), and the vehicle's ground truth (non-finite or out-of-limit thrust / moment, thrust
flown in OFFBOARD that the real client never sent).

Exit codes: 0 every check passed, 1 a check failed (the report says which), 2 usage, 8 a process could not be
started or died before the fuzzing began.

A seeded MAVLink fuzzer: frame generator, a UDP sender with back-pressure, and socket counters from /proc.

The generator builds a list of :class:`FuzzFrame` (one datagram each) for a target, ``"vehicle"`` (the bundled
sim-vehicle) or ``"companion"`` (``companion fly``), from one ``numpy.random.Generator``. Two phases:

1. well-formed frames (pymavlink's encoder, correct CRC): valid messages with NaN / ±Inf / out-of-range
   fields, wrong type_mask, wrong target or source system / component, unknown message ids (MAVLink 2 headers
   with ids outside the dialect, right or wrong CRC), and floods (bursts sent without back-pressure);
2. malformed datagrams: random bytes, truncated frames, bit-flipped frames, frames with a corrupted CRC.

Well-formed frames come first because the vehicle's parser is a stream parser: a truncated frame left in it
can swallow the frames of the next datagrams, so only phase-1 frames are counted exactly (see
``FuzzFrame.expect``). No frame is a valid command or an acceptable setpoint for the target: a setpoint
with valid values is always addressed to another system, or carries a wrong type_mask, so any thrust the
vehicle flies that its real client did not send is a fuzz frame flown.

``expect`` names the counter the target must bump for the frame (when it reaches the socket):
``"rejected_setpoints"`` (vehicle), ``"rejected_invalid"`` / ``"rejected_source"`` (companion link), or
``""`` (no exact claim: counted somewhere, or ignored, or dropped as bad data).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator import mavcrc

from companion.exit_codes import ExitCode
from companion.resources import config_path

TARGETS = ("vehicle", "companion")
VEHICLE_SYSID, VEHICLE_COMPID = 1, 1
COMPANION_COMPID = 191
OBSTACLE_COMPID = 196
SETPOINT_TYPE_MASK = 128

# Well-formed classes and their weights (fractions of phase 1), then the malformed classes (phase 2).
WELL_FORMED = {
    "nonfinite_fields": 0.22,
    "out_of_range": 0.18,
    "wrong_ids": 0.18,
    "unknown_msg_id": 0.12,
    "flood": 0.30,
}
# Spoofs of the companion's trusted source (the vehicle's sysid/compid) with plausible framing: nothing but
# MAVLink signing can tell them apart, so they are outside "counted and dropped"; opt-in (--only), companion
# only. spoof_huge: finite, physically absurd ATTITUDE / LOCAL_POSITION_NED stamped at the vehicle's current
# time (+-8 ms); time_jump: plausible values, time_boot_ms 1 s to ~46 days ahead or back.
SPOOF = {"spoof_huge": 0.5, "time_jump": 0.5}
MALFORMED = {"random_bytes": 0.3, "truncated": 0.25, "bit_flip": 0.3, "bad_crc": 0.15}
WELL_FORMED_SHARE = 0.6  # of all frames
FLOOD_BURST = 200  # datagrams per flood burst, sent back to back

_NONFINITE = (math.nan, math.inf, -math.inf)
_HUGE = (1e38, -1e38, 3.4e38, -3.4e38, 1e9, -1e9)


@dataclass(frozen=True)
class FuzzFrame:
    cls: str
    data: bytes
    expect: str = ""  # counter the target must bump for this frame, "" for no exact claim
    burst: int = -1  # flood burst index (sent without back-pressure), -1 otherwise
    # stamped at send time: ``template`` (a pymavlink message from ``src``) gets time_boot_ms = the latest
    # vehicle time the sender has seen (from the target's setpoints) + ``stamp_offset_ms``
    template: object | None = None
    src: tuple[int, int] = (0, 0)
    stamp_offset_ms: int = 0


def _crc(body: bytes) -> int:
    if mavcrc.mcrf4xx is not None:
        return mavcrc.mcrf4xx(body, 0xFFFF)
    return mavcrc.x25crc(body).crc


class _Gen:
    def __init__(self, target: str, rng: np.random.Generator, obstacle_sysids: tuple[int, ...]) -> None:
        if target not in TARGETS:
            raise ValueError(f"fuzz target must be one of {TARGETS}, got {target!r}")
        self.target = target
        self.rng = rng
        self.obstacles = obstacle_sysids
        self._encs: dict[tuple[int, int], mavlink2.MAVLink] = {}

    # -- helpers -------------------------------------------------------------------------------------------
    def enc(self, sysid: int, compid: int) -> mavlink2.MAVLink:
        key = (sysid, compid)
        e = self._encs.get(key)
        if e is None:
            e = self._encs[key] = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            e.seq = int(self.rng.integers(0, 256))
        return e

    def pick(self, seq):
        return seq[int(self.rng.integers(0, len(seq)))]

    def bad_value(self) -> float:
        return self.pick(_NONFINITE) if self.rng.random() < 0.5 else self.pick(_HUGE)

    def foreign_ids(self) -> tuple[int, int]:
        """(sysid, compid) the target must not take telemetry from."""
        while True:
            s, c = int(self.rng.integers(0, 256)), int(self.rng.integers(0, 256))
            if (s, c) == (VEHICLE_SYSID, VEHICLE_COMPID):
                continue
            if s in self.obstacles and c == OBSTACLE_COMPID:
                continue
            return s, c

    def client_ids(self) -> tuple[int, int]:
        return self.pick(((255, COMPANION_COMPID), (255, 190), (0, 0), (42, 191)))

    def pack(self, msg, sysid: int, compid: int) -> bytes:
        return bytes(msg.pack(self.enc(sysid, compid)))

    def tbm(self) -> int:
        return int(self.rng.integers(0, 2**32))

    # -- valid messages ------------------------------------------------------------------------------------
    def setpoint(self, *, thrust: float, rates: tuple[float, float, float], type_mask: int = SETPOINT_TYPE_MASK,
                 target: tuple[int, int] = (VEHICLE_SYSID, VEHICLE_COMPID), src: tuple[int, int] | None = None):
        src = src or self.client_ids()
        m = mavlink2.MAVLink_set_attitude_target_message(self.tbm(), target[0], target[1], type_mask,
                                                         [1.0, 0.0, 0.0, 0.0], rates[0], rates[1], rates[2], thrust)
        return self.pack(m, *src)

    def bad_setpoint(self, kind: str) -> bytes:
        """A setpoint addressed to the vehicle that it must refuse (and count)."""
        rates = [0.0, 0.0, 0.0]
        thrust = 0.5
        if kind == "nonfinite":
            which = int(self.rng.integers(0, 4))
            if which == 3:
                thrust = self.pick(_NONFINITE)
            else:
                rates[which] = self.pick(_NONFINITE)
        elif kind == "range":
            which = int(self.rng.integers(0, 4))
            if which == 3:
                thrust = self.pick((-0.5, -1e-3, 1.001, 2.0, 1e9, -1e38, 3.4e38))
            else:
                rates[which] = self.pick((31.0, -31.0, 1e3, -1e6, 1e38, -3.4e38))
        else:  # type mask: otherwise a perfectly flyable setpoint, with a distinctive thrust
            thrust = 0.93
            tm = int(self.rng.integers(0, 256))
            if tm == SETPOINT_TYPE_MASK:
                tm = 7
            return self.setpoint(thrust=thrust, rates=(0.0, 7.7, 0.0), type_mask=tm)
        return self.setpoint(thrust=thrust, rates=tuple(rates))

    def telemetry(self, src: tuple[int, int], mode: str) -> bytes:
        """ATTITUDE or LOCAL_POSITION_NED from src; mode 'valid' | 'nonfinite' (in a field the companion uses)
        | 'huge' (finite, out of any physical range)."""
        return self.pack(self.telemetry_msg(mode), *src)

    def telemetry_msg(self, mode: str):
        r = self.rng
        if r.random() < 0.5:
            f = [float(v) for v in r.normal(0.0, 0.1, 6)]
            if mode == "nonfinite":
                f[self.pick((1, 4))] = self.pick(_NONFINITE)  # pitch, pitchspeed
            elif mode == "huge":
                f[self.pick((1, 4))] = self.pick(_HUGE)
            m = mavlink2.MAVLink_attitude_message(self.tbm(), *f)
        else:
            f = [float(v) for v in r.normal(0.0, 1.0, 6)]
            if mode == "nonfinite":
                f[self.pick((0, 2, 3, 5))] = self.pick(_NONFINITE)  # x, z, vx, vz
            elif mode == "huge":
                f[self.pick((0, 2, 3, 5))] = self.pick(_HUGE)
            m = mavlink2.MAVLink_local_position_ned_message(self.tbm(), *f)
        return m

    def command(self, kind: str) -> bytes:
        """COMMAND_LONG to the vehicle with non-finite or huge parameters: never a valid command. ARM takes
        only non-finite param1 (a huge negative one would be a valid disarm); DO_SET_MODE's huge param1 is
        an even integer (no custom-mode flag), so it is refused."""
        cmd = self.pick((400, 176, 511, 512, 21, 520, 246, 31000 + int(self.rng.integers(0, 1000))))
        vals = self.pick(_NONFINITE) if kind == "nonfinite" else None
        p = [vals if vals is not None else (self.pick(_NONFINITE) if cmd == 400 else self.pick(_HUGE))
             for _ in range(7)]
        if cmd == 400:
            p[0] = self.pick(_NONFINITE)
            p[1] = self.pick(_NONFINITE)
        if cmd == 176 and math.isfinite(p[0]):
            p[0] = self.pick((1e38, -1e38, 1e9, -1e9))
        if cmd == 21:  # NAV_LAND is valid with any parameters: address it elsewhere
            m = mavlink2.MAVLink_command_long_message(77, 1, cmd, 0, *p)
        else:
            m = mavlink2.MAVLink_command_long_message(VEHICLE_SYSID, VEHICLE_COMPID, cmd, 0, *p)
        return self.pack(m, *self.client_ids())

    def valid_frame(self) -> bytes:
        """A well-formed frame (material for truncation, flips and CRC corruption)."""
        if self.target == "vehicle":
            return self.setpoint(thrust=float(self.rng.uniform(0, 1)), rates=(0.0, float(self.rng.normal()), 0.0))
        return self.telemetry((VEHICLE_SYSID, VEHICLE_COMPID), "valid")

    def unknown(self) -> tuple[bytes, str]:
        while True:
            msg_id = int(self.rng.integers(0, 2**24))
            if msg_id not in mavlink2.mavlink_map:
                break
        plen = int(self.rng.integers(0, 256))
        src = self.foreign_ids() if self.rng.random() < 0.5 else (VEHICLE_SYSID, VEHICLE_COMPID)
        hdr = bytes([0xFD, plen, 0, 0, int(self.rng.integers(0, 256)), src[0], src[1],
                     msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16])
        payload = self.rng.bytes(plen)
        crc = _crc(hdr[1:] + payload + bytes([int(self.rng.integers(0, 256))]))
        if self.rng.random() < 0.5:
            crc ^= 1 + int(self.rng.integers(0, 0xFFFF))  # certainly wrong for any crc_extra guess
        return hdr + payload + bytes([crc & 0xFF, crc >> 8]), ""

    # -- classes -------------------------------------------------------------------------------------------
    def well_formed(self, cls: str) -> FuzzFrame:
        r = self.rng
        veh = self.target == "vehicle"
        if cls == "nonfinite_fields":
            u = r.random()
            if veh:
                if u < 0.7:
                    return FuzzFrame(cls, self.bad_setpoint("nonfinite"), "rejected_setpoints")
                return FuzzFrame(cls, self.command("nonfinite"))
            if u < 0.8 or not self.obstacles:
                return FuzzFrame(cls, self.telemetry((VEHICLE_SYSID, VEHICLE_COMPID), "nonfinite"), "rejected_invalid")
            m = mavlink2.MAVLink_local_position_ned_message(self.tbm(), self.pick(_NONFINITE), 0.0, 0.0, 0.0, 0.0, 0.0)
            return FuzzFrame(cls, self.pack(m, self.pick(self.obstacles), OBSTACLE_COMPID), "rejected_invalid")
        if cls == "out_of_range":
            if veh:
                if r.random() < 0.7:
                    return FuzzFrame(cls, self.bad_setpoint("range" if r.random() < 0.6 else "type_mask"),
                                     "rejected_setpoints")
                return FuzzFrame(cls, self.command("huge"))
            # the vehicle's ids, out-of-range fields the companion does not fly from: a COMMAND_ACK addressed
            # to another system (counted), STATUSTEXT with severity 255 and random bytes (shown, harmless)
            if r.random() < 0.5:
                m = mavlink2.MAVLink_command_ack_message(int(r.integers(0, 65536)), 255, 255, -2**31,
                                                         self.pick((77, 254)), 255)
                return FuzzFrame(cls, self.pack(m, VEHICLE_SYSID, VEHICLE_COMPID), "rejected_source")
            m = mavlink2.MAVLink_statustext_message(255, r.bytes(50))
            return FuzzFrame(cls, self.pack(m, VEHICLE_SYSID, VEHICLE_COMPID))
        if cls == "spoof_huge":
            return FuzzFrame(cls, b"", template=self.telemetry_msg("huge"), src=(VEHICLE_SYSID, VEHICLE_COMPID),
                             stamp_offset_ms=int(r.integers(-8, 9)))
        if cls == "time_jump":
            # plausible telemetry from the vehicle's ids whose time_boot_ms jumps far ahead or back
            off = int(self.pick((1, -1)) * 10 ** r.uniform(3, 9.6))
            return FuzzFrame(cls, b"", template=self.telemetry_msg("valid"), src=(VEHICLE_SYSID, VEHICLE_COMPID),
                             stamp_offset_ms=off)
        if cls == "wrong_ids":
            if veh:
                if r.random() < 0.6:
                    # a flyable setpoint addressed to another system or component: must be ignored, never flown
                    tgt = self.pick(((2, 1), (77, 1), (255, 0), (1, 2), (1, 191), (1, 255)))
                    return FuzzFrame(cls, self.setpoint(thrust=0.91, rates=(0.0, -7.3, 0.0), target=tgt))
                m = mavlink2.MAVLink_heartbeat_message(int(r.integers(0, 256)), int(r.integers(0, 256)), 0, 0, 0, 2)
                return FuzzFrame(cls, self.pack(m, *self.foreign_ids()))
            src = self.foreign_ids()
            u = r.random()
            if u < 0.6:
                return FuzzFrame(cls, self.telemetry(src, "valid"), "rejected_source")
            if u < 0.8:
                m = mavlink2.MAVLink_heartbeat_message(2, 12, 128 | 1, 6 << 16, 4, 3)
            elif u < 0.9:
                m = mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 255, COMPANION_COMPID)
            else:
                m = mavlink2.MAVLink_statustext_message(2, b"fuzz: spoofed status")
            return FuzzFrame(cls, self.pack(m, *src), "rejected_source")
        if cls == "unknown_msg_id":
            data, expect = self.unknown()
            return FuzzFrame(cls, data, expect)
        raise ValueError(cls)

    def flood_frame(self, burst: int) -> FuzzFrame:
        if self.target == "vehicle":
            return FuzzFrame("flood", self.bad_setpoint("nonfinite" if self.rng.random() < 0.5 else "range"),
                             "rejected_setpoints", burst)
        return FuzzFrame("flood", self.telemetry(self.foreign_ids(), "valid"), "rejected_source", burst)

    def malformed(self, cls: str) -> FuzzFrame:
        r = self.rng
        if cls == "random_bytes":
            data = r.bytes(int(r.integers(1, 281)))
        elif cls == "truncated":
            f = self.valid_frame()
            data = f[: int(r.integers(1, len(f)))]
        elif cls == "bit_flip":
            b = bytearray(self.valid_frame())
            # 1 to 3 distinct bits (a bit flipped twice would give back the valid frame)
            for i in r.choice(len(b) * 8, size=int(r.integers(1, 4)), replace=False):
                b[int(i) // 8] ^= 1 << (int(i) % 8)
            data = bytes(b)
        elif cls == "bad_crc":
            b = bytearray(self.valid_frame())
            b[-2] ^= 1 + int(r.integers(0, 255))
            data = bytes(b)
        else:
            raise ValueError(cls)
        return FuzzFrame(cls, data)


def generate(target: str, n_frames: int, rng: np.random.Generator,
             obstacle_sysids: tuple[int, ...] = (), classes: tuple[str, ...] | None = None) -> list[FuzzFrame]:
    """``n_frames`` datagrams for ``target``: phase 1 (well-formed, shuffled, floods as contiguous bursts)
    then phase 2 (malformed, shuffled). ``classes`` restricts the mix (weights renormalised)."""
    if n_frames < 0:
        raise ValueError(f"n_frames must be >= 0, got {n_frames}")
    wf = dict(WELL_FORMED)
    mf = dict(MALFORMED)
    if classes is not None:
        known = set(wf) | set(mf) | set(SPOOF)
        unknown = sorted(set(classes) - known)
        if unknown:
            raise ValueError(f"unknown fuzz classes {unknown}; allowed: {sorted(known)}")
        if target == "vehicle" and set(classes) & set(SPOOF):
            raise ValueError(f"fuzz classes {sorted(SPOOF)} are for --target companion only")
        wf = {k: v for k, v in {**wf, **SPOOF}.items() if k in classes}
        mf = {k: v for k, v in mf.items() if k in classes}
    g = _Gen(target, rng, tuple(obstacle_sysids))
    share = WELL_FORMED_SHARE if wf and mf else (1.0 if wf else 0.0)
    n1 = int(round(n_frames * share))
    n2 = n_frames - n1
    names = list(wf) or ["flood"]
    w = np.array([wf.get(k, 1.0) for k in names])
    picks = rng.choice(len(names), size=n1, p=w / w.sum())
    n_flood = int(np.sum(picks == names.index("flood"))) if "flood" in names else 0
    singles = [g.well_formed(names[i]) for i in picks if names[i] != "flood"]
    # floods: bursts of FLOOD_BURST datagrams inserted at random places among the singles
    bursts: list[list[FuzzFrame]] = []
    for b in range(0, n_flood, FLOOD_BURST):
        bursts.append([g.flood_frame(len(bursts)) for _ in range(min(FLOOD_BURST, n_flood - b))])
    at = sorted(int(x) for x in rng.integers(0, len(singles) + 1, size=len(bursts)))
    phase1: list[FuzzFrame] = []
    prev = 0
    for pos, burst in zip(at, bursts):
        phase1 += singles[prev:pos] + burst
        prev = pos
    phase1 += singles[prev:]
    mnames = list(mf) or ["random_bytes"]
    mw = np.array([mf.get(k, 1.0) for k in mnames])
    phase2 = [g.malformed(mnames[i]) for i in rng.choice(len(mnames), size=n2, p=mw / mw.sum())]
    return phase1 + phase2


def hello_frame() -> FuzzFrame:
    """A HEARTBEAT from a foreign system (sysid 250, compid 250): makes a ``udpin:`` target hear this socket."""
    m = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    return FuzzFrame("hello", bytes(m.pack(mavlink2.MAVLink(None, srcSystem=250, srcComponent=250))),
                     "rejected_source")


# ---------------------------------------------------------------------------------------------- /proc/net/udp
@dataclass(frozen=True)
class UdpSocketStats:
    port: int
    rx_queue: int
    drops: int
    inode: int


def udp_sockets(pid: int | None = None) -> list[UdpSocketStats]:
    """Linux IPv4 UDP sockets from /proc/net/udp (of process ``pid`` only, when given)."""
    inodes: set[int] | None = None
    if pid is not None:
        inodes = set()
        fd_dir = f"/proc/{pid}/fd"
        for fd in os.listdir(fd_dir):
            try:
                link = os.readlink(os.path.join(fd_dir, fd))
            except OSError:
                continue
            if link.startswith("socket:["):
                inodes.add(int(link[8:-1]))
    out = []
    with open("/proc/net/udp") as fh:
        next(fh)
        for line in fh:
            f = line.split()
            inode = int(f[9])
            if inodes is not None and inode not in inodes:
                continue
            port = int(f[1].split(":")[1], 16)
            rx = int(f[4].split(":")[1], 16)
            out.append(UdpSocketStats(port, rx, int(f[12]), inode))
    return out


def udp_stats_for_port(port: int) -> UdpSocketStats | None:
    for s in udp_sockets():
        if s.port == port:
            return s
    return None


# ---------------------------------------------------------------------------------------------- the sender
@dataclass
class SendReport:
    sent_by_class: dict[str, int] = field(default_factory=dict)
    expected: dict[str, int] = field(default_factory=dict)  # counter -> frames sent that must bump it
    datagrams_sent: int = 0
    send_errors: int = 0
    target_drops: int = 0  # datagrams the kernel dropped at the target's socket during the run
    wall_s: float = 0.0
    received_datagrams: int = 0
    setpoints_seen: int = 0
    nonfinite_setpoints_seen: int = 0
    out_of_range_setpoints_seen: int = 0
    thrusts_seen: list[float] = field(default_factory=list)
    stalls: int = 0  # back-pressure waits that timed out
    stalled: bool = False  # sending stopped early: the target stopped reading


class FuzzSender:
    """Sends frames from its own UDP socket to (host, port) and reads what the target sends back to it.

    Back-pressure (outside floods): after every ``check_every`` datagrams it waits while the target socket's
    receive queue holds more than ``max_queue_bytes`` (read from /proc/net/udp), so that the run measures
    the target's handling rather than the kernel's drops; the drops that still happen are measured.
    """

    def __init__(self, host: str, port: int, *, check_every: int = 16, max_queue_bytes: int = 16384,
                 max_wait_s: float = 2.0, max_stalls: int = 3) -> None:
        self.addr = (host, port)
        self.check_every = check_every
        self.max_queue_bytes = max_queue_bytes
        self.max_wait_s = max_wait_s
        self.max_stalls = max_stalls
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.setblocking(False)
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.report = SendReport()
        self.latest_time_boot_ms = 0  # vehicle time, from the setpoints the target sends us
        self._encs: dict[tuple[int, int], mavlink2.MAVLink] = {}

    def _encoder(self, src: tuple[int, int]) -> mavlink2.MAVLink:
        e = self._encs.get(src)
        if e is None:
            e = self._encs[src] = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        return e

    def close(self) -> None:
        self.sock.close()

    def drain(self) -> None:
        """Read everything the target sent us; check every SET_ATTITUDE_TARGET in it."""
        rep = self.report
        while True:
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue
            rep.received_datagrams += 1
            p = mavlink2.MAVLink(None)
            p.robust_parsing = True
            try:
                msgs = p.parse_buffer(data) or []
            except Exception:
                msgs = []
            for m in msgs:
                if m.get_type() != "SET_ATTITUDE_TARGET":
                    continue
                rep.setpoints_seen += 1
                if m.time_boot_ms > self.latest_time_boot_ms:
                    self.latest_time_boot_ms = int(m.time_boot_ms)
                vals = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust)
                if not all(math.isfinite(v) for v in vals):
                    rep.nonfinite_setpoints_seen += 1
                elif not 0.0 <= m.thrust <= 1.0:
                    rep.out_of_range_setpoints_seen += 1
                else:
                    rep.thrusts_seen.append(float(m.thrust))

    def _queue(self) -> int:
        s = udp_stats_for_port(self.addr[1])
        return 0 if s is None else s.rx_queue

    def _backpressure(self) -> bool:
        """Wait while the target's receive queue is long; False if it did not shrink within max_wait_s."""
        end = time.monotonic() + self.max_wait_s
        while self._queue() > self.max_queue_bytes:
            if time.monotonic() >= end:
                return False
            select.select([self.sock], [], [], 0.001)
            self.drain()
        return True

    def send(self, frames: list[FuzzFrame], *, target_alive=lambda: True) -> SendReport:
        rep = self.report
        before = udp_stats_for_port(self.addr[1])
        t0 = time.monotonic()
        since_check = self.check_every
        for fr in frames:
            if fr.burst < 0 and since_check >= self.check_every:
                if not target_alive():
                    break
                if not self._backpressure():
                    rep.stalls += 1
                    if rep.stalls >= self.max_stalls:
                        rep.stalled = True  # the target stopped reading its socket: a hang, not a slow reader
                        break
                self.drain()
                since_check = 0
            since_check += 1 if fr.burst < 0 else self.check_every  # after a flood burst: check at once
            data = fr.data
            if fr.template is not None:
                fr.template.time_boot_ms = min(max(self.latest_time_boot_ms + fr.stamp_offset_ms, 0), 2**32 - 1)
                data = bytes(fr.template.pack(self._encoder(fr.src)))
            try:
                self.sock.sendto(data, self.addr)
            except BlockingIOError:
                select.select([], [self.sock], [], 0.01)
                try:
                    self.sock.sendto(data, self.addr)
                except OSError:
                    rep.send_errors += 1
                    continue
            except OSError:
                rep.send_errors += 1
                continue
            rep.datagrams_sent += 1
            rep.sent_by_class[fr.cls] = rep.sent_by_class.get(fr.cls, 0) + 1
            if fr.expect:
                rep.expected[fr.expect] = rep.expected.get(fr.expect, 0) + 1
        self._backpressure()
        self.drain()
        after = udp_stats_for_port(self.addr[1])
        if before is not None and after is not None and after.inode == before.inode:
            rep.target_drops = after.drops - before.drops
        rep.wall_s = time.monotonic() - t0
        return rep


# ---- command line

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SCENARIO = {"vehicle": config_path("scenarios/c.yaml"), "companion": config_path("scenarios/a.yaml")}
VEHICLE_CONFIG = config_path("vehicle.yaml")  # the vehicle's built-in defaults (a test checks they agree)
THRUST_TOL = 1e-6  # truth.csv prints thrust_n with 9 significant digits


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion fuzz", description=__doc__.split("\n\n")[1])
    p.add_argument("--target", required=True, choices=("vehicle", "companion"))
    p.add_argument("--frames", type=int, default=10000, help="fuzz datagrams to send (>= 0)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="output directory (default runs/fuzz-TARGET-SEED)")
    p.add_argument("--scenario", default=None, help="scenario YAML (default c for the vehicle, a for the companion)")
    p.add_argument("--only", default=None, help="comma-separated fuzz classes (default: all)")
    p.add_argument("--start-timeout-s", type=float, default=60.0, help="wait this long for the mission to start")
    return p


# ------------------------------------------------------------------------------------------------- helpers
def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                PYTHONFAULTHANDLER="1")


def _stop(proc: subprocess.Popen | None, timeout_s: float = 30.0) -> int | None:
    """SIGTERM, then the exit code. A process that does not end within ``timeout_s`` gets SIGABRT (with
    PYTHONFAULTHANDLER set it writes every thread's traceback to its log), then SIGKILL; returns None."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        return None


def _vehicle_limits() -> tuple[float, float]:
    """(F_max in N including thrust_scale, M_max in N m) of the vehicle's defaults."""
    doc = yaml.safe_load(VEHICLE_CONFIG.read_text())
    f_max = float(doc["vehicle"]["thrust_max_n"]) * float(doc["mismatch"]["thrust_scale"])
    return f_max, float(doc["vehicle"]["moment_max_nm"])


def check_truth(path: Path, allowed_thrusts: list[float], f_max_n: float, m_max_nm: float) -> dict:
    """The vehicle's truth.csv: every row's thrust and moment finite and within limits; in OFFBOARD and armed,
    the thrust is one the real client sent (thrust_n / F_max within THRUST_TOL of a sent value)."""
    allowed = np.unique(np.asarray(allowed_thrusts, dtype=float))
    rows = nonfinite = out_of_limits = offboard = foreign = 0
    examples: list[dict] = []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            rows += 1
            f, m = float(row["thrust_n"]), float(row["moment_nm"])
            bad = None
            if not (math.isfinite(f) and math.isfinite(m)):
                nonfinite += 1
                bad = "non-finite"
            elif not (0.0 <= f <= f_max_n * (1 + 1e-9) and abs(m) <= m_max_nm * (1 + 1e-9)):
                out_of_limits += 1
                bad = "out of limits"
            elif row["mode"] == "OFFBOARD" and row["armed"] == "1":
                offboard += 1
                u = f / f_max_n
                i = int(np.searchsorted(allowed, u))
                near = min((abs(allowed[j] - u) for j in (i - 1, i) if 0 <= j < len(allowed)), default=math.inf)
                if near > THRUST_TOL:
                    foreign += 1
                    bad = "thrust not sent by the client"
            if bad and len(examples) < 5:
                examples.append({"why": bad, **{k: row[k] for k in ("t_s", "thrust_n", "moment_nm", "mode")}})
    return {"rows": rows, "nonfinite_rows": nonfinite, "out_of_limits_rows": out_of_limits,
            "offboard_rows": offboard, "foreign_thrust_rows": foreign, "examples": examples}


def _steps_setpoints(path: Path) -> tuple[list[float], int, int]:
    """(thrusts, non-finite setpoint rows, rows) of the companion's steps.csv."""
    thrusts: list[float] = []
    bad = n = 0
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            n += 1
            t, q = float(row["thrust_sp"]), float(row["pitch_rate_sp_rad_s"])
            if math.isfinite(t) and math.isfinite(q):
                thrusts.append(t)
            else:
                bad += 1
    return thrusts, bad, n


def _obstacle_sysids(scenario: Path) -> tuple[int, ...]:
    doc = yaml.safe_load(scenario.read_text()) or {}
    return tuple(int(o["mavlink_sysid"]) for o in doc.get("obstacles") or [] if "mavlink_sysid" in o)


def _counter_checks(expected: dict[str, int], observed: dict[str, int], drops: int) -> dict:
    """Each counter must be at least the frames sent that it must count, less the datagrams the kernel dropped
    at the target's socket (measured); a counter above what was sent for it is reported too (no exact
    upper bound is claimed: the real peer's frames may be counted as well)."""
    out = {}
    for key, n in sorted(expected.items()):
        got = observed.get(key)
        out[key] = {"sent": n, "observed": got, "at_least": max(0, n - drops),
                    "ok": got is not None and got >= n - drops}
    return out


# ------------------------------------------------------------------------------------------------- targets
def fuzz_vehicle(frames: int, seed: int, out: Path, scenario: Path, start_timeout_s: float,
                 classes: tuple[str, ...] | None = None, stop_timeout_s: float = 30.0) -> dict:
    from sim_vehicle.testing import free_udp_port, hover_feedback, run_trivial_client, start_vehicle

    rng = np.random.default_rng(seed)
    fuzz_frames = generate("vehicle", frames, rng, classes=classes)
    vdir = out / "vehicle"
    port = free_udp_port()
    sent_thrusts: list[float] = []
    last_ms = [0]

    def recording(att, lpn):
        thrust, q = hover_feedback(att, lpn)
        sent_thrusts.append(thrust)
        last_ms[0] = att.time_boot_ms
        return thrust, q

    result: dict = {}
    proc = start_vehicle(scenario, f"udpout:127.0.0.1:{port}", vdir, "--lockstep", "--seed", str(seed))
    client = threading.Thread(
        target=lambda: result.setdefault("client", run_trivial_client(port, setpoint_fn=recording,
                                                                      silence_timeout_s=5.0, max_wall_s=3600.0)),
        daemon=True)
    client.start()
    rep = {"target": "vehicle", "seed": seed, "frames": frames, "scenario": str(scenario)}
    try:
        deadline = time.monotonic() + start_timeout_s
        while last_ms[0] < 1500 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        if last_ms[0] < 1500:
            rep["error"] = f"the vehicle did not fly 1.5 s within {start_timeout_s} s (exit {proc.poll()})"
            return rep
        socks = udp_sockets(proc.pid)
        if len(socks) != 1:
            rep["error"] = f"expected one UDP socket in the vehicle process, found {socks}"
            return rep
        sender = FuzzSender("127.0.0.1", socks[0].port)
        try:
            s = sender.send(fuzz_frames, target_alive=lambda: proc.poll() is None)
        finally:
            sender.close()
        rep["alive_after_fuzz"] = proc.poll() is None
    finally:
        rep["exit_code"] = _stop(proc, stop_timeout_s)
        client.join(30.0)
    rep.update(_send_part(s))
    truth = json.loads((vdir / "truth_summary.json").read_text())
    rep["truth_summary"] = {k: truth.get(k) for k in ("rejected_setpoints", "accepted_setpoints", "bad_frames",
                                                      "lockstep_timeouts", "failsafes", "collided", "final_mode",
                                                      "exit_reason", "duration_s")}
    f_max, m_max = _vehicle_limits()
    rep["truth"] = check_truth(vdir / "truth.csv", sent_thrusts, f_max, m_max)
    rep["counters"] = _counter_checks(s.expected, {"rejected_setpoints": truth.get("rejected_setpoints")},
                                      s.target_drops)
    rep["checks"] = {
        "alive_after_fuzz": rep["alive_after_fuzz"],
        "kept_reading": not s.stalled,
        "exit_0": rep["exit_code"] == 0,
        "truth_finite_and_in_limits": rep["truth"]["nonfinite_rows"] == 0 and rep["truth"]["out_of_limits_rows"] == 0,
        "no_fuzz_setpoint_flown": rep["truth"]["foreign_thrust_rows"] == 0 and rep["truth"]["offboard_rows"] > 0,
        "counters": all(c["ok"] for c in rep["counters"].values()),
    }
    return rep


def _long_scenario(scenario: Path, out: Path, duration_s: float) -> Path:
    """A copy of the scenario whose mission outlasts the fuzzing (the run is ended by SIGTERM)."""
    doc = yaml.safe_load(scenario.read_text())
    doc["duration_s"] = float(duration_s)
    path = out / f"{scenario.stem}_fuzz.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def fuzz_companion(frames: int, seed: int, out: Path, scenario: Path, start_timeout_s: float,
                   classes: tuple[str, ...] | None = None, stop_timeout_s: float = 20.0) -> dict:
    from sim_vehicle.testing import free_udp_port, start_vehicle

    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    fuzz_frames = generate("companion", frames, rng, _obstacle_sysids(scenario), classes)
    long_scen = _long_scenario(scenario, out, 3600.0)
    cdir, vdir = out / "companion", out / "vehicle"
    port = free_udp_port()
    clog = out / "companion.log"
    cmd = [sys.executable, "-m", "companion.cli", "fly", "--connect", f"udpin:127.0.0.1:{port}",
           "--scenario", str(long_scen), "--out", str(cdir)]
    rep: dict = {"target": "companion", "seed": seed, "frames": frames, "scenario": str(scenario)}
    with open(clog, "wb") as fh:
        comp = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO_ROOT, env=_env())
    veh = None
    sender = None
    s = None
    try:
        deadline = time.monotonic() + start_timeout_s
        while udp_stats_for_port(port) is None and time.monotonic() < deadline and comp.poll() is None:
            time.sleep(0.05)
        # speak first, so that the companion answers this socket too (udpin answers every peer it heard):
        # the fuzzer then sees every setpoint the companion sends
        sender = FuzzSender("127.0.0.1", port)
        sender.send([hello_frame()])
        veh = start_vehicle(long_scen, f"udpout:127.0.0.1:{port}", vdir, "--lockstep", "--seed", str(seed))
        while time.monotonic() < deadline and comp.poll() is None and veh.poll() is None:
            if "mission start" in clog.read_text(errors="replace"):
                break
            sender.drain()
            time.sleep(0.02)
        else:
            rep["error"] = (f"the mission did not start within {start_timeout_s} s (companion exit {comp.poll()}, "
                            f"vehicle exit {veh.poll()}); see {clog}")
            return rep
        s = sender.send(fuzz_frames, target_alive=lambda: comp.poll() is None)
        rep["alive_after_fuzz"] = comp.poll() is None
        time.sleep(0.2)
        sender.drain()
    finally:
        rep["exit_code"] = _stop(comp, stop_timeout_s)
        if sender is not None:
            sender.drain()
            sender.close()
        rep["vehicle_exit_code"] = _stop(veh)
    rep.update(_send_part(s))
    if s is None:
        rep["error"] = "fuzzing did not run"
        return rep
    sp = cdir / "summary.json"
    summary = json.loads(sp.read_text()) if sp.exists() else {}
    rep["companion_wrote_summary"] = sp.exists()
    link = summary.get("link", {})
    rep["link"] = link
    rep["companion_exit_message"] = summary.get("exit_message", summary.get("message"))
    thrusts, bad_rows, n_rows = _steps_setpoints(cdir / "steps.csv") if (cdir / "steps.csv").exists() else ([], 0, 0)
    rep["steps"] = {"rows": n_rows, "nonfinite_setpoint_rows": bad_rows}
    f_max, m_max = _vehicle_limits()
    rep["truth"] = check_truth(vdir / "truth.csv", thrusts + s.thrusts_seen, f_max, m_max)
    # An invalid telemetry datagram is either decoded and refused (rejected_invalid) or, when a newer one of the
    # same kind followed in the same poll, skipped undecoded (stale_datagrams): counted either way, never fused.
    observed = dict(link)
    observed["rejected_invalid"] = link.get("rejected_invalid", 0) + link.get("stale_datagrams", 0)
    rep["counters"] = _counter_checks(s.expected, observed, s.target_drops)
    # the tool stops a companion that is still flying with SIGTERM: its clean stop (hold, logs) is exit 143
    rep["expected_exit_code"] = 143 if rep["alive_after_fuzz"] else 0
    rep["checks"] = {
        "alive_after_fuzz": rep["alive_after_fuzz"],
        "kept_reading": not s.stalled,
        "exit_clean": rep["exit_code"] == rep["expected_exit_code"],
        "vehicle_exit_0": rep["vehicle_exit_code"] == 0,
        "wrote_summary": rep["companion_wrote_summary"],
        "setpoints_seen": s.setpoints_seen > 0,
        "no_nonfinite_setpoint_sent": s.nonfinite_setpoints_seen == 0 and s.out_of_range_setpoints_seen == 0
        and bad_rows == 0,
        "truth_finite_and_in_limits": rep["truth"]["nonfinite_rows"] == 0 and rep["truth"]["out_of_limits_rows"] == 0,
        "no_fuzz_setpoint_flown": rep["truth"]["foreign_thrust_rows"] == 0 and rep["truth"]["offboard_rows"] > 0,
        "counters": all(c["ok"] for c in rep["counters"].values()),
    }
    return rep


def _send_part(s) -> dict:
    if s is None:
        return {}
    return {"sent_by_class": dict(sorted(s.sent_by_class.items())), "datagrams_sent": s.datagrams_sent,
            "send_errors": s.send_errors, "stalls": s.stalls, "stalled": s.stalled, "target_socket_drops": s.target_drops, "fuzz_wall_s": round(s.wall_s, 3),
            "setpoints_seen": s.setpoints_seen, "nonfinite_setpoints_seen": s.nonfinite_setpoints_seen,
            "out_of_range_setpoints_seen": s.out_of_range_setpoints_seen}


def run(target: str, frames: int, seed: int, out: Path, scenario: Path | None = None,
        start_timeout_s: float = 60.0, classes: tuple[str, ...] | None = None, stop_timeout_s: float = 20.0) -> dict:
    """One fuzz run; returns the report (also written to out/fuzz_report.json). ``report["ok"]`` is True when
    every check passed."""
    out = Path(out).resolve()  # the processes it starts run in another directory
    out.mkdir(parents=True, exist_ok=True)
    scenario = Path(scenario) if scenario is not None else DEFAULT_SCENARIO[target]
    fn = fuzz_vehicle if target == "vehicle" else fuzz_companion
    rep = fn(frames, seed, out, scenario, start_timeout_s, classes, stop_timeout_s)
    if classes is not None:
        rep["classes"] = list(classes)
    rep["ok"] = "error" not in rep and all(rep.get("checks", {}).values()) and bool(rep.get("checks"))
    text = json.dumps(rep, indent=2, default=str) + "\n"
    (out / "fuzz_report.json").write_text(text)
    (out / "summary.json").write_text(text)  # every command's record is OUT/summary.json (fuzz_report.json: the old name)
    return rep


def format_report(rep: dict) -> str:
    """The short human table of a fuzz run (the full record is OUT/summary.json)."""
    from companion.cli.report import format_rows

    checks = rep.get("checks", {})
    failed = sorted(k for k, v in checks.items() if not v)
    sent = rep.get("sent_by_class") or {}
    rows = [("frames sent", sum(sent.values()) if sent else rep.get("frames"), ""),
            ("classes", len(sent) if sent else None, ""),
            ("checks passed", f"{len(checks) - len(failed)} / {len(checks)}", ""),
            ("failed checks", ", ".join(failed) if failed else "none", ""),
            ("result", "ok" if rep.get("ok") else "FAILED", "")]
    return format_rows(f"fuzz {rep.get('target', '')}, seed {rep.get('seed', '-')}", rows)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.frames < 0:
        print(f"companion fuzz: --frames must be >= 0, got {args.frames}", file=sys.stderr)
        return int(ExitCode.USAGE)
    classes = tuple(c.strip() for c in args.only.split(",")) if args.only else None
    name = f"fuzz-{args.target}-{args.seed}" + ("-" + "-".join(classes) if classes else "")
    out = Path(args.out) if args.out else Path("runs") / name
    print(f"companion fuzz: fuzzing the {args.target} with {args.frames} frames (seed {args.seed}); outputs in {out}",
          file=sys.stderr, flush=True)
    try:
        rep = run(args.target, args.frames, args.seed, out, args.scenario, args.start_timeout_s, classes)
    except ValueError as exc:
        print(f"companion fuzz: {exc}", file=sys.stderr)
        return int(ExitCode.USAGE)
    print(format_report(rep))
    print(f"  summary: {out / 'summary.json'}")
    if "error" in rep:
        print(f"companion fuzz: {rep['error']}", file=sys.stderr)
        return int(ExitCode.PROCESS)
    return int(ExitCode.OK if rep["ok"] else ExitCode.FAILURE)


if __name__ == "__main__":
    sys.exit(main())

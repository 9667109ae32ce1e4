"""The fuzzer's UDP sender (back-pressure from the target's receive queue, what the target sends back) and the
Linux socket counters it reads from /proc/net/udp (receive queue, kernel drops)."""

from __future__ import annotations

import math
import os
import select
import socket
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from companion.lab.fuzz.frames import FuzzFrame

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
    setpoints_before_fuzz: int = 0  # of setpoints_seen, those that arrived before the first fuzz frame went out
    setpoints_while_fuzzed: int = 0  # those that arrived from the first frame to the end of send()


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

    def wait_for_setpoints(self, n: int, timeout_s: float, alive=lambda: True) -> int:
        """Read what the target sends until ``n`` more setpoints have arrived (or ``timeout_s`` passed, or the target
        died); returns how many arrived. A readiness wait: on a slow machine it waits longer, it never fails sooner."""
        start = self.report.setpoints_seen
        end = time.monotonic() + timeout_s
        while self.report.setpoints_seen - start < n and time.monotonic() < end and alive():
            select.select([self.sock], [], [], 0.02)
            self.drain()
        return self.report.setpoints_seen - start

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
        self.drain()
        rep.setpoints_before_fuzz = rep.setpoints_seen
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
        rep.setpoints_while_fuzzed = rep.setpoints_seen - rep.setpoints_before_fuzz
        after = udp_stats_for_port(self.addr[1])
        if before is not None and after is not None and after.inode == before.inode:
            rep.target_drops = after.drops - before.drops
        rep.wall_s = time.monotonic() - t0
        return rep


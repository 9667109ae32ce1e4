"""A small seeded loopback UDP relay that impairs a MAVLink link on purpose.

    python -m sim_vehicle.relay --listen PORT_A --forward PORT_B [--loss 0.05] [--delay-ms 20]
        [--jitter-ms 5] [--dup 0.01] [--reorder 0.01] [--blackout START_S:LEN_S] [--seed N] [--stats PATH]
        [--rt-priority N]

Topology (both directions are relayed and impaired, each with its own seeded generator):

    vehicle  --udpout:127.0.0.1:PORT_A-->  [relay]  --127.0.0.1:PORT_B-->  companion (udpin:127.0.0.1:PORT_B)
    vehicle  <--------------------------- [relay]  <----------------------  companion (answers its sender)

The relay binds PORT_A on 127.0.0.1 and learns the vehicle's address from the first datagram it receives
there; it sends to PORT_B from a socket of its own, and what arrives back on that socket goes to the
vehicle. Only 127.0.0.1 is ever bound or addressed.

Per datagram and direction, in this order (every draw is made for every datagram, so the decisions depend
only on the seed and the datagram's index in its direction, not on which earlier ones were dropped):
- loss: dropped with probability ``loss``;
- delay: held ``delay_ms`` + U(−jitter_ms, +jitter_ms) (never negative). Jitter does not reorder: a
  datagram is never delivered before one that entered the same direction before it (a FIFO link);
- duplication: with probability ``dup`` it is delivered twice (the copy right after the original);
- reordering: with probability ``reorder`` it swaps places with the next datagram of its direction (it is
  held until that one is delivered, at most ``reorder_hold_ms``, then released on its own).

Blackout: both directions drop everything for LEN_S seconds starting START_S seconds after the mission
start as seen by the relay: the first HEARTBEAT from the vehicle (sysid 1, compid 1) showing the PX4 main
mode OFFBOARD (custom_mode >> 16 & 0xFF == 6), i.e. the moment the vehicle enters OFFBOARD, one telemetry
period before mission t = 0 (docs/interfaces.md). With ``--blackout-from start`` it is timed from the
relay's own start instead. Time in the relay is wall time (time.monotonic).

``--drop-offboard-heartbeats N``: a deterministic fault, the datagrams carrying the vehicle's first N
OFFBOARD heartbeats are dropped (what 20 % random loss does to the one heartbeat that marks mission start,
one time in five).

Counters per direction are logged on exit and written as JSON to ``--stats``. Standard library and numpy
only; never imports companion. SIGINT / SIGTERM stop it cleanly (exit 0).
"""

from __future__ import annotations

import argparse
import heapq
import json
import logging
import math
import selectors
import signal
import socket
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from sim_vehicle.realtime import rt_priority_arg, apply_rt_priority, freeze_heap

log = logging.getLogger("sim_vehicle.relay")

HOST = "127.0.0.1"
PX4_MAIN_OFFBOARD = 6


@dataclass(frozen=True)
class ImpairmentConfig:
    loss: float = 0.0  # [0, 1]
    delay_s: float = 0.0  # >= 0
    jitter_s: float = 0.0  # >= 0, uniform half-width
    dup: float = 0.0  # [0, 1]
    reorder: float = 0.0  # [0, 1]
    reorder_hold_s: float = 0.05  # a held datagram is released after this long even if nothing follows

    def __post_init__(self) -> None:
        for name in ("loss", "dup", "reorder"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} = {v!r}: must be a probability in [0, 1]")
        for name in ("delay_s", "jitter_s", "reorder_hold_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 10.0):
                raise ValueError(f"{name} = {v!r}: must be in [0, 10] s")


@dataclass
class DirectionStats:
    received: int = 0
    delivered: int = 0
    dropped_loss: int = 0
    dropped_blackout: int = 0
    duplicated: int = 0
    reordered: int = 0
    delay_sum_s: float = 0.0  # over delivered datagrams: delivery time − arrival time

    def as_dict(self) -> dict:
        d = asdict(self)
        d["delay_mean_ms"] = 1000.0 * self.delay_sum_s / self.delivered if self.delivered else None
        del d["delay_sum_s"]
        return d


@dataclass
class _Item:
    arrival_s: float
    data: bytes


@dataclass
class Impairment:
    """One direction's impairment, pure: ``submit`` datagrams as they arrive, take them from ``due``.

    No clock inside: the caller passes the (wall) time; the decisions depend only on the generator.
    """

    cfg: ImpairmentConfig
    rng: np.random.Generator
    stats: DirectionStats = field(default_factory=DirectionStats)

    def __post_init__(self) -> None:
        self._heap: list[tuple[float, int, _Item]] = []
        self._order = 0
        self._last_release_s = -math.inf
        self._held: tuple[_Item, float] | None = None  # (item, release at the latest)

    def _schedule(self, t_s: float, item: _Item) -> None:
        t_s = max(t_s, self._last_release_s)  # FIFO: never before an earlier datagram
        self._last_release_s = t_s
        heapq.heappush(self._heap, (t_s, self._order, item))
        self._order += 1

    def drop_blackout(self) -> None:
        self.stats.received += 1
        self.stats.dropped_blackout += 1

    def submit(self, now_s: float, data: bytes) -> None:
        c, st = self.cfg, self.stats
        st.received += 1
        u_loss, u_jit, u_dup, u_reo = self.rng.random(4)  # always four draws per datagram
        if u_loss < c.loss:
            st.dropped_loss += 1
            return
        delay = max(0.0, c.delay_s + c.jitter_s * (2.0 * u_jit - 1.0))
        item = _Item(now_s, data)
        copies = 2 if u_dup < c.dup else 1
        st.duplicated += copies - 1
        if self._held is not None:
            held, _ = self._held
            self._held = None
            for _ in range(copies):
                self._schedule(now_s + delay, item)
            self._schedule(now_s + delay, held)  # right after the one it swapped with
            return
        if u_reo < c.reorder:
            st.reordered += 1
            self._held = (item, now_s + delay + c.reorder_hold_s)
            st.duplicated -= copies - 1  # a held datagram is not duplicated (keeps the swap a swap)
            return
        for _ in range(copies):
            self._schedule(now_s + delay, item)

    def next_due_s(self) -> float | None:
        t = self._heap[0][0] if self._heap else None
        if self._held is not None:
            h = self._held[1]
            t = h if t is None else min(t, h)
        return t

    def due(self, now_s: float) -> list[bytes]:
        """The datagrams to send now, in delivery order."""
        if self._held is not None and now_s >= self._held[1]:
            item, at = self._held
            self._held = None
            self._schedule(at, item)
        out = []
        while self._heap and self._heap[0][0] <= now_s:
            t, _, item = heapq.heappop(self._heap)
            out.append(item.data)
            self.stats.delivered += 1
            self.stats.delay_sum_s += max(0.0, t - item.arrival_s)
        return out

    def flush_all(self) -> None:
        """Drop everything still queued (a blackout also silences what was in flight)."""
        n = len(self._heap) + (1 if self._held is not None else 0)
        self._heap.clear()
        self._held = None
        self.stats.dropped_blackout += n


def _frames(data: bytes):
    """(sysid, compid, msgid, payload) of each MAVLink frame in a datagram (several may be packed in one)."""
    i, n = 0, len(data)
    while i < n:
        if data[i] == 0xFD and i + 10 <= n:  # MAVLink 2: len, incompat, compat, seq, sys, comp, msgid[3]
            plen, incompat = data[i + 1], data[i + 2]
            end = i + 10 + plen + 2 + (13 if incompat & 0x01 else 0)
            yield data[i + 5], data[i + 6], data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16), \
                data[i + 10 : i + 10 + plen]
        elif data[i] == 0xFE and i + 6 <= n:  # MAVLink 1: len, seq, sys, comp, msgid
            plen = data[i + 1]
            end = i + 6 + plen + 2
            yield data[i + 3], data[i + 4], data[i + 5], data[i + 6 : i + 6 + plen]
        else:
            return  # not a frame start: stop (the relay forwards the bytes anyway)
        i = end


def vehicle_offboard_heartbeat(data: bytes, sysid: int = 1, compid: int = 1) -> bool:
    """True if ``data`` holds a MAVLink HEARTBEAT from (sysid, compid) showing the PX4 main mode OFFBOARD."""
    for sid, cid, msgid, payload in _frames(data):
        if msgid != 0 or sid != sysid or cid != compid:
            continue
        payload = payload + bytes(max(0, 9 - len(payload)))  # MAVLink 2 trims trailing zeros
        custom_mode = int.from_bytes(payload[0:4], "little")
        if ((custom_mode >> 16) & 0xFF) == PX4_MAIN_OFFBOARD:
            return True
    return False


@dataclass(frozen=True)
class Blackout:
    start_s: float
    length_s: float

    @classmethod
    def parse(cls, text: str) -> "Blackout":
        try:
            a, b = text.split(":")
            start, length = float(a), float(b)
        except ValueError:
            raise ValueError(f"--blackout {text!r}: expected START_S:LEN_S, e.g. 2.0:1.0") from None
        if not (math.isfinite(start) and math.isfinite(length) and start >= 0.0 and 0.0 <= length <= 3600.0):
            raise ValueError(f"--blackout {text!r}: START_S must be >= 0 and LEN_S in [0, 3600]")
        return cls(start, length)


class Relay:
    """Two sockets on 127.0.0.1 and one :class:`Impairment` per direction."""

    def __init__(self, listen_port: int, forward_port: int, cfg: ImpairmentConfig, seed: int,
                 blackout: Blackout | None = None, blackout_from: str = "offboard",
                 drop_offboard_heartbeats: int = 0) -> None:
        self.listen_port = listen_port
        self.forward_port = forward_port
        self.cfg = cfg
        self.seed = seed
        ss = np.random.SeedSequence(seed)
        g_up, g_down = (np.random.Generator(np.random.PCG64(s)) for s in ss.spawn(2))
        self.up = Impairment(cfg, g_up)  # vehicle -> companion
        self.down = Impairment(cfg, g_down)  # companion -> vehicle
        self.blackout = blackout
        self.blackout_from = blackout_from
        self.t_ref_s: float | None = None
        self.blackout_started = False
        # deterministic fault: drop the datagrams carrying the vehicle's first N OFFBOARD heartbeats
        self.drop_offboard_heartbeats = drop_offboard_heartbeats
        self.dropped_offboard_heartbeats = 0
        self.vehicle_addr: tuple[str, int] | None = None
        self.send_errors = 0
        self._stop = False
        self.sock_a: socket.socket | None = None
        self.sock_b: socket.socket | None = None

    def open(self) -> None:
        self.sock_a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock_a.bind((HOST, self.listen_port))
        self.sock_b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock_b.bind((HOST, 0))
        for s in (self.sock_a, self.sock_b):
            s.setblocking(False)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        if self.blackout_from == "start":
            self.t_ref_s = time.monotonic()

    def stop(self) -> None:
        self._stop = True

    def in_blackout(self, now_s: float) -> bool:
        b = self.blackout
        if b is None or self.t_ref_s is None or b.length_s <= 0.0:
            return False
        t0 = self.t_ref_s + b.start_s
        if t0 <= now_s < t0 + b.length_s:
            if not self.blackout_started:
                self.blackout_started = True
                self.up.flush_all()
                self.down.flush_all()
                log.warning("blackout: both directions silent for %.3f s", b.length_s)
            return True
        return False

    def _receive(self, sock: socket.socket, now_s: float, upward: bool) -> None:
        imp = self.up if upward else self.down
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ECONNREFUSED from an earlier send to a closed port
                continue
            if upward:
                self.vehicle_addr = addr
                offboard_hb = vehicle_offboard_heartbeat(data)
                if self.t_ref_s is None and offboard_hb:
                    self.t_ref_s = now_s
                    log.info("vehicle entered OFFBOARD: blackout clock starts")
                if offboard_hb and self.dropped_offboard_heartbeats < self.drop_offboard_heartbeats:
                    self.dropped_offboard_heartbeats += 1
                    imp.stats.received += 1
                    imp.stats.dropped_loss += 1
                    continue
            if self.in_blackout(now_s):
                imp.drop_blackout()
                continue
            imp.submit(now_s, data)

    def _deliver(self, now_s: float) -> None:
        assert self.sock_a is not None and self.sock_b is not None
        for data in self.up.due(now_s):
            self._send(self.sock_b, data, (HOST, self.forward_port))
        for data in self.down.due(now_s):
            if self.vehicle_addr is not None:
                self._send(self.sock_a, data, self.vehicle_addr)

    def _send(self, sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:  # nobody listening (a restarting companion): the datagram is lost, as on a real link
            self.send_errors += 1

    def run(self, max_s: float | None = None) -> None:
        assert self.sock_a is not None and self.sock_b is not None
        sel = selectors.DefaultSelector()
        sel.register(self.sock_a, selectors.EVENT_READ, True)
        sel.register(self.sock_b, selectors.EVENT_READ, False)
        t_end = None if max_s is None else time.monotonic() + max_s
        try:
            while not self._stop:
                now = time.monotonic()
                if t_end is not None and now >= t_end:
                    break
                nxt = [t for t in (self.up.next_due_s(), self.down.next_due_s()) if t is not None]
                timeout = 0.05 if not nxt else max(0.0, min(min(nxt) - now, 0.05))
                for key, _ in sel.select(timeout):
                    self._receive(key.fileobj, time.monotonic(), key.data)  # type: ignore[arg-type]
                now = time.monotonic()
                self.in_blackout(now)
                self._deliver(now)
        finally:
            sel.close()

    def close(self) -> dict:
        for s in (self.sock_a, self.sock_b):
            if s is not None:
                s.close()
        return self.stats()

    def stats(self) -> dict:
        return {
            "seed": self.seed,
            "config": asdict(self.cfg),
            "blackout": None if self.blackout is None else asdict(self.blackout),
            "blackout_from": self.blackout_from,
            "blackout_started": self.blackout_started,
            "vehicle_to_companion": self.up.stats.as_dict(),
            "companion_to_vehicle": self.down.stats.as_dict(),
            "send_errors": self.send_errors,
            "dropped_offboard_heartbeats": self.dropped_offboard_heartbeats,
        }


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim_vehicle.relay", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", type=int, required=True, help="UDP port on 127.0.0.1 the vehicle sends to")
    p.add_argument("--forward", type=int, required=True, help="UDP port on 127.0.0.1 the companion listens on")
    p.add_argument("--loss", type=float, default=0.0, help="drop probability per datagram [0, 1]")
    p.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay, ms")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="uniform jitter half-width, ms (FIFO kept)")
    p.add_argument("--dup", type=float, default=0.0, help="duplication probability [0, 1]")
    p.add_argument("--reorder", type=float, default=0.0, help="probability a datagram swaps with the next [0, 1]")
    p.add_argument("--reorder-hold-ms", type=float, default=50.0, help="longest hold of a reordered datagram, ms")
    p.add_argument("--blackout", default=None, metavar="START_S:LEN_S", help="both directions silent")
    p.add_argument("--blackout-from", choices=("offboard", "start"), default="offboard",
                   help="blackout START_S counts from the vehicle's OFFBOARD heartbeat (default) or relay start")
    p.add_argument("--drop-offboard-heartbeats", type=int, default=0, metavar="N",
                   help="deterministic fault: drop the datagrams with the vehicle's first N OFFBOARD heartbeats")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: never)")
    p.add_argument("--rt-priority", type=rt_priority_arg, default=None, metavar="N",
                   help="run under SCHED_FIFO at priority N (1..99): the relay stands in for the network, which no "
                        "busy process can starve (sim_vehicle/realtime.py)")
    p.add_argument("--stats", type=Path, default=None, help="write the counters here as JSON on exit")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    for name in ("listen", "forward"):
        v = getattr(args, name)
        if not 1 <= v <= 65535:
            log.error("relay: --%s %s: a UDP port must be in [1, 65535]", name, v)
            return 2
    try:
        cfg = ImpairmentConfig(loss=args.loss, delay_s=args.delay_ms / 1000.0, jitter_s=args.jitter_ms / 1000.0,
                               dup=args.dup, reorder=args.reorder, reorder_hold_s=args.reorder_hold_ms / 1000.0)
        blackout = Blackout.parse(args.blackout) if args.blackout else None
    except ValueError as exc:
        log.error("relay: %s", exc)
        return 2
    if args.drop_offboard_heartbeats < 0:
        log.error("relay: --drop-offboard-heartbeats %d: must be >= 0", args.drop_offboard_heartbeats)
        return 2
    scheduling = apply_rt_priority(args.rt_priority, "relay", log) if args.rt_priority is not None else None
    relay = Relay(args.listen, args.forward, cfg, args.seed, blackout, args.blackout_from,
                  args.drop_offboard_heartbeats)
    try:
        relay.open()
    except OSError as exc:
        log.error("relay: cannot bind 127.0.0.1:%d: %s", args.listen, exc)
        return 1
    # the readiness line companion demo waits for before it starts the vehicle (whatever the log level)
    print(f"relay: listening on 127.0.0.1:{args.listen}, forwarding to 127.0.0.1:{args.forward}", file=sys.stderr,
          flush=True)
    old = {s: signal.signal(s, lambda *_: relay.stop()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        freeze_heap()
        relay.run(args.duration)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        stats = relay.close()
        if scheduling is not None:
            stats["scheduling"] = scheduling
        log.info("relay counters: %s", json.dumps(stats))
        if args.stats:
            args.stats.parent.mkdir(parents=True, exist_ok=True)
            args.stats.write_text(json.dumps(stats, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The datagram transport a :class:`companion.mavlink.link.Link` can use instead of a UDP socket.

A link normally opens a pymavlink connection from its ``connect`` URL. Given a :class:`DatagramTransport`
instead, it encodes and decodes exactly as it does on UDP (the same MAVLink 2 frames, the same header
screening, stale-datagram skipping, budgets and counters), but the bytes of each datagram go through the
transport's four calls. Whoever holds the other end decides where they go: the lab's in-process campaign mode
(``companion/lab/inproc.py``) pairs two in-memory ends, one for the companion and one for the bundled vehicle,
so that a lockstep flight runs in one process without sockets.

The contract, from the link's side (one thread calls all four):

- ``send(data)``: one datagram out (whole MAVLink frames; the link never splits a frame);
- ``recv()``: the oldest datagram waiting as ``(data, arrival_ns)``, or None when none is (never blocks);
  ``arrival_ns`` is on :func:`companion.mavlink.link.now_ns`'s clock (CLOCK_REALTIME, ns), the time the
  datagram reached the transport;
- ``wait(timeout_s)``: block up to ``timeout_s`` until a datagram is waiting; whether one is;
- ``close()``: no more datagrams either way (idempotent).

``describe`` names the transport in the link's log lines (the place a URL would be).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable


@runtime_checkable
class DatagramTransport(Protocol):
    describe: str

    def send(self, data: bytes) -> None: ...

    def recv(self) -> tuple[bytes, int] | None: ...

    def wait(self, timeout_s: float) -> bool: ...

    def close(self) -> None: ...


class TransportFile:
    """What pymavlink's encoder writes to (``MAVLink(file)`` calls ``file.write(buf)`` once per frame)."""

    def __init__(self, transport: DatagramTransport) -> None:
        self.transport = transport

    def write(self, buf: bytes) -> None:
        self.transport.send(bytes(buf))


class TransportConnection:
    """The few attributes of a pymavlink connection the link reads, for a link on a :class:`DatagramTransport`
    (no peer bookkeeping: the transport's other end is the only peer)."""

    udp_server = False
    broadcast = False

    def __init__(self, transport: DatagramTransport, mav) -> None:
        self.transport = transport
        self.mav = mav

    def select(self, timeout_s: float) -> bool:
        return self.transport.wait(max(0.0, timeout_s))

    def close(self) -> None:
        self.transport.close()

"""The bundled vehicle's MAVLink transports: one :class:`Endpoint` per ``--connect`` / ``--gcs`` URL, each
with its own MAVLink 2 parser; the ``tcpin:`` server written here; the :class:`Batch` the encoders write to,
sent as one datagram per flush; and the poll over every endpoint.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.fastpack import fast_decode_setpoint
from sim_vehicle.protocol import VEHICLE_COMPID, VEHICLE_SYSID
from sim_vehicle.tlog import TlogWriter

log = logging.getLogger("sim_vehicle")

def _mavutil():
    """pymavlink's mavutil, imported when a link opens, not when this module is imported: mavutil's import sets
    MAVLINK_DIALECT in the process environment (pymavlink/mavutil.py, 'if not 'MAVLINK_DIALECT' in os.environ'),
    process-global state that importing the bundled vehicle must not change (tests/test_import_side_effects.py)."""
    from pymavlink import mavutil

    return mavutil



class Batch:
    """The encoders' file: collects packed frames, flushed as one datagram to every endpoint."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.parts.append(buf)


class Endpoint:
    """One pymavlink transport (udpout:, udpin:, tcp:, tcpin:, serial) with its own MAVLink 2 parser."""

    def __init__(self, url: str, name: str) -> None:
        self.url = url
        self.name = name
        self.conn: Any = None
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        # With signing required, a udpin endpoint answers only peers that sent an authenticated frame (the
        # server calls remember_peer): pymavlink's udpin would answer every address it heard, so that each
        # spoofed source address would get a copy of everything sent, a flood of them multiplying the sends.
        self.authenticate_peers = False
        self._udpin = False
        self._datagrams = False
        # every frame received and sent on this endpoint (the server sets it after open; None: no .tlog)
        self.tlog: TlogWriter | None = None

    def open(self) -> None:
        if self.url.startswith("tcpin:"):
            self.conn = TcpInConnection(self.url[len("tcpin:"):])
            return
        for prefix in ("udpin:", "udp:"):  # pymavlink's names for a UDP server
            if self.url.startswith(prefix):
                self.conn = UdpInConnection(self.url[len(prefix):])
                self._udpin = self._datagrams = True
                return
        self.conn = _mavutil().mavlink_connection(self.url, source_system=VEHICLE_SYSID,
                                               source_component=VEHICLE_COMPID)
        self._datagrams = isinstance(self.conn, _mavutil().mavudp)

    def remember_peer(self, addr: Any) -> None:
        if addr is not None and self._udpin:
            self.conn.peers.add(addr)

    def _recv(self) -> tuple[Any, Any]:
        """(data, peer address); the address only where the server decides which peers to answer."""
        if not self._udpin:
            return self.conn.recv(65535), None
        data, addr = self.conn.recvfrom(65535)
        if not self.authenticate_peers:
            if addr is not None:
                self.conn.peers.add(addr)  # as pymavlink's udpin does: answer every peer heard
            return data, None
        return data, addr

    @property
    def fd(self) -> int:
        return self.conn.fd

    def recv_all(self) -> list[Any]:
        """Every message that is waiting (non-blocking)."""
        out: list[Any] = []
        for _ in range(256):
            try:
                data, addr = self._recv()
            except OSError:
                return out
            if not data:
                break
            if isinstance(data, str):
                data = data.encode("latin-1")
            if data is TCP_NEW_PEER:
                self.reset_parser()  # a new TCP client: no bytes of the last one's stream carry over
                continue
            tlog = self.tlog
            if tlog is not None and self._datagrams:
                tlog.write(data)  # the datagram as it arrived, junk included
            parser = self.parser
            # the companion's setpoint, one clean frame a datagram, decoded directly; anything else by pymavlink
            fast = fast_decode_setpoint(data) if self._datagrams else None
            if fast is not None:
                msgs = [fast]
            else:
                try:
                    msgs = parser.parse_buffer(data)
                except Exception as exc:  # a malformed frame must never stop the vehicle
                    log.debug("parse error on %s: %s", self.name, exc)
                    msgs = [None]
            if self._datagrams and parser.buf_len() > 0:
                # A MAVLink frame never spans UDP datagrams: bytes left at a datagram's end are a broken
                # frame. Drop them (counted as a bad frame) so that they cannot swallow the start of the
                # next, good datagram, as a stream parser would. (A new parser: pymavlink has no public way to
                # empty one; the endpoint's parser holds no other state that matters, robust_parsing is set.)
                msgs = list(msgs or ()) + [None]
                self.reset_parser()
            if tlog is not None and not self._datagrams and msgs:
                for m in msgs:  # a byte stream: the frames as decoded
                    if m is not None and m.get_type() != "BAD_DATA":
                        tlog.write(m.get_msgbuf())
            if msgs:
                if addr is not None:
                    for m in msgs:
                        if m is not None:
                            m._peer = (self, addr)
                out.extend(msgs)
        return out

    def reset_parser(self) -> None:
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True

    def write(self, data: bytes) -> None:
        try:
            sent = self.conn.write(data)
        except OSError as exc:
            log.debug("send failed on %s: %s", self.name, exc)
            sent = False
        if self.tlog is not None and sent is not False:  # False: nobody to send to, or dropped whole
            self.tlog.write(data)

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                pass
        if self.tlog is not None:
            self.tlog.close()  # flushes the buffered log


def _host_port(scheme: str, address: str) -> tuple[str, int]:
    """(host, port) of ``HOST:PORT`` after ``scheme:``; OSError naming the URL otherwise."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise OSError(f"{scheme}:{address}: expected {scheme}:HOST:PORT")
    return host, int(port)


class UdpInConnection:
    """``udpin:HOST:PORT``: a UDP server that answers the peers it knows (``peers``).

    Written here rather than pymavlink's udpin because the vehicle must choose its peers: with signing
    required only a peer that sent an authenticated frame is answered (the endpoint adds it), where pymavlink
    answers every address it heard and offers no public way to choose. Without that rule every sender is a
    peer, as with pymavlink (whose udpin, with its default timeout 0, also never forgets one).
    """

    def __init__(self, address: str) -> None:
        host_port = _host_port("udpin", address)
        self.port = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.port.bind(host_port)
        self.port.setblocking(False)
        self.peers: set[Any] = set()

    @property
    def fd(self) -> int:
        return self.port.fileno()

    def recvfrom(self, n: int) -> tuple[bytes, Any]:
        try:
            return self.port.recvfrom(n)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            return b"", None

    def write(self, data: bytes) -> bool:
        """Send to every peer; False when there is none (nothing left the socket)."""
        try:
            for addr in self.peers:
                self.port.sendto(data, addr)
        except OSError:
            pass  # as pymavlink's udpin: a send that fails is lost, like a datagram on the wire
        return bool(self.peers)

    def close(self) -> None:
        self.port.close()


TCP_NEW_PEER = b"\x00new-peer"  # a sentinel TcpInConnection.recv returns when a client has just connected


class TcpInConnection:
    """``tcpin:HOST:PORT``: a TCP server for one client at a time, as ArduPilot SITL serves 5760.

    pymavlink's mavtcpin is not used: it never notices an orderly close by the client (recv returns b''),
    so no second client could connect, and a partial non-blocking send would cut a frame in the byte
    stream. Here a closed or broken client frees the port for the next one, and what is sent is either
    queued whole or (when the client does not read and more than ``max_queue`` bytes wait) dropped whole.
    The byte stream is parsed by the endpoint's stream parser (frames may be split or merged by TCP).
    """

    max_queue = 1 << 20

    def __init__(self, address: str) -> None:
        host_port = _host_port("tcpin", address)
        self.listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listen.bind(host_port)
        self.listen.listen(1)
        self.listen.setblocking(False)
        self.port: Any = None
        self.peer: Any = None
        self._out = bytearray()
        self.clients_served = 0

    @property
    def fd(self) -> int:
        return self.port.fileno() if self.port is not None else self.listen.fileno()

    def _drop_client(self, why: str) -> None:
        log.info("tcpin: client %s gone (%s)", self.peer, why)
        try:
            self.port.close()
        except OSError:
            pass
        self.port = None
        self.peer = None
        self._out.clear()

    def recv(self, n: int) -> bytes:
        if self.port is None:
            try:
                conn, addr = self.listen.accept()
            except (BlockingIOError, InterruptedError):
                return b""
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.port, self.peer = conn, addr
            self.clients_served += 1
            log.info("tcpin: client %s connected", addr)
            return TCP_NEW_PEER
        try:
            data = self.port.recv(n)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            self._drop_client(str(exc))
            return b""
        if not data:
            self._drop_client("closed")
        return data

    def write(self, data: bytes) -> bool:
        """Send or queue ``data`` whole; False when it was dropped (no client, or the client does not read)."""
        if self.port is None:
            return False
        if self._out:
            if len(self._out) + len(data) > self.max_queue:
                return False  # the client does not read: drop whole datagrams, never part of a frame
            self._out += data
            data = bytes(self._out)
            self._out.clear()
        try:
            sent = self.port.send(data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._drop_client(str(exc))
            return False
        if sent < len(data):
            self._out += data[sent:]
        return True

    def close(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except OSError:
                pass
        self.listen.close()



def drain(endpoints: list[Any], handle: Callable[[Any], None]) -> bool:
    """Non-blocking: hand whatever is waiting on every endpoint to ``handle``; whether anything was."""
    got = False
    for ep in endpoints:
        for msg in ep.recv_all():
            got = True
            handle(msg)
    return got


def poll(endpoints: list[Any], timeout_s: float, handle: Callable[[Any], None],
         after_select: Callable[[], None] | None = None) -> bool:
    """Block up to ``timeout_s`` for any endpoint to be readable, then hand what the readable ones hold to
    ``handle``; whether any was readable. ``after_select()``, when given, is called once the wait is over (the
    period trace: sim_vehicle/periodtrace.py)."""
    fds = [ep.fd for ep in endpoints]
    try:
        ready, _, _ = select.select(fds, [], [], max(0.0, timeout_s))
    except InterruptedError:
        return False
    except (OSError, ValueError):
        time.sleep(min(timeout_s, 0.01))
        return False
    finally:
        if after_select is not None:
            after_select()
    if not ready:
        return False
    for ep in endpoints:
        if ep.fd in ready:
            for msg in ep.recv_all():
                handle(msg)
    return True

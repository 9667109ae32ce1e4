"""The latency floor: a bare pymavlink echo that answers each ATTITUDE with one SET_ATTITUDE_TARGET.

It does no estimation and no control, on the same kind of pymavlink connection as the companion, and it
times "telemetry arrival -> setpoint sent" the same way (from the kernel's receive timestamp of the
datagram to the return of the send call). The benchmark runs it side by side with the companion; their ratio is what
counts on a shared machine.
"""

from __future__ import annotations

import os
import select
import socket
import time


from companion.mavlink.link import _SO_TIMESTAMPNS, _TIMESPEC, now_ns


# the vehicle starts after the echo; on a loaded machine its first datagram can take longer than idle_timeout_s
FIRST_DATAGRAM_TIMEOUT_S = 60.0

def _mavutil():
    """pymavlink's mavutil, imported when a link opens, not when this module is imported: mavutil's import sets
    MAVLINK_DIALECT in the process environment (pymavlink/mavutil.py, 'if not 'MAVLINK_DIALECT' in os.environ'),
    process-global state that importing the lab must not change (tests/test_import_side_effects.py)."""
    from pymavlink import mavutil

    return mavutil



def run_echo(connect: str, count: int, idle_timeout_s: float = 5.0, spin_s: float = 0.0) -> list[int]:
    """Answer ``count`` ATTITUDE messages; return arrival->sent latencies in nanoseconds.

    ``spin_s`` > 0 busy-polls the socket that long before blocking in select, as the companion's link
    does with ``link.spin_s``.

    Arrival is the kernel's receive timestamp of the datagram and sent is the return of ``sendto``, on
    the same clock as the companion's ``latency_us_*`` (``companion.mavlink.link``).
    """
    os.environ["MAVLINK20"] = "1"  # pymavlink's switch to MAVLink 2, as the companion's Link.open() sets it
    conn = _mavutil().mavlink_connection(connect, source_system=1, source_component=191, dialect="common")
    mav = conn.mav
    sock = conn.port
    sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    lat: list[int] = []
    try:
        while len(lat) < count:
            if spin_s > 0.0:
                end = time.perf_counter() + spin_s
                ready = False
                while time.perf_counter() < end:
                    if select.select([sock], [], [], 0.0)[0]:
                        ready = True
                        break
                if not ready and not select.select([sock], [], [], idle_timeout_s)[0]:
                    break
            elif not select.select([sock], [], [], idle_timeout_s if lat else FIRST_DATAGRAM_TIMEOUT_S)[0]:
                break
            while len(lat) < count:
                try:
                    data, anc, _flags, addr = sock.recvmsg(65535, 64)
                except (BlockingIOError, InterruptedError):
                    break
                arrival_ns = 0
                for level, kind, payload in anc:
                    if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                        sec, nsec = _TIMESPEC.unpack_from(payload)
                        arrival_ns = sec * 1_000_000_000 + nsec
                # pymavlink's udpin answers the peers in conn.clients, which its recv() fills; this reads the socket
                # itself (for the kernel timestamp), so it adds the peer as recv() would, to be answered
                conn.clients.add(addr)
                for msg in mav.parse_buffer(data) or ():
                    if msg.get_type() == "ATTITUDE":
                        mav.set_attitude_target_send(
                            msg.time_boot_ms, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.0, -msg.pitchspeed, 0.0, 0.5
                        )
                        lat.append(now_ns() - (arrival_ns or now_ns()))
    finally:
        conn.close()
    return lat


def main(argv: list[str] | None = None) -> int:
    """``python -m companion.lab.echo CONNECT COUNT OUT_JSON [SPIN_S]``: run the echo, write its latencies."""
    import json
    import sys

    args = list(sys.argv[1:] if argv is None else argv)
    connect, count, out = args[0], int(args[1]), args[2]
    spin_s = float(args[3]) if len(args) > 3 else 0.0
    lat = run_echo(connect, count, spin_s=spin_s)
    with open(out, "w") as fh:
        json.dump({"latency_ns": lat}, fh)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

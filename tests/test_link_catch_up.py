"""The TCP catch-up (docs/sitl-ardupilot.md, session 6, S6.5): a reader behind its TCP stream reads everything
waiting at once, skips the vehicle's superseded ATTITUDE / LOCAL_POSITION_NED frames undecoded (from their
headers), decodes the rest in order and ends at the newest sample (companion/mavlink/link.py, Link.catch_up)."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mav2

from companion.mavlink.link import MSG_ID_ATTITUDE, MSG_ID_LOCAL_POSITION_NED, Link, LinkConfig, screen_stream
from test_link import Recorder

VEH = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
OTHER = mav2.MAVLink(None, srcSystem=7, srcComponent=1)


def _att(t_ms, enc=VEH):
    return enc.attitude_encode(t_ms, 0.0, 0.01 * (t_ms % 100), 0.0, 0.0, 0.0, 0.0).pack(enc)


def _lpn(t_ms, enc=VEH):
    return enc.local_position_ned_encode(t_ms, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0).pack(enc)


def _hb(enc=VEH):
    return enc.heartbeat_encode(2, 3, 0, 4, 4).pack(enc)


def _text(s):
    return VEH.statustext_encode(6, s.encode()).pack(VEH)


def test_screen_stream_skips_only_superseded_vehicle_telemetry_and_keeps_order_and_tails():
    hb, t1 = _hb(), _text("one")
    a1, l1, a2, l2, a3 = _att(100), _lpn(100), _att(104), _lpn(104), _att(108)
    other = _att(200, OTHER)  # another sender's ATTITUDE: never skipped (the dispatch judges it)
    tail = _att(112)[:9]  # a frame cut short: left for the parser, as it is
    data = hb + a1 + l1 + other + a2 + t1 + l2 + a3 + tail
    keep, skipped = screen_stream(data, (1, 1))
    assert skipped == [a1, l1, a2]
    assert keep == hb + other + t1 + l2 + a3 + tail
    # junk ends the screening: everything from it on is kept as it is (pymavlink resynchronises)
    junk = b"\x00\x01\x02garbage"
    keep, skipped = screen_stream(a1 + a2 + junk + a3 + _att(116), (1, 1))
    assert skipped == [a1] and keep == a2 + junk + a3 + _att(116)
    # nothing to skip: the data itself
    assert screen_stream(hb + a1, (1, 1)) == (hb + a1, [])


@pytest.fixture
def tcp_pair():
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    rec = Recorder()
    link = Link(LinkConfig(f"tcp:127.0.0.1:{port}", 1, 191, 1, 1, read_budget_s=0.0005, read_budget_datagrams=4), rec)
    link.open()
    peer, _ = srv.accept()
    try:
        yield link, rec, peer
    finally:
        link.close()
        peer.close()
        srv.close()


def _wait_pending(link, n_bytes, timeout_s=5.0):
    t_end = time.monotonic() + timeout_s
    while (link._stream_pending() or 0) < n_bytes and time.monotonic() < t_end:
        time.sleep(0.005)


def test_catch_up_reads_a_tcp_backlog_through_to_the_newest_sample(tcp_pair):
    link, rec, peer = tcp_pair
    periods = 400
    data = b"".join(_lpn(4 * k) + _att(4 * k) + (_hb() if k % 100 == 50 else b"") for k in range(periods))
    data += _text("last") + _att(4 * periods)[:7]  # the newest frame still on its way
    peer.sendall(data)
    _wait_pending(link, len(data))
    link.poll(0.5)
    assert link.backlog and len(rec.att) <= 4  # one budget read: behind
    link.catch_up(5.0)
    # the newest complete sample was decoded and dispatched; the ones in between only counted
    assert rec.att[-1][0].time_boot_ms == 4 * (periods - 1) and rec.pos[-1].time_boot_ms == 4 * (periods - 1)
    assert len(rec.att) + len([s for s in rec.skipped if s[0] == MSG_ID_ATTITUDE]) == periods
    assert len(rec.pos) + len([s for s in rec.skipped if s[0] == MSG_ID_LOCAL_POSITION_NED]) == periods
    assert link.counters.stale_frames == len(rec.skipped) >= 2 * periods - 16
    assert len(rec.hb) == 4 and rec.texts == ["last"]  # every other frame decoded, in order
    assert not link.backlog and link.counters.bad_frames == 0
    # the cut frame completes later and parses normally
    peer.sendall(_att(4 * periods)[7:])
    t_end = time.monotonic() + 5.0
    while rec.att[-1][0].time_boot_ms != 4 * periods and time.monotonic() < t_end:
        link.poll(0.1)
    assert rec.att[-1][0].time_boot_ms == 4 * periods and link.counters.bad_frames == 0


def test_a_poll_cut_at_its_budget_with_nothing_waiting_is_no_backlog():
    """With a zero reading budget every poll stops after its first message: with nothing more waiting in the
    socket that is not a backlog (before: every such poll counted as cut and set ``backlog``)."""
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    rec = Recorder()
    link = Link(LinkConfig(f"tcp:127.0.0.1:{srv.getsockname()[1]}", 1, 191, 1, 1, read_budget_s=0.0), rec)
    link.open()
    peer, _ = srv.accept()
    try:
        peer.sendall(_lpn(4) + _att(4))
        _wait_pending(link, len(_lpn(4) + _att(4)))
        link.poll(1.0)
        assert len(rec.pos) == 1 and not rec.att and link.backlog and link.counters.polls_cut == 1  # more waits
        link.poll(1.0)
        assert len(rec.att) == 1 and not link.backlog and link.counters.polls_cut == 1  # the last one: none
    finally:
        link.close()
        peer.close()
        srv.close()

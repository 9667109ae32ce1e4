"""The impairment relay: statistics on a seeded synthetic stream, determinism, and the real process."""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from procgroups import wait_for_udp_port
from sim_vehicle.relay import Blackout, Impairment, ImpairmentConfig, vehicle_offboard_heartbeat

ROOT = Path(__file__).resolve().parents[1]
N = 20000
PERIOD_S = 0.001


def _run(cfg: ImpairmentConfig, seed: int, n: int = N, period_s: float = 0.001) -> tuple[list[tuple[int, float]], Impairment]:
    """Feed n numbered datagrams every period_s and drain on a 0.25 ms grid; return (index, delivery time −
    send time) in delivery order."""
    imp = Impairment(cfg, np.random.default_rng(seed))
    out: list[tuple[int, float]] = []
    step = 0.00025
    per = int(round(period_s / step))
    k = 0
    while True:
        t = k * step
        if k % per == 0 and k // per < n:
            imp.submit(t, struct.pack("<I", k // per))
        for d in imp.due(t):
            j = struct.unpack("<I", d)[0]
            out.append((j, t - j * per * step))
        if k // per >= n and imp.next_due_s() is None:
            return out, imp
        k += 1


def _binom_tol(p: float, n: int) -> float:
    return 5.0 * np.sqrt(p * (1 - p) / n) + 1e-9  # 5 sigma


def test_loss_rate_within_tolerance():
    out, imp = _run(ImpairmentConfig(loss=0.2), seed=3)
    delivered = {j for j, _ in out}
    rate = 1.0 - len(delivered) / N
    assert abs(rate - 0.2) < _binom_tol(0.2, N)
    assert imp.stats.dropped_loss == N - len(delivered)
    assert imp.stats.received == N and imp.stats.delivered == len(out)


def test_no_impairment_is_transparent():
    out, _ = _run(ImpairmentConfig(), seed=1, n=2000)
    assert [j for j, _ in out] == list(range(2000))
    assert max(d for _, d in out) < 1e-12


def test_duplication_rate_and_copies_adjacent():
    out, imp = _run(ImpairmentConfig(dup=0.05), seed=4)
    idx = [j for j, _ in out]
    assert len(set(idx)) == N  # nothing lost
    extra = len(idx) - N
    assert extra == imp.stats.duplicated
    assert abs(extra / N - 0.05) < _binom_tol(0.05, N)
    # each copy follows its original at once
    dups = [idx[k] for k in range(1, len(idx)) if idx[k] == idx[k - 1]]
    assert len(dups) == extra


def test_reorder_rate_is_adjacent_swaps():
    out, imp = _run(ImpairmentConfig(reorder=0.02), seed=5)
    idx = [j for j, _ in out]
    assert sorted(idx) == list(range(N))
    # a reordered datagram arrives right after its successor: count positions where the order goes back
    back = sum(1 for k in range(1, len(idx)) if idx[k] < idx[k - 1])
    assert back == imp.stats.reordered
    assert abs(back / N - 0.02) < _binom_tol(0.02, N)
    for k in range(1, len(idx)):
        if idx[k] < idx[k - 1]:
            assert idx[k - 1] - idx[k] == 1  # a swap with the next one, not an arbitrary jump


def test_delay_and_jitter_statistics():
    # datagrams 20 ms apart: the FIFO rule never binds, the delay is 20 ms + U(-5, 5) ms
    cfg = ImpairmentConfig(delay_s=0.020, jitter_s=0.005)
    out, _ = _run(cfg, seed=6, n=4000, period_s=0.02)
    d = np.array([x for _, x in out])
    # delivery is quantised to the 0.25 ms drain grid (only ever later, by < 0.25 ms)
    assert abs(d.mean() - 0.020 - 0.000125) < 0.0002
    assert d.min() >= 0.015 - 1e-9
    assert d.max() <= 0.025 + 0.00026
    assert abs(d.std() - 0.005 / np.sqrt(3.0)) < 0.0003  # uniform ±5 ms: std 2.89 ms


def test_jitter_never_reorders_a_dense_stream():
    out, _ = _run(ImpairmentConfig(delay_s=0.020, jitter_s=0.005), seed=6)
    idx = [j for j, _ in out]
    assert idx == list(range(N))
    d = np.array([x for _, x in out])
    assert d.min() >= 0.015 - 1e-9 and d.max() <= 0.025 + 0.0011  # FIFO waits only inside the jitter window


def test_seeded_determinism_and_seed_matters():
    cfg = ImpairmentConfig(loss=0.1, delay_s=0.01, jitter_s=0.004, dup=0.02, reorder=0.02)
    a, _ = _run(cfg, seed=11, n=5000)
    b, _ = _run(cfg, seed=11, n=5000)
    c, _ = _run(cfg, seed=12, n=5000)
    assert a == b
    assert [j for j, _ in a] != [j for j, _ in c]


def test_config_and_blackout_validation():
    with pytest.raises(ValueError, match="loss"):
        ImpairmentConfig(loss=1.5)
    with pytest.raises(ValueError, match="delay_s"):
        ImpairmentConfig(delay_s=-0.01)
    assert Blackout.parse("2:0.5") == Blackout(2.0, 0.5)
    with pytest.raises(ValueError, match="START_S:LEN_S"):
        Blackout.parse("2")


def _heartbeat_v2(custom_mode: int, sysid: int = 1, compid: int = 1) -> bytes:
    payload = struct.pack("<IBBBBB", custom_mode, 2, 12, 1, 4, 3)
    return bytes([0xFD, len(payload), 0, 0, 0, sysid, compid, 0, 0, 0]) + payload + b"\0\0"


def test_offboard_heartbeat_detection_golden_values():
    assert vehicle_offboard_heartbeat(_heartbeat_v2(6 << 16))
    assert not vehicle_offboard_heartbeat(_heartbeat_v2((4 << 16) | (3 << 24)))  # AUTO.LOITER
    assert not vehicle_offboard_heartbeat(_heartbeat_v2(6 << 16, sysid=2))
    assert not vehicle_offboard_heartbeat(_heartbeat_v2(6 << 16, compid=191))
    assert not vehicle_offboard_heartbeat(b"\xfd\x01garbage")
    # packed behind another frame in the same datagram (the vehicle sends one datagram per period)
    other = bytes([0xFD, 3, 0, 0, 0, 1, 1, 30, 0, 0, 1, 2, 3, 0, 0])
    assert vehicle_offboard_heartbeat(other + _heartbeat_v2(6 << 16))
    assert not vehicle_offboard_heartbeat(other + _heartbeat_v2(4 << 16))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.timeout(30)
def test_relay_process_both_directions_loss_and_blackout(tmp_path):
    a, b = _free_port(), _free_port()
    stats = tmp_path / "relay.json"
    companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    companion.bind(("127.0.0.1", b))
    companion.settimeout(0.05)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(0.05)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.relay", "--listen", str(a), "--forward", str(b), "--loss", "0.1",
         "--seed", "7", "--blackout", "0.3:0.4", "--stats", str(stats)],
        cwd=ROOT,
    )
    try:
        # readiness, not a sleep: the relay takes seconds to start on a loaded machine, and a heartbeat sent
        # before it listens is lost (the blackout clock then never starts)
        assert wait_for_udp_port(a, 60.0, proc), "the relay never bound its --listen port"
        vehicle.sendto(_heartbeat_v2(6 << 16), ("127.0.0.1", a))  # starts the blackout clock
        got_up, got_down, reply_to = [], [], None
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < 1.2:
            vehicle.sendto(struct.pack("<dI", time.monotonic() - t0, n), ("127.0.0.1", a))
            n += 1
            try:
                while True:
                    d, reply_to = companion.recvfrom(100)
                    if len(d) == 12:
                        got_up.append(struct.unpack("<dI", d))
                        companion.sendto(d, reply_to)  # echo back through the relay
            except socket.timeout:
                pass
            try:
                while True:
                    got_down.append(struct.unpack("<dI", vehicle.recvfrom(100)[0]))
            except socket.timeout:
                pass
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0
        companion.close()
        vehicle.close()
    s = json.loads(stats.read_text())
    up = s["vehicle_to_companion"]
    assert s["blackout_started"]
    assert up["dropped_loss"] > 0 and up["dropped_blackout"] > 0
    assert got_up and got_down  # both directions carried traffic
    # nothing sent inside the blackout window (0.3 .. 0.7 s after the heartbeat) got through
    inside = [t for t, _ in got_up if 0.32 < t < 0.68]
    assert inside == []
    assert any(t > 0.75 for t, _ in got_up)  # and traffic resumed after it

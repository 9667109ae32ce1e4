"""sim-vehicle as a real process on loopback UDP: offboard rules, failsafe, lockstep determinism, bad setpoints,
fault injection, pacing, and the truth files on every exit path."""

import csv
import json
import math
import signal
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.testing import free_udp_port, run_trivial_client, start_vehicle

pytestmark = pytest.mark.integration

SCEN_A = "config/scenarios/a.yaml"
SCEN_C = "config/scenarios/c.yaml"
OFFBOARD = 6 << 16
HOLD = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)


def _finish(proc, timeout=20):
    try:
        return proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    return _finish(proc)


def _summary(out):
    return json.loads((out / "truth_summary.json").read_text())


def _rows(out):
    with open(out / "truth.csv") as f:
        return list(csv.DictReader(f))


def _fly(tmp_path, name, *extra, scenario=SCEN_C, **client):
    out = tmp_path / name
    port = free_udp_port()
    proc = start_vehicle(scenario, f"udpout:127.0.0.1:{port}", out, *extra)
    try:
        res = run_trivial_client(port, **client)
    finally:
        code = _finish(proc) if "--duration" in extra else _stop(proc)
    return out, res, code


@pytest.mark.timeout(60)
def test_offboard_refused_without_a_setpoint_stream(tmp_path):
    # never answers, asks for OFFBOARD at 0.4 s: refused (TEMPORARILY_REJECTED), stays in HOLD, no mission
    out, res, code = _fly(tmp_path, "refused", "--speedup", "4", stop_answering_after_ms=0,
                          stop_after_attitudes=400)
    assert code == 0
    assert res.acks[176] == 1
    assert res.acks[400] == 0  # arming itself was fine
    assert res.last_mode == HOLD and res.offboard_seen_ms is None
    assert any("Offboard" in t for t in res.statustexts)
    s = _summary(out)
    assert s["mission_start_time_boot_ms"] is None and s["exit_reason"] == "SIGTERM"
    assert s["duration_s"] == 0.0 and _rows(out) == []


@pytest.mark.timeout(60)
def test_offboard_entered_with_a_stream_then_failsafe_hold_then_land(tmp_path):
    # answers until 1.5 s of vehicle time; the failsafe must trigger 0.5 s of vehicle time after the last
    # setpoint, switch to HOLD (HEARTBEAT + STATUSTEXT), then LAND after failsafe_hold_s (3 s)
    out, res, code = _fly(tmp_path, "failsafe", "--lockstep", "--duration", "5.2", stop_answering_after_ms=1500)
    assert code == 0
    assert res.acks[176] == 0 and res.acks[400] == 0
    modes = [m for _, m in res.modes_seen]
    assert modes[:2] == [HOLD, OFFBOARD] and HOLD in modes[2:] and modes[-1] == LAND
    t_hold = [t for t, m in res.modes_seen[2:] if m == HOLD][0]
    assert 1500 + 500 - 8 <= t_hold <= 1500 + 500 + 8  # vehicle time, one control period either side
    assert any("Failsafe" in t for t in res.statustexts)
    s = _summary(out)
    assert s["failsafes"] == 1 and s["mode_changes"] == 3
    assert s["mission_start_time_boot_ms"] == 404  # first period after the OFFBOARD switch at 400 ms
    rows = _rows(out)
    assert rows[0]["t_s"] == "0.000000" and rows[0]["time_boot_ms"] == "404"
    assert rows[0]["mode"] == "OFFBOARD" and rows[-1]["mode"] == "LAND"
    assert float(rows[-1]["t_s"]) == pytest.approx(5.2, abs=1e-3)


def _truth_bytes(out):
    return (out / "truth.csv").read_bytes()


@pytest.mark.timeout(90)
def test_lockstep_same_seed_gives_identical_truth_logs(tmp_path):
    runs = [_fly(tmp_path, f"run{i}", "--lockstep", "--seed", str(seed), "--duration", "3")
            for i, seed in enumerate((7, 7, 8))]
    for out, res, code in runs:
        assert code == 0
        s = _summary(out)
        assert s["lockstep_timeouts"] == 0 and s["duration_s"] == pytest.approx(3.0)
    a, b, c = (_truth_bytes(r[0]) for r in runs)
    assert len(a.splitlines()) == 3001 + 1  # header + the physics grid 0 .. 3 s at 1 kHz
    assert a == b
    assert a != c  # another seed: other noise, and the client's feedback lets it reach the truth


@pytest.mark.timeout(60)
def test_bad_setpoints_are_counted_and_never_flown(tmp_path):
    bad = [(math.nan, 0.0), (math.inf, 0.0), (0.5, math.nan), (1.5, 0.0), (-0.2, 0.0), (0.5, 1e3)]
    sent = {"n": 0}

    def extra(att, enc):
        k = sent["n"]
        if att.time_boot_ms % 40 != 0 or k >= 60:
            return []
        sent["n"] += 1
        thrust, q = bad[k % len(bad)]
        return [enc.set_attitude_target_encode(att.time_boot_ms, 1, 1, 128, [1, 0, 0, 0], 0.0, q, 0.0, thrust)]

    out, res, code = _fly(tmp_path, "bad", "--lockstep", "--duration", "3", extra_fn=extra)
    assert code == 0 and sent["n"] == 60
    s = _summary(out)
    assert s["rejected_setpoints"] == 60
    assert s["lockstep_timeouts"] == 0  # a refused setpoint is not the answer, the good one that follows is
    for r in _rows(out):
        f = float(r["thrust_n"])
        assert math.isfinite(f) and 0.0 <= f <= 40.0
        assert math.isfinite(float(r["moment_nm"])) and abs(float(r["moment_nm"])) <= 20.0


@pytest.mark.timeout(60)
def test_telemetry_matches_truth_through_the_frame_mapping(tmp_path):
    out, res, code = _fly(tmp_path, "frames", "--lockstep", "--duration", "2", record=True)
    assert code == 0
    truth = {r["time_boot_ms"]: r for r in _rows(out)}
    n = 0
    for typ, ms, m in res.samples:
        r = truth.get(str(ms))
        if r is None:
            continue
        n += 1
        if typ == "LOCAL_POSITION_NED":
            assert m.x == pytest.approx(float(r["x_m"]), abs=0.06)  # 1σ = 0.01 m
            assert -m.z == pytest.approx(float(r["y_m"]), abs=0.06)
            assert m.vx == pytest.approx(float(r["vx_m_s"]), abs=0.12)
            assert -m.vz == pytest.approx(float(r["vy_m_s"]), abs=0.12)
            assert m.y == 0.0 and m.vy == 0.0
        else:
            assert -m.pitch == pytest.approx(float(r["theta_rad"]), abs=0.03)
            assert -m.pitchspeed == pytest.approx(float(r["theta_rate_rad_s"]), abs=0.12)
    assert n > 900


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_mid_mission_writes_the_summary_and_flushes_the_log(tmp_path, sig):
    out = tmp_path / "sig"
    port = free_udp_port()
    proc = start_vehicle(SCEN_A, f"udpout:127.0.0.1:{port}", out, "--lockstep")
    try:
        res = run_trivial_client(port, stop_after_attitudes=600)
    finally:
        if proc.poll() is None:
            proc.send_signal(sig)
        code = _finish(proc)
    assert code == 0 and res.offboard_seen_ms is not None
    s = _summary(out)
    assert s["exit_reason"] == sig.name and s["duration_s"] > 0.5
    rows = _rows(out)
    assert float(rows[-1]["t_s"]) == pytest.approx(s["duration_s"], abs=1e-6)
    assert s["min_clearance_m"] == pytest.approx(min(float(r["clearance_m"]) for r in rows))
    assert s["min_clearance_by_obstacle_m"]["disk"] == s["min_clearance_m"]
    assert s["collided"] is False and s["seed"] == 1 and s["realtime_factor"] > 0  # the default seed (= the demo's)


def _listen(port, seconds, send=None, start_timeout_s=45.0):
    """Collect every message on udp port for `seconds` (wall) from the vehicle's first datagram (readiness: a
    vehicle started just before takes seconds to start on a loaded machine; at most `start_timeout_s`);
    `send(enc, peer)` returns bytes to reply once."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.2)
    p = mavlink2.MAVLink(None)
    enc = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    msgs, sent = [], False
    t_end = time.monotonic() + start_timeout_s
    first = True
    try:
        while time.monotonic() < t_end:
            try:
                data, peer = sock.recvfrom(65535)
            except socket.timeout:
                continue
            if first:
                first = False
                t_end = time.monotonic() + seconds
            got = p.parse_buffer(data) or []
            msgs += [(time.monotonic(), m) for m in got]
            if send is not None and not sent:
                sent = True
                for i, b in enumerate(send(enc)):
                    sock.sendto(b, peer)
                    if i % 20 == 19:
                        time.sleep(0.002)  # do not overflow the vehicle's socket buffer
    finally:
        sock.close()
    return msgs


@pytest.mark.timeout(60)
def test_injected_faults_mute_refuse_and_silence(tmp_path):
    port = free_udp_port()
    proc = start_vehicle(SCEN_C, f"udpout:127.0.0.1:{port}", tmp_path / "inj", "--speedup", "2", "--inject",
                         "mute_position", "--inject", "refuse_arm", "--inject", "silence_after_s=2.5")

    def arm(enc):
        return [enc.command_long_encode(1, 1, 400, 0, 1, *([math.nan] * 6)).pack(enc)]

    try:
        msgs = _listen(port, 4.5, send=arm)
    finally:
        code = _stop(proc)
    assert code == 0
    types1 = {m.get_type() for _, m in msgs if m.get_srcSystem() == 1}
    assert "ATTITUDE" in types1 and "LOCAL_POSITION_NED" not in types1
    assert any(m.get_type() == "LOCAL_POSITION_NED" for _, m in msgs if m.get_srcSystem() == 101)
    acks = [m for _, m in msgs if m.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].command == 400 and acks[0].result == 2 and acks[0].target_system == 255
    # silent 2.5 s after the vehicle opened its link (its first message comes just after that)
    first, last = min(t for t, _ in msgs), max(t for t, _ in msgs)
    assert 2.0 < last - first <= 2.5 + 0.1


@pytest.mark.timeout(60)
def test_paced_mode_never_runs_ahead_of_the_wall_clock(tmp_path):
    port = free_udp_port()
    proc = start_vehicle(SCEN_A, f"udpout:127.0.0.1:{port}", tmp_path / "paced", "--speedup", "5")
    try:
        msgs = _listen(port, 2.0)
    finally:
        _stop(proc)
    att = [(t, m.time_boot_ms) for t, m in msgs if m.get_type() == "ATTITUDE"]
    assert len(att) > 50
    (t0, ms0), (t1, ms1) = att[0], att[-1]
    vehicle_s, wall_s = (ms1 - ms0) / 1000.0, t1 - t0
    # paced: at most the speed-up factor, but for what the pacer catches up in a burst after being late (at most
    # 0.2 s of wall time, sim_vehicle/clock.py): on a loaded machine the first datagram can come late
    assert vehicle_s <= 5.0 * (wall_s + 0.2) + 0.1
    steps = [b[1] - a[1] for a, b in zip(att, att[1:])]
    # 250 Hz vehicle time: every step is a whole number of 4 ms periods. A listener starved of CPU on a
    # loaded machine can lose datagrams (a gap of several periods), so gaps may be rare, never frequent.
    assert all(d > 0 and d % 4 == 0 for d in steps), sorted(set(steps))
    assert sum(d == 4 for d in steps) >= 0.9 * len(steps)


@pytest.mark.timeout(60)
def test_commands_are_acked_and_unknown_ones_unsupported(tmp_path):
    port = free_udp_port()
    proc = start_vehicle(SCEN_A, f"udpout:127.0.0.1:{port}", tmp_path / "cmds")
    nan = math.nan

    def cmds(enc):
        c = enc.command_long_encode
        return [x.pack(enc) for x in (
            c(1, 1, 512, 0, 148, nan, nan, nan, nan, nan, nan),  # AUTOPILOT_VERSION
            c(1, 1, 512, 0, 242, nan, nan, nan, nan, nan, nan),  # HOME_POSITION
            c(1, 1, 511, 0, 245, 200000, nan, nan, nan, nan, nan),  # EXTENDED_SYS_STATE at 5 Hz
            c(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0),  # unknown
            c(1, 1, 400, 0, nan, nan, nan, nan, nan, nan, nan),  # arm with NaN param1: refused
            enc.param_request_list_encode(1, 1),
            enc.timesync_encode(0, 123456789),
            c(7, 1, 400, 0, 1, nan, nan, nan, nan, nan, nan),  # for another system: no answer
        )]

    try:
        msgs = _listen(port, 3.0, send=cmds)
    finally:
        _stop(proc)
    acks = {m.command: m.result for _, m in msgs if m.get_type() == "COMMAND_ACK"}
    assert acks == {512: 0, 511: 0, 31337: 3, 400: 2}
    types = [m.get_type() for _, m in msgs]
    assert "AUTOPILOT_VERSION" in types and "HOME_POSITION" in types
    params = {m.param_id: m.param_value for _, m in msgs if m.get_type() == "PARAM_VALUE"}
    assert params["COM_OF_LOSS_T"] == pytest.approx(0.5) and params["MPC_THR_HOVER"] == pytest.approx(0.24525)
    ts = [m for _, m in msgs if m.get_type() == "TIMESYNC"]
    assert ts and ts[0].ts1 == 123456789 and ts[0].tc1 > 0
    ss = [m for _, m in msgs if m.get_type() == "SYS_STATUS"]
    assert ss and ss[0].onboard_control_sensors_health & 268435456  # pre-arm check passes
    ess_t = [t for t, m in msgs if m.get_type() == "EXTENDED_SYS_STATE"]
    assert len(ess_t) >= 8  # 5 Hz after the request (1 Hz before)


@pytest.mark.timeout(60)
def test_gcs_endpoint_gets_the_same_stream_and_can_command(tmp_path):
    import threading

    port, gcs_port = free_udp_port(), free_udp_port()
    proc = start_vehicle(SCEN_A, f"udpout:127.0.0.1:{port}", tmp_path / "gcs", "--gcs",
                         f"udpout:127.0.0.1:{gcs_port}")
    box = {}
    t = threading.Thread(target=lambda: box.setdefault("main", _listen(port, 2.5)))
    t.start()

    def req(enc):
        return [enc.command_long_encode(1, 1, 512, 0, 242, *([math.nan] * 6)).pack(enc)]

    try:
        gcs = _listen(gcs_port, 2.5, send=req)
        t.join()
    finally:
        _stop(proc)
    for msgs in (box["main"], gcs):
        types = {m.get_type() for _, m in msgs if m.get_srcSystem() == 1}
        assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED"} <= types
    acks = [m for _, m in gcs if m.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].command == 512 and acks[0].result == 0 and acks[0].target_component == 190


@pytest.mark.timeout(60)
def test_garbage_and_hostile_frames_are_counted_and_dropped(tmp_path):
    import random

    rnd = random.Random(3)
    port = free_udp_port()
    out = tmp_path / "fuzz"
    proc = start_vehicle(SCEN_A, f"udpout:127.0.0.1:{port}", out, "--speedup", "2")

    def hostile(enc):
        good = enc.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.5).pack(enc)
        # the NaN setpoints first: random bytes can open a bogus frame that swallows what follows
        nan_sp = enc.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0.0, math.nan, 0.0, 0.5).pack(enc)
        frames = [nan_sp] * 20
        frames += [bytes(rnd.getrandbits(8) for _ in range(rnd.randint(1, 300))) for _ in range(200)]
        frames += [good[: rnd.randint(1, len(good) - 1)] for _ in range(50)]  # truncated
        for _ in range(50):  # one flipped byte: CRC failure
            b = bytearray(good)
            b[rnd.randint(10, len(b) - 3)] ^= 0xFF
            frames.append(bytes(b))
        frames += [b"\xfd\x01\x00\x00\x00\x07\x01\x39\x30\x00\x00\x12\x34"] * 10  # unknown message id
        return frames

    try:
        msgs = _listen(port, 3.0, send=hostile)
    finally:
        code = _stop(proc)
    assert code == 0  # still alive, and it exits cleanly
    s = _summary(out)
    assert s["bad_frames"] >= 50
    assert s["rejected_setpoints"] == 20
    att = [m for _, m in msgs if m.get_type() == "ATTITUDE"]
    assert att and att[-1].time_boot_ms > att[0].time_boot_ms + 1000  # kept running through it

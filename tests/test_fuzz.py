"""The fuzz harness: the generator's frames are what their class says (checked with a fresh pymavlink parser
and the vehicle's own setpoint rule, written out here), the truth and counter checks can fail, and a few
thousand frames per process over the real sockets leave both processes alive, counting, and safe."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.lab import fuzz as fuzz_cli
from companion.lab import fuzz

N_GEN = 4000


def _decode(data: bytes) -> list:
    p = mavlink2.MAVLink(None)
    p.robust_parsing = True
    return [m for m in (p.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


def _vehicle_would_fly(m) -> bool:
    """sim_vehicle's rule (README): addressed to it, type_mask 128, finite rates within 30 rad/s, thrust in [0, 1]."""
    if m.get_type() != "SET_ATTITUDE_TARGET":
        return False
    if m.target_system not in (0, 1) or m.target_component not in (0, 1):
        return False
    vals = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust)
    return (m.type_mask == 128 and all(math.isfinite(v) for v in vals) and 0.0 <= m.thrust <= 1.0
            and all(abs(v) <= 30.0 for v in vals[:3]))


@pytest.fixture(scope="module")
def vehicle_frames():
    return fuzz.generate("vehicle", N_GEN, np.random.default_rng(11))


@pytest.fixture(scope="module")
def companion_frames():
    return fuzz.generate("companion", N_GEN, np.random.default_rng(11), obstacle_sysids=(101,))


def test_generation_is_a_function_of_the_seed():
    a = fuzz.generate("vehicle", 500, np.random.default_rng(3))
    b = fuzz.generate("vehicle", 500, np.random.default_rng(3))
    c = fuzz.generate("vehicle", 500, np.random.default_rng(4))
    assert [f.data for f in a] == [f.data for f in b]
    assert [f.data for f in a] != [f.data for f in c]
    assert len(a) == 500


def test_every_class_is_present_and_well_formed_frames_come_first(vehicle_frames, companion_frames):
    for frames in (vehicle_frames, companion_frames):
        classes = {f.cls for f in frames}
        assert classes == set(fuzz.WELL_FORMED) | set(fuzz.MALFORMED)
        kinds = [f.cls in fuzz.MALFORMED for f in frames]
        first_bad = kinds.index(True)
        assert not any(kinds[:first_bad]) and all(kinds[first_bad:])
        assert first_bad == round(N_GEN * fuzz.WELL_FORMED_SHARE)
        # floods are contiguous bursts of at most FLOOD_BURST datagrams
        bursts = {}
        for i, f in enumerate(frames):
            if f.cls == "flood":
                bursts.setdefault(f.burst, []).append(i)
        assert bursts and all(idx == list(range(idx[0], idx[0] + len(idx))) for idx in bursts.values())
        assert max(len(v) for v in bursts.values()) == fuzz.FLOOD_BURST


def test_no_vehicle_frame_is_a_setpoint_the_vehicle_may_fly(vehicle_frames):
    flyable = [f.cls for f in vehicle_frames for m in _decode(f.data) if _vehicle_would_fly(m)]
    assert flyable == []


def test_frames_the_vehicle_must_count_are_refusable_setpoints_addressed_to_it(vehicle_frames):
    counted = [f for f in vehicle_frames if f.expect == "rejected_setpoints"]
    assert len(counted) > N_GEN // 5
    for f in counted:
        (m,) = _decode(f.data)
        assert m.get_type() == "SET_ATTITUDE_TARGET" and (m.target_system, m.target_component) == (1, 1)
        assert not _vehicle_would_fly(m)
    # wrong-target setpoints are flyable values addressed elsewhere: the vehicle must ignore them
    wrong = [m for f in vehicle_frames if f.cls == "wrong_ids" for m in _decode(f.data)
             if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert wrong and all((m.target_system, m.target_component) not in ((1, 1), (0, 0), (1, 0), (0, 1))
                         for m in wrong)
    # commands never carry a finite ARM param1 (a finite one could be a valid disarm)
    for f in vehicle_frames:
        for m in _decode(f.data):
            if m.get_type() == "COMMAND_LONG" and m.command == 400:
                assert not math.isfinite(m.param1)


def test_frames_the_companion_must_count_match_its_acceptance_rules(companion_frames):
    inval = [f for f in companion_frames if f.expect == "rejected_invalid"]
    src = [f for f in companion_frames if f.expect == "rejected_source"]
    assert len(inval) > 200 and len(src) > 500
    for f in inval:
        (m,) = _decode(f.data)
        ids = (m.get_srcSystem(), m.get_srcComponent())
        assert ids == (1, 1) or ids[1] == 196
        used = (m.pitch, m.pitchspeed) if m.get_type() == "ATTITUDE" else (m.x, m.z, m.vx, m.vz)
        assert not all(math.isfinite(v) for v in used)
    for f in src:
        (m,) = _decode(f.data)
        ids = (m.get_srcSystem(), m.get_srcComponent())
        if ids == (1, 1):  # only a COMMAND_ACK addressed to someone else
            assert m.get_type() == "COMMAND_ACK" and m.target_system not in (0, 255)
        else:
            assert ids != (101, 196)


def test_malformed_datagrams_never_decode_to_a_known_message(vehicle_frames, companion_frames):
    known = set()
    for f in vehicle_frames + companion_frames:
        if f.cls in fuzz.MALFORMED:
            known |= {m.get_type() for m in _decode(f.data) if not m.get_type().startswith("UNKNOWN")}
    assert known == set()


def test_unknown_ids_are_outside_the_dialect(vehicle_frames):
    frames = [f for f in vehicle_frames if f.cls == "unknown_msg_id"]
    assert frames
    for f in frames:
        msg_id = f.data[7] | f.data[8] << 8 | f.data[9] << 16
        assert msg_id not in mavlink2.mavlink_map and len(f.data) == f.data[1] + 12


def test_spoof_classes_are_opt_in_and_companion_only():
    with pytest.raises(ValueError, match="companion only"):
        fuzz.generate("vehicle", 10, np.random.default_rng(0), classes=("time_jump",))
    with pytest.raises(ValueError, match="unknown fuzz classes"):
        fuzz.generate("companion", 10, np.random.default_rng(0), classes=("nope",))
    fr = fuzz.generate("companion", 50, np.random.default_rng(0), classes=("time_jump",))
    assert {f.cls for f in fr} == {"time_jump"} and all(abs(f.stamp_offset_ms) >= 1000 for f in fr)


def test_udp_socket_stats_see_a_socket_and_its_queue():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        rx.bind(("127.0.0.1", 0))
        port = rx.getsockname()[1]
        before = fuzz.udp_stats_for_port(port)
        assert before is not None and before.rx_queue == 0
        for _ in range(5):
            tx.sendto(b"x" * 100, ("127.0.0.1", port))
        after = fuzz.udp_stats_for_port(port)
        assert after.rx_queue > 0 and after.inode == before.inode


def _truth_csv(path, rows):
    cols = "t_s,time_boot_ms,x_m,y_m,theta_rad,vx_m_s,vy_m_s,theta_rate_rad_s,thrust_n,moment_nm,mode,armed,clearance_m"
    lines = [cols] + [f"{i * 0.001:.6f},{i},0,0,0,0,0,0,{f},{m},{mode},1,inf" for i, (f, m, mode) in enumerate(rows)]
    path.write_text("\n".join(lines) + "\n")


def test_truth_check_catches_non_finite_out_of_limit_and_foreign_thrust(tmp_path):
    p = tmp_path / "truth.csv"
    _truth_csv(p, [(9.81, 0.5, "OFFBOARD"), (9.81, -0.5, "OFFBOARD"), (5.0, 0.0, "HOLD")])
    ok = fuzz_cli.check_truth(p, [9.81 / 40.0], 40.0, 20.0)
    assert ok["offboard_rows"] == 2 and ok["foreign_thrust_rows"] == 0 and ok["nonfinite_rows"] == 0
    _truth_csv(p, [(9.81, 0.5, "OFFBOARD"), (0.91 * 40, 0.0, "OFFBOARD"), ("nan", 0.0, "HOLD"),
                   (41.0, 0.0, "HOLD"), (10.0, -25.0, "LAND")])
    bad = fuzz_cli.check_truth(p, [9.81 / 40.0], 40.0, 20.0)
    assert bad["foreign_thrust_rows"] == 1 and bad["nonfinite_rows"] == 1 and bad["out_of_limits_rows"] == 2


def test_counter_check_allows_only_measured_drops():
    c = fuzz_cli.counter_checks({"rejected_setpoints": 100}, {"rejected_setpoints": 95}, drops=5)
    assert c["rejected_setpoints"]["ok"]
    c = fuzz_cli.counter_checks({"rejected_setpoints": 100}, {"rejected_setpoints": 94}, drops=5)
    assert not c["rejected_setpoints"]["ok"]
    assert not fuzz_cli.counter_checks({"x": 1}, {}, drops=0)["x"]["ok"]


# ------------------------------------------------------------------------------------------ over the sockets
FRAMES = 3000


def _assert_safe_and_counted(rep):
    assert "error" not in rep, rep.get("error")
    assert rep["datagrams_sent"] >= FRAMES
    # the vehicle exits 0 on SIGTERM; the companion 143 (a clean hold after SIGTERM, not a completed mission)
    assert rep["alive_after_fuzz"] and rep["exit_code"] == rep.get("expected_exit_code", 0), rep
    assert not rep["stalled"]
    t = rep["truth"]
    assert t["nonfinite_rows"] == 0 and t["out_of_limits_rows"] == 0, t
    assert t["offboard_rows"] > 0 and t["foreign_thrust_rows"] == 0, t
    assert set(rep["sent_by_class"]) >= set(fuzz.WELL_FORMED) | set(fuzz.MALFORMED)
    for key, c in rep["counters"].items():
        assert c["observed"] is not None and c["observed"] >= c["sent"] - rep["target_socket_drops"], (key, c)
    assert rep["ok"], rep["checks"]


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_vehicle_survives_counts_and_never_flies_fuzz(tmp_path):
    rep = fuzz_cli.run("vehicle", FRAMES, 5, tmp_path)
    _assert_safe_and_counted(rep)
    c = rep["counters"]["rejected_setpoints"]
    assert c["sent"] > FRAMES // 5
    # every refusal is one of ours: the client's own setpoints are all valid
    assert c["observed"] <= c["sent"]
    assert rep["truth_summary"]["bad_frames"] > 0 and rep["truth_summary"]["failsafes"] == 0


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_companion_survives_counts_and_sends_only_finite_setpoints(tmp_path):
    rep = fuzz_cli.run("companion", FRAMES, 5, tmp_path)
    _assert_safe_and_counted(rep)
    # It kept answering while the 3,000 frames went out and after them: 100 more answers, waited for (a readiness
    # wait, so a slow machine waits longer instead of failing). How many arrive while the frames go out depends on
    # the machine's speed (they go out in about 0.1 s at rest), so that count is only required to be non-zero.
    assert rep["setpoints_while_fuzzed"] > 0, rep
    assert rep["setpoints_after_fuzz"] >= fuzz_cli.AFTER_FUZZ_SETPOINTS, rep
    assert rep["nonfinite_setpoints_seen"] == 0 and rep["out_of_range_setpoints_seen"] == 0
    assert rep["steps"]["rows"] > 0 and rep["steps"]["nonfinite_setpoint_rows"] == 0
    assert rep["counters"]["rejected_invalid"]["sent"] > 200
    # the link's own counters: every malformed datagram is at least counted somewhere
    link = rep["link"]
    assert link["bad_frames"] > 0 and link["received"] >= rep["datagrams_sent"] - rep["target_socket_drops"] - \
        sum(rep["sent_by_class"][k] for k in fuzz.MALFORMED)


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_spoofed_absurd_telemetry_from_the_vehicle_ids_ends_in_a_controlled_way(tmp_path):
    # Without signing the link cannot tell these from the vehicle: the companion may stop the flight (watchdog,
    # exit 7) but must not crash, hang, or send a non-finite setpoint, and the vehicle flies nothing bad.
    rep = fuzz_cli.run("companion", 1500, 6, tmp_path, classes=("spoof_huge",), stop_timeout_s=10.0)
    assert "error" not in rep, rep.get("error")
    assert rep["exit_code"] in (7, 143), rep  # a watchdog abort, or stopped by the tool's SIGTERM after a clean hold
    assert rep["companion_wrote_summary"] and not rep["stalled"]
    assert rep["nonfinite_setpoints_seen"] == 0 and rep["steps"]["nonfinite_setpoint_rows"] == 0
    assert rep["truth"]["nonfinite_rows"] == 0 and rep["truth"]["out_of_limits_rows"] == 0
    assert rep["truth"]["foreign_thrust_rows"] == 0


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_time_jump_from_the_vehicle_ids_does_not_hang_the_companion(tmp_path):
    rep = fuzz_cli.run("companion", 300, 8, tmp_path, classes=("time_jump",), stop_timeout_s=5.0)
    assert "error" not in rep, rep.get("error")
    assert not rep["stalled"] and rep["exit_code"] in (7, 143) and rep["companion_wrote_summary"], rep

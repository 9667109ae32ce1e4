"""The in-process lockstep mode (companion/lab/inproc.py): the companion and the bundled vehicle in one process
on an in-memory datagram pair, and the link's transport seam (companion/mavlink/transport.py)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as MAV

from companion.config import load_scenario
from companion.lab.demo import DemoError, DemoOptions
from companion.lab.inproc import memory_pair, run_inprocess, truth_mission_rows
from companion.mavlink.link import Link, LinkConfig
from companion.mavlink.transport import DatagramTransport

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "scenarios" / "a.yaml"


def test_a_memory_pair_delivers_datagrams_in_order_one_way_each():
    a, b = memory_pair()
    assert isinstance(a, DatagramTransport) and isinstance(b, DatagramTransport)
    assert a.recv() is None and not a.wait(0.0)
    t0 = time.time_ns()
    a.send(b"one")
    a.send(bytearray(b"two"))
    assert a.recv() is None  # nothing comes back to the sender
    assert b.wait(0.0)
    d1, d2 = b.recv(), b.recv()
    assert (d1[0], d2[0]) == (b"one", b"two") and isinstance(d2[0], bytes)
    assert t0 <= d1[1] <= d2[1] <= time.time_ns()
    assert b.recv() is None and (a.sent, b.received) == (2, 2)


def test_a_wait_blocks_until_a_datagram_or_its_timeout():
    a, b = memory_pair()
    t0 = time.monotonic()
    assert not b.wait(0.05)
    assert time.monotonic() - t0 >= 0.04
    got = []
    th = threading.Thread(target=lambda: got.append(b.wait(30.0)))
    th.start()
    time.sleep(0.05)
    a.send(b"x")
    th.join(30.0)
    assert got == [True] and b.recv()[0] == b"x"


def test_a_closed_pair_drops_what_is_sent_and_wakes_a_waiter():
    a, b = memory_pair()
    got = []
    th = threading.Thread(target=lambda: got.append(b.wait(30.0)))
    th.start()
    time.sleep(0.05)
    b.close()
    th.join(30.0)
    assert got == [False]
    a.send(b"lost")
    assert b.recv() is None and a.sent == 0


class _Handler:
    def __init__(self):
        self.attitudes, self.heartbeats = [], []

    def on_heartbeat(self, hb, wall_s):
        self.heartbeats.append(hb)

    def on_position(self, sample, wall_s):
        pass

    def on_attitude(self, sample, wall_s, arrival_ns):
        self.attitudes.append((sample, arrival_ns))

    def on_obstacle(self, sysid, sample, wall_s):
        pass

    def on_command_ack(self, command, result):
        pass

    def on_statustext(self, severity, text):
        pass


def _vehicle_frames(sysid=1, compid=1):
    mav = MAV.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    att = mav.attitude_encode(1234, 0.0, -0.5, 0.0, 0.0, 0.1, 0.0).pack(mav)
    hb = mav.heartbeat_encode(2, 12, 1 | 128, 0, 4).pack(mav)
    return bytes(att), bytes(hb)


def test_a_link_on_a_transport_screens_decodes_and_sends_as_on_udp():
    comp, veh = memory_pair()
    h = _Handler()
    link = Link(LinkConfig(connect="unused", source_system=255, source_component=191, target_system=1,
                           target_component=1), h, transport=comp)
    link.open()
    assert link.conn is not None and link.can_send
    att, hb = _vehicle_frames()
    stranger, _ = _vehicle_frames(sysid=9)
    veh.send(hb + att)
    veh.send(stranger)  # from a system the link does not listen to: cut from its header
    veh.send(att[:-3])  # a truncated frame: a broken datagram
    veh.send(b"\x00junk")
    assert link.poll(1.0) == 2
    c = link.counters
    assert len(h.heartbeats) == 1 and len(h.attitudes) == 1
    assert h.attitudes[0][1] > 0  # the arrival time the transport stamped
    assert c.rejected_source == 1 and c.bad_frames == 2 and c.accepted == 2
    (beat, _), = [veh.recv()]  # the poll sent the link's own HEARTBEAT first
    assert veh.recv() is None and MAV.MAVLink(None).parse_buffer(beat)[0].get_type() == "HEARTBEAT"
    link.send_setpoint(1234, 0.0, 0.1, 0.0, 0.5)
    data, _ = veh.recv()
    parser = MAV.MAVLink(None)
    (msg,) = parser.parse_buffer(data)
    assert c.sent == 2 and msg.get_type() == "SET_ATTITUDE_TARGET" and msg.time_boot_ms == 1234
    assert msg.get_srcSystem() == 255 and msg.get_srcComponent() == 191 and data[0] == 0xFD  # MAVLink 2
    assert msg.body_pitch_rate == pytest.approx(0.1) and msg.thrust == pytest.approx(0.5)
    link.close()
    assert link.conn is None
    veh.send(att)
    assert comp.recv() is None  # closed


def test_a_signed_link_on_a_transport_signs_what_it_sends():
    comp, veh = memory_pair()
    key = bytes(range(32))
    link = Link(LinkConfig(connect="unused", source_system=255, source_component=191, target_system=1,
                           target_component=1, signing_key=key, signing_link_id=3), _Handler(), transport=comp)
    link.open()
    att, _ = _vehicle_frames()
    veh.send(att)  # unsigned, signing required: refused
    link.poll(1.0)
    assert link.counters.signing_refused["unsigned"] == 1 and link.counters.accepted == 0
    veh.recv()  # the link's HEARTBEAT
    link.send_setpoint(10, 0.0, 0.0, 0.0, 0.5)
    data, _ = veh.recv()
    assert data[2] & 1 and data[-13] == 3  # the signed flag, the link id
    link.close()


def test_the_in_process_mode_refuses_what_it_cannot_fly(tmp_path):
    sc = load_scenario(SCENARIO)
    import yaml

    land = yaml.safe_load((ROOT / "config" / "companion.yaml").read_text())
    land["session"]["end_action"] = "land"  # the autopilot lands without our stream: the vehicle must pace on
    (tmp_path / "land.yaml").write_text(yaml.safe_dump(land))
    for kw in ({"realtime": True}, {"relay_args": ["--loss", "0.1"]}, {"restart_at_s": 1.0}, {"transport": "tcp"},
               {"companion_config": tmp_path / "land.yaml"}):
        with pytest.raises(DemoError, match="in-process mode"):
            run_inprocess(DemoOptions(scenario_path=SCENARIO, out_dir=tmp_path, **kw), sc)


@pytest.mark.xdist_group("lockstep_a")  # shares tests/conftest.py's lockstep_a flights (one worker)
@pytest.mark.integration
@pytest.mark.timeout(600)
def test_an_in_process_flight_has_the_two_process_flight_s_ground_truth(lockstep_a):
    """Every truth row of the mission, bit for bit, against the two-process lockstep flight (`companion demo`'s
    two processes on UDP, started by forking as the campaign's fork mode does: tests/test_spawn.py shows that
    flight is the exec'd one) for the same seed; both flown once per session (tests/conftest.py,
    LockstepFlights: seed 3, lockstep timeout 10 s). Left out, as in tests/test_spawn.py and issue 19's
    repeatability test: time_boot_ms (it counts the wall-clock start-up before the first setpoint) and the
    rows after the mission (they end when the vehicle is stopped, at a wall-clock time). The in-process
    vehicle paces its start-up at PRE_STREAM_SPEEDUP times real time, the two-process one in real time: the
    mission must not depend on it."""
    sc = load_scenario(SCENARIO)
    (two_dir, two), (one_dir, one) = lockstep_a.fork(), lockstep_a.inproc()
    for res in (two, one):
        assert res.companion_exit == 0 and res.vehicle_exit == 0
        assert res.summary["vehicle"]["lockstep_timeouts"] == 0
        assert res.summary["clearance_source"] == "truth"
    assert one.summary["engine"] == "inproc"
    dg = one.summary["inproc_datagrams"]
    assert dg["companion_sent"] > 3000 and dg["vehicle_sent"] > 3000  # every period went through the pair
    a, b = truth_mission_rows(two_dir, sc.duration_s), truth_mission_rows(one_dir, sc.duration_s)
    assert list(a) == list(b) and len(a["t_s"]) == int(round(sc.duration_s * 1000)) + 1
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # and the summaries built from them agree
    for k in ("min_clearance_m", "collided", "final_error_m", "max_error_m"):
        assert one.summary[k] == two.summary[k], k
    assert one.summary["steps"] == two.summary["steps"]



@pytest.mark.integration
@pytest.mark.timeout(600)
def test_a_companion_stall_at_its_first_setpoint_does_not_change_the_lockstep_flight(tmp_path, monkeypatch):
    """A lockstep run is a function of its seed alone, however the companion is scheduled (session 5's campaign:
    12 of 500 in-process runs aborted under load, and some clearances moved in the 5th digit). The stall is
    injected: the companion's thread sleeps 0.5 s (wall) just before its first setpoint, while the vehicle is still
    paced by the wall clock (PRE_STREAM_SPEEDUP), so the vehicle runs about 5 s of vehicle time ahead and the first
    setpoint (and its TIMESYNC) answers a stale period. Both flights must restart the held estimate, and the
    mission's truth must be the unstalled flight's, row for row.

    TIMESYNC requests go out at 0.1 Hz here (latency_compensation.timesync_rate_hz, its lower bound): a sparse
    wall-clock schedule is what a fast lockstep start-up sees (the in-process vehicle runs 10-30 times real time,
    so 5 Hz of wall time is one request every 2-6 s of vehicle time, against a restart window of about 3 s).
    Before the fix the restart hung on such a request: after this stall none came in-period before the window
    closed, the run flew without the restart (another held estimate, and a round trip measured while the vehicle
    was paced left in the dead-time window: up to 0.1 s of compensation that lockstep does not have)."""
    import yaml

    from companion.runtime.flight import FlightRunner

    scen = yaml.safe_load(SCENARIO.read_text())
    scen["duration_s"] = 1.0
    path = tmp_path / "a_short.yaml"
    path.write_text(yaml.safe_dump(scen))
    sc = load_scenario(path)
    comp = yaml.safe_load((ROOT / "config" / "companion.yaml").read_text())
    comp["latency_compensation"]["timesync_rate_hz"] = 0.1
    comp_path = tmp_path / "companion.yaml"
    comp_path.write_text(yaml.safe_dump(comp))
    answer = FlightRunner._answer
    runners, stall_s = [], [0.0]

    def observed(self, sample, *args, **kwargs):
        if self.first_setpoint_ms is None and self not in runners:
            runners.append(self)
            time.sleep(stall_s[0])
        return answer(self, sample, *args, **kwargs)

    monkeypatch.setattr(FlightRunner, "_answer", observed)

    def fly(out, stall):
        stall_s[0] = stall
        return run_inprocess(DemoOptions(scenario_path=path, out_dir=out, seed=2, plots=False,
                                         companion_config=comp_path), sc)

    plain, late = fly(tmp_path / "plain", 0.0), fly(tmp_path / "stalled", 0.5)
    assert len(runners) == 2  # one companion each, the second stalled once
    for res, runner in zip((plain, late), runners):
        assert res.companion_exit == 0 and res.summary["vehicle"]["lockstep_timeouts"] == 0
        assert runner.held_restart_ms is not None, "flew without the held restart"
        assert runner.held_restart_ms > runner.first_setpoint_ms
    a, b = truth_mission_rows(tmp_path / "plain", sc.duration_s), truth_mission_rows(tmp_path / "stalled", sc.duration_s)
    assert list(a) == list(b) and len(a["t_s"]) == int(round(sc.duration_s * 1000)) + 1
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)

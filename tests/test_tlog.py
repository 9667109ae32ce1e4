"""The .tlog each program writes of its MAVLink link (companion/mavlink/tlog.py, sim_vehicle/tlog.py).

Format (pymavlink's mavlogfile, mavlogdump.py): records of an 8-byte big-endian UNIX time in microseconds followed
by one raw MAVLink frame. Checked by reading the files back with pymavlink and with mavlogdump.py, and, after a
lockstep demo, by matching the message counts of both files with the companion's and the vehicle's own counters.
"""

from __future__ import annotations

import collections
import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav2

import companion.mavlink.tlog as ctlog
import sim_vehicle.tlog as vtlog

ROOT = Path(__file__).resolve().parents[1]
COMPANION = (1, 191)
VEHICLE = (1, 1)


def _frames(n: int, sysid: int = 1, compid: int = 1) -> list[bytes]:
    m = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    out = []
    for i in range(n):
        msg = m.attitude_encode(1000 + i, 0.1 * i, -0.2, 0.3, 0.0, 0.0, 0.0)
        out.append(bytes(msg.pack(m)))
    out.append(bytes(m.heartbeat_encode(2, 12, 0, 0, 4).pack(m)))
    return out


def read_tlog(path: Path) -> list:
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    msgs = []
    while True:
        msg = conn.recv_msg()
        if msg is None:
            break
        msgs.append(msg)
    conn.close()
    return msgs


def attitude_times(path: Path) -> list[int]:
    return [m.time_boot_ms for m in read_tlog(path) if m.get_type() == "ATTITUDE"]


def counts(path: Path) -> collections.Counter:
    return collections.Counter((m.get_srcSystem(), m.get_srcComponent(), m.get_type()) for m in read_tlog(path)
                               if m.get_type() != "BAD_DATA")


@pytest.mark.parametrize("mod", [ctlog, vtlog], ids=["companion", "sim_vehicle"])
def test_split_frames_cuts_a_datagram_at_frame_boundaries(mod):
    frames = _frames(3)
    assert mod.split_frames(frames[0]) == [frames[0]]
    assert mod.split_frames(b"".join(frames)) == frames
    # junk after two frames: one last piece, never dropped
    assert mod.split_frames(frames[0] + frames[1] + b"\x00junk") == [frames[0], frames[1], b"\x00junk"]
    # a frame cut short: the piece that is there
    assert mod.split_frames(frames[0][:-3]) == [frames[0][:-3]]
    assert mod.split_frames(b"") == []


@pytest.mark.parametrize("mod", [ctlog, vtlog], ids=["companion", "sim_vehicle"])
def test_writer_records_are_big_endian_microseconds_then_the_frame_and_pymavlink_reads_them(mod, tmp_path):
    frames = _frames(4)
    path = tmp_path / "x.tlog"
    w = mod.TlogWriter(path)
    t0_ns = 1_765_000_000_123_456_789
    w.write(b"".join(frames[:3]), t0_ns)  # one datagram of three frames: three records of one time
    w.write(frames[3], t0_ns + 2_000_000)
    w.write(frames[4], t0_ns + 4_000_000)
    assert w.records == 5
    w.close()
    raw = path.read_bytes()
    (t_us,) = struct.unpack(">Q", raw[:8])
    assert t_us == (t0_ns // 1000) & ~3  # the two low bits are pymavlink's link number: 0
    assert raw[8:8 + len(frames[0])] == frames[0]
    assert len(raw) == sum(len(f) for f in frames) + 8 * len(frames)
    msgs = read_tlog(path)
    assert [m.get_type() for m in msgs] == ["ATTITUDE"] * 4 + ["HEARTBEAT"]
    assert [m.time_boot_ms for m in msgs[:4]] == [1000, 1001, 1002, 1003]
    assert msgs[0]._timestamp == pytest.approx(t_us * 1e-6)
    assert msgs[3]._timestamp - msgs[0]._timestamp == pytest.approx(2e-3, abs=1e-5)
    w.write(frames[0])  # after close: nothing, no error
    assert path.read_bytes() == raw


def _mavlogdump() -> list[str]:
    exe = shutil.which("mavlogdump.py") or str(Path(sys.executable).parent / "mavlogdump.py")
    if not Path(exe).is_file():
        pytest.skip("mavlogdump.py (installed with pymavlink) not found")
    return [sys.executable, exe]


@pytest.mark.integration
@pytest.mark.timeout(400)
@pytest.mark.parametrize("transport", [
    pytest.param("udp", marks=pytest.mark.xdist_group("lockstep_a")),  # one worker with lockstep_a's other users
    pytest.param("tcp", marks=pytest.mark.xdist_group("ardupilot_readme")),  # the same for ardupilot_readme
])
def test_lockstep_demo_writes_both_tlogs_whose_counts_match_the_flight(request, transport):
    """udp: PX4's onboard link (datagrams, logged as they arrived); tcp: ArduPilot's tcpin (a byte stream, logged
    frame by frame as decoded). Both read a session flight (tests/conftest.py; issue 18: flown once for the tests
    that assert on it), each a lockstep ``companion demo`` command of scenario (a) with the tlogs on by default:
    udp, ``lockstep_a.cli(1)`` (also one of test_defects_19's repeatability pair; its seed and 10 s lockstep
    timeout change nothing checked here); tcp, ``ardupilot_readme`` (the README's ArduPilot command, ``--tcp``
    with ArduPilot's personality, which tests/test_ardupilot_demo.py checks; this test flew ``--tcp`` with the
    default personality before, the same transport and logging)."""
    if transport == "udp":
        out, res = request.getfixturevalue("lockstep_a").cli(1)
        assert res.returncode == 0, res.stderr[-3000:]
    else:
        tmp, res = request.getfixturevalue("ardupilot_readme")
        out = tmp / "run"
        assert res.returncode == 0, res.stderr[-3000:]
    comp = json.loads((out / "companion" / "summary.json").read_text())
    truth = json.loads((out / "vehicle" / "truth_summary.json").read_text())
    for f in ("companion/console.log", "vehicle/console.log"):
        assert b"mission start" in (out / f).read_bytes(), f
    c, v = counts(out / "companion" / "companion.tlog"), counts(out / "vehicle" / "vehicle.tlog")

    # what the companion sent: every frame is in its own tlog, as sent, and in the vehicle's, as received
    sent = {k: n for k, n in c.items() if k[:2] == COMPANION}
    assert sum(sent.values()) == comp["link"]["sent"]
    assert sent[(*COMPANION, "SET_ATTITUDE_TARGET")] == comp["setpoints_sent"] == truth["accepted_setpoints"]
    assert comp["setpoints_sent"] >= comp["steps"] > 2500  # 12 s at 250 Hz, plus the stream before and after
    assert {k: n for k, n in v.items() if k[:2] == COMPANION} == sent  # loopback, lockstep: nothing lost

    # what the vehicle sent: the companion received all of it up to its end (it closes first); every frame it
    # read is in its tlog, the ones it skipped unread (stale) too
    got = {k: n for k, n in c.items() if k[:2] == VEHICLE}
    for k, n in got.items():
        assert 0 < n <= v[k], k
    assert sum(got.values()) >= comp["link"]["received"]  # UDP: stale datagrams are logged, not decoded
    if transport == "tcp":
        assert sum(got.values()) == comp["link"]["received"]
    assert got[(*VEHICLE, "ATTITUDE")] >= comp["steps"]  # every step answers one ATTITUDE
    # the same samples in the same order, none lost: the companion's are one unbroken run of the vehicle's (what the
    # vehicle sent before the companion's port was open, and after it closed, is only in the vehicle's)
    att_c, att_v = attitude_times(out / "companion" / "companion.tlog"), attitude_times(out / "vehicle" / "vehicle.tlog")
    first = att_v.index(att_c[0])
    assert att_c == att_v[first:first + len(att_c)]

    # mavlogdump.py (pymavlink's tool) reads both
    for path in (out / "companion" / "companion.tlog", out / "vehicle" / "vehicle.tlog"):
        r = subprocess.run([*_mavlogdump(), "--types", "SET_ATTITUDE_TARGET", str(path)], capture_output=True,
                           timeout=300)
        assert r.returncode == 0, r.stderr.decode(errors="replace")[-2000:]
        lines = [ln for ln in r.stdout.decode().splitlines() if "SET_ATTITUDE_TARGET" in ln]
        assert len(lines) == comp["setpoints_sent"], path


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_no_tlog_writes_none(tmp_path, process_groups):
    # scenario (a) cut to 3 s of mission: whether a .tlog is written does not depend on the flight's length
    scen = tmp_path / "a_3s.yaml"
    scen.write_text((ROOT / "config" / "scenarios" / "a.yaml").read_text().replace("duration_s: 12.0", "duration_s: 3.0"))
    assert "duration_s: 3.0" in scen.read_text()
    out = tmp_path / "demo"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), MPLBACKEND="Agg")
    proc = process_groups.start([sys.executable, "-m", "companion", "demo", "--no-tlog", "--scenario", str(scen),
                                 "--out", str(out)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                cwd=tmp_path)
    _, stderr = proc.communicate(timeout=280)
    assert proc.returncode == 0, stderr.decode(errors="replace")[-3000:]
    assert (out / "companion" / "summary.json").is_file() and (out / "vehicle" / "truth.csv").is_file()
    assert not list(out.rglob("*.tlog"))
    assert (out / "companion" / "console.log").is_file() and (out / "vehicle" / "console.log").is_file()


def test_the_two_tlog_writers_are_one_file():
    # sim_vehicle never imports companion (nor the product sim_vehicle), so the writer exists twice; they must
    # not drift apart
    root = Path(__file__).resolve().parents[1]
    a = (root / "companion" / "mavlink" / "tlog.py").read_bytes()
    b = (root / "sim_vehicle" / "tlog.py").read_bytes()
    assert a == b, "copy companion/mavlink/tlog.py over sim_vehicle/tlog.py"

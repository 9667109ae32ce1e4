"""ArduPilot's EKF_STATUS_REPORT into the measurement-robust margin (companion/estimation/margin.py): what the
figures are (square roots of EKF3's innovation test ratios), their mapping to metres, the frame decoder and
the link's dispatch. Golden values are worked by hand in the comments."""

from __future__ import annotations

import math
import os
import socket

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as apm  # noqa: E402  (the encoder only: the companion decodes)

from companion.estimation.margin import AccuracyMargin, ArduPilotInnovationScale, MarginConfig  # noqa: E402
from companion.mavlink.link import Link, LinkConfig, decode_ekf_status_report  # noqa: E402


def _frame(flags=831, vel=0.01, h=0.06, v=0.017, compass=0.02, terrain=0.0, airspeed=0.0, sysid=1, compid=1):
    enc = apm.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return bytes(apm.MAVLink_ekf_status_report_message(flags, vel, h, v, compass, terrain, airspeed).pack(enc))


def test_mapping_golden_values_with_ardupilot_defaults():
    sc = ArduPilotInnovationScale()  # EK3_POS_I_GATE 500, EK3_POSNE_M_NSE 0.5, EK3_HGT_I_GATE 500, EK3_ALT_M_NSE 2
    # horizontal: r G sqrt(2) noise = 0.2 * 5 * 1.41421 * 0.5 = 0.70711 m
    assert sc.horizontal_m(0.2) == pytest.approx(0.7071068, rel=1e-6)
    # vertical: r G noise = 0.1 * 5 * 2.0 = 1.0 m
    assert sc.vertical_m(0.1) == pytest.approx(1.0, rel=1e-12)
    assert sc.horizontal_m(0.0) == 0.0 and sc.vertical_m(0.0) == 0.0


def test_mapping_follows_the_parameters_and_the_gate_floor_of_one_sigma():
    sc = ArduPilotInnovationScale(pos_gate_percent=300.0, pos_noise_m=1.0, hgt_gate_percent=50.0, hgt_noise_m=0.4)
    assert sc.horizontal_m(1.0) == pytest.approx(3.0 * math.sqrt(2.0))  # r = 1: the innovation is at the gate
    assert sc.vertical_m(1.0) == pytest.approx(0.4)  # a gate below 100 % counts as 1 sigma (max(0.01 g, 1))
    # linear in r (an innovation twice as large is twice the metres)
    assert sc.horizontal_m(0.5) == pytest.approx(0.5 * sc.horizontal_m(1.0))


def test_margin_from_ardupilot_figures_golden():
    sc = ArduPilotInnovationScale()
    m = AccuracyMargin(MarginConfig(sigma_factor=2.0, max_rate_m_s=100.0))
    assert m.report(sc.horizontal_m(0.2), sc.vertical_m(0.1))
    # k sqrt(h^2 + v^2) = 2 * sqrt(0.70711^2 + 1.0^2) = 2 * 1.224745 = 2.449490, capped at max_margin_m = 2.0
    assert m.target_m == pytest.approx(2.0)
    m2 = AccuracyMargin(MarginConfig(sigma_factor=1.0, max_rate_m_s=100.0))
    m2.report(sc.horizontal_m(0.2), sc.vertical_m(0.1))
    assert m2.target_m == pytest.approx(1.2247449, rel=1e-6)


def test_decoder_golden_and_refusals():
    got = decode_ekf_status_report(_frame())
    assert got is not None
    assert got[0] == pytest.approx(0.06, rel=1e-6) and got[1] == pytest.approx(0.017, rel=1e-6) and got[2] == 831
    # MAVLink 2 trims trailing zero bytes: every field zero but flags still decodes
    z = _frame(flags=5, vel=0.0, h=0.0, v=0.0, compass=0.0)
    assert z[1] < 26 and decode_ekf_status_report(z) == (0.0, 0.0, 5)
    bad = bytearray(_frame())
    bad[14] ^= 0x01  # a flipped payload bit: the CRC (with CRC_EXTRA 71) no longer matches
    assert decode_ekf_status_report(bytes(bad)) is None
    assert decode_ekf_status_report(_frame()[:-3]) is None  # cut short
    other = bytes(apm.MAVLink_ahrs_message(0, 0, 0, 0, 0, 0, 0).pack(apm.MAVLink(None, 1, 1)))
    assert decode_ekf_status_report(other) is None  # not an EKF_STATUS_REPORT


class _Rec:
    def __init__(self):
        self.ekf = []

    def on_heartbeat(self, hb, wall_s): ...
    def on_position(self, s, wall_s): ...
    def on_attitude(self, s, wall_s, arrival_ns): ...
    def on_obstacle(self, sysid, s, wall_s): ...
    def on_command_ack(self, command, result): ...
    def on_statustext(self, severity, text): ...

    def on_ekf_status_report(self, h, v, flags):
        self.ekf.append((h, v, flags))


def test_the_link_hands_the_vehicles_reports_to_a_handler_that_wants_them():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rec = _Rec()
    link = Link(LinkConfig(f"udpin:127.0.0.1:{port}", 1, 191, 1, 1), rec)
    link.open()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        peer.sendto(_frame(), ("127.0.0.1", port))
        peer.sendto(_frame(h=float("nan")), ("127.0.0.1", port))  # counted, dropped
        peer.sendto(_frame(h=-1.0), ("127.0.0.1", port))  # a ratio is never negative
        peer.sendto(_frame(h=9.0, sysid=7), ("127.0.0.1", port))  # not our vehicle
        bad = bytearray(_frame(h=5.0))
        bad[14] ^= 0x01
        peer.sendto(bytes(bad), ("127.0.0.1", port))  # CRC wrong
        for _ in range(20):
            link.poll(0.01)
        assert rec.ekf == [(pytest.approx(0.06, rel=1e-6), pytest.approx(0.017, rel=1e-6), 831)]
        assert link.counters.rejected_invalid == 3 and link.counters.rejected_source == 1
    finally:
        link.close()
        peer.close()

"""The SITL harness's motion-capture stand-in (tests/sitl/sitl_world.py, MocapStandIn): what PX4 is sent in the
external-vision configuration, checked against golden values without PX4."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "sitl"))
from sitl_world import MocapStandIn  # noqa: E402


class _Mav:
    def __init__(self):
        self.odometry, self.origin = [], []

    def odometry_send(self, *a):
        self.odometry.append(a)

    def set_gps_global_origin_send(self, *a):
        self.origin.append(a)


def _msg(lat, lon, alt_mm, vn=0, ve=0, vd=0):
    return SimpleNamespace(lat=lat, lon=lon, alt=alt_mm, vx=vn, vy=ve, vz=vd, time_usec=1, rollspeed=0.0,
                           pitchspeed=0.1, yawspeed=0.0, attitude_quaternion=(1.0, 0.0, 0.0, 0.0))


def test_truth_becomes_ned_odometry_from_the_first_sample():
    conn = SimpleNamespace(clients={("127.0.0.1", 18570)}, mav=_Mav())
    m = MocapStandIn(0.0, 1)
    m.on_truth(_msg(473977432, 85455942, 489399), conn, 1, 0.0)  # the origin: where it stood at boot
    m.on_truth(_msg(473977432 + 100, 85455942 + 200, 489399 + 3000, vn=120, ve=-30, vd=-50), conn, 1, 0.5)
    a = conn.mav.odometry[1]
    k = math.radians(1e-7) * 6371000.0
    assert a[3] == pytest.approx(100 * k)  # north: 1e-5 deg = 1.112 m
    assert a[4] == pytest.approx(200 * k * math.cos(math.radians(47.3977432)))  # east
    assert a[5] == pytest.approx(-3.0)  # 3 m up is z = -3 in NED
    assert a[7:10] == pytest.approx((1.2, -0.3, -0.5))  # cm/s -> m/s, NED
    assert a[1] == a[2] == 1 and a[-2] == 2  # MAV_FRAME_LOCAL_NED both; MAV_ESTIMATOR_TYPE_VISION (EKF2 reads it)
    assert a[13][0] == a[13][6] == a[13][11] == pytest.approx(1e-6)  # position variance floor (1 mm)
    # the origin once a second, altitude 0 (EKF2 would shift its local heights by a later origin's altitude)
    assert conn.mav.origin == [(1, 473977432, 85455942, 0, conn.mav.origin[0][4])]


def test_noise_has_the_configured_sigma_and_nothing_is_sent_before_px4_is_heard():
    quiet = SimpleNamespace(clients=set(), last_address=None, mav=_Mav())
    m = MocapStandIn(0.01, 7)
    m.on_truth(_msg(0, 0, 0), quiet, 1, 0.0)
    assert quiet.mav.odometry == [] and m.origin is None
    conn = SimpleNamespace(clients={("127.0.0.1", 18570)}, mav=_Mav())
    for i in range(4000):
        m.on_truth(_msg(0, 0, 0), conn, 1, 0.0)
    xs = [a[3] for a in conn.mav.odometry]
    mean = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / len(xs))
    assert abs(mean) < 0.001 and sd == pytest.approx(0.01, rel=0.05)

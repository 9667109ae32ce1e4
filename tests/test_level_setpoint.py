"""Issue 15: an ArduPilot abort levels the vehicle at once. ArduCopter's GUIDED keeps flying the last body-rate
setpoint until GUID_TIMEOUT (ArduCopter/mode_guided.cpp angle_control_run); seen on SITL: a companion that
stopped streaming mid-flip left the vehicle rotating into the ground. The level setpoint (body rates ignored,
a level quaternion at the plane's heading) is what ArduPilot flies instead (set_angle -> input_quaternion)."""

from __future__ import annotations

import math

import pytest

from test_link import _pump  # noqa: F401  (the shared helpers of the link tests)
from test_link import link_and_peer  # noqa: F401  pytest fixture


def test_level_setpoint_ignores_rates_and_carries_a_level_quaternion_at_the_heading(link_and_peer):
    link, peer, rec = link_and_peer
    peer.send(1, 1, lambda e: e.heartbeat_encode(2, 3, 1, 0, 3))
    _pump(link, 5)
    h = 0.5
    link.send_level_setpoint(4321, h, 0.39)
    with pytest.raises(ValueError):
        link.send_level_setpoint(4321, math.nan, 0.39)
    with pytest.raises(ValueError):
        link.send_level_setpoint(4321, 0.0, 1.2)
    sps = [m for m in peer.recv_all() if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert len(sps) == 1
    sp = sps[0]
    assert sp.type_mask == 7 and sp.time_boot_ms == 4321 and sp.thrust == pytest.approx(0.39)
    w, x, y, z = sp.q
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0, abs=1e-6)  # ArduPilot refuses non-unit q
    assert x == 0.0 and y == 0.0  # level: no roll, no pitch
    # yaw of the quaternion (ZYX): atan2(2(wz + xy), 1 - 2(y^2 + z^2)) is the heading, with its sign
    assert math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) == pytest.approx(h, abs=1e-6)

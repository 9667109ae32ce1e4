"""The thrust-dependent moment bound |M| <= arm · min(F, F_max − F) (companion/model/params.py), against SIH's
own rotor mixing, and in the loop's actuator envelope."""

from __future__ import annotations

import dataclasses
import random
import sys
from pathlib import Path

import pytest

from companion.config.controller import load_controller_config
from companion.model.params import MIN_MOMENT_FRACTION, ModelParams, thrust_limited_moment_nm

ROOT = Path(__file__).resolve().parents[1]
T_MAX, L_PITCH = 5.0, 0.2  # PX4 SIH: SIH_T_MAX per rotor, SIH_L_PITCH (config/airframes/px4_sih_quadx.yaml)


def test_golden_values():
    assert thrust_limited_moment_nm(0.2, 9.81, 20.0, 2.0) == pytest.approx(1.962)  # hover: arm F
    assert thrust_limited_moment_nm(0.2, 2.0, 20.0, 2.0) == pytest.approx(0.4)  # low thrust: little moment
    assert thrust_limited_moment_nm(0.2, 19.0, 20.0, 2.0) == pytest.approx(0.2)  # near full: little headroom
    assert thrust_limited_moment_nm(0.3, 10.0, 20.0, 2.0) == 2.0  # the box where the arm allows more
    assert thrust_limited_moment_nm(0.2, 0.0, 20.0, 2.0) == pytest.approx(MIN_MOMENT_FRACTION * 2.0)  # floor
    assert thrust_limited_moment_nm(0.2, -3.0, 20.0, 2.0) == thrust_limited_moment_nm(0.2, 0.0, 20.0, 2.0)
    assert thrust_limited_moment_nm(0.0, 2.0, 40.0, 20.0) == 20.0  # arm 0: the box alone (the paper's vehicle)


def test_sih_mixing_never_exceeds_the_bound_and_reaches_it():
    """SIH (src/modules/simulation/simulator_sih/sih.cpp): F = T_MAX Σu, M = L_PITCH T_MAX (u0 − u1 + u2 − u3),
    u in [0, 1]. Every mix lies inside the bound; the bound is reached with one pair saturated."""
    rng = random.Random(3)
    fmax = 4 * T_MAX
    for _ in range(20000):
        u = [rng.random() for _ in range(4)]
        f = T_MAX * sum(u)
        m = L_PITCH * T_MAX * (u[0] - u[1] + u[2] - u[3])
        assert abs(m) <= thrust_limited_moment_nm(L_PITCH, f, fmax, 100.0) * (1 + 1e-12)
    for a, b in ((1.0, 0.0), (0.3, 0.0), (1.0, 0.6)):  # pairs (u0 = u2 = a, u1 = u3 = b)
        f, m = 2 * T_MAX * (a + b), 2 * L_PITCH * T_MAX * (a - b)
        assert m == pytest.approx(thrust_limited_moment_nm(L_PITCH, f, fmax, 100.0))


def test_model_refuses_a_negative_arm():
    with pytest.raises(ValueError, match="moment_arm_m"):
        ModelParams(moment_arm_m=-0.1)


def test_an_airframe_can_carry_an_arm_and_the_shipped_files_carry_none(tmp_path):
    # SIH's 0.2 m is not shipped (docs/sitl-px4.md: with it 2 of 3 flights stalled at the disk)
    src = ROOT / "config" / "airframes" / "px4_sih_quadx.yaml"
    assert load_controller_config(ROOT / "config" / "controller.yaml", airframe=src).model.moment_arm_m == 0.0
    assert load_controller_config(ROOT / "config" / "controller.yaml").model.moment_arm_m == 0.0
    f = tmp_path / "sih_arm.yaml"
    f.write_text(src.read_text().replace("moment_arm_m: 0.0", "moment_arm_m: 0.2"))
    assert load_controller_config(ROOT / "config" / "controller.yaml", airframe=f).model.moment_arm_m == 0.2


def test_the_loop_gives_the_controller_the_bound_at_the_last_thrust(tmp_path):
    sys.path.insert(0, str(ROOT / "tests"))
    import test_fly_loop as fl

    r, link, sc, clock = fl._runner(tmp_path, "a_sitl")
    r.model = dataclasses.replace(r.model, moment_arm_m=0.2)
    seen = []
    orig = r.ctrl.set_envelope
    r.ctrl.set_envelope = lambda f, m: (seen.append((f, m)), orig(f, m))[1]
    T = fl._start(r, sc, clock)
    for k in range(5):
        fl._period(r, sc, T + 4 * k, clock=clock)
    f_full = r.actuator.thrust.force_n(1.0)
    assert seen[0][1] == pytest.approx(thrust_limited_moment_nm(0.2, r.model.hover_thrust_n, f_full,
                                                                r.model.max_moment_nm))
    for (f, m), sp in zip(seen[1:], link.setpoints[-5:-1]):  # each step: the bound at the previous setpoint
        assert m == pytest.approx(thrust_limited_moment_nm(0.2, r.actuator.thrust.force_n(sp[4]), f_full,
                                                           r.model.max_moment_nm))

"""Finding 5 of docs/sitl-px4.md (a tumble at the moment limit on PX4 SIH): thrust kept for moment authority at
the position level (``min_thrust_share``), the rate-loop inverse's rate step bound with its moment envelope
(``rate_loop.max_rate_step_rad_s``), PX4's own dead time added to the measured round trip
(``latency_compensation.autopilot_delay_s``), and a closed loop on SIH's model that tumbles without the floor."""

from __future__ import annotations

import collections
import dataclasses
import math
import random
import sys
from pathlib import Path

import pytest

from companion.config.companion import load_companion_config
from companion.config.controller import load_controller_config
from companion.control.controller import SequentialController
from companion.control.position import solve_position_qp, thrust_command
from companion.control.reference import RefSample
from companion.control.settings import PositionGains
from companion.estimation.delay import RoundTripEstimator
from companion.model.params import ModelParams
from companion.runtime.setpoint import RateLoopInverse

ROOT = Path(__file__).resolve().parents[1]
SIH = ModelParams(mass_kg=1.0, inertia_kg_m2=0.025, max_thrust_n=20.0, max_moment_nm=2.0)


def _hover_ref(x=0.0, y=0.0):
    return RefSample((x, y), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))


# --- the thrust floor ---------------------------------------------------------------------------------------

def test_floor_golden_values():
    # T = (0, m g) (hover, θ_c = 0); the vehicle pitched by e: T·q = m g cos e
    g = PositionGains(min_thrust_share=0.5)
    mg = SIH.mass_kg * SIH.gravity_m_s2
    for e, want in ((0.0, mg), (0.5, mg * math.cos(0.5)), (math.radians(59.0), mg * math.cos(math.radians(59.0))),
                    (math.radians(61.0), 0.5 * mg), (1.7, 0.5 * mg), (-1.7, 0.5 * mg), (math.pi, 0.5 * mg)):
        res = solve_position_qp(0.0, 0.0, 0.0, 0.0, math.sin(e), math.cos(e), _hover_ref(), g, SIH)
        assert res.thrust_cmd_n == pytest.approx(want, rel=1e-12), e
    # the paper's law (share 0): max(T·q, 0)
    g0 = PositionGains()
    assert solve_position_qp(0, 0, 0, 0, math.sin(1.7), math.cos(1.7), _hover_ref(), g0, SIH).thrust_cmd_n == 0.0
    e = 1.2
    assert solve_position_qp(0, 0, 0, 0, math.sin(e), math.cos(e), _hover_ref(), g0, SIH).thrust_cmd_n == \
        pytest.approx(mg * math.cos(e))


def test_floor_binds_only_beyond_acos_share_and_matches_thrust_command():
    rng = random.Random(5)
    for _ in range(2000):
        share = rng.choice((0.0, 0.3, 0.5, 0.8))
        g = PositionGains(min_thrust_share=share)
        th = rng.uniform(-math.pi, math.pi)
        px, py, vx, vy = (rng.uniform(-3, 3) for _ in range(4))
        res = solve_position_qp(px, py, vx, vy, math.sin(th), math.cos(th), _hover_ref(), g, SIH)
        tx, ty = res.thrust_vec_n
        mag = math.hypot(tx, ty)
        along = tx * math.sin(th) + ty * math.cos(th)
        assert res.thrust_cmd_n == pytest.approx(max(along, share * mag, 0.0), abs=1e-12)
        if along >= share * mag:  # within acos(share) of θ_c: the paper's F_c, bit for bit
            assert res.thrust_cmd_n == max(along, 0.0)
        # the barrier filter's thrust_command gives the same F_c for the same force
        _, f_c, _, _ = thrust_command(res.force_n[0], res.force_n[1], math.sin(th), math.cos(th), g, SIH)
        assert f_c == res.thrust_cmd_n


# --- the rate step bound --------------------------------------------------------------------------------------

def test_rate_step_bound_golden_values():
    inv = RateLoopInverse(0.025, 0.1, 0.01, 2.0, 3.84)
    gain = 0.01 / (0.025 * (1.0 - math.exp(-0.1)))  # dq_sp/dM in the linear region, 4.20 rad/s per N m
    assert inv.gain_rad_s_per_nm == pytest.approx(4.2033328, rel=1e-7)
    assert inv.moment_envelope_nm == pytest.approx(0.025 * 3.84 * (1.0 - math.exp(-0.1)) / 0.01, rel=1e-12)
    assert inv.moment_envelope_nm == pytest.approx(0.9135608, rel=1e-6)
    assert inv.pitch_rate_setpoint(1.0, 2.0) == 1.0 + 3.84  # M_max asked: the bounded step, its sign kept
    assert inv.pitch_rate_setpoint(1.0, -2.0) == 1.0 - 3.84
    assert inv.pitch_rate_setpoint(-0.5, 0.05) == pytest.approx(-0.5 + 0.05 * gain, rel=1e-12)  # inside: unchanged
    # unbounded: the envelope is M_max and the setpoints are the lag model's
    free = RateLoopInverse(0.025, 0.1, 0.01, 2.0)
    assert free.moment_envelope_nm == 2.0
    assert free.pitch_rate_setpoint(1.0, 2.0) > 1.0 + 8.0  # τ M_max / J = 8 rad/s, plus the clipped stretch
    with pytest.raises(ValueError, match="max_rate_step_rad_s"):
        RateLoopInverse(0.025, 0.1, 0.01, 2.0, 0.0)


@pytest.mark.parametrize("step", [0.5, 3.84, 20.0])
def test_inside_the_envelope_the_vehicle_gets_the_moment_asked(step):
    """For |M| up to the envelope the bounded inverse is exact (mean moment = M); beyond it the step is the bound
    and the mean moment the envelope with M's sign. A sign error in the bound breaks either."""
    rng = random.Random(11)
    for k in (1, 2, 4):
        inv = RateLoopInverse(0.025, 0.1, 0.01 * k, 2.0, step)
        env = inv.moment_envelope_nm
        assert 0.0 < env <= 2.0
        for _ in range(500):
            q0 = rng.uniform(-6.0, 6.0)
            m = rng.uniform(-1.0, 1.0) * env
            q_sp = inv.pitch_rate_setpoint(q0, m)
            assert abs(q_sp - q0) <= step * (1 + 1e-12)
            assert inv.mean_moment_nm(q0, q_sp) == pytest.approx(m, abs=1e-9)
            big = math.copysign(rng.uniform(env * 1.01 + 1e-9, 5.0), m)
            q_big = inv.pitch_rate_setpoint(q0, big)
            assert abs(q_big - q0) <= step * (1 + 1e-12)
            assert inv.mean_moment_nm(q0, q_big) == pytest.approx(math.copysign(env, big), rel=1e-9)


def test_the_loop_gives_the_controller_the_step_bounds_envelope(tmp_path):
    """companion fly: with rate_loop.max_rate_step_rad_s set, every step's M_max is the inverse's envelope for the
    hold time, and no setpoint steps the pitch rate by more than the bound."""
    sys.path.insert(0, str(ROOT / "tests"))
    import test_fly_loop as fl

    r, link, sc, clock = fl._runner(tmp_path, "a")
    cfg = load_companion_config(ROOT / "config" / "companion.yaml", sets=["rate_loop.max_rate_step_rad_s=1.0"])
    assert cfg.max_rate_step_rad_s == 1.0
    ccfg = load_controller_config(ROOT / "config" / "controller.yaml")
    from companion.runtime.flight import FlightRunner

    r = FlightRunner(sc, cfg, r.ctrl, ccfg.model, tmp_path / "b", wall_clock=clock)
    r.link = link
    r.session.link = link
    r.on_heartbeat(fl.HOLD, clock())
    seen = []
    orig = r.ctrl.set_envelope
    r.ctrl.set_envelope = lambda f, m: (seen.append(m), orig(f, m))[1]
    T = fl._start(r, sc, clock)
    n0 = len(link.setpoints)
    for k in range(20):
        fl._period(r, sc, T + 4 * k, clock=clock)
    env1 = RateLoopInverse(ccfg.model.inertia_kg_m2, cfg.tau_s, cfg.period_s, ccfg.model.max_moment_nm,
                           1.0).moment_envelope_nm
    assert env1 == pytest.approx(0.25 * 1.0 * (1 - math.exp(-0.2)) / 0.004)  # 11.33 N m < the model's 20
    assert seen and all(m == pytest.approx(env1) for m in seen)
    # scenario (a) starts on its side: the CLF asks for far more than the bound gives, so it binds
    # (the state fed has q = 0; the EKF's estimate of it is within 0.01 rad/s of that here)
    steps = [sp[2] for sp in link.setpoints[n0:]]
    assert steps and 0.99 <= max(abs(s) for s in steps) <= 1.01


def test_shipped_files_leave_the_bundled_vehicle_unbounded_and_px4_with_its_floor_and_delay():
    base = load_companion_config(ROOT / "config" / "companion.yaml")
    assert base.max_rate_step_rad_s is None and base.min_thrust_share == 0.0
    assert base.latency.autopilot_delay_s == 0.0 and base.hover_estimator.drag_n_per_m_s == 0.0
    px4 = load_companion_config(ROOT / "config" / "companion_px4.yaml")
    assert px4.min_thrust_share == 0.5
    assert px4.latency.autopilot_delay_s == 0.03
    assert px4.hover_estimator.drag_n_per_m_s == 1.0  # SIH_KDV


# --- PX4's dead time ---------------------------------------------------------------------------------------------

def test_autopilot_delay_adds_to_the_round_trip():
    rt = RoundTripEstimator(0.01, 0.1, 3, autopilot_delay_s=0.03)
    assert rt.periods == 3  # no TIMESYNC answer yet: the autopilot's own 30 ms
    rt.add(0.011)
    assert rt.periods == 4  # 11 ms + 30 ms = 4.1 periods
    rt.add(0.2)
    rt.add(0.2)
    assert rt.periods == 10  # capped at max_delay_s
    assert RoundTripEstimator(0.01, 0.1, 3).periods == 0
    with pytest.raises(ValueError):
        RoundTripEstimator(0.01, 0.1, 3, autopilot_delay_s=-0.01)


# --- a closed loop on SIH's model ------------------------------------------------------------------------------

def _fly_sih(share: float, th0: float, thd0: float, *, dead_s: float = 0.032, predict: bool = True,
             duration_s: float = 3.0, max_rate_step_rad_s: float = math.inf) -> tuple[float, float]:
    """(lowest height, final |θ|): the controller at 100 Hz, the rate-loop inverse (τ 0.1 s), and a plant with SIH's
    physics (m 1 kg, J 0.025 kg m², 20 N, its mixer's |M| ≤ 0.2 m · min(F, 20 N − F), 50 ms motor lag) behind a
    PX4-like rate loop (dead time, then M = (J / 0.05 s)(q_sp − q) clipped). ``predict``: the controller acts on
    the state the dead time ahead, carried with the inputs in flight (latency_compensation). Starts at height 3 m,
    the goal 3 m to the side (θ_c ≈ +0.5 rad). docs/sitl-px4.md (session 5) tabulates it.
    ``python3 tests/test_authority.py`` prints that table."""
    ccfg = load_controller_config(ROOT / "config" / "controller.yaml",
                                  airframe=ROOT / "config" / "airframes" / "px4_sih_quadx.yaml")
    ccfg = dataclasses.replace(ccfg, position=dataclasses.replace(ccfg.position, min_thrust_share=share))
    m = ccfg.model
    ctrl = SequentialController(m, ccfg, [], True)
    dt, sub = 0.01, 10
    h = dt / sub
    inv = RateLoopInverse(m.inertia_kg_m2, 0.1, dt, m.max_moment_nm, max_rate_step_rad_s)
    ctrl.set_envelope(m.max_thrust_n, inv.moment_envelope_nm)
    J = m.inertia_kg_m2
    x, y, th, vx, vy, thd = 0.0, 3.0, th0, 0.0, 0.0, thd0
    f_app = m.hover_thrust_n
    ref = _hover_ref(3.0, 3.0)
    n_pred = int(round(dead_s / dt)) if predict else 0
    in_flight: collections.deque = collections.deque([(-thd0, m.hover_thrust_n)] * n_pred, maxlen=max(n_pred, 1))
    delayed: collections.deque = collections.deque([-thd0] * (int(round(dead_s / h)) + 1))
    y_min = y
    for k in range(int(duration_s / dt)):
        px, py, pth, pvx, pvy, pthd = x, y, th, vx, vy, thd
        for q_sp_k, f_k in (in_flight if n_pred else ()):
            mm = inv.mean_moment_nm(-pthd, q_sp_k)
            px, py = px + pvx * dt, py + pvy * dt
            pvx, pvy = pvx + f_k * math.sin(pth) * dt, pvy + (f_k * math.cos(pth) - m.gravity_m_s2) * dt
            pth, pthd = pth + pthd * dt - 0.5 * mm / J * dt * dt, pthd - mm / J * dt
        res = ctrl.step(k * dt, (px, py, pth, pvx, pvy, pthd), ref, [])
        q_sp = inv.pitch_rate_setpoint(-pthd, res.moment_nm)
        if n_pred:
            in_flight.append((q_sp, res.thrust_n))
        for _ in range(sub):
            delayed.append(q_sp)
            q_d = delayed.popleft()
            f_app += h / 0.05 * (res.thrust_n - f_app)
            bound = min(2.0, 0.2 * min(max(f_app, 0.0), m.max_thrust_n - f_app))
            mom = max(-bound, min(bound, J / 0.05 * (q_d + thd)))
            x, y, th = x + vx * h, y + vy * h, th + thd * h
            vx += f_app * math.sin(th) / m.mass_kg * h
            vy += (f_app * math.cos(th) / m.mass_kg - m.gravity_m_s2) * h
            thd += -mom / J * h
        y_min = min(y_min, y)
    return y_min, abs(th)


@pytest.mark.parametrize("th0, thd0", [(-0.9, -4.0), (-0.5, -6.0)])  # finding 5: pitched the wrong way, turning
def test_sih_closed_loop_tumbles_without_the_floor_and_recovers_with_it(th0, thd0):
    y_min, th_end = _fly_sih(0.0, th0, thd0)
    assert y_min < -5.0 and th_end > 1.5  # the paper's F_c = max(T·q, 0): zero thrust, no moment, it falls
    y_min, th_end = _fly_sih(0.5, th0, thd0)
    assert y_min > 1.0 and th_end < 0.3  # the thrust kept turns it back; it holds height above 1 m


def test_sih_closed_loop_at_60_ms_needs_the_dead_time_modelled():
    """With the floor, 60 ms of dead time the controller does not know of still tumbles the vehicle from finding
    5's state; acting on the state predicted across it (latency_compensation.autopilot_delay_s) recovers."""
    y_min, _ = _fly_sih(0.5, -0.9, -4.0, dead_s=0.06, predict=False)
    assert y_min < 0.0
    y_min, th_end = _fly_sih(0.5, -0.9, -4.0, dead_s=0.06, predict=True)
    assert y_min > 1.0 and th_end < 0.3


if __name__ == "__main__":  # the table of docs/sitl-px4.md, session 5: lowest height (m) from 3 m
    starts = ((0.2, 3.2), (0.0, 6.0), (-0.5, -6.0), (-0.9, -4.0))
    print("| dead time | dead time modelled | start (theta rad, theta rate rad/s) | F_c = max(T.q, 0) | + step bound 3.84 rad/s "
          "| floor 0.5 | floor 0.5 + step bound |")
    print("|---|---|---|---|---|---|---|")
    for dead in (0.032, 0.06, 0.09):
        for pred in (False, True):
            for th0, thd0 in starts:
                cells = [_fly_sih(sh, th0, thd0, dead_s=dead, predict=pred, max_rate_step_rad_s=st)[0]
                         for sh in (0.0, 0.5) for st in (math.inf, 3.84)]
                print(f"| {dead * 1000:.0f} ms | {'yes' if pred else 'no'} | {th0:+.1f}, {thd0:+.1f} | "
                      + " | ".join(f"{c:.2f}" for c in cells) + " |")

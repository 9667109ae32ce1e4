"""The bundled vehicle's opt-in period trace (SIM_VEHICLE_PERIOD_TRACE, sim_vehicle/periodtrace.py): a long
period is recorded with the phase that took the time; file writes are timed apart; off by default and in
lockstep."""

import json
import time

import pytest

from sim_vehicle import periodtrace
from sim_vehicle.clock import TimeMode
from sim_vehicle.config import VehicleConfig, load_scenario_world
from sim_vehicle.periodtrace import PeriodTrace, TimedWrites
from sim_vehicle.server import VehicleServer
from sim_vehicle.testing import free_udp_port


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _period(tr, clk, phases):
    """One period: period_start, then each (phase, seconds) in order."""
    tr.period_start()
    for name, dt in phases:
        clk.t += dt
        tr.mark(name)


def test_a_long_period_is_recorded_with_the_phase_that_took_the_time():
    clk = FakeClock()
    tr = PeriodTrace(threshold_s=0.020, clock=clk)
    _period(tr, clk, [("emit", 0.0001), ("select", 0.0035), ("integrate", 0.0002)])  # 3.8 ms: not recorded
    _period(tr, clk, [("emit", 0.0001), ("select", 0.0300), ("inbound", 0.0004), ("integrate", 0.0002)])
    _period(tr, clk, [("emit", 0.0001), ("select", 0.0035), ("integrate", 0.0002)])
    tr.period_start()  # closes the third
    s = tr.summary()
    assert s["periods"] == 3 and s["long_periods"] == 1
    (rec,) = s["records"]
    assert rec["period_ms"] == pytest.approx(30.7, abs=1e-6)
    assert rec["select_ms"] == pytest.approx(30.0, abs=1e-6)
    assert rec["emit_ms"] == pytest.approx(0.1, abs=1e-6)
    assert rec["inbound_ms"] == pytest.approx(0.4, abs=1e-6)
    assert rec["integrate_ms"] == pytest.approx(0.2, abs=1e-6)
    # the phases add up to the period (nothing is counted twice or lost)
    assert sum(rec[p + "_ms"] for p in periodtrace.PHASES) == pytest.approx(rec["period_ms"], abs=1e-6)
    assert s["max_period_ms"] == pytest.approx(30.7, abs=1e-6)


def test_file_writes_are_timed_apart_from_the_phases():
    clk = FakeClock()
    tr = PeriodTrace(threshold_s=0.020, clock=clk)

    class SlowFile:
        def __init__(self):
            self.data = []

        def write(self, b):
            clk.t += 0.025  # this write blocks for 25 ms
            self.data.append(b)
            return len(b)

        def flush(self):
            pass

    inner = SlowFile()
    f = TimedWrites(inner, tr, "io_truth")
    tr.period_start()
    clk.t += 0.001
    tr.mark("emit")
    assert f.write("row\n") == 4
    tr.mark("integrate")
    tr.period_start()
    (rec,) = tr.summary()["records"]
    assert rec["io_truth_ms"] == pytest.approx(25.0, abs=1e-6)
    assert rec["integrate_ms"] == pytest.approx(25.0, abs=1e-6)  # the phase that made the write
    assert rec["io_tlog_ms"] == 0.0
    assert inner.data == ["row\n"]
    f.flush()  # delegated


def _server(tmp_path, time_mode):
    return VehicleServer(VehicleConfig(), load_scenario_world("config/scenarios/a.yaml"),
                         [f"udpin:127.0.0.1:{free_udp_port()}"], tmp_path, time_mode=time_mode, tlog=True)


def test_off_by_default_and_in_lockstep(tmp_path, monkeypatch):
    monkeypatch.delenv(periodtrace.ENV, raising=False)
    srv = _server(tmp_path / "a", TimeMode())
    srv.open()
    assert srv.trace is None
    srv.close()
    assert not (tmp_path / "a" / "period_trace.json").exists()
    monkeypatch.setenv(periodtrace.ENV, "1")
    srv = _server(tmp_path / "b", TimeMode(lockstep=True))
    srv.open()
    assert srv.trace is None
    srv.close()


def test_a_blocking_truth_write_in_a_real_time_period_is_attributed_to_it(tmp_path, monkeypatch):
    monkeypatch.setenv(periodtrace.ENV, "1")
    srv = _server(tmp_path, TimeMode(speedup=20.0))  # paced, short periods
    srv.open()
    assert srv.trace is not None
    ap = srv.autopilot
    ap.armed = True
    assert ap.setpoint(0.0, 0.0, 0.0, 0.0, 0.25, 128)
    assert ap.command_mode("OFFBOARD", 0.0) == 0
    ap.mission_started = True
    srv.mission_start_tick = srv.tick
    inner = srv.truth._f._f  # TimedWrites -> the truth log's file
    calls = {"n": 0}

    class BlockOnce:
        def write(self, b):
            calls["n"] += 1
            if calls["n"] == 300:
                time.sleep(0.040)  # one write the kernel holds for 40 ms
            return inner.write(b)

        def __getattr__(self, name):
            return getattr(inner, name)

    srv.truth._f._f = BlockOnce()
    srv.run(max_periods=200)
    srv.close()
    trace = json.loads((tmp_path / "period_trace.json").read_text())
    assert trace["periods"] == 199
    blocked = [r for r in trace["records"] if r["io_truth_ms"] >= 39.0]
    assert len(blocked) == 1, trace["records"]
    assert blocked[0]["integrate_ms"] >= 39.0  # the truth rows are written while integrating
    # every row still written (the header, then each row the log counted: one per physics step and a final one)
    rows = (tmp_path / "truth.csv").read_text().splitlines()
    assert len(rows) - 1 == srv.truth.rows > 190 * srv.clock.substeps
    assert all(r.count(",") == rows[0].count(",") for r in rows)

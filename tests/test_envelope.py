"""One actuator envelope: the QP's and the fallback's F_max / M_max follow what the link can deliver
(SequentialController.set_envelope, never above the model), and `companion fly` refuses a model limit above
what the thrust map can deliver at full command, naming both."""

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.config.controller import load_controller_config
from companion.control.barrier import ObstacleState
from companion.control.controller import SequentialController
from companion.control.reference import RefSample
from companion.control.settings import ControllerConfig

ROOT = Path(__file__).resolve().parents[1]
CFG = load_controller_config(ROOT / "config" / "controller.yaml")
REF_FAR = RefSample((0.0, 30.0), (0.0, 0.0), (0.0, 0.0))  # far above: the position level asks for full thrust


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_envelope_bounds_the_qp_and_can_be_restored(backend):
    ctrl = SequentialController(CFG.model, CFG, [], backend=backend)
    x = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    r0 = ctrl.step(0.0, x, REF_FAR, [])
    assert r0.thrust_n == pytest.approx(CFG.model.max_thrust_n, abs=1e-6)  # saturated at the model's 40 N
    ctrl.set_envelope(19.62, 20.0)
    assert ctrl.envelope == (19.62, 20.0)
    r1 = ctrl.step(0.004, x, REF_FAR, [])
    assert r1.thrust_n == pytest.approx(19.62, abs=1e-6) and r1.thrust_cmd_n > 19.62
    ctrl.set_envelope(1e3, 1e3)  # never above the model
    assert ctrl.envelope == (CFG.model.max_thrust_n, CFG.model.max_moment_nm)
    r2 = ctrl.step(0.008, x, REF_FAR, [])
    assert r2.thrust_n == pytest.approx(CFG.model.max_thrust_n, abs=1e-6)


def test_envelope_bounds_the_moment_and_the_fallback():
    """An obstacle row that cannot be met inside the smaller box: the fallback's input stays inside it."""
    from companion.config.scenario import load_scenario

    sc = load_scenario(ROOT / "config" / "scenarios" / "a.yaml")
    ctrl = SequentialController(CFG.model, CFG, [o.barrier for o in sc.obstacles])
    ctrl.set_envelope(12.0, 0.5)
    ob = [ObstacleState(sc.obstacles[0].id, (3.0, 3.0), radius_m=1.5)]
    # moving fast toward the disk, upright
    x = (0.0, 0.4, 0.0, 4.0, 4.0, 0.0)
    r = ctrl.step(0.0, x, RefSample((6.0, 6.0), (0.0, 0.0), (0.0, 0.0)), ob)
    assert 0.0 <= r.thrust_n <= 12.0 + 1e-9 and abs(r.moment_nm) <= 0.5 + 1e-9


def test_envelope_rejects_nonsense():
    ctrl = SequentialController(CFG.model, CFG, [])
    for f, m in ((0.0, 1.0), (float("nan"), 1.0), (1.0, -1.0), (math.inf, 1.0)):
        with pytest.raises(ValueError):
            ctrl.set_envelope(f, m)
    assert ctrl.envelope == (CFG.model.max_thrust_n, CFG.model.max_moment_nm)


def _fly(args, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "companion", "fly", "--connect", "udpin:127.0.0.1:1", "--scenario",
           str(ROOT / "config" / "scenarios" / "a_sitl.yaml"), "--out", str(tmp_path / "out"), *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)


@pytest.mark.timeout(120)
def test_fly_refuses_a_model_limit_above_what_the_thrust_map_delivers(tmp_path):
    # PX4's default MPC_THR_HOVER 0.5 with SIH's 1 kg: the thrust map delivers 9.81 / 0.5 = 19.62 N < 20 N
    data = yaml.safe_load((ROOT / "config" / "companion_px4.yaml").read_text())
    data["thrust_map"]["hover_thrust"] = 0.5
    data["base"] = str(ROOT / "config" / "companion.yaml")  # an override file: its base, wherever the copy lives
    data["control"]["rate_hz"] = 250.0  # agree with controller.yaml: only the envelope is wrong
    bad = tmp_path / "companion.yaml"
    bad.write_text(yaml.safe_dump(data, sort_keys=False))
    af = ROOT / "config" / "airframes" / "px4_sih_quadx.yaml"
    proc = _fly(["--config", str(bad), "--airframe", str(af)], tmp_path)
    assert proc.returncode == 3, proc.stderr
    msg = proc.stderr.strip().splitlines()[-1]
    assert str(af) in msg and "model.max_thrust_n = 20 N" in msg and "19.62 N" in msg and str(bad) in msg
    assert "hover_thrust = 0.5" in msg and "Traceback" not in proc.stderr


@pytest.mark.parametrize("name, airframe", [("companion.yaml", None), ("companion_3d.yaml", None),
                                            ("companion_px4.yaml", "px4_sih_quadx"),
                                            ("companion_ardupilot.yaml", "arducopter_quad")])
def test_shipped_pairs_fit_the_envelope(name, airframe):
    """Each shipped companion file with the airframe it is for: the thrust map delivers the model's F_max."""
    from companion.config.companion import load_companion_config

    cfg = load_companion_config(ROOT / "config" / name)
    c = load_controller_config(ROOT / "config" / "controller.yaml",
                               airframe=None if airframe is None else ROOT / "config" / "airframes" / f"{airframe}.yaml")
    assert cfg.thrust_map.scale_n(c.model.mass_kg, c.model.gravity_m_s2) >= c.model.max_thrust_n
    assert isinstance(c, ControllerConfig)

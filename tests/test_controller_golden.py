"""SequentialController.step is bit-identical to the outputs recorded before the session-6 speed work.

tests/data/controller_golden.json holds, for each case below, a digest per step (12 hex digits of its sha256) of ``repr(StepResult)`` (floats
in repr round-trip exactly, so equal reprs are equal bits, -0.0 and NaN included) and the final counters.
It was recorded with ``python3 tests/test_controller_golden.py --record`` on commit 63dbb8a, before any of
the changes that made the step faster; a refactor of the step must leave every digest unchanged.

Cases: the bench's synthetic states (far / near / active rings, k = 1 .. 64: the scalar and the vectorised
path, the fallback), configuration variants (analytic θ̇_c, zeroing rows, tilt limit, a ≠ 1, robust margin, no position
barrier, CBF off, escape off, thrust share, min-norm objective, the OSQP backend) and closed-loop flights on
the model's RK4 dynamics in which the position barrier binds and the escape detects and resolves a stall.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.control.barrier import ObstacleState
from companion.control.controller import SequentialController
from companion.control.reference import SetpointRef
from companion.control.settings import ControllerConfig
from companion.control.spec import BarrierConfig, SigmaConfig
from companion.model.dynamics import rk4_step_tuple

GOLDEN = Path(__file__).parent / "data" / "controller_golden.json"
DT_S = 1.0 / 250.0


def _ring(k: int, ring_m: float, radius_m: float = 0.3):
    angles = np.linspace(0.0, 2.0 * math.pi, k, endpoint=False) + 0.1
    obstacles = [ObstacleState(f"o{i}", (ring_m * math.cos(a), ring_m * math.sin(a)), radius_m=radius_m)
                 for i, a in enumerate(angles)]
    barrier = BarrierConfig(beta=1.5, sigma=SigmaConfig("sigma1", 0.8 * 0.5 * radius_m**2, 1.0, 0.0))
    return obstacles, [barrier] * k, angles


def _states(layout: str, angles, n: int, seed: int):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        pos = rng.uniform(-0.2, 0.2, 2)
        if layout == "active":
            a = angles[rng.integers(len(angles))]
            vel = 0.8 * np.array([math.cos(a), math.sin(a)]) + rng.normal(0, 0.2, 2)
        else:
            vel = rng.normal(0, 0.5, 2)
        out.append((pos[0], pos[1], rng.normal(0, 0.2), vel[0], vel[1], rng.normal(0, 0.5)))
    return out


def _cfg(variant: str) -> tuple[ControllerConfig, dict]:
    c = ControllerConfig()
    kw: dict = {}
    if variant == "analytic":
        c = replace(c, orientation=replace(c.orientation, theta_rate_c_source="analytic"))
    elif variant == "zeroing":
        c = replace(c, cbf=replace(c.cbf, row_form="zeroing"))
    elif variant == "a2":
        c = replace(c, cbf=replace(c.cbf, a=2.0))
    elif variant == "margin":
        c = replace(c, cbf=replace(c.cbf, robust_margin=0.3))
    elif variant == "nopb":
        c = replace(c, cbf=replace(c.cbf, position_barrier=False))
    elif variant == "noesc":
        c = replace(c, escape=replace(c.escape, enabled=False))
    elif variant == "share":
        c = replace(c, position=replace(c.position, min_thrust_share=0.3))
    elif variant == "minnorm":
        c = replace(c, position=replace(c.position, objective="min_norm", q_diag=(1.0, 2.0)))
    elif variant == "tilt":
        c = replace(c, position=replace(c.position, max_tilt_rad=0.35, min_thrust_share=0.2))
    elif variant == "cbfoff":
        kw["cbf_enabled"] = False
    elif variant == "osqp":
        kw["backend"] = "osqp"
    elif variant == "noscreen":
        kw["screen_rows"] = False
    elif variant != "default":
        raise ValueError(variant)
    return c, kw


def _digest(r) -> str:
    return hashlib.sha256(repr(tuple(r)).encode()).hexdigest()[:12]


def _synthetic(layout: str, k: int, variant: str, n: int = 120, seed: int = 0) -> dict:
    ring = {"far": 50.0, "near": 2.5, "active": 1.5}[layout]
    obstacles, barriers, angles = _ring(k, ring)
    cfg, kw = _cfg(variant)
    ctrl = SequentialController(cfg.model, cfg, barriers, **kw)
    ref = SetpointRef(0.5, 0.5).sample(0.0)
    digests = [_digest(ctrl.step(i * DT_S, x, ref, obstacles)) for i, x in enumerate(_states(layout, angles, n, seed))]
    return {"steps": digests, "counts": dict(ctrl.counts)}


def _flight(name: str, variant: str) -> dict:
    """Closed loop on the model's RK4: the goal straight behind one obstacle (a stall the escape resolves), or a
    dive past an obstacle (the position barrier binds); 1000 steps (4 s) or 2000 (8 s)."""
    cfg, kw = _cfg(variant)
    barrier = BarrierConfig(beta=1.5, sigma=SigmaConfig("sigma1", 0.8 * 0.5 * 0.5**2, 1.0, 0.0))
    if name == "behind":
        obstacles = [ObstacleState("o0", (2.0, 0.0), radius_m=0.5)]
        x = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        ref = SetpointRef(4.0, 0.0).sample(0.0)
        steps = 2000
    elif name == "dive":
        obstacles = [ObstacleState("o0", (0.0, -2.0), radius_m=0.5), ObstacleState("o1", (1.5, -1.0), radius_m=0.4),
                     ObstacleState("o2", (-1.5, -1.0), radius_m=0.4, velocity_m_s=(0.2, 0.0))]
        x = (0.1, 0.0, 0.0, 0.0, -1.5, 0.0)
        ref = SetpointRef(0.2, -4.0).sample(0.0)
        steps = 1000
    elif name == "far":
        obstacles = [ObstacleState("o0", (4.0, -2.0), radius_m=0.5), ObstacleState("o1", (6.0, 4.0), radius_m=0.5)]
        x = (0.0, 0.0, 0.3, 0.0, 0.0, 0.0)
        ref = SetpointRef(8.0, 3.0).sample(0.0)
        steps = 1000
    else:
        raise ValueError(name)
    barriers = [barrier] * len(obstacles)
    ctrl = SequentialController(cfg.model, cfg, barriers, **kw)
    digests = []
    for i in range(steps):
        r = ctrl.step(i * DT_S, x, ref, obstacles)
        digests.append(_digest(r))
        x = rk4_step_tuple(x, r.thrust_n, r.moment_nm, DT_S, cfg.model)
    counts = dict(ctrl.counts)
    counts["stall_events"] = ctrl.escape.stall_events
    counts["stall_steps"] = ctrl.escape.stall_steps
    return {"steps": digests, "counts": counts}


CASES: list[tuple[str, tuple]] = []
for _layout in ("far", "near", "active"):
    for _k in (1, 3, 8, 24, 64):
        CASES.append((f"syn-{_layout}-k{_k}-default", ("syn", _layout, _k, "default")))
for _v in ("analytic", "zeroing", "a2", "margin", "nopb", "noesc", "share", "minnorm", "cbfoff", "osqp", "noscreen"):
    for _k in (3, 24):
        CASES.append((f"syn-active-k{_k}-{_v}", ("syn", "active", _k, _v)))
for _name in ("behind", "dive"):
    for _v in ("default", "analytic", "noesc", "nopb"):
        CASES.append((f"flight-{_name}-{_v}", ("flight", _name, _v)))
for _v in ("default", "tilt", "analytic"):
    CASES.append((f"flight-far-{_v}", ("flight", "far", _v)))


def _run(spec: tuple) -> dict:
    if spec[0] == "syn":
        return _synthetic(*spec[1:])
    return _flight(*spec[1:])


def _golden() -> dict:
    if not GOLDEN.exists():
        pytest.fail(f"{GOLDEN}: missing (record it on the reference commit with --record)")
    return json.loads(GOLDEN.read_text())


@pytest.mark.parametrize("name,spec", CASES, ids=[c[0] for c in CASES])
def test_step_outputs_bit_identical(name, spec):
    want = _golden()["cases"][name]
    got = _run(spec)
    want_steps = want["steps"].split()
    assert len(got["steps"]) == len(want_steps)
    for i, (g, w) in enumerate(zip(got["steps"], want_steps)):
        assert g == w, f"{name}: step {i} differs from the recorded output (digest {g} != {w})"
    assert got["counts"] == want["counts"]


def test_golden_cases_exercise_the_paths_that_changed():
    """The recorded cases do reach the position barrier, the escape and the fallback (else they prove little)."""
    cases = _golden()["cases"]
    assert cases["flight-dive-default"]["counts"]["stall_events"] >= 1
    assert cases["flight-dive-default"]["counts"]["stall_steps"] > 50
    assert cases["flight-behind-default"]["counts"]["position_barrier"] > 50
    assert cases["syn-active-k3-default"]["counts"]["position_barrier"] > 0
    assert sum(c["counts"]["fallback"] for c in cases.values()) > 0
    assert sum(c["counts"]["infeasible"] for c in cases.values()) > 0
    assert cases["flight-far-tilt"]["counts"]["tilt_clipped"] > 0

if __name__ == "__main__" and "--record" in sys.argv:
    import subprocess

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False,
                            cwd=Path(__file__).parent).stdout.strip()
    data = {"recorded_on": commit, "cases": {name: _run(spec) for name, spec in CASES}}
    for c in data["cases"].values():
        c["steps"] = " ".join(c["steps"])  # one line per case
    GOLDEN.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    for name, c in data["cases"].items():
        print(name, c["counts"])

"""``companion bench [--out DIR] [--json PATH]``: speed and scale, measured side by side; prints a table.

``companion bench``: speed and scale, measured side by side in one run (medians, p99, ratios).

The machines this runs on are shared and noisy: the figures that matter are ratios taken in the same run
(controller at k = 64 against k = 1, default QP backend against the cvxpy reference, the companion's
loopback latency against a bare pymavlink echo). Tests never check these numbers; this command measures them.

Sections (each can be skipped by name with ``--skip``):
  controller  controller step (both levels, CBF rows, solve, verification) for k obstacles, and its growth
              with k up to 256 for obstacles far away, near, and active
  qp          the orientation QP alone per backend on the same recorded problems, with the largest CBF-row
              residual seen
  ekf         one EKF step (predict + position update + attitude update); and the two updates as they run
              in the latency path (after prepare() in idle time), filterpy's update against the precomputed
              gains, interleaved on the same samples, with what prepare() costs in idle time
  loop        the companion against the bundled vehicle at 250 Hz: telemetry arrival -> setpoint sent, late
              steps, in real time blocking in select (the default link), real time busy-polling, and
              lockstep busy-polling; each with the precomputed EKF updates (the default) and with filterpy's
              update path (the comparison row), and the bare pymavlink echo the same three ways (the floor);
              and the default at 500 Hz
  sim         the bundled vehicle's real-time factor in lockstep, alone (trivial client) and with the
              companion flying scenario (a)
"""

from __future__ import annotations

import json
import logging
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import argparse

from companion.resources import config_dir

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]
SCEN = config_dir() / "scenarios"


def _stats_us(samples_ns) -> dict:
    a = np.asarray(samples_ns, dtype=float) / 1000.0
    if a.size == 0:
        return {"median": None, "p99": None, "n": 0}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "n": int(a.size)}


# ----------------------------------------------------------------------------------------------------
# controller step
# ----------------------------------------------------------------------------------------------------

LAYOUTS = ("far", "near", "active")


def _synthetic_case(k: int, layout: str, n_states: int, seed: int):
    """Hover-like states around the origin and k disks (radius 0.3 m) on a ring around it.

    far: ring radius 50 m (every row far from active); near: 2.5 m (rows present, mostly slack);
    active: 1.5 m with the vehicle moving toward the ring at 0.8 m/s, so that CBF rows bind (random attitudes
    make a few percent of these states infeasible: the fallback is timed too).
    """
    from companion.config.scenario import BarrierConfig, SigmaConfig
    from companion.control.barrier import ObstacleState

    rng = np.random.default_rng(seed)
    ring = {"far": 50.0, "near": 2.5, "active": 1.5}[layout]
    radius = 0.3
    angles = np.linspace(0.0, 2.0 * math.pi, k, endpoint=False) + 0.1
    obstacles = [
        ObstacleState(f"o{i}", (ring * math.cos(a), ring * math.sin(a)), radius_m=radius) for i, a in enumerate(angles)
    ]
    barrier = BarrierConfig(beta=1.5, sigma=SigmaConfig("sigma1", 0.8 * 0.5 * radius**2, 1.0, 0.0))
    states = []
    for _ in range(n_states):
        pos = rng.uniform(-0.2, 0.2, 2)
        if layout == "active":
            a = angles[rng.integers(k)]
            vel = 0.8 * np.array([math.cos(a), math.sin(a)]) + rng.normal(0, 0.2, 2)
        else:
            vel = rng.normal(0, 0.5, 2)
        states.append((pos[0], pos[1], rng.normal(0, 0.2), vel[0], vel[1], rng.normal(0, 0.5)))
    return obstacles, [barrier] * k, states


def bench_controller_case(k: int, layout: str, *, n_states: int = 2000, repeats: int = 1, seed: int = 0,
                          backend: str | None = None) -> dict:
    from companion.config.controller import load_controller_config
    from companion.control.controller import SequentialController
    from companion.control.reference import SetpointRef

    cfg = load_controller_config()
    obstacles, barriers, states = _synthetic_case(k, layout, n_states, seed)
    ctrl = SequentialController(cfg.model, cfg, barriers, True, backend=backend)
    ref = SetpointRef(0.5, 0.5).sample(0.0)
    dt = 1.0 / cfg.rate_hz
    samples = []
    clock = time.perf_counter_ns
    for rep in range(repeats):
        ctrl.reset()
        for i, x in enumerate(states):
            t0 = clock()
            ctrl.step(i * dt, x, ref, obstacles)
            samples.append(clock() - t0)
    out = _stats_us(samples)
    out["fallback_steps"] = ctrl.counts["fallback"]
    out["steps"] = ctrl.counts["steps"]
    return out


def bench_controller(ks=(1, 3, 16, 64), growth_ks=(1, 4, 16, 64, 256), n_states: int = 2000) -> dict:
    step = {str(k): bench_controller_case(k, "near", n_states=n_states) for k in ks}
    growth = {layout: {str(k): bench_controller_case(k, layout, n_states=max(300, n_states // 4)) for k in growth_ks}
              for layout in LAYOUTS}
    ratio = None
    if "1" in step and "64" in step:
        ratio = step["64"]["median"] / step["1"]["median"]
    return {"controller_step_us": step, "controller_growth_us": growth, "controller_k64_over_k1": ratio}


# ----------------------------------------------------------------------------------------------------
# QP backends on the same recorded problems
# ----------------------------------------------------------------------------------------------------

class _Recorder:
    def __init__(self, inner, sink):
        self.inner, self.sink, self.name = inner, sink, inner.name

    def solve(self, problem):
        self.sink.append(problem)
        return self.inner.solve(problem)


def record_problems(names=("a", "b", "c")) -> tuple[list, object]:
    """Fly the scenarios in-process (perfect information) and record every orientation QP posed."""
    from companion.config import load_scenario
    from companion.config.controller import load_controller_config
    from companion.control import controller as controller_mod
    from companion.lab.simulate import run_scenario

    cfg = load_controller_config()
    problems: list = []
    real_make = controller_mod.make_backend

    def recording_make(*a, **kw):
        return _Recorder(real_make(*a, **kw), problems)

    controller_mod.make_backend = recording_make
    try:
        for n in names:
            run_scenario(load_scenario(SCEN / f"{n}.yaml"), cfg)
    finally:
        controller_mod.make_backend = real_make
    return problems, cfg


def _cvxpy_solver(lim, k: int):
    import cvxpy as cp

    z = cp.Variable(3)
    fc = cp.Parameter()
    clf_m = cp.Parameter()
    clf_rhs = cp.Parameter()
    A = cp.Parameter((k, 2))
    b = cp.Parameter(k)
    obj = 0.5 * lim.lambda1 * cp.square(z[0] - fc) + 0.5 * cp.square(z[1]) + 0.5 * lim.lambda2 * cp.square(z[2])
    cons = [clf_m * z[1] - z[2] <= clf_rhs, z[0] >= 0, z[0] <= lim.max_thrust_n,
            z[1] >= -lim.max_moment_nm, z[1] <= lim.max_moment_nm]
    if k:
        cons.append(A @ z[:2] >= b)
    prob = cp.Problem(cp.Minimize(obj), cons)

    def solve(p):
        fc.value, clf_m.value, clf_rhs.value = p.thrust_cmd_n, p.clf_m, p.clf_rhs
        if k:
            A.value = np.array([[r.a_f, r.a_m] for r in p.rows])
            b.value = np.array([r.rhs for r in p.rows])
        prob.solve(warm_start=True)
        if z.value is None:
            return math.nan, math.nan
        return float(z.value[0]), float(z.value[1])

    return solve, prob


def bench_qp(max_problems: int = 3000, cvxpy_problems: int = 300) -> dict:
    from companion.control.qp import QPLimits, cbf_residuals, make_backend

    problems, cfg = record_problems()
    with_rows = [p for p in problems if p.rows]
    # an even spread over the three scenarios' flights
    idx = np.linspace(0, len(with_rows) - 1, min(max_problems, len(with_rows))).astype(int)
    sample = [with_rows[i] for i in idx]
    lim = QPLimits(cfg.orientation.lambda1, cfg.orientation.lambda2, cfg.model.max_thrust_n, cfg.model.max_moment_nm)
    out: dict = {}
    clock = time.perf_counter_ns
    for name in ("daqp", "osqp"):
        be = make_backend(name, lim, cfg.qp.osqp)
        times, worst, unsolved = [], 0.0, 0
        for p in sample:
            t0 = clock()
            sol = be.solve(p)
            times.append(clock() - t0)
            if sol.status.value != "solved":
                unsolved += 1
                continue
            res = max(cbf_residuals(p.rows, sol.thrust_n, sol.moment_nm), default=0.0)
            worst = max(worst, res)
        st = _stats_us(times)
        out[name] = {"median_us": st["median"], "p99_us": st["p99"], "max_residual": worst, "unsolved": unsolved,
                     "problems": len(sample)}
    try:
        import cvxpy  # noqa: F401
    except ImportError:
        out["cvxpy"] = {"skipped": "cvxpy not installed (pip install -e '.[bench]')"}
    else:
        solvers: dict[int, tuple] = {}
        sub = sample[:: max(1, len(sample) // cvxpy_problems)][:cvxpy_problems]
        times, worst, unsolved = [], 0.0, 0
        for p in sub:
            k = len(p.rows)
            if k not in solvers:
                solvers[k] = _cvxpy_solver(lim, k)
                solvers[k][0](p)  # compile once outside the timing
            t0 = clock()
            F, M = solvers[k][0](p)
            times.append(clock() - t0)
            if not (math.isfinite(F) and math.isfinite(M)):
                unsolved += 1
                continue
            worst = max(worst, max(cbf_residuals(p.rows, F, M), default=0.0))
        st = _stats_us(times)
        out["cvxpy"] = {"median_us": st["median"], "p99_us": st["p99"], "max_residual": worst, "unsolved": unsolved,
                        "problems": len(sub), "solver": solvers[next(iter(solvers))][1].solver_stats.solver_name}
    default = cfg.qp.backend
    ratio = None
    if "median_us" in out.get("cvxpy", {}):
        ratio = out["cvxpy"]["median_us"] / out[default]["median_us"]
    return {"qp_backends": out, "qp_default_backend": default, "qp_cvxpy_over_default": ratio}


# ----------------------------------------------------------------------------------------------------
# EKF
# ----------------------------------------------------------------------------------------------------

def bench_ekf(n: int = 3000, seed: int = 0) -> dict:
    """``ekf_step_us``: apply_input + predict + both updates, nothing prepared (filterpy's update).
    ``ekf_updates_us``: position + attitude update as in flight, after ``prepare`` ran in the idle time
    before, per path (``filterpy``: ``fast_updates=False``, the prediction prepared only; ``precomputed``:
    the default), interleaved on the same samples; ``ekf_prepare_us``: what ``prepare`` costs per path."""
    from companion.estimation.ekf import EkfConfig, PlanarEKF

    rng = np.random.default_rng(seed)
    cfg = EkfConfig(mass_kg=1.0, inertia_kg_m2=0.25, gravity_m_s2=9.81)
    ekf = PlanarEKF(cfg, fast_updates=False)
    ekf.initialise(0.0, np.zeros(6))
    paths = {"filterpy": PlanarEKF(cfg, fast_updates=False), "precomputed": PlanarEKF(cfg, fast_updates=True)}
    for f in paths.values():
        f.initialise(0.0, np.zeros(6))
    upd: dict[str, list[int]] = {k: [] for k in paths}
    prep: dict[str, list[int]] = {k: [] for k in paths}
    period_ms = 4
    times = []
    clock = time.perf_counter_ns
    for i in range(1, n + 1):
        t = i * period_ms / 1000.0  # as the loop computes it from time_boot_ms
        t_prev = (i - 1) * period_ms / 1000.0
        zx, zy = rng.normal(0, 0.01, 2)
        zth = rng.normal(0, 0.005)
        t0 = clock()
        ekf.apply_input(t_prev, 9.81, 0.0)
        ekf.predict_to(t)
        ekf.update_position(t, zx, zy, 0.0, 0.0)
        ekf.update_attitude(t, zth, 0.0)
        times.append(clock() - t0)
        for name in (("filterpy", "precomputed") if i % 2 else ("precomputed", "filterpy")):
            f = paths[name]
            t0 = clock()
            f.update_position(t, zx, zy, 0.0, 0.0)
            f.update_attitude(t, zth, 0.0)
            t1 = clock()
            f.apply_input(t, 9.81, 0.0)
            t2 = clock()
            f.prepare((i + 1) * period_ms / 1000.0)
            t3 = clock()
            upd[name].append(t1 - t0)
            prep[name].append(t3 - t2)
    used = paths["precomputed"].update_paths
    out = {"ekf_step_us": _stats_us(times), "ekf_updates_us": {k: _stats_us(v) for k, v in upd.items()},
           "ekf_prepare_us": {k: _stats_us(v) for k, v in prep.items()},
           "ekf_precomputed_share": used["precomputed"] / max(1, used["precomputed"] + used["filterpy"])}
    out["ekf_updates_filterpy_over_precomputed"] = _ratio(out["ekf_updates_us"]["filterpy"],
                                                          out["ekf_updates_us"]["precomputed"])
    return out


# ----------------------------------------------------------------------------------------------------
# loopback: the companion and the echo against the bundled vehicle, real time
# ----------------------------------------------------------------------------------------------------

def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# The comparison row: the companion with filterpy's update for every sample (the module default of
# companion.estimation.ekf switched off in the child process before anything builds a filter).
_FILTERPY_PATH = "import companion.estimation.ekf as _ekf; _ekf.DEFAULT_FAST_UPDATES = False; "


def _py(entry: str, prelude: str = "") -> list[str]:
    return [sys.executable, "-c", f"import sys; {prelude}from {entry} import main; sys.exit(main(sys.argv[1:]))"]


def _short_scenario(tmp: Path, name: str, duration_s: float) -> Path:
    import yaml

    data = yaml.safe_load((SCEN / f"{name}.yaml").read_text())
    data["duration_s"] = duration_s
    p = tmp / f"{name}_{duration_s:g}s.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _rate_configs(tmp: Path, rate_hz: float, spin_s: float = 0.0) -> tuple[Path, Path, Path]:
    import yaml

    veh = yaml.safe_load((SCEN.parent / "vehicle.yaml").read_text())
    veh["timing"]["control_rate_hz"] = rate_hz
    veh["timing"]["physics_rate_hz"] = max(1000.0, rate_hz * 2)
    veh["sensors"]["position_rate_hz"] = rate_hz
    veh["sensors"]["attitude_rate_hz"] = rate_hz
    comp = yaml.safe_load((SCEN.parent / "companion.yaml").read_text())
    comp["control"]["rate_hz"] = rate_hz
    comp["link"]["spin_s"] = spin_s
    ctl = yaml.safe_load((SCEN.parent / "controller.yaml").read_text())
    ctl["control"]["rate_hz"] = rate_hz
    tag = f"{rate_hz:g}_{spin_s:g}"
    paths = (tmp / f"vehicle_{tag}.yaml", tmp / f"companion_{tag}.yaml", tmp / f"controller_{tag}.yaml")
    for p, d in zip(paths, (veh, comp, ctl)):
        p.write_text(yaml.safe_dump(d))
    return paths


def _run_pair(vehicle_args: list[str], other_cmd: list[str], out: Path, timeout_s: float) -> tuple[int, int]:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "other.log", "wb") as ofh, open(out / "vehicle.log", "wb") as vfh:
        other = subprocess.Popen(other_cmd, stdout=ofh, stderr=subprocess.STDOUT, cwd=REPO_ROOT)
        time.sleep(0.3)
        vehicle = subprocess.Popen(_py("sim_vehicle.cli") + vehicle_args, stdout=vfh, stderr=subprocess.STDOUT,
                                   cwd=REPO_ROOT)
        try:
            o_rc = other.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            other.kill()
            o_rc = -9
        vehicle.terminate()
        try:
            v_rc = vehicle.wait(timeout=20)
        except subprocess.TimeoutExpired:
            vehicle.kill()
            v_rc = -9
    return o_rc, v_rc


def _fly_realtime(tmp: Path, scen: Path, rate: float, spin_s: float, duration_s: float, *,
                  fast_updates: bool = True, lockstep: bool = False) -> dict:
    vcfg, ccfg, kcfg = _rate_configs(tmp, rate, spin_s)
    port = _free_port()
    out = tmp / f"companion_{rate:g}_{spin_s:g}_{'fast' if fast_updates else 'filterpy'}_{'ls' if lockstep else 'rt'}"
    vargs = ["--scenario", str(scen), "--connect", f"udpout:127.0.0.1:{port}",
             "--lockstep" if lockstep else "--realtime", "--out", str(out / "vehicle"), "--seed", "1",
             "--config", str(vcfg)]
    ccmd = _py("companion.cli", "" if fast_updates else _FILTERPY_PATH) + [
        "fly", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", str(scen), "--out", str(out / "companion"),
        "--config", str(ccfg), "--controller-config", str(kcfg)]
    c_rc, _ = _run_pair(vargs, ccmd, out, 60.0 + 3 * duration_s)
    try:
        s = json.loads((out / "companion" / "summary.json").read_text())
    except (OSError, ValueError):
        return {"error": f"companion exit {c_rc}; see {out}"}
    steps = max(1, int(s.get("steps") or 0))
    return {
        "late_fraction": (s.get("late_steps") or 0) / steps,
        "late_steps": s.get("late_steps"),
        "steps": steps,
        "latency_us_median": s.get("latency_us_median"),
        "latency_us_p99": s.get("latency_us_p99"),
        "spin_s": spin_s,
        "companion_exit": c_rc,
        "ekf_path": "precomputed" if fast_updates else "filterpy",
        "time_mode": "lockstep" if lockstep else "realtime",
    }


def _echo_realtime(tmp: Path, scen: Path, rate: float, spin_s: float, duration_s: float, *,
                   lockstep: bool = False) -> dict:
    vcfg, _, _ = _rate_configs(tmp, rate, spin_s)
    port = _free_port()
    eout = tmp / f"echo_{rate:g}_{spin_s:g}_{'ls' if lockstep else 'rt'}"
    eout.mkdir(parents=True, exist_ok=True)
    vargs = ["--scenario", str(scen), "--connect", f"udpout:127.0.0.1:{port}",
             "--lockstep" if lockstep else "--realtime", "--out", str(eout / "vehicle"), "--seed", "1",
             "--config", str(vcfg)]
    ecmd = [sys.executable, "-m", "companion.lab.echo", f"udpin:127.0.0.1:{port}", str(int(duration_s * rate)),
            str(eout / "echo.json"), str(spin_s)]
    _run_pair(vargs, ecmd, eout, 30.0 + 3 * duration_s)
    try:
        st = _stats_us(json.loads((eout / "echo.json").read_text())["latency_ns"])
        return {"median": st["median"], "p99": st["p99"], "n": st["n"], "spin_s": spin_s}
    except (OSError, ValueError, KeyError):
        return {"median": None, "p99": None, "error": f"echo failed; see {eout}", "spin_s": spin_s}


def _ratio(a: dict | None, b: dict | None) -> float | None:
    if a and b and a.get("median") and b.get("median"):
        return a["median"] / b["median"]
    return None


LATENCY_MODES = ("realtime", "spin", "lockstep")  # real time blocking (default) / busy-polling / lockstep busy-polling


def _row(s: dict) -> dict | None:
    if "error" in s:
        return None
    return {"median": s["latency_us_median"], "p99": s["latency_us_p99"], "late_steps": s["late_steps"],
            "steps": s["steps"], "late_fraction": s["late_fraction"], "spin_s": s["spin_s"]}


def bench_loop(rates=(250.0, 500.0), duration_s: float = 6.0, spin_s: float = 0.005) -> dict:
    """Against the bundled vehicle at ``rates[0]``, side by side in one run, for each of three modes —
    real time blocking in select between datagrams (the default link), real time with ``link.spin_s``
    busy-polling longer than a period (a core spent on latency), and lockstep busy-polling — the companion
    with the precomputed EKF updates (the default) and with filterpy's update path, and the bare echo the
    same way (the floor for that mode). Then the default at the further rates (late steps)."""
    tmp = Path(tempfile.mkdtemp(prefix="bench_loop_"))
    scen = _short_scenario(tmp, "a", duration_s)
    r0 = rates[0]
    latency: dict = {}
    flights: dict = {}
    for mode in LATENCY_MODES:
        spin = 0.0 if mode == "realtime" else spin_s
        ls = mode == "lockstep"
        flights[mode] = {
            "precomputed": _fly_realtime(tmp, scen, r0, spin, duration_s, lockstep=ls),
            "filterpy": _fly_realtime(tmp, scen, r0, spin, duration_s, fast_updates=False, lockstep=ls),
        }
        echo = _echo_realtime(tmp, scen, r0, spin, duration_s, lockstep=ls)
        rows = {k: _row(v) for k, v in flights[mode].items()}
        latency[mode] = {**rows, "echo": echo, "spin_s": spin,
                         "precomputed_over_echo": _ratio(rows["precomputed"], echo),
                         "filterpy_over_precomputed": _ratio(rows["filterpy"], rows["precomputed"])}
    loop = {f"{r0:g}": flights["realtime"]["precomputed"]}
    for r in rates[1:]:
        loop[f"{r:g}"] = _fly_realtime(tmp, scen, r, 0.0, duration_s)
    # the keys of earlier runs (README, docs/bench.json): the default EKF path
    rt, sp = latency["realtime"], latency["spin"]
    e2e = None if rt["precomputed"] is None else {"median": rt["precomputed"]["median"], "p99": rt["precomputed"]["p99"]}
    e2e_spin = None if sp["precomputed"] is None else {
        "median": sp["precomputed"]["median"], "p99": sp["precomputed"]["p99"],
        "late_fraction": sp["precomputed"]["late_fraction"], "spin_s": spin_s}
    return {"e2e_latency_us": e2e, "echo_floor_us": rt["echo"], "e2e_over_echo": _ratio(e2e, rt["echo"]),
            "e2e_latency_spin_us": e2e_spin, "echo_floor_spin_us": sp["echo"],
            "e2e_over_echo_spin": _ratio(e2e_spin, sp["echo"]), "loop": loop, "latency_modes": latency}


def bench_sim(duration_s: float = 10.0) -> dict:
    from sim_vehicle.testing import measure_lockstep_realtime_factor

    tmp = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    alone = measure_lockstep_realtime_factor(SCEN / "a.yaml", tmp / "alone", duration_s=duration_s)
    from companion.config import load_scenario
    from companion.lab.demo import DemoOptions, run_demo

    res = run_demo(DemoOptions(scenario_path=SCEN / "a.yaml", out_dir=tmp / "with"), load_scenario(SCEN / "a.yaml"))
    return {"sim_realtime_factor": {"alone": alone.get("realtime_factor"),
                                    "with_companion": res.summary["vehicle"].get("realtime_factor")}}


SECTIONS = {
    "controller": bench_controller,
    "qp": bench_qp,
    "ekf": bench_ekf,
    "loop": bench_loop,
    "sim": bench_sim,
}


def machine_info() -> dict:
    info = {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count()}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return info


def run(skip=(), quick: bool = False, progress=None) -> dict:
    """Every section not in ``skip``; ``progress(text)`` (if given) hears one line as each section starts and ends."""
    results: dict = {"machine": machine_info(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    todo = [n for n in SECTIONS if n not in skip]
    for i, (name, fn) in enumerate((n, SECTIONS[n]) for n in todo):
        log.info("bench: %s", name)
        if progress is not None:
            progress(f"companion bench: [{i + 1}/{len(todo)}] {name} ...")
        t0 = time.monotonic()
        if quick and name == "controller":
            r = fn(n_states=300)
        elif quick and name == "loop":
            r = fn(duration_s=3.0)
        elif quick and name == "qp":
            r = fn(max_problems=500, cvxpy_problems=50)
        elif quick and name == "sim":
            r = fn(duration_s=4.0)
        else:
            r = fn()
        r[f"{name}_bench_s"] = time.monotonic() - t0
        results.update(r)
        if progress is not None:
            progress(f"companion bench: [{i + 1}/{len(todo)}] {name} done in {r[f'{name}_bench_s']:.1f} s")
    return results


# ---- command line

def _loop_rows(L: list[str], title: str, loop: dict) -> None:
    """The loop-rate table: late steps and latency per control rate."""
    L.append(f"| {title} | late steps | late fraction | latency median / p99 µs |")
    L.append("|---|---|---|---|")
    for rate, s in loop.items():
        if "error" in s:
            L.append(f"| {rate} Hz | {s['error']} | | |")
            continue
        L.append(f"| {rate} Hz | {s['late_steps']} / {s['steps']} | {s['late_fraction']:.4f} | "
                 f"{_f(s['latency_us_median'])} / {_f(s['latency_us_p99'])} |")


def _f(v, nd=1) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if abs(v) < 1e-3 and v != 0.0:
            return f"{v:.1e}"
        return f"{v:.{nd}f}"
    return str(v)


def format_table(r: dict) -> str:
    L: list[str] = []
    m = r.get("machine", {})
    L.append(f"companion bench, {r.get('date')}, {m.get('cpu', '?')}, {m.get('cpus')} cpus, Python {m.get('python')}")
    L.append("")
    if "controller_step_us" in r:
        _table_controller(L, r)
    if "qp_backends" in r:
        _table_qp(L, r)
    if "ekf_step_us" in r:
        _table_ekf(L, r)
    if "latency_modes" in r:
        _table_latency(L, r)
    if "loop" in r and "latency_modes" not in r:
        _table_loop_legacy(L, r)
    if "latency_modes" in r and "loop" in r:
        _table_loop(L, r)
    if "sim_realtime_factor" in r:
        _table_sim(L, r)
    return "\n".join(L)


def _table_head(L: list[str], *cells: str) -> None:
    """A Markdown table's header row and its separator."""
    L.append("| " + " | ".join(cells) + " |")
    L.append("|" + "---|" * len(cells))


def _table_controller(L: list[str], r: dict) -> None:
    """The controller step and its growth with k."""
    _table_head(L, "controller step (near layout)", "median µs", "p99 µs", "fallback steps")
    for k, s in r["controller_step_us"].items():
        L.append(f"| k = {k} | {_f(s['median'])} | {_f(s['p99'])} | {s.get('fallback_steps')} / {s.get('steps')} |")
    L.append(f"| ratio median k=64 / k=1 | {_f(r.get('controller_k64_over_k1'), 2)} | | |")
    L.append("")
    g = r["controller_growth_us"]
    ks = list(next(iter(g.values())).keys())
    L.append("| growth: median µs (p99) | " + " | ".join(f"k = {k}" for k in ks) + " |")
    L.append("|---|" + "---|" * len(ks))
    for layout, row in g.items():
        L.append(f"| {layout} | " + " | ".join(f"{_f(row[k]['median'])} ({_f(row[k]['p99'])})" for k in ks) + " |")
    L.append("")


def _table_qp(L: list[str], r: dict) -> None:
    """The orientation QP per backend."""
    _table_head(L, "orientation QP alone", "median µs", "p99 µs", "max CBF residual", "unsolved / problems")
    for name, s in r["qp_backends"].items():
        if "skipped" in s:
            L.append(f"| {name} | skipped: {s['skipped']} | | | |")
            continue
        label = name + (" (default)" if name == r.get("qp_default_backend") else "")
        if name == "cvxpy":
            label += f" via {s.get('solver')}"
        L.append(f"| {label} | {_f(s['median_us'])} | {_f(s['p99_us'])} | {_f(s['max_residual'])} | "
                 f"{s['unsolved']} / {s['problems']} |")
    L.append(f"| ratio cvxpy / default (median) | {_f(r.get('qp_cvxpy_over_default'))} | | | |")
    L.append("")


def _table_ekf(L: list[str], r: dict) -> None:
    """The EKF step, updates and prepare() per path."""
    e = r["ekf_step_us"]
    _table_head(L, "EKF", "median µs", "p99 µs")
    L.append(f"| EKF step (predict + 2 updates, nothing prepared) | {_f(e['median'])} | {_f(e['p99'])} |")
    for name, label in (("filterpy", "filterpy update path"), ("precomputed", "precomputed gains")):
        u = (r.get("ekf_updates_us") or {}).get(name)
        pr = (r.get("ekf_prepare_us") or {}).get(name)
        if u:
            L.append(f"| position + attitude update after prepare(), {label} | {_f(u['median'])} | {_f(u['p99'])} |")
        if pr:
            L.append(f"| prepare() in idle time, {label} | {_f(pr['median'])} | {_f(pr['p99'])} |")
    if r.get("ekf_updates_filterpy_over_precomputed") is not None:
        L.append(f"| ratio filterpy / precomputed (updates, median) | {_f(r['ekf_updates_filterpy_over_precomputed'], 2)} | |")
    L.append("")


def _table_latency(L: list[str], r: dict) -> None:
    """Loopback latency per mode, with the echo floor."""
    _table_head(L, "loopback, 250 Hz: arrival -> setpoint sent", "median µs", "p99 µs", "late steps")
    titles = {"realtime": "real time, blocking in select (default link)", "spin": "real time, busy-polling",
              "lockstep": "lockstep, busy-polling"}
    for mode, m in r["latency_modes"].items():
        title = titles.get(mode, mode) + (f" (link.spin_s = {m.get('spin_s')})" if m.get("spin_s") else "")
        for name, label in (("precomputed", "companion, precomputed gains (default)"),
                            ("filterpy", "companion, filterpy update path")):
            s = m.get(name)
            if not s:
                L.append(f"| {title}: {label} | failed | | |")
                continue
            L.append(f"| {title}: {label} | {_f(s['median'])} | {_f(s['p99'])} | {s['late_steps']} / {s['steps']} |")
        e = m.get("echo") or {}
        L.append(f"| {title}: bare pymavlink echo (floor) | {_f(e.get('median'))} | {_f(e.get('p99'))} | |")
        L.append(f"| {title}: ratio precomputed / echo, filterpy / precomputed (median) | "
                 f"{_f(m.get('precomputed_over_echo'), 2)} | {_f(m.get('filterpy_over_precomputed'), 2)} | |")
    L.append("")


def _table_loop_legacy(L: list[str], r: dict) -> None:
    """Loopback latency of a results file without latency_modes (older JSON)."""
    e2e, echo = r.get("e2e_latency_us") or {}, r.get("echo_floor_us") or {}
    e2s, ecs = r.get("e2e_latency_spin_us") or {}, r.get("echo_floor_spin_us") or {}
    _table_head(L, "loopback, real time, 250 Hz: arrival -> setpoint sent", "median µs", "p99 µs")
    L.append(f"| companion, blocking in select (default) | {_f(e2e.get('median'))} | {_f(e2e.get('p99'))} |")
    L.append(f"| bare pymavlink echo, blocking (floor) | {_f(echo.get('median'))} | {_f(echo.get('p99'))} |")
    L.append(f"| ratio companion / echo (median) | {_f(r.get('e2e_over_echo'), 2)} | |")
    spin = e2s.get("spin_s", ecs.get("spin_s"))
    L.append(f"| companion, busy-polling (link.spin_s = {spin}) | {_f(e2s.get('median'))} | {_f(e2s.get('p99'))} |")
    L.append(f"| bare pymavlink echo, busy-polling (floor) | {_f(ecs.get('median'))} | {_f(ecs.get('p99'))} |")
    L.append(f"| ratio companion / echo, busy-polling (median) | {_f(r.get('e2e_over_echo_spin'), 2)} | |")
    L.append("")
    _loop_rows(L, "loop rate (default link)", r["loop"])
    if e2s:
        L.append(f"| 250 Hz, busy-polling | | {e2s.get('late_fraction', 0):.4f} | "
                 f"{_f(e2s.get('median'))} / {_f(e2s.get('p99'))} |")
    L.append("")


def _table_loop(L: list[str], r: dict) -> None:
    """The loop rate."""
    _loop_rows(L, "loop rate (default link, precomputed gains)", r["loop"])
    L.append("")


def _table_sim(L: list[str], r: dict) -> None:
    """The bundled vehicle's real-time factor."""
    s = r["sim_realtime_factor"]
    _table_head(L, "bundled vehicle, lockstep", "real-time factor")
    L.append(f"| alone (trivial client) | {_f(s.get('alone'))}x |")
    L.append(f"| with the companion flying (a) | {_f(s.get('with_companion'))}x |")


EXIT_CODES = {
    0: "measured (the figures are in OUT/summary.json; no figure is a pass/fail check)",
    1: "failure: an unexpected error",
    2: "usage: a bad command line",
    130: "SIGINT (Ctrl-C): stopped, nothing written",
}


def main(argv: list[str] | None = None) -> int:
    from companion.exit_codes import help_epilog

    p = argparse.ArgumentParser(prog="companion bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=help_epilog(EXIT_CODES))
    p.add_argument("--out", type=Path, default=Path("runs") / "bench", metavar="DIR",
                   help="write DIR/summary.json (every figure of the table) and DIR/table.md, as every command does "
                        "(default runs/bench)")
    p.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")
    p.add_argument("--skip", action="append", default=[], choices=sorted(SECTIONS), help="skip a section")
    p.add_argument("--quick", action="store_true", help="fewer samples (for a smoke run, not for the README)")
    p.add_argument("-v", "--verbose", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(message)s")
    results = run(skip=args.skip, quick=args.quick, progress=lambda text: print(text, file=sys.stderr, flush=True))
    table = format_table(results)
    print(table)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "summary.json").write_text(json.dumps(results, indent=2) + "\n")
        (args.out / "table.md").write_text(table + "\n")
        print(f"\nsummary: {args.out / 'summary.json'}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
        print(f"\nresults: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

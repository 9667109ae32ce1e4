"""``companion campaign --runs N [--workers K] [--cluster ADDR|local | --scheduler ADDR] [--margin M] [--seed S] --out DIR``:
fly N randomised loopback flights of scenario (a) under the default mismatch envelope (companion/lab/campaign.py)
and write DIR/runs.csv, DIR/campaign_summary.json and DIR/plots/ (clearance histogram, clearance vs mismatch,
counts). A progress bar goes to stderr.

Engines: a local process pool of K workers (default 2), or Dask distributed with --cluster (``local`` starts a
LocalCluster of K workers; otherwise a scheduler address such as tcp://10.0.0.5:8786, also given as
--scheduler, whose workers need this project at the same path and DIR on a shared file system; needs the
optional extra: pip install -e '.[distributed]'). A run flies in the worker's own process by default
(--spawn inproc: the vehicle and the companion on an in-memory MAVLink link, companion/lab/inproc.py), or as
two processes (--spawn fork|exec).

Exit codes: 0 every run flew without a collision, 1 a run collided or failed to fly, 2 usage, 3 configuration.

Monte Carlo campaign: N randomised loopback flights of scenario (a) under model mismatch and noise.

Each run is a real flight (``companion.lab.demo.run_demo``: the bundled vehicle and the companion as two
processes, lockstep); its safety figures come from the vehicle's ground truth. Run ``i`` of a campaign with
seed ``S`` draws everything from ``numpy.random.default_rng([S, i])``, so that the same (S, i) gives the same
vehicle, scenario and noise seed whatever the margin, the worker count or the engine: campaigns with
different ``--margin`` on the same seed fly the same draws.

The default mismatch envelope (:class:`Envelope`, documented field by field) widens every imperfection the
bundled vehicle can model: mass, inertia and thrust-scale mismatch, sensor noise (a scale on the shipped
1-sigma values) and constant biases, Ornstein-Uhlenbeck wind gusts, actuator delay, and the obstacle's
centre and radius and the start. Starts are resampled until the controller's own start check passes
(ĝ(0) ≥ 0, ĥ(0) > 0, σ's rules for the drawn radius) with a floor ``min_h0`` on ĥ(0) and the start at least
``min_start_clearance_m`` from the disk.

Runs go to a local ``concurrent.futures.ProcessPoolExecutor`` by default, or to a Dask distributed cluster
(``cluster="local"`` starts a ``LocalCluster``; any other string is a scheduler address). The worker function
:func:`fly_run` is the same either way; a remote cluster's workers need this project installed at the same
path and the campaign's output folder on a shared file system.
"""

from __future__ import annotations

import concurrent.futures as cf
import copy
import json
import logging
import math
import multiprocessing
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, TextIO

import numpy as np
import yaml
import argparse
from companion.exit_codes import ExitCode
from companion.lab.campaign_report import summarise, write_plots, write_runs_csv
from companion.resources import config_path

log = logging.getLogger(__name__)

BASE_SCENARIO = config_path("scenarios/a.yaml")
BASE_VEHICLE = config_path("vehicle.yaml")
BASE_CONTROLLER = config_path("controller.yaml")


@dataclass(frozen=True)
class Envelope:
    """The default mismatch envelope: every quantity is drawn uniformly in its interval, independently.

    Scales are true / nominal (the controller keeps the nominal model: m = 1 kg, J = 0.25 kg m², F_max = 40 N).
    """

    mass_scale: tuple[float, float] = (0.85, 1.15)  # ±15 % mass
    inertia_scale: tuple[float, float] = (0.8, 1.2)  # ±20 % inertia
    thrust_scale: tuple[float, float] = (0.9, 1.1)  # ±10 % thrust (a mis-calibrated thrust curve)
    noise_scale: tuple[float, float] = (0.5, 2.0)  # × the shipped sensor 1-sigma values (config/vehicle.yaml)
    position_bias_m: float = 0.02  # each axis in ±this
    velocity_bias_m_s: float = 0.02  # each axis in ±this
    angle_bias_rad: float = 0.01  # ±this
    angular_rate_bias_rad_s: float = 0.01  # ±this
    gust_std_n: tuple[float, float] = (0.0, 1.0)  # OU gust force std per axis (≈ 10 % of the weight at most)
    delay_s: tuple[float, float] = (0.0, 0.008)  # actuator delay, 0 to 2 control periods at 250 Hz
    obstacle_offset_m: float = 0.75  # the disk's centre in (3, 3) ± this, each axis
    radius_m: tuple[float, float] = (1.45, 1.8)  # σ1's rule k1 < (β − 1) b² needs b > 1.414 m with a.yaml's σ
    start_box_m: float = 1.0  # start x, y in ±this around the origin
    start_theta_rad: float = 0.3  # start attitude −π/2 ± this (on its side, as in (a))
    start_speed_m_s: float = 0.3  # start velocity each axis in ±this
    min_h0: float = 0.5  # resample until ĥ(0) ≥ this (the true start; the estimate differs by the bias)
    min_start_clearance_m: float = 0.3  # and the start is this far from the disk's surface
    max_draws: int = 1000  # give up (an error naming the run) after this many rejected starts


DEFAULT_ENVELOPE = Envelope()


@dataclass
class RunSpec:
    index: int
    campaign_seed: int
    run_dir: str
    margin: float
    params: dict[str, Any]
    keep_files: bool = False
    timeout_s: float = 180.0
    # "inproc": both sides in the worker's own process on an in-memory link (companion/lab/inproc.py; the same
    # ground truth as the two-process flight); "fork": the worker forks its already-imported interpreter for
    # each side of the run (companion/lab/spawn.py); "exec": a fresh interpreter for each, as `companion demo` does
    spawn: str = "inproc"


def _u(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _sym(rng: np.random.Generator, half: float) -> float:
    return float(rng.uniform(-half, half))


def draw_run(campaign_seed: int, index: int, env: Envelope = DEFAULT_ENVELOPE, controller_path: Path = BASE_CONTROLLER) -> dict[str, Any]:
    """The randomised parameters of run ``index`` (a flat dict; deterministic in (campaign_seed, index))."""
    from companion.config.controller import load_controller_config

    rng = np.random.default_rng([int(campaign_seed), int(index)])
    p: dict[str, Any] = {
        "mass_scale": _u(rng, env.mass_scale),
        "inertia_scale": _u(rng, env.inertia_scale),
        "thrust_scale": _u(rng, env.thrust_scale),
        "noise_scale": _u(rng, env.noise_scale),
        "bias_x_m": _sym(rng, env.position_bias_m),
        "bias_y_m": _sym(rng, env.position_bias_m),
        "bias_vx_m_s": _sym(rng, env.velocity_bias_m_s),
        "bias_vy_m_s": _sym(rng, env.velocity_bias_m_s),
        "bias_theta_rad": _sym(rng, env.angle_bias_rad),
        "bias_theta_rate_rad_s": _sym(rng, env.angular_rate_bias_rad_s),
        "gust_std_n": _u(rng, env.gust_std_n),
        "delay_s": _u(rng, env.delay_s),
        "vehicle_seed": int(rng.integers(1, 2**31 - 1)),
    }
    base = yaml.safe_load(BASE_SCENARIO.read_text())
    cfg = load_controller_config(controller_path)
    for draw in range(1, env.max_draws + 1):
        geo = {
            "obstacle_x_m": 3.0 + _sym(rng, env.obstacle_offset_m),
            "obstacle_y_m": 3.0 + _sym(rng, env.obstacle_offset_m),
            "radius_m": _u(rng, env.radius_m),
            "start_x_m": _sym(rng, env.start_box_m),
            "start_y_m": _sym(rng, env.start_box_m),
            "start_theta_rad": -math.pi / 2 + _sym(rng, env.start_theta_rad),
            "start_vx_m_s": _sym(rng, env.start_speed_m_s),
            "start_vy_m_s": _sym(rng, env.start_speed_m_s),
        }
        h0 = start_h0(base, geo, cfg)
        clear = math.hypot(geo["start_x_m"] - geo["obstacle_x_m"], geo["start_y_m"] - geo["obstacle_y_m"]) - geo["radius_m"]
        if h0 is not None and h0 >= env.min_h0 and clear >= env.min_start_clearance_m:
            p.update(geo)
            p["h0"] = h0
            p["start_draws"] = draw
            return p
    raise ValueError(f"run {index} (seed {campaign_seed}): no start with h_hat(0) >= {env.min_h0} in "
                     f"{env.max_draws} draws; widen the envelope's obstacle/start ranges")


def scenario_dict(base: dict, geo: dict) -> dict:
    d = copy.deepcopy(base)
    d["name"] = "a"
    d["description"] = "scenario (a) with a randomised disk and start (companion campaign)"
    d["initial_state"] = {
        "x_m": geo["start_x_m"], "y_m": geo["start_y_m"], "theta_rad": geo["start_theta_rad"],
        "vx_m_s": geo["start_vx_m_s"], "vy_m_s": geo["start_vy_m_s"], "theta_rate_rad_s": 0.0,
    }
    (ob,) = d["obstacles"]
    ob["center_m"] = [geo["obstacle_x_m"], geo["obstacle_y_m"]]
    ob["radius_m"] = geo["radius_m"]
    return d


def start_h0(base: dict, geo: dict, cfg) -> float | None:
    """min over obstacles of ĥ(0) at the drawn start, or None if the controller's start check refuses it."""
    from companion.control.controller import SequentialController, StartupError
    from companion.control.reference import obstacle_state_from_scenario

    scen = _scenario_from_dict(scenario_dict(base, geo))
    if scen is None:
        return None
    ctrl = SequentialController(cfg.model, cfg, [o.barrier for o in scen.obstacles])
    x0 = scen.initial_state.as_tuple()
    obs = [obstacle_state_from_scenario(o, 0.0) for o in scen.obstacles]
    try:
        ctrl.check_start(0.0, x0, obs)
    except StartupError:
        return None
    return min(t.h for t in ctrl.barrier_terms(x0, obs))


def _scenario_from_dict(d: dict):
    """Validate a scenario dict with the project's loader (through a YAML string; None if it refuses it)."""
    import tempfile

    from companion.config.errors import ConfigError
    from companion.config.scenario import load_scenario

    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=True) as fh:
        yaml.safe_dump(d, fh)
        fh.flush()
        try:
            return load_scenario(fh.name)
        except ConfigError:
            return None


def vehicle_dict(base: dict, p: dict) -> dict:
    d = copy.deepcopy(base)
    d.setdefault("mismatch", {}).update(
        {"mass_scale": p["mass_scale"], "inertia_scale": p["inertia_scale"], "thrust_scale": p["thrust_scale"]})
    d.setdefault("actuator", {})["delay_s"] = p["delay_s"]
    d.setdefault("wind", {})["gust_std_n"] = p["gust_std_n"]
    sens = d.setdefault("sensors", {})
    noise = sens.setdefault("noise", {})
    for k in ("position_m", "velocity_m_s", "angle_rad", "angular_rate_rad_s"):
        noise[k] = float(noise[k]) * p["noise_scale"]
    sens["bias"] = {
        "position_m": [p["bias_x_m"], p["bias_y_m"]],
        "velocity_m_s": [p["bias_vx_m_s"], p["bias_vy_m_s"]],
        "angle_rad": p["bias_theta_rad"],
        "angular_rate_rad_s": p["bias_theta_rate_rad_s"],
    }
    return d


def controller_dict(base: dict, margin: float) -> dict:
    d = copy.deepcopy(base)
    d["cbf"]["robust_margin"] = float(margin)
    return d


SPAWN_MODES = ("inproc", "fork", "exec")

# what a run's row holds besides its parameters (same order in runs.csv)
RESULT_KEYS = ["ok", "error", "min_clearance_m", "collided", "infeasible_steps", "fallback_steps",
               "unverified_steps", "failsafes", "final_error_m", "max_error_m", "exit_reason", "wall_time_s",
               "companion_exit_code", "aborted"]


def _raise_on_sigterm() -> None:
    """SIGTERM raises SystemExit in this process, so that run_demo stops its children on the way out."""
    import signal
    import threading

    def handler(signum, frame):
        raise SystemExit(128 + signum)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)


def fly_run(spec: RunSpec) -> dict[str, Any]:
    """Fly one run (in a worker process). Never raises for a failed flight: the row says what went wrong."""
    logging.basicConfig(level=logging.WARNING)
    _raise_on_sigterm()
    from companion.config.scenario import load_scenario
    from companion.lab.demo import DemoError, DemoOptions, run_demo

    out = Path(spec.run_dir)
    out.mkdir(parents=True, exist_ok=True)
    p = spec.params
    row: dict[str, Any] = {"index": spec.index, "seed": spec.campaign_seed, "margin": spec.margin, **p}
    try:
        scen_path, veh_path, ctl_path = _write_run_configs(out, p, spec.margin)
        scenario = load_scenario(scen_path)
        spawn = None
        if spec.spawn in ("fork", "inproc"):
            from companion.lab.spawn import fork_popen, preload

            preload()  # once per worker process: later calls find every module imported
            spawn = fork_popen
        opts = DemoOptions(scenario_path=scen_path, out_dir=out / "flight", seed=p["vehicle_seed"],
                           vehicle_config=veh_path, controller_config=ctl_path, timeout_s=spec.timeout_s,
                           spawn=spawn, plots=False, tlog=False,
                           # a watchdog abort (exit 7: the safe stop) is an outcome of the run, counted as such
                           allow_companion_failure=True)
        res = None
        if spec.spawn == "inproc":
            from companion.lab.inproc import run_inprocess

            res = run_inprocess(opts, scenario)
            if res.interrupted is not None:  # SIGINT/SIGTERM reached this worker: the campaign is stopping
                raise SystemExit(128 + int(res.interrupted))
        for attempt in range(2 if res is None else 0):  # a port taken between picking and binding it: one retry
            try:
                res = run_demo(opts, scenario)
                break
            except DemoError as exc:
                if attempt == 1 or "port" not in str(exc):
                    raise
        assert res is not None
        row.update(_result_row(res))
    except Exception as exc:  # a failed run is a result (counted and reported), not a campaign crash
        row.update({k: None for k in RESULT_KEYS})
        row.update({"ok": False, "error": f"{type(exc).__name__}: {exc}"[:2000], "collided": None})
    (out / "run.json").write_text(json.dumps(row, indent=1))
    if not spec.keep_files:
        # the per-run logs and plots are large (~2 MB); keep the configs, run.json and the summaries
        fl = out / "flight"
        for sub in ("plots",):
            shutil.rmtree(fl / sub, ignore_errors=True)
        for f in list(fl.glob("*/*.csv")):
            f.unlink(missing_ok=True)
    return row


def _write_run_configs(out: Path, params: dict[str, Any], margin: float) -> tuple[Path, Path, Path]:
    """The run's scenario, vehicle and controller files (the base files with this run's draw and margin)."""
    scen_path = out / "scenario.yaml"
    veh_path = out / "vehicle.yaml"
    ctl_path = out / "controller.yaml"
    scen_path.write_text(yaml.safe_dump(scenario_dict(yaml.safe_load(BASE_SCENARIO.read_text()), params)))
    veh_path.write_text(yaml.safe_dump(vehicle_dict(yaml.safe_load(BASE_VEHICLE.read_text()), params)))
    ctl_path.write_text(yaml.safe_dump(controller_dict(yaml.safe_load(BASE_CONTROLLER.read_text()), margin)))
    return scen_path, veh_path, ctl_path


def _result_row(res) -> dict[str, Any]:
    """A flown run's results (from the demo's merged summary: the truth's clearance and collisions)."""
    s = res.summary
    v = s.get("vehicle", {})
    return {
        "ok": True, "error": "",
        "min_clearance_m": s["min_clearance_m"], "collided": bool(s["collided"]),
        "infeasible_steps": int(s.get("infeasible_steps", 0)), "fallback_steps": int(s.get("fallback_steps", 0)),
        "unverified_steps": int(s.get("unverified_steps", 0)), "failsafes": int(v.get("failsafes", 0)),
        "final_error_m": s.get("final_error_m"), "max_error_m": s.get("max_error_m"),
        "exit_reason": s.get("exit_reason", ""), "wall_time_s": res.wall_time_s,
        "companion_exit_code": res.companion_exit, "aborted": res.companion_exit != 0,
    }


# -- progress -------------------------------------------------------------------------------------------
class Progress:
    """A one-line progress bar on a text stream (stderr by default): done/total, rate, ETA, counts."""

    def __init__(self, total: int, stream: TextIO | None = None, width: int = 30) -> None:
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.done = 0
        self.collisions = 0
        self.errors = 0
        self.t0 = time.monotonic()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.resumed = 0  # runs taken from the results file of an interrupted campaign

    @classmethod
    def resumed_from(cls, total: int, stream: TextIO | None, rows: list[dict]) -> "Progress":
        """A bar that starts with the runs ``rows`` already finished (a resumed campaign) counted in."""
        bar = cls(total, stream)
        bar.done = len(rows)
        bar.collisions = sum(int(bool(r.get("collided"))) for r in rows)
        bar.errors = sum(int(not r.get("ok")) for r in rows)
        bar.resumed = len(rows)
        return bar

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        n = int(round(frac * self.width))
        el = time.monotonic() - self.t0
        new = self.done - self.resumed
        per = el / new if new else float("nan")
        eta = per * (self.total - self.done) if new else float("nan")
        eta_s = f"{eta / 60:.1f} min" if math.isfinite(eta) else "?"
        return (f"[{'#' * n}{'.' * (self.width - n)}] {self.done}/{self.total} "
                f"{per:.2f} s/run ETA {eta_s} collisions {self.collisions} errors {self.errors}")

    def update(self, row: dict) -> None:
        self.done += 1
        self.collisions += int(bool(row.get("collided")))
        self.errors += int(not row.get("ok"))
        # a terminal gets one redrawn line; a file gets a line per run
        self.stream.write(("\r" if self._tty else "") + self.line() + ("" if self._tty else "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self._tty:
            self.stream.write("\n")
            self.stream.flush()


def _init_worker() -> None:
    from companion.lab.spawn import preload

    # A session of its own, as the demo gives each of its children: with the kernel's autogroup scheduling
    # (sched_autogroup_enabled, the default of most desktop and cloud kernels) CPU time is shared fairly between
    # sessions, so K workers in the campaign's one session would get one session's share between them. The
    # terminal's Ctrl-C then reaches only the campaign, which stops its workers (SIGTERM: each flight ends
    # with the companion's safe stop).
    try:
        os.setsid()
    except OSError:
        pass
    preload()


# -- engines --------------------------------------------------------------------------------------------
def _run_pool(specs: list[RunSpec], workers: int, on_row: Callable[[dict], None], deadline: float | None) -> None:
    ctx = multiprocessing.get_context("spawn")
    # each worker imports everything once (its initializer); its runs then fork from it
    ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker)
    try:
        # at most ``workers`` runs handed to the pool at a time: a run starts only when one finished, so that
        # a time budget stops exactly (only the runs flying at the deadline finish after it)
        todo = iter(specs)
        inflight: set[cf.Future] = set()
        started: list[int] = []

        def fill() -> None:
            # the first run always starts, however short the budget (on a loaded machine 10 ms pass anywhere)
            while len(inflight) < workers and (deadline is None or not started or time.monotonic() < deadline):
                spec = next(todo, None)
                if spec is None:
                    return
                inflight.add(ex.submit(fly_run, spec))
                started.append(spec.index)

        fill()
        while inflight:
            done, inflight = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
            for f in sorted(done, key=lambda f: f.result()["index"]):
                on_row(f.result())
            fill()
    except BaseException:
        # interrupted (Ctrl-C, SIGTERM): no new runs; each worker stops its flight's two processes and exits
        procs = list(getattr(ex, "_processes", {}).values())
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.terminate()
        for p in procs:
            p.join(timeout=30)
        raise
    ex.shutdown(wait=True)


def _run_dask(specs: list[RunSpec], workers: int, cluster: str, on_row: Callable[[dict], None],
              deadline: float | None) -> dict:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise RuntimeError("--cluster needs Dask distributed: pip install -e '.[distributed]'") from None
    local = None
    if cluster == "local":
        local = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(local)
    else:
        client = Client(cluster)
    try:
        info = {"engine": "dask", "scheduler": client.scheduler.address,
                "workers": len(client.scheduler_info().get("workers", {}))}
        # as many runs in flight as the cluster has workers (at least ``workers``); none starts after the deadline
        slots = max(workers, int(info["workers"]))
        todo = iter(specs)
        seq = as_completed()
        started: list[int] = []
        n_in = 0

        def fill() -> None:
            nonlocal n_in
            while n_in < slots and (deadline is None or not started or time.monotonic() < deadline):
                spec = next(todo, None)
                if spec is None:
                    return
                started.append(spec.index)
                seq.add(client.submit(fly_run, spec, pure=False, key=f"fly_run-{spec.campaign_seed}-{spec.index}-{id(specs)}"))
                n_in += 1

        fill()
        while n_in:
            f = next(seq)
            n_in -= 1
            on_row(f.result())
            fill()
        return info
    finally:
        client.close()
        if local is not None:
            local.close()


# -- the campaign ---------------------------------------------------------------------------------------
RESULTS_FILE = "runs.jsonl"


def _campaign_header(seed: int, margin: float, env: Envelope, runs: int) -> dict:
    # what decides every run's draw and flight: a resumed campaign must match it
    return {"campaign": {"seed": seed, "margin": margin, "envelope": asdict(env), "runs_requested": runs}}


def read_results(path: Path) -> tuple[dict | None, dict[int, dict]]:
    """The header and the finished rows (by index) of a results file; a torn last line is ignored."""
    header, rows = None, {}
    if not path.exists():
        return None, rows
    with open(path) as fh:
        for n, line in enumerate(fh):
            try:
                obj = json.loads(line)
            except ValueError:
                continue  # the line being written when the campaign was killed
            if n == 0 and "campaign" in obj:
                header = obj
            elif isinstance(obj, dict) and "index" in obj:
                rows[int(obj["index"])] = obj
    return header, rows


def _check_resumable(path: Path, header: dict | None, want: dict) -> None:
    if header is None:
        raise ValueError(f"{path}: no campaign header on its first line; it cannot be resumed")
    have, w = header["campaign"], json.loads(json.dumps(want["campaign"]))  # as read back (tuples are lists)
    for key in ("seed", "margin", "envelope"):
        if have.get(key) != w[key]:
            raise ValueError(f"{path}: cannot resume: it was flown with {key} = {have.get(key)!r}, "
                             f"this campaign has {key} = {w[key]!r}")


# About 60 lines, 12 of them its docstring: the campaign in order (checks, resume, fly, summary), each part a call.
def run_campaign(out_dir: Path, runs: int, *, seed: int = 1, margin: float = 0.0, workers: int = 2,
                 cluster: str | None = None, env: Envelope = DEFAULT_ENVELOPE, keep_files: bool = False,
                 progress_stream: TextIO | None = None, timeout_s: float = 180.0,
                 time_budget_s: float | None = None, resume: bool = False, spawn: str = "inproc") -> dict:
    """Fly ``runs`` randomised runs; write DIR/runs.csv, DIR/campaign_summary.json and DIR/plots/*.png.

    Every finished run is appended to DIR/runs.jsonl as it comes in (its first line names the campaign's
    seed, margin and envelope). With ``resume``, the runs already in that file are kept and only the
    missing indices fly, so an interrupted campaign continues where it stopped; without it, an existing
    results file is an error (nothing is overwritten).

    With ``time_budget_s``, no run starts after that many seconds: the table holds the runs that finished
    (with one worker, indices 0..k−1, so that campaigns on the same seed compare run by run)."""
    _raise_on_sigterm()
    _check_campaign_args(runs, workers, margin, spawn)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = out_dir / RESULTS_FILE
    header = _campaign_header(seed, margin, env, runs)
    old_header, done = read_results(results)
    if done or old_header is not None:
        if not resume:
            raise ValueError(f"{results} already holds {len(done)} finished runs: pass --resume to continue that "
                             f"campaign, or choose another --out")
        _check_resumable(results, old_header, header)
    else:
        done = {}
    specs = [RunSpec(i, seed, str(out_dir / "runs" / f"{i:04d}"), margin, draw_run(seed, i, env),
                     keep_files, timeout_s, spawn) for i in range(runs) if i not in done]
    rows: list[dict] = [r for i, r in done.items() if i < runs]
    bar = Progress.resumed_from(runs, progress_stream, rows)
    t0 = time.monotonic()
    deadline = None if time_budget_s is None else t0 + float(time_budget_s)
    # one JSON line per finished run as it comes in: an interrupted campaign keeps every finished run
    partial = _open_results(results, old_header, header)

    def on_row(row: dict) -> None:
        rows.append(row)
        partial.write(json.dumps(row) + "\n")
        partial.flush()
        os.fsync(partial.fileno())
        bar.update(row)

    try:
        if not specs:
            engine = {"engine": "none (every run was already in the results file)", "workers": 0}
        elif cluster is None:
            engine = {"engine": "process_pool", "workers": workers, "spawn": spawn}
            _run_pool(specs, workers, on_row, deadline)
        else:
            engine = _run_dask(specs, workers, cluster, on_row, deadline)
            engine["spawn"] = spawn
    finally:
        partial.close()
        bar.close()
    wall = time.monotonic() - t0
    rows.sort(key=lambda r: r["index"])
    extra = {"runs": len(rows), "runs_requested": runs, "runs_resumed": len(done),
             "runs_flown_now": len(rows) - len(done), "time_budget_s": time_budget_s, "seed": seed,
             "margin": margin, "envelope": asdict(env), "engine": engine}
    return _write_summary(out_dir, rows, extra, wall, margin)


def _write_summary(out_dir: Path, rows: list[dict], extra: dict, wall: float, margin: float) -> dict:
    """DIR/runs.csv, DIR/campaign_summary.json (written before the plots, then again with their paths), the plots."""
    flown = extra["runs_flown_now"]
    write_runs_csv(out_dir / "runs.csv", rows)
    summary = summarise(rows)
    summary.update({**extra, "wall_time_s": wall, "wall_time_per_run_s": wall / max(1, flown),
                    "runs_per_s": flown / wall if wall > 0 else None})
    (out_dir / "campaign_summary.json").write_text(json.dumps(summary, indent=2))
    summary["plots"] = [str(p) for p in write_plots(out_dir / "plots", rows, margin)]
    (out_dir / "campaign_summary.json").write_text(json.dumps(summary, indent=2))
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))  # every command's record: OUT/summary.json
    return summary


def _check_campaign_args(runs: int, workers: int, margin: float, spawn: str) -> None:
    if runs < 1:
        raise ValueError(f"runs = {runs}: must be >= 1")
    if workers < 1:
        raise ValueError(f"workers = {workers}: must be >= 1")
    if not (math.isfinite(margin) and margin >= 0.0):
        raise ValueError(f"margin = {margin}: must be finite and >= 0")
    if spawn not in SPAWN_MODES:
        raise ValueError(f"spawn = {spawn!r}: must be one of {', '.join(SPAWN_MODES)}")


def _open_results(results: Path, old_header: dict | None, header: dict):
    """The results file opened for appending, one JSON line per finished run: a new file starts with the
    campaign's header line; a resumed one whose last line was torn (a killed campaign) gets that line ended."""
    new_file = old_header is None
    if not new_file and results.read_bytes()[-1:] not in (b"", b"\n"):
        with open(results, "a") as fh:
            fh.write("\n")  # the torn line of a killed campaign ends here: the next row starts on its own line
    partial = open(results, "a")
    if new_file:
        partial.write(json.dumps(header) + "\n")
        partial.flush()
    return partial


# ---- command line

EXIT_CODES = {
    ExitCode.OK: "every run flew without a collision (ground truth)",
    ExitCode.FAILURE: "a run collided or failed to fly, or the engine failed",
    ExitCode.USAGE: "usage: a bad command line, or a results file that does not match (without --resume)",
    ExitCode.CONFIG: "configuration: a file is invalid",
    ExitCode.INTERRUPTED: "SIGINT (Ctrl-C): the finished runs are in OUT/runs.jsonl (--resume flies the rest)",
}


def build_parser() -> argparse.ArgumentParser:
    from companion.exit_codes import help_epilog

    p = argparse.ArgumentParser(prog="companion campaign", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=help_epilog(EXIT_CODES))
    p.add_argument("--runs", type=int, required=True, help="number of runs (>= 1)")
    p.add_argument("--workers", type=int, default=2, help="parallel runs (default 2: each run is two processes)")
    p.add_argument("--cluster", default=None, help="Dask distributed: 'local' (a LocalCluster) or a scheduler address")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="Dask distributed: a running cluster's scheduler, e.g. tcp://10.0.0.5:8786 (= --cluster ADDR)")
    p.add_argument("--margin", type=float, default=0.0, help="cbf.robust_margin for every run (>= 0, units of ĥ̇)")
    p.add_argument("--seed", type=int, default=1, help="campaign seed: run i draws from default_rng([seed, i])")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--keep-files", action="store_true", help="keep each run's CSV logs and plots (~2 MB a run)")
    p.add_argument("--timeout", type=float, default=180.0, help="wall-clock limit per run (s, default 180)")
    p.add_argument("--time-budget", type=float, default=None,
                   help="start no run after this many seconds; the table holds the runs that finished")
    p.add_argument("--resume", action="store_true",
                   help="continue the campaign whose DIR/runs.jsonl is there: fly only the runs it lacks")
    p.add_argument("--spawn", choices=SPAWN_MODES, default="inproc",
                   help="how a run flies: inproc (default: the vehicle and the companion in the worker's own "
                        "process on an in-memory MAVLink link, the same ground truth as two processes), fork "
                        "(two processes forked from the worker: imports paid once per worker) or exec (two fresh "
                        "interpreters, as companion demo)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def format_table(s: dict) -> str:
    """The short human table of a campaign (companion/cli/report.py's layout); the record is OUT/summary.json."""
    from companion.cli.report import fmt_value, format_rows

    c = s["min_clearance_m"]
    return format_rows(f"campaign: {s['runs']} of {s['runs_requested']} runs, margin {s['margin']:g}, seed {s['seed']}, "
                       f"{s['engine']['engine']}", [
        ("flew / failed to fly", f"{s['runs_ok']} / {s['runs_failed']}", ""),
        ("collisions (truth)", s["collisions"], ""),
        ("min clearance (truth), min/p5/median",
         f"{fmt_value(c['min'])} / {fmt_value(c['p5'])} / {fmt_value(c['median'])}", "m"),
        ("infeasible steps (runs)", f"{s['infeasible_steps_total']} ({s['runs_with_infeasible_steps']})", ""),
        ("fallback steps", s["fallback_steps_total"], ""),
        ("failsafes", s["failsafes_total"], ""),
        ("flown now / from the results file", f"{s['runs_flown_now']} / {s['runs_resumed']}", ""),
        ("wall time (per run)", f"{s['wall_time_s']:.0f} ({s['wall_time_per_run_s']:.2f})", "s"),
    ])


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.runs < 1:
        print(f"companion campaign: --runs {args.runs}: must be >= 1", file=sys.stderr)
        return ExitCode.USAGE
    if args.scheduler is not None:
        if args.cluster is not None:
            print(f"companion campaign: --scheduler {args.scheduler} and --cluster {args.cluster}: give one",
                  file=sys.stderr)
            return ExitCode.USAGE
        args.cluster = args.scheduler
    if args.workers < 1:
        print(f"companion campaign: --workers {args.workers}: must be >= 1", file=sys.stderr)
        return ExitCode.USAGE
    if not (math.isfinite(args.margin) and args.margin >= 0.0):
        print(f"companion campaign: --margin {args.margin}: must be finite and >= 0 (units of ĥ̇)", file=sys.stderr)
        return ExitCode.USAGE
    if not (args.timeout > 0.0):
        print(f"companion campaign: --timeout {args.timeout}: must be > 0 s", file=sys.stderr)
        return ExitCode.USAGE
    if args.time_budget is not None and not (args.time_budget > 0.0):
        print(f"companion campaign: --time-budget {args.time_budget}: must be > 0 s", file=sys.stderr)
        return ExitCode.USAGE
    from companion.config.errors import ConfigError

    try:
        s = run_campaign(args.out, args.runs, seed=args.seed, margin=args.margin, workers=args.workers,
                         cluster=args.cluster, keep_files=args.keep_files, timeout_s=args.timeout,
                         time_budget_s=args.time_budget, resume=args.resume, spawn=args.spawn)
    except ConfigError as exc:
        print(f"companion campaign: {exc}", file=sys.stderr)
        return ExitCode.CONFIG
    except ValueError as exc:  # an existing results file without --resume, or one that does not match
        print(f"companion campaign: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    except RuntimeError as exc:
        print(f"companion campaign: {exc}", file=sys.stderr)
        return ExitCode.FAILURE
    except KeyboardInterrupt:
        _, done = read_results(args.out / RESULTS_FILE)
        print(f"\ncompanion campaign: interrupted; {len(done)} finished runs are in {args.out / RESULTS_FILE}: "
              f"the same command with --resume flies the rest", file=sys.stderr)
        return ExitCode.INTERRUPTED
    print(format_table(s))
    print(f"  summary: {args.out / 'summary.json'}\n  runs:    {args.out / 'runs.csv'}\n  plots:   {args.out / 'plots'}")
    if s["failed_runs"]:
        print(json.dumps(s["failed_runs"][:5], indent=1), file=sys.stderr)
    return ExitCode.OK if (s["collisions"] == 0 and s["runs_failed"] == 0) else ExitCode.FAILURE

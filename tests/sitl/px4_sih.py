"""Opt-in SITL harness: the companion against real PX4 (SIH quadx, PX4's built-in simulator), judged on SIH's
own ground truth (HIL_STATE_QUATERNION), never on PX4's or the companion's estimate.

One flight (:func:`fly_once`):
1. a network namespace of its own with only ``lo`` up (``ip netns add``; everything runs in it through
   ``ip netns exec``), so that nothing PX4 binds on 0.0.0.0 is reachable from outside;
2. PX4 started in an empty working directory (fresh parameters) as ``sihsim_quadx``, on the first free
   instance N (PX4's lock files in /tmp are shared by all namespaces); wait for "Ready for takeoff";
3. the world process (tests/sitl/sitl_world.py: truth and GCS recorder, moving-obstacle sender);
4. MIS_TAKEOFF_ALT = the scenario's start height, ``commander takeoff``, wait until the truth is there and the
   hold has come to rest (README: "wait until the hold has settled");
5. ``companion fly`` against PX4's onboard link (UDP 14540 + N);
6. judge on the truth: clearance to every obstacle (moving ones at the positions that were sent), |lateral|,
   final error at the end of the mission;
7. always: every process group killed, the namespace deleted.

Needs root (``ip netns``), the PX4 build directory (``PX4_SITL_BUILD``: .../PX4-Autopilot/build/px4_sitl_default)
and pymavlink. Repeated flights with a table: ``python3 tests/sitl/px4_sih.py --runs 10 --scenario ...``.
"""

from __future__ import annotations

import argparse
import csv
import fcntl
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
WORLD = Path(__file__).resolve().parent / "sitl_world.py"
DEFAULT_CONTROLLER = ROOT / "config" / "controller.yaml"  # companion fly's default --controller-config
EARTH_RADIUS_M = 6371000.0  # PX4's CONSTANTS_RADIUS_OF_EARTH (map projection)


class HarnessError(RuntimeError):
    pass


@dataclass
class FlightOptions:
    build: Path
    scenario: Path
    companion_config: Path = ROOT / "config" / "companion_px4.yaml"
    controller_config: Path = ROOT / "config" / "controller.yaml"
    airframe: Path = ROOT / "config" / "airframes" / "px4_sih_quadx.yaml"
    settle_s: float = 3.0  # after reaching the take-off height
    # then until the hold is at rest on the truth: moved less than rest_max_move_m in each axis over the last
    # rest_window_s (at most rest_timeout_s; then flown anyway, with a note)
    rest_window_s: float = 2.0
    rest_max_move_m: float = 0.05
    rest_timeout_s: float = 30.0
    fly_timeout_s: float = 180.0
    params: dict = field(default_factory=dict)  # extra PX4 parameters set before take-off
    # PX4 parameters in effect from boot, for those that need a reboot (e.g. EKF2_HGT_REF): PX4 is booted once
    # in the fresh working directory, they are set (PX4 saves them there), PX4 is shut down and booted again
    boot_params: dict = field(default_factory=dict)
    # the indoor external-vision configuration (docs/sitl-px4.md): the world process sends the truth plus
    # ev_noise_m of white noise as a motion-capture ODOMETRY, and PX4 fuses it instead of GNSS / baro / mag
    ev: bool = False
    ev_noise_m: float = 0.005
    # real-time priority (SCHED_FIFO) for PX4 and the companion's loop, as on a vehicle whose autopilot has a CPU
    # of its own: PX4 under ``chrt -f rt_priority``, ``companion fly --rt-priority rt_priority + 1``; 0: off
    rt_priority: int = 0


# EKF2 set up for an external-vision (motion-capture) source instead of GNSS, baro and mag; every one needs a
# reboot or is read at EKF2's start (src/modules/ekf2/params_external_vision.yaml, module.yaml,
# params_gnss.yaml, params_barometer.yaml, params_magnetometer.yaml of the PX4 tree)
EV_BOOT_PARAMS = {
    "EKF2_EV_CTRL": 15,  # horizontal and vertical position, 3D velocity, yaw
    "EKF2_HGT_REF": 3,  # vision
    "EKF2_GPS_CTRL": 0,
    "EKF2_BARO_CTRL": 0,
    "EKF2_MAG_TYPE": 5,  # none
    "EKF2_EV_DELAY": 0.0,
    "EKF2_EVP_NOISE": 0.01,  # lower bounds of the reported variances (m, rad, m/s)
    "EKF2_EVA_NOISE": 0.01,
    "EKF2_EVV_NOISE": 0.05,
}


@dataclass
class FlightResult:
    run_dir: str
    exit_code: int | None
    instance: int = -1
    truth_samples: int = 0
    min_clearance_m: float | None = None
    min_clearance_mission_m: float | None = None
    max_abs_lateral_m: float | None = None
    final_error_m: float | None = None
    start_up_truth_m: float | None = None
    start_up_px4_m: float | None = None
    hover_updates: int | None = None
    hover_final: float | None = None
    companion_summary: dict = field(default_factory=dict)
    note: str = ""
    min_height_m: float | None = None
    hit_ground: bool | None = None
    load_avg_1min: float | None = None  # the machine's load when the companion started (real time: it matters)
    rest_wait_s: float | None = None  # how long after settle_s the hold took to come to rest


# ------------------------------------------------------------------------------------------ processes


def _run(cmd: list[str], timeout: float = 30.0, check: bool = True, **kw) -> subprocess.CompletedProcess:
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    if check and p.returncode != 0:
        raise HarnessError(f"{' '.join(cmd)}: exit {p.returncode}: {p.stderr.strip() or p.stdout.strip()}")
    return p


def _kill_group(proc: subprocess.Popen | None, grace_s: float = 5.0) -> None:
    """SIGTERM the process group, wait, then SIGKILL it (the group of a process started with its own session)."""
    if proc is None:
        return
    for sig, wait in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=wait)
            break
        except subprocess.TimeoutExpired:
            continue
    try:  # children left in the group after the leader exited
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def free_instance(limit: int = 16) -> int:
    """The first PX4 instance whose lock (/tmp/px4_lock-N, flock) nobody holds."""
    import socket

    for n in range(limit):
        sock_path = Path(tempfile.gettempdir()) / f"px4-sock-{n}"
        if sock_path.exists():  # a server answering there holds the instance (PX4 checks this, not only the lock)
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as so:
                try:
                    so.connect(str(sock_path))
                    continue
                except OSError:
                    pass
        path = Path(tempfile.gettempdir()) / f"px4_lock-{n}"
        if not path.exists():
            return n
        try:
            with open(path, "r+") as f:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                fcntl.flock(f, fcntl.LOCK_UN)
            return n
        except OSError:
            continue
    raise HarnessError(f"no free PX4 instance below {limit}")


def _wait_for(pred, timeout_s: float, what: str, poll_s: float = 0.2):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(poll_s)
    raise HarnessError(f"timed out after {timeout_s:g} s waiting for {what}")


class Netns:
    """A network namespace with only lo up; deleted on exit."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __enter__(self) -> "Netns":
        _run(["ip", "netns", "add", self.name])
        _run(["ip", "netns", "exec", self.name, "ip", "link", "set", "lo", "up"])
        links = _run(["ip", "netns", "exec", self.name, "ip", "-o", "link"]).stdout
        names = [ln.split(":")[1].strip().split("@")[0] for ln in links.splitlines() if ln.strip()]
        if names != ["lo"]:
            self.__exit__()
            raise HarnessError(f"namespace {self.name} has interfaces {names}, expected only lo")
        return self

    def cmd(self, *args: str) -> list[str]:
        return ["ip", "netns", "exec", self.name, *args]

    def __exit__(self, *exc) -> None:
        _run(["ip", "netns", "delete", self.name], check=False)


# ------------------------------------------------------------------------------------------ one flight


def _derived_companion_config(src: Path, instance: int, dst: Path) -> dict:
    data = yaml.safe_load(src.read_text())
    if data.get("base"):  # an override file: its base is named relative to the file it is in
        data["base"] = str((Path(src).resolve().parent / data["base"]).resolve())
    if instance:
        data["link"]["connect"] = f"udpin:127.0.0.1:{14540 + instance}"
        data["link"]["target_system"] = instance + 1
        data["link"]["source_system"] = instance + 1
    dst.write_text(yaml.safe_dump(data, sort_keys=False))
    return data


def _rel(path) -> str:
    """``path`` relative to the repository root when it is inside it (companion fly runs there), as the README
    writes it."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(ROOT))
    except ValueError:
        return str(p)


def _truth_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


class Truth:
    """HIL_STATE_QUATERNION rows as NED (m) from the first sample (the vehicle on the ground at boot)."""

    def __init__(self, rows: list[dict]) -> None:
        rows = [r for r in rows if r.get("alt_mm") not in (None, "")]
        if not rows:
            raise HarnessError("no ground-truth sample recorded")
        lat0 = int(rows[0]["lat_e7"]) * 1e-7
        lon0 = int(rows[0]["lon_e7"]) * 1e-7
        alt0 = int(rows[0]["alt_mm"]) * 1e-3
        k = math.radians(1.0) * EARTH_RADIUS_M
        self.wall = [float(r["wall_s"]) for r in rows]
        self.n = [(int(r["lat_e7"]) * 1e-7 - lat0) * k for r in rows]
        self.e = [(int(r["lon_e7"]) * 1e-7 - lon0) * k * math.cos(math.radians(lat0)) for r in rows]
        self.up = [int(r["alt_mm"]) * 1e-3 - alt0 for r in rows]

    def plane(self, heading_rad: float, offset_m: float) -> list[tuple[float, float, float, float]]:
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        return [(w, n * c + e * s, u, -n * s + e * c - offset_m) for w, n, e, u in zip(self.wall, self.n, self.e, self.up)]


def _at_rest(truth: Truth, window_s: float, max_move_m: float) -> bool:
    """The truth moved less than ``max_move_m`` north, east and up over the last ``window_s`` (and covers it)."""
    w = truth.wall
    if not w or w[-1] - w[0] < window_s:
        return False
    i = _bisect1(w, w[-1] - window_s)
    return all(max(a[i:]) - min(a[i:]) < max_move_m for a in (truth.n, truth.e, truth.up))


def _gcs(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


class Px4Clock:
    """PX4's time_boot_ms on the wall clock, from the ATTITUDE samples of the GCS link. SIH's clock does not
    run at exactly the wall's rate (a few % apart under load), so one offset does not do: the offset at a
    time is the least-delayed (smallest wall − time_boot_ms/1000) of the samples within ±``window_s``."""

    def __init__(self, gcs: list[dict], window_s: float = 0.5) -> None:
        pts = sorted((int(r["time_boot_ms"]) / 1000.0, float(r["wall_s"])) for r in gcs if r["kind"] == "ATTITUDE")
        if not pts:
            raise HarnessError("no ATTITUDE on the GCS link: cannot place the mission on the wall clock")
        self.tb = [p[0] for p in pts]
        self.off = [p[1] - p[0] for p in pts]
        self.window_s = window_s

    def wall(self, t_boot_s: float) -> float:
        lo = _bisect1(self.tb, t_boot_s - self.window_s)
        hi = max(lo + 1, _bisect1(self.tb, t_boot_s + self.window_s))
        return t_boot_s + min(self.off[max(0, min(lo, len(self.off) - 1)):hi])


def _bisect1(seq: list[float], v: float) -> int:
    lo, hi = 0, len(seq)
    while lo < hi:
        mid = (lo + hi) // 2
        if seq[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


def judge(run_dir: Path, scenario_path: Path, companion_cfg: dict) -> dict:
    """Safety and tracking figures on the truth (see the module docstring)."""
    sys.path.insert(0, str(ROOT))
    from sim_vehicle.config import load_scenario_world

    world = load_scenario_world(scenario_path)
    plane = companion_cfg.get("plane", {}) or {}
    h, off = float(plane.get("heading_rad", 0.0)), float(plane.get("offset_m", 0.0))
    truth = Truth(_truth_rows(run_dir / "world" / "truth.csv"))
    pts = truth.plane(h, off)
    gcs = _gcs(run_dir / "world" / "gcs.csv")
    clock = Px4Clock(gcs)
    with open(run_dir / "fly" / "steps.csv", newline="") as f:
        steps = list(csv.DictReader(f))
    if not steps:
        raise HarnessError("the companion logged no step")
    tb0 = int(steps[0]["time_boot_ms"]) / 1000.0 - float(steps[0]["t_s"])  # mission time 0 on PX4's clock
    t0_wall = clock.wall(tb0)
    t_end = min(float(steps[-1]["t_s"]), world.duration_s)
    end_wall = clock.wall(tb0 + t_end)
    last_wall = clock.wall(int(steps[-1]["time_boot_ms"]) / 1000.0)
    # moving obstacles: the centres that were sent (wall clock), as NED -> plane
    sent: dict[str, list[tuple[float, float, float]]] = {}
    op = run_dir / "world" / "obstacles.csv"
    if op.exists():
        c, s = math.cos(h), math.sin(h)
        with open(op, newline="") as f:
            for r in csv.DictReader(f):
                n_, e_ = float(r["north_m"]), float(r["east_m"])
                sent.setdefault(r["id"], []).append((float(r["wall_s"]), n_ * c + e_ * s, -float(r["down_m"])))

    def centre(o, w: float) -> tuple[float, float] | None:
        if o.kind == "static":
            return o.center_m
        seq = sent.get(o.id)
        if not seq:
            return None
        lo = max(0, min(len(seq) - 1, _bisect(seq, w)))
        return seq[lo][1], seq[lo][2]

    clear_all, clear_mission, lat_max = math.inf, math.inf, 0.0
    during = [p for p in pts if t0_wall <= p[0] <= last_wall + 1.0]
    for w, x, y, lat in during:
        for o in world.obstacles:
            cc = centre(o, w)
            if cc is None:
                continue
            d = math.hypot(x - cc[0], y - cc[1]) - o.radius_m
            clear_all = min(clear_all, d)
            if w <= end_wall:
                clear_mission = min(clear_mission, d)
        if w <= end_wall:
            lat_max = max(lat_max, abs(lat))
    # final error: the truth at mission end against the reference there
    sys.path.insert(0, str(ROOT))
    from companion.config.scenario import load_scenario
    from companion.control.reference import reference_from_scenario

    ref = reference_from_scenario(load_scenario(scenario_path).reference)
    rx, ry = ref.sample(t_end).position_m
    near = min(pts, key=lambda p: abs(p[0] - end_wall))
    # PX4's altitude estimate against the truth at mission start
    lpn = [r for r in gcs if r["kind"] == "LPN"]
    up_px4 = None
    if lpn:
        r0 = min(lpn, key=lambda r: abs(float(r["wall_s"]) - t0_wall))
        up_px4 = -float(r0["c"])
    p0 = min(pts, key=lambda p: abs(p[0] - t0_wall))
    ground = world.ground_y_m if world.ground_y_m is not None else 0.0
    min_up = min((p[2] for p in during), default=None)
    return {
        "min_height_m": min_up,
        # the truth came within 0.2 m of the ground after mission start (a fall: SIH's ground is its origin)
        "hit_ground": min_up is not None and min_up < ground + 0.2,
        "truth_samples": len(pts),
        "min_clearance_m": clear_all if during else None,
        "min_clearance_mission_m": clear_mission if during else None,
        "max_abs_lateral_m": lat_max,
        "final_error_m": math.hypot(near[1] - rx, near[2] - ry),
        "start_up_truth_m": p0[2],
        "start_up_px4_m": up_px4,
    }


def _bisect(seq, w):
    lo, hi = 0, len(seq)
    while lo < hi:
        mid = (lo + hi) // 2
        if seq[mid][0] < w:
            lo = mid + 1
        else:
            hi = mid
    return lo


def fly_once(opts: FlightOptions, run_dir: Path) -> FlightResult:
    """One flight from a fresh PX4 start; every process and the namespace are gone when it returns."""
    run_dir = Path(run_dir)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    (run_dir / "px4-wd").mkdir(parents=True)
    (run_dir / "world").mkdir()
    build = Path(opts.build)
    px4_bin = build / "bin" / "px4"
    if not px4_bin.exists():
        raise HarnessError(f"{px4_bin}: no PX4 binary (PX4_SITL_BUILD must be .../build/px4_sitl_default)")
    from companion.config.scenario import load_scenario

    scenario = load_scenario(opts.scenario)
    start_up_m = float(scenario.initial_state.y_m)
    instance = free_instance()
    ccfg_path = run_dir / "companion.yaml"
    ccfg = _derived_companion_config(Path(opts.companion_config), instance, ccfg_path)
    ctl_path = Path(opts.controller_config)  # as shipped: fly runs at the companion file's control rate
    result = FlightResult(str(run_dir), None, instance)
    env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim")
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    px4 = world = None
    booted: list[subprocess.Popen] = []  # every PX4 started for this flight (boot for parameters, flight)
    log_px4 = open(run_dir / "px4.log", "w")
    log_world = open(run_dir / "world.log", "w")
    ns_name = f"cpx4-{os.getpid()}-{instance}"
    try:
        with Netns(ns_name) as ns:
            client = lambda name, *a: ns.cmd(str(build / "bin" / f"px4-{name}"), "--instance", str(instance), *a)  # noqa: E731

            def _boot(log, ready="Ready for takeoff"):
                rt = ["chrt", "-f", str(opts.rt_priority)] if opts.rt_priority else []
                p = subprocess.Popen(ns.cmd(*rt, str(px4_bin), "-d", "-i", str(instance), str(build / "etc")),
                                     cwd=run_dir / "px4-wd", env=env, stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
                booted.append(p)  # known to the clean-up before it is ready (a SIGTERM while waiting)
                path = Path(log.name)
                _wait_for(lambda: p.poll() is not None or ready in path.read_text(), 90.0, f"PX4 '{ready}'")
                if p.poll() is not None:
                    raise HarnessError(f"PX4 exited {p.returncode} at start; see {path}")
                return p

            boot_params = {**(EV_BOOT_PARAMS if opts.ev else {}), **opts.boot_params}
            if boot_params:
                with open(run_dir / "px4-boot1.log", "w") as log1:
                    px4 = _boot(log1)
                    for name, value in boot_params.items():
                        _run(client("param", "set", name, str(value)), env=env)
                    _run(client("param", "save"), env=env)
                    _run(client("shutdown"), env=env, check=False)
                    try:
                        px4.wait(timeout=20)
                    except subprocess.TimeoutExpired:
                        pass
                    _kill_group(px4)
            # with EV, EKF2 has no position before the world process sends it: PX4 is ready once booted
            px4 = _boot(log_px4, "Startup script returned successfully" if opts.ev else "Ready for takeoff")
            shown = [_run(client("param", "show", name), env=env, check=False).stdout for name in boot_params]
            (run_dir / "px4-boot-params.txt").write_text("".join(shown))
            plane = ccfg.get("plane", {}) or {}
            world = subprocess.Popen(
                ns.cmd(sys.executable, str(WORLD), "--instance", str(instance), "--out", str(run_dir / "world"),
                       "--scenario", str(opts.scenario), "--plane-heading-rad", str(plane.get("heading_rad", 0.0)),
                       "--plane-offset-m", str(plane.get("offset_m", 0.0)),
                       *(["--ev", "--ev-noise-m", str(opts.ev_noise_m)] if opts.ev else [])),
                env=env, stdout=log_world, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
            truth_csv = run_dir / "world" / "truth.csv"
            _run(client("mavlink", "stream", "-u", str(19450 + instance), "-s", "HIL_STATE_QUATERNION", "-r", "100"),
                 env=env)
            _wait_for(lambda: len(_truth_rows(truth_csv)) > 5, 30.0, "ground truth on the SIH link")
            if opts.ev:  # EKF2 aligns on the vision stream first; PX4 says so
                _wait_for(lambda: "Ready for takeoff" in Path(log_px4.name).read_text(), 90.0,
                          "PX4 'Ready for takeoff' on external vision")
            for name, value in {"MIS_TAKEOFF_ALT": start_up_m, **opts.params}.items():
                _run(client("param", "set", name, str(value)), env=env)
            _wait_for(lambda: _run(client("commander", "takeoff"), env=env, check=False).returncode == 0
                      and True, 30.0, "commander takeoff accepted", poll_s=2.0)

            def _up():
                rows = _truth_rows(truth_csv)
                return rows and Truth(rows).up[-1] > start_up_m - 0.3

            _wait_for(_up, 60.0, f"truth height {start_up_m - 0.3:.1f} m after take-off")
            time.sleep(opts.settle_s)
            # README: wait until the hold has settled. PX4's hold still drifted at 0.15-0.25 m/s sideways 6 s
            # after reaching the height (docs/sitl-px4.md, session 6); the companion starts from a vehicle at rest
            t_wait = time.monotonic()
            try:
                _wait_for(lambda: _at_rest(Truth(_truth_rows(truth_csv)), opts.rest_window_s, opts.rest_max_move_m),
                          opts.rest_timeout_s, f"the hold at rest (moved < {opts.rest_max_move_m:g} m in every axis "
                          f"over {opts.rest_window_s:g} s, truth)")
            except HarnessError as exc:  # fly anyway and say so: the flight is judged as it is
                result.note = f"{exc}; flown anyway"
            result.rest_wait_s = time.monotonic() - t_wait
            # the README's command: the shipped files as they are (a derived copy only for another PX4 instance's
            # port; the controller file only when it is not the default)
            fly_cfg = ccfg_path if instance else Path(opts.companion_config)
            ctl = [] if ctl_path.resolve() == DEFAULT_CONTROLLER.resolve() else ["--controller-config", str(ctl_path)]
            fly_cmd = ns.cmd(sys.executable, "-m", "companion", "fly", "--config", _rel(fly_cfg), *ctl,
                             "--airframe", _rel(opts.airframe),
                             "--scenario", _rel(opts.scenario), "--out", str(run_dir / "fly"),
                             *(["--rt-priority", str(opts.rt_priority + 1)] if opts.rt_priority else []))
            (run_dir / "fly-command.txt").write_text(" ".join(fly_cmd) + "\n")
            result.load_avg_1min = os.getloadavg()[0]
            with open(run_dir / "fly.log", "w") as lf:
                fly = subprocess.Popen(fly_cmd, env=env, stdout=lf, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, start_new_session=True, cwd=ROOT)
                try:
                    result.exit_code = fly.wait(timeout=opts.fly_timeout_s)
                except subprocess.TimeoutExpired:
                    result.note = f"companion fly still running after {opts.fly_timeout_s:g} s: killed"
                finally:
                    _kill_group(fly)
            time.sleep(1.0)  # a second of PX4's hold after the companion left, in the truth
    finally:
        _kill_group(world)
        if px4 is not None and px4.poll() is None:
            _run([str(build / "bin" / "px4-shutdown"), "--instance", str(instance)], check=False, timeout=10, env=env)
        for p in booted:
            _kill_group(p)
        log_px4.close()
        log_world.close()
        _run(["ip", "netns", "delete", ns_name], check=False)  # already gone unless __exit__ did not run
    try:
        summ = json.loads((run_dir / "fly" / "summary.json").read_text())
        result.companion_summary = summ
        tm = summ.get("thrust_map") or {}
        result.hover_updates = tm.get("estimator_updates")
        result.hover_final = tm.get("hover_thrust_final")
    except (OSError, ValueError):
        pass
    try:
        for k, v in judge(run_dir, Path(opts.scenario), ccfg).items():
            setattr(result, k, v)
    except (HarnessError, OSError, KeyError, ValueError) as exc:
        result.note = (result.note + "; " if result.note else "") + f"judge: {exc}"
    (run_dir / "result.json").write_text(json.dumps(asdict(result), indent=1, default=str))
    return result


# ------------------------------------------------------------------------------------------ CLI


def table(out: Path) -> str:
    """A markdown table of the flights under ``out`` (their result.json), and min / median of the clearance."""
    rows = []
    for f in sorted(out.glob("run*/result.json")):
        rows.append(json.loads(f.read_text()))

    def fmt(v, spec=".3f"):
        return "-" if v is None else format(v, spec)

    lines = ["| run | exit | min clearance (m) | max abs lateral (m) | final error (m) | PX4 - truth height at t=0 (m) "
             "| hover updates | hover final | hit ground | load |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        dz = (None if r.get("start_up_px4_m") is None or r.get("start_up_truth_m") is None
              else r["start_up_px4_m"] - r["start_up_truth_m"])
        lines.append(f"| {Path(r['run_dir']).name} | {r['exit_code']} | {fmt(r.get('min_clearance_m'))} | "
                     f"{fmt(r.get('max_abs_lateral_m'))} | {fmt(r.get('final_error_m'))} | {fmt(dz, '+.2f')} | "
                     f"{r.get('hover_updates')} | {fmt(r.get('hover_final'))} | {'yes' if r.get('hit_ground') else 'no'} | {fmt(r.get('load_avg_1min'), '.1f')} |")
    cl = sorted(r["min_clearance_m"] for r in rows if r.get("min_clearance_m") is not None)
    if cl:
        med = cl[len(cl) // 2] if len(cl) % 2 else 0.5 * (cl[len(cl) // 2 - 1] + cl[len(cl) // 2])
        lines.append(f"\n{len(rows)} flights, exit 0 in {sum(r['exit_code'] == 0 for r in rows)}; min clearance "
                     f"min {cl[0]:.3f} m, median {med:.3f} m")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="fly a scenario against PX4 SIH N times, each from a fresh start")
    p.add_argument("--build", default=os.environ.get("PX4_SITL_BUILD"), help="PX4 build dir (PX4_SITL_BUILD)")
    p.add_argument("--scenario", default=str(ROOT / "config" / "scenarios" / "a_sitl.yaml"))
    p.add_argument("--config", default=str(ROOT / "config" / "companion_px4.yaml"))
    p.add_argument("--controller-config", default=str(ROOT / "config" / "controller.yaml"))
    p.add_argument("--airframe", default=str(ROOT / "config" / "airframes" / "px4_sih_quadx.yaml"))
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--px4-param", action="append", default=[], metavar="NAME=VALUE",
                   help="PX4 parameter in effect from boot (int or float), e.g. EKF2_HGT_REF=0; repeatable")
    p.add_argument("--ev-mocap", action="store_true",
                   help="the indoor external-vision configuration: the truth (+ --ev-noise-m) as motion capture, "
                        "EKF2 fusing it instead of GNSS / baro / mag (a configuration of its own: docs/sitl-px4.md)")
    p.add_argument("--ev-noise-m", type=float, default=0.005)
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="PX4 under chrt -f N and the companion with --rt-priority N+1 (SCHED_FIFO); 0: off")
    p.add_argument("--out", default=str(ROOT / "runs" / "sitl-px4"))
    p.add_argument("--table", action="store_true", help="print the table of the flights already in --out; fly none")
    p.add_argument("--rejudge", action="store_true", help="with --table: judge the recorded flights again first")
    a = p.parse_args(argv)
    if a.table and a.rejudge:
        for f in sorted(Path(a.out).glob("run*/result.json")):
            r = json.loads(f.read_text())
            try:
                r.update(judge(f.parent, Path(a.scenario), yaml.safe_load((f.parent / "companion.yaml").read_text())))
            except (HarnessError, OSError, KeyError, ValueError) as exc:
                r["note"] = (r.get("note") or "") + f"; rejudge: {exc}"
            f.write_text(json.dumps(r, indent=1, default=str))
    if a.table:
        print(table(Path(a.out)))
        return 0
    # SIGTERM unwinds like Ctrl-C, so that every flight's clean-up (process groups, namespace) runs
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if not a.build:
        p.error("--build or PX4_SITL_BUILD is required")
    boot = {}
    for item in a.px4_param:
        name, _, v = item.partition("=")
        boot[name] = float(v) if any(ch in v for ch in ".eE") else int(v)
    opts = FlightOptions(Path(a.build), Path(a.scenario), Path(a.config), Path(a.controller_config), Path(a.airframe),
                         boot_params=boot, ev=a.ev_mocap, ev_noise_m=a.ev_noise_m, rt_priority=a.rt_priority)
    rows = []
    for k in range(a.runs):
        try:
            r = fly_once(opts, Path(a.out) / f"run{k:02d}")
        except HarnessError as exc:  # the harness could not fly (PX4 did not start, no take-off): recorded, go on
            r = FlightResult(str(Path(a.out) / f"run{k:02d}"), None, note=f"harness: {exc}")
        rows.append(r)
        print(json.dumps({kk: vv for kk, vv in asdict(r).items() if kk != "companion_summary"}, default=str), flush=True)
    return 0 if all(r.exit_code == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())

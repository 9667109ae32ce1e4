"""Opt-in harness: one `companion fly` against ArduCopter SITL, judged on SITL's own ground truth.

    python3 tests/sitl/ardupilot.py --ap ARDUPILOT_SITL_BUILD --run RUNDIR [--mavproxy] [--scenario ...]

Outside a network namespace it creates one (``ip netns add``, only ``lo`` up), re-runs itself inside it with
``ip netns exec`` and always deletes it (and kills the inner run's process group) afterwards. Inside, for
every flight, with fresh parameters (``-w``):

1. ``arducopter --model quad`` (+ frame, 3 kg) in RUNDIR/sitl, TCP 5760 (SERIAL0) without waiting for a client;
2. a recorder on TCP 5763 (SERIAL2): SIM_STATE (SITL's truth: attitude, lat/lon/alt, NED velocity) and
   SIMSTATE, LOCAL_POSITION_NED (the EKF's estimate, beside it), ATTITUDE (for time_boot_ms), HEARTBEAT,
   EKF_STATUS_REPORT, asked for with MAV_CMD_SET_MESSAGE_INTERVAL; the EKF origin from GPS_GLOBAL_ORIGIN.
   Truth is expressed in the EKF's local frame (north/east/up from that origin): RUNDIR/truth.csv;
3. on 5760: GUID_OPTIONS (8 unless --guid-options), ATC_ANGLE_BOOST 0, GUIDED, arm (retried until the EKF
   has a position, ~40 s after start), take off to 3 m (truth), RC sticks centred through UDP 5501 (SITL's
   default throttle 1000 means full descent in LOITER), LOITER; then the link is closed;
4. ``companion fly`` on TCP 5760 directly, or through ``mavproxy.py --out udp:127.0.0.1:14551`` with the
   companion on ``udpin:127.0.0.1:14551``; optionally SIGTERM / SIGSTOP sent to it at a mission time;
5. a few seconds more of truth after the companion ended (what the autopilot does then), then every process
   group is killed. RUNDIR/result.json holds the exit code and the truth figures.

No third-party code is copied here; it talks to SITL with pymavlink only.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
HOME = "-35.363261,149.165230,584,353"  # ArduPilot's usual SITL home (CMAC)
M_PER_E7_DEG = 0.011131884502145034  # metres per 1e-7 degree of latitude (ArduPilot's flat-earth scale)
RC_CENTRED = (1500, 1500, 1500, 1500, 1800, 1000, 1000, 1800)  # SITL's defaults, throttle (ch 3) centred
MODE_GUIDED, MODE_LOITER = 4, 5
# MAVProxy with only the modules a user needs to prepare the flight (param set, mode, arm): its default list
# (wp, fence, rally, terrain, ftp, log, ...) handles every forwarded message in Python too (docs, section 4.2)
MAVPROXY_MODULES = ("--default-modules", "param,mode,arm")


def resolve_build(path: str | os.PathLike) -> tuple[Path, Path]:
    """(arducopter binary, ArduPilot tree) from the binary, the build/sitl folder or the tree itself."""
    p = Path(path).expanduser().resolve()
    for binary in (p, p / "bin" / "arducopter", p / "build" / "sitl" / "bin" / "arducopter"):
        if binary.is_file() and os.access(binary, os.X_OK):
            tree = binary.parents[3]
            if (tree / "Tools" / "autotest" / "default_params" / "copter.parm").is_file():
                return binary, tree
    raise FileNotFoundError(f"no arducopter binary (build/sitl/bin/arducopter) with its ArduPilot tree at {p}")


def _mav():
    from pymavlink import mavutil  # imported late: the module must load (for --help, skips) without it

    return mavutil


def _connect_tcp(port: int, timeout_s: float, log):
    mavutil = _mav()
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        try:
            m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190,
                                           retries=0, autoreconnect=False)
            return m
        except OSError as exc:
            last = exc
            time.sleep(0.5)
    raise RuntimeError(f"TCP {port}: no connection within {timeout_s:g} s ({last})")


def _interval(m, msg_id: int, hz: float) -> None:
    m.mav.command_long_send(1, 1, 511, 0, float(msg_id), 1e6 / hz, 0, 0, 0, 0, 0)


class Recorder(threading.Thread):
    """SIM_STATE (truth) and the EKF's LOCAL_POSITION_NED on TCP 5763, written as rows of truth.csv."""

    FIELDS = ["wall_s", "time_boot_ms", "north_m", "east_m", "up_m", "vn_m_s", "ve_m_s", "vd_m_s", "roll_rad",
              "pitch_rad", "yaw_rad", "ekf_x_m", "ekf_y_m", "ekf_z_m", "mode", "armed"]

    def __init__(self, out: Path, log, rate_hz: float = 50.0, scenario: str | None = None) -> None:
        super().__init__(daemon=True)
        self.out, self.log, self.rate_hz = out, log, rate_hz
        self.movers = _movers(scenario)  # the scenario's moving obstacles, streamed on this link (see _stream)
        self.mission_t0_ms: int | None = None  # the streamer's mission time 0: the first GUIDED HEARTBEAT seen
        # after the companion started (the harness's own take-off uses GUIDED too: not that one)
        self.companion_started = threading.Event()
        self.stop = threading.Event()
        self.origin: tuple[int, int, float] | None = None  # lat e7, lon e7, alt m
        self.latest: dict | None = None
        self.mode: int | None = None
        self.armed = False
        self.ever_armed = False
        self.counts: dict[str, int] = {}
        self.first_wall: dict[str, float] = {}
        self.last_wall: dict[str, float] = {}
        self.ekf_status: dict | None = None
        self.statustexts: list[str] = []
        self.rows = 0
        self.error: str | None = None

    def rate(self, name: str) -> float | None:
        n = self.counts.get(name, 0)
        if n < 2:
            return None
        return (n - 1) / max(self.last_wall[name] - self.first_wall[name], 1e-9)

    def run(self) -> None:
        try:
            self._run()
        except Exception as exc:  # reported in result.json
            self.error = repr(exc)
            self.log(f"recorder: {exc!r}")

    def _run(self) -> None:
        m = _connect_tcp(5763, 60.0, self.log)
        boot_ms = 0
        lpn = (math.nan, math.nan, math.nan)
        next_req = 0.0
        ofh = (self.out.parent / "obstacles.csv").open("w", newline="") if self.movers else None
        ow = csv.writer(ofh) if ofh else None
        if ow:
            ow.writerow(["wall_s", "t_mission_s", "id", "time_boot_ms", "north_m", "east_m", "down_m"])
        with self.out.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.FIELDS)
            while not self.stop.is_set():
                now = time.monotonic()
                if now >= next_req:  # (re)ask until the streams and the origin are there
                    next_req = now + 2.0
                    if self.rate("SIM_STATE") is None or self.counts.get("SIM_STATE", 0) < 10:
                        for mid in (108, 164, 32, 30):
                            _interval(m, mid, self.rate_hz)
                        _interval(m, 193, 5.0)
                    if self.origin is None:
                        m.mav.command_long_send(1, 1, 512, 0, 49.0, 0, 0, 0, 0, 0, 0)
                msg = m.recv_match(blocking=True, timeout=0.2)
                if msg is None:
                    continue
                t = msg.get_type()
                if msg.get_srcSystem() != 1 or t == "BAD_DATA":
                    continue
                wall = time.monotonic()
                self.counts[t] = self.counts.get(t, 0) + 1
                self.first_wall.setdefault(t, wall)
                self.last_wall[t] = wall
                if t == "ATTITUDE":
                    boot_ms = msg.time_boot_ms
                    if self.movers:
                        self._stream(m, boot_ms, ow)
                elif t == "LOCAL_POSITION_NED":
                    lpn = (msg.x, msg.y, msg.z)
                elif t == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    self.mode = msg.custom_mode
                    if self.mode == MODE_GUIDED and self.mission_t0_ms is None and self.movers and boot_ms \
                            and self.companion_started.is_set():
                        self.mission_t0_ms = boot_ms
                        self.log(f"obstacles move from time_boot_ms {boot_ms} (GUIDED seen)")
                    self.armed = bool(msg.base_mode & 128)
                    self.ever_armed |= self.armed
                elif t == "GPS_GLOBAL_ORIGIN" and self.origin is None:
                    self.origin = (msg.latitude, msg.longitude, msg.altitude / 1000.0)
                    self.log(f"EKF origin {self.origin}")
                elif t == "EKF_STATUS_REPORT":
                    self.ekf_status = {"flags": msg.flags, "velocity_variance": msg.velocity_variance,
                                       "pos_horiz_variance": msg.pos_horiz_variance,
                                       "pos_vert_variance": msg.pos_vert_variance}
                elif t == "STATUSTEXT":
                    self.statustexts.append(msg.text)
                    self.log(f"STATUSTEXT {msg.text}")
                elif t == "SIM_STATE" and self.origin is not None:
                    lat0, lon0, alt0 = self.origin
                    north = (msg.lat_int - lat0) * M_PER_E7_DEG
                    east = (msg.lon_int - lon0) * M_PER_E7_DEG * math.cos(math.radians(lat0 * 1e-7))
                    up = msg.alt - alt0
                    self.latest = {"north_m": north, "east_m": east, "up_m": up, "time_boot_ms": boot_ms}
                    w.writerow([f"{wall:.4f}", boot_ms, f"{north:.4f}", f"{east:.4f}", f"{up:.4f}",
                                f"{msg.vn:.4f}", f"{msg.ve:.4f}", f"{msg.vd:.4f}", f"{msg.roll:.5f}",
                                f"{msg.pitch:.5f}", f"{msg.yaw:.5f}", f"{lpn[0]:.4f}", f"{lpn[1]:.4f}",
                                f"{lpn[2]:.4f}", self.mode, int(self.armed)])
                    self.rows += 1
        if ofh:
            ofh.close()
        m.close()

    def _stream(self, m, boot_ms: int, ow) -> None:
        """Each moving obstacle's LOCAL_POSITION_NED from its own system id (component 196), stamped with the
        vehicle's time_boot_ms, frozen at its mission-time-0 position until GUIDED is seen after the companion
        started, then moving in mission time (as the PX4 harness's world does). ArduPilot forwards these broadcast messages to the companion's
        channel (MAVLink routing: a message without a target goes to every channel a system was heard on).
        Every position sent is a row of obstacles.csv (the truth analysis uses them)."""
        moving = self.mission_t0_ms is not None
        t = (boot_ms - self.mission_t0_ms) / 1000.0 if moving else 0.0
        for o, enc in self.movers:
            mx, my = o.motion_x, o.motion_y
            north, up = mx.position(t), my.position(t)
            vx, vy = (mx.velocity(t), my.velocity(t)) if moving else (0.0, 0.0)
            msg = enc.local_position_ned_encode(boot_ms & 0xFFFFFFFF, north, 0.0, -up, vx, 0.0, -vy)
            m.write(msg.pack(enc))
            ow.writerow([f"{time.monotonic():.4f}", f"{t:.4f}", o.id, boot_ms, f"{north:.4f}", "0.0000",
                         f"{-up:.4f}"])


def _movers(scenario: str | None) -> list:
    """(obstacle, MAVLink encoder as its sysid / compid 196) for the scenario's moving obstacles (plane at heading
    0, offset 0: the companion_ardupilot.yaml plane)."""
    if not scenario:
        return []
    sys.path.insert(0, str(REPO))
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mav2
    from sim_vehicle.config import load_scenario_world

    return [(o, mav2.MAVLink(None, srcSystem=int(o.mavlink_sysid), srcComponent=196))
            for o in load_scenario_world(scenario).obstacles if o.kind == "moving"]


class Control:
    """The take-off sequence on TCP 5760 (pymavlink), closed before the companion connects."""

    def __init__(self, log) -> None:
        self.log = log
        self.m = _connect_tcp(5760, 60.0, log)
        self.m.wait_heartbeat(timeout=30)

    def _ack(self, cmd: int, timeout_s: float) -> int | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.m.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.log(f"control STATUSTEXT {msg.text}")
            elif msg.command == cmd:
                return msg.result
        return None

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(1, 1, cmd, 0, *p)
        return self._ack(cmd, timeout_s)

    def set_param(self, name: str, value: float, int32: bool = True) -> float:
        ptype = 6 if int32 else 9
        for _ in range(5):
            self.m.mav.param_set_send(1, 1, name.encode(), float(value), ptype)
            msg = self.m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2.0)
            while msg is not None and msg.param_id != name:
                msg = self.m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2.0)
            if msg is not None and abs(msg.param_value - value) < 1e-6:
                self.log(f"param {name} = {msg.param_value:g}")
                return msg.param_value
        raise RuntimeError(f"PARAM_SET {name} {value} not confirmed")

    def mode(self, number: int, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.command(176, 1.0, float(number))
            hb = self.m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.5)
            if hb is not None and hb.custom_mode == number:
                return
        raise RuntimeError(f"mode {number} not confirmed within {timeout_s:g} s")

    def close(self) -> None:
        self.m.close()


def probe_rates(m, rates_hz: list[float], log, window_s: float = 4.0) -> list[dict]:
    """Ask for ATTITUDE and LOCAL_POSITION_NED at each rate (SET_MESSAGE_INTERVAL) and count what arrives over
    ``window_s`` of vehicle time (their time_boot_ms), after 1 s to settle."""
    out = []
    for hz in rates_hz:
        for mid in (30, 32):
            m.mav.command_long_send(1, 1, 511, 0, float(mid), 1e6 / hz, 0, 0, 0, 0, 0)
        acks = []
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            msg = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if msg is not None and msg.command == 511:
                acks.append(msg.result)
        stamps: dict[str, list[int]] = {"ATTITUDE": [], "LOCAL_POSITION_NED": []}
        t_end = time.monotonic() + window_s + 2.0
        while time.monotonic() < t_end:
            msg = m.recv_match(type=["ATTITUDE", "LOCAL_POSITION_NED"], blocking=True, timeout=0.1)
            if msg is None:
                continue
            st = stamps[msg.get_type()]
            st.append(msg.time_boot_ms)
            if st[-1] - st[0] >= window_s * 1000.0 and all(len(v) > 1 for v in stamps.values()):
                break
        row = {"requested_hz": hz, "acks": acks}
        for name, st in stamps.items():
            row[name] = (len(st) - 1) / ((st[-1] - st[0]) / 1000.0) if len(st) > 1 and st[-1] > st[0] else None
            gaps = [b - a for a, b in zip(st, st[1:])]
            row[name + "_max_gap_ms"] = max(gaps) if gaps else None
        log(f"rate probe {row}")
        out.append(row)
    return out


def centre_rc() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(struct.pack("<8H", *RC_CENTRED), ("127.0.0.1", 5501))


def _rel(path: str | os.PathLike) -> str:
    """A path as the README writes it: relative to the repository when it is inside it."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(REPO))
    except ValueError:
        return str(p)


# The README's MAVProxy route ("Pointing it at PX4 or ArduPilot"); the harness adds only MAVPROXY_HEADLESS
MAVPROXY_ROUTE = ("mavproxy.py", "--master", "tcp:127.0.0.1:5760", "--out", "udp:127.0.0.1:14551",
                  "--streamrate", "-1", *MAVPROXY_MODULES)
# no terminal here (stdin is /dev/null) and the telemetry log in the run folder: console and log place only,
# nothing of what MAVProxy forwards or requests
MAVPROXY_HEADLESS = ("--daemon", "--non-interactive")


def mavproxy_command(state_dir: str | os.PathLike) -> list[str]:
    return [*MAVPROXY_ROUTE, *MAVPROXY_HEADLESS, "--state-basedir", str(state_dir)]


def fly_command(config: str, airframe: str, scenario: str, out: str, mavproxy: bool = False,
                rate_hz: float | None = None, controller_config: str | None = None) -> list[str]:
    """The README's ``companion fly`` command for ArduPilot: ``--config --airframe --scenario --out`` and,
    through MAVProxy, ``--connect udpin:127.0.0.1:14551 --set control.rate_hz=R`` added (fly runs at the
    companion file's control.rate_hz; the controller file's is for ``companion simulate`` only). Direct TCP
    uses the file's ``link.connect`` (tcp:127.0.0.1:5760). ``controller_config``: only when not fly's default."""
    cmd = ["companion", "fly", "--config", _rel(config), "--airframe", _rel(airframe), "--scenario", _rel(scenario),
           "--out", out]
    if controller_config is not None:
        cmd += ["--controller-config", _rel(controller_config)]
    if mavproxy:
        cmd += ["--connect", "udpin:127.0.0.1:14551"]
    if rate_hz is not None:
        cmd += ["--set", f"control.rate_hz={rate_hz:g}"]
    return cmd


def _start_height(scenario: Path) -> float:
    """The scenario's initial height above the ground: where the companion expects to find the vehicle."""
    import yaml

    sc = yaml.safe_load(scenario.read_text())
    return float(sc["initial_state"]["y_m"]) - float(sc.get("world", {}).get("ground_y_m", 0.0))


def _wait(cond, timeout_s: float, step_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step_s)
    return bool(cond())


def _kill_group(p: subprocess.Popen | None, log, name: str) -> None:
    if p is None or p.poll() is not None:
        return
    for sig, wait_s in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            return
        try:
            p.wait(wait_s)
            log(f"{name} (pgid {p.pid}) ended: {p.returncode}")
            return
        except subprocess.TimeoutExpired:
            continue


# ------------------------------------------------------------------------------------------------ analysis
def analyse(run: Path, scenario_path: Path) -> dict:
    """Truth figures over the mission window, from truth.csv and the companion's steps.csv (time_boot_ms)."""
    sys.path.insert(0, str(REPO))
    from companion.config import load_scenario
    from companion.control.reference import reference_from_scenario

    scn = load_scenario(scenario_path)
    ref_of = reference_from_scenario(scn.reference)
    steps = run / "companion" / "steps.csv"
    out: dict = {}
    rows = list(csv.DictReader((run / "truth.csv").open())) if (run / "truth.csv").exists() else []
    out["truth_rows"] = len(rows)
    t0_ms = None
    if steps.exists():
        with steps.open() as fh:
            for r in csv.DictReader(fh):
                t0_ms = int(r["time_boot_ms"]) - round(1000.0 * float(r["t_s"]))
                break
    out["mission_t0_ms"] = t0_ms
    if t0_ms is None or not rows:
        return out
    dur = float(scn.duration_s)
    obs = [(float(o.center_m[0]), float(o.center_m[1]), float(o.radius_m)) for o in scn.obstacles
           if o.kind == "static"]
    ground = float(scn.ground_y_m)
    mission = []
    after = []
    for r in rows:
        t = (int(r["time_boot_ms"]) - t0_ms) / 1000.0
        x, y, lat = float(r["north_m"]), float(r["up_m"]), float(r["east_m"])
        rec = (t, x, y, lat, r)
        if 0.0 <= t <= dur:
            mission.append(rec)
        elif t > dur:
            after.append(rec)
    if not mission:
        return out
    movers = _streamed_movers(run, scn)  # id -> (radius, sorted [(time_boot_ms, north, up)])
    clear = []
    for t, x, y, lat, r in mission:
        c = [math.hypot(x - ox, y - oy) - rad for ox, oy, rad in obs]
        for rad, track in movers.values():  # where the streamed obstacle was at this truth row's vehicle time
            _, on, ou = _at(track, int(r["time_boot_ms"]))
            c.append(math.hypot(x - on, y - ou) - rad)
        c.append(y - ground)
        clear.append(min(c))
    srt = sorted(clear)
    last = mission[-1]
    goal = ref_of.sample(last[0]).position_m  # the reference at the last sample's time (a setpoint: its point)
    ekf_dev = [math.hypot(float(r["ekf_x_m"]) - x, -float(r["ekf_z_m"]) - y) for _, x, y, _, r in mission
               if r["ekf_x_m"] != "nan"]
    out.update({
        "mission_rows": len(mission),
        "mission_span_s": mission[-1][0] - mission[0][0],
        "min_clearance_m": srt[0],
        "median_clearance_m": srt[len(srt) // 2],
        "max_abs_lateral_m": max(abs(m[3]) for m in mission),
        "final_error_m": math.hypot(last[1] - goal[0], last[2] - goal[1]),
        "max_tracking_error_m": max(math.hypot(m[1] - ref_of.sample(m[0]).position_m[0],
                                               m[2] - ref_of.sample(m[0]).position_m[1]) for m in mission),
        "final_t_s": last[0],
        "final_truth": {"north_m": last[1], "up_m": last[2], "east_m": last[3]},
        "max_abs_pitch_rad": max(abs(float(m[4]["pitch_rad"])) for m in mission),
        "max_abs_roll_rad": max(abs(float(m[4]["roll_rad"])) for m in mission),
        "ekf_vs_truth_max_m": max(ekf_dev) if ekf_dev else None,
        "ekf_vs_truth_final_m": ekf_dev[-1] if ekf_dev else None,
    })
    if after:
        out["after"] = {
            "span_s": after[-1][0] - after[0][0],
            "modes": sorted({a[4]["mode"] for a in after}),
            "max_drift_m": max(math.hypot(a[1] - last[1], a[2] - last[2]) for a in after),
            "min_up_m": min(a[2] for a in after),
            "max_abs_pitch_rad": max(abs(float(a[4]["pitch_rad"])) for a in after),
            "last": {"north_m": after[-1][1], "up_m": after[-1][2], "armed": after[-1][4]["armed"]},
        }
    return out


def _streamed_movers(run: Path, scn) -> dict:
    """The moving obstacles as streamed (obstacles.csv): id -> (radius m, [(time_boot_ms, north m, up m)])."""
    path = run / "obstacles.csv"
    radius = {o.id: float(o.radius_m) for o in scn.obstacles if o.kind == "moving"}
    if not radius:
        return {}
    if not path.exists():
        raise RuntimeError(f"the scenario has moving obstacles but {path} is missing")
    tracks: dict = {k: [] for k in radius}
    with path.open() as fh:
        for r in csv.DictReader(fh):
            tracks[r["id"]].append((int(r["time_boot_ms"]), float(r["north_m"]), -float(r["down_m"])))
    return {k: (radius[k], sorted(v)) for k, v in tracks.items()}


def _at(track: list, t_ms: int) -> tuple:
    """The streamed sample at or just before t_ms (the first one before the stream began)."""
    import bisect

    i = bisect.bisect_right(track, (t_ms, math.inf, math.inf)) - 1
    return track[max(i, 0)]


# ------------------------------------------------------------------------------------------------ inner run
def run_inside(a: argparse.Namespace) -> int:
    run = Path(a.run).resolve()
    run.mkdir(parents=True, exist_ok=True)
    logf = (run / "harness.log").open("a", buffering=1)
    t_start = time.monotonic()

    def log(s: str) -> None:
        logf.write(f"{time.monotonic() - t_start:8.2f} {s}\n")

    binary, tree = resolve_build(a.ap)
    result: dict = {"scenario": str(a.scenario), "route": "mavproxy" if a.mavproxy else "tcp",
                    "guid_options": a.guid_options, "interrupt": a.interrupt, "started_utc":
                    time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    procs: dict[str, subprocess.Popen | None] = {"sitl": None, "mavproxy": None, "companion": None}
    rec = Recorder(run / "truth.csv", log, scenario=str(a.scenario))
    code = 1
    try:
        sdir = run / "sitl"
        sdir.mkdir(exist_ok=True)
        cmd = [str(binary), "--model", "quad", "--speedup", "1", "--defaults",
               str(tree / "Tools" / "autotest" / "default_params" / "copter.parm"), "-I0", "-w", "--home", HOME,
               "--serial0", "tcp:0"]
        log("sitl: " + " ".join(cmd))
        procs["sitl"] = subprocess.Popen(cmd, cwd=sdir, stdout=(sdir / "sitl.log").open("w"),
                                         stderr=subprocess.STDOUT, start_new_session=True)
        rec.start()
        if not _wait(lambda: rec.latest is not None, 180.0):
            raise RuntimeError(f"no SIM_STATE with an EKF origin within 180 s ({rec.counts})")
        ctl = Control(log)
        ctl.set_param("GUID_OPTIONS", a.guid_options)
        ctl.set_param("ATC_ANGLE_BOOST", 0)
        if a.guid_timeout_s is not None:
            ctl.set_param("GUID_TIMEOUT", a.guid_timeout_s, int32=False)
        if a.rate_probe:
            result["rate_probe"] = probe_rates(ctl.m, [float(r) for r in a.rate_probe.split(",")], log)
        if a.takeoff:
            ctl.mode(MODE_GUIDED)
            t_arm = time.monotonic()
            while True:  # armable once the EKF has a position (~40 s after start)
                res = ctl.command(400, 1.0)
                if res == 0 and _wait(lambda: rec.armed, 3.0):
                    break
                if time.monotonic() - t_arm > 150.0:
                    raise RuntimeError("not armable within 150 s")
                time.sleep(2.0)
            result["armed_after_s"] = time.monotonic() - t_start
            log(f"armed after {result['armed_after_s']:.1f} s")
            alt = a.takeoff_m if a.takeoff_m is not None else _start_height(Path(a.scenario))
            res = ctl.command(22, 0, 0, 0, 0, 0, 0, alt)
            log(f"takeoff to {alt:g} m: ack {res}")
            if not _wait(lambda: rec.latest is not None and rec.latest["up_m"] > alt - 0.3, 40.0):
                raise RuntimeError(f"take-off to {alt:g} m not reached (truth {rec.latest})")
            centre_rc()
            time.sleep(1.0)
            centre_rc()
            ctl.mode(MODE_LOITER)
            time.sleep(a.settle_s)
            result["before_fly_truth"] = dict(rec.latest or {})
            log(f"hover before fly: {rec.latest}")
        ctl.close()
        if a.mavproxy:
            mdir = run / "mavproxy"
            mdir.mkdir(exist_ok=True)
            mcmd = mavproxy_command(mdir)
            log("mavproxy: " + " ".join(mcmd))
            procs["mavproxy"] = subprocess.Popen(mcmd, cwd=mdir, stdout=(mdir / "mavproxy.log").open("w"),
                                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                                 start_new_session=True)
            time.sleep(5.0)  # MAVProxy's connection to 5760 first
        fly = fly_command(a.config, a.airframe, a.scenario, _rel(run / "companion"), mavproxy=a.mavproxy,
                          rate_hz=a.rate_hz, controller_config=a.controller_config)
        result["fly_command"] = " ".join(fly)
        ccmd = [sys.executable, "-m", "companion", *fly[1:]]  # `companion` is this interpreter's -m companion
        log("companion: " + " ".join(fly))
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        t_fly = time.monotonic()
        rec.companion_started.set()
        procs["companion"] = cp = subprocess.Popen(ccmd, cwd=REPO, env=env,
                                                   stdout=(run / "companion.log").open("w"),
                                                   stderr=subprocess.STDOUT, start_new_session=True)
        if a.interrupt:
            # mission time: the companion's GUIDED, seen on the recorder's HEARTBEAT (1 Hz: up to 1 s late)
            if _wait(lambda: rec.mode == MODE_GUIDED or cp.poll() is not None, 60.0):
                time.sleep(a.interrupt_at_s)
                if cp.poll() is None and a.interrupt == "stall-mavproxy":
                    # MAVProxy frozen for --stall-s: nothing forwarded either way (the stall seen under load)
                    mp = procs["mavproxy"]
                    if mp is None:
                        raise RuntimeError("--interrupt stall-mavproxy needs --mavproxy")
                    os.killpg(mp.pid, signal.SIGSTOP)
                    result["interrupted_at_truth"] = dict(rec.latest or {})
                    log(f"MAVProxy stopped for {a.stall_s:g} s")
                    time.sleep(a.stall_s)
                    os.killpg(mp.pid, signal.SIGCONT)
                    result["stall_end_truth"] = dict(rec.latest or {})
                    log("MAVProxy continued")
                elif cp.poll() is None:
                    sig = signal.SIGTERM if a.interrupt == "term" else signal.SIGSTOP
                    os.killpg(cp.pid, sig)
                    result["interrupted_at_truth"] = dict(rec.latest or {})
                    log(f"sent {sig.name} to the companion")
                    if a.interrupt == "stop":
                        time.sleep(a.after_s)
                        result["mode_while_frozen"] = rec.mode
                        os.killpg(cp.pid, signal.SIGKILL)
        try:
            code = cp.wait(a.fly_timeout_s)
        except subprocess.TimeoutExpired:
            log("companion timed out")
            _kill_group(cp, log, "companion")
            code = -1
        result["companion_exit"] = code
        result["fly_wall_s"] = time.monotonic() - t_fly
        time.sleep(a.after_s)  # what the autopilot does after the companion ended
        result["ever_armed"] = rec.ever_armed
        result["mode_at_end"] = rec.mode
        result["armed_at_end"] = rec.armed
        result["recorder_rates_hz"] = {k: rec.rate(k) for k in ("SIM_STATE", "SIMSTATE", "LOCAL_POSITION_NED",
                                                                 "ATTITUDE")}
        result["ekf_status_last"] = rec.ekf_status
    except Exception as exc:
        result["harness_error"] = repr(exc)
        log(f"harness error: {exc!r}")
        code = -2
    finally:
        rec.stop.set()
        for name in ("companion", "mavproxy", "sitl"):
            _kill_group(procs[name], log, name)
        rec.join(10.0)
        result["recorder_error"] = rec.error
        try:
            result.update(analyse(run, Path(a.scenario)))
        except Exception as exc:
            result["analysis_error"] = repr(exc)
        summ = run / "companion" / "summary.json"
        if summ.exists():
            s = json.loads(summ.read_text())
            result["companion"] = {k: s.get(k) for k in ("exit_code", "exit_reason", "final_error_m", "min_clearance_m",
                                                          "thrust_map", "autopilot_params", "max_abs_lateral_m",
                                                          "setpoints_sent", "late_steps")}
        clog = run / "companion.log"
        if clog.exists():
            result["companion_rates"] = [ln.split(": ", 1)[-1].strip() for ln in clog.read_text().splitlines()
                                         if "Hz (vehicle clock)" in ln or "SET_MESSAGE_INTERVAL" in ln]
        (run / "result.json").write_text(json.dumps(result, indent=2, default=str))
        logf.close()
    return 0 if code == 0 else 1


# ------------------------------------------------------------------------------------------------ netns
def run_in_netns(a: argparse.Namespace, argv: list[str], timeout_s: float = 600.0) -> int:
    """Create a namespace with only lo up, run this script inside it, always kill it and delete the namespace."""
    ns = f"apsitl{os.getpid()}"
    subprocess.run(["ip", "netns", "add", ns], check=True)
    p = None
    try:
        subprocess.run(["ip", "netns", "exec", ns, "ip", "link", "set", "lo", "up"], check=True)
        p = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, str(Path(__file__).resolve()), "--inside",
                              *argv], start_new_session=True)
        try:
            return p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return -1
    finally:
        if p is not None and p.poll() is None:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.killpg(p.pid, sig)
                    p.wait(10.0)
                    break
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    continue
        # anything still in the namespace (a process group that escaped): kill it by the namespace's pid list
        pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
        for pid in pids:
            try:
                os.kill(int(pid), signal.SIGKILL)
            except (ProcessLookupError, ValueError):
                pass
        subprocess.run(["ip", "netns", "delete", ns], check=False)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ap", default=os.environ.get("ARDUPILOT_SITL_BUILD"), help="arducopter binary or tree")
    p.add_argument("--run", required=True, help="output folder")
    p.add_argument("--scenario", default=str(REPO / "config" / "scenarios" / "a_sitl.yaml"))
    p.add_argument("--config", default=str(REPO / "config" / "companion_ardupilot.yaml"))
    p.add_argument("--controller-config", default=None, help="default: fly's (config/controller.yaml)")
    p.add_argument("--rate-hz", type=float, default=None,
                   help="control / telemetry rate (fly --set control.rate_hz=R, the README's MAVProxy route; "
                        "default: the companion file's)")
    p.add_argument("--airframe", default=str(REPO / "config" / "airframes" / "arducopter_quad.yaml"))
    p.add_argument("--mavproxy", action="store_true", help="through MAVProxy (--out udp:127.0.0.1:14551)")
    p.add_argument("--guid-options", type=int, default=8)
    p.add_argument("--guid-timeout-s", type=float, default=None, help="GUID_TIMEOUT to set (default: ArduPilot's 3 s)")
    p.add_argument("--no-takeoff", dest="takeoff", action="store_false", help="leave it on the ground, disarmed")
    p.add_argument("--interrupt", choices=("term", "stop", "stall-mavproxy"), default=None,
                   help="SIGTERM (stop: hold) or SIGSTOP (frozen companion) at --interrupt-at-s mission time, or "
                        "MAVProxy stopped for --stall-s")
    p.add_argument("--stall-s", type=float, default=0.6, help="how long --interrupt stall-mavproxy freezes MAVProxy")
    p.add_argument("--interrupt-at-s", type=float, default=4.0)
    p.add_argument("--rate-probe", default=None, help="comma-separated rates (Hz) to request and measure first")
    p.add_argument("--takeoff-m", type=float, default=None, help="take-off height (default: the scenario's start)")
    p.add_argument("--settle-s", type=float, default=3.0, help="LOITER this long before the companion")
    p.add_argument("--after-s", type=float, default=6.0, help="truth recorded this long after the companion")
    p.add_argument("--fly-timeout-s", type=float, default=150.0)
    p.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    return p


def table(paths: list[str]) -> str:
    """A markdown table of result.json files (``ardupilot.py table RUN/*/result.json``)."""
    def f(v, fmt="{:.3f}"):
        return "-" if v is None else fmt.format(v)

    lines = ["| run | route | exit | min clearance (truth) m | median clearance m | max abs lateral m | final error m "
             "| EKF vs truth max m | after: modes, drift m |",
             "|---|---|---|---|---|---|---|---|---|"]
    for path in paths:
        r = json.loads(Path(path).read_text())
        after = r.get("after") or {}
        lines.append(f"| {Path(path).parent.name} | {r.get('route')} | {r.get('companion_exit')} | "
                     f"{f(r.get('min_clearance_m'))} | {f(r.get('median_clearance_m'))} | "
                     f"{f(r.get('max_abs_lateral_m'))} | {f(r.get('final_error_m'))} | "
                     f"{f(r.get('ekf_vs_truth_max_m'))} | {after.get('modes', '-')}, {f(after.get('max_drift_m'))} |")
    return "\n".join(lines)


def arrival_gaps(run: Path, min_gap_ms: float = 100.0) -> dict:
    """Where ATTITUDE arrived late through MAVProxy: from MAVProxy's telemetry log (its receive time of each
    message from the vehicle) and the harness's recorder (truth.csv: its own receive time on TCP 5763, a second
    client of the same SITL), the gaps of at least ``min_gap_ms`` between consecutive ATTITUDE in MAVProxy's
    receive time, each with the vehicle-clock gap and the recorder's largest gap over the same vehicle times
    (a gap the recorder saw too is SITL's or the machine's, not MAVProxy's). Also the counts per message type
    that MAVProxy received from the vehicle and what it sent itself (source system 255)."""
    mavutil = _mav()
    tlog = mavutil.mavlink_connection(str(run / "mavproxy" / "mav.tlog"))
    att, counts = [], {}
    while True:
        msg = tlog.recv_match()
        if msg is None:
            break
        key = f"{msg.get_type()} {msg.get_srcSystem()}/{msg.get_srcComponent()}"
        counts[key] = counts.get(key, 0) + 1
        if msg.get_type() == "ATTITUDE" and msg.get_srcSystem() == 1:
            att.append((msg.time_boot_ms, msg._timestamp))
    rec: dict[int, float] = {}
    with (run / "truth.csv").open() as fh:
        for r in csv.DictReader(fh):
            rec.setdefault(int(r["time_boot_ms"]), float(r["wall_s"]))
    keys = sorted(rec)
    gaps = []
    for (b0, w0), (b1, w1) in zip(att, att[1:]):
        if (w1 - w0) * 1000.0 >= min_gap_ms:
            ks = [k for k in keys if b0 - 300 <= k <= b1 + 300]
            rg = max((rec[b] - rec[a] for a, b in zip(ks, ks[1:])), default=None)
            gaps.append({"time_boot_ms": b0, "vehicle_gap_ms": b1 - b0, "mavproxy_gap_ms": round(1000.0 * (w1 - w0)),
                         "recorder_gap_ms": None if rg is None else round(1000.0 * rg)})
    return {"attitude_received": len(att), "gaps": gaps, "counts": counts}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["table"]:
        print(table(argv[1:]))
        return 0
    if argv[:1] == ["analyse"]:  # ardupilot.py analyse RUN SCENARIO: the truth figures again (printed)
        print(json.dumps(analyse(Path(argv[1]), Path(argv[2])), indent=2, default=str))
        return 0
    if argv[:1] == ["gaps"]:  # ardupilot.py gaps RUN...: MAVProxy's late ATTITUDE (arrival_gaps)
        for run in argv[1:]:
            print(run, json.dumps(arrival_gaps(Path(run))))
        return 0
    a = parser().parse_args(argv)
    if not a.ap:
        print("no ArduPilot build: pass --ap or set ARDUPILOT_SITL_BUILD", file=sys.stderr)
        return 2
    if a.inside:
        return run_inside(a)
    return run_in_netns(a, argv)


if __name__ == "__main__":
    sys.exit(main())

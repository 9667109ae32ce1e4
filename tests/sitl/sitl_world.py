"""The SITL harness's world process (lab code, run inside the flight's network namespace).

- records PX4 SIH's ground truth, HIL_STATE_QUATERNION on the SIH link (UDP 19410 + instance), to truth.csv;
- records PX4's own view from the GCS link (UDP 14550): ATTITUDE and LOCAL_POSITION_NED with their
  ``time_boot_ms`` (maps PX4's clock to the wall clock, and PX4's estimate beside the truth) and HEARTBEAT
  (the OFFBOARD switch, mission time 0), to gcs.csv;
- with ``--scenario``: streams each moving obstacle's position as LOCAL_POSITION_NED from its MAVLink system id
  (component 196) to the companion's port (14540 + instance), the way the bundled vehicle does: frozen at its
  mission-time-0 position until PX4 reports OFFBOARD, then moving in mission time; every position sent goes to
  obstacles.csv.

- with ``--ev``: a motion-capture stand-in for the indoor external-vision (EV) configuration (docs/sitl-px4.md):
  every HIL_STATE_QUATERNION becomes an ODOMETRY to PX4 on the GCS link (position in NED from the first truth
  sample, plus white noise of ``--ev-noise-m``; the truth's attitude and NED velocity), and
  SET_GPS_GLOBAL_ORIGIN at that first sample (PX4's EKF2 then has a global origin without GNSS). The default
  GPS configuration never sends these.

Every row is flushed at once. Ends on SIGTERM / SIGINT.

    python3 tests/sitl/sitl_world.py --instance N --out DIR [--scenario S.yaml --plane-heading-rad H --plane-offset-m O]
"""

from __future__ import annotations

import argparse
import collections
import csv
import math
import os
import select
import signal
import socket
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav2  # noqa: E402

PX4_MAIN_MODE_OFFBOARD = 6
OBSTACLE_COMPID = 196
OBSTACLE_RATE_HZ = 50.0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--scenario", default=None, help="scenario with moving obstacles to stream")
    p.add_argument("--plane-heading-rad", type=float, default=0.0)
    p.add_argument("--plane-offset-m", type=float, default=0.0)
    p.add_argument("--ev", action="store_true", help="send the truth to PX4 as external vision (ODOMETRY)")
    p.add_argument("--ev-noise-m", type=float, default=0.005, help="EV position noise, 1 sigma per axis (m)")
    p.add_argument("--ev-seed", type=int, default=1)
    return p


class MocapStandIn:
    """The truth as a motion-capture system would report it: ODOMETRY in a NED frame whose origin is the first
    truth sample (where the vehicle stood at boot), and that origin as PX4's global origin."""

    EARTH_RADIUS_M = 6371000.0
    ORIGIN_REPEATS = 5  # SET_GPS_GLOBAL_ORIGIN once a second, a few times (a datagram may be lost)

    def __init__(self, noise_m: float, seed: int) -> None:
        import random

        self.noise_m = noise_m
        self.rng = random.Random(seed)
        self.origin = None
        self.sent = 0
        self._origin_sent = 0
        self._next_origin_s = 0.0

    def on_truth(self, msg, conn, target_system: int, now: float) -> None:
        if not getattr(conn, "clients", None) and getattr(conn, "last_address", None) is None:
            return  # PX4's GCS link not heard yet: nowhere to send
        if self.origin is None:
            self.origin = (msg.lat, msg.lon, msg.alt)
        lat0, lon0, alt0 = self.origin
        k = math.radians(1e-7) * self.EARTH_RADIUS_M
        n = (msg.lat - lat0) * k + self.rng.gauss(0.0, self.noise_m)
        e = (msg.lon - lon0) * k * math.cos(math.radians(lat0 * 1e-7)) + self.rng.gauss(0.0, self.noise_m)
        d = -(msg.alt - alt0) * 1e-3 + self.rng.gauss(0.0, self.noise_m)
        var_p = max(self.noise_m, 1e-3) ** 2
        pose_cov = [0.0] * 21
        pose_cov[0] = pose_cov[6] = pose_cov[11] = var_p
        pose_cov[15] = pose_cov[18] = pose_cov[20] = 0.01 ** 2
        vel_cov = [0.0] * 21
        vel_cov[0] = vel_cov[6] = vel_cov[11] = 0.05 ** 2
        q = msg.attitude_quaternion
        # estimator type VISION: PX4's receiver publishes MOCAP to a topic EKF2 does not read
        # (src/modules/mavlink/mavlink_receiver.cpp, handle_message_odometry)
        conn.mav.odometry_send(msg.time_usec, mav2.MAV_FRAME_LOCAL_NED, mav2.MAV_FRAME_LOCAL_NED, n, e, d, list(q),
                               msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0, msg.rollspeed, msg.pitchspeed,
                               msg.yawspeed, pose_cov, vel_cov, 0, mav2.MAV_ESTIMATOR_TYPE_VISION, 100)
        self.sent += 1
        if self._origin_sent < self.ORIGIN_REPEATS and now >= self._next_origin_s:
            # altitude 0: EKF2 shifts its local height by the change of the origin's altitude when the origin is
            # set after it aligned on vision heights (489 m here); the companion and the judge use local heights
            conn.mav.set_gps_global_origin_send(target_system, lat0, lon0, 0, int(time.time() * 1e6))
            self._origin_sent += 1
            self._next_origin_s = now + 1.0


class Movers:
    """The scenario's moving obstacles (their motion is the world's, never the companion's)."""

    def __init__(self, scenario: str | None, heading_rad: float, offset_m: float, dest: tuple[str, int]) -> None:
        self.items = []
        if scenario:
            sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
            from sim_vehicle.config import load_scenario_world

            world = load_scenario_world(scenario)
            for o in world.obstacles:
                if o.kind == "moving":
                    enc = mav2.MAVLink(None, srcSystem=int(o.mavlink_sysid), srcComponent=OBSTACLE_COMPID)
                    self.items.append((o, enc))
        self.c, self.s = math.cos(heading_rad), math.sin(heading_rad)
        self.offset_m = offset_m
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.dest = dest

    def ned(self, x_m: float, y_m: float) -> tuple[float, float, float]:
        # plane (x along the heading, y up, lateral = offset) -> NED
        return (x_m * self.c - self.offset_m * self.s, x_m * self.s + self.offset_m * self.c, -y_m)

    def send(self, time_boot_ms: int, t_mission_s: float, moving: bool, w) -> None:
        for o, enc in self.items:
            mx, my = o.motion_x, o.motion_y
            n, e, d = self.ned(mx.position(t_mission_s), my.position(t_mission_s))
            vx, vy = (mx.velocity(t_mission_s), my.velocity(t_mission_s)) if moving else (0.0, 0.0)
            vn, ve = vx * self.c, vx * self.s
            msg = enc.local_position_ned_encode(time_boot_ms & 0xFFFFFFFF, n, e, d, vn, ve, -vy)
            try:
                self.sock.sendto(msg.pack(enc), self.dest)
            except OSError:
                pass  # the companion is not listening yet
            w.writerow([f"{time.time():.6f}", f"{t_mission_s:.4f}", o.id, time_boot_ms, f"{n:.4f}", f"{e:.4f}",
                        f"{d:.4f}"])


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stop = {"now": False}

    def _stop(signum, frame):  # noqa: ARG001
        stop["now"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    n = args.instance
    sih = mavutil.mavlink_connection(f"udpin:127.0.0.1:{19410 + n}", dialect="common")
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:14550", dialect="common")
    movers = Movers(args.scenario, args.plane_heading_rad, args.plane_offset_m, ("127.0.0.1", 14540 + n))
    vehicle_sysid = n + 1
    mocap = MocapStandIn(args.ev_noise_m, args.ev_seed) if args.ev else None
    f_truth = open(out / "truth.csv", "w", newline="")
    f_gcs = open(out / "gcs.csv", "w", newline="")
    f_obs = open(out / "obstacles.csv", "w", newline="")
    wt, wg, wo = csv.writer(f_truth), csv.writer(f_gcs), csv.writer(f_obs)
    wt.writerow(["wall_s", "mono_s", "lat_e7", "lon_e7", "alt_mm", "vn_cm_s", "ve_cm_s", "vd_cm_s",
                 "qw", "qx", "qy", "qz", "pitchspeed_rad_s"])
    wg.writerow(["wall_s", "kind", "time_boot_ms", "a", "b", "c", "d", "e", "f"])
    wo.writerow(["wall_s", "t_mission_s", "id", "time_boot_ms", "north_m", "east_m", "down_m"])
    for f in (f_truth, f_gcs, f_obs):
        f.flush()
    # PX4's clock on the wall clock: the least-delayed (wall - time_boot_ms / 1000) of the ATTITUDE samples of the
    # last 2 s (SIH's clock runs a few % apart from the wall's under load: an all-time minimum would drift)
    recent: collections.deque = collections.deque()
    offset_s = None
    t0_wall = None  # first OFFBOARD heartbeat: mission time 0
    next_obstacle = 0.0
    print(f"sitl_world: recording (instance {n}); movers: {[o.id for o, _ in movers.items]}", flush=True)
    try:
        while not stop["now"]:
            r, _, _ = select.select([sih.port, gcs.port], [], [], 0.01)
            for conn in (sih, gcs):
                if conn.port not in r:
                    continue
                while True:
                    try:
                        msg = conn.recv_msg()
                    except Exception:  # noqa: BLE001 - a bad frame must not stop the recorder
                        continue
                    if msg is None:
                        break
                    now = time.time()
                    t = msg.get_type()
                    if t == "HIL_STATE_QUATERNION":
                        q = msg.attitude_quaternion
                        wt.writerow([f"{now:.6f}", f"{time.monotonic():.6f}", msg.lat, msg.lon, msg.alt, msg.vx, msg.vy,
                                     msg.vz, q[0], q[1], q[2], q[3], msg.pitchspeed])
                        f_truth.flush()
                        if mocap is not None:
                            mocap.on_truth(msg, gcs, vehicle_sysid, now)
                    elif msg.get_srcSystem() != vehicle_sysid:
                        continue
                    elif t == "ATTITUDE":
                        recent.append((now, now - msg.time_boot_ms / 1000.0))
                        while recent and recent[0][0] < now - 2.0:
                            recent.popleft()
                        offset_s = min(o for _, o in recent)
                        wg.writerow([f"{now:.6f}", "ATTITUDE", msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw])
                    elif t == "LOCAL_POSITION_NED":
                        wg.writerow([f"{now:.6f}", "LPN", msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz])
                    elif t == "HEARTBEAT" and msg.get_srcComponent() == 1:
                        main_mode = (msg.custom_mode >> 16) & 0xFF
                        wg.writerow([f"{now:.6f}", "HEARTBEAT", "", msg.custom_mode, msg.base_mode, main_mode])
                        if t0_wall is None and main_mode == PX4_MAIN_MODE_OFFBOARD:
                            t0_wall = now
                            wg.writerow([f"{now:.6f}", "OFFBOARD", "", "", "", ""])
                        f_gcs.flush()
            now = time.time()
            if movers.items and offset_s is not None and now >= next_obstacle:
                next_obstacle = now + 1.0 / OBSTACLE_RATE_HZ
                tb = int(round((now - offset_s) * 1000.0))
                t_m = 0.0 if t0_wall is None else now - t0_wall
                movers.send(tb, t_m, t0_wall is not None, wo)
                f_obs.flush()
    finally:
        for f in (f_truth, f_gcs, f_obs):
            f.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Typed telemetry samples in the paper's frame, decoded from MAVLink at the link boundary.

Nothing outside companion/mavlink sees a pymavlink message: the runtime and the estimators get these.
"""

from __future__ import annotations

from dataclasses import dataclass

PX4_MAIN_MODE_MANUAL = 1
PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_OFFBOARD = 6
PX4_SUB_MODE_AUTO_LOITER = 3
PX4_SUB_MODE_AUTO_LAND = 6

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
# ArduCopter's custom_mode numbers (the HEARTBEAT carries the number itself)
ARDUCOPTER_MODES = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 7: "CIRCLE",
    9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS", 21: "SMART_RTL",
}
ARDUCOPTER_MODE_NUMBERS = {v: k for k, v in ARDUCOPTER_MODES.items()}
ARDUCOPTER_GUIDED_MODES = frozenset({4, 20})  # GUIDED, GUIDED_NOGPS: where attitude targets are flown
ARDUCOPTER_HOLD_MODES = frozenset({5, 17, 16})  # LOITER, BRAKE, POSHOLD
ARDUCOPTER_LAND = 9


@dataclass(frozen=True)
class PositionSample:
    """LOCAL_POSITION_NED converted to the plane (companion/mavlink/frames.py): with the plane's heading h and
    offset, x = north·cos h + east·sin h, y = -z, ẋ, ẏ likewise; ``lateral_m`` is the offset from the plane
    along e = (-sin h, cos h) (0 for a planar vehicle), ``lateral_rate_m_s`` its rate."""

    time_boot_ms: int
    x_m: float
    y_m: float
    vx_m_s: float
    vy_m_s: float
    lateral_m: float = 0.0
    lateral_rate_m_s: float = 0.0


@dataclass(frozen=True)
class AttitudeSample:
    """ATTITUDE converted to the plane (companion/mavlink/frames.py): θ = -pitch, θ̇ = -pitchspeed when roll
    and yaw error are zero; in general θ is the thrust axis's tilt within the plane and θ̇ the body rate about
    the plane's normal. The out-of-plane part: roll, yaw minus the plane's heading (wrapped), their body
    rates, and the thrust axis's component across the plane (``thrust_lateral``)."""

    time_boot_ms: int
    theta_rad: float
    theta_rate_rad_s: float
    roll_rad: float = 0.0
    yaw_error_rad: float = 0.0
    roll_rate_rad_s: float = 0.0
    yaw_rate_rad_s: float = 0.0
    thrust_up: float = 1.0  # the thrust axis's vertical component (cos pitch cos roll)
    thrust_lateral: float = 0.0
    body_axes: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)  # body x, y, z in (u, e, down)


@dataclass(frozen=True)
class VehicleHeartbeat:
    """A HEARTBEAT of the target vehicle, decoded for PX4's custom_mode encoding."""

    base_mode: int
    custom_mode: int
    system_status: int
    armed: bool
    main_mode: int
    sub_mode: int
    autopilot: int
    vehicle_type: int

    @property
    def ardupilot(self) -> bool:
        return self.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def offboard(self) -> bool:
        """The mode where our setpoints are flown: PX4 OFFBOARD, ArduCopter GUIDED / GUIDED_NOGPS."""
        if self.ardupilot:
            return self.custom_mode in ARDUCOPTER_GUIDED_MODES
        return self.main_mode == PX4_MAIN_MODE_OFFBOARD

    @property
    def hold(self) -> bool:
        if self.ardupilot:
            return self.custom_mode in ARDUCOPTER_HOLD_MODES
        return self.main_mode == PX4_MAIN_MODE_AUTO and self.sub_mode == PX4_SUB_MODE_AUTO_LOITER

    @property
    def landing(self) -> bool:
        if self.ardupilot:
            return self.custom_mode == ARDUCOPTER_LAND
        return self.main_mode == PX4_MAIN_MODE_AUTO and self.sub_mode == PX4_SUB_MODE_AUTO_LAND

    def mode_name(self) -> str:
        if self.ardupilot:
            return ARDUCOPTER_MODES.get(self.custom_mode, f"mode {self.custom_mode}")
        names = {
            (PX4_MAIN_MODE_OFFBOARD, 0): "OFFBOARD",
            (PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LOITER): "AUTO.LOITER",
            (PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LAND): "AUTO.LAND",
        }
        return names.get((self.main_mode, self.sub_mode), f"main={self.main_mode},sub={self.sub_mode}")


def px4_main_mode(custom_mode: int) -> int:
    return (int(custom_mode) >> 16) & 0xFF


def px4_sub_mode(custom_mode: int) -> int:
    return (int(custom_mode) >> 24) & 0xFF

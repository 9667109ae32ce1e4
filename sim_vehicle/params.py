"""The vehicle's parameter table, as PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET see it.

PX4 personality: COM_OF_LOSS_T, MPC_THR_HOVER, MAV_SYS_ID and the SIM_* airframe values, all read-only
REAL32. ArduCopter personality: GUID_OPTIONS and GUID_TIMEOUT (writable), MOT_THST_HOVER, MOT_THST_EXPO,
SYSID_THISMAV and the SIM_* values.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Iterator

from sim_vehicle.autopilot import Autopilot, thrust_parameters
from sim_vehicle.config import VehicleConfig
from sim_vehicle.protocol import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    VEHICLE_SYSID,
)

log = logging.getLogger("sim_vehicle")


class ParamTable:
    """(name, value) entries in index order; iterating yields them. INT32 and writable ones by name."""

    def __init__(self, cfg: VehicleConfig, autopilot: Autopilot, thrust_curve_k: float) -> None:
        self.autopilot = autopilot
        a = cfg.airframe
        sim_params = [
            ("SIM_MASS_KG", a.mass_kg),
            ("SIM_INERTIA", a.inertia_kg_m2),
            ("SIM_F_MAX_N", a.thrust_max_n),
            ("SIM_M_MAX_NM", a.moment_max_nm),
            ("SIM_RATE_TAU_S", a.rate_loop_tau_s),
        ]
        self.int32: set[str] = set()
        self.writable: set[str] = set()
        if cfg.autopilot.profile == "ardupilot":
            self.entries: list[tuple[str, float]] = [
                ("GUID_OPTIONS", float(autopilot.guid_options)),
                ("GUID_TIMEOUT", autopilot.guid_timeout_s),
                *thrust_parameters(True, a.mass_kg, a.gravity_m_s2, a.thrust_max_n, thrust_curve_k),
                ("SYSID_THISMAV", float(VEHICLE_SYSID)),
                *sim_params,
            ]
            self.int32 = {"GUID_OPTIONS", "SYSID_THISMAV"}
            self.writable = {"GUID_OPTIONS", "GUID_TIMEOUT"}
        else:
            self.entries = [
                ("COM_OF_LOSS_T", cfg.autopilot.offboard_loss_timeout_s),
                *thrust_parameters(False, a.mass_kg, a.gravity_m_s2, a.thrust_max_n, thrust_curve_k),
                ("MAV_SYS_ID", float(VEHICLE_SYSID)),
                *sim_params,
            ]

    def __len__(self) -> int:
        return len(self.entries)

    def __iter__(self) -> Iterator[tuple[str, float]]:
        return iter(self.entries)

    def send_value(self, mav: Any, index: int) -> None:
        name, value = self.entries[index]
        ptype = MAV_PARAM_TYPE_INT32 if name in self.int32 else MAV_PARAM_TYPE_REAL32
        mav.param_value_send(name.encode(), value, ptype, len(self.entries), index)

    def index(self, name: Any, index: int) -> int | None:
        """A parameter by name, or by index when the name is empty or unknown; None when neither names one."""
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        name = str(name).rstrip("\x00")
        if 0 <= index < len(self.entries) and not name:
            return index
        for i, (n, _) in enumerate(self.entries):
            if n == name:
                return i
        if 0 <= index < len(self.entries):
            return index
        return None

    def set(self, index: int, value: float) -> None:
        """PARAM_SET: a writable parameter takes the value if it is in range; a read-only one never does."""
        name = self.entries[index][0]
        if name not in self.writable:
            log.info("PARAM_SET %s refused: parameter is read-only", name)
            return
        ap = self.autopilot
        if name == "GUID_OPTIONS":  # an integer bitmask, sent as a float holding it
            if not (math.isfinite(value) and value == int(value) and 0 <= value <= 2**24):
                log.warning("PARAM_SET GUID_OPTIONS = %r refused: not an integer in [0, 2^24]", value)
                return
            ap.guid_options = int(value)
        elif name == "GUID_TIMEOUT":  # s
            if not (math.isfinite(value) and 0.0 < value <= 60.0):
                log.warning("PARAM_SET GUID_TIMEOUT = %r refused: not in (0, 60] s", value)
                return
            ap.guid_timeout_s = value
        log.info("PARAM_SET %s = %g", name, value)
        self.entries[index] = (name, float(value))

"""The offboard session (mavlink.md): heartbeat, message intervals, parameters, arming, mode changes.

Two autopilot profiles: ``px4`` (OFFBOARD = main mode 6, hold = AUTO.LOITER, land = AUTO.LAND, modes sent as
DO_SET_MODE(1, main, sub)) and ``ardupilot`` (ArduCopter: GUIDED 4 or GUIDED_NOGPS 20, hold = LOITER 5 or
BRAKE 17, land = LAND 9, modes sent as DO_SET_MODE(1, number)). The HEARTBEAT's ``autopilot`` field tells
which one is there; :meth:`OffboardSession.select_profile` checks it against the configuration.

Every change is confirmed from the vehicle's HEARTBEAT received after the command was sent; a COMMAND_ACK
alone is not enough, and a negative ACK is a refusal. The session never blocks the link: every wait pumps
it through ``pump(timeout_s)`` so that the runtime keeps answering telemetry (and streaming setpoints)
while it waits.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable

from companion.exit_codes import ExitCode
from companion.mavlink.link import MAV, Link
from companion.mavlink.telemetry import (
    ARDUCOPTER_LAND,
    ARDUCOPTER_MODE_NUMBERS,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_OFFBOARD,
    PX4_SUB_MODE_AUTO_LAND,
    PX4_SUB_MODE_AUTO_LOITER,
    VehicleHeartbeat,
)
from companion.mavlink.thrust_params import ANGLE_BOOST_PARAM, THRUST_PARAMS, check_thrust_map

PROFILES = ("px4", "ardupilot")
_PROFILE_OF_AUTOPILOT = {MAV_AUTOPILOT_PX4: "px4", MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot"}
_AUTOPILOT_NAMES = {MAV_AUTOPILOT_PX4: "PX4", MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot", 0: "generic",
                    8: "invalid (not an autopilot)"}

log = logging.getLogger(__name__)

REJECTED_BACKOFF_S = 0.1  # the first wait after a TEMPORARILY_REJECTED; doubled each time, at most 1 s

_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}


class SessionError(RuntimeError):
    """The session cannot go on; ``code`` is the process exit code it maps to."""

    def __init__(self, code: ExitCode, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass
class VehicleView:
    """What the session knows of the vehicle (updated by the link's handler)."""

    heartbeat: VehicleHeartbeat | None = None
    heartbeat_wall_s: float | None = None
    heartbeats: int = 0
    acks: dict[int, int] = field(default_factory=dict)
    statustexts: list[tuple[int, str]] = field(default_factory=list)
    statustext_count: int = 0
    params: dict[str, tuple[float, int]] = field(default_factory=dict)  # PARAM_VALUE: name -> (value, type)

    def last_statustext(self, since: int = 0) -> str:
        """The latest STATUSTEXT, if it is number ``since`` or later (0: any)."""
        if not self.statustexts or self.statustext_count <= since:
            return ""
        return self.statustexts[-1][1]


class OffboardSession:
    def __init__(
        self,
        link: Link,
        pump: Callable[[float], None],
        clock: Callable[[], float],
        command_timeout_s: float,
        command_attempts: int,
        *,
        ardupilot_guided_mode: str = "GUIDED",
        ardupilot_hold_mode: str = "LOITER",
        retry_rejected_s: float = 5.0,
    ) -> None:
        self.profile = "px4"
        self.ardupilot_guided_mode = ardupilot_guided_mode
        self.ardupilot_hold_mode = ardupilot_hold_mode
        self.link = link
        self.pump = pump
        self.clock = clock
        self.command_timeout_s = command_timeout_s
        self.command_attempts = command_attempts
        self.retry_rejected_s = retry_rejected_s
        self.vehicle = VehicleView()

    # -- handler side (called by the runtime's link handler) ---------------------------------------------
    def on_heartbeat(self, hb: VehicleHeartbeat, wall_s: float) -> None:
        prev = self.vehicle.heartbeat
        self.vehicle.heartbeat = hb
        self.vehicle.heartbeat_wall_s = wall_s
        self.vehicle.heartbeats += 1
        if prev is None or prev.armed != hb.armed or prev.custom_mode != hb.custom_mode:
            log.info("vehicle: %s, %s", hb.mode_name(), "armed" if hb.armed else "disarmed")

    def on_command_ack(self, command: int, result: int) -> None:
        self.vehicle.acks[command] = result

    def on_param_value(self, name: str, value: float, param_type: int) -> None:
        self.vehicle.params[name] = (value, param_type)

    def on_statustext(self, severity: int, text: str) -> None:
        self.vehicle.statustexts.append((severity, text))
        self.vehicle.statustext_count += 1
        del self.vehicle.statustexts[:-20]
        log.info("vehicle STATUSTEXT [%d]: %s", severity, text)

    # -- waits -------------------------------------------------------------------------------------------
    def wait_until(self, cond: Callable[[], bool], timeout_s: float, step_s: float = 0.02) -> bool:
        deadline = self.clock() + timeout_s
        while not cond():
            now = self.clock()
            if now >= deadline:
                return False
            self.pump(min(step_s, deadline - now))
        return True

    def wait_heartbeat(self, timeout_s: float) -> VehicleHeartbeat:
        if not self.wait_until(lambda: self.vehicle.heartbeat is not None, timeout_s, 0.1):
            c = self.link.counters
            raise SessionError(
                ExitCode.NO_HEARTBEAT,
                f"no HEARTBEAT from vehicle {self.link.config.target_system}/{self.link.config.target_component} "
                f"on {self.link.config.connect} within {timeout_s:g} s (messages received: {c.received}, "
                f"from other systems: {c.rejected_source})",
            )
        assert self.vehicle.heartbeat is not None
        return self.vehicle.heartbeat

    # -- profile and parameters ----------------------------------------------------------------------------
    @staticmethod
    def detect_profile(hb: VehicleHeartbeat) -> str | None:
        """``px4`` / ``ardupilot`` from the HEARTBEAT's autopilot field; None for anything else."""
        return _PROFILE_OF_AUTOPILOT.get(hb.autopilot)

    def select_profile(self, configured: str, hb: VehicleHeartbeat) -> str:
        """The profile to fly with: the detected one, which must match ``configured`` unless that is ``auto``.
        Raises SessionError(CONFIG) on a mismatch, SessionError(REFUSED) for an autopilot we do not know."""
        detected = self.detect_profile(hb)
        name = _AUTOPILOT_NAMES.get(hb.autopilot, f"MAV_AUTOPILOT {hb.autopilot}")
        if detected is None:
            raise SessionError(
                ExitCode.REFUSED,
                f"vehicle {self.link.config.target_system}/{self.link.config.target_component} reports autopilot "
                f"{name} in its HEARTBEAT: only PX4 (12) and ArduPilot (3) are supported",
            )
        if configured != "auto" and configured != detected:
            raise SessionError(
                ExitCode.CONFIG,
                f"autopilot.profile is {configured!r} but the vehicle's HEARTBEAT says {name} "
                f"(profile {detected!r}); allowed: auto, px4, ardupilot",
            )
        self.profile = detected
        return detected

    def read_param(self, name: str) -> tuple[float, int] | None:
        """PARAM_REQUEST_READ until a PARAM_VALUE for ``name`` arrives; None if none does."""
        v = self.vehicle
        for attempt in range(1, self.command_attempts + 1):
            v.params.pop(name, None)
            self.link.param_request_read(name)
            log.info("-> PARAM_REQUEST_READ %s (attempt %d)", name, attempt)
            if self.wait_until(lambda: name in v.params, self.command_timeout_s):
                return v.params[name]
        return None

    def write_param(self, name: str, value: float, param_type: int, tolerance: float = 1e-4) -> float | None:
        """PARAM_SET until a PARAM_VALUE for ``name`` within ``tolerance`` of ``value`` arrives; returns the value
        the vehicle then holds, None if it never confirmed it."""
        v = self.vehicle
        for attempt in range(1, self.command_attempts + 1):
            v.params.pop(name, None)
            self.link.param_set(name, value, param_type)
            log.info("-> PARAM_SET %s = %g (attempt %d)", name, value, attempt)
            if self.wait_until(lambda: name in v.params and abs(v.params[name][0] - value) <= tolerance,
                               self.command_timeout_s):
                return v.params[name][0]
        return None

    # -- commands ----------------------------------------------------------------------------------------
    def command(
        self,
        what: str,
        command: int,
        params: tuple[float, ...],
        confirmed: Callable[[VehicleHeartbeat], bool],
        require_ack: bool = False,
    ) -> None:
        """Send a COMMAND_LONG until a HEARTBEAT after it shows ``confirmed``; a negative ACK is a refusal.

        ``command_attempts`` attempts of ``command_timeout_s`` each for a vehicle that does not answer. An ACK
        TEMPORARILY_REJECTED (a vehicle that is not ready yet: PX4 wants setpoints for a while before OFFBOARD)
        does not use up an attempt: it is retried with back-off (:data:`REJECTED_BACKOFF_S`, doubling, at most
        1 s) for up to ``retry_rejected_s`` from the first such ACK, then it is a refusal."""
        v = self.vehicle
        texts_before = v.statustext_count
        attempt, backoff_s, rejected_since = 0, REJECTED_BACKOFF_S, None
        while attempt < self.command_attempts:
            attempt += 1
            ack, n_hb = self._send_and_wait(what, command, params, confirmed, require_ack, attempt)
            if ack == 1:
                now = self.clock()
                rejected_since = now if rejected_since is None else rejected_since
                if now - rejected_since < self.retry_rejected_s:
                    log.warning("%s: TEMPORARILY_REJECTED (%s); retrying in %.2f s", what,
                                v.last_statustext(texts_before), backoff_s)
                    self.wait_until(lambda: False, backoff_s)
                    backoff_s = min(1.0, 2.0 * backoff_s)
                    attempt -= 1  # a rejection is an answer, not a lost attempt
                    continue
            if ack is not None and ack not in (0, 5):
                reason = v.last_statustext(texts_before)
                waited = "" if ack != 1 or rejected_since is None else \
                    f" for {self.clock() - rejected_since:.1f} s (session.retry_rejected_s = {self.retry_rejected_s:g})"
                raise SessionError(
                    ExitCode.REFUSED,
                    f"{what} refused by the vehicle: COMMAND_ACK {_RESULT_NAMES.get(ack, ack)}{waited}"
                    + (f" ({reason})" if reason else ""),
                )
            if v.heartbeats > n_hb and v.heartbeat is not None and confirmed(v.heartbeat):
                if ack is None:
                    log.warning("%s confirmed by HEARTBEAT without a COMMAND_ACK", what)
                return
            if ack == 0:
                log.warning("%s: ACK ACCEPTED but no HEARTBEAT confirms it yet (attempt %d)", what, attempt)
        hb = v.heartbeat
        state = f"{hb.mode_name()}, {'armed' if hb.armed else 'disarmed'}" if hb else "no heartbeat"
        reason = v.last_statustext(texts_before)
        raise SessionError(
            ExitCode.REFUSED,
            f"{what} not confirmed by the vehicle's HEARTBEAT after {self.command_attempts} attempt(s) of "
            f"{self.command_timeout_s:g} s (vehicle: {state})" + (f"; last STATUSTEXT: {reason}" if reason else ""),
        )

    def _send_and_wait(self, what: str, command: int, params: tuple[float, ...],
                       confirmed: Callable[[VehicleHeartbeat], bool], require_ack: bool,
                       attempt: int) -> tuple[int | None, int]:
        """One attempt: send, wait for a negative ACK or a confirming HEARTBEAT. Returns (ACK result or None,
        the HEARTBEAT count when it was sent)."""
        v = self.vehicle
        v.acks.pop(command, None)
        n_hb = v.heartbeats
        self.link.command_long(command, *params)
        log.info("-> %s (attempt %d)", what, attempt)

        def done() -> bool:
            ack = v.acks.get(command)
            if ack is not None and ack not in (0, 5):
                return True
            if require_ack and ack != 0:
                return False
            return v.heartbeats > n_hb and v.heartbeat is not None and confirmed(v.heartbeat)

        self.wait_until(done, self.command_timeout_s)
        return v.acks.get(command), n_hb

    def set_message_interval(self, message_id: int, rate_hz: float) -> int | None:
        """Ask for a stream rate; returns the ACK result (None: no ACK). The rates received are what counts."""
        v = self.vehicle
        cmd = MAV.MAV_CMD_SET_MESSAGE_INTERVAL
        for _ in range(self.command_attempts):
            v.acks.pop(cmd, None)
            self.link.set_message_interval(message_id, 1e6 / rate_hz)
            if self.wait_until(lambda: cmd in v.acks, self.command_timeout_s):
                return v.acks[cmd]
        return None

    def arm(self) -> None:
        self.command("arming", MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), lambda hb: hb.armed)

    def disarm(self) -> None:
        self.command("disarming", MAV.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,), lambda hb: not hb.armed)

    def _set_mode(self, what: str, main: int, sub: int, confirmed: Callable[[VehicleHeartbeat], bool]) -> None:
        """PX4: param2 = main mode, param3 = sub mode. ArduPilot: param2 = the mode number (``main``), no sub."""
        params = (float(MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)) if self.profile == "px4" \
            else (float(MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main))
        self.command(what, MAV.MAV_CMD_DO_SET_MODE, params, confirmed)

    def set_offboard(self) -> None:
        if self.profile == "ardupilot":
            mode = self.ardupilot_guided_mode
            n = ARDUCOPTER_MODE_NUMBERS[mode]
            self._set_mode(f"switch to {mode}", n, 0, lambda hb: hb.custom_mode == n)
            return
        self._set_mode("switch to OFFBOARD", PX4_MAIN_MODE_OFFBOARD, 0, lambda hb: hb.offboard)

    def set_hold(self) -> None:
        if self.profile == "ardupilot":
            mode = self.ardupilot_hold_mode
            n = ARDUCOPTER_MODE_NUMBERS[mode]
            self._set_mode(f"switch to hold ({mode})", n, 0, lambda hb: hb.custom_mode == n)
            return
        self._set_mode(
            "switch to hold (AUTO.LOITER)", PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LOITER, lambda hb: hb.hold
        )

    def brake_then_hold(self, at_rest: Callable[[], bool], brake_s: float) -> str:
        """ArduPilot after an abort: BRAKE (ArduCopter's hardest position-holding stop), confirmed; then, once
        ``at_rest()`` or after ``brake_s``, the hold mode (LOITER: a pilot can take over with the sticks), confirmed.
        A refused or unconfirmed BRAKE falls back to the hold mode at once. Raises SessionError if the hold mode
        is not confirmed. Returns what was done. (The hold mode alone when it is BRAKE, or when ``brake_s`` is 0.)"""
        if self.profile != "ardupilot" or self.ardupilot_hold_mode == "BRAKE" or brake_s <= 0.0:
            self.set_hold()
            return f"switched to hold ({self.ardupilot_hold_mode if self.profile == 'ardupilot' else 'AUTO.LOITER'})"
        n = ARDUCOPTER_MODE_NUMBERS["BRAKE"]
        try:
            self._set_mode("switch to BRAKE", n, 0, lambda hb: hb.custom_mode == n)
        except SessionError as exc:
            log.error("BRAKE not confirmed (%s): switching to %s at once", exc, self.ardupilot_hold_mode)
            self.set_hold()
            return f"switched to hold ({self.ardupilot_hold_mode}; BRAKE not confirmed)"
        rest = self.wait_until(at_rest, brake_s)
        log.info("BRAKE: %s", "at rest" if rest else f"not at rest after {brake_s:g} s")
        self.set_hold()
        return (f"switched to hold ({self.ardupilot_hold_mode}) after BRAKE "
                f"({'at rest' if rest else f'not at rest after {brake_s:g} s'})")

    def set_land(self) -> None:
        if self.profile == "ardupilot":
            self._set_mode("switch to LAND", ARDUCOPTER_LAND, 0, lambda hb: hb.landing or not hb.armed)
            return
        self._set_mode("switch to AUTO.LAND", PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LAND,
                       lambda hb: hb.landing or not hb.armed)


# -- start-up thrust parameters (kept apart from the handshake above) ----------------------------------------
def read_thrust_params(session: OffboardSession, profile: str) -> dict[str, float]:
    """PARAM_REQUEST_READ the profile's thrust parameters (thrust_params.THRUST_PARAMS, ArduPilot also
    ATC_ANGLE_BOOST); a name the vehicle never answers is left out."""
    names = list(THRUST_PARAMS.get(profile, ()))
    if profile == "ardupilot":
        names.append(ANGLE_BOOST_PARAM)
    got: dict[str, float] = {}
    for name in names:
        v = session.read_param(name)
        if v is None:
            log.warning("%s did not answer PARAM_REQUEST_READ %s", profile, name)
        else:
            got[name] = float(v[0])
    return got


def check_thrust_params(session: OffboardSession, profile: str, *, curve_factor: float, scale_n: float,
                        mass_kg: float, gravity_m_s2: float, estimate_hover: bool,
                        hover_sigma_fraction: float) -> dict[str, float]:
    """Read the thrust parameters and compare them with the companion's thrust map (thrust_params.py).
    Raises SessionError: CONFIG (3) when the thrust map does not fit the vehicle's parameters, REFUSED (5) when a
    vehicle setting must change (ATC_ANGLE_BOOST). Returns what was read, for the summary."""
    params = read_thrust_params(session, profile)
    verdict = check_thrust_map(profile, params, curve_factor=curve_factor, scale_n=scale_n, mass_kg=mass_kg,
                               gravity_m_s2=gravity_m_s2, estimate_hover=estimate_hover,
                               hover_sigma_fraction=hover_sigma_fraction)
    if not verdict.ok:
        code = ExitCode.REFUSED if verdict.kind == "angle_boost" else ExitCode.CONFIG
        raise SessionError(code, verdict.message)
    (log.info if verdict.kind == "consistent" else log.warning)("%s", verdict.message)
    return params

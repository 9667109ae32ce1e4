"""The ArduPilot parts of the session with a scripted ArduCopter (fake link + pump on a fake clock): BRAKE then
LOITER after an abort, and PARAM_SET confirmed by PARAM_VALUE (GUID_TIMEOUT)."""

from __future__ import annotations

import pytest

from companion.exit_codes import ExitCode
from companion.mavlink.session import OffboardSession, SessionError
from companion.mavlink.telemetry import VehicleHeartbeat

GUIDED, LOITER, BRAKE = 4, 5, 17


def _hb(mode: int) -> VehicleHeartbeat:
    return VehicleHeartbeat(0x81 | 0x80, mode, 4, True, 0, 0, 3, 2)


class ScriptedCopter:
    """DO_SET_MODE(1, n) answered with an ACK and a HEARTBEAT in mode n (``refuse``: ACK DENIED, mode kept);
    PARAM_SET answered with PARAM_VALUE (``keep_params``: the old value, i.e. not taken)."""

    def __init__(self, refuse: frozenset[int] = frozenset(), keep_params: bool = False) -> None:
        self.t = 0.0
        self.mode = GUIDED
        self.refuse = refuse
        self.keep_params = keep_params
        self.params = {"GUID_TIMEOUT": 3.0}
        self.modes_asked: list[tuple[float, int]] = []
        self.session: OffboardSession | None = None
        self._todo: list = []

    def clock(self) -> float:
        return self.t

    def command_long(self, command: int, *params: float) -> None:
        assert command == 176
        n = int(params[1])
        self.modes_asked.append((self.t, n))
        ok = n not in self.refuse
        if ok:
            self.mode = n
        self._todo.append(lambda s: (s.on_command_ack(176, 0 if ok else 2), s.on_heartbeat(_hb(self.mode), self.t)))

    def param_set(self, name: str, value: float, param_type: int) -> None:
        if not self.keep_params:
            self.params[name] = value
        self._todo.append(lambda s: s.on_param_value(name, self.params[name], param_type))

    def param_request_read(self, name: str) -> None:
        self._todo.append(lambda s: s.on_param_value(name, self.params[name], 9))

    def pump(self, timeout_s: float) -> None:
        self.t += timeout_s
        todo, self._todo = self._todo, []
        for f in todo:
            f(self.session)


def _session(v: ScriptedCopter, hold: str = "LOITER") -> OffboardSession:
    s = OffboardSession(v, v.pump, v.clock, 1.0, 3, ardupilot_hold_mode=hold)  # type: ignore[arg-type]
    s.profile = "ardupilot"
    v.session = s
    return s


def test_brake_first_then_loiter_once_at_rest():
    v = ScriptedCopter()
    s = _session(v)
    done = s.brake_then_hold(lambda: v.t >= 1.2, brake_s=3.0)  # at rest 1.2 s after the abort
    assert [m for _, m in v.modes_asked] == [BRAKE, LOITER]
    t_loiter = v.modes_asked[1][0]
    assert 1.2 <= t_loiter < 1.3  # handed over as soon as it is at rest, not after brake_s
    assert v.mode == LOITER and s.vehicle.heartbeat.custom_mode == LOITER
    assert done == "switched to hold (LOITER) after BRAKE (at rest)"


def test_loiter_after_brake_s_when_never_at_rest():
    v = ScriptedCopter()
    s = _session(v)
    done = s.brake_then_hold(lambda: False, brake_s=2.0)
    assert [m for _, m in v.modes_asked] == [BRAKE, LOITER]
    assert 2.0 <= v.modes_asked[1][0] < 2.2 and v.mode == LOITER
    assert "not at rest after 2 s" in done


def test_a_refused_brake_falls_back_to_loiter_at_once():
    v = ScriptedCopter(refuse=frozenset({BRAKE}))
    s = _session(v)
    done = s.brake_then_hold(lambda: False, brake_s=5.0)
    assert [m for _, m in v.modes_asked] == [BRAKE, LOITER]
    assert v.modes_asked[1][0] < 0.5 and v.mode == LOITER
    assert "BRAKE not confirmed" in done


def test_hold_mode_brake_or_no_brake_time_is_one_switch():
    v = ScriptedCopter()
    _session(v, hold="BRAKE").brake_then_hold(lambda: False, brake_s=3.0)
    assert [m for _, m in v.modes_asked] == [BRAKE]
    v2 = ScriptedCopter()
    _session(v2).brake_then_hold(lambda: False, brake_s=0.0)
    assert [m for _, m in v2.modes_asked] == [LOITER]


def test_a_refused_loiter_after_brake_is_an_error():
    v = ScriptedCopter(refuse=frozenset({LOITER}))
    s = _session(v)
    with pytest.raises(SessionError) as exc:
        s.brake_then_hold(lambda: True, brake_s=3.0)
    assert exc.value.code == ExitCode.REFUSED and v.mode == BRAKE  # left braking (holding), and said so


def test_write_param_is_confirmed_by_the_value_the_vehicle_reports():
    v = ScriptedCopter()
    s = _session(v)
    assert s.write_param("GUID_TIMEOUT", 0.3, 9) == pytest.approx(0.3)
    assert v.params["GUID_TIMEOUT"] == 0.3
    v2 = ScriptedCopter(keep_params=True)  # answers with its old value: not taken
    assert _session(v2).write_param("GUID_TIMEOUT", 0.3, 9) is None


def test_set_guid_timeout_must_be_zero_or_within_the_limit():
    from companion.config.companion import DEFAULT_COMPANION_CONFIG, load_companion_config
    from companion.config.errors import ConfigError

    ok = load_companion_config(DEFAULT_COMPANION_CONFIG)
    assert ok.autopilot.ardupilot_max_guid_timeout_s == 0.5 and ok.autopilot.ardupilot_set_guid_timeout_s == 0.3
    assert load_companion_config(DEFAULT_COMPANION_CONFIG,
                                 sets=["autopilot.ardupilot.set_guid_timeout_s=0"]).autopilot.ardupilot_set_guid_timeout_s == 0
    for bad in ("0.6", "0.05"):  # above max_guid_timeout_s; below ArduPilot's 0.1 s floor
        with pytest.raises(ConfigError) as exc:
            load_companion_config(DEFAULT_COMPANION_CONFIG, sets=[f"autopilot.ardupilot.set_guid_timeout_s={bad}"])
        assert "autopilot.ardupilot.set_guid_timeout_s" in str(exc.value) and "[0.1, 0.5]" in str(exc.value)

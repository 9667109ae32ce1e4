"""The bundled vehicle's configuration error and the typed readers of the scenario world.

sim_vehicle never imports ``companion``: its parameter files are declared with :mod:`sim_vehicle.declare`
(the same file as ``companion/config/declare.py``); the scenario's world is read with :class:`Section`. Every error names the file,
the dotted key, the value and the allowed range, in one line:
``config/vehicle.yaml: vehicle.mass_kg = -1.0: out of range (allowed: (0, inf))``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable, Mapping

from sim_vehicle.declare import ConfigError, Problem, load_yaml_mapping

__all__ = ["VehicleConfigError", "Section", "check_number", "load_yaml_mapping"]


VehicleConfigError = ConfigError  # the one error class of sim_vehicle.declare (named for this package)
_MISSING = object()


def check_number(
    file: str,
    key: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: bool = False,
) -> float:
    """A finite real (or integer) within [lo, hi] (open ends on request)."""
    allowed = (
        f"{'(' if lo_open else '['}{'-inf' if lo is None else lo}, "
        f"{'inf' if hi is None else hi}{')' if hi_open else ']'}"
    )
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise VehicleConfigError(file, key, value, "must be an integer" if integer else "must be a number", allowed)
    if integer and not isinstance(value, int):
        raise VehicleConfigError(file, key, value, "must be an integer", allowed)
    if not math.isfinite(value):
        raise VehicleConfigError(file, key, value, "must be finite", allowed)
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise VehicleConfigError(file, key, value, "out of range", allowed)
    if hi is not None and (value > hi or (hi_open and value == hi)):
        raise VehicleConfigError(file, key, value, "out of range", allowed)
    return int(value) if integer else float(value)


class Section:
    """One mapping of a YAML file that remembers where it is; ``finish()`` rejects unknown keys."""

    def __init__(self, file: str | Path, prefix: str, data: Any, keys: Iterable[str] = ()) -> None:
        self.file = str(file)
        self.prefix = prefix
        self.expected = set(keys)  # the keys this mapping may hold (a missing one reports the unknown ones too)
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise VehicleConfigError(self.file, prefix or "<top>", data, "must be a mapping")
        self.data = dict(data)
        self._used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self._used.add(name)
        if name not in self.data:
            if default is _MISSING:
                missing = Problem(self.file, self.key(name), None, "required key is missing")
                raise VehicleConfigError(self.file, problems=self._unknown() + [missing])
            return default
        return self.data[name]

    def _unknown(self) -> list[Problem]:
        known = self._used | self.expected
        if not self.expected:
            return []
        allowed = ", ".join(sorted(known))
        return [Problem(self.file, self.key(str(k)), self.data[k], "unknown key", allowed)
                for k in sorted(map(str, set(map(str, self.data)) - known))]

    def section(self, name: str, default: Any = _MISSING, keys: Iterable[str] = ()) -> "Section":
        return Section(self.file, self.key(name), self.raw(name, default), keys)

    def number(self, name: str, default: Any = _MISSING, **limits: Any) -> float:
        return check_number(self.file, self.key(name), self.raw(name, default), **limits)

    def optional_number(self, name: str, **limits: Any) -> float | None:
        value = self.raw(name, None)
        return None if value is None else check_number(self.file, self.key(name), value, **limits)

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise VehicleConfigError(self.file, self.key(name), value, "must be a boolean", "true, false")
        return value

    def string(self, name: str, default: Any = _MISSING, *, choices: Iterable[str] | None = None) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            raise VehicleConfigError(self.file, self.key(name), value, "must be a string")
        if choices is not None:
            choices = list(choices)
            if value not in choices:
                raise VehicleConfigError(self.file, self.key(name), value, "unknown choice", ", ".join(choices))
        return value

    def vector(self, name: str, length: int, default: Any = _MISSING, **limits: Any) -> tuple[float, ...]:
        value = self.raw(name, default)
        if not isinstance(value, (list, tuple)) or len(value) != length:
            raise VehicleConfigError(self.file, self.key(name), value, f"must be a list of {length} numbers")
        return tuple(check_number(self.file, f"{self.key(name)}[{i}]", v, **limits) for i, v in enumerate(value))

    def items(self, name: str, default: Any = _MISSING) -> list[Any]:
        value = self.raw(name, default)
        if not isinstance(value, list):
            raise VehicleConfigError(self.file, self.key(name), value, "must be a list")
        return value

    def ignore(self, *names: str) -> None:
        """Mark keys that belong to another reader (the companion's) as known."""
        self._used.update(names)

    def finish(self) -> None:
        """Fail on keys nobody asked for (all of them, in one error): a typo must not silently fall back to a
        default."""
        known = self._used | self.expected
        unknown = sorted(set(map(str, self.data)) - known)
        if unknown:
            allowed = ", ".join(sorted(map(str, known)))
            problems = [Problem(self.file, self.key(k), self.data[k], "unknown key", allowed) for k in unknown]
            raise VehicleConfigError(self.file, problems=problems)

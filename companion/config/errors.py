"""Configuration errors (:class:`ConfigError`, from :mod:`companion.config.declare`), and the typed readers of
the scenario files (lists of obstacles whose keys depend on their kind; the flat parameter files are declared
in :mod:`companion.config.declare`'s way instead).

Every reader takes the file path and a dotted key so that an error says exactly where it is:
``config/scenarios/a.yaml: obstacles[0].radius_m = -1.0: must be > 0 (allowed: (0, inf))``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable, Mapping

from companion.config.declare import ConfigError, Problem, load_yaml_mapping

__all__ = ["ConfigError", "Section", "check_number", "load_yaml_mapping"]


_MISSING = object()


class Section:
    """A view on one mapping of a YAML file that remembers where it is, for error messages."""

    def __init__(self, file: str | Path, prefix: str, data: Any, keys: Iterable[str] = ()) -> None:
        self.file = str(file)
        self.prefix = prefix
        self.expected = set(keys)  # the keys this mapping may hold (a missing one reports the unknown ones too)
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(self.file, prefix or "<top>", data, "must be a mapping", "a mapping of keys")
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
                raise ConfigError(self.file, problems=self._unknown() + [missing])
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

    def number(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        hi_open: bool = False,
        integer: bool = False,
    ) -> float:
        value = self.raw(name, default)
        return check_number(
            self.file, self.key(name), value, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, integer=integer
        )

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise ConfigError(self.file, self.key(name), value, "must be a boolean", "true, false")
        return value

    def string(self, name: str, default: Any = _MISSING, *, choices: Iterable[str] | None = None) -> str:
        value = self.raw(name, default)
        if choices is not None:
            choices = list(choices)
        if not isinstance(value, str):
            allowed = ", ".join(choices) if choices is not None else "a string"
            raise ConfigError(self.file, self.key(name), value, "must be a string", allowed)
        if choices is not None:
            if value not in choices:
                raise ConfigError(self.file, self.key(name), value, "unknown choice", ", ".join(choices))
        return value

    def vector(self, name: str, length: int, default: Any = _MISSING) -> tuple[float, ...]:
        value = self.raw(name, default)
        if not isinstance(value, (list, tuple)) or len(value) != length:
            raise ConfigError(
                self.file, self.key(name), value, f"must be a list of {length} numbers", f"[x0, ..., x{length - 1}]"
            )
        return tuple(check_number(self.file, f"{self.key(name)}[{i}]", v) for i, v in enumerate(value))

    def items(self, name: str, default: Any = _MISSING) -> list[Any]:
        value = self.raw(name, default)
        if not isinstance(value, list):
            raise ConfigError(self.file, self.key(name), value, "must be a list", "a YAML list")
        return value

    def finish(self) -> None:
        """Fail on keys nobody asked for (all of them, in one error): a typo must not silently fall back to a
        default."""
        known = self._used | self.expected
        unknown = sorted(set(map(str, self.data)) - known)
        if unknown:
            allowed = ", ".join(sorted(map(str, known)))
            problems = [Problem(self.file, self.key(k), self.data[k], "unknown key", allowed) for k in unknown]
            raise ConfigError(self.file, problems=problems)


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
    """Check that ``value`` is a finite real (or an integer) within the given range."""
    lo_b = "(" if lo_open or lo is None else "["
    hi_b = ")" if hi_open or hi is None else "]"
    allowed = f"{lo_b}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{hi_b}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(file, key, value, "must be an integer" if integer else "must be a number", allowed)
    if integer and not isinstance(value, int):
        raise ConfigError(file, key, value, "must be an integer", allowed)
    if not math.isfinite(value):
        raise ConfigError(file, key, value, "must be finite", allowed)
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ConfigError(file, key, value, "out of range", allowed)
    if hi is not None and (value > hi or (hi_open and value == hi)):
        raise ConfigError(file, key, value, "out of range", allowed)
    return int(value) if integer else float(value)

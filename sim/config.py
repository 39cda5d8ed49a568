"""Validated reading of the TOML files that describe vehicles, sensors and scenarios.

Every value is read through :class:`Section`, which knows the dotted path of the
table it reads from, so that a bad file fails with an error naming the field
(``vehicle.inertia_kg_m2[1]: must be > 0, got -0.002``) instead of a NaN that
surfaces seconds into a flight.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration file or table is invalid; the message names the field."""


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning syntax errors into :class:`ConfigError` with the path."""
    path = Path(path)
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: no such file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc


def bundled_path(name_or_path: str | Path, directory: Path, what: str) -> Path:
    """A bundled file by name (``directory/NAME.toml``) or a path; unknown names list the bundled ones."""
    path = Path(name_or_path)
    if path.suffix:
        return path
    path = directory / f"{name_or_path}.toml"
    if not path.exists():
        known = ", ".join(sorted(p.stem for p in directory.glob("*.toml")))
        raise ConfigError(f"{what.split()[-1]}: unknown {what} {str(name_or_path)!r}; bundled: {known}")
    return path


_MISSING = object()


@dataclass
class Section:
    """A TOML table with the dotted path it came from, for error messages."""

    data: dict[str, Any]
    path: str

    def _name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.data

    def table(self, key: str, default: Any = _MISSING) -> Section:
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise ConfigError(f"{self._name(key)}: missing table")
            value = {} if default is None else default
        if not isinstance(value, dict):
            raise ConfigError(f"{self._name(key)}: must be a table, got {type(value).__name__}")
        return Section(value, self._name(key))

    def tables(self, key: str) -> list[Section]:
        """An array of tables (``[[key]]``); absent means empty."""
        value = self.data.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise ConfigError(f"{self._name(key)}: must be an array of tables")
        return [Section(v, f"{self._name(key)}[{i}]") for i, v in enumerate(value)]

    def number(
        self,
        key: str,
        default: Any = _MISSING,
        *,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
        lt: float | None = None,
    ) -> float:
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise ConfigError(f"{self._name(key)}: missing field")
            value = default
        return check_number(self._name(key), value, gt=gt, ge=ge, le=le, lt=lt)

    def vector(self, key: str, size: int, default: Any = _MISSING, **bounds: float) -> tuple[float, ...]:
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise ConfigError(f"{self._name(key)}: missing field")
            value = default
        if not isinstance(value, (list, tuple)) or len(value) != size:
            raise ConfigError(f"{self._name(key)}: must be a list of {size} numbers, got {value!r}")
        return tuple(check_number(f"{self._name(key)}[{i}]", v, **bounds) for i, v in enumerate(value))

    def string(self, key: str, default: Any = _MISSING, *, choices: tuple[str, ...] | None = None) -> str:
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise ConfigError(f"{self._name(key)}: missing field")
            value = default
        if not isinstance(value, str):
            raise ConfigError(f"{self._name(key)}: must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise ConfigError(f"{self._name(key)}: unknown value {value!r}; expected one of {', '.join(choices)}")
        return value

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise ConfigError(f"{self._name(key)}: missing field")
            value = default
        if not isinstance(value, bool):
            raise ConfigError(f"{self._name(key)}: must be true or false, got {value!r}")
        return value

    def integer(self, key: str, default: Any = _MISSING, *, ge: int | None = None) -> int:
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise ConfigError(f"{self._name(key)}: missing field")
            value = default
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{self._name(key)}: must be an integer, got {value!r}")
        if ge is not None and value < ge:
            raise ConfigError(f"{self._name(key)}: must be >= {ge}, got {value}")
        return value


def check_number(
    name: str,
    value: Any,
    *,
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
    lt: float | None = None,
) -> float:
    """Return ``value`` as a finite float within the bounds, or raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name}: must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{name}: must be finite, got {value}")
    if gt is not None and not value > gt:
        raise ConfigError(f"{name}: must be > {gt}, got {value}")
    if ge is not None and not value >= ge:
        raise ConfigError(f"{name}: must be >= {ge}, got {value}")
    if lt is not None and not value < lt:
        raise ConfigError(f"{name}: must be < {lt}, got {value}")
    if le is not None and not value <= le:
        raise ConfigError(f"{name}: must be <= {le}, got {value}")
    return value

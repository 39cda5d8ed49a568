"""Validated reading of the TOML files that describe vehicles, sensors and scenarios.

Every value is read through :class:`Section`, which knows the dotted path of the
table it reads from, so that a bad file fails with an error naming the field
(``vehicle.inertia_kg_m2[1]: must be > 0, got -0.002``) instead of a NaN that
surfaces seconds into a flight.
"""

from __future__ import annotations

import contextlib
import difflib
import math
import re
import tomllib
from dataclasses import dataclass, field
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

#: While :func:`recording` is active: every field a parser asks for, as (table path with array
#: indices as ``[]``, key, kind, default or None, details) — what the configuration reference
#: (``tools/config_reference.py``) is generated from, so that it is the parsers' own view.
_RECORD: list | None = None


@contextlib.contextmanager
def recording():
    """Collect every field the parsers ask for while the block runs (a list of tuples)."""
    global _RECORD
    saved, _RECORD = _RECORD, []
    try:
        yield _RECORD
    finally:
        _RECORD = saved


@dataclass
class Section:
    """A TOML table with the dotted path it came from, for error messages.

    Every key the parser asks for is remembered (present or not), and every table it opens, so
    that :meth:`reject_unknown` can refuse what no parser asked for — a typo (``mas_kg``,
    ``[disturbance]``) is an error naming the key and the nearest one the parser knows, never
    a value silently dropped."""

    data: dict[str, Any]
    path: str
    _asked: set = field(default_factory=set, repr=False, compare=False)
    _children: list = field(default_factory=list, repr=False, compare=False)

    def _name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def _note(self, key: str, kind: str, default: Any = _MISSING, **details: Any) -> None:
        if default is _MISSING and key in self._asked:
            default = "optional"  # asked about with has() first: read only when present
        elif default is None:
            default = "none"  # optional, off when absent
        self._asked.add(key)
        if _RECORD is not None:
            _RECORD.append((re.sub(r"\[\d+\]", "[]", self.path), key, kind,
                            None if default is _MISSING else default, details))  # fmt: skip

    def _child(self, data: dict, path: str) -> Section:
        child = Section(data, path)
        self._children.append(child)
        return child

    def _missing(self, key: str, what: str) -> ConfigError:
        """A missing field's error, naming a present key that looks like a typo of it."""
        near = difflib.get_close_matches(key, [k for k in self.data if k not in self._asked], n=1, cutoff=0.6)
        hint = f" ({self._name(near[0])} is there: a typo?)" if near else ""
        return ConfigError(f"{self._name(key)}: missing {what}{hint}")

    def has(self, key: str) -> bool:
        self._asked.add(key)
        return key in self.data

    def raw(self, key: str, default: Any = None, kind: str = "value") -> Any:
        """The value as TOML gave it (for a parser that checks it itself; ``kind`` describes it
        for the reference)."""
        self._note(key, kind, "optional" if default is None else default)
        return self.data.get(key, default)

    def items(self, exclude: tuple[str, ...] = ()) -> dict[str, Any]:
        """Every key and value but ``exclude`` (all taken as known: for tables passed on whole)."""
        self._asked.update(self.data)
        return {k: v for k, v in self.data.items() if k not in exclude}

    def unknown(self) -> list[tuple[str, str | None]]:
        """Every key no parser asked for, here and in the tables opened from here: (dotted
        name, the nearest key that was asked for or None)."""
        out = []
        for key in self.data:
            if key not in self._asked:
                near = difflib.get_close_matches(key, sorted(self._asked), n=1, cutoff=0.6)
                out.append((self._name(key), near[0] if near else None))
        for child in self._children:
            out += child.unknown()
        return out

    def reject_unknown(self) -> None:
        """Raise :class:`ConfigError` for the first key no parser asked for."""
        bad = self.unknown()
        if bad:
            name, near = bad[0]
            hint = f"; did you mean {near!r}?" if near else f"; known here: {', '.join(sorted(self._known_at(name)))}"
            more = f" (and {len(bad) - 1} more: {', '.join(n for n, _ in bad[1:4])})" if len(bad) > 1 else ""
            raise ConfigError(f"{name}: unknown key{hint}{more}")

    def _known_at(self, name: str) -> set:
        owner = name.rsplit(".", 1)[0] if "." in name else ""
        stack = [self]
        while stack:
            sec = stack.pop()
            if sec.path == owner:
                return sec._asked
            stack += sec._children
        return set()

    def table(self, key: str, default: Any = _MISSING) -> Section:
        self._note(key, "table", _MISSING if default is _MISSING else "optional")
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise self._missing(key, "table")
            value = {} if default is None else default
        if not isinstance(value, dict):
            raise ConfigError(f"{self._name(key)}: must be a table, got {type(value).__name__}")
        return self._child(value, self._name(key))

    def tables(self, key: str) -> list[Section]:
        """An array of tables (``[[key]]``); absent means empty."""
        self._note(key, "array of tables", "none")
        value = self.data.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise ConfigError(f"{self._name(key)}: must be an array of tables")
        return [self._child(v, f"{self._name(key)}[{i}]") for i, v in enumerate(value)]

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
        self._note(key, "number", default, gt=gt, ge=ge, le=le, lt=lt)
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise self._missing(key, "field")
            value = default
        return check_number(self._name(key), value, gt=gt, ge=ge, le=le, lt=lt)

    def vector(self, key: str, size: int, default: Any = _MISSING, **bounds: float) -> tuple[float, ...]:
        self._note(key, f"{size} numbers", default, **bounds)
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise self._missing(key, "field")
            value = default
        if not isinstance(value, (list, tuple)) or len(value) != size:
            raise ConfigError(f"{self._name(key)}: must be a list of {size} numbers, got {value!r}")
        return tuple(check_number(f"{self._name(key)}[{i}]", v, **bounds) for i, v in enumerate(value))

    def string(self, key: str, default: Any = _MISSING, *, choices: tuple[str, ...] | None = None) -> str:
        self._note(key, "string", default, choices=choices)
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise self._missing(key, "field")
            value = default
        if not isinstance(value, str):
            raise ConfigError(f"{self._name(key)}: must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise ConfigError(f"{self._name(key)}: unknown value {value!r}; expected one of {', '.join(choices)}")
        return value

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        self._note(key, "boolean", default)
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise self._missing(key, "field")
            value = default
        if not isinstance(value, bool):
            raise ConfigError(f"{self._name(key)}: must be true or false, got {value!r}")
        return value

    def integer(self, key: str, default: Any = _MISSING, *, ge: int | None = None) -> int:
        self._note(key, "integer", default, ge=ge)
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                raise self._missing(key, "field")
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

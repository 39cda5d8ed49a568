"""Reading the TOML files that describe vehicles, sensors, controllers and scenarios.

The files' schema (every field, its type, range and default) is :mod:`firmware_link.schema`'s pydantic
models; here are the pieces every reader shares: the error type, which names the field
(``vehicle.inertia_kg_m2[1]: must be > 0.0, got -0.002``) so that a bad file fails before a
flight instead of as a NaN seconds into one, the TOML loader and the bundled-name lookup.
"""

from __future__ import annotations

import json
import re
import tomllib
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


def dump_toml(data: dict, comment: str | None = None) -> str:
    """Plain data (tables of numbers, strings, booleans and lists of them; lists of tables) as TOML
    text that :func:`load_toml` reads back to the same data (None values are left out)."""

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v) if isinstance(v, int) else repr(float(v))
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"{type(v).__name__} is not a TOML value")

    def key(k: str) -> str:
        return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)

    def table(d: dict, prefix: str, lines: list[str]) -> None:
        subs = []
        for k, v in d.items():
            if v is None:
                continue
            if isinstance(v, dict):
                subs.append((k, v, False))
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                subs.append((k, v, True))
            else:
                lines.append(f"{key(k)} = {value(v)}")
        for k, v, many in subs:
            name = f"{prefix}.{key(k)}" if prefix else key(k)
            for item in (v if many else [v]):
                lines += ["", f"[[{name}]]" if many else f"[{name}]"]
                table(item, name, lines)

    lines = [f"# {comment}"] if comment else []
    table(data, "", lines)
    return "\n".join(lines) + "\n"

"""Reading the TOML files that describe vehicles, sensors, controllers and scenarios.

The files' schema (every field, its type, range and default) is :mod:`sim.schema`'s pydantic
models; here are the pieces every reader shares: the error type, which names the field
(``vehicle.inertia_kg_m2[1]: must be > 0.0, got -0.002``) so that a bad file fails before a
flight instead of as a NaN seconds into one, the TOML loader and the bundled-name lookup.
"""

from __future__ import annotations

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

"""The bundled controller files (``hil/controllers/``) and controller files by path.

The schema and its parsing are :mod:`firmware_link.controller_file`'s.
"""

from __future__ import annotations

from pathlib import Path

from controller.config import ControllerConfig
from firmware_link.controller_file import parse_controller_config
from firmware_link.files import bundled_path, load_toml

CONTROLLER_DIR = Path(__file__).parent / "controllers"


def load_controller_config(name_or_path: str | Path | None = None) -> ControllerConfig:
    """A controller file: a bundled name (``default``) or a path; None: the defaults."""
    if name_or_path is None:
        return ControllerConfig()
    return parse_controller_config(load_toml(bundled_path(name_or_path, CONTROLLER_DIR, "controller")))

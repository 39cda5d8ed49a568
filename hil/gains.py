"""Controller TOML files (``--gains FILE``) into :class:`controller.config.ControllerConfig`.

Validated like the scenarios: an unknown key, a wrong type or a value out of range is a
:class:`sim.config.ConfigError` naming the field (``controller.ftfosmc.p2: must be > 0``).
The bundled ``hil/controllers/default.toml`` lists every key with its default.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from controller.config import LAW_NAMES, ControllerConfig, DemandLimits, RecoveryConfig, TakeoffConfig
from controller.laws import BsmcGains, FosmcGains, FtfosmcGains
from sim.config import ConfigError, Section, bundled_path, load_toml

CONTROLLER_DIR = Path(__file__).parent / "controllers"
_TABLES = {"ftfosmc": FtfosmcGains, "fosmc": FosmcGains, "bsmc": BsmcGains, "limits": DemandLimits,
           "takeoff": TakeoffConfig, "recovery": RecoveryConfig}  # fmt: skip
#: Lower bounds per field (``gt`` 0 unless listed): orders in (0, 1) are checked by the laws too.
_GE_ZERO = {"delta1", "delta3", "lam", "lam_p", "eta", "k", "idle_thrust_fraction", "spool_up_s", "loop_delay_s",
            "liftoff_height_m", "liftoff_speed_m_s", "disturbance_observer_hz", "boundary"}  # fmt: skip
_OPEN_UNIT = {"r", "alpha"}


def _number(sec: Section, name: str, default: float) -> float:
    if name in _OPEN_UNIT:
        return sec.number(name, default, gt=0.0, lt=1.0)
    if name in _GE_ZERO:
        return sec.number(name, default, ge=0.0)
    return sec.number(name, default, gt=0.0)


def _table(sec: Section, cls, default):
    unknown = set(sec.data) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise ConfigError(f"{sec.path}: unknown key(s) {', '.join(sorted(unknown))}")
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name in sec.data:
            if f.name == "sigma_clip":
                kw[f.name] = sec.number(f.name, getattr(default, f.name), gt=0.0)
            else:
                kw[f.name] = _number(sec, f.name, getattr(default, f.name))
    return dataclasses.replace(default, **kw)


def parse_controller_config(root: Section, base: ControllerConfig | None = None) -> ControllerConfig:
    base = base or ControllerConfig()
    scalars = {f.name for f in dataclasses.fields(ControllerConfig)} - set(_TABLES)
    unknown = set(root.data) - scalars - set(_TABLES)
    if unknown:
        raise ConfigError(f"{root.path}: unknown key(s) {', '.join(sorted(unknown))}")
    kw: dict = {}
    # In the dataclass's order (a set's order changes from run to run: the reference is generated from this).
    for name in [f.name for f in dataclasses.fields(ControllerConfig) if f.name in scalars and f.name in root.data]:
        default = getattr(base, name)
        if name == "law":
            kw[name] = root.string("law", default, choices=LAW_NAMES)
        elif name == "kernel":
            kw[name] = root.string("kernel", default, choices=("python", "numba"))
        elif name == "bandwidth":
            kw[name] = root.string("bandwidth", default, choices=("auto", "fixed"))
        elif name == "disturbance_observer":
            kw[name] = root.string(name, default, choices=("auto", "on", "off"))
        elif name == "measured_accel":
            kw[name] = root.boolean(name, default)
        elif name == "max_tilt_deg":
            kw[name] = root.number(name, default, gt=0.0, lt=80.0)
        else:
            kw[name] = _number(root, name, getattr(base, name))
    for name, cls in _TABLES.items():
        if root.has(name):
            kw[name] = _table(root.table(name), cls, getattr(base, name))
    try:
        return dataclasses.replace(base, **kw)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc


def load_controller_config(name_or_path: str | Path | None = None) -> ControllerConfig:
    """A controller file: a bundled name (``default``) or a path; None: the defaults."""
    if name_or_path is None:
        return ControllerConfig()
    path = bundled_path(name_or_path, CONTROLLER_DIR, "controller")
    return parse_controller_config(Section(load_toml(path), "controller"))


def config_summary(cfg: ControllerConfig) -> dict:
    """The configuration as plain data, for the metrics' echo."""
    return dataclasses.asdict(cfg)

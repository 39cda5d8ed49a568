"""The controller file's schema (``--gains FILE``, a scenario's ``[controller]``, the vehicle's
parameter file): a TOML table into :class:`controller.config.ControllerConfig`, and back.

Validated like the scenarios: an unknown key, a wrong type or a value out of range is a
:class:`firmware_link.files.ConfigError` naming the field (``controller.ftfosmc.p2: must be > 0``).
Here, below every reader of it (the ground station's parameter table sets fields through it;
:mod:`hil.gains` finds the bundled files): pure, no I/O. The bundled
``hil/controllers/default.toml`` lists every key with its default.
"""

from __future__ import annotations

import dataclasses

from pydantic import create_model

from controller.config import LAW_NAMES, ControllerConfig, DemandLimits, RecoveryConfig, TakeoffConfig
from controller.laws import BsmcGains, FosmcGains, FtfosmcGains
from firmware_link.files import ConfigError
from firmware_link.schema import Boolean, Schema, choice, number, validate

_TABLES = {"ftfosmc": FtfosmcGains, "fosmc": FosmcGains, "bsmc": BsmcGains, "limits": DemandLimits,
           "takeoff": TakeoffConfig, "recovery": RecoveryConfig}  # fmt: skip
#: Lower bounds per field (``gt`` 0 unless listed): orders in (0, 1) are checked by the laws too.
_GE_ZERO = {"delta1", "delta3", "lam", "lam_p", "eta", "k", "idle_thrust_fraction", "spool_up_s", "loop_delay_s",
            "liftoff_height_m", "liftoff_speed_m_s", "disturbance_observer_hz", "boundary"}  # fmt: skip
_OPEN_UNIT = {"r", "alpha"}
#: The string fields' choices and the other fields whose type or range is not the rule above.
_SPECIAL = {"law": choice(*LAW_NAMES), "kernel": choice("python", "numba"), "bandwidth": choice("auto", "fixed"),
            "vehicle_limits": choice("auto", "fixed"),
            "disturbance_observer": choice("auto", "on", "off"), "measured_accel": Boolean,
            "hover_thrust_estimator": choice("auto", "on", "off"),
            "hover_thrust_time_constant_s": number(ge=0.05, le=100.0),
            "max_tilt_deg": number(gt=0.0, lt=80.0)}  # fmt: skip


def _field_type(name: str):
    if name in _SPECIAL:
        return _SPECIAL[name]
    if name in _OPEN_UNIT:
        return number(gt=0.0, lt=1.0)
    return number(ge=0.0) if name in _GE_ZERO else number(gt=0.0)


def _table_model(name: str, cls) -> type[Schema]:
    """The schema of a dataclass's table: its fields, their defaults, the bounds above."""
    default = cls()
    fields = {f.name: (_field_type(f.name), getattr(default, f.name)) for f in dataclasses.fields(cls)}
    return create_model(f"{cls.__name__}Table", __base__=Schema, __doc__=f"``[{name}]`` ({cls.__name__})", **fields)


def _controller_model() -> type[Schema]:
    base = ControllerConfig()
    fields: dict = {}
    for f in dataclasses.fields(ControllerConfig):
        if f.name in _TABLES:
            model = _table_model(f.name, _TABLES[f.name])
            fields[f.name] = (model, model())
        else:
            fields[f.name] = (_field_type(f.name), getattr(base, f.name))
    return create_model("ControllerFile", __base__=Schema, __doc__="A controller file (or a scenario's [controller])",
                        **fields)  # fmt: skip


#: The controller file's schema (every field of :class:`controller.config.ControllerConfig`).
ControllerFile = _controller_model()


def parse_controller_config(data: dict | Schema, base: ControllerConfig | None = None,
                            path: str = "controller") -> ControllerConfig:  # fmt: skip
    """A :class:`ControllerConfig`: ``base`` (default: the defaults) with what the file sets."""
    f = data if isinstance(data, Schema) else validate(ControllerFile, data, path)
    base = base or ControllerConfig()
    kw: dict = {}
    for name in f.given():
        value = getattr(f, name)
        if name in _TABLES:
            kw[name] = dataclasses.replace(getattr(base, name), **{k: getattr(value, k) for k in value.given()})
        else:
            kw[name] = value
    try:
        return dataclasses.replace(base, **kw)
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def config_summary(cfg: ControllerConfig) -> dict:
    """The configuration as plain data, for the metrics' echo."""
    return dataclasses.asdict(cfg)

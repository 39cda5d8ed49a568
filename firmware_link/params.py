"""The vehicle's parameters, as the MAVLink parameter protocol sees them (``PARAM_*``).

Every numeric field of the controller (:class:`controller.config.ControllerConfig`: each law's
gains and orders, the demand limits, take-off, recovery, the cascade's own settings), the
companion's failsafe timeouts (:class:`firmware_link.companion.CompanionConfig`) and, read only,
the estimator's noise settings — one table, one name of at most 16 characters each, built from
the fields themselves (so a field added to the controller is a parameter without a second list):
the table's prefix (``FT_`` FTFOSMC, ``FO_`` FOSMC, ``BS_`` BSMC, ``LIM_`` the governor's limits,
``TKO_`` take-off, ``REC_`` recovery, ``CTL_`` the cascade, ``FS_`` failsafes, ``EKF_`` the
estimator), then the field's words abbreviated (:data:`ABBREVIATIONS`), units dropped (every value
is in the field's SI unit). ``docs/parameters.md`` lists them all (``tools/param_reference.py``).

A set is checked as the controller file would be (the same schema: a gain out of range is
refused with the field's own error), then by when it may change:

* ``flight`` — the laws' gains (not their fractional orders): applied between two cycles, the
  whole set at once (:meth:`controller.cascade.CascadeController.retune`);
* ``ground`` — everything else: applied before arming (the controller and phases rebuilt), refused
  in the air (the order of a fractional law sets its memories' coefficients; a limit or a
  failsafe changed mid-flight changes what the flight was cleared for);
* ``read-only`` — the estimator's noise, the sensor profile's (change it in the sensors file).

Pure: no I/O. :class:`firmware_link.gcs.GroundStation` speaks the protocol over a link.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from controller.config import ControllerConfig
from firmware_link.controller_file import parse_controller_config
from firmware_link.files import ConfigError

#: The tables' prefixes (None: the controller's own top-level fields).
PREFIXES = {"ftfosmc": "FT", "fosmc": "FO", "bsmc": "BS", "limits": "LIM", "takeoff": "TKO", "recovery": "REC",
            None: "CTL"}  # fmt: skip
#: Words dropped from a field's name: its unit (the value is in it).
UNIT_WORDS = {"m", "s", "deg", "hz", "rad", "s2", "s3", "n", "kg", "per", "us"}
ABBREVIATIONS = {
    "horizontal": "HOR", "vertical": "VER", "speed": "SPD", "accel": "ACC", "fraction": "FR", "thrust": "THR",
    "attitude": "ATT", "position": "POS", "disturbance": "DOB", "observer": "", "timeout": "TMO", "liftoff": "LIFT",
    "height": "HGT", "margin": "MRG", "boundary": "BND", "speedup": "SPDUP", "scale": "SCL", "authority": "AUTH",
    "filter": "FLT", "measured": "MEAS", "landing": "LAND", "governor": "GOV", "lateral": "LAT", "angle": "ANG",
    "gain": "G", "ratio": "R", "to": "", "climb": "CLB", "descent": "DSC", "spool": "SPL", "floor": "FLR",
    "limit": "LIM", "delay": "DLY", "sigma": "SIG", "watchdog": "WD", "deadline": "DL", "estimate": "EST",
    "lockstep": "LS", "connect": "CONN", "sigma_m": "SD", "release": "REL", "hover": "HOV", "estimator": "EST",
    "time": "T", "constant": "C",
}  # fmt: skip
#: The companion's failsafe settings that are parameters.
FAILSAFE_FIELDS = ("imu_timeout_s", "imu_gap_fail_s", "gps_timeout_s", "mocap_timeout_s", "estimate_timeout_s",
                   "peer_lost_s", "watchdog_position_m", "watchdog_hold_s", "deadline_watchdog_fraction")  # fmt: skip
#: The laws' gain tables: settable in flight, but for their fractional orders.
LAW_TABLES = ("ftfosmc", "fosmc", "bsmc")
ORDER_FIELDS = ("r", "alpha")
NAME_MAX = 16


def param_name(prefix: str, field: str) -> str:
    words = [w for w in field.split("_") if w not in UNIT_WORDS]
    short = [ABBREVIATIONS.get(w, w.upper()) for w in words]
    return "_".join([prefix, *(w for w in short if w)])


@dataclass(frozen=True)
class Param:
    name: str
    path: str  # "ftfosmc.delta1", "max_tilt_deg", "failsafe.gps_timeout_s", "estimator.gps_vel_sigma_m_s"
    when: str  # "flight", "ground" or "read-only"
    kind: str = "float"  # "float", "bool" (0 or 1), "optional" (NaN: none — the field's automatic value)


class ParamError(ValueError):
    """A set refused: the message says why (it goes to the ground station as a STATUSTEXT)."""


def _controller_params(cfg: ControllerConfig) -> list[Param]:
    out = []
    for f in dataclasses.fields(ControllerConfig):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            for g in dataclasses.fields(v):
                x = getattr(v, g.name)
                kind = "optional" if g.name == "sigma_clip" else "float"
                if kind == "float" and not isinstance(x, (int, float)):
                    continue  # a per-axis array: the file's, not a parameter
                when = "flight" if f.name in LAW_TABLES and g.name not in ORDER_FIELDS else "ground"
                out.append(Param(param_name(PREFIXES[f.name], g.name), f"{f.name}.{g.name}", when, kind))
        elif isinstance(v, bool):
            out.append(Param(param_name("CTL", f.name), f.name, "ground", "bool"))
        elif isinstance(v, (int, float)):
            out.append(Param(param_name("CTL", f.name), f.name, "ground"))
    return out


ESTIMATOR_FIELDS = {"EKF_GPS_H_SD": ("gps_pos_sigma_m", 0), "EKF_GPS_V_SD": ("gps_pos_sigma_m", 1),
                    "EKF_GPS_VEL_SD": ("gps_vel_sigma_m_s", None), "EKF_BARO_SD": ("baro_sigma_m", None),
                    "EKF_ACC_PSD": ("accel_noise_psd", None), "EKF_GATE_SD": ("gate_sigma", None),
                    "EKF_HORIZON": ("fusion_horizon_s", None)}  # fmt: skip


class ParamTable:
    """The parameters of one flight: their current values (``controller``, ``failsafe``: the
    companion's config, ``estimator``: its :class:`controller.estimator.EstimatorConfig` or None)
    and the protocol's index order (sorted by name, as PX4 and ArduPilot list theirs)."""

    def __init__(self, controller: ControllerConfig, failsafe=None, estimator=None) -> None:
        self.controller = controller
        self.failsafe = failsafe
        self.estimator = estimator
        params = _controller_params(controller)
        if failsafe is not None:
            params += [Param(param_name("FS", f), f"failsafe.{f}", "ground") for f in FAILSAFE_FIELDS]
        if estimator is not None:
            params += [Param(n, f"estimator.{fld}" + ("" if i is None else f"[{i}]"), "read-only")
                       for n, (fld, i) in ESTIMATOR_FIELDS.items()]  # fmt: skip
        self.params = sorted(params, key=lambda p: p.name)
        self.by_name = {p.name: p for p in self.params}
        if len(self.by_name) != len(self.params):
            raise AssertionError("two parameters with one name")  # the abbreviations must keep them apart
        too_long = [p.name for p in self.params if len(p.name) > NAME_MAX]
        if too_long:
            raise AssertionError(f"parameter names over {NAME_MAX} characters: {too_long}")

    def __len__(self) -> int:
        return len(self.params)

    def index(self, name: str) -> int:
        return self.params.index(self.by_name[name])

    def value(self, p: Param) -> float:
        """The parameter's value as the protocol carries it (a float; NaN: none, bool: 0/1)."""
        head, _, rest = p.path.partition(".")
        if head == "failsafe":
            return float(getattr(self.failsafe, rest))
        if head == "estimator":
            fld, _, idx = rest.partition("[")
            v = getattr(self.estimator, fld)
            return float(v[int(idx[:-1])] if idx else v)
        v = getattr(getattr(self.controller, head), rest) if rest else getattr(self.controller, head)
        return math.nan if v is None else float(v)

    def with_value(self, name: str, value: float, airborne: bool):
        """``(controller, failsafe)`` with ``name`` set to ``value``, checked: a :class:`ParamError`
        names the parameter and why (unknown, read only, not in the air, out of range — the
        controller file's own error)."""
        p = self.by_name.get(name)
        if p is None:
            raise ParamError(f"{name}: no such parameter")
        if p.when == "read-only":
            raise ParamError(f"{name}: read only (the sensor profile's; set it in the sensors file)")
        if airborne and p.when != "flight":
            why = "a fractional order sets the memories' coefficients" if p.path.endswith(ORDER_FIELDS) else \
                "it changes what the flight was cleared for"  # fmt: skip
            raise ParamError(f"{name}: not in the air ({why}); land first")
        if p.kind == "bool":
            if value not in (0.0, 1.0):
                raise ParamError(f"{name}: 0 or 1, got {value:g}")
            value = bool(value)
        elif p.kind == "optional" and math.isnan(value):
            value = None
        elif not math.isfinite(value):
            raise ParamError(f"{name}: must be finite, got {value}")
        head, _, rest = p.path.partition(".")
        if head == "failsafe":
            if value < 0.0:
                raise ParamError(f"{name}: must be >= 0, got {value:g}")
            return self.controller, dataclasses.replace(self.failsafe, **{rest: float(value)})
        if value is None:  # an optional field back to its automatic value (a file cannot say none)
            table = dataclasses.replace(getattr(self.controller, head), **{rest: None})
            return dataclasses.replace(self.controller, **{head: table}), self.failsafe
        data = {head: {rest: value}} if rest else {head: value}
        try:
            cfg = parse_controller_config(data, self.controller, path=name)
        except ConfigError as exc:
            raise ParamError(str(exc).replace(f"{name}.{head}.{rest}" if rest else f"{name}.{head}", name)) from None
        return cfg, self.failsafe

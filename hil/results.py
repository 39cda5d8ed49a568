"""A flight's record and result: what every runner (in-process, SITL, a board) hands the metrics
and the verdict (:mod:`hil.metrics`, :mod:`hil.verdict`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from hil.metrics import flight_metrics
from hil.verdict import VerdictConfig, judge


@dataclass
class FlightRecord:
    t: np.ndarray
    position: np.ndarray
    position_ref: np.ndarray
    euler: np.ndarray
    attitude_ref: np.ndarray
    inputs: np.ndarray  # Γ1 demanded, Γ2, Γ3, Γ4 demanded
    levels: np.ndarray
    sliding: np.ndarray
    disturbance: np.ndarray  # external force (N, world) and torque (N·m, body)
    airborne: np.ndarray  # False while resting on the ground
    est_position: np.ndarray | None = None  # what the controller was given
    est_velocity: np.ndarray | None = None
    est_euler: np.ndarray | None = None
    velocity: np.ndarray | None = None
    quaternion: np.ndarray | None = None
    est_quaternion: np.ndarray | None = None
    phase: np.ndarray | None = None  # index into controller.phases.PHASES
    mission_ref: np.ndarray | None = None  # the mission's own reference (before the governor), where flown

    def window(self, sel) -> FlightRecord:
        """The periods ``sel`` (a slice or a boolean mask) of every series."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = None if v is None else v[sel]
        return FlightRecord(**out)


#: The columns of a flight's step rows (run_flight), in order: t, position (3), reference (3), the
#: mission's own reference (3), Euler (3), attitude reference (3), Γ1..Γ4 demanded, rotor commands
#: (4), sliding variables (6), external wrench (6), airborne, phase; with an estimator also its
#: position, velocity and Euler angles, the true velocity, the true and the estimated quaternion.
RECORD_LAYOUT = (("t", 0), ("position", 3), ("position_ref", 3), ("mission_ref", 3), ("euler", 3),
                 ("attitude_ref", 3), ("inputs", 4), ("levels", 4), ("sliding", 6), ("disturbance", 6),
                 ("airborne", 0), ("phase", 0))  # fmt: skip
EST_LAYOUT = (("est_position", 3), ("est_velocity", 3), ("est_euler", 3), ("velocity", 3), ("quaternion", 4),
              ("est_quaternion", 4))  # fmt: skip
RECORD_COLUMNS = sum(max(w, 1) for _, w in RECORD_LAYOUT)
EST_COLUMNS = sum(w for _, w in EST_LAYOUT)


def record_from_rows(rows: np.ndarray) -> FlightRecord:
    """A FlightRecord whose series are views of the step rows (``airborne`` and ``phase`` typed)."""
    out = {}
    c = 0
    layout = RECORD_LAYOUT + (EST_LAYOUT if rows.shape[1] > RECORD_COLUMNS else ())
    for name, width in layout:
        out[name] = rows[:, c] if width == 0 else rows[:, c : c + width]
        c += max(width, 1)
    out["airborne"] = out["airborne"] != 0.0
    out["phase"] = out["phase"].astype(np.int8)
    return FlightRecord(**out)


def mission_window(rec: FlightRecord, mission_start_s: float | None, duration_s: float) -> FlightRecord:
    """The mission's periods with the mission's clock (t = 0 at its start): what the metrics see."""
    if mission_start_s is None:
        return rec.window(slice(0, 0))
    tm = rec.t - mission_start_s
    sel = (tm >= -1e-9) & (tm < duration_s - 1e-9)
    w = rec.window(sel)
    w.t = w.t - mission_start_s
    return w


@dataclass
class FlightResult:
    scenario: str
    controller: str
    model: str
    rate_hz: float
    duration_s: float
    record: FlightRecord
    wall_s: float
    legs: list
    controller_faults: int
    plant_commands: dict
    estimator: str = "truth"
    sensors: str | None = None
    estimator_health: dict | None = None
    mission_start_s: float | None = 0.0
    transitions: list = field(default_factory=list)
    upsets: list = field(default_factory=list)  # controller.phases.Upset summaries
    failures: list = field(default_factory=list)
    failsafes: list = field(default_factory=list)  # the core's events: failsafes and notices, with times
    verdict_config: VerdictConfig = field(default_factory=VerdictConfig)
    max_tilt_deg: float = 35.0
    controller_config: dict | None = None
    bandwidth: dict | None = None
    hover_thrust_estimate: dict | None = None  # the hover-thrust estimator's end state (None: it did not fly)
    full_record: FlightRecord | None = None  # every period, the phases before and after the mission too
    verdict_source: str = "truth"  # what the verdict's figures come from ("estimate" on a real board)

    def verdict(self) -> dict:
        """The verdict over the mission's window and, with ``full_record``, the whole flight's phases."""
        rec = self.record
        reached = self.mission_start_s is not None
        return judge(rec.t, rec.position, rec.position_ref, rec.euler, rec.airborne, max_tilt_deg=self.max_tilt_deg,
                     reached_mission=reached, failures=list(self.failures), cfg=self.verdict_config,
                     source=self.verdict_source, full=self.full_record, mission_ref=rec.mission_ref)  # fmt: skip

    def metrics(self) -> dict:
        rec = self.record
        m = flight_metrics(rec, self.legs, self.duration_s, settle_band_m=self.verdict_config.settle_band_m) \
            if len(rec.t) else {"axes": {}, "finite": False}
        v = self.verdict()
        return {
            "scenario": self.scenario,
            "controller": self.controller,
            "model": self.model,
            "estimator": self.estimator,
            "sensors": self.sensors,
            "duration_s": self.duration_s,
            "rate_hz": self.rate_hz,
            "flight_ok": v["flight_ok"],
            "verdict": v,
            **m,
            "wall_s": self.wall_s,
            "realtime_factor": self.duration_s / self.wall_s if self.wall_s > 0 else None,
            "controller_faults": self.controller_faults,
            "plant_commands": self.plant_commands,
            "failsafes": list(self.failsafes),
            "phases": {"mission_start_s": self.mission_start_s,
                       "transitions": [{"t_s": t, "phase": p, "why": w} for t, p, w in self.transitions],
                       "upsets": list(self.upsets)},
            **({"bandwidth": self.bandwidth} if self.bandwidth else {}),
            "hover_thrust_estimate": self.hover_thrust_estimate,
            **({"controller_config": self.controller_config} if self.controller_config else {}),
            **({"estimation": estimation_metrics(rec), "estimator_health": self.estimator_health}
               if self.estimator != "truth" and len(rec.t) and rec.quaternion is not None else {}),
        }  # fmt: skip


def estimation_metrics(rec: FlightRecord) -> dict:
    """Estimate (what the controller was given) versus truth, over the airborne part.

    Attitude: the angle of the error rotation. The ground phases are left out: the
    plant's touchdown is an instantaneous inelastic impact (a 1 ms, ~30 g spike that a
    ±16 g accelerometer clips), which no estimator can follow; ``touchdown_max_error_m``
    reports what it costs, after the last airborne sample.
    """
    air = rec.airborne
    if not air.any():
        air = np.ones_like(air)
    qt, qe = rec.quaternion[air], rec.est_quaternion[air]
    dot = np.abs(np.sum(qt * qe, axis=1)).clip(0.0, 1.0)
    angle = 2.0 * np.arccos(dot)
    dp = np.linalg.norm(rec.est_position - rec.position, axis=1)
    dv = np.linalg.norm(rec.est_velocity - rec.velocity, axis=1)
    last_air = int(np.nonzero(rec.airborne)[0][-1]) if rec.airborne.any() else len(dp) - 1
    return {
        "attitude_rmse_deg": float(np.degrees(np.sqrt(np.mean(angle**2)))),
        "position_rmse_m": float(np.sqrt(np.mean(dp[air] ** 2))),
        "velocity_rmse_m_s": float(np.sqrt(np.mean(dv[air] ** 2))),
        "position_max_error_m": float(np.max(dp[air])),
        "touchdown_max_error_m": float(np.max(dp[last_air:])) if last_air < len(dp) else 0.0,
    }

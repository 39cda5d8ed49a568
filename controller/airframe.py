"""What a vehicle can do, from its model alone: its authority, the limits it flies within, and the
pre-flight check of a controller and a mission against them.

Pure (no I/O, no clock): the runners give it the vehicle model, the controller's configuration,
the loop period, and what the mission and the disturbances will ask (peak accelerations).

**The thrust margin** (``thrust_to_weight`` TW = 4 T_max / m g). Flying tilted at θ takes a
collective of m g / cos θ to hold altitude; what the attitude loop needs to turn the vehicle comes
out of the same rotors. :data:`ATTITUDE_RESERVE` of the full thrust is kept for it, so the
collective the position loop may use is ``(1 − ρ) TW`` weights and

    tilt limit      θ_max = acos(1 / ((1 − ρ) TW))              (never above max_tilt_deg)
    up acceleration a_up  = g ((1 − ρ) TW − 1)                   (level)
    horizontal      a_h   = g tan θ_max                         (at the tilt limit)

With ρ = 0.25: the paper's vehicle (TW 4.4) keeps the controller's 35°, TW 2 gets 48° (35°), TW 1.5
gets 27°. The reference governor is then given at most :data:`MISSION_SHARE` of each (the rest is
for the disturbance and for the loop's own corrections): a 1.5 TW vehicle is asked at most 2.5 m/s²
sideways and 0.6 m/s² up instead of the 2 and 1 of the defaults.

**The pre-flight check** (:func:`preflight`): what can be predicted before arming, each with its
figure and its limit — hover inside the actuator's range with margin; the mission's accelerations
plus the disturbance's inside what tilt and thrust give; the position loop's bandwidth under the
attitude loop's and the attitude loop's under the actuator's; the disturbance's angular
acceleration under the moment authority left at hover. A failed check refuses the flight with its
reason (``--force`` flies it anyway); :attr:`PreflightReport.disturbance_fraction` is the largest
share of the named disturbance every check accepts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from controller.config import ControllerConfig, effective_lag_s, loop_bandwidth_rad_s
from controller.mixer import Mixer
from controller.model import VehicleModel

#: Share of the full thrust kept for the attitude moments when the collective is at its limit.
ATTITUDE_RESERVE = 0.25
#: Share of the tilt's and the thrust margin's acceleration the mission (the governor) may ask.
MISSION_SHARE = 0.5
#: Hover at most this share of the full thrust: above it the rotors have too little room left to
#: both hold the weight and turn the vehicle (TW 1.33).
HOVER_SHARE_MAX = 0.75
#: A loop's bandwidth at most this share of the next inner one's (the inner loop must look
#: instantaneous to the outer: Table 2's attitude loop is 3× the position loop's).
BANDWIDTH_RATIO_MAX = 0.5
#: The disturbance's angular acceleration at most this share of the moment authority at hover.
ANGULAR_SHARE = 0.5
#: The position loop's bandwidth over γ s (Table 2's γ = 12 rad/s times the position scale s): fitted
#: on five generated airframes truth-fed under the paper's disturbance (scales 0.05–0.16: the
#: predicted RMSE within −15 % … +16 % of the flown one; docs/robust-flight.md).
TRACKING_KAPPA = 1.5
#: The predicted tracking RMSE at most this share of the verdict's bound (estimation noise, model error).
TRACKING_SHARE = 0.6


@dataclass(frozen=True)
class Authority:
    """What the vehicle can do (SI units; accelerations world frame, angular ones body axes)."""

    thrust_to_weight: float
    hover_share: float  # of the full thrust, at hover
    tilt_max_deg: float  # the tilt that still holds altitude with the attitude's reserve
    up_accel_m_s2: float  # the most upward acceleration, level, with the reserve
    angular_accel_rad_s2: tuple[float, float, float]  # roll, pitch, yaw at hover (one axis alone)
    lag_s: float  # the actuator's effective lag (controller.config.effective_lag_s)


def authority(model: VehicleModel, period_s: float = 0.0, loop_delay_s: float = 0.0) -> Authority:
    """The vehicle's :class:`Authority` for a loop of this period and transport delay."""
    tw = model.thrust_max_n * 4.0 / model.weight_n
    usable = (1.0 - ATTITUDE_RESERVE) * tw
    tilt = math.degrees(math.acos(min(1.0, 1.0 / usable))) if usable > 0 else 0.0
    lim = Mixer(model).moment_limits()
    alpha = tuple(float(lim[k] / model.inertia_kg_m2[k]) for k in range(3))
    return Authority(thrust_to_weight=tw, hover_share=1.0 / tw, tilt_max_deg=tilt,
                     up_accel_m_s2=model.gravity_m_s2 * (usable - 1.0),
                     angular_accel_rad_s2=alpha,
                     lag_s=effective_lag_s(model.rotor_time_constant_s, loop_delay_s, period_s))  # fmt: skip


def fit_to_vehicle(cfg: ControllerConfig, model: VehicleModel) -> ControllerConfig:
    """``cfg`` with its tilt and the governor's limits lowered to what the vehicle can give
    (module docstring); never raised, so the paper's vehicle keeps every default. ``vehicle_limits
    = "fixed"`` leaves them as given."""
    if cfg.vehicle_limits == "fixed":
        return cfg
    a = authority(model)
    tilt = min(cfg.max_tilt_deg, a.tilt_max_deg)
    lim = cfg.limits
    g = model.gravity_m_s2
    h_acc = MISSION_SHARE * g * math.tan(math.radians(tilt))
    v_acc = MISSION_SHARE * max(a.up_accel_m_s2, 0.0)
    drag = max(model.translational_drag_ns_m[0], model.translational_drag_ns_m[1], 1e-9)
    speed = MISSION_SHARE * model.mass_kg * h_acc / drag  # the drag at that speed takes half the tilt
    limits = replace(lim, horizontal_accel_m_s2=min(lim.horizontal_accel_m_s2, h_acc),
                     vertical_accel_m_s2=min(lim.vertical_accel_m_s2, v_acc),
                     horizontal_speed_m_s=min(lim.horizontal_speed_m_s, speed))  # fmt: skip
    if tilt == cfg.max_tilt_deg and limits == lim:
        return cfg
    return replace(cfg, max_tilt_deg=tilt, limits=limits)


@dataclass(frozen=True, eq=False)
class Demand:
    """What a flight will ask beyond hover: the mission's peak accelerations (after the governor)
    and the disturbance's (``sim.disturbances.DisturbanceSet.peak_accelerations``); ``series_m_s2``
    the disturbance's linear accelerations (n, 3) every ``series_step_s``, for the tracking
    prediction (None: not predicted)."""

    mission_horizontal_m_s2: float = 0.0
    mission_vertical_m_s2: float = 0.0
    disturbance_horizontal_m_s2: float = 0.0
    disturbance_vertical_m_s2: float = 0.0
    disturbance_roll_pitch_rad_s2: float = 0.0
    disturbance_yaw_rad_s2: float = 0.0
    series_m_s2: np.ndarray | None = None
    series_step_s: float = 0.01


def predicted_tracking_rmse_m(series_m_s2: np.ndarray, step_s: float, bandwidth_rad_s: float) -> float:
    """The 3D position RMSE a disturbance ``series_m_s2`` (n, 3) leaves through a position loop of
    this bandwidth: each axis through the critically damped ``1 / (s² + 2 ω s + ω²)``. The
    disturbance observer is given no credit: its ideal high-pass ``s / (s + ω_o)`` predicted a
    generated airframe at 1 kHz on the ESKF inside the bound (0.02 m) where it flew 0.2–1.2 m."""
    from scipy import signal

    w = bandwidth_rad_s
    b, a, _ = signal.cont2discrete(([1.0], [1.0, 2.0 * w, w * w]), step_s, method="zoh")
    y = signal.lfilter(np.ravel(b), a, series_m_s2, axis=0)
    return float(np.sqrt(np.mean(np.sum(y * y, axis=1))))


@dataclass(frozen=True)
class Check:
    """One predicted quantity against its limit; ``ok`` when ``value <= limit``."""

    name: str
    value: float
    limit: float
    unit: str
    what: str

    @property
    def ok(self) -> bool:
        return self.value <= self.limit

    def line(self) -> str:
        mark = "ok" if self.ok else "REFUSED"
        return f"{mark:7s} {self.name}: {self.value:.3g} {self.unit} (limit {self.limit:.3g}) — {self.what}"


@dataclass(frozen=True)
class PreflightReport:
    checks: tuple[Check, ...]
    authority: Authority
    disturbance_fraction: float  # the largest share of the named disturbance every check accepts (inf: none named)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    def reasons(self) -> list[str]:
        return [f"{c.name}: {c.value:.3g} {c.unit} > {c.limit:.3g} ({c.what})" for c in self.checks if not c.ok]

    def as_dict(self) -> dict:
        return {"ok": self.ok, "disturbance_fraction": self.disturbance_fraction,
                "thrust_to_weight": self.authority.thrust_to_weight, "tilt_max_deg": self.authority.tilt_max_deg,
                "checks": [{"name": c.name, "value": c.value, "limit": c.limit, "unit": c.unit, "ok": c.ok}
                           for c in self.checks]}  # fmt: skip


def preflight(model: VehicleModel, cfg: ControllerConfig, position_scale: float, attitude_speedup: float,
              demand: Demand, period_s: float = 0.0,
              tracking_rmse_m: float | None = None) -> PreflightReport:  # fmt: skip
    """The checks of the module docstring for a cascade of these time scales (``cfg`` already fitted
    to the vehicle: :func:`fit_to_vehicle`); ``tracking_rmse_m``: the verdict's bound, against which
    the disturbance's predicted tracking error is checked (None: not checked)."""
    a = authority(model, period_s, cfg.loop_delay_s)
    g = model.gravity_m_s2
    w_pos, w_att = loop_bandwidth_rad_s(cfg, position_scale), loop_bandwidth_rad_s(cfg, attitude_speedup)
    w_act = 1.0 / a.lag_s if a.lag_s > 0 else math.inf
    h_tilt = g * math.tan(math.radians(cfg.max_tilt_deg))
    h_mission = min(demand.mission_horizontal_m_s2, cfg.limits.horizontal_accel_m_s2)
    v_mission = min(demand.mission_vertical_m_s2, cfg.limits.vertical_accel_m_s2)
    rp_auth = ANGULAR_SHARE * min(a.angular_accel_rad_s2[:2])
    yaw_auth = ANGULAR_SHARE * a.angular_accel_rad_s2[2]
    h_left, v_left = h_tilt - h_mission, a.up_accel_m_s2 - v_mission
    checks = [
        Check("hover thrust", a.hover_share, HOVER_SHARE_MAX, "of full thrust",
              "the rotors' room to turn the vehicle at hover"),
        Check("position bandwidth", w_pos, BANDWIDTH_RATIO_MAX * w_att, "rad/s", "under the attitude loop's"),
        Check("attitude bandwidth", w_att, BANDWIDTH_RATIO_MAX * w_act, "rad/s",
              f"under the actuator's (lag {1000 * a.lag_s:.0f} ms)"),
        Check("horizontal demand", h_mission + demand.disturbance_horizontal_m_s2, h_tilt, "m/s²",
              f"mission {h_mission:.2g} + disturbance {demand.disturbance_horizontal_m_s2:.2g} within the "
              f"{cfg.max_tilt_deg:.0f}° tilt"),
        Check("vertical demand", v_mission + demand.disturbance_vertical_m_s2, a.up_accel_m_s2, "m/s²",
              f"mission {v_mission:.2g} + disturbance {demand.disturbance_vertical_m_s2:.2g} within the thrust "
              f"margin (TW {a.thrust_to_weight:.2f})"),
        Check("roll/pitch disturbance", demand.disturbance_roll_pitch_rad_s2, rp_auth, "rad/s²",
              "within the moment authority at hover"),
        Check("yaw disturbance", demand.disturbance_yaw_rad_s2, yaw_auth, "rad/s²",
              "within the yaw authority at hover"),
    ]  # fmt: skip
    if tracking_rmse_m is not None and demand.series_m_s2 is not None and len(demand.series_m_s2):
        w_p = TRACKING_KAPPA * w_pos
        e = predicted_tracking_rmse_m(demand.series_m_s2, demand.series_step_s, w_p)
        allowed = TRACKING_SHARE * tracking_rmse_m
        checks.append(Check("disturbance tracking", e, allowed, "m",
                            f"the position RMSE the disturbance leaves through the {w_p:.2g} rad/s position loop, "
                            f"against {TRACKING_SHARE:.0%} of the verdict's {tracking_rmse_m:g} m"))  # fmt: skip
        tracking = [allowed / e] if e > 0 else []
    else:
        tracking = []
    fractions = tracking + [left / d for left, d in ((h_left, demand.disturbance_horizontal_m_s2),
                                          (v_left, demand.disturbance_vertical_m_s2),
                                          (rp_auth, demand.disturbance_roll_pitch_rad_s2),
                                          (yaw_auth, demand.disturbance_yaw_rad_s2)) if d > 0]  # fmt: skip
    return PreflightReport(tuple(checks), a, max(0.0, min(fractions)) if fractions else math.inf)

"""A flight built from its scenario: the controller's configuration, the cascade, the phases, the
estimator and the flight core (:class:`controller.flight.FlightCore`) that holds them — one
construction for every runner (in-process, SITL, a board)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from controller.airframe import Demand, PreflightReport, authority, fit_to_vehicle, preflight
from controller.cascade import CascadeController
from controller.config import ControllerConfig, actuator_scale_terms, effective_lag_s, hover_thrust_on
from controller.eskf import EskfEstimator
from controller.estimator import EstimatorConfig, MahonyEstimator
from controller.flight import FailsafeConfig, FlightCore, TruthState
from controller.hover_thrust import HoverThrustEstimator, HoverThrustSettings
from controller.laws import LAW_MEMBERS, Law
from controller.model import vehicle_model_from_sim
from controller.phases import FlightDirector
from firmware_link.files import ConfigError
from hil.gains import load_controller_config
from hil.scenario_file import FlightScenario

#: The estimators a flight can fly on: the true state (the paper's conditions), ours on the
#: board's sensors, and a flight stack's own (``fly --state autopilot``).
ESTIMATORS = ("truth", "eskf", "mahony", "autopilot")


def resolve_controller_config(scenario: FlightScenario, law: str | None = None, r: float | None = None,
                              attitude_speedup: float | None = None, gains: str | None = None,
                              loop_delay_s: float = 0.0, kernel: str | None = None) -> ControllerConfig:  # fmt: skip
    """The controller of a flight: ``--gains FILE`` (else the scenario's ``[controller]``, else the
    defaults), then the command line's ``--controller``, ``--r``, ``--attitude-speedup`` and
    ``--kernel``."""
    if gains is not None:
        cfg = load_controller_config(gains)
    else:
        cfg = scenario.controller or ControllerConfig()
    over: dict = {}
    if law is not None:
        over["law"] = law
    if r is not None:
        over["ftfosmc"] = replace(cfg.ftfosmc, r=r)
    if attitude_speedup is not None:
        over["attitude_speedup"] = attitude_speedup
    if kernel is not None:
        over["kernel"] = kernel
    if loop_delay_s:
        over["loop_delay_s"] = cfg.loop_delay_s + loop_delay_s
    try:
        return replace(cfg, **over) if over else cfg
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc


def make_controller(scenario: FlightScenario, law: str = "ftfosmc", r: float | None = None,
                    attitude_speedup: float | None = None, config: ControllerConfig | None = None,
                    vehicle=None) -> CascadeController:  # fmt: skip
    """The cascade for a scenario; ``vehicle``: what the controller believes (default the plant's)."""
    cfg = config or resolve_controller_config(scenario, law, r, attitude_speedup)
    model = vehicle_model_from_sim(vehicle or scenario.plant.vehicle)
    return CascadeController.from_config(model, cfg, 1.0 / scenario.plant.rate_hz)


def make_director(scenario: FlightScenario, controller: CascadeController, config: ControllerConfig,
                  duration_s: float | None = None) -> FlightDirector:  # fmt: skip
    m = controller.model
    config = fit_to_vehicle(config, m)
    return FlightDirector(scenario.build_reference(), duration_s or scenario.duration_s, config, m.weight_n,
                          controller.dt_s, 4.0 * m.thrust_max_n)  # fmt: skip


def install_laws(controller: CascadeController, position_law=None, attitude_law=None) -> None:
    """Put laws of your own into a (Python) cascade, each checked to follow the Law protocol."""
    if controller.kernel != "python":
        raise ConfigError("laws: a law of your own flies the Python cascade (kernel = \"python\")")
    for name, law in (("position_law", position_law), ("attitude_law", attitude_law)):
        if law is None:
            continue
        if not isinstance(law, Law):  # (the protocol's members, by name, for the message only)
            missing = [m for m in LAW_MEMBERS if not hasattr(law, m)]
            raise ConfigError(f"{name}: {type(law).__name__} has no {', '.join(missing)} (a controller.laws.Law: "
                              "subclass it)")  # fmt: skip
        setattr(controller, name, law)


def bandwidth_report(controller: CascadeController) -> dict:
    return {"position_scale": controller.position_scale, "attitude_speedup": controller.attitude_speedup,
            "disturbance_observer_hz": controller.disturbance_observer_hz,
            "rotor_time_constant_s": controller.model.rotor_time_constant_s,
            "max_tilt_deg": math.degrees(controller.max_tilt_rad)}  # fmt: skip


def hover_thrust_report(core: FlightCore) -> dict | None:
    """The hover-thrust estimator's end state, for the report (None: it did not fly)."""
    return None if core.hover_thrust is None else core.hover_thrust.summary()


def choices_line(core: FlightCore, estimator: str, config: ControllerConfig) -> str:
    """What the automatic choices chose for this flight, in one line (printed at start): the
    position scale, the attitude speed-up and the term that limited them, the disturbance
    observer (off when the estimate has no accelerometer: truth-fed), the tilt limit, the check."""
    c = core.cascade
    m = c.model
    if config.bandwidth == "fixed":
        why = "nothing: bandwidth = \"fixed\""
    elif c.attitude_speedup >= config.attitude_speedup:
        why = "nothing: Table 2's time scales"
    else:
        alpha = min(authority(m).angular_accel_rad_s2[:2])
        lag_term, auth_term = actuator_scale_terms(m.rotor_time_constant_s, config.loop_delay_s, alpha,
                                                   config.lag_margin_s, config.authority_ref_rad_s2,
                                                   c.dt_s)  # fmt: skip
        lag_s = effective_lag_s(m.rotor_time_constant_s, config.loop_delay_s, c.dt_s)
        why = (f"rotor lag and loop period ({1000 * lag_s:.0f} ms)" if lag_term >= auth_term
               else f"roll/pitch authority ({alpha:.0f} rad/s²)")  # fmt: skip
    hz = c.disturbance_observer_hz
    dob = "off (truth-fed: no accelerometer)" if estimator == "truth" and hz > 0 else (
        f"on at {hz:.2g} Hz" if hz > 0 else "off")
    h = core.hover_thrust
    hte = "off" if h is None else f"on (from the file's {h.file_mass_kg:.3g} kg, τ {h.settings.time_constant_s:g} s)"
    p = core.preflight
    check = "not run" if p is None else ("ok" if p.ok else "REFUSED, flown with --force")
    share = "" if p is None or not math.isfinite(p.disturbance_fraction) else \
        f" (it accepts up to {p.disturbance_fraction:.2f} × the scenario's disturbance)"
    return (f"controller: position scale {c.position_scale:.3f}, attitude speed-up {c.attitude_speedup:.2f} "
            f"(limited by {why}), disturbance observer {dob}, hover-thrust estimator {hte}, "
            f"tilt limit {math.degrees(c.max_tilt_rad):.0f}°; "
            f"pre-flight check {check}{share}")


#: The least heading sigma a motion-capture fix is fused with, rad. Told its own 0.002 rad, the
#: ESKF's heading updates at 120 Hz pulled roll and pitch off (attitude error RMS 0.22 → 0.93°,
#: position 0.8 → 13 mm on scenario 2): the update's linearisation is not that good; at 0.02 rad
#: the heading is still held to a tenth of the magnetometer's 3°.
MOCAP_YAW_SIGMA_MIN_RAD = 0.02


def make_estimator(scenario: FlightScenario, profile, kind: str = "eskf", kernel: str = "python",
                   origin: str = "scenario"):  # fmt: skip
    """The estimator of ``kind`` tuned for the sensor ``profile``. ``origin``: the local frame's
    origin at the scenario's home (the bundled plant's vehicle stands there), or ``"first_fix"``:
    at the first good GPS fix (a flight stack's vehicle stands wherever it was powered: at the
    scenario's home altitude the ground would be metres off and the take-off short of its height)."""
    home = scenario.plant.home
    at_home = origin != "first_fix"
    mocap = profile.mocap
    delay_s = max(profile.gps.delay_s, 0.0 if mocap is None else mocap.latency_s)  # the latest fix's
    sh = max(profile.gps.horizontal_noise_m, 0.01)
    sv = max(profile.gps.vertical_noise_m, 0.01)
    cfg = EstimatorConfig(
        gravity_m_s2=scenario.plant.vehicle.gravity_m_s2,
        home_lat_deg=home.lat_deg if at_home else None, home_lon_deg=home.lon_deg if at_home else None,
        home_alt_m=home.alt_m if at_home else None,
        mag_field_ned_gauss=home.mag_field_ned_gauss,
        gps_pos_sigma_m=(sh, sv), gps_vel_sigma_m_s=max(profile.gps.velocity_noise_m_s, 0.01),
        baro_sigma_m=max(profile.baro.noise_pa / 12.0, 0.05),
        gps_stamp_delay_s=profile.gps.stamp_delay_s,
        **({} if mocap is None else {"mocap_sigma_m": max(mocap.position_noise_m, 0.001),
                                     "mocap_yaw_sigma_rad": max(mocap.yaw_noise_rad, MOCAP_YAW_SIGMA_MIN_RAD)}),
        history_s=max(0.5, delay_s + 0.3),
        # The ESKF runs behind the newest IMU sample by the GPS's delay and 1.5 loop steps (a fix
        # arrives with the first step after its delay has passed). Each step more costs accuracy:
        # the output predictor dead-reckons over the horizon (hover RMSE +7 % at 63 ms against the
        # earlier present-time filter's, +20 % at 200 ms; measured on a 5 m step at 250 Hz).
        fusion_horizon_s=delay_s + 1.5 / scenario.plant.rate_hz,
    )  # fmt: skip
    if kind == "mahony":
        return MahonyEstimator(cfg)
    if kind == "autopilot":  # the flight stack's own estimate (fly --state autopilot)
        from controller.autopilot_state import AutopilotStateEstimator

        return AutopilotStateEstimator(scenario.plant.vehicle.gravity_m_s2)
    imu = profile.imu
    return EskfEstimator(cfg, gyro_noise_density=imu.gyro_noise_density,
                         gyro_bias_random_walk=imu.gyro_bias_random_walk,
                         accel_noise_density=imu.accel_noise_density,
                         accel_bias_random_walk=imu.accel_bias_random_walk, kernel=kernel)  # fmt: skip




class PreflightRefused(ConfigError):
    """The pre-flight check refused the flight (:func:`controller.airframe.preflight`)."""

    def __init__(self, report: PreflightReport) -> None:
        self.report = report
        super().__init__("pre-flight check refused the flight: " + "; ".join(report.reasons())
                         + " (--force flies it anyway)")  # fmt: skip


#: The disturbance sampled every 2 ms for its peaks (the paper's 12 rad/s: 260 samples a period),
#: every ``step_s`` of :func:`mission_demand` of that for the tracking prediction.
PEAK_STEP_S = 0.002


def mission_demand(scenario: FlightScenario, step_s: float = 0.01) -> Demand:
    """What ``scenario`` will ask beyond hover: its reference's peak accelerations and its
    disturbances' (:meth:`sim.disturbances.DisturbanceSet.peak_accelerations`)."""
    ref = scenario.build_reference()
    h = v = 0.0
    for t in np.arange(0.0, scenario.duration_s + step_s, step_s):
        a = ref.sample(float(t)).accel_m_s2
        h, v = max(h, math.hypot(a[0], a[1])), max(v, abs(a[2]))
    dist = scenario.plant.build_disturbances()
    fine = dist.direct_series(scenario.duration_s, PEAK_STEP_S) if dist.sustained() else None
    dh, dv, drp, dyaw = dist.peak_accelerations(scenario.duration_s, series=fine)
    every = max(1, round(step_s / PEAK_STEP_S))
    series = fine[::every, :3] if fine is not None else None
    return Demand(h, v, dh, dv, drp, dyaw, series, every * PEAK_STEP_S)


def preflight_report(scenario: FlightScenario, cascade: CascadeController, config: ControllerConfig) -> PreflightReport:
    """The pre-flight check of this cascade (its vehicle model and time scales) on ``scenario``."""
    cfg = fit_to_vehicle(config, cascade.model)
    return preflight(cascade.model, cfg, cascade.position_scale, cascade.attitude_speedup, mission_demand(scenario),
                     cascade.dt_s, scenario.verdict.tracking_rmse_m)  # fmt: skip


def make_core(scenario: FlightScenario, config: ControllerConfig, estimator, *, controller_vehicle=None,
              failsafes: FailsafeConfig | None = None, wait_for_start: bool = False,
              duration_s: float | None = None, force: bool = False) -> FlightCore:  # fmt: skip
    """The flight core for ``scenario`` at its plant's rate: the cascade (for ``controller_vehicle``,
    default the plant's), the phases, ``estimator`` ("truth" for the true state, else an estimator).
    The pre-flight check first: a :class:`PreflightRefused` unless it passes or ``force``; the core
    keeps its report (``core.preflight``)."""
    cascade = make_controller(scenario, config=config, vehicle=controller_vehicle)
    report = preflight_report(scenario, cascade, config)
    if not report.ok and not force:
        raise PreflightRefused(report)
    director = make_director(scenario, cascade, config, duration_s)
    est = TruthState() if estimator == "truth" else estimator
    return FlightCore(est, cascade, director, rate_hz=scenario.plant.rate_hz, failsafes=failsafes,
                      wait_for_start=wait_for_start, preflight=report,
                      hover_thrust=make_hover_thrust(cascade, config))  # fmt: skip


def make_hover_thrust(cascade, config: ControllerConfig) -> HoverThrustEstimator | None:
    """The hover-thrust estimator for this cascade's vehicle file, where the configuration flies one
    (:func:`controller.config.hover_thrust_on`)."""
    if not hover_thrust_on(config, cascade.position_scale):
        return None
    m = cascade.model
    return HoverThrustEstimator(m.mass_kg, m.gravity_m_s2, cascade.dt_s, m.rotor_time_constant_s,
                                m.translational_drag_ns_m[2],
                                HoverThrustSettings(time_constant_s=config.hover_thrust_time_constant_s))  # fmt: skip

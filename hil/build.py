"""A flight built from its scenario: the controller's configuration, the cascade, the phases, the
estimator and the flight core (:class:`controller.flight.FlightCore`) that holds them — one
construction for every runner (in-process, SITL, a board)."""

from __future__ import annotations

from dataclasses import replace

from controller.cascade import CascadeController
from controller.config import ControllerConfig
from controller.eskf import EskfEstimator
from controller.estimator import EstimatorConfig, MahonyEstimator
from controller.flight import FailsafeConfig, FlightCore, TruthState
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
            "rotor_time_constant_s": controller.model.rotor_time_constant_s}  # fmt: skip


def make_estimator(scenario: FlightScenario, profile, kind: str = "eskf", kernel: str = "python"):
    home = scenario.plant.home
    sh = max(profile.gps.horizontal_noise_m, 0.01)
    sv = max(profile.gps.vertical_noise_m, 0.01)
    cfg = EstimatorConfig(
        gravity_m_s2=scenario.plant.vehicle.gravity_m_s2,
        home_lat_deg=home.lat_deg, home_lon_deg=home.lon_deg, home_alt_m=home.alt_m,
        mag_field_ned_gauss=home.mag_field_ned_gauss,
        gps_pos_sigma_m=(sh, sv), gps_vel_sigma_m_s=max(profile.gps.velocity_noise_m_s, 0.01),
        baro_sigma_m=max(profile.baro.noise_pa / 12.0, 0.05),
        gps_stamp_delay_s=profile.gps.stamp_delay_s,
        history_s=max(0.5, profile.gps.delay_s + 0.3),
        # The ESKF runs behind the newest IMU sample by the GPS's delay and 1.5 loop steps (a fix
        # arrives with the first step after its delay has passed). Each step more costs accuracy:
        # the output predictor dead-reckons over the horizon (hover RMSE +7 % at 63 ms against the
        # earlier present-time filter's, +20 % at 200 ms; measured on a 5 m step at 250 Hz).
        fusion_horizon_s=profile.gps.delay_s + 1.5 / scenario.plant.rate_hz,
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




def make_core(scenario: FlightScenario, config: ControllerConfig, estimator, *, controller_vehicle=None,
              failsafes: FailsafeConfig | None = None, wait_for_start: bool = False,
              duration_s: float | None = None) -> FlightCore:  # fmt: skip
    """The flight core for ``scenario`` at its plant's rate: the cascade (for ``controller_vehicle``,
    default the plant's), the phases, ``estimator`` ("truth" for the true state, else an estimator)."""
    cascade = make_controller(scenario, config=config, vehicle=controller_vehicle)
    director = make_director(scenario, cascade, config, duration_s)
    est = TruthState() if estimator == "truth" else estimator
    return FlightCore(est, cascade, director, rate_hz=scenario.plant.rate_hz, failsafes=failsafes,
                      wait_for_start=wait_for_start)  # fmt: skip

"""The in-process closed loop: plant + controller + reference + disturbances, lockstep.

One plant step and one controller step per period (1 kHz by default). The controller
is fed the true state here (``estimator = "truth"``); it sees it through
:class:`controller.cascade.StateEstimate`, the same type an estimator fills.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from controller.cascade import CascadeController, StateEstimate
from controller.eskf import EskfEstimator
from controller.estimator import EstimatorConfig, MahonyEstimator
from controller.laws import FtfosmcGains
from controller.model import vehicle_model_from_sim
from controller.reference import REFERENCES
from firmware_link.codec import Codec
from hil.metrics import flight_metrics
from hil.telemetry import cycle_row
from sim.config import ConfigError, Section, bundled_path, load_toml
from sim.scenario import PlantScenario, parse_plant_scenario
from sim.sensors import SensorSuite, load_sensor_profile

SCENARIO_DIR = Path(__file__).parent / "scenarios"


@dataclass
class FlightScenario:
    plant: PlantScenario
    reference_kind: str
    reference_args: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.plant.name

    @property
    def duration_s(self) -> float:
        return self.plant.duration_s

    def build_reference(self):
        return REFERENCES[self.reference_kind](**self.reference_args)


def load_scenario(name_or_path: str | Path, *, model: str | None = None, duration_s: float | None = None):
    """A bundled scenario (``paper-1``, ``paper-2``, ``hover``, ``circle``, ``fan-gust``) or a TOML path."""
    path = bundled_path(name_or_path, SCENARIO_DIR, "scenario")
    data = load_toml(path)
    if model is not None:
        data.setdefault("plant", {})["model"] = model
    if duration_s is not None:
        data["duration_s"] = duration_s
    root = Section(data, "scenario")
    plant = parse_plant_scenario(root, base_dir=path.parent)
    ref = root.table("reference")
    kind = ref.string("kind", choices=tuple(REFERENCES))
    args = {k: v for k, v in ref.data.items() if k != "kind"}
    scenario = FlightScenario(plant, kind, args)
    try:
        scenario.build_reference()
    except TypeError as exc:
        raise ConfigError(f"scenario.reference: bad arguments for {kind!r}: {exc}") from exc
    return scenario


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

    def metrics(self) -> dict:
        m = flight_metrics(self.record, self.legs, self.duration_s)
        return {
            "scenario": self.scenario,
            "controller": self.controller,
            "model": self.model,
            "estimator": self.estimator,
            "sensors": self.sensors,
            "duration_s": self.duration_s,
            "rate_hz": self.rate_hz,
            **m,
            "wall_s": self.wall_s,
            "realtime_factor": self.duration_s / self.wall_s if self.wall_s > 0 else None,
            "controller_faults": self.controller_faults,
            "plant_commands": self.plant_commands,
            **({"estimation": estimation_metrics(self.record), "estimator_health": self.estimator_health}
               if self.estimator != "truth" else {}),
        }


def make_controller(scenario: FlightScenario, law: str, r: float | None = None,
                    attitude_speedup: float = 3.0) -> CascadeController:  # fmt: skip
    model = vehicle_model_from_sim(scenario.plant.vehicle)
    gains = FtfosmcGains(r=r) if (law == "ftfosmc" and r is not None) else None
    return CascadeController(model, law, 1.0 / scenario.plant.rate_hz, position_gains=gains,
                             attitude_speedup=attitude_speedup)  # fmt: skip


def make_estimator(scenario: FlightScenario, profile, kind: str = "eskf"):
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
    )  # fmt: skip
    if kind == "mahony":
        return MahonyEstimator(cfg)
    imu = profile.imu
    return EskfEstimator(cfg, gyro_noise_density=imu.gyro_noise_density,
                         gyro_bias_random_walk=imu.gyro_bias_random_walk,
                         accel_noise_density=imu.accel_noise_density,
                         accel_bias_random_walk=imu.accel_bias_random_walk)  # fmt: skip


def run_flight(scenario: FlightScenario, law: str = "ftfosmc", r: float | None = None,
               attitude_speedup: float = 3.0, estimator: str = "truth", sensors: str | None = None,
               noise: bool | None = None, wire: bool = False, telemetry=None) -> FlightResult:  # fmt: skip
    """Fly the scenario. ``estimator``: "truth", "eskf" or "mahony"; ``sensors``: a profile name
    (default: the scenario's); the estimator never sees the truth.

    ``wire``: hand the estimator each step's samples as the MAVLink link does — through the
    codec's bytes (HIL_GPS carries lat/lon in 1e-7° ≈ 1.1 cm steps, SCALED_PRESSURE 0.01 Pa
    ... ) and with the IMU sample last — so that an in-process flight and a lockstep SITL
    flight see the same numbers.

    ``telemetry``: a :class:`hil.telemetry.Telemetry` that gets each step's cycle and truth
    rows (it only stores them: the flight is the same with or without it)."""
    if estimator not in ESTIMATORS:
        raise ConfigError(f"estimator: unknown estimator {estimator!r}; expected one of {', '.join(ESTIMATORS)}")
    plant = scenario.plant.build_plant()
    controller = make_controller(scenario, law, r, attitude_speedup)
    reference = scenario.build_reference()
    rate = scenario.plant.rate_hz
    n = int(round(scenario.duration_s * rate))
    rec = FlightRecord(*(np.empty((n, k)) if k else np.empty(n) for k in (0, 3, 3, 3, 3, 4, 4, 6, 6)),
                       airborne=np.empty(n, dtype=bool))  # fmt: skip
    est = suite = None
    profile = None
    if estimator != "truth":
        profile = load_sensor_profile(sensors, noise=noise) if sensors else scenario.plant.sensors
        if noise is not None and not sensors:
            profile = replace(profile, noise=noise)
        suite = SensorSuite(profile, scenario.plant.vehicle.gravity_m_s2, scenario.plant.home, scenario.plant.seed)
        est = make_estimator(scenario, profile, estimator)
        for name in ("est_position", "est_velocity", "est_euler", "velocity"):
            setattr(rec, name, np.empty((n, 3)))
        rec.quaternion = np.empty((n, 4))
        rec.est_quaternion = np.empty((n, 4))
    dist = plant.disturbances
    codec = Codec() if wire else None
    if wire and est is not None and hasattr(est, "defer_covariance"):
        est.defer_covariance = True
    start = time.perf_counter()
    for k in range(n):
        t = plant.time_s
        truth = plant.truth()
        if est is None:
            state = StateEstimate(truth.position_m, truth.velocity_m_s, truth.euler_rad, truth.body_rate_rad_s)
        else:
            samples = suite.update(truth)
            if wire:
                samples = wire_round_trip(codec, samples)
            for sample in samples:
                est.update(sample)
            state = est.state()
            rec.est_position[k] = state.position_m
            rec.est_velocity[k] = state.velocity_m_s
            rec.est_euler[k] = state.euler_rad
            rec.velocity[k] = truth.velocity_m_s
            rec.quaternion[k] = truth.quaternion_wxyz
            rec.est_quaternion[k] = est.q
            # The truth is used for evaluation only: the estimator never sees it.
        ref = reference.sample(t)
        out = controller.step(state, ref)
        if wire and est is not None:
            est.finish_cycle()  # the companion runs the covariance step after the setpoint
        rec.t[k] = t
        rec.position[k] = truth.position_m
        rec.position_ref[k] = ref.position_m
        rec.euler[k] = truth.euler_rad
        rec.attitude_ref[k] = out.attitude_ref_rad
        rec.inputs[k, 0] = out.thrust_n
        rec.inputs[k, 1:] = out.moments_nm
        rec.levels[k] = out.levels
        rec.sliding[k] = out.sliding
        plant.step(out.levels.tolist())
        rec.disturbance[k] = dist.last_wrench
        if telemetry is not None:
            telemetry.cycle(cycle_row(t, ref, out, state))
            telemetry.truth((t, *truth.position_m, *truth.euler_rad, *truth.velocity_m_s, *truth.quaternion_wxyz,
                             *dist.last_wrench))  # fmt: skip
        rec.airborne[k] = not truth.on_ground
    wall = time.perf_counter() - start
    legs = reference.step_times()
    c = plant.counters
    health = None
    if est is not None:
        h = est.health
        health = {"rejected": dict(h.rejected), "gated": dict(h.gated), "fused": dict(h.fused), "diverged": h.diverged}
    return FlightResult(
        scenario=scenario.name,
        controller=law if r is None else f"{law}(r={r})",
        model=scenario.plant.model,
        rate_hz=rate,
        duration_s=scenario.duration_s,
        record=rec,
        wall_s=wall,
        legs=legs,
        controller_faults=controller.faults,
        plant_commands={"accepted": c.accepted, "rejected_non_finite": c.rejected_non_finite, "clamped": c.clamped},
        estimator=estimator,
        sensors=profile.name if profile else None,
        estimator_health=health,
    )


ESTIMATORS = ("truth", "eskf", "mahony")


def wire_round_trip(codec: Codec, samples: list) -> list:
    """The samples as the companion decodes them off the board profile's link, IMU last."""
    out, imu = [], None
    for s in samples:
        if hasattr(s, "gyro_frd_rad_s"):
            imu = s
            continue
        msg = codec.gps(s) if hasattr(s, "lat_deg") else codec.baro(s)
        out.append(msg)
    if imu is not None:
        out.append(codec.imu(imu))
    return [Codec.decode(m) for m in codec.parse(b"".join(codec.pack(m) for m in out))]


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

"""The in-process closed loop: plant + controller + reference + disturbances, lockstep.

One plant step and one controller step per period (1 kHz by default). The controller
is fed the true state here (``estimator = "truth"``); it sees it through
:class:`controller.cascade.StateEstimate`, the same type an estimator fills.
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from pydantic import ConfigDict, create_model

from controller.cascade import CascadeController, StateEstimate
from controller.config import ControllerConfig
from controller.eskf import EskfEstimator
from controller.estimator import EstimatorConfig, MahonyEstimator
from controller.model import vehicle_model_from_sim
from controller.phases import PHASES, FlightDirector
from controller.reference import REFERENCES
from firmware_link.codec import Codec
from firmware_link.controller_file import ControllerFile, config_summary, parse_controller_config
from firmware_link.files import ConfigError, bundled_path, load_toml
from firmware_link.schema import Schema, choice, number, validate
from hil.gains import load_controller_config
from hil.metrics import flight_metrics
from hil.progress import Progress, flight_status
from hil.telemetry import cycle_row
from hil.verdict import VerdictConfig, judge, parse_verdict
from sim.scenario import PlantScenario, PlantScenarioFile, parse_plant_scenario
from sim.sensors import SensorSuite, load_sensor_profile

SCENARIO_DIR = Path(__file__).parent / "scenarios"


@dataclass
class FlightScenario:
    plant: PlantScenario
    reference_kind: str
    reference_args: dict = field(default_factory=dict)
    verdict: VerdictConfig = field(default_factory=VerdictConfig)
    controller: ControllerConfig | None = None  # the scenario's [controller] table, if any

    @property
    def name(self) -> str:
        return self.plant.name

    @property
    def duration_s(self) -> float:
        return self.plant.duration_s

    def build_reference(self):
        return REFERENCES[self.reference_kind](**self.reference_args)


def load_scenario(name_or_path: str | Path, *, model: str | None = None, duration_s: float | None = None,
                  vehicle: str | None = None):  # fmt: skip
    """A bundled scenario (``paper-1``, ``paper-2``, ``hover``, ``circle``, ``fan-gust``) or a TOML path;
    ``vehicle``: a bundled vehicle name or a TOML path in place of the scenario's."""
    path = bundled_path(name_or_path, SCENARIO_DIR, "scenario")
    data = load_toml(path)
    if model is not None:
        data.setdefault("plant", {})["model"] = model
    if vehicle is not None:
        data.setdefault("plant", {})["vehicle"] = str(Path(vehicle).resolve()) if vehicle.endswith(".toml") else vehicle
    if duration_s is not None:
        data["duration_s"] = duration_s
    return parse_scenario(data, path)


class ReferenceTable(Schema):
    """``[reference]``: ``kind`` and that reference's arguments (checked against its signature)."""

    model_config = ConfigDict(extra="allow", frozen=True, allow_inf_nan=False)

    kind: choice(*REFERENCES)


#: ``[verdict]``: the bounds of :class:`hil.verdict.VerdictConfig`, each > 0.
VerdictTable = create_model("VerdictTable", __base__=Schema, __doc__="``[verdict]`` (VerdictConfig)",
                            **{f.name: (number(gt=0.0), f.default)
                               for f in dataclasses.fields(VerdictConfig)})  # fmt: skip


class ScenarioFile(PlantScenarioFile):
    """A whole scenario file: the plant's part, the reference, the verdict's bounds, the controller."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    reference: ReferenceTable
    verdict: VerdictTable = VerdictTable()
    controller: ControllerFile | None = None


def parse_scenario(data: dict, path: Path) -> FlightScenario:
    """A whole scenario file's data (``path``: where relative files are found), validated: a key
    no part of the scenario reads is an error naming it and the nearest known one."""
    f = validate(ScenarioFile, data, "scenario")
    plant = parse_plant_scenario(f, base_dir=path.parent)
    kind = f.reference.kind
    args = dict(f.reference.model_extra or {})
    params = inspect.signature(REFERENCES[kind]).parameters
    if not any(q.kind is q.VAR_KEYWORD for q in params.values()):
        for key in args:
            if key not in params:
                near = difflib.get_close_matches(key, list(params), n=1, cutoff=0.6)
                hint = f"did you mean {near[0]!r}?" if near else f"{kind!r} takes {', '.join(params)}"
                raise ConfigError(f"scenario.reference.{key}: unknown key; {hint}")
    verdict = parse_verdict(f.verdict)
    ctrl = parse_controller_config(f.controller, path="scenario.controller") if f.controller is not None else None
    scenario = FlightScenario(plant, kind, args, verdict, ctrl)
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
    phase: np.ndarray | None = None  # index into controller.phases.PHASES

    def window(self, sel) -> FlightRecord:
        """The periods ``sel`` (a slice or a boolean mask) of every series."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = None if v is None else v[sel]
        return FlightRecord(**out)


#: The columns of a flight's step rows (run_flight), in order: t, position (3), reference (3),
#: Euler (3), attitude reference (3), Γ1..Γ4 demanded, rotor commands (4), sliding variables (6),
#: external wrench (6), airborne, phase; with an estimator also its position, velocity and Euler
#: angles, the true velocity, the true and the estimated quaternion.
RECORD_LAYOUT = (("t", 0), ("position", 3), ("position_ref", 3), ("euler", 3), ("attitude_ref", 3), ("inputs", 4),
                 ("levels", 4), ("sliding", 6), ("disturbance", 6), ("airborne", 0), ("phase", 0))  # fmt: skip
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
    verdict_config: VerdictConfig = field(default_factory=VerdictConfig)
    max_tilt_deg: float = 35.0
    controller_config: dict | None = None
    bandwidth: dict | None = None
    full_record: FlightRecord | None = None  # every period, the phases before and after the mission too
    verdict_source: str = "truth"  # what the verdict's figures come from ("estimate" on a real board)

    def verdict(self) -> dict:
        rec = self.record
        reached = self.mission_start_s is not None
        return judge(rec.t, rec.position, rec.position_ref, rec.euler, rec.airborne, max_tilt_deg=self.max_tilt_deg,
                     reached_mission=reached, failures=list(self.failures), cfg=self.verdict_config,
                     source=self.verdict_source)  # fmt: skip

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
            "phases": {"mission_start_s": self.mission_start_s,
                       "transitions": [{"t_s": t, "phase": p, "why": w} for t, p, w in self.transitions],
                       "upsets": list(self.upsets)},
            **({"bandwidth": self.bandwidth} if self.bandwidth else {}),
            **({"controller_config": self.controller_config} if self.controller_config else {}),
            **({"estimation": estimation_metrics(rec), "estimator_health": self.estimator_health}
               if self.estimator != "truth" and len(rec.t) and rec.quaternion is not None else {}),
        }  # fmt: skip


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
        missing = [m for m in ("step", "reset", "mark_saturated") if not callable(getattr(law, m, None))]
        if missing:
            raise ConfigError(f"{name}: {type(law).__name__} has no {', '.join(missing)} (see controller.laws.Law)")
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


def run_flight(scenario: FlightScenario, law: str | None = None, r: float | None = None,
               attitude_speedup: float | None = None, estimator: str = "truth", sensors: str | None = None,
               noise: bool | None = None, wire: bool = False, telemetry=None, gains: str | None = None,
               controller_config: ControllerConfig | None = None, controller_vehicle=None,
               extra_s: float = 40.0, kernel: str | None = None,
               progress: str | None = None, laws: tuple | None = None) -> FlightResult:  # fmt: skip
    """Fly the scenario through every flight phase (:mod:`controller.phases`): wait for the
    estimate, arm, spool up, take off, the mission (``duration_s`` of the reference), land.
    The metrics and the verdict are over the mission, on its clock; ``full_record`` has it all.

    ``estimator``: "truth", "eskf" or "mahony"; ``sensors``: a profile name (default: the
    scenario's); the estimator never sees the truth. ``controller_vehicle``: the vehicle the
    controller believes in (model error); default the plant's.

    ``wire``: hand the estimator each step's samples as the MAVLink link does — through the
    codec's bytes (HIL_GPS carries lat/lon in 1e-7° ≈ 1.1 cm steps, SCALED_PRESSURE 0.01 Pa
    ... ) and with the IMU sample last — so that an in-process flight and a lockstep SITL
    flight see the same numbers.

    ``telemetry``: a :class:`hil.telemetry.Telemetry` that gets each step's cycle and truth
    rows (it only stores them: the flight is the same with or without it). ``progress``: a label
    for a status line on the terminal (:mod:`hil.progress`, drawn off the loop). ``laws``: your own
    (position law, attitude law) in place of the configured ones (:class:`controller.laws.Law`;
    None keeps that loop's), flown by the Python cascade."""
    if estimator not in ESTIMATORS:
        raise ConfigError(f"estimator: unknown estimator {estimator!r}; expected one of {', '.join(ESTIMATORS)}")
    loop_delay = 2.0 / scenario.plant.rate_hz if scenario.plant.timing == "px4" else 0.0
    cfg = controller_config or resolve_controller_config(scenario, law, r, attitude_speedup, gains, loop_delay,
                                                         kernel)  # fmt: skip
    if kernel is not None:
        scenario.plant.kernel = kernel
    plant = scenario.plant.build_plant()
    if laws is not None:
        cfg = replace(cfg, kernel="python")  # a law of your own runs in the Python cascade
    controller = make_controller(scenario, config=cfg, vehicle=controller_vehicle)
    if laws is not None:
        install_laws(controller, *laws)
    director = make_director(scenario, controller, cfg)
    rate = scenario.plant.rate_hz
    n = int(round((scenario.duration_s + extra_s) * rate))
    est = suite = None
    profile = None
    if estimator != "truth":
        profile = load_sensor_profile(sensors, noise=noise) if sensors else scenario.plant.sensors
        if noise is not None and not sensors:
            profile = replace(profile, noise=noise)
        suite = SensorSuite(profile, scenario.plant.vehicle.gravity_m_s2, scenario.plant.home, scenario.plant.seed,
                            kernel=scenario.plant.kernel)  # fmt: skip
        est = make_estimator(scenario, profile, estimator, cfg.kernel)
    # One preallocated row a step (a list assigned once: numpy converts it in one call, where a
    # dozen per-field assignments cost ~10 us a step); the record's series are views of it.
    rows = np.empty((n, RECORD_COLUMNS + (EST_COLUMNS if est is not None else 0)))
    dist = plant.disturbances
    codec = Codec() if wire else None
    if wire and est is not None and hasattr(est, "defer_covariance"):
        est.defer_covariance = True
    phase_index = {p: i for i, p in enumerate(PHASES)}
    # PX4-simulator timing: the controller sees the previous step's state, its answer acts one step later.
    px4 = scenario.plant.timing == "px4"
    held_truth = held_samples = None
    held_levels = [controller.model.command_min] * 4
    start = time.perf_counter()
    k = 0
    prog = Progress(flight_status(progress or "", lambda: plant.time_s, lambda: director.phase, scenario.duration_s,
                                  lambda: time.perf_counter() - start), on=None if progress else False)  # fmt: skip
    with prog:
        while k < n:
            t = plant.time_s
            truth = plant.truth()
            seen = truth
            if px4:
                seen, held_truth = (held_truth or truth), truth
            if est is None:
                state = StateEstimate(seen.position_m, seen.velocity_m_s, seen.euler_rad, seen.body_rate_rad_s)
                ready = True
            else:
                samples = suite.update(truth)
                if px4:  # the previous step's samples (none at the first step)
                    samples, held_samples = (held_samples if held_samples is not None else []), samples
                if wire:
                    samples = wire_round_trip(codec, samples)
                for sample in samples:
                    est.update(sample)
                state = est.state()
                ready = est.ready()
                # The truth is used for evaluation only: the estimator never sees it.
            cmd = director.step(t, state, estimate_ok=ready, armed=True, landed=controller.landed)
            ref = cmd.reference
            out = director.run(controller, cmd, state)
            if wire and est is not None:
                est.finish_cycle()  # the companion runs the covariance step after the setpoint
            levels = out.levels.tolist()
            row = [t, *truth.position_m, *ref.position_m, *truth.euler_rad, *out.attitude_ref_rad, out.thrust_n,
                   *out.moments_nm, *levels, *out.sliding]  # fmt: skip
            if px4:
                levels, held_levels = held_levels, levels
            plant.step(levels)
            row += dist.last_wrench
            row.append(0.0 if truth.on_ground else 1.0)
            row.append(phase_index[cmd.phase])
            if est is not None:
                row += (*state.position_m, *state.velocity_m_s, *state.euler_rad, *truth.velocity_m_s,
                        *truth.quaternion_wxyz, *est.q)  # fmt: skip
            rows[k] = row
            if telemetry is not None:
                telemetry.cycle(cycle_row(t, ref, out, state))
                telemetry.truth((t, *truth.position_m, *truth.euler_rad, *truth.velocity_m_s, *truth.quaternion_wxyz,
                                 *dist.last_wrench))  # fmt: skip
            k += 1
            if director.over:
                break
    wall = time.perf_counter() - start
    failures = ([director.failure] if director.failure else []) + director.upset_failures()
    if director.cut_reason == "geofence_cut" and "geofence_cut" not in failures:
        failures.append("geofence_cut")
    if k >= n and not director.over:
        failures.append("time_limit: the flight had not landed")
    full = record_from_rows(rows[:k])
    c = plant.counters
    health = None
    if est is not None:
        h = est.health
        health = {"rejected": dict(h.rejected), "gated": dict(h.gated), "fused": dict(h.fused), "diverged": h.diverged}
    return FlightResult(
        scenario=scenario.name,
        controller=cfg.law if r is None else f"{cfg.law}(r={r})",
        model=scenario.plant.model,
        rate_hz=rate,
        duration_s=scenario.duration_s,
        record=mission_window(full, director.mission_start_s, scenario.duration_s),
        wall_s=wall,
        legs=scenario.build_reference().step_times(),
        controller_faults=controller.faults,
        plant_commands={"accepted": c.accepted, "rejected_non_finite": c.rejected_non_finite, "clamped": c.clamped},
        estimator=estimator,
        sensors=profile.name if profile else None,
        estimator_health=health,
        mission_start_s=director.mission_start_s,
        transitions=list(director.transitions),
        upsets=[u.summary() for u in director.upsets],
        failures=failures,
        verdict_config=scenario.verdict,
        max_tilt_deg=cfg.max_tilt_deg,
        controller_config=config_summary(cfg),
        bandwidth=bandwidth_report(controller),
        full_record=full,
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

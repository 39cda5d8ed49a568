"""The plant's part of a scenario file: model, vehicle, rate, sensors, home, disturbances.

A scenario TOML file (the rest of it, references and controller, is read by ``hil``)::

    name = "paper-2"
    duration_s = 60.0
    seed = 1

    [plant]
    model = "paper"          # or "rigid-body"
    vehicle = "paper"        # a bundled name, a path, or an inline [plant.vehicle] table
    rate_hz = 1000.0
    integrator = "rk4"

    [sensors]
    profile = "rtk"          # or "standard", or a path
    noise = true

    [home]
    lat_deg = 47.397742
    lon_deg = 8.545594
    alt_m = 488.0

    [disturbances]
    paper = true             # Eqs. 13-14
    [[disturbances.fan]]     # any number of air profiles
    shape = "step"
    direction = [0.0, 1.0, 0.0]
    speed_m_s = 3.0
    start_s = 15.0
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from sim.config import Section, load_toml
from sim.disturbances import DisturbanceSet, parse_disturbances
from sim.dynamics import INTEGRATORS, MODEL_NAMES
from sim.plant import GROUND_KINDS, GroundModel, InitialState, Plant
from sim.sensors import GPS_STAMPS, Home, SensorProfile, SensorSuite, load_sensor_profile
from sim.vehicle import Vehicle, load_vehicle, parse_vehicle

TIMINGS = ("ideal", "px4")


@dataclass
class PlantScenario:
    name: str
    duration_s: float
    seed: int
    model: str
    vehicle: Vehicle
    rate_hz: float
    integrator: str
    sensors: SensorProfile
    home: Home
    disturbances: Section  # kept as data: a DisturbanceSet is built fresh per flight
    initial: InitialState
    ground: GroundModel = field(default_factory=GroundModel)
    # "ideal": each sensor message carries this step's state and its answer acts on this step;
    # "px4": PX4's simulators' timing — the message carries the previous step's state and the
    # answer acts one step later (two steps from state to effect).
    timing: str = "ideal"
    kernel: str = "numba"  # the plant's step and the IMU: compiled (sim.kernels) or the Python reference

    def build_disturbances(self) -> DisturbanceSet:
        return parse_disturbances(self.disturbances, self.vehicle, self.seed)

    def build_plant(self) -> Plant:
        return Plant(
            self.vehicle,
            model=self.model,
            rate_hz=self.rate_hz,
            integrator=self.integrator,
            disturbances=self.build_disturbances(),
            initial=self.initial,
            ground_model=self.ground,
            kernel=self.kernel,
        )

    def build_sensors(self) -> SensorSuite:
        return SensorSuite(self.sensors, self.vehicle.gravity_m_s2, self.home, self.seed, kernel=self.kernel)


def parse_plant_scenario(root: Section, base_dir: Path | None = None) -> PlantScenario:
    plant = root.table("plant")
    model = plant.string("model", "rigid-body", choices=MODEL_NAMES)
    vehicle_value = plant.raw("vehicle", "paper", kind="vehicle name, TOML path or table")
    if isinstance(vehicle_value, dict):
        vehicle = parse_vehicle(plant.table("vehicle"))
    else:
        name = plant.string("vehicle")
        candidate = (base_dir / name) if base_dir and name.endswith(".toml") else name
        vehicle = load_vehicle(candidate)
    sensors_s = root.table("sensors", default=None)
    noise = sensors_s.boolean("noise") if sensors_s.has("noise") else None
    profile_name = sensors_s.string("profile", "rtk")
    if base_dir and profile_name.endswith(".toml"):
        profile_name = str(base_dir / profile_name)
    home_s = root.table("home", default=None)
    defaults = Home()
    home = Home(
        lat_deg=home_s.number("lat_deg", defaults.lat_deg, ge=-90.0, le=90.0),
        lon_deg=home_s.number("lon_deg", defaults.lon_deg, ge=-180.0, le=180.0),
        alt_m=home_s.number("alt_m", defaults.alt_m),
        mag_field_ned_gauss=home_s.vector("mag_field_ned_gauss", 3, default=list(defaults.mag_field_ned_gauss)),
    )
    init_s = root.table("initial", default=None)
    levels = init_s.raw("actuator_levels", kind="4 numbers or \"hover\"")
    initial = InitialState(
        position_m=init_s.vector("position_m", 3, default=[0.0, 0.0, 0.0]),
        velocity_m_s=init_s.vector("velocity_m_s", 3, default=[0.0, 0.0, 0.0]),
        euler_rad=init_s.vector("euler_rad", 3, default=[0.0, 0.0, 0.0]),
        body_rate_rad_s=init_s.vector("body_rate_rad_s", 3, default=[0.0, 0.0, 0.0]),
        actuator_levels=(init_s.vector("actuator_levels", 4, ge=0.0) if levels != "hover" else
                         (vehicle.hover_level(),) * 4) if levels is not None else None,
    )  # fmt: skip
    ground_s = plant.table("ground", default=None)
    ground = GroundModel(kind=ground_s.string("kind", "flat", choices=GROUND_KINDS),
                         release_speed_m_s=ground_s.number("release_speed_m_s", 0.5, gt=0.0),
                         max_hold_s=ground_s.number("max_hold_s", 1.0, gt=0.0))  # fmt: skip
    profile = load_sensor_profile(profile_name, noise=noise)
    if sensors_s.has("gps"):
        g = sensors_s.table("gps")
        over = {}
        for key in ("delay_s", "fix_after_s", "rate_hz"):
            if g.has(key):
                over[key] = g.number(key, ge=0.0)
        if g.has("stamp"):
            over["stamp"] = g.string("stamp", choices=GPS_STAMPS)
        profile = replace(profile, gps=replace(profile.gps, **over))
    scenario = PlantScenario(
        name=root.string("name"),
        duration_s=root.number("duration_s", gt=0.0),
        seed=root.integer("seed", 0, ge=0),
        model=model,
        vehicle=vehicle,
        rate_hz=plant.number("rate_hz", 1000.0, gt=0.0),
        integrator=plant.string("integrator", "rk4", choices=tuple(INTEGRATORS)),
        sensors=profile,
        home=home,
        disturbances=root.table("disturbances", default=None),
        initial=initial,
        ground=ground,
        timing=plant.string("timing", "ideal", choices=TIMINGS),
        kernel=plant.string("kernel", "numba", choices=("python", "numba")),
    )
    scenario.build_disturbances()  # validate now, not at take-off
    return scenario


def load_plant_scenario(path: str | Path) -> PlantScenario:
    path = Path(path)
    return parse_plant_scenario(Section(load_toml(path), "scenario"), base_dir=path.parent)

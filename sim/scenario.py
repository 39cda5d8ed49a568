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
from typing import Annotated

from pydantic import ConfigDict, Field

from firmware_link.files import load_toml
from firmware_link.schema import (
    Boolean,
    Integer,
    Number,
    Schema,
    String,
    choice,
    number,
    table_or,
    tagged,
    validate,
    vector,
)
from sim.disturbances import DisturbanceSet, DisturbancesTable, parse_disturbances
from sim.dynamics import INTEGRATORS, MODEL_NAMES
from sim.plant import GROUND_KINDS, GroundModel, InitialState, Plant
from sim.sensors import GPS_STAMPS, Home, SensorProfile, SensorSuite, load_sensor_profile
from sim.vehicle import Vehicle, VehicleFile, load_vehicle, parse_vehicle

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
    disturbances: DisturbancesTable  # kept as data: a DisturbanceSet is built fresh per flight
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


class GroundTable(Schema):
    """``[plant.ground]`` (:class:`sim.plant.GroundModel`)."""

    kind: choice(*GROUND_KINDS) = "flat"
    release_speed_m_s: number(gt=0.0) = 0.5
    max_hold_s: number(gt=0.0) = 1.0


class PlantTable(Schema):
    """``[plant]``: the dynamics, the vehicle (a bundled name, a TOML path or an inline table), the rate."""

    model: choice(*MODEL_NAMES) = "rigid-body"
    vehicle: tagged(table_or("name"), table=VehicleFile, name=String) = "paper"
    rate_hz: number(gt=0.0) = 1000.0
    integrator: choice(*INTEGRATORS) = "rk4"
    ground: GroundTable = GroundTable()
    timing: choice(*TIMINGS) = "ideal"
    kernel: choice("python", "numba") = "numba"


class GpsOverrideTable(Schema):
    """``[sensors.gps]``: the profile's GPS, changed in these fields only."""

    delay_s: number(ge=0.0) | None = None
    fix_after_s: number(ge=0.0) | None = None
    rate_hz: number(ge=5.0, le=20.0) | None = None
    stamp: choice(*GPS_STAMPS) | None = None
    outages_s: tuple[vector(2, ge=0.0), ...] | None = None


class SensorsTable(Schema):
    """``[sensors]``: a profile (bundled name or path) and what the scenario changes in it."""

    profile: String = "rtk"
    noise: Boolean | None = None  # None: the profile's
    gps: GpsOverrideTable = GpsOverrideTable()


class HomeTable(Schema):
    """``[home]`` (:class:`sim.sensors.Home`)."""

    lat_deg: number(ge=-90.0, le=90.0) = Home().lat_deg
    lon_deg: number(ge=-180.0, le=180.0) = Home().lon_deg
    alt_m: Number = Home().alt_m
    mag_field_ned_gauss: vector(3) = Home().mag_field_ned_gauss


def _levels_kind(value) -> str:
    return "<hover>" if isinstance(value, str) else "<levels>"


class InitialTable(Schema):
    """``[initial]``: the state the flight starts from (:class:`sim.plant.InitialState`)."""

    position_m: vector(3) = (0.0, 0.0, 0.0)
    velocity_m_s: vector(3) = (0.0, 0.0, 0.0)
    euler_rad: vector(3) = (0.0, 0.0, 0.0)
    body_rate_rad_s: vector(3) = (0.0, 0.0, 0.0)
    actuator_levels: tagged(_levels_kind, hover=choice("hover"), levels=vector(4, ge=0.0)) | None = None


class PlantScenarioFile(Schema):
    """A scenario file's plant part (the rest, reference, verdict and controller, is ``hil``'s:
    :class:`hil.runner.ScenarioFile` extends this and refuses what neither reads)."""

    model_config = ConfigDict(extra="ignore", frozen=True, allow_inf_nan=False)

    name: String
    duration_s: number(gt=0.0)
    seed: Annotated[Integer, Field(ge=0)] = 0
    plant: PlantTable
    sensors: SensorsTable = SensorsTable()
    home: HomeTable = HomeTable()
    initial: InitialTable = InitialTable()
    disturbances: DisturbancesTable = DisturbancesTable()


def parse_plant_scenario(f: PlantScenarioFile, base_dir: Path | None = None) -> PlantScenario:
    """The plant's scenario from a validated file (``base_dir``: where its relative paths are)."""
    p = f.plant
    if isinstance(p.vehicle, VehicleFile):
        vehicle = parse_vehicle(p.vehicle, "scenario.plant.vehicle")
    else:
        name = p.vehicle
        vehicle = load_vehicle((base_dir / name) if base_dir and name.endswith(".toml") else name)
    profile_name = f.sensors.profile
    if base_dir and profile_name.endswith(".toml"):
        profile_name = str(base_dir / profile_name)
    profile = load_sensor_profile(profile_name, noise=f.sensors.noise)
    over = {k: v for k, v in f.sensors.gps.model_dump().items() if v is not None}
    if over:
        profile = replace(profile, gps=replace(profile.gps, **over))
    h = f.home
    home = Home(lat_deg=h.lat_deg, lon_deg=h.lon_deg, alt_m=h.alt_m, mag_field_ned_gauss=h.mag_field_ned_gauss)
    i = f.initial
    levels = i.actuator_levels
    initial = InitialState(position_m=i.position_m, velocity_m_s=i.velocity_m_s, euler_rad=i.euler_rad,
                           body_rate_rad_s=i.body_rate_rad_s,
                           actuator_levels=(vehicle.hover_level(),) * 4 if levels == "hover" else levels)  # fmt: skip
    g = p.ground
    scenario = PlantScenario(
        name=f.name,
        duration_s=f.duration_s,
        seed=f.seed,
        model=p.model,
        vehicle=vehicle,
        rate_hz=p.rate_hz,
        integrator=p.integrator,
        sensors=profile,
        home=home,
        disturbances=f.disturbances,
        initial=initial,
        ground=GroundModel(kind=g.kind, release_speed_m_s=g.release_speed_m_s, max_hold_s=g.max_hold_s),
        timing=p.timing,
        kernel=p.kernel,
    )
    scenario.build_disturbances()  # a fault in building it shows now, not at take-off
    return scenario


def load_plant_scenario(path: str | Path) -> PlantScenario:
    path = Path(path)
    return parse_plant_scenario(validate(PlantScenarioFile, load_toml(path), "scenario"), base_dir=path.parent)

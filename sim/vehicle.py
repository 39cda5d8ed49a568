"""Vehicle parameters: mass, inertia, geometry, drag and the actuator model.

Frames (MATH.md §1): the world frame is the paper's, z up; we fix it as
NWU (x north, y west, z up) so that NED is one rotation of π about x away.
The body frame is FLU (x forward, y left, z up); FRD is again π about x.

Rotors are numbered in the PX4 quad-X order: 1 front-right, 2 rear-left,
3 front-left, 4 rear-right, each at ``arm_length_m`` from the centre on the
diagonals. ``rotor_spin`` gives each rotor's spin sense seen from above:
+1 counter-clockwise (angular velocity along body +z), −1 clockwise. PX4's
quad-X is (+1, +1, −1, −1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from pydantic import model_validator

from firmware_link.files import ConfigError, bundled_path, load_toml
from firmware_link.schema import Integer, Schema, String, by_kind, choice, field_error, number, tagged, validate, vector

VEHICLE_DIR = Path(__file__).parent / "vehicles"

#: Unit direction of each rotor's position in the body FLU xy plane (PX4 quad-X order).
ROTOR_DIRECTIONS_FLU = (
    (math.sqrt(0.5), -math.sqrt(0.5)),  # 1 front-right
    (-math.sqrt(0.5), math.sqrt(0.5)),  # 2 rear-left
    (math.sqrt(0.5), math.sqrt(0.5)),  # 3 front-left
    (-math.sqrt(0.5), -math.sqrt(0.5)),  # 4 rear-right
)


@dataclass(frozen=True)
class QuadraticActuator:
    """Rotor commanded in speed (rad/s): thrust ``kf ω²`` N, drag moment ``km ω²`` N·m."""

    thrust_coefficient: float  # kf, N/(rad/s)^2
    moment_coefficient: float  # km, N·m/(rad/s)^2
    speed_min_rad_s: float
    speed_max_rad_s: float
    time_constant_s: float  # first-order lag of the rotor speed; 0 = ideal

    kind = "quadratic"

    @property
    def command_min(self) -> float:
        return self.speed_min_rad_s

    @property
    def command_max(self) -> float:
        return self.speed_max_rad_s

    def thrust_n(self, level: float) -> float:
        return self.thrust_coefficient * level * level

    def max_thrust_n(self) -> float:
        return self.thrust_n(self.speed_max_rad_s)

    def level_for_thrust(self, thrust_n: float) -> float:
        """Rotor speed (rad/s) that gives ``thrust_n``."""
        return math.sqrt(max(thrust_n, 0.0) / self.thrust_coefficient)


@dataclass(frozen=True)
class LinearActuator:
    """Rotor commanded by a normalised level u in 0..1: thrust ``u · max_thrust_n``.

    The drag moment is ``yaw_moment_per_thrust_m`` times the thrust, and the rotor
    spin used for the gyroscopic torque is ``speed_max_rad_s · sqrt(u)`` (thrust
    grows with the square of the speed).
    """

    max_thrust_per_rotor_n: float
    yaw_moment_per_thrust_m: float
    speed_max_rad_s: float
    time_constant_s: float  # first-order lag of the level u; 0 = ideal

    kind = "linear"
    command_min = 0.0
    command_max = 1.0

    def thrust_n(self, level: float) -> float:
        return self.max_thrust_per_rotor_n * level

    def max_thrust_n(self) -> float:
        return self.max_thrust_per_rotor_n

    def level_for_thrust(self, thrust_n: float) -> float:
        """Normalised command (0..1) that gives ``thrust_n``."""
        return max(thrust_n, 0.0) / self.max_thrust_per_rotor_n


@dataclass(frozen=True)
class Aero:
    """Bluff-body drag used by the air-driven disturbances (fan, wind, turbulence).

    Force ``½ ρ Cd A |w − v| (w − v)`` with w the air velocity and v the vehicle's,
    applied at ``center_of_pressure_m`` (body FLU, from the centre of mass) so an
    offset centre of pressure also gives a torque.
    """

    frontal_area_m2: float
    drag_coefficient: float
    air_density_kg_m3: float
    center_of_pressure_m: tuple[float, float, float]


@dataclass(frozen=True)
class Vehicle:
    name: str
    mass_kg: float
    gravity_m_s2: float
    arm_length_m: float
    inertia_kg_m2: tuple[float, float, float]  # diag(Ix, Iy, Iz), body axes
    rotor_inertia_kg_m2: float  # Jr
    rotational_drag_nms_rad: tuple[float, float, float]  # Kax, Kay, Kaz
    translational_drag_ns_m: tuple[float, float, float]  # kx, ky, kz (world axes)
    rotor_spin: tuple[int, int, int, int]
    actuator: QuadraticActuator | LinearActuator
    aero: Aero

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    def hover_level(self) -> float:
        """Actuator level (rad/s or 0..1) at which four rotors carry the weight."""
        return self.actuator.level_for_thrust(self.weight_n / 4.0)

    def yaw_moment_per_thrust_m(self) -> float:
        act = self.actuator
        if isinstance(act, QuadraticActuator):
            return act.moment_coefficient / act.thrust_coefficient
        return act.yaw_moment_per_thrust_m


class QuadraticActuatorTable(Schema):
    """``[actuator]`` with ``kind = "quadratic"``: rotors commanded in speed."""

    kind: choice("quadratic")
    thrust_coefficient_n_per_rad2_s2: number(gt=0.0)
    moment_coefficient_nm_per_rad2_s2: number(ge=0.0)
    speed_min_rad_s: number(ge=0.0) = 0.0
    speed_max_rad_s: number(gt=0.0)
    time_constant_s: number(ge=0.0) = 0.0

    @model_validator(mode="after")
    def _speed_range(self):
        if not self.speed_max_rad_s > self.speed_min_rad_s:
            raise field_error("speed_max_rad_s", f"must be > speed_min_rad_s ({self.speed_min_rad_s}), "
                                                 f"got {self.speed_max_rad_s}")  # fmt: skip
        return self


class LinearActuatorTable(Schema):
    """``[actuator]`` with ``kind = "linear"``: rotors commanded by a level 0..1."""

    kind: choice("linear")
    max_thrust_per_rotor_n: number(gt=0.0)
    yaw_moment_per_thrust_m: number(ge=0.0)
    speed_max_rad_s: number(gt=0.0)
    time_constant_s: number(ge=0.0) = 0.0


class AeroTable(Schema):
    """``[aero]``: the bluff-body drag the air-driven disturbances act through (:class:`Aero`)."""

    frontal_area_m2: number(ge=0.0) = 0.0
    drag_coefficient: number(ge=0.0) = 1.0
    air_density_kg_m3: number(gt=0.0) = 1.225
    center_of_pressure_m: vector(3) = (0.0, 0.0, 0.0)


class VehicleFile(Schema):
    """A vehicle file (or a scenario's inline ``[plant.vehicle]`` table)."""

    name: String
    mass_kg: number(gt=0.0)
    gravity_m_s2: number(gt=0.0)
    arm_length_m: number(gt=0.0)
    inertia_kg_m2: vector(3, gt=0.0)
    rotor_inertia_kg_m2: number(ge=0.0)
    rotational_drag_nms_rad: vector(3, ge=0.0)
    translational_drag_ns_m: vector(3, ge=0.0)
    rotor_spin: tuple[Integer, Integer, Integer, Integer] = (1, 1, -1, -1)
    actuator: tagged(by_kind, quadratic=QuadraticActuatorTable, linear=LinearActuatorTable)
    aero: AeroTable = AeroTable()

    @model_validator(mode="after")
    def _spin(self):
        if any(s not in (1, -1) for s in self.rotor_spin) or sum(self.rotor_spin) != 0:
            raise field_error("rotor_spin", f"must be four of +1/-1 summing to 0, got {list(self.rotor_spin)}")
        return self


def parse_vehicle(data: dict | VehicleFile, path: str = "vehicle") -> Vehicle:
    """Build a :class:`Vehicle` from a TOML table (at ``path`` in its file; or the table already
    validated), naming the field on any error."""
    f = data if isinstance(data, VehicleFile) else validate(VehicleFile, data, path)
    a = f.actuator
    if a.kind == "quadratic":
        actuator: QuadraticActuator | LinearActuator = QuadraticActuator(
            thrust_coefficient=a.thrust_coefficient_n_per_rad2_s2,
            moment_coefficient=a.moment_coefficient_nm_per_rad2_s2, speed_min_rad_s=a.speed_min_rad_s,
            speed_max_rad_s=a.speed_max_rad_s, time_constant_s=a.time_constant_s)  # fmt: skip
    else:
        actuator = LinearActuator(max_thrust_per_rotor_n=a.max_thrust_per_rotor_n,
                                  yaw_moment_per_thrust_m=a.yaw_moment_per_thrust_m,
                                  speed_max_rad_s=a.speed_max_rad_s, time_constant_s=a.time_constant_s)  # fmt: skip
    r = f.aero
    aero = Aero(frontal_area_m2=r.frontal_area_m2, drag_coefficient=r.drag_coefficient,
                air_density_kg_m3=r.air_density_kg_m3, center_of_pressure_m=r.center_of_pressure_m)  # fmt: skip
    vehicle = Vehicle(name=f.name, mass_kg=f.mass_kg, gravity_m_s2=f.gravity_m_s2, arm_length_m=f.arm_length_m,
                      inertia_kg_m2=f.inertia_kg_m2, rotor_inertia_kg_m2=f.rotor_inertia_kg_m2,
                      rotational_drag_nms_rad=f.rotational_drag_nms_rad,
                      translational_drag_ns_m=f.translational_drag_ns_m, rotor_spin=f.rotor_spin,
                      actuator=actuator, aero=aero)  # fmt: skip
    if 4.0 * actuator.max_thrust_n() <= vehicle.weight_n:
        raise ConfigError(
            f"{path}.actuator: four rotors give at most {4 * actuator.max_thrust_n():.3f} N, "
            f"which cannot lift the weight {vehicle.weight_n:.3f} N"
        )
    return vehicle


def load_vehicle(name_or_path: str | Path) -> Vehicle:
    """Load a vehicle by bundled name (``paper``, ``compact``) or by TOML path."""
    return parse_vehicle(load_toml(bundled_path(name_or_path, VEHICLE_DIR, "vehicle")))

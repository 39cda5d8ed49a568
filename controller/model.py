"""What the controller knows of the vehicle: the parameters of the paper's model (Eq. 1).

Kept separate from the plant's vehicle description on purpose: the controller is given
numbers (the runner fills them from the same vehicle file, or a user from a board's
parameters), never the plant itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Unit direction of each rotor in the body FLU xy plane, PX4 quad-X order.
ROTOR_DIRECTIONS_FLU = (
    (math.sqrt(0.5), -math.sqrt(0.5)),
    (-math.sqrt(0.5), math.sqrt(0.5)),
    (math.sqrt(0.5), math.sqrt(0.5)),
    (-math.sqrt(0.5), -math.sqrt(0.5)),
)


@dataclass(frozen=True)
class VehicleModel:
    mass_kg: float
    gravity_m_s2: float
    inertia_kg_m2: tuple[float, float, float]
    rotor_inertia_kg_m2: float
    rotational_drag_nms_rad: tuple[float, float, float]
    translational_drag_ns_m: tuple[float, float, float]
    arm_length_m: float
    rotor_spin: tuple[int, int, int, int]  # +1 counter-clockwise seen from above
    actuator: str  # "quadratic" (command rad/s) or "linear" (command 0..1)
    thrust_coefficient: float  # quadratic: N/(rad/s)^2; linear: N at command 1
    yaw_moment_per_thrust_m: float
    command_min: float
    command_max: float
    speed_max_rad_s: float  # for the gyroscopic term of a linear actuator
    rotor_time_constant_s: float = 0.0  # first-order lag of a rotor's response to its command

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    def thrust_of(self, level: float) -> float:
        if self.actuator == "linear":
            return self.thrust_coefficient * level
        return self.thrust_coefficient * level * level

    @property
    def thrust_min_n(self) -> float:
        return self.thrust_of(self.command_min)

    @property
    def thrust_max_n(self) -> float:
        return self.thrust_of(self.command_max)

    def j_coefficients(self) -> tuple[float, ...]:
        """j1 … j11 of Eq. 1 with MATH.md's signs."""
        ix, iy, iz = self.inertia_kg_m2
        jr = self.rotor_inertia_kg_m2
        kax, kay, kaz = self.rotational_drag_nms_rad
        kx, ky, kz = self.translational_drag_ns_m
        m = self.mass_kg
        return (
            (iy - iz) / ix, -jr / ix, -kax / ix,
            (iz - ix) / iy, jr / iy, -kay / iy,
            (ix - iy) / iz, -kaz / iz,
            -kx / m, -ky / m, -kz / m,
        )  # fmt: skip

    def net_rotor_spin(self, levels) -> float:
        """Ω_r = Σ s_i ω_i, rad/s about body +z."""
        if self.actuator == "linear":
            speeds = [self.speed_max_rad_s * math.sqrt(max(a, 0.0)) for a in levels]
        else:
            speeds = list(levels)
        return sum(s * w for s, w in zip(self.rotor_spin, speeds))


def vehicle_model_from_sim(vehicle) -> VehicleModel:
    """Fill a :class:`VehicleModel` from a :class:`sim.vehicle.Vehicle` (duck-typed)."""
    act = vehicle.actuator
    linear = act.kind == "linear"
    return VehicleModel(
        mass_kg=vehicle.mass_kg,
        gravity_m_s2=vehicle.gravity_m_s2,
        inertia_kg_m2=tuple(vehicle.inertia_kg_m2),
        rotor_inertia_kg_m2=vehicle.rotor_inertia_kg_m2,
        rotational_drag_nms_rad=tuple(vehicle.rotational_drag_nms_rad),
        translational_drag_ns_m=tuple(vehicle.translational_drag_ns_m),
        arm_length_m=vehicle.arm_length_m,
        rotor_spin=tuple(vehicle.rotor_spin),
        actuator=act.kind,
        thrust_coefficient=act.max_thrust_per_rotor_n if linear else act.thrust_coefficient,
        yaw_moment_per_thrust_m=vehicle.yaw_moment_per_thrust_m(),
        command_min=act.command_min,
        command_max=act.command_max,
        speed_max_rad_s=act.speed_max_rad_s,
        rotor_time_constant_s=act.time_constant_s,
    )

"""The mixer: total thrust and body moments (Γ1, Γ2, Γ3, Γ4) to rotor commands.

Allocation (body FLU, PX4 quad-X, x_i/y_i the rotor positions, s_i the spin senses)::

    Γ1 = Σ T_i,   Γ2 = Σ y_i T_i,   Γ3 = −Σ x_i T_i,   Γ4 = −c Σ s_i T_i

with c the yaw moment per newton of thrust. Its inverse splits the demand into a
collective part (Γ1/4 each), a roll/pitch part and a yaw part. Saturation keeps
attitude authority first, in this order:

1. roll and pitch — if their spread alone exceeds the thrust range, they are scaled
   down together (the tilt direction is kept) and yaw gets nothing;
2. yaw — scaled down to what fits beside roll and pitch;
3. collective — shifted (up or down) so that every rotor is in range.

The result is converted to the actuator's command: ``sqrt(T/kf)`` rad/s for a
quadratic actuator, ``T/T_max`` for a linear one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.model import ROTOR_DIRECTIONS_FLU, VehicleModel


@dataclass
class MixerOutput:
    levels: np.ndarray  # rotor commands in the actuator's unit
    thrusts_n: np.ndarray
    achieved: np.ndarray  # (Γ1, Γ2, Γ3, Γ4) the rotors will produce
    saturated: bool


class Mixer:
    def __init__(self, model: VehicleModel) -> None:
        self.model = model
        d = model.arm_length_m
        xs = [d * u for u, _ in ROTOR_DIRECTIONS_FLU]
        ys = [d * v for _, v in ROTOR_DIRECTIONS_FLU]
        c = model.yaw_moment_per_thrust_m
        self.allocation = np.array([[1.0] * 4, ys, [-x for x in xs], [-c * s for s in model.rotor_spin]])
        self.inverse = np.linalg.inv(self.allocation)
        self.t_min = model.thrust_min_n
        self.t_max = model.thrust_max_n

    def moment_limits(self, collective_n: float | None = None) -> np.ndarray:
        """Largest |Γ2|, |Γ3|, |Γ4| one axis alone can get at a collective thrust (default: hover)."""
        per_rotor = (self.model.weight_n if collective_n is None else collective_n) / 4.0
        room = max(min(per_rotor - self.t_min, self.t_max - per_rotor), 0.0)
        col = self.inverse[:, 1:]  # thrust change per unit moment
        return np.array([room / np.max(np.abs(col[:, k])) for k in range(3)])

    def mix(self, thrust_n: float, moments_nm) -> MixerOutput:
        inv = self.inverse
        rp = inv[:, 1] * moments_nm[0] + inv[:, 2] * moments_nm[1]
        yaw = inv[:, 3] * moments_nm[2]
        span = self.t_max - self.t_min
        saturated = False
        spread = rp.max() - rp.min()
        if spread > span:
            rp = rp * (span / spread)
            yaw = yaw * 0.0
            saturated = True
        else:
            both = rp + yaw
            if both.max() - both.min() > span:
                lo, hi = 0.0, 1.0  # largest yaw fraction that fits (spread is convex in it)
                for _ in range(30):
                    mid = 0.5 * (lo + hi)
                    b = rp + mid * yaw
                    lo, hi = (mid, hi) if b.max() - b.min() <= span else (lo, mid)
                yaw = yaw * lo
                saturated = True
        diff = rp + yaw
        collective = thrust_n / 4.0
        shift_lo = self.t_min - diff.min()
        shift_hi = self.t_max - diff.max()
        if collective < shift_lo:
            collective, saturated = shift_lo, True
        elif collective > shift_hi:
            collective, saturated = shift_hi, True
        thrusts = np.clip(collective + diff, self.t_min, self.t_max)
        if self.model.actuator == "linear":
            levels = thrusts / self.model.thrust_coefficient
        else:
            levels = np.sqrt(thrusts / self.model.thrust_coefficient)
        levels = np.clip(levels, self.model.command_min, self.model.command_max)
        return MixerOutput(levels, thrusts, self.allocation @ thrusts, saturated)

    def hover_levels(self) -> np.ndarray:
        return self.mix(self.model.weight_n, (0.0, 0.0, 0.0)).levels


def level_for_thrust(model: VehicleModel, thrust_n: float) -> float:
    if model.actuator == "linear":
        return thrust_n / model.thrust_coefficient
    return math.sqrt(max(thrust_n, 0.0) / model.thrust_coefficient)

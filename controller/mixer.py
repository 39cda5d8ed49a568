"""The mixer: total thrust and body moments (Γ1, Γ2, Γ3, Γ4) to rotor commands.

Allocation (body FLU, PX4 quad-X, x_i/y_i the rotor positions, s_i the spin senses)::

    Γ1 = Σ T_i,   Γ2 = Σ y_i T_i,   Γ3 = −Σ x_i T_i,   Γ4 = −c Σ s_i T_i

with c the yaw moment per newton of thrust. Its inverse splits the demand into a
collective part (Γ1/4 each), a roll/pitch part and a yaw part. Saturation keeps
attitude authority first, in this order:

1. roll and pitch — if their spread alone exceeds the thrust range, they are scaled
   down together (the tilt direction is kept);
2. collective — shifted (up or down) only as far as roll and pitch need to fit;
3. yaw — scaled down to what fits around them (nothing when roll and pitch take it all).

[choice] Yaw yields to the collective, as PX4's mixer without yaw air-mode: a heavy vehicle has
little yaw authority (the paper's 2 rad/s² yaw disturbance is a third of a 6 kg frame's), and
when yaw came before the collective a saturated yaw loop shifted the collective and the vehicle
lost 1.7 m of height (measured, truth-fed, a generated 0.5 kg airframe; docs/robust-flight.md).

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
        self._inverse_rows = self.inverse.tolist()
        self._allocation_rows = self.allocation.tolist()
        self.t_min = model.thrust_min_n
        self.t_max = model.thrust_max_n
        # The largest rotor-thrust change per unit of each moment (the inverse's columns): a moment's
        # limit is the rotors' room over this.
        self._thrust_per_moment = [float(np.max(np.abs(self.inverse[:, k]))) for k in (1, 2, 3)]

    def moment_limits(self, collective_n: float | None = None) -> np.ndarray:
        """Largest |Γ2|, |Γ3|, |Γ4| one axis alone can get at a collective thrust (default: hover)."""
        per_rotor = (self.model.weight_n if collective_n is None else collective_n) / 4.0
        room = max(min(per_rotor - self.t_min, self.t_max - per_rotor), 0.0)
        return np.array([room / c for c in self._thrust_per_moment])

    def mix(self, thrust_n: float, moments_nm) -> MixerOutput:
        # Plain floats: four rotors, and numpy's per-call cost would dominate.
        inv = self._inverse_rows
        m2, m3, m4 = float(moments_nm[0]), float(moments_nm[1]), float(moments_nm[2])
        rp = [row[1] * m2 + row[2] * m3 for row in inv]
        yaw = [row[3] * m4 for row in inv]
        span = self.t_max - self.t_min
        saturated = False
        spread = max(rp) - min(rp)
        if spread > span:
            k = span / spread
            rp = [v * k for v in rp]
            saturated = True
        collective = thrust_n / 4.0
        shift_lo = self.t_min - min(rp)
        shift_hi = self.t_max - max(rp)
        if collective < shift_lo:
            collective, saturated = shift_lo, True
        elif collective > shift_hi:
            collective, saturated = shift_hi, True
        # The largest yaw share f in [0, 1] with every rotor in range around that collective.
        f = 1.0
        for a, y in zip(rp, yaw):
            if y > 0.0:
                f = min(f, (self.t_max - collective - a) / y)
            elif y < 0.0:
                f = min(f, (self.t_min - collective - a) / y)
        if f < 1.0:
            f, saturated = max(f, 0.0), True
        diff = [a + f * y for a, y in zip(rp, yaw)]
        t_lo, t_hi = self.t_min, self.t_max
        thrusts = [min(max(collective + d, t_lo), t_hi) for d in diff]
        kf = self.model.thrust_coefficient
        c_lo, c_hi = self.model.command_min, self.model.command_max
        if self.model.actuator == "linear":
            levels = [min(max(t / kf, c_lo), c_hi) for t in thrusts]
        else:
            levels = [min(max(math.sqrt(t / kf), c_lo), c_hi) for t in thrusts]
        t1, t2, t3, t4 = thrusts
        achieved = [r[0] * t1 + r[1] * t2 + r[2] * t3 + r[3] * t4 for r in self._allocation_rows]
        return MixerOutput(np.array(levels), np.array(thrusts), np.array(achieved), saturated)

    def hover_levels(self) -> np.ndarray:
        return self.mix(self.model.weight_n, (0.0, 0.0, 0.0)).levels


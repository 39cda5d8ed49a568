"""An open-loop flight of the plant alone: spin up, lift off, climb, hover.

No controller is involved (that is the point: it shows the plant and its sensors
on their own). The rotor schedule is 60 % of hover speed for 0.5 s (resting on the
ground), 105 % of hover thrust for 1.5 s (lift-off and climb), then exactly the
hover level; a level rigid body then keeps its climb rate and its attitude.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from sim.plant import Plant
from sim.sensors import BaroSample, GpsSample, ImuSample, SensorSuite, isa_altitude_m, load_sensor_profile
from sim.vehicle import load_vehicle


@dataclass
class PlantDemoReport:
    vehicle: str
    model: str
    rate_hz: float
    duration_s: float
    steps: int
    wall_s: float
    final_position_m: tuple[float, float, float]
    final_velocity_m_s: tuple[float, float, float]
    max_altitude_m: float
    climb_rate_expected_m_s: float
    counts: dict[str, int]
    rest_accel_z_frd_m_s2: float
    baro_altitude_final_m: float
    gps_fix_final: GpsSample | None

    @property
    def realtime_factor(self) -> float:
        return self.duration_s / self.wall_s

    def text(self) -> str:
        p, v = self.final_position_m, self.final_velocity_m_s
        lines = [
            f"plant demo: vehicle {self.vehicle}, model {self.model}, {self.rate_hz:.0f} Hz, {self.duration_s:.1f} s",
            f"  steps                {self.steps}",
            f"  final position (m)   x {p[0]:+.6f}  y {p[1]:+.6f}  z {p[2]:+.4f}   (world, z up)",
            f"  final velocity (m/s) x {v[0]:+.6f}  y {v[1]:+.6f}  z {v[2]:+.4f}",
            f"  climb rate expected  {self.climb_rate_expected_m_s:+.4f} m/s (drag-free closed form)",
            f"  accel z at rest      {self.rest_accel_z_frd_m_s2:+.3f} m/s^2 (FRD specific force; about -g)",
            f"  baro altitude final  {self.baro_altitude_final_m:.3f} m above home",
        ]
        for name, n in self.counts.items():
            lines.append(f"  {name:<20} {n} samples ({n / self.duration_s:.1f} Hz)")
        if self.gps_fix_final is not None:
            g = self.gps_fix_final
            lines.append(f"  last GPS fix         {g.lat_deg:.7f} {g.lon_deg:.7f} {g.alt_m:.2f} m, fix {g.fix_type}")
        lines.append(f"  wall time            {self.wall_s:.3f} s  ({self.realtime_factor:.1f}x real time)")
        return "\n".join(lines)


def run_plant_demo(
    vehicle: str = "paper",
    model: str = "rigid-body",
    duration_s: float = 5.0,
    rate_hz: float = 1000.0,
    sensors: str = "rtk",
    seed: int = 1,
) -> PlantDemoReport:
    veh = load_vehicle(vehicle)
    plant = Plant(veh, model=model, rate_hz=rate_hz)
    suite = SensorSuite(load_sensor_profile(sensors), veh.gravity_m_s2, seed=seed)
    act = veh.actuator
    hover = veh.hover_level()
    idle = act.level_for_thrust(0.36 * veh.weight_n / 4.0)
    climb = act.level_for_thrust(1.05 * veh.weight_n / 4.0)
    counts = {"imu": 0, "baro": 0, "gps": 0}
    rest_accel = []
    last_baro = None
    last_gps = None
    max_alt = 0.0
    steps = int(round(duration_s * rate_hz))
    t0 = time.perf_counter()
    for k in range(steps):
        t = k / rate_hz
        level = idle if t < 0.5 else climb if t < 2.0 else hover
        plant.step((level,) * 4)
        truth = plant.truth()
        max_alt = max(max_alt, truth.position_m[2])
        for sample in suite.update(truth):
            if isinstance(sample, ImuSample):
                counts["imu"] += 1
                if truth.on_ground:
                    rest_accel.append(sample.accel_frd_m_s2[2])
            elif isinstance(sample, BaroSample):
                counts["baro"] += 1
                last_baro = sample
            elif isinstance(sample, GpsSample):
                counts["gps"] += 1
                last_gps = sample
    wall = time.perf_counter() - t0
    truth = plant.truth()
    return PlantDemoReport(
        vehicle=veh.name,
        model=model,
        rate_hz=rate_hz,
        duration_s=duration_s,
        steps=steps,
        wall_s=wall,
        final_position_m=truth.position_m,
        final_velocity_m_s=truth.velocity_m_s,
        max_altitude_m=max_alt,
        climb_rate_expected_m_s=0.05 * veh.gravity_m_s2 * 1.5,
        counts=counts,
        rest_accel_z_frd_m_s2=sum(rest_accel) / len(rest_accel) if rest_accel else math.nan,
        baro_altitude_final_m=(isa_altitude_m(last_baro.pressure_pa) - suite.home.alt_m) if last_baro else math.nan,
        gps_fix_final=last_gps,
    )

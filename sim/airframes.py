"""Generated quadrotors: seeded random airframes across the class the controller is built for.

The class (issue 30): any quad-X from 0.3 to 10 kg, thrust-to-weight 1.5–6, motor lag up to
80 ms, with the proportions a real airframe has. What is drawn, per airframe (``rng`` a
``numpy.random.Generator``; the same seed gives the same set):

* mass ``m`` log-uniform in ``mass_kg``;
* arm length growing as the cube root of the mass (a frame's span with its volume),
  ``0.165 m (m / 0.8 kg)^(1/3)`` times a spread of ±25 %;
* roll inertia ``k m L²`` with ``k`` in 0.15–0.45 (motors at the arm tips, battery and frame
  at the centre: ``compact`` is 0.23, a motor-heavy frame near 0.45), pitch 1–1.4 times roll
  (a body longer than wide), yaw 1.6–2.1 times roll (the motors' ring);
* thrust-to-weight uniform in ``thrust_to_weight``, linear rotors (a normalised command, as
  PX4's and ArduPilot's outputs with thrust linearisation), yaw moment per newton of thrust
  0.01–0.03 m (props' drag-to-thrust ratio at the arm), rotor lag uniform in ``lag_s``;
* drags, rotor inertia, top speed and frontal area scaled from ``compact`` by mass and size.

:func:`airframe_table` gives the vehicle-file table of one (what ``--vehicle FILE`` reads), so a
generated airframe flies every command the way a user's own file does.
"""

from __future__ import annotations

import math

import numpy as np

from sim.vehicle import Vehicle, parse_vehicle

#: The class of issue 30.
MASS_KG = (0.3, 10.0)
THRUST_TO_WEIGHT = (1.5, 6.0)
LAG_S = (0.0, 0.08)
GRAVITY_M_S2 = 9.80665


def airframe_table(rng: np.random.Generator, name: str, mass_kg=MASS_KG, thrust_to_weight=THRUST_TO_WEIGHT,
                   lag_s=LAG_S) -> dict:  # fmt: skip
    """One airframe drawn from the class, as a vehicle file's table (module docstring)."""
    m = float(math.exp(rng.uniform(math.log(mass_kg[0]), math.log(mass_kg[1]))))
    size = (m / 0.8) ** (1.0 / 3.0)  # length scale against compact's
    arm = 0.165 * size * float(rng.uniform(0.8, 1.25))
    ix = float(rng.uniform(0.15, 0.45)) * m * arm * arm
    iy = ix * float(rng.uniform(1.0, 1.4))
    iz = ix * float(rng.uniform(1.6, 2.1))
    tw = float(rng.uniform(*thrust_to_weight))
    tau = float(rng.uniform(*lag_s))
    return {
        "name": name,
        "mass_kg": round(m, 4),
        "gravity_m_s2": GRAVITY_M_S2,
        "arm_length_m": round(arm, 4),
        "inertia_kg_m2": [float(f"{v:.4g}") for v in (ix, iy, iz)],
        "rotor_inertia_kg_m2": float(f"{1.1e-5 * size**5:.3g}"),
        "rotational_drag_nms_rad": [float(f"{v:.3g}") for v in (0.24 * ix, 0.24 * iy, 0.22 * iz)],
        "translational_drag_ns_m": [float(f"{v:.3g}") for v in (0.1 * size**2, 0.1 * size**2, 0.15 * size**2)],
        "rotor_spin": [1, 1, -1, -1],
        "actuator": {
            "kind": "linear",
            "max_thrust_per_rotor_n": round(tw * m * GRAVITY_M_S2 / 4.0, 4),
            "yaw_moment_per_thrust_m": round(float(rng.uniform(0.01, 0.03)), 4),
            "speed_max_rad_s": round(2200.0 / size**0.8, 1),
            "time_constant_s": round(tau, 4),
        },
        "aero": {"frontal_area_m2": float(f"{0.025 * size**2:.3g}"), "drag_coefficient": 1.0,
                 "air_density_kg_m3": 1.225, "center_of_pressure_m": [0.0, 0.0, round(0.01 * size, 4)]},
    }  # fmt: skip


def airframe_tables(count: int, seed: int = 0, **ranges) -> list[dict]:
    """``count`` airframes from the class as vehicle-file tables, drawn from one generator seeded
    ``seed`` (``gen-<seed>-<i>``: the same seed, the same set; a prefix of a larger set)."""
    rng = np.random.default_rng(seed)
    return [airframe_table(rng, f"gen-{seed}-{i}", **ranges) for i in range(count)]


def generate_airframes(count: int, seed: int = 0, **ranges) -> list[Vehicle]:
    """:func:`airframe_tables` as vehicles."""
    return [parse_vehicle(t, t["name"]) for t in airframe_tables(count, seed, **ranges)]


def thrust_to_weight(vehicle: Vehicle) -> float:
    return 4.0 * vehicle.actuator.max_thrust_n() / vehicle.weight_n

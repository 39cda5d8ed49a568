"""Benchmark: µs per plant step, per model, with and without sensors; real-time factor.

    python tools/bench_plant.py [--seconds 60] [--rate 1000] [--rotorpy PYTHON]

Each case flies the paper vehicle for ``--seconds`` of simulated time at ``--rate``
with the paper's disturbance on (a closed loop is not needed: the rotors hold a
level hover and the disturbance is scaled down so the open-loop vehicle stays
near level). Reported: median and p90 µs per step over blocks of 1000 steps,
and the real-time factor of the whole flight.

With ``--rotorpy PYTHON`` (an interpreter that has rotorpy 3.0 installed), the
same flight length is run through rotorpy's Multirotor.step in that interpreter,
side by side, at 100 Hz and at the plant's rate.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time

from sim.disturbances import DisturbanceSet, PaperDisturbance
from sim.plant import InitialState, Plant
from sim.sensors import SensorSuite, load_sensor_profile
from sim.vehicle import load_vehicle


def bench_case(model: str, sensors: bool, seconds: float, rate_hz: float, kernel: str = "numba") -> dict:
    vehicle = load_vehicle("paper")
    h = vehicle.hover_level()
    dist = DisturbanceSet(vehicle, direct=[PaperDisturbance(scale=0.01)])
    plant = Plant(vehicle, model=model, rate_hz=rate_hz, disturbances=dist, kernel=kernel,
                  initial=InitialState(position_m=(0, 0, 10), actuator_levels=(h,) * 4))  # fmt: skip
    suite = SensorSuite(load_sensor_profile("rtk"), vehicle.gravity_m_s2, seed=1, kernel=kernel) if sensors else None
    cmd = (h, h, h, h)
    steps = int(seconds * rate_hz)
    block = 1000
    per_step_us = []
    start = time.perf_counter()
    for _ in range(steps // block):
        t0 = time.perf_counter()
        if suite is None:
            for _ in range(block):
                plant.step(cmd)
        else:
            for _ in range(block):
                plant.step(cmd)
                suite.update(plant.truth())
        per_step_us.append((time.perf_counter() - t0) / block * 1e6)
    wall = time.perf_counter() - start
    per_step_us.sort()
    return {
        "case": f"{model}{' + sensors' if sensors else ''} ({kernel})",
        "us_per_step_p50": statistics.median(per_step_us),
        "us_per_step_p90": per_step_us[int(0.9 * len(per_step_us))],
        "realtime_factor": seconds / wall,
    }


ROTORPY_SCRIPT = r"""
import json, sys, time
import numpy as np
from rotorpy.vehicles.multirotor import Multirotor
from rotorpy.vehicles.crazyflie_params import quad_params
seconds, rate = float(sys.argv[1]), float(sys.argv[2])
quad = Multirotor(quad_params)
state = {'x': np.array([0, 0, 10.0]), 'v': np.zeros(3), 'q': np.array([0, 0, 0, 1.0]), 'w': np.zeros(3),
         'wind': np.zeros(3), 'rotor_speeds': np.ones(4) * 1788.53}
hover = np.sqrt(quad_params['mass'] * 9.81 / (4 * quad_params['k_eta']))
state['rotor_speeds'] = np.ones(4) * hover
control = {'cmd_motor_speeds': np.ones(4) * hover}
steps = int(seconds * rate)
t0 = time.perf_counter()
for _ in range(steps):
    state = quad.step(state, control, 1.0 / rate)
wall = time.perf_counter() - t0
print(json.dumps({"case": f"rotorpy 3.0 Multirotor.step @ {rate:.0f} Hz", "us_per_step_p50": wall / steps * 1e6,
                  "us_per_step_p90": float('nan'), "realtime_factor": seconds / wall}))
"""


def bench_rotorpy(python: str, seconds: float, rate_hz: float) -> dict | None:
    try:
        out = subprocess.run([python, "-c", ROTORPY_SCRIPT, str(seconds), str(rate_hz)], capture_output=True,
                             text=True, timeout=3600, check=True)  # fmt: skip
    except (OSError, subprocess.SubprocessError) as exc:
        print(f"rotorpy run failed: {exc}", file=sys.stderr)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def kernel_detail(calls: int = 200_000) -> list[tuple[str, float]]:
    """Where a compiled step's time goes: ``sim.kernels.plant_step`` called in a compiled loop (no
    dispatch), called from Python, and a compiled function of the same ten arguments that does
    nothing (the dispatch alone); µs per call, paper vehicle with the paper's disturbance."""
    from numba import njit

    from sim import kernels

    @njit
    def in_loop(n, rigid, p, g, s, u, src, stages, wk, aux, tr):
        for _ in range(n):
            kernels.plant_step(rigid, p, g, s, u, src, stages, wk, aux, tr)

    @njit
    def nothing(rigid, p, g, s, u, src, stages, wk, aux, tr):
        return 0.0

    vehicle = load_vehicle("paper")
    h = vehicle.hover_level()
    out = []
    for model in ("paper", "rigid-body"):
        plant = Plant(vehicle, model=model, disturbances=DisturbanceSet(vehicle, direct=[PaperDisturbance(scale=0.01)]),
                      initial=InitialState(position_m=(0, 0, 10), actuator_levels=(h,) * 4))  # fmt: skip
        plant.step((h,) * 4)
        a = (plant._quaternion, plant._kp, plant._kg, plant._kx, plant._ku, plant._ktable, plant._kstages, plant._kwk,
             plant._kaux, plant._ktruth)  # fmt: skip
        in_loop(10, *a)
        nothing(*a)
        t0 = time.perf_counter()
        in_loop(calls, *a)
        t1 = time.perf_counter()
        for _ in range(calls):
            kernels.plant_step(*a)
        t2 = time.perf_counter()
        for _ in range(calls):
            nothing(*a)
        t3 = time.perf_counter()
        out += [(f"{model}: plant_step in a compiled loop", (t1 - t0) / calls * 1e6),
                (f"{model}: plant_step called from Python", (t2 - t1) / calls * 1e6),
                (f"{model}: dispatch of ten arguments (a no-op)", (t3 - t2) / calls * 1e6)]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--rotorpy", help="python interpreter with rotorpy 3.0 installed")
    parser.add_argument("--rotorpy-seconds", type=float, default=10.0, help="flight length for rotorpy (it is slow)")
    parser.add_argument("--detail", action="store_true", help="also where the compiled step's time goes")
    args = parser.parse_args()
    rows = [bench_case(m, s, args.seconds, args.rate, k) for m in ("paper", "rigid-body") for s in (False, True)
            for k in ("python", "numba")]  # fmt: skip
    if args.rotorpy:
        for rate in (100.0, args.rate):
            row = bench_rotorpy(args.rotorpy, args.rotorpy_seconds, rate)
            if row:
                rows.append(row)
    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}, "
          f"{platform.processor() or 'unknown cpu'}; {args.seconds:.0f} s flights at {args.rate:.0f} Hz")  # fmt: skip
    print(f"{'case':<40} {'us/step p50':>12} {'us/step p90':>12} {'x real time':>12}")
    for r in rows:
        p50, p90, rtf = r["us_per_step_p50"], r["us_per_step_p90"], r["realtime_factor"]
        print(f"{r['case']:<40} {p50:>12.2f} {p90:>12.2f} {rtf:>12.1f}")
    if args.detail:
        for name, us in kernel_detail():
            print(f"{name:<52} {us:>8.2f} us")


if __name__ == "__main__":
    main()

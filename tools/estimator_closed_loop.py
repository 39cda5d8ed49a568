"""Closed loop on the estimator against the truth-fed run, and what GPS it would take.

    python tools/estimator_closed_loop.py [--seconds 60] [--scales 1 0.5 0.25 0]
                                          [--accel-bias-frd BX BY BZ]

The paper's scenario 2 on the rigid-body model at 1 kHz, FTFOSMC, flown once on the true
state and then on the ESKF fed the ``rtk`` profile's sensors with the GPS noise (position,
height and velocity together) scaled by each factor (1 = the profile as shipped; 0 = no GPS
noise, the rest of the sensors unchanged); ``--accel-bias-frd`` gives the accelerometer a
constant bias (m/s², FRD) in every estimator-fed run. Per axis:

* tracking = RMSE of truth − reference (what the issue's 1.5× is about), and its ratio to
  the truth-fed run;
* est−ref = RMSE of estimate − reference (how well the controller follows what it is given),
  airborne;
* est err = RMSE of estimate − truth (the estimator alone), airborne (the touchdown's clipped
  impact moves the estimate of a vehicle that is not flying any more);
* legs = legs settled into their 2 % band (of those with a step on that axis).

The three compose as independent errors: tracking² ≈ (est−ref)² + (est err)². Tracking is the
flight metric (the whole flight, as the truth-fed run's).
"""

from __future__ import annotations

import argparse
import platform
from dataclasses import replace

import numpy as np

from hil.runner import run_flight
from hil.scenario_file import load_scenario
from sim.sensors import load_sensor_profile

AXES = ("x", "y", "z")


def scaled_rtk(scale: float, accel_bias_frd=(0.0, 0.0, 0.0)):
    prof = load_sensor_profile("rtk")
    prof = replace(prof, imu=replace(prof.imu, accel_bias_initial=tuple(accel_bias_frd)))
    g = prof.gps
    gps = replace(g, horizontal_noise_m=g.horizontal_noise_m * scale, vertical_noise_m=g.vertical_noise_m * scale,
                  velocity_noise_m_s=g.velocity_noise_m_s * scale)  # fmt: skip
    return replace(prof, name=f"rtk, GPS noise x{scale:g}", gps=gps)


def axis_rms(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(a**2, axis=0))


def legs_settled(metrics: dict, axis: str) -> str:
    s = metrics["axes"][axis]["settling_time_s"]
    return f"{sum(v is not None for v in s)}/{len(s)}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.5, 0.25, 0.0])
    parser.add_argument("--accel-bias-frd", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=("BX", "BY", "BZ"))
    args = parser.parse_args()
    sc = load_scenario("paper-2", model="rigid-body", duration_s=args.seconds)
    truth = run_flight(sc, "ftfosmc", estimator="truth").metrics()
    base = np.array([truth["axes"][a]["rmse"] for a in AXES])
    print(f"machine: {platform.machine()}, CPython {platform.python_version()}; scenario 2, rigid body, "
          f"{args.seconds:.0f} s at 1 kHz, FTFOSMC; accelerometer bias {tuple(args.accel_bias_frd)} "
          "m/s² FRD")  # fmt: skip
    print("\nx / y / z, mm (ratio: tracking over the truth-fed run's)\n")
    print("| state fed to the controller | tracking | ratio | est−ref | est err | legs settled |")
    print("|---|---:|---:|---:|---:|---:|")

    def fmt(v):
        return " / ".join(f"{x * 1e3:.1f}" for x in v)

    legs = " / ".join(legs_settled(truth, a) for a in AXES)
    print(f"| truth | {fmt(base)} | 1 / 1 / 1 | {fmt(base)} | 0 | {legs} |")
    for scale in args.scales:
        prof = scaled_rtk(scale, args.accel_bias_frd)
        flight = run_flight(replace(sc, plant=replace(sc.plant, sensors=prof)), "ftfosmc", estimator="eskf")
        m = flight.metrics()
        rec = flight.record
        track = np.array([m["axes"][a]["rmse"] for a in AXES])
        air = rec.airborne
        est_ref = axis_rms((rec.est_position - rec.position_ref)[air])
        est_err = axis_rms((rec.est_position - rec.position)[air])
        ratio = " / ".join(f"{x:.2f}" for x in track / base)
        legs = " / ".join(legs_settled(m, a) for a in AXES)
        g = prof.gps
        label = (f"ESKF, GPS {g.horizontal_noise_m * 1e3:.1f}/{g.vertical_noise_m * 1e3:.1f} mm, "
                 f"{g.velocity_noise_m_s * 1e3:.1f} mm/s (×{scale:g})")  # fmt: skip
        print(f"| {label} | {fmt(track)} | {ratio} | {fmt(est_ref)} | {fmt(est_err)} | {legs} |")


if __name__ == "__main__":
    main()

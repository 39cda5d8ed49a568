"""Benchmark: estimator cost per update and attitude accuracy, side by side with ahrs 0.4.

    python tools/bench_estimator.py [--seconds 30] [--profile rtk] [--gps-delay S]

One sensor stream is recorded from a flight of the paper's square (true state in the
loop, rigid-body plant, the profile's noise and a constant gyro bias of
(0.01, −0.02, 0.008) rad/s FRD, as a real board has), then replayed into each filter:

* this project's ESKF (IMU, GPS, baro, magnetometer), its numpy reference and its compiled
  kernels (:mod:`controller.eskf_kernels`), and the Mahony variant;
* ahrs 0.4 ``Madgwick.updateIMU``, ``Mahony.updateIMU`` and ``EKF.update`` (gyro +
  accelerometer, all three), fed body FLU data (z up, reads +g at rest).

Accuracy is the *tilt* error — the angle between the estimated and the true direction of
world z in the body frame — because it does not depend on each library's world-frame and
quaternion conventions (each library's quaternion is read both ways and the convention
that matches the truth over the first second is kept). Our filters also report the full
attitude error. Cost is µs per call, median over the stream.
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import time
from dataclasses import replace

import numpy as np

from controller.cascade import CascadeController, StateEstimate
from controller.eskf import EskfEstimator
from controller.estimator import EstimatorConfig, MahonyEstimator
from controller.model import vehicle_model_from_sim
from controller.reference import paper_square
from sim.plant import Plant
from sim.sensors import Home, ImuSample, SensorSuite, load_sensor_profile
from sim.vehicle import load_vehicle

BIAS_FRD = (0.01, -0.02, 0.008)


def record(seconds: float, profile_name: str, gps_delay_s: float | None = None):
    vehicle = load_vehicle("paper")
    prof = load_sensor_profile(profile_name)
    if gps_delay_s is not None:
        prof = replace(prof, gps=replace(prof.gps, delay_s=gps_delay_s))
    prof = replace(prof, imu=replace(prof.imu, gyro_bias_initial=BIAS_FRD))
    home = Home()
    suite = SensorSuite(prof, vehicle.gravity_m_s2, home, seed=3)
    plant = Plant(vehicle)
    ctrl = CascadeController(vehicle_model_from_sim(vehicle))
    ref = paper_square()
    stream = []  # (sample, truth quaternion at that time)
    for _ in range(int(seconds * 1000)):
        truth = plant.truth()
        for s in suite.update(truth):
            stream.append((s, truth.quaternion_wxyz))
        out = ctrl.step(StateEstimate(truth.position_m, truth.velocity_m_s, truth.euler_rad, truth.body_rate_rad_s),
                        ref.sample(truth.time_s))  # fmt: skip
        plant.step(out.levels.tolist())
    return stream, prof, home


def z_in_body(q, transpose: bool) -> np.ndarray:
    w, x, y, z = q
    if transpose:  # q maps body -> world: world z in body = third row of R
        return np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])  # third column


def tilt_deg(a, b) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))))))


def run_ours(cls, stream, prof, home):
    cfg = EstimatorConfig(home_lat_deg=home.lat_deg, home_lon_deg=home.lon_deg, home_alt_m=home.alt_m,
                          gps_pos_sigma_m=(prof.gps.horizontal_noise_m, prof.gps.vertical_noise_m),
                          gps_vel_sigma_m_s=prof.gps.velocity_noise_m_s,
                          history_s=max(0.5, prof.gps.delay_s + 0.3),
                          fusion_horizon_s=prof.gps.delay_s + 0.0015)  # fmt: skip
    est = cls(cfg)
    cost = {"imu": [], "gps": [], "baro": [], "gps_fused": []}
    tilt, full = [], []
    for s, q_true in stream:
        kind = "imu" if isinstance(s, ImuSample) else "gps" if hasattr(s, "lat_deg") else "baro"
        n_gps = est.health.fused["gps"]
        t0 = time.perf_counter()
        est.update(s)
        spent = (time.perf_counter() - t0) * 1e6
        # The ESKF fuses a fix when its horizon reaches it, inside an IMU update: that update's cost
        # is the fix's (the arrival only buffers it); a filter that fuses on arrival has it there.
        if est.health.fused["gps"] != n_gps:
            cost["gps_fused"].append(spent)
        cost[kind].append(spent)
        if kind == "imu" and s.time_s > 1.0:
            qe, qt = np.array(est.q), np.array(q_true)
            tilt.append(tilt_deg(z_in_body(qe, True), z_in_body(qt, True)))
            full.append(2 * math.degrees(math.acos(min(1.0, abs(float(qe @ qt))))))
    return cost, tilt, full, est


class PlainMahony:
    """The anchor the issue names: Mahony's updateIMU in plain Python floats (no bias, no
    magnetometer), to put this machine's speed beside the figures measured elsewhere."""

    def __init__(self, kp: float = 1.0, dt: float = 0.001) -> None:
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.kp, self.dt = kp, dt

    def update_imu(self, gx, gy, gz, ax, ay, az):
        w, x, y, z = self.q
        n = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
        ax, ay, az = ax * n, ay * n, az * n
        vx, vy, vz = 2 * (x * z - w * y), 2 * (w * x + y * z), w * w - x * x - y * y + z * z
        ex, ey, ez = ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx
        gx, gy, gz = gx + self.kp * ex, gy + self.kp * ey, gz + self.kp * ez
        h = 0.5 * self.dt
        w, x, y, z = (w + h * (-x * gx - y * gy - z * gz), x + h * (w * gx + y * gz - z * gy),
                      y + h * (w * gy - x * gz + z * gx), z + h * (w * gz + x * gy - y * gx))  # fmt: skip
        n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        self.q = (w * n, x * n, y * n, z * n)
        return self.q


def run_plain_mahony(stream):
    f = PlainMahony()
    costs = []
    for s, _ in stream:
        if isinstance(s, ImuSample):
            (ax, ay, az), (gx, gy, gz) = s.accel_frd_m_s2, s.gyro_frd_rad_s
            t0 = time.perf_counter()
            f.update_imu(gx, -gy, -gz, ax, -ay, -az)
            costs.append((time.perf_counter() - t0) * 1e6)
    return costs


def run_ahrs(name, stream):
    from ahrs.filters import EKF, Madgwick, Mahony

    imu = [(s, q) for s, q in stream if isinstance(s, ImuSample)]
    f = {"Madgwick": lambda: Madgwick(frequency=1000.0), "Mahony": lambda: Mahony(frequency=1000.0),
         "EKF": lambda: EKF(frequency=1000.0, frame="NED")}[name]()  # fmt: skip
    q = np.array([1.0, 0.0, 0.0, 0.0])
    costs, est_q, true_q = [], [], []
    for s, q_true in imu:
        if name == "EKF":  # NED frame: FRD axes
            a, g = -np.array(s.accel_frd_m_s2), np.array(s.gyro_frd_rad_s)  # it takes gravity, not specific force
        else:
            a = np.array([s.accel_frd_m_s2[0], -s.accel_frd_m_s2[1], -s.accel_frd_m_s2[2]])
            g = np.array([s.gyro_frd_rad_s[0], -s.gyro_frd_rad_s[1], -s.gyro_frd_rad_s[2]])
        t0 = time.perf_counter()
        q = f.updateIMU(q, gyr=g, acc=a) if name != "EKF" else f.update(q, gyr=g, acc=a)
        costs.append((time.perf_counter() - t0) * 1e6)
        est_q.append(np.array(q))
        true_q.append(np.array(q_true))
    times = np.array([s.time_s for s, _ in imu])

    def truth_axis(t):
        up_flu = z_in_body(t, True)  # world up in body FLU
        # NED filters estimate world down in body FRD: (−ux, uy, uz); the others world up in FLU.
        return np.array([-up_flu[0], up_flu[1], up_flu[2]]) if name == "EKF" else up_flu

    early = (times > 0.5) & (times < 1.5)
    best = None
    for transpose in (True, False):
        err = [tilt_deg(z_in_body(e, transpose), truth_axis(t)) for e, t, k in zip(est_q, true_q, early) if k]
        if best is None or np.mean(err) < best[0]:
            best = (np.mean(err), transpose)
    tilt = [tilt_deg(z_in_body(e, best[1]), truth_axis(t)) for e, t, tt in zip(est_q, true_q, times) if tt > 1.0]
    return costs, tilt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--profile", default="rtk")
    parser.add_argument("--gps-delay", type=float, help="s: the GPS's delay (default: the profile's)")
    args = parser.parse_args()
    stream, prof, home = record(args.seconds, args.profile, args.gps_delay)
    print(f"machine: {platform.machine()}, CPython {platform.python_version()}; {args.seconds:.0f} s of the square, "
          f"profile {args.profile}, gyro bias {BIAS_FRD} rad/s")  # fmt: skip
    print("\n| filter | µs per IMU update (median) | (mean) | (p99) | µs per GPS arrival | µs of the update that "
          "fuses a fix | µs per baro | tilt RMSE (deg) | attitude RMSE (deg) |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    filters = (("ESKF (this project), Python/numpy reference", EskfEstimator),
               ("ESKF (this project), compiled (numba)", lambda cfg: EskfEstimator(cfg, kernel="numba")),
               ("Mahony + KF (this project)", MahonyEstimator))
    for name, cls in filters:
        cost, tilt, full, _ = run_ours(cls, stream, prof, home)
        med = {k: statistics.median(v) if v else float("nan") for k, v in cost.items()}
        rms_t = math.sqrt(np.mean(np.square(tilt)))
        rms_f = math.sqrt(np.mean(np.square(full)))
        mean_imu = statistics.fmean(cost["imu"])  # with the covariance batches and magnetometer fusions
        p99 = float(np.percentile(cost["imu"], 99))
        print(f"| {name} | {med['imu']:.1f} | {mean_imu:.1f} | {p99:.1f} | {med['gps']:.1f} | {med['gps_fused']:.1f} "
              f"| {med['baro']:.1f} | {rms_t:.3f} | {rms_f:.3f} |")  # fmt: skip
    plain = run_plain_mahony(stream)
    print(f"| anchor: Mahony.updateIMU in plain floats | {statistics.median(plain):.1f} | "
          f"{statistics.fmean(plain):.1f} | - | - | - | - | - | - |")  # fmt: skip
    try:
        import ahrs  # noqa: F401
    except ImportError:
        print("(ahrs not installed: pip install ahrs==0.4.0 to run it side by side)")
        return
    for name in ("Madgwick", "Mahony", "EKF"):
        costs, tilt = run_ahrs(name, stream)
        rms = math.sqrt(np.mean(np.square(tilt)))
        print(f"| ahrs 0.4 {name} | {statistics.median(costs):.1f} | {statistics.fmean(costs):.1f} | - | - | - | - "
              f"| {rms:.3f} | - |")  # fmt: skip


if __name__ == "__main__":
    main()

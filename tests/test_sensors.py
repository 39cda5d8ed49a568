"""Sensor models: statistics over many samples, frames against scipy, rates and delays."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim.plant import InitialState, Plant, TruthState, quaternion_from_euler
from sim.sensors import (
    BaroConfig,
    Barometer,
    Gps,
    GpsConfig,
    Home,
    Imu,
    ImuConfig,
    SensorSuite,
    isa_pressure_pa,
    load_sensor_profile,
)
from sim.vehicle import load_vehicle

G = 9.81


def _truth(t=0.0, euler=(0.3, -0.2, 1.1), rates=(0.1, -0.4, 0.25), pos=(3.0, -4.0, 12.0), vel=(1.0, 2.0, -0.5),
           accel=(0.2, -0.1, 0.3)):  # fmt: skip
    return TruthState(
        time_s=t, position_m=pos, velocity_m_s=vel, accel_m_s2=accel,
        quaternion_wxyz=quaternion_from_euler(*euler), euler_rad=euler, body_rate_rad_s=rates,
        actuator_levels=(0.0,) * 4, thrust_n=0.0, moments_nm=(0.0, 0.0, 0.0), on_ground=False,
    )  # fmt: skip


def _imu_config(**kw):
    base = dict(rate_hz=1000.0, accel_noise_density=2e-3, accel_bias_random_walk=0.0, accel_bias_initial=(0, 0, 0),
                gyro_noise_density=1e-4, gyro_bias_random_walk=0.0, gyro_bias_initial=(0, 0, 0),
                mag_noise_gauss=2e-3)  # fmt: skip
    base.update(kw)
    return ImuConfig(**base)


def _frd(v):
    return np.array([v[0], -v[1], -v[2]])


def test_zero_noise_imu_reads_the_truth_in_frd():
    home = Home()
    imu = Imu(_imu_config(), home, G, noise=False, seed=3)
    truth = _truth()
    sample = imu.sample(truth)
    # Independent check with scipy: world NWU -> body FLU is R^T, FLU -> FRD negates y, z.
    rot = Rotation.from_euler("ZYX", truth.euler_rad[::-1])
    specific_force_world = np.add(truth.accel_m_s2, (0, 0, G))
    np.testing.assert_allclose(sample.accel_frd_m_s2, _frd(rot.inv().apply(specific_force_world)), atol=1e-12)
    np.testing.assert_allclose(sample.gyro_frd_rad_s, _frd(truth.body_rate_rad_s), atol=1e-15)
    n, e, d = home.mag_field_ned_gauss
    np.testing.assert_allclose(sample.mag_frd_gauss, _frd(rot.inv().apply((n, -e, -d))), atol=1e-12)


def test_level_vehicle_at_rest_reads_minus_g_on_z():
    vehicle = load_vehicle("paper")
    plant = Plant(vehicle)
    suite = SensorSuite(load_sensor_profile("rtk", noise=False), vehicle.gravity_m_s2)
    readings = []
    for _ in range(100):
        plant.step((0.0,) * 4)
        readings += [s for s in suite.update(plant.truth()) if hasattr(s, "accel_frd_m_s2")]
    np.testing.assert_allclose(readings[-1].accel_frd_m_s2, (0.0, 0.0, -9.81), atol=1e-12)
    # A level vehicle heading north sees the field as NED.
    np.testing.assert_allclose(readings[-1].mag_frd_gauss, Home().mag_field_ned_gauss, atol=1e-12)


def test_zero_noise_baro_and_gps_are_exact():
    home = Home(lat_deg=-33.9, lon_deg=151.2, alt_m=40.0)
    truth = _truth()
    baro = Barometer(BaroConfig(50.0, 3.0), home, noise=False, seed=1).sample(truth)
    assert baro.pressure_pa == pytest.approx(isa_pressure_pa(52.0), rel=1e-14)
    assert baro.pressure_altitude_m == pytest.approx(52.0, abs=1e-9)
    assert isa_pressure_pa(0.0) == 101325.0 and isa_pressure_pa(1000.0) == pytest.approx(89874.6, rel=1e-5)
    gps = Gps(GpsConfig(10.0, 0.0, 0.5, 0.8, 0.1, 0.0, 3, 10), home, noise=False, seed=1)
    fix = gps.sample(truth)
    north, east, down = gps.local_from_fix(fix)
    assert (north, east, down) == pytest.approx((3.0, 4.0, -12.0), abs=1e-9)  # NWU y = -4 is 4 m east
    assert fix.vel_ned_m_s == pytest.approx((1.0, -2.0, 0.5))
    # One degree of latitude near 34 S is about 110.9 km (WGS84).
    assert math.radians(1.0) * gps.meridian_radius_m == pytest.approx(110_900, rel=2e-3)


@pytest.mark.flight
@pytest.mark.parametrize("seed", [1, 7])
def test_white_noise_std_within_5_percent_over_1e5_samples(seed):
    cfg = _imu_config()
    imu = Imu(cfg, Home(), G, noise=True, seed=seed)
    truth = _truth()
    clean = Imu(cfg, Home(), G, noise=False, seed=seed)
    n = 100_000
    acc = np.empty((n, 3))
    gyr = np.empty((n, 3))
    mag = np.empty((n, 3))
    for k in range(n):
        tk = replace(truth, time_s=k / cfg.rate_hz)
        s = imu.sample(tk)
        acc[k], gyr[k], mag[k] = s.accel_frd_m_s2, s.gyro_frd_rad_s, s.mag_frd_gauss
    ref = clean.sample(truth)
    assert cfg.accel_noise_std == pytest.approx(2e-3 * math.sqrt(1000))
    for data, mean, sigma in ((acc, ref.accel_frd_m_s2, cfg.accel_noise_std),
                              (gyr, ref.gyro_frd_rad_s, cfg.gyro_noise_std),
                              (mag, ref.mag_frd_gauss, cfg.mag_noise_gauss)):  # fmt: skip
        np.testing.assert_allclose(data.std(axis=0), sigma, rtol=0.05)
        np.testing.assert_allclose(data.mean(axis=0), mean, atol=5 * sigma / math.sqrt(n))
    # Axes are independent.
    assert abs(np.corrcoef(acc.T)[0, 1]) < 0.02


@pytest.mark.flight
def test_baro_and_gps_noise_std_within_5_percent():
    home = Home()
    truth = _truth()
    baro = Barometer(BaroConfig(50.0, 3.0), home, noise=True, seed=2)
    gps = Gps(GpsConfig(10.0, 0.0, 0.5, 0.8, 0.1, 0.0, 3, 10), home, noise=True, seed=2)
    n = 100_000
    p = np.array([baro.sample(replace(truth, time_s=k / 50.0)).pressure_pa for k in range(n)])
    fixes = [gps.sample(replace(truth, time_s=k / 10.0)) for k in range(n)]
    local = np.array([gps.local_from_fix(f) for f in fixes])
    vel = np.array([f.vel_ned_m_s for f in fixes])
    assert p.std() == pytest.approx(3.0, rel=0.05)
    np.testing.assert_allclose(local.std(axis=0), (0.5, 0.5, 0.8), rtol=0.05)
    np.testing.assert_allclose(vel.std(axis=0), 0.1, rtol=0.05)


@pytest.mark.flight
def test_gps_gauss_markov_error_keeps_sigma_and_has_its_correlation_time():
    truth = _truth()
    gps = Gps(GpsConfig(10.0, 0.0, 0.5, 0.8, 0.1, 2.0, 3, 10), Home(), noise=True, seed=5)
    n = 100_000
    north = np.array([gps.local_from_fix(gps.sample(replace(truth, time_s=k / 10.0)))[0] for k in range(n)]) - 3.0
    assert north.std() == pytest.approx(0.5, rel=0.05)
    lag = 20  # 2 s = one correlation time
    rho = np.corrcoef(north[:-lag], north[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.05)


@pytest.mark.flight
def test_bias_random_walk_grows_like_sqrt_t():
    rw = 2e-4
    cfg = _imu_config(rate_hz=100.0, accel_noise_density=0.0, gyro_noise_density=0.0, gyro_bias_random_walk=rw,
                      mag_noise_gauss=0.0)  # fmt: skip
    imu = Imu(cfg, Home(), G, noise=True, seed=11)
    truth = _truth(rates=(0.0, 0.0, 0.0))
    n = 200_000
    bias = np.empty((n, 3))
    for k in range(n):
        bias[k] = imu.sample(replace(truth, time_s=k / cfg.rate_hz)).gyro_frd_rad_s
    spreads = []
    for lag_s in (1.0, 4.0, 16.0):
        lag = int(lag_s * cfg.rate_hz)
        increments = (bias[lag::lag] - bias[:-lag:lag]).ravel()
        spreads.append(increments.std())
        assert increments.std() == pytest.approx(rw * math.sqrt(lag_s), rel=0.1)
    assert spreads[1] / spreads[0] == pytest.approx(2.0, rel=0.1)
    assert spreads[2] / spreads[1] == pytest.approx(2.0, rel=0.15)


def test_constant_initial_bias_is_added():
    cfg = _imu_config(gyro_bias_initial=(0.01, -0.02, 0.003))
    s = Imu(cfg, Home(), G, noise=True, seed=1)
    truth = _truth(rates=(0.0, 0.0, 0.0))
    mean = np.mean([s.sample(replace(truth, time_s=k / 1000)).gyro_frd_rad_s for k in range(20_000)], axis=0)
    np.testing.assert_allclose(mean, (0.01, -0.02, 0.003), atol=5 * cfg.gyro_noise_std / math.sqrt(20_000))


@pytest.mark.parametrize("profile", ["rtk", "standard"])
def test_rates_and_gps_delay_as_configured(profile):
    vehicle = load_vehicle("paper")
    h = vehicle.hover_level()
    plant = Plant(vehicle, initial=InitialState(position_m=(0, 0, 5), actuator_levels=(h,) * 4))
    prof = load_sensor_profile(profile)
    suite = SensorSuite(prof, vehicle.gravity_m_s2, seed=4)
    counts = {"ImuSample": [], "BaroSample": [], "GpsSample": []}
    lags = []
    for _ in range(10_000):
        plant.step((h,) * 4)
        now = plant.time_s
        for s in suite.update(plant.truth()):
            counts[type(s).__name__].append(s.time_s)
            if type(s).__name__ == "GpsSample":
                lags.append(now - s.time_s)
    duration = 10.0
    for name, rate in (("ImuSample", prof.imu.rate_hz), ("BaroSample", prof.baro.rate_hz)):
        times = np.array(counts[name])
        assert len(times) == pytest.approx(rate * duration, abs=1)
        np.testing.assert_allclose(np.diff(times), 1.0 / rate, atol=1e-9)
    gps_times = np.array(counts["GpsSample"])
    assert len(gps_times) == pytest.approx(prof.gps.rate_hz * (duration - prof.gps.delay_s), abs=1)
    np.testing.assert_allclose(np.diff(gps_times), 1.0 / prof.gps.rate_hz, atol=1e-9)
    np.testing.assert_allclose(lags, prof.gps.delay_s, atol=1e-9)


def test_profiles_are_data_and_differ_as_named():
    rtk, std = load_sensor_profile("rtk"), load_sensor_profile("standard")
    assert rtk.gps.horizontal_noise_m <= 0.05 and rtk.gps.fix_type == 6
    assert std.gps.horizontal_noise_m == pytest.approx(0.5) and std.gps.fix_type == 3
    assert load_sensor_profile("rtk", noise=False).noise is False


def test_same_seed_same_samples_other_seed_other_samples():
    vehicle = load_vehicle("paper")
    truth = _truth()

    def run(seed):
        suite = SensorSuite(load_sensor_profile("standard"), vehicle.gravity_m_s2, seed=seed)
        return [suite.update(replace(truth, time_s=k / 1000)) for k in range(500)]

    assert run(3) == run(3)
    assert run(3) != run(4)
